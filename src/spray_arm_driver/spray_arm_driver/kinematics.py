"""Camera twist -> joint velocities: the one mapping every part of the project uses (driver node, offline sim).

Damped least squares (Nakamura & Hanafusa; Maciejewski & Klein): q̇ = Jᵀ (J Jᵀ + μ² I)⁻¹ v, with the damping μ
raised smoothly only when the smallest singular value of J drops below `singular_threshold`, so away from
singularities the mapping is the exact inverse and near them the joint speeds stay bounded.
"""

from dataclasses import dataclass

import numpy as np

from spray_core.errors import InvalidInputError, require_finite


@dataclass(frozen=True)
class JointVelocityResult:
    qd: np.ndarray  # joint velocities, rad/s
    damping: float  # μ actually used (0 away from singularities)
    min_singular_value: float
    speed_scale: float  # 1.0, or the factor applied to respect the joint velocity limits


def damped_least_squares(J: np.ndarray, twist: np.ndarray, singular_threshold: float = 0.02, max_damping: float = 0.05):
    """q̇ solving J q̇ ≈ twist; returns (q̇, μ, σ_min)."""
    J = np.asarray(J, dtype=float)
    v = np.asarray(twist, dtype=float)
    require_finite("Jacobian", J)
    require_finite("twist", v)
    if J.ndim != 2 or J.shape[0] != v.size:
        raise InvalidInputError(f"Jacobian {J.shape} does not match a twist of {v.size} components")
    sigma_min = float(np.linalg.svd(J, compute_uv=False).min())
    if sigma_min >= singular_threshold:
        mu = 0.0
    else:
        mu = max_damping * np.sqrt(1.0 - (sigma_min / singular_threshold) ** 2)
    JJt = J @ J.T + (mu * mu) * np.eye(J.shape[0])
    qd = J.T @ np.linalg.solve(JJt, v)
    return qd, mu, sigma_min


def scale_to_velocity_limits(qd: np.ndarray, qd_max: np.ndarray) -> tuple[np.ndarray, float]:
    """Scale the whole vector (keeping the tool's direction of motion) so every |q̇_i| <= q̇_max_i."""
    qd = np.asarray(qd, dtype=float)
    ratio = np.max(np.abs(qd) / np.asarray(qd_max, dtype=float))
    scale = 1.0 if ratio <= 1.0 else 1.0 / ratio
    return qd * scale, scale


def twist_to_joint_velocities(
    J_reduced: np.ndarray,
    twist: np.ndarray,
    qd_max: np.ndarray,
    singular_threshold: float = 0.02,
    max_damping: float = 0.05,
) -> JointVelocityResult:
    """Tool twist (vx, vy, vz, ωz) in the camera frame -> limited joint velocities, via the 4x4 reduced Jacobian.

    A 3-vector twist means ωz = 0 (the camera keeps its heading: q4 turns against q1).
    """
    v = np.asarray(twist, dtype=float)
    if v.size == 3:
        v = np.append(v, 0.0)
    qd, mu, smin = damped_least_squares(J_reduced, v, singular_threshold, max_damping)
    qd, scale = scale_to_velocity_limits(qd, qd_max)
    return JointVelocityResult(qd, mu, smin, scale)
