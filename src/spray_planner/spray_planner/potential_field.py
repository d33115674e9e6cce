"""The improved artificial potential field of the paper, equations (6)-(15), and the image-space waypoints s_k*.

Everything here is a plain function of numpy arrays: no ROS, no state kept between calls except in `Plan`.
The decisions taken where the paper is ambiguous are written down, with their reasons, in PLANNER_DECISIONS.md
beside this file. In short:

* Space. Every force is a small camera displacement in the camera's optical frame over the tool's DOF:
  (dx, dy, dz) for 3 features, (dx, dy, dz, dψ) for 4 (ψ about the optical axis). Image-space forces are mapped
  with L⁺ (eq. 5, 7, 11), joint-space forces with the arm Jacobian L_r (eq. 13).
* Moving target. The trajectory is planned relative to the target (the paper: "the robot stands still and the
  target crop moves toward it"), where the goal is fixed; the target's own motion is added back by the IBVS
  feed-forward term (ibvs.py), and the velocity attraction (eq. 8) acts on the camera's velocity relative to the
  crop, damping the approach so the camera ends up moving with the crop.
* Signs. The joint-limit potential printed as eq. (12) is negative inside the band (it would attract to the limit);
  the force printed under eq. (13) is the negative gradient of the barrier −(q−θ−q_min)² ln((q−q_min)/θ), the
  same form as the field-of-view barrier (10). We use that barrier, which is zero and flat at the band's inner edge
  and grows without bound at the limit.
* Step size (eq. 15): ε_k = min(ε_max, |F|): a bounded step far from the goal, the force itself near it, so the
  plan converges geometrically instead of chattering around the goal with a fixed step. ε_max is also bounded by
  a fraction of the depth, so the planned image motion per cycle is the same close to the leaf or far from it.
"""

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from spray_core.camera import PinholeCamera
from spray_core.config import setting
from spray_core.errors import InvalidInputError, require_finite
from spray_core.interaction import parallel_target_interaction

# ---------------------------------------------------------------------------------------------------------------
# Barriers (eq. 10, 12) and their forces (eq. 11, 13), scalar per coordinate, vectorized over arrays.


def _barrier(x, lo, hi, band):
    """U(x) = −(x − band − lo)² ln((x − lo)/band) near lo, the mirror image near hi, 0 in between; +inf outside."""
    x, lo, hi = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (x, lo, hi)))
    u = np.zeros_like(x)
    low = (x > lo) & (x < lo + band)
    high = (x < hi) & (x > hi - band)
    u[low] = -((x[low] - band - lo[low]) ** 2) * np.log((x[low] - lo[low]) / band)
    u[high] = -((x[high] + band - hi[high]) ** 2) * np.log((hi[high] - x[high]) / band)
    u[(x <= lo) | (x >= hi)] = np.inf
    return u


def _barrier_force(x, lo, hi, band):
    """−dU/dx of `_barrier`: pushes x back into [lo + band, hi − band]. Outside (lo, hi) it is clipped to the value
    a thousandth of a band inside the border, so a plan that starts outside is pushed back in, finitely."""
    x, lo, hi = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (x, lo, hi)))
    eps = 1e-3 * band
    x = np.clip(x, lo + eps, hi - eps)
    f = np.zeros_like(x)
    low = x < lo + band
    high = x > hi - band
    a = x[low] - band - lo[low]  # < 0 in the band
    f[low] = 2.0 * a * np.log((x[low] - lo[low]) / band) + a * a / (x[low] - lo[low])
    b = x[high] + band - hi[high]  # > 0 in the band
    f[high] = 2.0 * b * np.log((hi[high] - x[high]) / band) - b * b / (hi[high] - x[high])
    return f


def fov_potential(u0, v0, region, band) -> float:
    """Eq. (10): U_repv(k0) = U(u0) + U(v0) for the region (u_min, u_max, v_min, v_max) and influence `band`."""
    umin, umax, vmin, vmax = region
    return float(_barrier(np.array([u0]), umin, umax, band)[0] + _barrier(np.array([v0]), vmin, vmax, band)[0])


def fov_image_force(u0, v0, region, band) -> np.ndarray:
    """The image-space force (F_repv(u0), F_repv(v0)) of eq. (11), in pixels."""
    umin, umax, vmin, vmax = region
    return np.array(
        [_barrier_force(np.array([u0]), umin, umax, band)[0], _barrier_force(np.array([v0]), vmin, vmax, band)[0]]
    )


def joint_potential(q, q_min, q_max, band) -> float:
    """Eq. (12) (sign corrected, see module doc): Σ_i U(q_i) over the constrained joints."""
    return float(np.sum(_barrier(np.asarray(q, float), np.asarray(q_min), np.asarray(q_max), band)))


def joint_space_force(q, q_min, q_max, band) -> np.ndarray:
    """(F_repq(q_1), ..., F_repq(q_n)) of eq. (13), rad; zero inside Γ."""
    return _barrier_force(q, q_min, q_max, band)


# ---------------------------------------------------------------------------------------------------------------
# Predicting the features at a planned camera displacement: the camera model that maps P_k to s_k*.


def predict_features(camera: PinholeCamera, s: np.ndarray, depth: float, displacement: np.ndarray) -> np.ndarray:
    """Features after moving the camera by `displacement` (dx, dy, dz[, dψ]) in its current optical frame.

    Exact for a planar target parallel to the image plane: the image of such a target undergoes a similarity
    (shift, scale Z/(Z − dz), rotation −dψ), so the centroid maps as a point, s3 scales with 1/Z and the
    orientation turns by −dψ.
    """
    s = np.asarray(s, dtype=float)
    d = np.asarray(displacement, dtype=float)
    new_depth = depth - d[2]
    if new_depth <= 1e-6:
        raise InvalidInputError(f"planned displacement puts the camera at or past the target (depth {new_depth})")
    x = (s[0] - camera.cx) / camera.fx * depth
    y = (s[1] - camera.cy) / camera.fy * depth
    px, py = x - d[0], y - d[1]
    psi = d[3] if d.size > 3 else 0.0
    c, sn = np.cos(psi), np.sin(psi)
    # Coordinates in the camera frame rotated by ψ about its optical axis.
    qx, qy = c * px + sn * py, -sn * px + c * py
    out = [camera.fx * qx / new_depth + camera.cx, camera.fy * qy / new_depth + camera.cy, s[2] * depth / new_depth]
    if s.size > 3:
        out.append(s[3] - psi)
    return np.array(out)


def reduced_interaction(camera: PinholeCamera, s: np.ndarray, depth: float, dof: int = 3) -> np.ndarray:
    """L̂ of the features over the servoed DOF: (vx, vy, vz) for dof=3 (the wrist keeps its heading), or
    (vx, vy, vz, ωz) for dof=4, the arm's four DOF. With 4 features the orientation row is appended (it turns with
    −ωz and is invariant to translation for a parallel target), which needs dof=4."""
    s = np.asarray(s, dtype=float)
    if dof not in (3, 4) or (s.size == 4 and dof != 4):
        raise InvalidInputError(f"dof must be 3 or 4 (4 with the orientation feature): dof={dof}, {s.size} features")
    L = parallel_target_interaction(s[:3], camera, depth)
    if s.size == 4:
        L = np.vstack([L, [0.0, 0.0, 0.0, -1.0]])
    return L[:, :dof]


def feature_error(s: np.ndarray, s_ref: np.ndarray) -> np.ndarray:
    """s − s_ref, with the orientation difference (4th feature) wrapped to (−π/2, π/2]: it is defined modulo π."""
    e = np.asarray(s, dtype=float) - np.asarray(s_ref, dtype=float)
    if e.size > 3:
        e[3] = (e[3] + np.pi / 2) % np.pi - np.pi / 2
    return e


# ---------------------------------------------------------------------------------------------------------------
# The forces of eq. (7), (8), (11), (13) and their combination (14).


@dataclass
class PotentialFieldParams:
    """Gains and constraints. Distances in metres, pixels, radians; a step is one visual cycle of `visual_period` s.
    The settings are the planner's parameters (defaults: the paper's); the rest is finer tuning."""

    visual_period: float = setting(1.0 / 30.0, "eye-in-hand frame period", unit="s", range=(0.005, 0.2))
    # fraction of the (linearized) displacement to the goal per step
    alpha1: float = setting(0.35, "position attraction α1 (eq. 7), fraction per step", range=(0.01, 1.0))
    # converts the relative velocity error into a displacement
    alpha2: float = setting(0.01, "velocity attraction α2 (eq. 8)", unit="s", range=(0.0, 1.0))
    beta: float = setting(1.0, "field-of-view repulsion scale β (eq. 14)", range=(0.0, 100.0))
    gamma: float = setting(1.0, "joint-limit repulsion scale γ (eq. 14)", range=(0.0, 100.0))
    fov_region: tuple = (200.0, 800.0, 200.0, 800.0)  # u_min, u_max, v_min, v_max of the centroid, px
    fov_band: float = setting(100.0, "field-of-view influence distance d (eq. 10)", unit="px", range=(1.0, 300.0))
    fov_gain: float = 0.1  # the barrier force (px·log units) -> a step of the centroid, px
    joint_band: float = setting(0.3, "joint-limit influence distance θ (eq. 12)", unit="rad", range=(0.01, 1.0))
    joint_gain: float = 0.1  # the barrier force (rad·log units) -> a joint step, rad (larger gains chatter at the band)
    # 0.6 m/s at 30 Hz
    step_max: float = setting(0.02, "longest planned step ε_max (eq. 15)", unit="m", range=(0.001, 0.1))
    step_max_fraction: float = 0.06  # ... and at most this fraction of the depth (the same image speed near or far)
    rotation_scale: float = 0.1  # m per rad, to compare yaw with translation in |F|
    dof: int = 3  # servoed DOF: 3 = (vx, vy, vz) with the heading held, 4 = with ωz (the paper's 4-DOF arm)
    goal_tolerance: float = 0.5  # px: the plan ends when every predicted feature is this close to s*
    max_steps: int = 200
    use_velocity_term: bool = True
    use_fov: bool = True
    use_joint_limits: bool = True

    def __post_init__(self):
        require_finite(
            "potential field parameters",
            [
                self.visual_period,
                self.alpha1,
                self.alpha2,
                self.beta,
                self.gamma,
                self.fov_band,
                self.joint_band,
                self.step_max,
            ],
        )
        if self.visual_period <= 0 or self.step_max <= 0 or not (0 < self.alpha1 <= 1):
            raise InvalidInputError("visual_period and step_max must be positive and alpha1 in (0, 1]")


def attraction_position(L: np.ndarray, s: np.ndarray, s_star: np.ndarray, alpha1: float) -> np.ndarray:
    """Eq. (7): F_atts = α1 L_s⁺ (s* − s)."""
    return alpha1 * np.linalg.pinv(L) @ -feature_error(s, s_star)


def attraction_velocity(v_target: np.ndarray, v_camera: np.ndarray, alpha2: float) -> np.ndarray:
    """Eq. (8): F_attv = α2 (v_t − v), both in the camera frame over the planned DOF."""
    return alpha2 * (np.asarray(v_target) - np.asarray(v_camera))


def fov_repulsion(L: np.ndarray, s: np.ndarray, params: PotentialFieldParams) -> np.ndarray:
    """Eq. (11): F_repv = L⁺ (F_repv(u0), F_repv(v0)), zero while the centroid is in the safe region M0.

    L⁺ is the pseudo-inverse of the centroid's two rows: the smallest camera displacement that moves the centroid
    by the image force.
    """
    f_img = params.fov_gain * fov_image_force(s[0], s[1], params.fov_region, params.fov_band)
    if not np.any(f_img):
        return np.zeros(L.shape[1])
    return np.linalg.pinv(L[:2]) @ f_img


def joint_repulsion(J_tool: np.ndarray, q: np.ndarray, q_min, q_max, params: PotentialFieldParams) -> np.ndarray:
    """Eq. (13): F_repq = L_r (F_repq(q_1), F_repq(q_2), F_repq(q_3)), zero inside Γ.

    J_tool maps the constrained joints' velocities to the camera twist over the planned DOF.
    """
    f_q = params.joint_gain * joint_space_force(q, q_min, q_max, params.joint_band)
    if not np.any(f_q):
        return np.zeros(J_tool.shape[0])
    return J_tool @ f_q


@dataclass
class ArmInterface:
    """What the planner needs of the arm, as callables (keeps this module free of Pinocchio)."""

    # (P_k − P_0 in the plan's start camera frame, step k) -> every active joint q (the constrained ones first), or
    # None when the pose is out of reach. The step matters because the plan is relative to the target, which moves
    # on while the plan is executed.
    joints_at: Callable[[np.ndarray, int], np.ndarray | None]
    # q (all active joints: the unconstrained ones, e.g. the wrist roll, turn the camera frame and so the columns)
    # -> (dof x n_constrained) Jacobian of the constrained joints, camera frame
    tool_jacobian: Callable[[np.ndarray], np.ndarray]
    q_min: np.ndarray  # of the constrained joints
    q_max: np.ndarray


def resultant_force(
    camera: PinholeCamera,
    s_pred: np.ndarray,
    depth_pred: float,
    s_star: np.ndarray,
    v_relative: np.ndarray,
    q: np.ndarray | None,
    arm: ArmInterface | None,
    params: PotentialFieldParams,
) -> dict:
    """Eq. (14): F = F_att + β F_repv + γ F_repq at one planned pose; returns every term."""
    L = reduced_interaction(camera, s_pred, depth_pred, params.dof)
    dof = L.shape[1]
    f_atts = attraction_position(L, s_pred, s_star, params.alpha1)
    # In the target's frame the target is still: v_t − v = −(camera velocity relative to the target).
    if params.use_velocity_term:
        f_attv = attraction_velocity(np.zeros(dof), v_relative, params.alpha2)
    else:
        f_attv = np.zeros(dof)
    f_repv = fov_repulsion(L, s_pred, params) if params.use_fov else np.zeros(dof)
    if params.use_joint_limits and arm is not None and q is not None:
        f_repq = joint_repulsion(arm.tool_jacobian(q), q[: len(arm.q_min)], arm.q_min, arm.q_max, params)
    else:
        f_repq = np.zeros(dof)
    total = f_atts + f_attv + params.beta * f_repv + params.gamma * f_repq
    return {"atts": f_atts, "attv": f_attv, "repv": f_repv, "repq": f_repq, "total": total}


def _norm(v: np.ndarray, rotation_scale: float) -> float:
    w = np.ones(v.size)
    if v.size > 3:
        w[3] = rotation_scale
    return float(np.linalg.norm(v * w))


class Plan:
    """A planned discrete trajectory Γ = {P_k} relative to the target, and its image-space twin X = {s_k*}.

    Computed as far as it is read: `waypoint(k)` and `waypoint_rate(k)` run the recursion of eq. (15) to step
    k + 1, `complete()` to its end. The steps are deterministic, so a plan read step by step has the waypoints of
    the complete one; a servo that replans after 10 frames then never pays for the other 190 (a complete plan
    took up to 75 ms, a stall of the control step)."""

    def __init__(self, camera, s0, depth0, s_star, v_relative0, params, arm):
        self._camera, self._s0, self._depth0, self._s_star = camera, s0, depth0, s_star
        self._params, self._arm = params, arm
        self._P = np.zeros(params.dof)
        self._v_rel = np.asarray(v_relative0, dtype=float)[: params.dof]
        self._disps, self._wps = [self._P.copy()], [s0.copy()]
        self._terms = {k: [] for k in ("atts", "attv", "repv", "repq", "total")}
        self._k = 0
        self.done = False
        self.converged = False

    @property
    def displacements(self) -> np.ndarray:
        """(n+1, dof) of the steps computed: P_k − P_0 in the optical frame at the plan's start (dψ last)."""
        return np.array(self._disps)

    @property
    def waypoints(self) -> np.ndarray:
        """(n+1, n_features) of the steps computed: s_k*."""
        return np.array(self._wps)

    @property
    def forces(self) -> dict:
        """Per-term forces per step computed, for plots and tests."""
        return {k: np.array(v) for k, v in self._terms.items()}

    def _step(self) -> None:
        params, P = self._params, self._P
        if self._k >= params.max_steps:
            self.done = True
            return
        s_pred = predict_features(self._camera, self._s0, self._depth0, P)
        depth_pred = self._depth0 - P[2]
        use_arm = self._arm is not None and params.use_joint_limits
        q = self._arm.joints_at(P, self._k) if use_arm else None
        forces = resultant_force(self._camera, s_pred, depth_pred, self._s_star, self._v_rel, q, self._arm, params)
        for key, val in forces.items():
            self._terms[key].append(val)
        F = forces["total"]
        magnitude = _norm(F, params.rotation_scale)
        at_goal = np.max(np.abs(feature_error(s_pred, self._s_star))) < params.goal_tolerance
        self._k += 1
        if at_goal and _norm(self._v_rel, 1.0) * params.visual_period < 1e-4:
            self.converged = self.done = True
            return
        if magnitude < 1e-12:
            self.done = True
            return
        eps_max = min(params.step_max, params.step_max_fraction * depth_pred)
        step = min(eps_max, magnitude) * F / magnitude
        self._P = P + step
        self._v_rel = step / params.visual_period
        self._disps.append(self._P.copy())
        self._wps.append(predict_features(self._camera, self._s0, self._depth0, self._P))

    def extend(self, n_waypoints: int) -> "Plan":
        """Compute until the plan has `n_waypoints` waypoints or has ended."""
        while len(self._wps) < n_waypoints and not self.done:
            self._step()
        return self

    def complete(self) -> "Plan":
        while not self.done:
            self._step()
        return self

    def waypoint(self, k: int) -> np.ndarray:
        self.extend(k + 1)
        return self._wps[min(max(k, 0), len(self._wps) - 1)]

    def waypoint_rate(self, k: int, period: float) -> np.ndarray:
        """ṡ_k* by a forward difference, zero once the plan has ended."""
        self.extend(k + 2)
        if k + 1 >= len(self._wps) or k < 0:
            return np.zeros(len(self._s0))
        return (self._wps[k + 1] - self._wps[k]) / period


def plan_trajectory(
    camera: PinholeCamera,
    s0: np.ndarray,
    depth0: float,
    s_star: np.ndarray,
    v_relative0: np.ndarray,
    params: PotentialFieldParams,
    arm: ArmInterface | None = None,
    lazy: bool = False,
) -> Plan:
    """Eq. (15): P_{k+1} = P_k + ε_k F/|F| from the current features s0 at estimated depth depth0.

    v_relative0 is the camera's current velocity relative to the target (camera frame, planned DOF). The plan ends
    when the predicted features are within `goal_tolerance` of s* and the relative velocity has died out, or after
    `max_steps`. The joint-limit term needs `arm`, which maps a planned displacement to joint angles. `lazy`: the
    steps are computed as the plan is read (see Plan); otherwise all of them, now.
    """
    s0, s_star = np.asarray(s0, dtype=float), np.asarray(s_star, dtype=float)
    require_finite("features", s0)
    require_finite("desired features", s_star)
    require_finite("depth", depth0)
    require_finite("relative velocity", v_relative0)
    if s0.shape != s_star.shape or s0.size not in (3, 4):
        raise InvalidInputError(f"features must be 3 or 4 long and match s*: {s0.shape} vs {s_star.shape}")
    plan = Plan(camera, s0, float(depth0), s_star, v_relative0, params, arm)
    return plan if lazy else plan.complete()
