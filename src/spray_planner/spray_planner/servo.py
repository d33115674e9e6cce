"""The visual servo of one target: the improved potential field with IBVS, the baseline of reference [6], or a peer
(the ablation's variants, the constrained MPC of mpc_servo.py).

One object per target. It keeps the current plan (a trajectory relative to the crop, eq. 15, and its image-space
waypoints s_k*) and the time it was made, replans when the measured features leave the plan, and returns the
camera twist of eq. (17) or of the baseline. Both the offline paper reproduction and the planner node use it.
"""

from dataclasses import dataclass, replace

import numpy as np

from spray_core.arm_model import QD_MAX, QDD_MAX
from spray_core.camera import PinholeCamera
from spray_core.errors import InvalidInputError
from spray_core.methods import (
    ADAPTIVE_IBVS,
    BASELINE,
    BASELINE_FEEDFORWARD,
    METHODS,
    MPC_SERVO,
    PF_ATTRACTION,
    PF_FOV,
    POTENTIAL_FIELD,
)

from .ibvs import adaptive_gain, baseline_velocity, ibvs_velocity
from .mpc_servo import JointLimits, Lead, MpcParams, mpc_velocity
from .potential_field import (
    ArmInterface,
    Plan,
    PotentialFieldParams,
    feature_error,
    plan_trajectory,
)

# The potential-field methods and the constraint terms each keeps: (field of view, joint limits). A term the caller's
# parameters switch off stays off (the paper's scenarios switch them one by one).
FIELD_TERMS = {POTENTIAL_FIELD: (True, True), PF_FOV: (True, False), PF_ATTRACTION: (False, False)}
# The adaptive gain's shape: ViSP's example vpAdaptiveGain(4, 0.4, 30) (λ0, λ∞, λ'0 for errors in normalized image
# units) scaled with λ0 = the servo gain, so one gain sweep covers it like the other methods.
ADAPTIVE_INFINITY_RATIO = 0.1  # λ∞ / λ0
ADAPTIVE_SLOPE_RATIO = 7.5  # λ'0 / λ0


@dataclass
class ServoOutput:
    twist: np.ndarray  # camera twist over the servoed DOF, optical frame
    waypoint: np.ndarray  # the s_k* it tracked (s* for the baseline)
    replanned: bool
    plan: Plan | None


class VisualServo:
    def __init__(
        self,
        camera: PinholeCamera,
        method: str,
        gain: float,
        params: PotentialFieldParams,
        replan_threshold_px: float = 25.0,
        mpc: MpcParams | None = None,
    ):
        if method not in METHODS:
            raise InvalidInputError(f"method must be one of {METHODS}, got {method!r}")
        if method == MPC_SERVO and params.dof != 3:
            raise InvalidInputError(f"the MPC servo servoes the translation (dof 3), got dof {params.dof}")
        if gain <= 0 or not np.isfinite(gain):
            raise InvalidInputError(f"servo gain must be positive, got {gain}")
        if method in FIELD_TERMS:
            fov, joints = FIELD_TERMS[method]
            params = replace(
                params, use_fov=params.use_fov and fov, use_joint_limits=params.use_joint_limits and joints
            )
        self.camera, self.method, self.gain, self.params = camera, method, gain, params
        self.replan_threshold_px = replan_threshold_px
        self.mpc = mpc or MpcParams()  # the MPC servo's (method mpc)
        self.plan: Plan | None = None
        self._plan_goal = None
        self.plan_time = 0.0
        self.replans = 0

    def reset(self) -> None:
        self.plan = None
        self.replans = 0

    def _step_index(self, t: float) -> int:
        return int(round((t - self.plan_time) / self.params.visual_period))

    def command(
        self,
        t: float,
        s: np.ndarray,
        s_star: np.ndarray,
        depth: float,
        v_target: np.ndarray,
        v_camera: np.ndarray,
        arm: ArmInterface | None = None,
        q: np.ndarray | None = None,
        lead: Lead | None = None,
    ) -> ServoOutput:
        """The twist for the features `s` measured at time `t` (s).

        `v_target`: the crop's velocity relative to the arm base, in the camera frame (servoed DOF);
        `v_camera`: the camera's current velocity, same frame (the plan's initial relative velocity). The MPC also
        needs the joints `q` (with `arm`) and what happens before its command acts (`lead`; None: nothing).
        """
        dof = self.params.dof
        if self.method == MPC_SERVO:
            return self._mpc(s, s_star, depth, v_target, arm, q, lead or Lead())
        if self.method == BASELINE:
            return ServoOutput(
                baseline_velocity(self.camera, s, s_star, depth, self.gain, dof=dof), s_star, False, None
            )
        if self.method in (BASELINE_FEEDFORWARD, ADAPTIVE_IBVS):  # straight to s*, with the crop's velocity
            gain = self.gain
            if self.method == ADAPTIVE_IBVS:
                error = np.max(np.abs(feature_error(s, s_star)[:3])) / self.camera.fx  # normalized image units
                gain = adaptive_gain(
                    error, self.gain, ADAPTIVE_INFINITY_RATIO * self.gain, ADAPTIVE_SLOPE_RATIO * self.gain
                )
            v_t = np.zeros(dof)
            v_t[: min(dof, len(v_target))] = np.asarray(v_target)[:dof]
            return ServoOutput(ibvs_velocity(self.camera, s, s_star, depth, gain, v_t, dof=dof), s_star, False, None)
        replanned = False
        k = self._step_index(t) if self.plan is not None else 0
        goal_moved = self.plan is not None and np.max(np.abs(feature_error(self._plan_goal, s_star)[:3])) > 2.0
        if (
            self.plan is None
            or goal_moved
            or np.max(np.abs(feature_error(s, self.plan.waypoint(k))[:3])) > self.replan_threshold_px
        ):
            v_t = np.zeros(dof)
            v_t[: min(dof, len(v_target))] = np.asarray(v_target)[:dof]
            v_c = np.zeros(dof)
            v_c[: min(dof, len(v_camera))] = np.asarray(v_camera)[:dof]
            self.plan = plan_trajectory(self.camera, s, depth, s_star, v_c - v_t, self.params, arm, lazy=True)
            self._plan_goal = np.array(s_star, dtype=float)
            self.plan_time, k, replanned = t, 0, True
            self.replans += 1
        wp = self.plan.waypoint(k)
        v_t = np.zeros(dof)
        v_t[: min(dof, len(v_target))] = np.asarray(v_target)[:dof]
        twist = ibvs_velocity(
            self.camera, s, wp, depth, self.gain, v_t, self.plan.waypoint_rate(k, self.params.visual_period), dof=dof
        )
        return ServoOutput(twist, wp, replanned, self.plan)

    def _mpc(self, s, s_star, depth, v_target, arm: ArmInterface | None, q, lead: Lead) -> ServoOutput:
        if arm is None or q is None:
            raise InvalidInputError("the MPC servo needs the arm's interface and its joints")
        q = np.asarray(q, dtype=float)
        joints = JointLimits(q[:3], arm.q_min, arm.q_max, QD_MAX[:3], QDD_MAX[:3])
        region = self.params.fov_region if self.params.use_fov else None
        out = mpc_velocity(  # out.broken (its momentum took it past the range or the view) is the driver's to catch
            self.camera,
            s,
            s_star,
            depth,
            v_target,
            arm.tool_jacobian(q),
            joints,
            self.params.visual_period,
            lead,
            region,
            self.mpc,
        )
        return ServoOutput(out.twist, np.asarray(s_star, dtype=float), False, None)
