"""The spray benchmark: the paper's Table 1 reproduced in simulation (docs/PAPER.md "Prototype experiment").

Both methods (`baseline`: the image-moment method of ref. [6]; `potential_field`: the improved method) run the
in-process closed loop (`closed_loop.run`, lockstep latency model, deterministic per seed) over rows of leaves in
the default scenario (obstacles jolting the platform, noise, latency), at the paper's speed bands 100–150 and
250–300 mm/s and, beyond the paper, 330–370, 400–500 and 700–800 mm/s. Each cell (method, band) is `--runs` runs
of `--leaves` leaves:

- Seeds: run i of band [lo, hi] uses seed `run_seed(base, band, i)`, a hash (numpy SeedSequence) of the base seed,
  the band's limits in mm/s and i, so cells are independent, a cell's seeds do not depend on which other bands are
  requested, and both methods see the same rows, jolts and noise.
- Speed: drawn uniformly in the band from the same seed (`run_speed`), and held constant for the run after the
  default scenario's 1 s start ramp from rest (`START_RAMP`); the platform's speed profile of a `--scenario`
  file is replaced by this one, everything else of the file (row, leaves, jolts, noise, latency) is kept.
- Effectiveness is `metrics.py`'s: one continuous spray of the whole 0.5 s with the spot within 0.1 d of the
  centroid and the nozzle height within 5 % of h all through it (sprays are not added up); a leaf never sprayed
  counts as ineffective. Time to converge per leaf: from the task's
  last TARGET entry to its SPRAY entry (the servo's convergence, as `TaskConfig.target_timeout` counts it), and
  from the first frame with the leaf wholly in view (`whole_view_times`) with its braking bound (`braking_bound`).
- Ceiling: per run, the leaves a perfect controller with this arm's limits could spray of the same row
  (`run_ceiling`, spray_eval/kinematic_ceiling.py's best schedule); the table gives each band's ceiling and the
  efficiency effective / ceiling.
- Robustness: each of `--conditions` (CONDITIONS: harsher jolts, more actuation or sensing latency, smaller or
  more elongated leaves; each changes one factor) on the first `--condition-runs` runs of `--condition-bands`,
  the same seeds as the default's cells, in a table of its own with the points lost against the default.

- Configuration: every value but the scenario's is the shipped graph's (`configuration.resolve`, the one the
  nodes get), with the launcher's `--set` overrides (`--set planner.servo_gain=12`); the method of a run is the
  graph's `method` setting. The graph is resolved once per method in the main process and the resolved
  configurations are handed to the workers; a bad override fails before any run starts.

Output (`--out`, default out/bench): `table.md` (Table 1 beside the paper's figures, the errors, the time to
converge and the reasons of the ineffective sprays), `leaves.csv` (one row per leaf per method and run),
`summary.json`, and the plots of `bench_plots.py` (effective rate against speed; the nozzle's and the spot's paths
of one run). `python -m spray_eval.benchmark --help`.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
import multiprocessing
import os
import re
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from spray_core.methods import METHOD_LABELS, PAPER_METHODS
from spray_core.methods import METHODS as KNOWN_METHODS
from spray_launch.cli import add_override_argument
from spray_planner.teach import spray_pose_from_file

METHODS = PAPER_METHODS  # the default: the paper's two, in its order (--methods takes any of KNOWN_METHODS)
DEFAULT_BANDS = ((0.10, 0.15), (0.25, 0.30), (0.33, 0.37), (0.40, 0.50), (0.70, 0.80))
# Table 1 of the paper: effective / ineffective rate (%) per method and speed band (m/s).
PAPER = {
    ("baseline", (0.10, 0.15)): (82.7, 17.3),
    ("baseline", (0.25, 0.30)): (50.2, 49.8),
    ("potential_field", (0.10, 0.15)): (94.5, 5.5),
    ("potential_field", (0.25, 0.30)): (80.3, 19.7),
}
START_RAMP = 1.0  # s from rest to the run's speed (the default scenario's ramp)
# Harder conditions, each changing one factor of the default scenario: name -> (scenario overrides, graph
# overrides). The benchmark's robustness table runs ROBUSTNESS at ROBUSTNESS_BANDS; the ablation (ablation.py)
# takes any of them.
CONDITIONS = {
    # the jolts at two grades of the default's (spacing 0.5-1.0 m, heave 8 mm, pitch and roll 2 deg):
    "stronger jolts": (  # 1.5x as frequent and 1.5x the heave, pitch and roll
        {"platform": {"jolts": {"spacing": [0.333, 0.667], "max_dz": 0.012, "max_pitch": 0.0524, "max_roll": 0.0524}}},
        (),
    ),
    "harsh jolts": (  # twice as frequent and twice the heave, pitch and roll
        {"platform": {"jolts": {"spacing": [0.25, 0.5], "max_dz": 0.016, "max_pitch": 0.07, "max_roll": 0.07}}},
        (),
    ),
    "latency +50 ms": ({}, ("simulator.command_latency=0.060",)),  # actuation: commands act 50 ms later
    # sensing: each image shows the world 30 ms before its stamp (both cameras)
    "sensing latency +30 ms": ({"cameras": {"hand": {"exposure_delay": 0.03}, "scene": {"exposure_delay": 0.03}}}, ()),
    "small leaves": ({"row": {"diameter": [0.020, 0.035]}}, ()),  # the default's 30-60 mm
    "elongated leaves": ({"row": {"leaf_width_ratio": [0.30, 0.40]}}, ()),  # the default's 0.55-0.75
    "far off the row": ({"row": {"lateral_offset": [0.06, 0.08]}}, ()),
}
ROBUSTNESS = (
    "stronger jolts",
    "harsh jolts",
    "latency +50 ms",
    "sensing latency +30 ms",
    "small leaves",
    "elongated leaves",
)
ROBUSTNESS_BANDS = ((0.10, 0.15), (0.25, 0.30))
DEFAULT_CONDITION = "default"


# m of travel of a run of n leaves, for the time estimate before the first run has finished: the default row's
# first leaf at 1.2 m, 0.5 m mean spacing, the simulator's 0.3 m end margin
def expected_run_length(leaves: int) -> float:
    return 1.2 + 0.5 * (leaves - 1) + 0.3


CSV_FIELDS = (
    "method",
    "condition",
    "band",
    "speed",
    "seed",
    "run",
    "leaf_id",
    "diameter",
    "effective",
    "horizontal",
    "height",
    "spray_time",
    "sprays",
    "converge_time",
    "view_to_spray",
    "view_error_px",
    "view_bound",
    "category",
    "reason",
)


# ------------------------------------------------------------------------------------------------ arguments
def parse_bands(text: str) -> list[tuple[float, float]]:
    """'0.10-0.15,0.25-0.30' -> [(0.10, 0.15), (0.25, 0.30)] (m/s); ValueError with the reason otherwise."""
    bands = []
    for part in str(text).split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d+(?:\.\d*)?|\.\d+)\s*-\s*(\d+(?:\.\d*)?|\.\d+)", part)
        if not m:
            raise ValueError(f"speed band {part!r} is not LO-HI in m/s (e.g. 0.10-0.15)")
        lo, hi = float(m.group(1)), float(m.group(2))
        if not 0.0 < lo <= hi:
            raise ValueError(f"speed band {part!r} must have 0 < LO <= HI (m/s)")
        if hi > 2.0:
            raise ValueError(f"speed band {part!r}: {hi} m/s is beyond any spray platform (units are m/s, not mm/s)")
        bands.append((lo, hi))
    if len(set(bands)) != len(bands):
        raise ValueError(f"speed bands {text!r} repeat a band")
    return bands


def parse_methods(text: str) -> list[str]:
    methods = [m.strip() for m in str(text).split(",") if m.strip()]
    bad = [m for m in methods if m not in KNOWN_METHODS]
    if bad or not methods:
        raise ValueError(f"methods must be a comma-separated subset of {', '.join(KNOWN_METHODS)}, got {text!r}")
    return list(dict.fromkeys(methods))


def _arg_type(parser):
    def convert(text):
        try:
            return parser(text)
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None

    convert.__name__ = parser.__name__.replace("parse_", "")
    return convert


def band_label(band) -> str:
    return f"{band[0]:.2f}-{band[1]:.2f}"


def band_mm(band) -> str:
    return f"{round(band[0] * 1000)}–{round(band[1] * 1000)}"


# --------------------------------------------------------------------------------------------------- runs
def run_seed(base_seed: int, band, run_index: int) -> int:
    """The scenario seed of run `run_index` of `band`: independent across bands and runs, the same for every
    method and whatever other bands are requested."""
    key = [int(base_seed), round(band[0] * 1000), round(band[1] * 1000), int(run_index)]
    return int(np.random.SeedSequence(key).generate_state(1)[0] & 0x7FFFFFFF)


def run_speed(seed: int, band) -> float:
    """The run's platform speed, uniform in the band (m/s), from the run's seed."""
    return float(np.random.default_rng([seed, 0x5BEED]).uniform(band[0], band[1]))


@dataclass
class RunSpec:
    method: str
    band: tuple
    run: int
    seed: int
    speed: float
    leaves: int
    scenario: str = ""
    trace: bool = False  # record the nozzle's and spot's paths (for the plot)
    condition: str = DEFAULT_CONDITION  # a name of CONDITIONS, or the default scenario
    extra_scenario: dict = field(default_factory=dict)  # the condition's scenario overrides

    def overrides(self) -> dict:
        from spray_sim.scenario import merge_scenario

        run = {
            "row": {"num_leaves": int(self.leaves)},
            "platform": {"speed_profile": {"type": "ramps", "knots": [[0.0, 0.0], [START_RAMP, self.speed]]}},
        }
        return merge_scenario(run, self.extra_scenario) if self.extra_scenario else run


def _first_sprays(events) -> dict[int, tuple[float, float]]:
    """Per leaf id that reached SPRAY: (its last TARGET entry before its first SPRAY entry, that SPRAY entry)."""
    target_since, out = {}, {}
    for t, state, _crop, leaf, _reason, *_arm in events:
        if leaf < 0:
            continue
        if state == "TARGET":
            target_since[leaf] = t
        elif state == "SPRAY" and leaf not in out and leaf in target_since:
            out[leaf] = (target_since[leaf], t)
    return out


def converge_times(events) -> dict[int, float]:
    """Per leaf id: seconds from the last TARGET entry to the first SPRAY entry (leaves that reached SPRAY)."""
    return {leaf: float(sprayed - since) for leaf, (since, sprayed) in _first_sprays(events).items()}


def whole_view_times(events, image_path) -> dict[int, tuple[float, float]]:
    """Per leaf id: (seconds from the first frame of its last TARGET with the leaf wholly in view to its first
    SPRAY entry, the centroid's distance from s* in that frame, px). That frame is the first with an s* in
    `closed_loop`'s image path: the end of the rendezvous (with `handover_px`, of its part on the scene camera's
    prediction). The rest of the time to converge is the leaf sweeping into view, its blob cut by the border."""
    spray_at = _first_sprays(events)
    first: dict = {}
    for t, state, leaf, x, y, xs, ys in image_path:
        if state == "TARGET" and leaf in spray_at and spray_at[leaf][0] <= t <= spray_at[leaf][1]:
            first.setdefault(leaf, (t, float(np.hypot(x - xs, y - ys))))
    return {leaf: (float(spray_at[leaf][1] - t), err) for leaf, (t, err) in first.items()}


def braking_bound(error_px: float, depth: float, fx: float, accel: float) -> float:
    """The least time (s) in which any controller could bring a nozzle `error_px` from its aim to rest over it
    with |acceleration| <= `accel` (m/s²): √(2e/a), e the error in m at the leaf's `depth` (m). Whatever the
    relative velocity at the start, a rest-to-rest or braking move over e takes at least that long."""
    return float(np.sqrt(2.0 * error_px * depth / fx / accel))


def reason_category(reason: str) -> str:
    """The short class of an ineffective spray's reason ('' for an effective one)."""
    if not reason:
        return ""
    r = reason.removeprefix("aborted: ")
    if r.startswith("spot off the centroid"):
        return "off centroid"
    if r.startswith("nozzle height off"):
        return "height"
    if r.startswith("spray cut short"):
        return "cut short"
    return re.sub(r"\s*\(.*\)$", "", r)


@contextlib.contextmanager
def _tracing(trace: list):
    """Run closed_loop with a Simulation that records every truth sample's nozzle and spot (its API unchanged)."""
    from . import closed_loop

    base = closed_loop.Simulation

    class TracingSimulation(base):
        def spray(self, arm: int = 0):
            st = super().spray(arm)
            if arm:  # the plot traces the first arm's nozzle
                return st
            trace.append(
                (
                    self.t,
                    bool(self.nozzle_open),
                    int(st.leaf_id),
                    *np.asarray(st.spot, float)[:3],
                    *np.asarray(st.nozzle_position, float)[:3],
                    float(st.nozzle_height),
                    bool(st.valid),
                )
            )
            return st

    closed_loop.Simulation = TracingSimulation
    try:
        yield
    finally:
        closed_loop.Simulation = base


def execute(spec: RunSpec, configs=None) -> dict:
    """One run: its per-leaf rows, converge times, times, and (if asked) the trace. `configs`: the resolved
    configuration of its method (default: the shipped graph's with `method` = the spec's)."""
    from spray_core.robot import RobotGeometry

    from . import configuration
    from .closed_loop import LoopConfig, run

    if configs is None:
        configs = configuration.resolve([f"method={spec.method}"])
    if configs.planner.task.method != spec.method:
        raise ValueError(f"run of {spec.method} given the configuration of {configs.planner.task.method}")
    cfg = LoopConfig(seed=spec.seed, scenario=spec.scenario, overrides=spec.overrides())
    trace: list = []
    t0, c0 = time.perf_counter(), time.process_time()
    with _tracing(trace) if spec.trace else contextlib.nullcontext():
        res = run(cfg, configs)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    conv = converge_times(res.events)
    from_view = whole_view_times(res.events, res.image_path)
    fx = configs.simulator.scenario().hand.camera.fx
    k = spray_pose_from_file(configs.planner.taught_s_star_file).height_factor
    accel = _arm_along_row(configs)[0]
    rows = []
    for lf in res.leaves:
        reason = lf["reason"]
        rows.append(
            {
                "method": spec.method,
                "condition": spec.condition,
                "band": band_label(spec.band),
                "speed": round(spec.speed, 4),
                "seed": spec.seed,
                "run": spec.run,
                "leaf_id": lf["leaf_id"],
                "diameter": round(lf["diameter"], 4),
                "effective": int(lf["samples"] > 0 and not reason),
                "horizontal": lf["max_horizontal"] if lf["samples"] else float("nan"),
                "height": lf["max_height"] if lf["samples"] else float("nan"),
                "spray_time": round(lf["spray_time"], 3),
                "sprays": lf["sprays"],
                "converge_time": conv.get(lf["leaf_id"], float("nan")),
                "view_to_spray": from_view.get(lf["leaf_id"], (float("nan"),))[0],
                "view_error_px": from_view.get(lf["leaf_id"], (0.0, float("nan")))[1],
                # the least time from that view, at the arm's acceleration along the row (its strongest)
                "view_bound": braking_bound(
                    from_view.get(lf["leaf_id"], (0.0, float("nan")))[1], k * lf["diameter"], fx, accel
                ),
                "category": reason_category(reason),
                "reason": reason,
            }
        )
    out = {
        "spec": asdict(spec),
        "rows": rows,
        "ceiling": run_ceiling(spec, configs),
        "ceiling_jolts": run_ceiling(spec, configs, jolts=True),
        "arms": len(RobotGeometry.load(configs.planner.robot_geometry or None).arms),
        "sim_time": res.sim_time,
        "wall_time": wall,
        "cpu_time": cpu,
        "frames": res.frames,
        "constraints": res.constraints,
        "events": res.events if spec.trace else None,
    }
    if spec.trace:
        out["trace"] = trace
        out["image_path"] = res.image_path
        out["leaf_geometry"] = _leaf_geometry(spec, configs)
    return out


def _execute(job) -> dict:
    return execute(*job)


def _leaf_geometry(spec: RunSpec, configs=None, with_platform: bool = False):
    """(leaf id, x, y, z, d) of the run's leaves in odom, from the same scenario + seed as its run (and its
    platform motion, with its jolts)."""
    from spray_sim.simulation import Simulation

    from . import configuration
    from .closed_loop import LoopConfig, loop_scenario

    configs = configs or configuration.resolve()
    simulator, scenario = loop_scenario(
        LoopConfig(seed=spec.seed, scenario=spec.scenario, overrides=spec.overrides()), configs.simulator
    )
    sim = Simulation(scenario, replace(simulator.sim, render_hand=False, publish_scene_camera=False))
    leaves = [(lf.leaf_id, *map(float, lf.leaf.position[:3]), float(lf.diameter)) for lf in sim.leaves]
    return (leaves, sim.platform) if with_platform else leaves


CEILING_SETTLES = (0.0, 0.2, 0.4)  # s of convergence per leaf the kinematic ceiling is computed with


def _arm_along_row(configs) -> tuple[float, float]:
    """(m/s², m/s): the arm's acceleration and speed along the row, its waist's limits at the row's distance."""
    from spray_core.arm_model import QD_MAX, QDD_MAX
    from spray_core.robot import RobotGeometry

    geometry = RobotGeometry.load(configs.planner.robot_geometry or None)
    waist_to_row = abs(geometry.row_y - geometry.base_from_arm[1, 3])
    return float(QDD_MAX[0] * waist_to_row), float(QD_MAX[0] * waist_to_row)


def run_ceiling(
    spec: RunSpec,
    configs=None,
    settles=CEILING_SETTLES,
    arms: int | None = None,
    gap: float = 0.0,
    jolts=False,
    joints=True,
) -> dict[float, int]:
    """{settle (s): leaves of this run's row a perfect controller could spray} on this arm (or `arms` of them in a
    line, their stretches `gap` m apart; None: the arms of the planner's robot file, as mounted): the best
    schedule (`kinematic_ceiling.optimal_assignment`) with the arm's limits along the row, perfect sensing and
    `settle` s to converge per leaf, on the run's own leaves (its scenario, seed and speed). `jolts`: each spray
    clear of the run's jolts that would spoil it at its arm (`kinematic_ceiling.spoiling_jolts`). `joints`: the
    moves between sprays and the room before and after one from the joints' capacity on the row's median line of
    spray poses (`kinematic_ceiling.LineCapacity`, `MoveTimes`), else the waist's constant acceleration and speed
    along the row (`_arm_along_row`)."""
    from spray_core.arm_model import ArmModel
    from spray_core.robot import RobotGeometry
    from spray_planner.arm_bridge import ArmOnRobot

    from . import configuration
    from .kinematic_ceiling import (
        ArmAlongRow,
        LineCapacity,
        MoveTimes,
        arms_in_a_line,
        jolt_free_start,
        optimal_assignment,
        spoiling_jolts,
        spray_stretch,
    )

    configs = configs or configuration.resolve()
    geometry = RobotGeometry.load(configs.planner.robot_geometry or None)
    robot_arm = ArmOnRobot(ArmModel(), geometry.base_from_arm)
    tool_yaw = robot_arm.tool_yaw_in_arm(configs.simulator.scenario().initial_q)  # the heading the task holds
    k = spray_pose_from_file(configs.planner.taught_s_star_file).height_factor  # the spray height, as the planner's
    accel, speed_bound = _arm_along_row(configs)
    margin = configs.planner.task.joint_margin
    xs, stretch, shape = [], [], []
    leaves, platform = _leaf_geometry(spec, configs, with_platform=True)
    capacity = moves = None
    if joints and leaves:  # the joints' capacity on the row's median line of spray poses
        line = (float(np.median([y for _, _, y, _, _ in leaves])), float(np.median([z + k * d for *_, z, d in leaves])))
        capacity = LineCapacity.of_line(robot_arm, *line, tool_yaw, margin)
        moves = MoveTimes(capacity, spec.speed)
    for _, x, y, z, d in leaves:
        # where the joints also follow the leaf at the run's speed, less the room to get up to its speed and to
        # stop (kinematic_ceiling.spray_stretch, or LineCapacity.stretch): at 700-800 mm/s nowhere long enough
        window = robot_arm.tracking_window(y, z + k * d, tool_yaw, margin, spec.speed)
        window = spray_stretch(window, spec.speed, accel) if capacity is None else capacity.stretch(window, spec.speed)
        if window is not None:
            # the start ramp leaves the platform v·ramp/2 behind a constant-speed start
            xs.append(x + 0.5 * spec.speed * START_RAMP)
            stretch.append(window)
            shape.append((y, z, d))
    if not xs:
        return {settle: 0 for settle in settles}
    lo, hi = float(np.median([w[0] for w in stretch])), float(np.median([w[1] for w in stretch]))
    if arms is None:  # the robot's own layout: its arms one behind the other (front first), as mounted
        mounts = [float(a.base_from_arm[0, 3]) for a in geometry.arms]
        arms = len(mounts)
        gap = float(np.mean(-np.diff(mounts))) - (hi - lo) if arms > 1 else 0.0
    layout = arms_in_a_line(ArmAlongRow(lo, hi, accel, speed_bound, moves), arms, gap)
    bad: dict = {}  # (arm, leaf) -> the jolts that would spoil that arm's spray of it
    if jolts:
        mid = [0.5 * (arm.x_min + arm.x_max) for arm in layout]  # where each arm sprays on the platform
        for a in range(len(layout)):
            for i, (y, z, d) in enumerate(shape):
                bad[a, i] = spoiling_jolts(platform.jolts, (mid[a], y, z), d, k * d, accel)

    def schedule(settle: float) -> int:
        def available(a, i, start):
            return jolt_free_start(start, 0.5, bad[a, i], settle)  # restarted after a jolt, settled again

        return len(optimal_assignment(xs, spec.speed, layout, settle=settle, available=available if jolts else None))

    return {settle: schedule(settle) for settle in settles}


def _worker_init() -> None:
    try:
        import cv2

        cv2.setNumThreads(1)  # one worker per core: no thread oversubscription
    except ImportError:
        pass


def run_all(jobs, n_jobs: int, on_result) -> None:
    """Run each (RunSpec, configs) job, in `n_jobs` worker processes (spawned: no ROS state forked), calling
    `on_result` with each result as it arrives."""
    if n_jobs == 1:
        _worker_init()
        for job in jobs:
            on_result(_execute(job))
        return
    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(min(n_jobs, len(jobs)), initializer=_worker_init) as pool:
        for r in pool.imap_unordered(_execute, jobs):
            on_result(r)


def make_specs(methods, bands, runs, leaves, base_seed, scenario="", trace=True) -> list[RunSpec]:
    specs = []
    for band in bands:
        for i in range(runs):
            seed = run_seed(base_seed, band, i)
            v = run_speed(seed, band)
            for m in methods:
                specs.append(
                    RunSpec(
                        m, tuple(band), i, seed, v, leaves, scenario, trace=trace and i == 0 and band == tuple(bands[0])
                    )
                )
    return specs


def estimated_sim_time(spec: RunSpec, run_length: float) -> float:
    """Sim time of a run: travel `run_length` m at the run's speed after the start ramp."""
    return run_length / spec.speed + START_RAMP / 2


# ---------------------------------------------------------------------------------------------- the table
def _finite(values):
    return [v for v in values if v == v]


def _stat(values, fn):
    vals = _finite(values)
    return float(fn(vals)) if vals else float("nan")


def cell_summary(rows: list[dict]) -> dict:
    n = len(rows)
    eff = sum(r["effective"] for r in rows)
    sprayed = [r for r in rows if r["horizontal"] == r["horizontal"]]
    reasons: dict = {}
    for r in rows:
        if not r["effective"]:
            reasons[r["category"] or "unknown"] = reasons.get(r["category"] or "unknown", 0) + 1
    return {
        "leaves": n,
        "effective": eff,
        "ineffective": n - eff,
        "effective_rate": 100.0 * eff / n if n else float("nan"),
        "ineffective_rate": 100.0 * (n - eff) / n if n else float("nan"),
        "sprayed": len(sprayed),
        "mean_horizontal": _stat([r["horizontal"] for r in sprayed], np.mean),
        "worst_horizontal": _stat([r["horizontal"] for r in sprayed], np.max),
        "mean_height": _stat([r["height"] for r in sprayed], np.mean),
        "worst_height": _stat([r["height"] for r in sprayed], np.max),
        "mean_converge": _stat([r["converge_time"] for r in rows], np.mean),
        "worst_converge": _stat([r["converge_time"] for r in rows], np.max),
        "mean_view_to_spray": _stat([r.get("view_to_spray", float("nan")) for r in rows], np.mean),
        "mean_view_bound": _stat([r.get("view_bound", float("nan")) for r in rows], np.mean),
        "speeds": sorted({r["speed"] for r in rows}),
        "reasons": dict(sorted(reasons.items(), key=lambda kv: (-kv[1], kv[0]))),
    }


def summarize_cells(rows, methods, bands, results=(), condition=DEFAULT_CONDITION) -> list[dict]:
    """One cell per (band, method) of `condition`; with the runs' `results`, each cell's kinematic ceiling
    (instant convergence, the sum of its runs' `run_ceiling`) and the efficiency effective / ceiling."""
    cells = []
    for band in bands:
        for m in methods:
            sel = [
                r
                for r in rows
                if r["method"] == m and r["band"] == band_label(band) and r.get("condition", condition) == condition
            ]
            c = {"method": m, "band": band_label(band), "condition": condition, **cell_summary(sel)}
            c["paper"] = PAPER.get((m, tuple(band))) if condition == DEFAULT_CONDITION else None
            runs = [
                r
                for r in results
                if r["spec"]["method"] == m
                and tuple(r["spec"]["band"]) == tuple(band)
                and r["spec"].get("condition", condition) == condition
            ]
            ceiling = sum(r["ceiling"][0.0] for r in runs if "ceiling" in r)
            c["ceiling"] = ceiling if runs else None
            c["ceiling_rate"] = 100.0 * ceiling / c["leaves"] if runs and c["leaves"] else float("nan")
            c["efficiency"] = c["effective"] / ceiling if runs and ceiling else float("nan")
            cells.append(c)
    return cells


def _f(x, fmt, unit=""):
    if x != x:
        return "–"
    if math.isinf(x):
        return "∞"
    return format(x, fmt) + unit


def markdown(cells, meta: dict) -> str:
    lines = [
        "# Spray benchmark: Table 1 of Zhao et al. 2020 in simulation",
        "",
        f"{meta['runs']} runs × {meta['leaves']} leaves per cell, base seed {meta['seed']}, scenario "
        f"`{meta['scenario'] or 'default'}`, speed uniform in the band (constant after a {START_RAMP:.0f} s start "
        f"ramp). {meta['total_runs']} runs in {meta['wall_time']:.0f} s wall with {meta['jobs']} jobs "
        f"({meta['sim_time']:.0f} s of sim time, {meta['cpu_time']:.0f} s of CPU in the runs). Configuration: "
        f"the shipped graph's{' with --set ' + ' '.join(meta['overrides']) if meta.get('overrides') else ''}.",
        "",
        "## Effective spray rate (paper's Table 1 form)",
        "",
        "Ceiling: what a perfect controller with this arm's limits could spray of the same rows (instant "
        "convergence, `run_ceiling`); efficiency: effective / ceiling.",
        "",
        "| Speed (mm/s) | Method | Effective | Effective rate | Ineffective rate | Ceiling | Efficiency | "
        "Paper effective | Paper ineffective |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for c in cells:
        band = tuple(float(v) for v in c["band"].split("-"))
        p = c["paper"]
        lines.append(
            f"| {band_mm(band)} | {METHOD_LABELS[c['method']]} | {c['effective']}/{c['leaves']} | "
            f"{_f(c['effective_rate'], '.1f', ' %')} | {_f(c['ineffective_rate'], '.1f', ' %')} | "
            f"{_f(c.get('ceiling_rate', math.nan), '.0f', ' %')} | {_f(c.get('efficiency', math.nan), '.2f')} | "
            f"{f'{p[0]:.1f} %' if p else '–'} | {f'{p[1]:.1f} %' if p else '–'} |"
        )
    lines += [
        "",
        "## Errors and time to converge",
        "",
        "Max over each spray of |spot − centroid| / d and |height − h| / h (tolerances 0.10 d and 5 %), mean "
        "and worst over the sprayed leaves; time from TARGET entry (the leaf's first sight) to SPRAY entry, and "
        "from the first frame with the leaf wholly in view (the rendezvous' end) to SPRAY entry; its braking "
        "bound: √(2e/a), the least time any controller needs to come to rest over the leaf from that frame's "
        "distance e (the centroid's error at the leaf's depth) with the arm's acceleration a along the row.",
        "",
        "| Speed (mm/s) | Method | Sprayed | Horizontal mean / d | Horizontal worst / d | Height mean / h | "
        "Height worst / h | Converge mean (s) | Converge worst (s) | Whole view → spray mean (s) | "
        "Its braking bound mean (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in cells:
        band = tuple(float(v) for v in c["band"].split("-"))
        lines.append(
            f"| {band_mm(band)} | {METHOD_LABELS[c['method']]} | {c['sprayed']}/{c['leaves']} | "
            f"{_f(c['mean_horizontal'], '.3f')} | {_f(c['worst_horizontal'], '.3f')} | "
            f"{_f(100 * c['mean_height'], '.2f', ' %')} | {_f(100 * c['worst_height'], '.2f', ' %')} | "
            f"{_f(c['mean_converge'], '.2f')} | {_f(c['worst_converge'], '.2f')} | "
            f"{_f(c.get('mean_view_to_spray', math.nan), '.2f')} | {_f(c.get('mean_view_bound', math.nan), '.2f')} |"
        )
    lines += [
        "",
        "## Reasons of the ineffective sprays",
        "",
        "| Speed (mm/s) | Method | Ineffective | Reasons |",
        "|---|---|---|---|",
    ]
    for c in cells:
        band = tuple(float(v) for v in c["band"].split("-"))
        why = ", ".join(f"{k}: {v}" for k, v in c["reasons"].items()) or "–"
        lines.append(f"| {band_mm(band)} | {METHOD_LABELS[c['method']]} | {c['ineffective']} | {why} |")
    return "\n".join(lines) + "\n"


ROBUSTNESS_SETTLE = 0.2  # s: the re-convergence of the robustness table's ceiling with the jolts


def _jolt_ceiling(results, method: str, band, condition: str, condition_runs: int) -> int | None:
    """Leaves of the cell's runs a perfect controller could spray through their jolts, re-converging in
    ROBUSTNESS_SETTLE s after each spoilt spray (`run_ceiling(jolts=True)`); None without the runs' results."""
    runs = [
        r
        for r in results
        if r["spec"]["method"] == method
        and tuple(r["spec"]["band"]) == tuple(band)
        and r["spec"].get("condition", DEFAULT_CONDITION) == condition
        and r["spec"].get("run", 0) < condition_runs
        and "ceiling_jolts" in r
    ]
    return sum(r["ceiling_jolts"][ROBUSTNESS_SETTLE] for r in runs) if runs else None


def robustness_cells(rows, method: str, conditions, bands, condition_runs: int, results=()) -> list[dict]:
    """Per (band, condition): the condition's effective count beside the default's on the same runs (the first
    `condition_runs` of the band: the same seeds, rows and speeds), and the difference in points; with the runs'
    `results`, also what a perfect controller loses there (`_jolt_ceiling`: the jolts are all of a condition a
    controller with perfect sensing and no latency would notice), the part of the points lost no controller
    could keep."""
    out = []
    for band in bands:
        base = [
            r
            for r in rows
            if r["method"] == method
            and r["band"] == band_label(band)
            and r.get("condition") == DEFAULT_CONDITION
            and r["run"] < condition_runs
        ]
        b = cell_summary(base)
        default_ceiling = _jolt_ceiling(results, method, band, DEFAULT_CONDITION, condition_runs)
        for name in conditions:
            sel = [
                r for r in rows if r["method"] == method and r["band"] == band_label(band) and r["condition"] == name
            ]
            c = cell_summary(sel)
            ceiling = _jolt_ceiling(results, method, band, name, condition_runs)
            known = ceiling is not None and default_ceiling is not None and c["leaves"] and b["leaves"]
            out.append(
                {
                    "band": band_label(band),
                    "condition": name,
                    "method": method,
                    **c,
                    "default_effective": b["effective"],
                    "default_leaves": b["leaves"],
                    "default_rate": b["effective_rate"],
                    "points_lost": b["effective_rate"] - c["effective_rate"],
                    "ceiling_jolts": ceiling,
                    "default_ceiling_jolts": default_ceiling,
                    "ceiling_points_lost": (
                        100.0 * (default_ceiling / b["leaves"] - ceiling / c["leaves"]) if known else float("nan")
                    ),
                }
            )
    return out


def robustness_markdown(cells, meta: dict) -> str:
    lines = [
        "",
        f"## Robustness: harder conditions, each alone ({METHOD_LABELS[meta['robustness_method']]}, "
        f"{meta['condition_runs']} runs × {meta['leaves']} leaves per cell, the default's first "
        f"{meta['condition_runs']} runs' seeds)",
        "",
        "| Speed (mm/s) | Condition | Effective | Effective rate | Default, same runs | Points lost | "
        f"Perfect controller through the jolts ({ROBUSTNESS_SETTLE:g} s to re-converge): condition / default | "
        "Its points lost | Converge mean (s) | Reasons of the ineffective |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in cells:
        band = tuple(float(v) for v in c["band"].split("-"))
        why = ", ".join(f"{k}: {v}" for k, v in c["reasons"].items()) or "–"
        cj, dj = c.get("ceiling_jolts"), c.get("default_ceiling_jolts")
        perfect = f"{cj}/{c['leaves']} / {dj}/{c['default_leaves']}" if cj is not None and dj is not None else "–"
        lines.append(
            f"| {band_mm(band)} | {c['condition']} | {c['effective']}/{c['leaves']} | "
            f"{_f(c['effective_rate'], '.1f', ' %')} | {_f(c['default_rate'], '.1f', ' %')} | "
            f"{_f(c['points_lost'], '+.1f')} | {perfect} | {_f(c.get('ceiling_points_lost', math.nan), '+.1f')} | "
            f"{_f(c['mean_converge'], '.2f')} | {why} |"
        )
    return "\n".join(lines) + "\n"


def write_csv(rows, path: Path, fields=CSV_FIELDS) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        for r in rows:
            w.writerow(
                {
                    k: (
                        f"{r[k]:.5f}"
                        if isinstance(r[k], float)
                        and k
                        in ("horizontal", "height", "converge_time", "view_to_spray", "view_error_px", "view_bound")
                        else r[k]
                    )
                    for k in fields
                }
            )


def _sort_key(r):
    return (r["method"], r["band"], r["run"], r["leaf_id"])


# ---------------------------------------------------------------------------------------------------- main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="spray_benchmark", description=__doc__.split("\n")[0])
    ap.add_argument(
        "--methods",
        type=_arg_type(parse_methods),
        default=list(METHODS),
        help=f"comma-separated, of {','.join(KNOWN_METHODS)} (default: {','.join(METHODS)})",
    )
    ap.add_argument(
        "--bands",
        type=_arg_type(parse_bands),
        default=list(DEFAULT_BANDS),
        help="speed bands in m/s, e.g. 0.10-0.15,0.25-0.30 (default: the paper's two + 0.40-0.50, 0.70-0.80)",
    )
    ap.add_argument("--runs", type=int, default=10, help="runs per cell (default 10)")
    ap.add_argument("--leaves", type=int, default=10, help="leaves per run (default 10)")
    ap.add_argument("--seed", type=int, default=0, help="base seed")
    ap.add_argument("--scenario", default="", help="scenario YAML (default: the simulator's default scenario)")
    ap.add_argument("--out", default="out/bench", help="output folder (default out/bench)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes (default 2)")
    ap.add_argument("--no-plots", action="store_true")
    add_override_argument(
        ap,
        "override the graph as the launcher does, e.g. planner.servo_gain=12 (the method comes "
        "from --methods); repeatable",
    )
    ap.add_argument("--graph", default="", help="graph file (default: spray_launch's spray_run.yaml)")
    ap.add_argument(
        "--conditions",
        default=",".join(ROBUSTNESS),
        help=f"harder conditions for the robustness table, comma-separated of {', '.join(CONDITIONS)} ('' for "
        f"none; default: {', '.join(ROBUSTNESS)})",
    )
    ap.add_argument(
        "--condition-bands",
        type=_arg_type(parse_bands),
        default=None,
        help="speed bands of the robustness table, among --bands (default: those of 0.10-0.15,0.25-0.30 in --bands)",
    )
    ap.add_argument(
        "--condition-runs", type=int, default=None, help="runs per robustness cell (default 5, at most --runs)"
    )
    a = ap.parse_args(argv)
    if a.runs < 1 or a.leaves < 1 or a.jobs < 1:
        ap.error("--runs, --leaves and --jobs must be >= 1")
    conditions = [x.strip() for x in a.conditions.split(",") if x.strip()]
    unknown = [x for x in conditions if x not in CONDITIONS]
    if unknown:
        ap.error(f"--conditions: unknown {', '.join(unknown)} (known: {', '.join(CONDITIONS)})")
    if a.condition_runs is None:
        a.condition_runs = min(5, a.runs)
    if a.condition_bands is None:
        a.condition_bands = [b for b in ROBUSTNESS_BANDS if b in map(tuple, a.bands)]
        if not a.condition_bands:
            conditions = []  # none of the robustness bands asked for: no robustness table
    robustness_method = "potential_field" if "potential_field" in a.methods else a.methods[0]
    if conditions and not 1 <= a.condition_runs <= a.runs:
        ap.error("--condition-runs must be within 1..--runs (the default's runs are its reference)")
    if conditions and not set(map(tuple, a.condition_bands)) <= set(map(tuple, a.bands)):
        ap.error("--condition-bands must be among --bands (the default's cells are their reference)")
    if a.scenario and not Path(a.scenario).is_file():
        ap.error(f"--scenario {a.scenario}: no such file")
    from . import configuration

    try:  # once, here: the workers get the resolved configurations (and a bad override fails before any run)
        configs = {
            (m, DEFAULT_CONDITION): configuration.resolve([*a.overrides, f"method={m}"], a.graph or None)
            for m in a.methods
        }
        for name in conditions:
            configs[(robustness_method, name)] = configuration.resolve(
                [*a.overrides, *CONDITIONS[name][1], f"method={robustness_method}"], a.graph or None
            )
    except ValueError as exc:  # LaunchError, ConfigError
        ap.error(f"invalid configuration: {exc}")
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)

    specs = make_specs(a.methods, a.bands, a.runs, a.leaves, a.seed, a.scenario, trace=not a.no_plots)
    for name in conditions:
        specs += [
            replace(s, condition=name, extra_scenario=CONDITIONS[name][0])
            for s in make_specs(
                [robustness_method], a.condition_bands, a.condition_runs, a.leaves, a.seed, a.scenario, trace=False
            )
        ]
    # Longest runs (slowest speeds) first, so the last runs to finish are short ones.
    order = sorted(specs, key=lambda s: s.speed)
    total = len(specs)
    run_length = expected_run_length(a.leaves)
    print(
        f"spray benchmark: {len(a.methods)} methods × {len(a.bands)} bands × {a.runs} runs × {a.leaves} leaves, "
        f"{len(conditions)} conditions × {len(a.condition_bands)} bands × {a.condition_runs} runs "
        f"= {total} runs, {a.jobs} jobs; about {sum(estimated_sim_time(s, run_length) for s in specs):.0f} s of "
        f"sim time (rough: {run_length:.1f} m per run)",
        flush=True,
    )

    rows, results, done_sim, t0 = [], [], 0.0, time.perf_counter()
    tally: dict = {}
    lengths = []
    pending = list(order)

    def on_result(r):
        nonlocal done_sim
        s = RunSpec(**{**r["spec"], "band": tuple(r["spec"]["band"])})
        pending.remove(
            next(p for p in pending if (p.method, p.band, p.run, p.condition) == (s.method, s.band, s.run, s.condition))
        )
        results.append(r)
        rows.extend(r["rows"])
        done_sim += r["sim_time"]
        lengths.append(s.speed * (r["sim_time"] - START_RAMP / 2))
        key = (s.method, band_label(s.band), s.condition)
        e, n = tally.get(key, (0, 0))
        eff = sum(x["effective"] for x in r["rows"])
        tally[key] = (e + eff, n + len(r["rows"]))
        elapsed = time.perf_counter() - t0
        left_sim = sum(estimated_sim_time(p, float(np.mean(lengths))) for p in pending)
        eta = elapsed / done_sim * left_sim
        e, n = tally[key]
        print(
            f"[{len(results):>3}/{total}] {s.method:<15} {band_label(s.band)} "
            f"{'' if s.condition == DEFAULT_CONDITION else s.condition + ' '}run {s.run:>2} seed {s.seed:>10} "
            f"v={s.speed:.3f} m/s: {eff}/{len(r['rows'])} effective, sim {r['sim_time']:.1f} s in "
            f"{r['wall_time']:.1f} s ({r['cpu_time']:.1f} s CPU) | cell {e}/{n} ({100 * e / n:.0f} %) | "
            f"{elapsed:.0f} s elapsed, "
            f"~{eta:.0f} s left",
            flush=True,
        )

    run_all([(s, configs[(s.method, s.condition)]) for s in order], a.jobs, on_result)
    wall = time.perf_counter() - t0

    rows.sort(key=_sort_key)
    cells = summarize_cells(rows, a.methods, a.bands, results)
    robust = robustness_cells(rows, robustness_method, conditions, a.condition_bands, a.condition_runs, results)
    meta = {
        "runs": a.runs,
        "leaves": a.leaves,
        "seed": a.seed,
        "scenario": a.scenario,
        "jobs": a.jobs,
        "total_runs": total,
        "wall_time": wall,
        "sim_time": done_sim,
        "worker_wall_time": sum(r["wall_time"] for r in results),
        "cpu_time": sum(r["cpu_time"] for r in results),
        "command": "python -m spray_eval.benchmark " + " ".join(sys.argv[1:] if argv is None else argv),
        "overrides": list(a.overrides),
        "settings": {f"{m}/{cond}": c.values() for (m, cond), c in configs.items()},
        "conditions": {
            name: {"scenario": CONDITIONS[name][0], "graph": list(CONDITIONS[name][1])} for name in conditions
        },
        "condition_runs": a.condition_runs,
        "robustness_method": robustness_method,
    }
    md = markdown(cells, meta) + (robustness_markdown(robust, meta) if robust else "")
    (out / "table.md").write_text(md)
    write_csv(rows, out / "leaves.csv")
    with open(out / "summary.json", "w") as f:
        json.dump({"meta": meta, "cells": cells, "robustness": robust}, f, indent=1, default=float)
    print()
    print(md)
    if not a.no_plots:
        from . import bench_plots

        traces = [r for r in results if r.get("trace")]
        paths = [bench_plots.plot_rates(cells, PAPER, out / "effective_rate.png")]
        for r in traces:
            paths.append(bench_plots.plot_trace(r, out / f"trace_{r['spec']['method']}.png"))
            paths.append(bench_plots.plot_image_paths(r, out / f"image_path_{r['spec']['method']}.png"))
        print("plots: " + ", ".join(str(p) for p in paths))
    print(
        f"wrote {out / 'table.md'}, {out / 'leaves.csv'}, {out / 'summary.json'}; {total} runs in {wall:.0f} s "
        f"wall ({meta['worker_wall_time']:.0f} s wall / {meta['cpu_time']:.0f} s CPU in the runs, "
        f"{done_sim:.0f} s sim, "
        f"{os.cpu_count()} cores)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
