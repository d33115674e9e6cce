"""Image-based visual servoing: the paper's controller (eq. 16-17) and the baseline of its reference [6].

Both return a camera twist over the servoed DOF, in the camera's optical frame: (vx, vy, vz) for dof=3,
(vx, vy, vz, ωz) for dof=4.

Eq. (17) reads v_c = −λ L̂⁺ e + L̂⁺ ė. We read the second term from the physics (PLANNER_DECISIONS.md): with the
camera moving at v_c and the crop at v_t, the features move as ṡ = L (v_c − v_t), so e = s − s_k* evolves as
ė = L (v_c − v_t) − ṡ_k*. Asking for ė = −λ e gives

    v_c = −λ L̂⁺ (s − s_k*) + v̂_t + L̂⁺ ṡ_k*,

the feed-forward that lets the camera move with a moving target (v̂_t from the scene camera's platform speed),
plus the rate of the planned waypoints. The baseline [6] is v_c = −λ L̂⁺ (s − s*): no plan, no velocity term, no
constraints; with a moving crop it lags by about L v_t / λ.
"""

import numpy as np

from spray_core.camera import PinholeCamera
from spray_core.errors import InvalidInputError, require_finite

from .potential_field import feature_error, reduced_interaction


def _check(s, s_ref, depth, gain):
    s, s_ref = np.asarray(s, dtype=float), np.asarray(s_ref, dtype=float)
    require_finite("features", s)
    require_finite("reference features", s_ref)
    require_finite("depth", depth)
    if s.shape != s_ref.shape or s.size not in (3, 4):
        raise InvalidInputError(f"features must be 3 or 4 long and match the reference: {s.shape} vs {s_ref.shape}")
    if depth <= 0 or gain <= 0:
        raise InvalidInputError(f"depth and gain must be positive (depth={depth}, gain={gain})")
    return s, s_ref


def ibvs_velocity(
    camera: PinholeCamera,
    s: np.ndarray,
    s_waypoint: np.ndarray,
    depth: float,
    gain: float,
    v_target: np.ndarray,
    s_waypoint_rate: np.ndarray | None = None,
    dof: int = 3,
) -> np.ndarray:
    """Eq. (17) with the feed-forward: v_c = −λ L̂⁺ (s − s_k*) + v̂_t + L̂⁺ ṡ_k*.

    `depth` is the estimated depth Ẑ used for L̂; `v_target` the crop's velocity relative to the arm base,
    expressed in the camera frame over the same DOF.
    """
    s, s_wp = _check(s, s_waypoint, depth, gain)
    v_t = np.zeros(dof)
    given = np.asarray(v_target, dtype=float)[:dof]
    v_t[: given.size] = given
    require_finite("target velocity", v_t)
    L_pinv = np.linalg.pinv(reduced_interaction(camera, s, depth, dof))
    v = -gain * L_pinv @ feature_error(s, s_wp) + v_t
    if s_waypoint_rate is not None:
        rate = np.asarray(s_waypoint_rate, dtype=float)
        require_finite("waypoint rate", rate)
        v = v + L_pinv @ rate
    return v


def baseline_velocity(
    camera: PinholeCamera, s: np.ndarray, s_star: np.ndarray, depth: float, gain: float, dof: int = 3
):
    """Reference [6]: v = −λ L̂⁺ (s − s*)."""
    s, s_star = _check(s, s_star, depth, gain)
    return -gain * np.linalg.pinv(reduced_interaction(camera, s, depth, dof)) @ feature_error(s, s_star)


def depth_from_size(size: float, size_star: float, depth_star: float) -> float:
    """Ẑ = Z*·s3*/s3: s3 shrinks as 1/Z for a target parallel to the image plane (the usual IBVS estimate)."""
    require_finite("size", size)
    if size <= 0 or size_star <= 0 or depth_star <= 0:
        raise InvalidInputError("sizes and the desired depth must be positive")
    return depth_star * size_star / size


def adaptive_gain(error_norm: float, gain_zero: float, gain_infinity: float, slope_zero: float) -> float:
    """ViSP's adaptive gain (vpAdaptiveGain): λ(x) = (λ0 − λ∞)·exp(−λ'0·x / (λ0 − λ∞)) + λ∞.

    λ0 at zero error, λ∞ for large errors, λ'0 the slope at zero; x the error's infinity norm (as ViSP takes it).
    High near the goal, where a fixed gain is too slow to hold a moving target, low far away, where it would ask
    for speeds the arm does not have."""
    if not (gain_zero > gain_infinity > 0 and slope_zero > 0):
        raise InvalidInputError(
            f"adaptive gain needs λ0 > λ∞ > 0 and λ'0 > 0, got {gain_zero}, {gain_infinity}, {slope_zero}"
        )
    a = gain_zero - gain_infinity
    return a * float(np.exp(-slope_zero * error_norm / a)) + gain_infinity
