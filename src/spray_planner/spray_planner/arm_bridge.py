"""What the planner needs of the arm on the robot: poses in base_link, the joint map of a planned displacement
(for the joint-limit field of eq. 13), and the reachable stretch of a crop's path. No ROS."""

from functools import lru_cache

import numpy as np

from spray_core import transforms as tf
from spray_core.arm_model import CAMERA_FRAME, NOZZLE_FRAME, Q_MAX, Q_MIN, QD_MAX, ArmModel

from .potential_field import ArmInterface

# base_link x of the reachable-window sweep, m (5 mm steps), from the arm's mount x (a rear arm's stretch lies
# behind the first arm's)
WINDOW_SWEEP_X = np.arange(-0.6, 0.8, 0.005)


def longest_run(xs, ok):
    """(xs[first], xs[last]) of the longest run of True in `ok` (the first of equal ones), None if none."""
    best, start = None, None
    for i, flag in enumerate([*ok, False]):
        if flag and start is None:
            start = i
        elif not flag and start is not None:
            if best is None or i - start > best[1] - best[0]:
                best = (start, i)
            start = None
    return None if best is None else (float(xs[best[0]]), float(xs[best[1] - 1]))


class ArmOnRobot:
    def __init__(self, arm: ArmModel, base_from_arm: np.ndarray):
        self.arm = arm
        self.base_from_arm = np.asarray(base_from_arm, dtype=float)
        self.arm_from_base = tf.invert(self.base_from_arm)
        self._window = lru_cache(maxsize=256)(self._window_uncached)

    def camera_in_base(self, q) -> np.ndarray:
        R, p = self.arm.camera_pose(q)
        return self.base_from_arm @ tf.make_transform(R, p)

    def nozzle_in_base(self, q) -> np.ndarray:
        R, p = self.arm.nozzle_pose(q)
        return self.base_from_arm @ tf.make_transform(R, p)

    def tool_yaw_in_arm(self, q) -> float:
        return float(q[0] + q[3])

    def ik(self, position_base, yaw: float, frame: str = NOZZLE_FRAME, check_limits: bool = True):
        """Joints placing `frame` at a base_link position with tool yaw `yaw` (arm frame); ValueError if not."""
        return self.arm.inverse_kinematics(
            tf.apply(self.arm_from_base, position_base), yaw=yaw, frame=frame, check_limits=check_limits
        )

    def reachable(self, position_base, yaw: float, margin: float, frame: str = NOZZLE_FRAME) -> bool:
        try:
            q = self.ik(position_base, yaw, frame)
        except ValueError:
            return False
        return bool(np.all(self.arm.limit_margins(q)[:3] >= margin))

    def _sweep(self, y_mm: int, z_mm: int, yaw_mrad: int, margin_mrad: int):
        """(xs, q, ok) of the window sweep: base_link x, the joints there (NaN rows out of reach), and whether
        every constrained joint is `margin` inside its range."""
        # One vectorized IK over the whole sweep: a crop's estimate moves by millimetres, so this runs for
        # nearly every new estimate (280 scalar IKs took ~40 ms, a stall of the planner's control step).
        xs = WINDOW_SWEEP_X + self.base_from_arm[0, 3]
        points = np.column_stack([xs, np.full_like(xs, y_mm / 1e3), np.full_like(xs, z_mm / 1e3)])
        q = self.arm.inverse_kinematics_many(tf.apply(self.arm_from_base, points), yaw_mrad / 1e3)
        ok = ~np.isnan(q[:, 0])  # NaN rows: out of reach
        ok[ok] = np.all(self.arm.limit_margins(q[ok])[:, :3] >= margin_mrad / 1e3, axis=1)
        return xs, q, ok

    def _window_uncached(self, y_mm: int, z_mm: int, yaw_mrad: int, margin_mrad: int):
        xs, _, ok = self._sweep(y_mm, z_mm, yaw_mrad, margin_mrad)
        return longest_run(xs, ok)

    def reachable_window(self, y: float, z: float, yaw: float, margin: float):
        """(x_min, x_max) of the longest stretch of the line (x, y, z) of base_link the nozzle reaches with every
        constrained joint at least `margin` inside its range (None if none). Cached on a millimetre grid."""
        return self._window(int(round(y * 1e3)), int(round(z * 1e3)), int(round(yaw * 1e3)), int(round(margin * 1e3)))

    def tracking_velocities(self, q, speed: float) -> np.ndarray:
        """The joint velocities (4) that move the nozzle at −`speed` along base_link x with the tool's yaw held:
        following a crop while the platform drives at `speed`. NaN where the pose is singular."""
        J = self.arm.camera_jacobian(q, frame=NOZZLE_FRAME, reference="base")[[0, 1, 2, 5], :]
        twist = np.append(self.base_from_arm[:3, :3].T @ np.array([-float(speed), 0.0, 0.0]), 0.0)
        try:
            return np.linalg.solve(J, twist)
        except np.linalg.LinAlgError:
            return np.full(4, np.nan)

    def tracking_load(self, q, speed: float) -> float:
        """max_i |q̇_i| / q̇_max,i of `tracking_velocities` (≤ 1: the joints can follow the crop; inf if singular)."""
        qd = self.tracking_velocities(q, speed)
        return float(np.max(np.abs(qd) / QD_MAX)) if np.all(np.isfinite(qd)) else np.inf

    def tracking_window(self, y: float, z: float, yaw: float, margin: float, speed: float):
        """(x_min, x_max) of the longest stretch of the reachable window (`reachable_window`) over which the nozzle
        can follow a crop at the platform's speed with every joint within its speed limit (`tracking_load` ≤ 1);
        None if none. A spray needs the nozzle to hold over the leaf for its whole duration: at 0.75 m/s this arm
        follows it nowhere for long (the waist alone needs v / r = 2.5 rad/s at r = 0.3 m, its limit is 2)."""
        xs, q, ok = self._sweep(
            int(round(y * 1e3)), int(round(z * 1e3)), int(round(yaw * 1e3)), int(round(margin * 1e3))
        )
        ok = ok.copy()
        ok[ok] = [self.tracking_load(qk, speed) <= 1.0 for qk in q[ok]]
        return longest_run(xs, ok)

    def joint_interface(self, q_now, v_target_base, period: float, dof: int) -> ArmInterface:
        """Planned displacements (relative to the crop, in the camera frame at the plan's start) -> q1..q3.

        The plan is relative to the crop, which moves on at `v_target_base` while the plan is executed, so the
        camera's position at step k is the start pose + the displacement + k·period·v_target.
        """
        T0 = self.camera_in_base(q_now)
        yaw0 = self.tool_yaw_in_arm(q_now)

        def joints_at(displacement, step):
            p = T0[:3, 3] + T0[:3, :3] @ displacement[:3] + np.asarray(v_target_base) * (step * period)
            # A turn dψ about the downward optical axis is a yaw of −dψ about the base's upward z.
            yaw = yaw0 - (displacement[3] if displacement.size > 3 else 0.0)
            try:
                return self.ik(p, yaw, frame=CAMERA_FRAME, check_limits=False)
            except ValueError:
                return None

        def tool_jacobian(q):
            # At the planned pose's own wrist roll: the camera frame turns with it (taken at roll 0, the columns
            # were rotated by up to 79° along the lane at the rolls of a spray run).
            return self.arm.reduced_camera_jacobian(q, reference="camera")[:dof, :3]

        return ArmInterface(joints_at, tool_jacobian, Q_MIN[:3], Q_MAX[:3])
