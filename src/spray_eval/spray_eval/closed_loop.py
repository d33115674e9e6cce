"""The spray run closed in one process, without ROS: the same cores the nodes run, wired in lockstep.

simulator core (spray_sim.Simulation) -> rendered images -> perception cores (TargetTracker, CropLocalizer)
-> spray task and servo (spray_planner) -> driver core (spray_arm_driver) -> joint commands back into the
simulator, with the latency model of the lockstep mode (a command takes effect one frame period + 10 ms after the
exposure of the frame it answers). What the ROS graph adds on top (transport, processes) is exercised by the
node-level tests and the main job; this loop is for fast, deterministic studies of the algorithms and their
tuning (`python -m spray_eval.closed_loop --help`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from spray_arm_driver.velocity_filter import DriverConfig, VelocityDriver
from spray_core.arm_model import ArmModel
from spray_perception.blob_tracking import TargetTracker
from spray_perception.crop_localization import CropLocalizer
from spray_planner.arm_bridge import ArmOnRobot
from spray_planner.potential_field import PotentialFieldParams
from spray_planner.spray_task import FeatureObservation, SprayTask, TaskConfig
from spray_sim.nozzle import NozzleValve
from spray_sim.scenario import load_scenario
from spray_sim.simulation import SimConfig, Simulation

from .metrics import SprayEvaluator, summarize


@dataclass
class LoopConfig:
    method: str = "potential_field"
    seed: int = 0
    scenario: str = ""  # YAML path, "" = the simulator's default
    overrides: dict = field(default_factory=dict)  # nested scenario overrides
    canopy_height: float = 0.125  # m, the scene localizer's canopy plane
    fov_margin: float = 60.0  # px
    fov_band: float = 60.0  # px
    joint_band: float = 0.1  # rad: the arm's shell is thin, the paper's 0.3 rad band would cover most of it
    truth_rate: float = 100.0  # Hz, evaluation samples
    max_sim_time: float = 0.0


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


def run(cfg: LoopConfig, task_config: TaskConfig | None = None, progress=None) -> LoopResult:
    scenario = load_scenario(cfg.scenario or None, cfg.seed, cfg.overrides)
    sim = Simulation(scenario, SimConfig(truth_rate=cfg.truth_rate, max_sim_time=cfg.max_sim_time))
    hand_cam = scenario.hand.camera
    period = 1.0 / scenario.hand.rate
    robot_arm = ArmOnRobot(ArmModel(), scenario.base_from_arm)
    pf = PotentialFieldParams(visual_period=period, dof=3, fov_band=cfg.fov_band, joint_band=cfg.joint_band,
                              fov_region=(cfg.fov_margin, hand_cam.width - 1 - cfg.fov_margin,
                                          cfg.fov_margin, hand_cam.height - 1 - cfg.fov_margin))
    tcfg = task_config or TaskConfig()
    tcfg.method = cfg.method
    q0 = scenario.initial_q
    task = SprayTask(tcfg, robot_arm, hand_cam, pf, tool_yaw=robot_arm.tool_yaw_in_arm(q0))
    tracker = TargetTracker(use_roi=True)
    localizer = CropLocalizer(scenario.scene.camera, scenario.scene.base_from_camera, cfg.canopy_height)
    evaluator = SprayEvaluator([(lf.leaf_id, lf.diameter, lf.desired_nozzle_height) for lf in sim.leaves],
                               tcfg.spray_duration)
    driver = VelocityDriver(DriverConfig(command_timeout=2.5 * period), robot_arm.arm)
    v_platform = np.zeros(3)
    image_path: list = []
    valve = NozzleValve()  # the simulator node's default nozzle_timeout
    events, crop_to_leaf = [], {}
    frames, t_wall = 0, time.perf_counter()
    while sim.finished() is None:
        t_ns, due = sim.advance()
        t = t_ns * 1e-9
        sim.nozzle_open = valve.update(t_ns)
        if "joint_state" in due:
            _, q_js, qd_js = sim.joint_state()
            driver.set_joint_state(t, q_js, stamp=t, qd=qd_js)  # as the driver node takes /joint_states
        if "scene" in due:
            res = localizer.process(sim.render("scene"), t)
            task.update_crops([(c.track_id, c.position, c.diameter) for c in res.crops], t)
            if res.velocity.valid:
                v_platform = np.array([res.velocity.velocity[0], res.velocity.velocity[1], 0.0])
        if "hand" in due:
            frames += 1
            r = tracker.process(sim.render("hand"))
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
            if d.s_star is not None and obs is not None and obs.enclosing_diameter > 0:
                image_path.append((round(t, 4), d.state, d.crop_id, *map(float, obs.s[:2]), *map(float, d.s_star[:2])))
            for state, reason, crop_id in d.events:
                if crop_id >= 0 and crop_id not in crop_to_leaf and crop_id in task.crops:
                    p_world = sim.world_from_base() @ np.append(task.crops[crop_id].predicted(t, v_platform), 1)
                    crop_to_leaf[crop_id] = min(sim.leaves, key=lambda lf: np.linalg.norm(
                        lf.leaf.position[:2] - p_world[:2])).leaf_id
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
            evaluator.sample(t, sim.nozzle_open, st.leaf_id, st.relative_distance if st.valid else np.inf,
                             st.relative_height_error)
    reasons = {}
    for crop_id, outcome, _ in task.outcomes:
        leaf = crop_to_leaf.get(crop_id)
        if leaf is not None and outcome != "sprayed":
            reasons[leaf] = outcome
    results = evaluator.results(reasons)
    image_path = [(t, state, crop_to_leaf.get(c, -1), *rest) for t, state, c, *rest in image_path]
    return LoopResult(summarize(results, tcfg.spray_duration), [asdict(r) for r in results], events, sim.t,
                      time.perf_counter() - t_wall, frames, image_path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--method", default="potential_field", choices=("potential_field", "baseline"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--scenario", default="")
    ap.add_argument("--leaves", type=int, default=0, help="override the row's number of leaves")
    ap.add_argument("--speed", type=float, default=0.0, help="constant platform speed, m/s (0: the scenario's)")
    ap.add_argument("--no-jolts", action="store_true")
    ap.add_argument("--gain", type=float, default=0.0, help="servo gain λ, 1/s (0: the task's default)")
    ap.add_argument("--json", default="")
    ap.add_argument("-v", "--verbose", action="store_true")
    a = ap.parse_args(argv)
    over: dict = {}
    if a.leaves:
        over.setdefault("row", {})["num_leaves"] = a.leaves
    if a.speed:
        over.setdefault("platform", {})["speed_profile"] = {"type": "constant", "speed": a.speed}
    if a.no_jolts:
        over.setdefault("platform", {}).setdefault("jolts", {})["enabled"] = False
    task = TaskConfig()
    if a.gain:
        task.servo_gain = a.gain
    res = run(LoopConfig(method=a.method, seed=a.seed, scenario=a.scenario, overrides=over), task,
              progress=print if a.verbose else None)
    for leaf in res.leaves:
        ok = leaf["samples"] > 0 and not leaf["reason"]
        print(f"leaf {leaf['leaf_id']:>2}: {'effective  ' if ok else 'INEFFECTIVE'} sprayed {leaf['spray_time']:.2f} s,"
              f" horizontal {leaf['max_horizontal']:.3f} d, height {leaf['max_height']:.3%} h  {leaf['reason']}")
    s = res.summary
    print(f"{a.method}: {s['effective']}/{s['leaves']} effective ({s['effective_rate']:.0%}); sim {res.sim_time:.1f} s"
          f" in {res.wall_time:.1f} s wall ({res.sim_time / res.wall_time:.1f}x), {res.frames} frames")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(asdict(res), f, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
