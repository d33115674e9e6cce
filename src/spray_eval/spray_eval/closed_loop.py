"""The spray run closed in one process, without ROS: the same cores the nodes run, wired in lockstep.

simulator core (spray_sim.Simulation) -> rendered images -> perception cores (TargetTracker, CropLocalizer)
-> spray task and servo (spray_planner) -> driver core (spray_arm_driver) -> joint commands back into the
simulator, with the latency model of the lockstep mode (a command takes effect one frame period + 10 ms after the
exposure of the frame it answers). What the ROS graph adds on top (transport, processes) is exercised by the
node-level tests and the main job; this loop is for fast, deterministic studies of the algorithms and their
tuning (`python -m spray_eval.closed_loop --help`).

Its values are the graph's: every core is built from the typed configuration of the node it stands in for, as
`configuration.resolve` builds it from the shipped graph file with the launcher's `--set` overrides (the nodes
declare their parameters from the same classes; tests/integration/test_configuration.py compares them). Its own
input is only the scenario of the run (`LoopConfig`: seed, scenario file, nested scenario overrides such as the
row's number of leaves and the speed profile), which spray_run gives the graph's simulator the same way (its seed
and num_leaves parameters, a scenario file).

    scripts/run.sh python -m spray_eval.closed_loop --seed 1 --leaves 6 --speed 0.275 --set planner.servo_gain=12
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from spray_arm_driver.velocity_filter import VelocityDriver
from spray_core.arm_model import ArmModel
from spray_core.features import STATUS_OK
from spray_core.lens import LensModel, Rectifier
from spray_core.methods import METHODS
from spray_core.robot import RobotGeometry
from spray_launch.cli import add_override_argument
from spray_planner.arm_bridge import ArmOnRobot
from spray_planner.spray_task import FeatureObservation, SprayTask
from spray_planner.teach import spray_pose_from_file
from spray_sim.config import SimulatorConfig
from spray_sim.nozzle import NozzleValve
from spray_sim.scenario import Scenario
from spray_sim.simulation import Simulation

from . import configuration
from .configuration import NodeConfigs
from .metrics import ConstraintWatch, SprayEvaluator, summarize


@dataclass
class LoopConfig:
    """The scenario of one run; every other value comes from the graph (`configuration.resolve`)."""

    seed: int | None = None  # None: the simulator's `seed` parameter
    scenario: str = ""  # scenario YAML, "": the simulator's `scenario_file` parameter
    overrides: dict = field(default_factory=dict)  # nested scenario overrides, merged last (row.num_leaves, ...)


def loop_scenario(cfg: LoopConfig, simulator: SimulatorConfig) -> tuple[SimulatorConfig, Scenario]:
    """The simulator configuration of the run (its seed and scenario file replaced by the LoopConfig's, when
    given) and the scenario it runs, as the simulator node would load it."""
    changes = {k: v for k, v in (("seed", cfg.seed), ("scenario_file", cfg.scenario or None)) if v is not None}
    simulator = replace(simulator, **changes) if changes else simulator
    return simulator, simulator.scenario(cfg.overrides)


@dataclass
class LoopResult:
    summary: dict
    leaves: list
    events: list
    sim_time: float
    wall_time: float
    frames: int
    # per hand frame while a crop is targeted or sprayed: (t, state, leaf id, xg, yg, xg*, yg*) (image space, px)
    image_path: list = field(default_factory=list)
    settings: dict = field(default_factory=dict)  # node -> {parameter: value} it ran with, and the overrides
    constraints: dict = field(default_factory=dict)  # ConstraintWatch's counts, and the arm's hard-stop hits


def run(cfg: LoopConfig | None = None, configs: NodeConfigs | None = None, progress=None) -> LoopResult:
    """One closed-loop run of `cfg`'s scenario with the nodes' configurations (default: the shipped graph's)."""
    cfg = cfg or LoopConfig()
    configs = configs or configuration.resolve()
    simulator, scenario = loop_scenario(cfg, configs.simulator)
    sim = Simulation(scenario, simulator.sim)
    hand_cam = scenario.hand.camera
    planner = configs.planner
    # the planner's own geometry file (as the node), not the scenario's mount: they agree unless one is edited
    robot_arm = ArmOnRobot(ArmModel(), RobotGeometry.load(planner.robot_geometry or None).base_from_arm)
    pf = planner.field_params(hand_cam)
    tcfg = planner.task
    q0 = scenario.initial_q
    task = SprayTask(
        tcfg,
        robot_arm,
        hand_cam,
        pf,
        tool_yaw=robot_arm.tool_yaw_in_arm(q0),
        pose=spray_pose_from_file(planner.taught_s_star_file),  # the planner node's, from the same parameter
    )
    tracker = configs.moment_extractor.tracker()
    localizer = configs.scene_localizer.localizer(scenario.scene.camera)
    # a distorting lens in the scenario: its images rectified as the perception nodes do (identity otherwise)
    hand_rect, scene_rect = (Rectifier(c.lens or LensModel(c.camera)) for c in (scenario.hand, scenario.scene))
    spray_duration = configs.evaluator.spray_duration
    evaluator = SprayEvaluator(
        [(lf.leaf_id, lf.diameter, lf.desired_nozzle_height) for lf in sim.leaves], spray_duration
    )
    watch = ConstraintWatch(pf.joint_band)
    driver = VelocityDriver(configs.velocity_driver.driver, robot_arm.arm)
    v_platform = np.zeros(3)
    image_path: list = []
    valve = NozzleValve(simulator.nozzle_timeout)
    events, crop_to_leaf = [], {}
    frames, t_wall = 0, time.perf_counter()
    while sim.finished() is None:
        t_ns, due = sim.advance()
        t = t_ns * 1e-9
        sim.nozzle_open = valve.update(t_ns)
        if "joint_state" in due:
            _, q_js, qd_js = sim.joint_state()
            driver.set_joint_state(t, q_js, stamp=t, qd=qd_js)  # as the driver node takes /joint_states
        if "scene" in due and simulator.sim.publish_scene_camera:
            res = localizer.process(scene_rect.rectify(sim.render("scene")), t)
            task.update_crops([(c.track_id, c.position, c.diameter) for c in res.crops], t)
            if res.velocity.valid:
                v_platform = np.array([res.velocity.velocity[0], res.velocity.velocity[1], 0.0])
        if "hand" in due:
            frames += 1
            r = tracker.process(hand_rect.rectify(sim.render("hand")))
            obs = None
            if r.features is not None:
                obs = FeatureObservation(t, int(r.status), r.features.vector(), float(r.enclosing_diameter))
            elif r.status is not None:
                obs = FeatureObservation(t, int(r.status), np.zeros(3), 0.0)
            _, q, qd = sim.joint_state()
            J = robot_arm.arm.reduced_camera_jacobian(q, reference="camera")
            if driver.delay is not None and driver.delay.measured:  # as the planner node: the frame -> command
                task.measured_latency = driver.effect_delay()[0]  # time (0 in lockstep) + the driver's delay
            d = task.step(t, obs, q, v_platform, (J @ qd)[:3])
            watch.frame(
                d.state in ("TARGET", "SPRAY"),
                obs is not None and obs.status == STATUS_OK,
                robot_arm.arm.limit_margins(q)[:3],
            )
            if d.s_star is not None and obs is not None and obs.enclosing_diameter > 0:
                image_path.append((round(t, 4), d.state, d.crop_id, *map(float, obs.s[:2]), *map(float, d.s_star[:2])))
            for state, reason, crop_id in d.events:
                if crop_id >= 0 and crop_id not in crop_to_leaf and crop_id in task.crops:
                    p_world = sim.world_from_base() @ np.append(task.crops[crop_id].predicted(t, v_platform), 1)
                    crop_to_leaf[crop_id] = min(
                        sim.leaves, key=lambda lf: np.linalg.norm(lf.leaf.position[:2] - p_world[:2])
                    ).leaf_id
                events.append((round(t, 4), state, crop_id, crop_to_leaf.get(crop_id, -1), reason))
                if progress:
                    progress(f"t={t:6.2f} s  {state:<11} crop {crop_id:>3}  {reason}")
            twist6 = np.zeros(6)
            twist6[:3] = d.twist[:3]
            driver.set_twist(t, twist6, stamp_ns=t_ns)
            effective = sim.push_command(t_ns, driver.step(t).qd)
            valve.command(bool(d.nozzle_open), effective)
        if "truth" in due:
            st = sim.spray()
            evaluator.sample(
                t, sim.nozzle_open, st.leaf_id, st.relative_distance if st.valid else np.inf, st.relative_height_error
            )
    reasons = {}
    for crop_id, outcome, _ in task.outcomes:
        leaf = crop_to_leaf.get(crop_id)
        if leaf is not None and outcome != "sprayed":
            reasons[leaf] = outcome
    results = evaluator.results(reasons)
    image_path = [(t, state, crop_to_leaf.get(c, -1), *rest) for t, state, c, *rest in image_path]
    return LoopResult(
        summarize(results, spray_duration),
        [asdict(r) for r in results],
        events,
        sim.t,
        time.perf_counter() - t_wall,
        frames,
        image_path,
        {**replace(configs, simulator=simulator).values(), "overrides": list(configs.overrides)},
        {
            "fov_losses": watch.fov_losses,
            "joint_approaches": watch.joint_approaches,
            "min_joint_margin": watch.min_joint_margin,
            "hard_stop_hits": sim.arm.limit_hits,
        },
    )


def scenario_overrides(leaves: int = 0, speed: float = 0.0, no_jolts: bool = False) -> dict:
    """Nested scenario overrides of the command line: the row's number of leaves, a constant speed, no jolts."""
    over: dict = {}
    if leaves:
        over.setdefault("row", {})["num_leaves"] = leaves
    if speed:
        over.setdefault("platform", {})["speed_profile"] = {"type": "constant", "speed": speed}
    if no_jolts:
        over.setdefault("platform", {}).setdefault("jolts", {})["enabled"] = False
    return over


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--method", choices=METHODS, help="the same as --set method=...")
    ap.add_argument("--seed", type=int, default=None, help="scenario seed (default: the simulator's parameter)")
    ap.add_argument("--scenario", default="", help="scenario YAML (default: the simulator's scenario_file)")
    ap.add_argument("--leaves", type=int, default=0, help="override the row's number of leaves")
    ap.add_argument("--speed", type=float, default=0.0, help="constant platform speed, m/s (0: the scenario's)")
    ap.add_argument("--no-jolts", action="store_true")
    add_override_argument(
        ap,
        "override the graph as the launcher does: a setting (method=baseline), a node parameter "
        "(planner.servo_gain=12, scene_localizer.segmentation.scale=1); repeatable",
    )
    ap.add_argument("--graph", default="", help="graph file (default: spray_launch's spray_run.yaml)")
    ap.add_argument("--json", default="")
    ap.add_argument("-v", "--verbose", action="store_true")
    a = ap.parse_args(argv)
    overrides = ([f"method={a.method}"] if a.method else []) + list(a.overrides)
    try:
        configs = configuration.resolve(overrides, a.graph or None)
    except ValueError as exc:  # LaunchError, ConfigError: a bad override, file or value; nothing ran
        print(f"closed_loop: invalid configuration: {exc}", file=sys.stderr)
        return 2
    loop = LoopConfig(seed=a.seed, scenario=a.scenario, overrides=scenario_overrides(a.leaves, a.speed, a.no_jolts))
    res = run(loop, configs, progress=print if a.verbose else None)
    for leaf in res.leaves:
        ok = leaf["samples"] > 0 and not leaf["reason"]
        print(
            f"leaf {leaf['leaf_id']:>2}: {'effective  ' if ok else 'INEFFECTIVE'} sprayed {leaf['spray_time']:.2f} s,"
            f" horizontal {leaf['max_horizontal']:.3f} d, height {leaf['max_height']:.3%} h  {leaf['reason']}"
        )
    s = res.summary
    method = configs.planner.task.method
    print(
        f"{method}: {s['effective']}/{s['leaves']} effective ({s['effective_rate']:.0%}); sim {res.sim_time:.1f} s"
        f" in {res.wall_time:.1f} s wall ({res.sim_time / res.wall_time:.1f}x), {res.frames} frames"
        + (f"; --set {' '.join(configs.overrides)}" if configs.overrides else "")
    )
    if a.json:
        with open(a.json, "w") as f:
            json.dump(asdict(res), f, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
