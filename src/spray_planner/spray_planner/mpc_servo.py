"""A constrained visual servo: a small model-predictive QP over the next frames, solved each frame (issue 19's lead).

Where the potential field plans a path and the IBVS follows it at a gain, this servo asks directly for the camera
velocities of the next `horizon` frames that bring the features to s* soonest, within what the arm can do:

* Model (camera optical frame, the servoed translation, L̂ and the Jacobian held over the horizon). r_k is the
  camera's velocity relative to the crop over frame k (k = 1..N); r_1 acts `latency` s after this frame, the
  commands in flight until then being known (`Lead`):

      s_0 = s + L̂ (d_lead − v_t τ),    s_k = s_0 + T L̂ (r_1 + ... + r_k),    q̇_k = J⁻¹ (r_k + v_t)

  (τ the latency plus the image's age, d_lead the camera's displacement over it, v_t the crop's velocity and
  T the frame period).
* Cost: Σ_k |s_k − s*|² + ρ Σ_k |T L̂ (r_k − r_(k−1))|², plus a terminal ρ_N |T L̂ r_N|² (the leaf at rest in the
  image when the horizon ends; the spray waits for a centroid at rest). Every term is in pixels, so the weights
  are scale-free.
* Hard constraints: each joint's speed within `speed_share`·QD_MAX and its change per frame within
  `accel_share`·QDD_MAX·T (the driver's own rate limit, so the arm follows what is asked). Soft ones (a slack
  heavily penalized: the arm's momentum can make them infeasible): the joints inside their range by
  `joint_margin` at the end of every frame, the centroid inside the field-of-view region. A bound the current
  state already breaks is widened to the state.

The QP has 3N unknowns (N = 10: 30) and is solved with DAQP (a dual active-set solver for small dense QPs):
about 0.7 ms per frame with its matrices built, as much as the potential field's step (scripts/bench_planner.py
--compare methods --against mpc). Plain numpy and daqp: no ROS. Benchmarked against the potential field in
PLANNER_DECISIONS.md §9.20.
"""

from __future__ import annotations

from dataclasses import dataclass

import daqp
import numpy as np

from spray_core.camera import PinholeCamera
from spray_core.errors import InvalidInputError, require_finite

from .potential_field import reduced_interaction

DAQP_OPTIMAL, DAQP_SOFT_OPTIMAL = 1, 2  # exit flags: optimal; optimal with a soft constraint's slack used
DAQP_SOFT = 8  # the sense of a soft constraint
SOFT_TOLERANCE = 1e-3  # a soft constraint broken by more than this (px, rad, m) is reported


@dataclass(frozen=True)
class MpcParams:
    horizon: int = 10  # frames
    smoothness: float = 1.0  # ρ: px² of image acceleration per px² of error (benchmarked: PLANNER_DECISIONS §9.20)
    terminal: float = 2.0  # ρ_N: the relative image speed at the horizon's end
    speed_weight: float = 0.0  # ρ_v: the relative image speed at every frame (damping)
    accel_share: float = 0.9  # of QDD_MAX: the driver scales a larger change down, off the planned path
    speed_share: float = 0.95  # of QD_MAX
    joint_margin: float = 0.05  # rad inside each joint's range
    size_weight: float = 1.0  # the size error's weight against the centroid's (both px)

    def __post_init__(self):
        if self.horizon < 1 or not all(
            np.isfinite(x) and x >= 0 for x in (self.smoothness, self.terminal, self.joint_margin, self.size_weight)
        ):
            raise InvalidInputError(f"MPC parameters out of range: {self}")
        if not (0 < self.accel_share <= 1 and 0 < self.speed_share <= 1):
            raise InvalidInputError(f"MPC shares must be in (0, 1]: {self.accel_share}, {self.speed_share}")


@dataclass(frozen=True)
class JointLimits:
    """The servoed joints' state and limits (the ones `jacobian` maps from)."""

    q: np.ndarray
    q_min: np.ndarray
    q_max: np.ndarray
    qd_max: np.ndarray
    qdd_max: np.ndarray


@dataclass(frozen=True)
class Lead:
    """What happens before this frame's command acts: `delay` s (the latency plus the image's age), over which the
    camera moves by `displacement` (its optical frame, m), and `velocity`, the camera's velocity as that command
    starts to act (the last one sent, as the arm follows it)."""

    delay: float = 0.0
    displacement: np.ndarray | None = None
    velocity: np.ndarray | None = None


@dataclass
class MpcResult:
    twist: np.ndarray  # the camera velocity to command now (r_1 + v_t), optical frame
    predicted: np.ndarray  # (N, 3) the features predicted at the end of each frame
    broken: bool  # a soft constraint (the range, the view, the window) was broken: its momentum made it infeasible


def mpc_velocity(
    camera: PinholeCamera,
    s: np.ndarray,
    s_star: np.ndarray,
    depth: float,
    v_target: np.ndarray,
    jacobian: np.ndarray,
    joints: JointLimits,
    period: float,
    lead: Lead = Lead(),
    fov_region: tuple | None = None,
    params: MpcParams = MpcParams(),
) -> MpcResult:
    """The MPC's command for the features `s` (u, v, size) towards `s_star`; see the module doc.

    `v_target`: the crop's velocity relative to the arm base in the camera frame; `jacobian`: the 3x3 camera
    Jacobian (translation, optical frame) of the servoed joints at their position `joints.q`; `fov_region`: (u_min,
    u_max, v_min, v_max) for the centroid (None: unconstrained)."""
    s, s_star = np.asarray(s, dtype=float)[:3], np.asarray(s_star, dtype=float)[:3]
    v_t = np.asarray(v_target, dtype=float)[:3]
    J = np.asarray(jacobian, dtype=float)
    for name, x in (("features", s), ("s*", s_star), ("crop velocity", v_t), ("jacobian", J), ("depth", depth)):
        require_finite(name, x)
    if depth <= 0 or period <= 0 or J.shape != (3, 3):
        raise InvalidInputError(f"MPC: depth and period must be positive, the Jacobian 3x3 ({depth}, {period})")
    L = reduced_interaction(camera, s, depth, 3)
    d_lead, w0 = _lead(lead)
    s0 = s + L @ (d_lead - v_t * lead.delay)
    J_inv = np.linalg.inv(J)  # the caller keeps the arm away from its singularities (the driver's DLS does too)
    q_lead = np.asarray(joints.q, dtype=float)[:3] + J_inv @ d_lead
    outputs = []
    if fov_region is not None:  # the centroid s0 + T L[:2] Σ r_j inside the region
        umin, umax, vmin, vmax = fov_region
        outputs.append((L[:2], np.array([umin, vmin]) - s0[:2], np.array([umax, vmax]) - s0[:2]))
    x, predicted, broken = _horizon(
        s0 - s_star, L, np.diag([1.0, 1.0, params.size_weight]), w0 - v_t, J_inv, v_t, q_lead, joints, period,
        params, outputs,
    )  # fmt: skip
    return MpcResult(x[:3] + v_t, predicted + s_star, broken)


def _lead(lead: Lead) -> tuple[np.ndarray, np.ndarray]:
    d = np.zeros(3) if lead.displacement is None else np.asarray(lead.displacement, dtype=float)[:3]
    w0 = np.zeros(3) if lead.velocity is None else np.asarray(lead.velocity, dtype=float)[:3]
    require_finite("lead", np.concatenate([d, w0, [lead.delay]]))
    return d, w0


def _horizon(y0, G, W, r0, M, c, q_lead, joints: JointLimits, T, params: MpcParams, outputs):
    """The QP over x = (r_1, ..., r_N): the tracked error y_k = y0 + T G (r_1 + ... + r_k) to 0 (weighted by W), the
    joints' velocities q̇_k = M (r_k + c) within their speed, their change per frame and their range (from `q_lead`),
    and each output (P, lo, hi): lo <= P T (r_1 + ... + r_k) <= hi at every frame, widened to 0. Returns (x, the
    y_k, whether a soft constraint, the range's or an output's, was broken)."""
    n, m = params.horizon, 3
    nq = M.shape[0]
    sums = np.kron(np.tril(np.ones((n, n))), np.eye(m)) * T  # T Σ_{j<=k} r_j, stacked
    B = np.kron(np.eye(n), G) @ sums  # y_k − y0
    Wb = np.kron(np.eye(n), W)
    D = np.eye(m * n) - np.eye(m * n, k=-m)  # r_k − r_(k−1) (r_0 moved to the bounds)
    d0 = np.zeros(m * n)
    d0[:m] = r0
    Y0 = np.tile(np.asarray(y0, dtype=float), n)
    GT = np.kron(np.eye(n), T * G)  # relative velocities as y per frame
    H = B.T @ Wb @ B + params.smoothness * (GT @ D).T @ (GT @ D) + params.speed_weight * GT.T @ GT
    f = B.T @ Wb @ Y0 - params.smoothness * (GT @ D).T @ (GT @ d0)
    end = GT[-m:]
    H += params.terminal * end.T @ end
    H = 0.5 * (H + H.T) + 1e-9 * np.eye(m * n)

    Mb = np.kron(np.eye(n), M)
    qdd, qd = np.asarray(joints.qdd_max, dtype=float)[:nq], np.asarray(joints.qd_max, dtype=float)[:nq]
    step = params.accel_share * qdd * T
    shift = np.zeros(nq * n)
    shift[:nq] = M @ r0
    qd_now = M @ (r0 + c)
    cap = np.maximum(params.speed_share * qd, np.abs(qd_now))  # widened to the speed the joints have
    rows = [Mb @ D, Mb]
    upper = [np.tile(step, n) + shift, np.tile(cap, n) - np.tile(M @ c, n)]
    lower = [-np.tile(step, n) + shift, -np.tile(cap, n) - np.tile(M @ c, n)]
    lo_q = np.minimum(np.asarray(joints.q_min, dtype=float)[:nq] + params.joint_margin, q_lead)
    hi_q = np.maximum(np.asarray(joints.q_max, dtype=float)[:nq] - params.joint_margin, q_lead)
    drift = np.concatenate([(k + 1) * T * (M @ c) for k in range(n)])
    n_hard = sum(r.shape[0] for r in rows)  # the speed and its change per frame; the rest is soft
    rows.append(Mb @ sums)
    upper.append(np.tile(hi_q - q_lead, n) - drift)
    lower.append(np.tile(lo_q - q_lead, n) - drift)
    for P, lo, hi in outputs:
        P = np.atleast_2d(P)
        lo, hi = np.tile(np.minimum(lo, 0.0), n), np.tile(np.maximum(hi, 0.0), n)
        rows.append(np.kron(np.eye(n), P) @ sums)
        upper.append(hi)
        lower.append(lo)

    # the range and the outputs are soft: the arm's momentum may make them infeasible (a slack, heavily penalized)
    A = np.vstack(rows)
    bu, bl = np.concatenate(upper), np.concatenate(lower)
    sense = np.zeros(bu.size, dtype=np.int32)
    sense[n_hard:] = DAQP_SOFT
    x, _, flag, _ = daqp.solve(H, f, A, bu, bl, sense)
    if flag not in (DAQP_OPTIMAL, DAQP_SOFT_OPTIMAL):  # r = r0 meets the hard bounds: only a numerical failure
        raise InvalidInputError(f"MPC: the QP has no solution (DAQP exit flag {flag})")
    x = np.asarray(x, dtype=float)
    broken = float(np.max(np.maximum(A[n_hard:] @ x - bu[n_hard:], bl[n_hard:] - A[n_hard:] @ x), initial=0.0))
    return x, (Y0 + B @ x).reshape(n, m), broken > SOFT_TOLERANCE
