"""Offline reproduction of the paper's simulation (Fig 7-10): the closed loop without ROS.

Camera 1000×1000 px with a 10 mm lens (10 µm pixels: f = 1000 px), robot velocity 0.3 m/s along the row and
0.02 m/s across it (the paper's (0.02, 0.3, 0) m/s with its Y along the row), desired depth Z* = 0.49 m,
s* = (493, 582, 262), field-of-view region u, v ∈ [200, 800] with a 100 px band, joint-limit band 0.3 rad. The
target is a leaf-shaped plane parallel to the image plane; every visual cycle the camera's view of it is rendered
into a mask from the arm's forward kinematics, and the features are measured on the pixels. The controller's
twist goes through the driver's joint mapping (damped least squares, velocity limits) and the joints integrate
at the visual rate. As in the paper, the robot stands still and the crop moves toward it.

Four scenarios, each run with the improved potential field and the baseline of the paper's reference [6]:
attraction only (Fig 7), field-of-view constraint (Fig 8), joint-limit constraint (Fig 9), everything (Fig 10).
The conditions of Fig 8 and Fig 9 come from the grid searches of scripts/paper_search.py (docs/RESULTS.md §1).
Run: `python -m spray_eval.paper_simulation --out out/paper_sim` (`make paper-sim`).
"""

import argparse
import json
import sys
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from spray_arm_driver.kinematics import twist_to_joint_velocities
from spray_core import transforms as tf
from spray_core.arm_model import CAMERA_FRAME, Q_MAX, Q_MIN, QD_MAX, ArmModel
from spray_core.camera import PinholeCamera
from spray_core.errors import NoTargetError
from spray_core.moments import features_from_mask, features_from_moments
from spray_core.scene import Leaf, leaf_outline, projected_moments, render_mask
from spray_planner.arm_bridge import ArmOnRobot
from spray_planner.ibvs import depth_from_size
from spray_planner.potential_field import PotentialFieldParams
from spray_planner.servo import VisualServo

CAMERA = PinholeCamera.from_focal_length(1000, 1000, focal_length_m=0.010, pixel_pitch_m=10e-6)
S_STAR = np.array([493.0, 582.0, 262.0])
Z_STAR = 0.49
ROBOT_VELOCITY = np.array([0.3, 0.02, 0.0])  # base_link: along the row (x), across it (y)
PERIOD = 1.0 / 30.0
# The arm's waist range (−1.7, 0.5) favours its front-right; the mount turns it so the row (beside the robot, on
# its right) runs across the middle of the reachable shell (see docs/ARCHITECTURE.md, "The arm on the platform").
MOUNT_YAW = -0.97
CONVERGED_PX = 5.0  # a run has converged once every feature error stays below this
STEADY_CYCLES = 10  # the steady state is the mean over the last cycles


@dataclass
class Scenario:
    name: str
    figure: str
    title: str
    use_fov: bool
    use_joint_limits: bool
    initial_offset: tuple  # camera start relative to its desired pose at t=0: (dx, dy, dz) in base_link, m
    cycles: int = 36
    dof: int = 4  # the paper's arm servoes (vx, vy, vz, ωz) with its 3 features: L̂ is 3x4, L̂⁺ its pseudo-inverse
    features: int = 3  # 4 adds the orientation (the wrist roll's feature, DESIGN.md)
    initial_yaw: float = 0.0  # camera heading at the start relative to the desired one, rad
    # Desired camera position at t = 0 in base_link (the arm base at its origin). The crop then carries it
    # 0.36 m back along the row, through the middle of the arm's shell (y ≈ −0.31 m, z = −0.10 m: every joint
    # more than 0.3 rad inside its range along that segment).
    desired_start: tuple = (0.18, -0.30, -0.10)
    # Visual cycles between taking an image and the twist computed from it reaching the joints (camera transfer,
    # feature extraction, the command link): 0 is the paper's idealized loop.
    latency_cycles: int = 0
    # The baseline's own gain λ (s⁻¹), None: the improved method's. The paper gives neither method's gain.
    baseline_gain: float | None = None
    notes: str = ""


SCENARIOS = {
    "fig7": Scenario("fig7", "Fig 7", "attraction only", False, False, (0.06, 0.05, 0.08)),
    # The baseline is a proportional servo on a moving crop: it lags by f·|v_t|/(Z*·λ) px in the drift direction
    # (612/λ px here), so it leaves M once that lag exceeds the distance from s* to M's border along the drift
    # (about 356 px): for λ < 1.7 s⁻¹ at the paper's 0.3 m/s, whatever the start (scripts/paper_search.py fig8:
    # no start of its grid leaves M for λ ≥ 2 without latency). The paper gives neither method's gain; here the
    # baseline's is 1 s⁻¹ (a 1 s time constant), the improved method keeps its 8 s⁻¹ (and keeps the leaf in M at
    # 1 s⁻¹ too: its feed-forward removes the lag). The start: the grid's representative one.
    "fig8": Scenario(
        "fig8",
        "Fig 8",
        "field-of-view constraint",
        True,
        False,
        (0.075, 0.15, 0.1),
        baseline_gain=1.0,
        notes="baseline gain 1 s⁻¹: its lag behind the crop (612/λ px) carries the leaf out of M",
    ),
    # A lane closer to the waist (the elbow works near its folded limit) and a start high above it: the direct
    # servo folds the elbow past its range on the way down; the joint-limit field bends the path and keeps it
    # inside, at the price of a slower approach. (Found by a random search over starts and lanes.)
    "fig9": Scenario(
        "fig9",
        "Fig 9",
        "joint-limit constraint",
        False,
        True,
        (-0.169, 0.084, 0.22),
        desired_start=(0.18, -0.263, -0.168),
        notes="camera starts high, lane near the elbow's limit",
    ),
    # The closest case of scripts/paper_search.py fig9 to the paper's Fig 9 (not reproduced): the crop carries the
    # desired pose past the end of the reach, the baseline follows it with the waist and the lower arm past their
    # ranges; the improved method nearly holds the waist, but the crop's feed-forward takes its lower arm past too.
    "fig9_reach_end": Scenario(
        "fig9_reach_end",
        "Fig 9 (reach's end)",
        "joint-limit constraint, the crop leaving the reach",
        False,
        True,
        (0.0, 0.0, 0.1),
        desired_start=(-0.30, -0.15, -0.10),
        notes="the crop carries the desired pose past the waist's and the lower arm's ranges",
    ),
    # Everything, from a start inside both influence bands (the leaf at u ≈ 750 px, the waist 0.22 rad from its
    # limit), so that every term of eq. (14) acts.
    "fig10": Scenario("fig10", "Fig 10", "improved potential field (everything)", True, True, (0.12, 0.07, 0.05)),
}


@dataclass
class RunLog:
    method: str
    t: list = field(default_factory=list)
    s: list = field(default_factory=list)
    s_true: list = field(default_factory=list)
    q: list = field(default_factory=list)
    camera_position: list = field(default_factory=list)
    camera_velocity_base: list = field(default_factory=list)
    target_position: list = field(default_factory=list)
    replans: int = 0
    lost_at: int | None = None
    plan_waypoints: list = field(default_factory=list)


class PaperSimulation:
    """One scenario's world: the arm on the (still) robot, the moving leaf, the camera model."""

    def __init__(self, scenario: Scenario, gain: float = 8.0, pf_params: PotentialFieldParams | None = None):
        self.scenario = scenario
        self.gain = gain
        self.arm = ArmModel()
        self.mount = tf.make_transform(tf.rot_z(MOUNT_YAW))  # base_link <- arm_base_link
        self.robot_arm = ArmOnRobot(self.arm, self.mount)
        self.v_target_base = -ROBOT_VELOCITY  # the crop moves toward the still robot
        self.params = pf_params or PotentialFieldParams(visual_period=PERIOD)
        self.params = replace(
            self.params, use_fov=scenario.use_fov, use_joint_limits=scenario.use_joint_limits, dof=scenario.dof
        )
        self.dof = scenario.dof
        # Desired camera pose at t=0 and the leaf below it, placed so that s = s* there.
        to_arm = tf.invert(self.mount)
        q_star = self.arm.inverse_kinematics(
            tf.apply(to_arm, np.array(scenario.desired_start)), yaw=0.0, frame=CAMERA_FRAME
        )
        T_cam_star = self.camera_in_base(q_star)
        centroid_cam = CAMERA.back_project(S_STAR[None, :2], Z_STAR)[0]
        leaf_centre = tf.apply(T_cam_star, centroid_cam)
        outline = leaf_outline(0.1, np.random.default_rng(7))
        # Scale the leaf so its size feature at Z* is s3* = 262 px, as in the paper.
        probe = Leaf(outline, leaf_centre)
        s3 = features_from_moments(projected_moments(CAMERA, T_cam_star, probe.world_polygon())).size
        self.leaf = Leaf(outline * (S_STAR[2] / s3), leaf_centre)
        self.q0 = self.arm.inverse_kinematics(
            tf.apply(to_arm, T_cam_star[:3, 3] + np.array(scenario.initial_offset)),
            yaw=scenario.initial_yaw,
            frame=CAMERA_FRAME,
            check_limits=False,
        )
        self.s_star = S_STAR.copy()
        if scenario.features == 4:
            # The desired orientation is the leaf's as seen from the desired pose.
            theta = features_from_moments(projected_moments(CAMERA, T_cam_star, self.leaf.world_polygon())).orientation
            self.s_star = np.append(S_STAR, theta)

    def camera_in_base(self, q) -> np.ndarray:
        return self.robot_arm.camera_in_base(q)

    def leaf_polygon(self, t: float) -> np.ndarray:
        return self.leaf.world_polygon(tf.make_transform(None, self.v_target_base * t))

    def measure(self, q, t) -> tuple:
        """Features from the rendered view (None when the leaf is not fully in the image), and the exact ones."""
        T = self.camera_in_base(q)
        poly = self.leaf_polygon(t)
        n = self.scenario.features
        truth = features_from_moments(projected_moments(CAMERA, T, poly)).vector(n)
        mask = render_mask(CAMERA, T, [poly])
        edge = np.concatenate([mask[0], mask[-1], mask[:, 0], mask[:, -1]])
        if np.any(edge):
            return None, truth
        try:
            return features_from_mask(mask).vector(n), truth
        except NoTargetError:
            return None, truth

    def target_velocity_in_camera(self, q) -> np.ndarray:
        R = self.camera_in_base(q)[:3, :3]
        return np.append(R.T @ self.v_target_base, 0.0)[: self.dof]  # the crop does not turn

    def run(self, method: str) -> RunLog:
        log = RunLog(method)
        q = self.q0.copy()
        gain = self.scenario.baseline_gain if method == "baseline" and self.scenario.baseline_gain else self.gain
        servo = VisualServo(CAMERA, method, gain, self.params)
        v_cam_prev = np.zeros(self.dof)
        # Twists computed but not yet acting (the loop's latency); the joints hold still until the first arrives.
        pending = [np.zeros(self.dof)] * self.scenario.latency_cycles
        for k in range(self.scenario.cycles):
            t = k * PERIOD
            s, s_true = self.measure(q, t)
            T = self.camera_in_base(q)
            log.t.append(t)
            log.q.append(q.copy())
            log.camera_position.append(T[:3, 3].copy())
            log.target_position.append(self.leaf.position + self.v_target_base * t)
            log.s_true.append(s_true)
            if s is None:
                log.lost_at = k
                log.s.append(np.full(self.scenario.features, np.nan))
                log.camera_velocity_base.append(np.full(3, np.nan))
                break
            log.s.append(s)
            depth = depth_from_size(s[2], S_STAR[2], Z_STAR)
            out = servo.command(
                t,
                s,
                self.s_star,
                depth,
                self.target_velocity_in_camera(q),
                v_cam_prev,
                self.robot_arm.joint_interface(q, self.v_target_base, PERIOD, self.dof),
            )
            if out.replanned:
                log.plan_waypoints.append(out.plan.waypoints.tolist())
            pending.append(out.twist)
            J = self.arm.reduced_camera_jacobian(q, reference="camera")
            qd = twist_to_joint_velocities(J, pending.pop(0), QD_MAX).qd
            v_cam_prev = (J @ qd)[: self.dof]
            q = q + qd * PERIOD  # the paper's simulation: no joint stops, so a violation shows
            # The velocity the camera achieved over the cycle (what Fig 10B plots), not the commanded one.
            log.camera_velocity_base.append((self.camera_in_base(q)[:3, 3] - T[:3, 3]) / PERIOD)
        log.replans = servo.replans
        return log


def first_settled(err: np.ndarray, reference: np.ndarray) -> int | None:
    """The first cycle from which every feature error stays within CONVERGED_PX of `reference`, None if none."""
    inside = np.all(np.abs(err - reference) < CONVERGED_PX, axis=1)
    for k in range(len(err)):
        if inside[k:].all():
            return k
    return None


def summarize(log: RunLog) -> dict:
    s = np.array(log.s)[:, :3]
    valid = ~np.isnan(s[:, 0])
    err = s[valid] - S_STAR
    q = np.array(log.q)
    n = len(err)
    converged_at = first_settled(err, np.zeros(3)) if n else None
    tail = err[-STEADY_CYCLES:] if n >= STEADY_CYCLES else np.full((1, 3), np.nan)
    # Settled: the error stays within CONVERGED_PX of its final value (a converged run, or the baseline's constant
    # lag). The steady error is the mean of the last cycles only when all of them come after that: the residual
    # after convergence, as the paper reads it off Fig 10A, not the mean of a transient.
    settled_at = first_settled(err, tail.mean(axis=0)) if n >= STEADY_CYCLES else None
    steady = settled_at is not None and settled_at <= n - STEADY_CYCLES
    v_tail = np.array(log.camera_velocity_base)[valid][-STEADY_CYCLES:]
    mm_per_px = Z_STAR / CAMERA.fx * 1000.0
    steady_px = tail.mean(axis=0) if steady else np.full(3, np.nan)
    region = (200.0, 800.0)
    # The centroid's distance to the region's border; the true (exact) one, so that a lost target counts too.
    st = np.array(log.s_true)[:, :2]
    border = np.minimum.reduce([st[:, 0] - region[0], region[1] - st[:, 0], st[:, 1] - region[0], region[1] - st[:, 1]])
    margins = np.minimum(q[:, :3] - Q_MIN[:3], Q_MAX[:3] - q[:, :3]).min(axis=0)
    return {
        "method": log.method,
        "cycles_to_converge": converged_at,
        "cycles_to_settle": settled_at,
        "lost_target_at_cycle": log.lost_at,
        "steady_error_px": steady_px.tolist(),
        # x, y: lateral error on the leaf plane; s3: the nozzle height error it implies (Z = Z* s3*/s3).
        "steady_error_mm": [
            steady_px[0] * mm_per_px,
            steady_px[1] * mm_per_px,
            (Z_STAR * S_STAR[2] / (S_STAR[2] + steady_px[2]) - Z_STAR) * 1000.0,
        ],
        "steady_camera_velocity": v_tail.mean(axis=0).tolist() if steady else [np.nan] * 3,
        "min_distance_to_fov_border_px": float(border.min()),
        "min_joint_margin_rad": margins.tolist(),
        "replans": log.replans,
    }


def run_scenario(scenario: Scenario) -> tuple[dict, dict]:
    sim = PaperSimulation(scenario)
    logs = {m: sim.run(m) for m in ("potential_field", "baseline")}
    return logs, {m: summarize(log) for m, log in logs.items()}


def _cycle(value) -> str:
    return "never" if value is None else str(value)


def format_table(results: dict) -> str:
    head = (
        "| scenario | method | cycles to converge (all errors < 5 px) | cycles to settle (within 5 px of the final "
        "error) | steady error px (xg, yg, s3) | steady error mm (x, y, height) | steady camera velocity m/s "
        "(x, y, z) | min dist. to FOV border px | min joint margin rad (q1, q2, q3) |"
    )
    lines = [head, "|" + "---|" * 9]
    for name, per_method in results.items():
        for method, r in per_method.items():
            lost = r["lost_target_at_cycle"]
            conv = f"lost at {lost}" if lost is not None else _cycle(r["cycles_to_converge"])
            settle = "-" if lost is not None else _cycle(r["cycles_to_settle"])
            if np.isnan(r["steady_error_px"][0]):
                steady = ["not settled"] * 3
            else:
                steady = [
                    ", ".join(f"{v:+.1f}" for v in r["steady_error_px"]),
                    ", ".join(f"{v:+.1f}" for v in r["steady_error_mm"]),
                    ", ".join(f"{v:+.3f}" for v in r["steady_camera_velocity"]),
                ]
            lines.append(
                f"| {SCENARIOS[name].figure} | {method} | {conv} | {settle} | "
                + " | ".join(steady)
                + f" | {r['min_distance_to_fov_border_px']:+.0f} | "
                + ", ".join(f"{v:+.2f}" for v in r["min_joint_margin_rad"])
                + " |"
            )
    return "\n".join(lines)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default="out/paper_sim", help="folder for the plots, table and JSON")
    parser.add_argument("--scenarios", nargs="*", default=list(SCENARIOS), choices=list(SCENARIOS))
    parser.add_argument("--no-plots", action="store_true")
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results, all_logs = {}, {}
    for name in args.scenarios:
        logs, summary = run_scenario(SCENARIOS[name])
        results[name], all_logs[name] = summary, logs
        print(f"{SCENARIOS[name].figure} ({SCENARIOS[name].title}): done", flush=True)
    table = format_table(results)
    print()
    print(table)
    print(
        "\npaper (Fig 10): converges in about 13 cycles, steady errors about -3, -4, 1 px (-1.5, -2, 0.5 mm), "
        "camera velocity -> (-0.02, -0.3, 0) m/s in its axes (X across the row, Y along it)"
    )
    (out / "table.md").write_text(table + "\n")
    (out / "results.json").write_text(
        json.dumps({"results": results, "scenarios": {n: asdict(SCENARIOS[n]) for n in results}}, indent=2)
    )
    if not args.no_plots:
        from .paper_plots import plot_scenario

        for name, logs in all_logs.items():
            path = plot_scenario(
                SCENARIOS[name], logs, S_STAR, out, fov_region=(200, 800, 200, 800), q_limits=(Q_MIN, Q_MAX)
            )
            print(f"wrote {path}")
    print(f"wrote {out / 'table.md'} and {out / 'results.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
