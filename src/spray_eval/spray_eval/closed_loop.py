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
from spray_planner.crop_scheduler import CropScheduler, SchedulerArm, SeenCrop, stretch_from_window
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


@dataclass
class _ArmLoop:
    """One arm's chain in the loop: the planner's task, the moment extractor's tracker, the driver, its valve."""

    index: int
    name: str
    robot_arm: ArmOnRobot
    task: SprayTask
    tracker: object
    driver: VelocityDriver
    valve: NozzleValve
    watch: ConstraintWatch

    def hand_frame(self, sim: Simulation, t: float, t_ns: int, rect: Rectifier, v_platform):
        """This arm's hand frame through its chain, as the nodes run it: the moment extractor's features, the
        planner's step, the driver's joint command and the nozzle back into the simulator. (decision, observation)."""
        task, driver = self.task, self.driver
        r = self.tracker.process(rect.rectify(sim.render("hand", arm=self.index)))
        obs = None
        if r.features is not None:
            obs = FeatureObservation(t, int(r.status), r.features.vector(), float(r.enclosing_diameter))
        elif r.status is not None:
            obs = FeatureObservation(t, int(r.status), np.zeros(3), 0.0)
        _, q, qd = sim.joint_state(self.index)
        J = self.robot_arm.arm.reduced_camera_jacobian(q, reference="camera")
        if driver.delay is not None and driver.delay.measured:  # as the planner node: the frame -> command
            task.measured_latency = driver.effect_delay()[0]  # time (0 in lockstep) + the driver's delay
        d = task.step(t, obs, q, v_platform, (J @ qd)[:3])
        self.watch.frame(
            d.state in ("TARGET", "SPRAY"),
            obs is not None and obs.status == STATUS_OK,
            self.robot_arm.arm.limit_margins(q)[:3],
        )
        twist6 = np.zeros(6)
        twist6[:3] = d.twist[:3]
        driver.set_twist(t, twist6, stamp_ns=t_ns)
        effective = sim.push_command(t_ns, driver.step(t).qd, arm=self.index)
        self.valve.command(bool(d.nozzle_open), effective)
        return d, obs


def _arm_loops(sim: Simulation, scenario: Scenario, configs: NodeConfigs, simulator: SimulatorConfig) -> list:
    """Each arm's chain, built as its nodes build theirs: the planner's geometry file (its `robot_geometry`, the arm
    of its namespace), not the scenario's mount: they agree unless one is edited."""
    planner = configs.planner
    geometry = RobotGeometry.load(planner.robot_geometry or None)
    names = [a.name for a in sim.arms]
    if list(geometry.arm_names) != names:
        raise ValueError(
            f"the planner's robot file has the arms {list(geometry.arm_names)}, the simulator's {names}: "
            "give both the same robot_geometry"
        )
    hand_cam = scenario.hand.camera
    pf = planner.field_params(hand_cam)
    loops = []
    for k, name in enumerate(names):
        robot_arm = ArmOnRobot(ArmModel(), geometry.arm(name).base_from_arm)
        task = SprayTask(
            planner.task,
            robot_arm,
            hand_cam,
            pf,
            tool_yaw=robot_arm.tool_yaw_in_arm(scenario.arms[k].initial_q),
            pose=spray_pose_from_file(planner.taught_s_star_file),  # the planner node's, from the same parameter
        )
        loops.append(
            _ArmLoop(
                k,
                name,
                robot_arm,
                task,
                configs.moment_extractor.tracker(),
                VelocityDriver(configs.velocity_driver.driver, robot_arm.arm),
                NozzleValve(simulator.nozzle_timeout),
                ConstraintWatch(pf.joint_band),
            )
        )
    return loops


def _scheduler(arms: list, configs: NodeConfigs) -> CropScheduler:
    """The crop scheduler's core as its node builds it: each arm's stretch from its kinematics (the node's joint
    margin and default diameter, the spray height of the taught pose), the node's settings."""
    cs = configs.crop_scheduler
    return CropScheduler(
        [
            SchedulerArm(
                a.name,
                stretch_from_window(
                    a.robot_arm.base_from_arm, cs.joint_margin, a.task.memory.height_factor, cs.default_diameter
                ),
                cs.schedule.arm_accel,
                cs.schedule.arm_speed,
            )
            for a in arms
        ],
        cs.schedule,
    )


def _share_crops(arms: list, scheduler, crops: list, t: float, speed: float | None, last: dict) -> None:
    """The scene camera's crops to the planners: all to the one arm, or, as the scheduler node, each arm its whole
    share: the crops in view as seen, the others (`last`: each crop's last sighting) predicted to now."""
    if scheduler is None:
        arms[0].task.update_crops(crops, t)
        return
    scheduler.update(t, [SeenCrop(int(i), *map(float, p), float(d)) for i, p, d in crops], speed)
    now = {int(c[0]): c for c in crops}
    last.update(now)
    for a in arms:
        share = [
            now[c] if c in now else (c, scheduler.position_at(c, t), last[c][2])
            for c in scheduler.assigned(a.name)
            if c in now or c in last
        ]
        a.task.update_crops(share, t, complete=True)  # a crop that left the share went to another arm


def _record_event(a: _ArmLoop, event, t: float, sim: Simulation, v_platform, crop_to_leaf: dict, scheduler) -> tuple:
    """A decision of an arm's task for the run's record (t, state, crop, leaf, reason, arm); the crop's leaf from the
    truth the first time a decision names it; the scheduler told, as the node is by the arm's task state."""
    state, reason, crop_id = event
    if crop_id >= 0 and crop_id not in crop_to_leaf and crop_id in a.task.crops:
        p_world = sim.world_from_base() @ np.append(a.task.crops[crop_id].predicted(t, v_platform), 1)
        crop_to_leaf[crop_id] = min(
            sim.leaves, key=lambda lf: np.linalg.norm(lf.leaf.position[:2] - p_world[:2])
        ).leaf_id
    if scheduler is not None:
        scheduler.report(a.name, t, state, crop_id, reason)
    return (round(t, 4), state, crop_id, crop_to_leaf.get(crop_id, -1), reason, a.name)


def run(cfg: LoopConfig | None = None, configs: NodeConfigs | None = None, progress=None) -> LoopResult:
    """One closed-loop run of `cfg`'s scenario with the nodes' configurations (default: the shipped graph's).

    Several arms (the robot file of `robot_geometry`): one chain per arm, the scene camera's crops shared out by
    the crop scheduler's core (`spray_planner.crop_scheduler`) as the graph's scheduler node does."""
    cfg = cfg or LoopConfig()
    configs = configs or configuration.resolve()
    simulator, scenario = loop_scenario(cfg, configs.simulator)
    sim = Simulation(scenario, simulator.sim)
    arms = _arm_loops(sim, scenario, configs, simulator)
    scheduler = _scheduler(arms, configs) if len(arms) > 1 else None
    localizer = configs.scene_localizer.localizer(scenario.scene.camera)
    # a distorting lens in the scenario: its images rectified as the perception nodes do (identity otherwise)
    hand_rect, scene_rect = (Rectifier(c.lens or LensModel(c.camera)) for c in (scenario.hand, scenario.scene))
    spray_duration = configs.evaluator.spray_duration
    evaluator = SprayEvaluator(
        [(lf.leaf_id, lf.diameter, lf.desired_nozzle_height) for lf in sim.leaves], spray_duration
    )
    v_platform = np.zeros(3)
    image_path: list = []
    events, crop_to_leaf, last_sighting = [], {}, {}
    frames, t_wall = 0, time.perf_counter()
    while sim.finished() is None:
        t_ns, due = sim.advance()
        t = t_ns * 1e-9
        for a in arms:
            sim.arms[a.index].nozzle_open = a.valve.update(t_ns)
        if "joint_state" in due:
            for a in arms:
                _, q_js, qd_js = sim.joint_state(a.index)
                a.driver.set_joint_state(t, q_js, stamp=t, qd=qd_js)  # as the driver node takes /joint_states
        if "scene" in due and simulator.sim.publish_scene_camera:
            res = localizer.process(scene_rect.rectify(sim.render("scene")), t)
            crops = [(c.track_id, c.position, c.diameter) for c in res.crops]
            if res.velocity.valid:
                v_platform = np.array([res.velocity.velocity[0], res.velocity.velocity[1], 0.0])
            speed = float(v_platform[0]) if res.velocity.valid else None
            _share_crops(arms, scheduler, crops, t, speed, last_sighting)
        if "hand" in due:
            frames += 1
        for a in arms if "hand" in due else ():
            d, obs = a.hand_frame(sim, t, t_ns, hand_rect, v_platform)
            if a.index == 0 and d.s_star is not None and obs is not None and obs.enclosing_diameter > 0:
                image_path.append((round(t, 4), d.state, d.crop_id, *map(float, obs.s[:2]), *map(float, d.s_star[:2])))
            for event in d.events:
                events.append(_record_event(a, event, t, sim, v_platform, crop_to_leaf, scheduler))
                if progress:
                    state, reason, crop_id = event
                    progress(f"t={t:6.2f} s  {a.name + ' ' if a.name else ''}{state:<11} crop {crop_id:>3}  {reason}")
        if "truth" in due:
            for k, arm in enumerate(sim.arms):
                st = sim.spray(k)
                distance = st.relative_distance if st.valid else np.inf
                evaluator.sample(t, arm.nozzle_open, st.leaf_id, distance, st.relative_height_error, nozzle=k)
    reasons = {}
    outcomes = [(crop_to_leaf.get(c), outcome) for a in arms for c, outcome, _ in a.task.outcomes]
    sprayed = {leaf for leaf, outcome in outcomes if outcome == "sprayed"}
    for leaf, outcome in outcomes:  # a leaf one arm missed and another sprayed (re-assigned) has no reason
        if leaf is not None and outcome != "sprayed" and leaf not in sprayed:
            reasons.setdefault(leaf, outcome)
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
            "fov_losses": sum(a.watch.fov_losses for a in arms),
            "joint_approaches": sum(a.watch.joint_approaches for a in arms),
            "min_joint_margin": min(a.watch.min_joint_margin for a in arms),
            "hard_stop_hits": sum(arm.dynamics.limit_hits for arm in sim.arms),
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
