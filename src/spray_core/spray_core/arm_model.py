"""Kinematic model of the 4-axis spray arm (stand-in for the ZUTO460 desktop arm of Zhao et al. 2020).

Joints and conventions
----------------------
Active joints ``q = (q1, q2, q3, q4)`` = (waist yaw about z, shoulder pitch about y, elbow pitch about y,
wrist roll about z). A parallelogram keeps the flange level; the URDF models it as a passive ``wrist_pitch``
joint which this module always sets to ``-(q2 + q3)`` (URDF ``<mimic>`` cannot express a sum, and Pinocchio is
loaded with ``mimic=False`` anyway). Frames follow REP-103 in ``arm_base_link``: x forward (robot travel
direction), y left, z up. ``q2 < 0`` raises the upper arm above horizontal, ``q3 > 0`` folds the forearm
down, ``q1 < 0`` turns the arm to the right. The tool therefore has exactly four DOF: translation in x, y, z
and a yaw about the vertical, ``psi = q1 + q4`` (the heading, in ``arm_base_link``, of the x axis of
``tool_flange`` and ``nozzle_link``).

Geometry (from ``urdf/spray_arm.urdf``, which documents every number)
--------------------------------------------------------------------
* ``arm_base_link``: centre of the mounting face, on the waist axis; callers add the mount transform. On the
  level platform it is ``ARM_MOUNT_HEIGHT`` = 0.38 m above ground.
* shoulder axis 0.10 m above ``arm_base_link``; upper arm 0.22 m; forearm 0.22 m; wrist roll axis 0.02 m
  forward of and 0.04 m below the wrist pitch axis (reach 0.22 + 0.22 + 0.02 = 0.46 m); tool flange 0.02 m
  below the roll joint; nozzle tip 0.175 m below the flange on the roll axis (its position ignores q4).
* ``nozzle_link``: z axis pointing DOWN along the spray, x axis = flange x.
* ``hand_camera_link`` (REP-103 body: x along the optical axis) and ``hand_camera_optical`` (z straight down,
  x right and y down in the image): optical centre at (-0.011, -0.018) m in the flange's x, y from the nozzle tip, at
  the nozzle tip's height, so the camera depth to a leaf is the nozzle height above it.

Camera mounting (image-space planning depends on it)
----------------------------------------------------
With tool yaw ``psi = q1 + q4`` the image axes are, in ``arm_base_link``::

    u (optical x) = (sin psi, -cos psi, 0)      at psi = 0: base -y (the robot's right)
    v (optical y) = (-cos psi, -sin psi, 0)     at psi = 0: base -x (backwards; the image top looks forward)
    optical z     = (0, 0, -1)                  always straight down

The nozzle sits at ``NOZZLE_IN_CAMERA`` = (-0.018, -0.011, 0) m in the optical frame: a leaf is under the nozzle
when its centroid is imaged at ``u = c_u - f * 0.018 / Z``, ``v = c_v - f * 0.011 / Z`` (up-left of the centre,
like the paper's s* = (237, 189) in its 640x480 image).

Jacobians
---------
``camera_jacobian`` is the 6x4 Jacobian of the frame twist (v, w) with respect to the four active joint
velocities: Pinocchio's 6x5 frame Jacobian times the mapping whose passive column is ``-(col_q2 + col_q3)``.
Because the tool stays level, the rows ``wx`` and ``wy`` are identically zero (to rounding) in both
references for every frame on the tool, so ``reduced_camera_jacobian`` keeps rows (vx, vy, vz, wz). In the
camera reference ``wz`` is about the downward optical axis, i.e. ``wz_camera = -(q1' + q4')``.

Inverse kinematics
------------------
Closed form and unique inside the limits: within q2 in (-2.0, -0.2), q3 in (0.9, 2.0) the wrist is always in
front of the waist axis, so q1 is the azimuth of the roll axis, the 2-link shoulder/elbow problem has a single
branch with q3 > 0, and q4 = psi - q1 wrapped to [-pi, pi). ``q_seed`` only breaks the tie at q4 = +-pi.

Reachable spray region with margin
----------------------------------
The paper's joint ranges are narrow (q3 spans only 1.1 rad), so the reachable set is a thin annular shell
around the waist axis. For the nozzle, with every joint at least 0.15 rad inside its limits (checked by the
unit tests):

* nozzle 0.13-0.42 m above ground (all canopy heights 0.05-0.25 m with h = h1 + 2.8 d, d = 0.03-0.06 m):
  horizontal distance from the waist axis r in [0.29, 0.33] m (``REACH_RADIUS``, ``REACH_HEIGHT``);
* nozzle 0.20-0.35 m above ground (the central canopies): r in [0.29, 0.38] m;
* azimuth (= q1) in [-1.55, 0.35] rad (``REACH_AZIMUTH``), i.e. from 89 deg right to 20 deg left of forward;
* any tool yaw with |q4| <= pi - 0.15.

Without margin the shell is r in ~[0.26, 0.375] m over the full height range (at 0.30 m above ground it is
~0.25-0.41 m; its inner edge moves in to ~0.18 m only at 0.42 m). Closer than 0.20 m or further than 0.42 m
from the waist axis nothing between 0.15 and 0.40 m above ground is reachable at all. The paper's joint-limit
influence distance (0.3 rad) therefore overlaps most of the workspace; only r ~0.31-0.37 m at 0.20-0.35 m
above ground, azimuth in [-1.4, 0.2] rad, is clear of it.

No ROS import here: this module is shared by nodes and offline tools. An ArmModel keeps one Pinocchio Data
object, so use one instance per thread.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio

ACTIVE_JOINTS = ("waist", "shoulder", "elbow", "wrist_roll")  # joint names in the URDF
NOZZLE_IN_CAMERA = np.array([-0.018, -0.011, 0.0])  # m, nozzle tip in hand_camera_optical (from the URDF; tested)
PASSIVE_JOINT = "wrist_pitch"  # parallelogram joint, always -(q2 + q3)
NOZZLE_FRAME = "nozzle_link"
CAMERA_FRAME = "hand_camera_optical"

# Joint ranges of the paper (rad) for q1..q3; the wrist roll turns +-pi.
Q_MIN = np.array([-1.7, -2.0, 0.9, -np.pi])
Q_MAX = np.array([0.5, -0.2, 2.0, np.pi])
# Joint velocity (rad/s) and acceleration (rad/s^2) limits: engineering estimates for a stepper-driven desktop
# arm of the ZUTO460 class carrying ~0.1 kg (such arms quote a few hundred deg/s unloaded; these are derated).
# The waist moves the whole arm and is the slowest; the roll servo only turns the tool. At 0.3 m/s platform
# speed and r = 0.3 m, tracking needs ~1 rad/s at the waist, so these leave headroom for the approach.
QD_MAX = np.array([2.0, 2.5, 2.5, 3.0])
QDD_MAX = np.array([6.0, 8.0, 8.0, 12.0])
# Height of arm_base_link above ground on the level platform (m): chosen so the reachable shell covers the
# nozzle heights 0.13-0.42 m of the paper's spray rule h = h1 + 2.8 d.
ARM_MOUNT_HEIGHT = 0.38

# Spray region reachable with every joint >= 0.15 rad inside its limits (see the module docstring).
REACH_RADIUS = (0.29, 0.33)  # m, horizontal distance of the nozzle from the waist axis
REACH_HEIGHT = (0.13, 0.42)  # m, nozzle above ground (arm_base_link at ARM_MOUNT_HEIGHT)
REACH_AZIMUTH = (-1.55, 0.35)  # rad, atan2(y, x) of the nozzle in arm_base_link
# m, no frame of the arm gets further from the waist axis over the joint ranges (0.437 m sampled, the nozzle's;
# tested): two arms whose waist axes are 2 x this apart can never touch
ARM_HORIZONTAL_EXTENT = 0.45

# Next to this file both in the source tree and when installed (setup.py ships urdf/*.urdf as package_data).
URDF_PATH = Path(__file__).resolve().parent / "urdf" / "spray_arm.urdf"

_REFERENCES = {"camera": pinocchio.ReferenceFrame.LOCAL, "base": pinocchio.ReferenceFrame.LOCAL_WORLD_ALIGNED}
_GEOMETRY_TOL = 1e-9


def _vector(x, n: int, name: str) -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values: {arr}")
    return arr


def _wrap(angle: float) -> float:
    """Angle in [-pi, pi)."""
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class ArmModel:
    """Forward/inverse kinematics and Jacobians of the spray arm, on top of Pinocchio."""

    def __init__(self, urdf_path=URDF_PATH):
        self.urdf_path = Path(urdf_path)
        if not self.urdf_path.is_file():
            raise ValueError(f"URDF not found: {self.urdf_path}")
        # mimic=False: every URDF joint (the passive wrist pitch included) is an independent Pinocchio joint.
        self.model = pinocchio.buildModelFromUrdf(str(self.urdf_path), mimic=False)
        self.data = self.model.createData()
        names = (*ACTIVE_JOINTS, PASSIVE_JOINT)
        for name in names:
            if not self.model.existJointName(name):
                raise ValueError(f"URDF {self.urdf_path} has no joint {name!r}")
        self._jid = {name: self.model.getJointId(name) for name in names}
        for name in names:
            if self.model.joints[self._jid[name]].nq != 1:
                raise ValueError(f"joint {name!r} must be a 1-DOF revolute joint")
        self._idx_q = {name: self.model.joints[self._jid[name]].idx_q for name in names}

        # Active joint velocities -> Pinocchio velocity: identity on the active joints, and the parallelogram
        # makes the passive wrist pitch move at -(q2' + q3').
        self._mapping = np.zeros((self.model.nv, 4))
        for i, name in enumerate(ACTIVE_JOINTS):
            self._mapping[self.model.joints[self._jid[name]].idx_v, i] = 1.0
        self._mapping[self.model.joints[self._jid[PASSIVE_JOINT]].idx_v, [1, 2]] = -1.0

        self._frame_ids: dict[str, int] = {}
        self._read_geometry()

    # ------------------------------------------------------------------------------------------- geometry
    def _read_geometry(self) -> None:
        """Read the link lengths the closed-form IK needs from the URDF; check the structure it assumes."""
        for name in (*ACTIVE_JOINTS, PASSIVE_JOINT):
            rot = self.model.jointPlacements[self._jid[name]].rotation
            if not np.allclose(rot, np.eye(3), atol=_GEOMETRY_TOL):
                raise ValueError(f"joint {name!r}: the closed-form IK needs an origin without rotation")
        pinocchio.forwardKinematics(self.model, self.data, self.full_configuration(np.zeros(4)))
        pos = {name: self.data.oMi[self._jid[name]].translation.copy() for name in self._jid}
        # All joints in the x-z plane of the waist (no lateral offsets), waist axis through the origin, upper
        # arm and forearm horizontal at zero angle.
        if not (
            np.allclose([p[1] for p in pos.values()], 0.0, atol=_GEOMETRY_TOL)
            and abs(pos["waist"][0]) < _GEOMETRY_TOL
            and abs(pos["elbow"][2] - pos["shoulder"][2]) < _GEOMETRY_TOL
            and abs(pos[PASSIVE_JOINT][2] - pos["elbow"][2]) < _GEOMETRY_TOL
        ):
            raise ValueError(f"URDF {self.urdf_path} does not have the planar arm structure the IK assumes")
        self.shoulder_offset = pos["shoulder"][[0, 2]]  # (x, z) of the shoulder axis in the arm plane
        self.upper_arm_length = float(pos["elbow"][0] - pos["shoulder"][0])
        self.forearm_length = float(pos[PASSIVE_JOINT][0] - pos["elbow"][0])
        # Roll axis relative to the wrist pitch axis, in the level wrist frame: forward and down.
        self.wrist_offset = pos["wrist_roll"][[0, 2]] - pos[PASSIVE_JOINT][[0, 2]]
        self._roll_origin_q0 = pos["wrist_roll"]
        self._tool_offsets: dict[str, np.ndarray] = {}  # per tool frame, see _tool_offset

    def _frame_id(self, frame: str) -> int:
        if frame not in self._frame_ids:
            if not isinstance(frame, str) or not self.model.existFrame(frame):
                raise ValueError(f"unknown frame {frame!r}")
            self._frame_ids[frame] = self.model.getFrameId(frame)
        return self._frame_ids[frame]

    # ----------------------------------------------------------------------------------------- kinematics
    def full_configuration(self, q4: np.ndarray) -> np.ndarray:
        """Pinocchio configuration for the 4 active joints, with the passive wrist pitch at -(q2 + q3)."""
        q = _vector(q4, 4, "q")
        full = pinocchio.neutral(self.model)
        for value, name in zip(q, ACTIVE_JOINTS, strict=True):
            full[self._idx_q[name]] = value
        full[self._idx_q[PASSIVE_JOINT]] = -(q[1] + q[2])
        return full

    def frame_pose(self, q, frame: str) -> tuple[np.ndarray, np.ndarray]:
        """(R, p) of ``frame`` in arm_base_link: R maps frame axes to base axes."""
        fid = self._frame_id(frame)
        pinocchio.framesForwardKinematics(self.model, self.data, self.full_configuration(q))
        placement = self.data.oMf[fid]
        return placement.rotation.copy(), placement.translation.copy()

    def camera_pose(self, q) -> tuple[np.ndarray, np.ndarray]:
        return self.frame_pose(q, CAMERA_FRAME)

    def nozzle_pose(self, q) -> tuple[np.ndarray, np.ndarray]:
        return self.frame_pose(q, NOZZLE_FRAME)

    def camera_jacobian(self, q, frame: str = CAMERA_FRAME, reference: str = "camera") -> np.ndarray:
        """6x4 Jacobian: twist (v, w) of ``frame`` per active joint velocity.

        reference="camera": v and w in the frame's own axes (Pinocchio LOCAL); reference="base": in
        arm_base_link axes at the frame origin (LOCAL_WORLD_ALIGNED).
        """
        if reference not in _REFERENCES:
            raise ValueError(f"reference must be one of {sorted(_REFERENCES)}, got {reference!r}")
        fid = self._frame_id(frame)
        full = self.full_configuration(q)
        jac = pinocchio.computeFrameJacobian(self.model, self.data, full, fid, _REFERENCES[reference])
        return jac @ self._mapping

    def reduced_camera_jacobian(self, q, reference: str = "camera", frame: str = CAMERA_FRAME) -> np.ndarray:
        """4x4 rows (vx, vy, vz, wz) of camera_jacobian; rows wx, wy are zero because the tool stays level."""
        return self.camera_jacobian(q, frame=frame, reference=reference)[[0, 1, 2, 5], :]

    # ------------------------------------------------------------------------------------------------- IK
    def inverse_kinematics(
        self, position, yaw: float = 0.0, frame: str = NOZZLE_FRAME, q_seed=None, check_limits: bool = True
    ) -> np.ndarray:
        """Active joints placing ``frame`` at ``position`` (arm_base_link) with tool yaw ``yaw`` = q1 + q4.

        ``frame`` must be rigidly attached to the tool (nozzle, camera, flange). Raises ValueError when the
        position is out of reach or, with ``check_limits``, when the (unique) solution violates the joint limits
        (the planner asks without the check, to push a plan back from beyond a limit).
        """
        p = _vector(position, 3, "position")
        yaw = float(_vector([yaw], 1, "yaw")[0])
        seed = None if q_seed is None else _vector(q_seed, 4, "q_seed")
        q_many, rho, wrist_dist = self._ik_many(p[None, :], yaw, frame)
        if rho[0] < 1e-9:
            raise ValueError(f"position {p} of {frame!r} puts the wrist on the waist axis: out of reach")
        if np.isnan(q_many[0, 2]):
            l2, l3 = self.upper_arm_length, self.forearm_length
            raise ValueError(
                f"position {p} of {frame!r} is out of reach: wrist {wrist_dist[0]:.4f} m from the shoulder, "
                f"reachable {abs(l2 - l3):.4f}-{l2 + l3:.4f} m"
            )
        q1, q2, q3 = (float(v) for v in q_many[0, :3])
        q4 = _wrap(yaw - q1)
        if seed is not None:
            # q4 = -pi and q4 = +pi are the same tool yaw; keep the one nearer the seed.
            q4 = min((c for c in (q4, q4 + 2.0 * np.pi) if c <= np.pi), key=lambda c: abs(c - seed[3]))
        q = np.array([q1, q2, q3, q4])

        margins = self.limit_margins(q)
        if check_limits and np.any(margins < 0.0):
            bad = ", ".join(
                f"{ACTIVE_JOINTS[i]}={q[i]:.4f} not in [{Q_MIN[i]:.4f}, {Q_MAX[i]:.4f}]"
                for i in np.flatnonzero(margins < 0.0)
            )
            raise ValueError(f"position {p} (yaw {yaw:.4f}) of {frame!r} violates the joint limits: {bad}")
        return q

    def inverse_kinematics_many(self, positions, yaw: float = 0.0, frame: str = NOZZLE_FRAME) -> np.ndarray:
        """`inverse_kinematics` of N positions (N x 3, arm_base_link) at one tool yaw, vectorized and without
        the limit check: an N x 4 array, a row of NaN where a position is out of reach (check the limits with
        `limit_margins` per row). The scalar solution (to rounding) where it exists."""
        pts = np.asarray(positions, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise ValueError(f"positions must have shape (N, 3), got {pts.shape}")
        return self._ik_many(pts, float(_vector([yaw], 1, "yaw")[0]), frame)[0]

    def _tool_offset(self, frame: str) -> np.ndarray:
        """The frame's offset from the wrist roll axis at q = 0 (tool axes = base axes); constant per frame."""
        fid = self._frame_id(frame)
        if self.model.frames[fid].parentJoint != self._jid["wrist_roll"]:
            raise ValueError(f"frame {frame!r} is not attached to the tool: IK is only for tool frames")
        if frame not in self._tool_offsets:
            pinocchio.framesForwardKinematics(self.model, self.data, self.full_configuration(np.zeros(4)))
            self._tool_offsets[frame] = self.data.oMf[fid].translation - self._roll_origin_q0
        return self._tool_offsets[frame]

    def _ik_many(self, points: np.ndarray, yaw: float, frame: str):
        """(q N x 4 with q1 wrapped as atan2 gives it and q4 in [-pi, pi), NaN rows out of reach; rho, the wrist's
        distance from the waist axis; the wrist's distance from the shoulder)."""
        # The tool only yaws, so the frame's offset from the roll axis just rotates by the tool yaw.
        roll_points = points - _rot_z(yaw) @ self._tool_offset(frame)
        rho = np.hypot(roll_points[:, 0], roll_points[:, 1])
        q1 = np.arctan2(roll_points[:, 1], roll_points[:, 0])
        # Wrist pitch axis relative to the shoulder, in the arm plane (x along the arm, z up).
        x = rho - self.wrist_offset[0] - self.shoulder_offset[0]
        z = roll_points[:, 2] - self.wrist_offset[1] - self.shoulder_offset[1]
        l2, l3 = self.upper_arm_length, self.forearm_length
        cos_q3 = (x * x + z * z - l2 * l2 - l3 * l3) / (2.0 * l2 * l3)
        reach = (np.abs(cos_q3) <= 1.0 + 1e-12) & (rho >= 1e-9)
        # Elbow bent with q3 > 0 (forearm folded down): the only branch inside q3 in (0.9, 2.0).
        q3 = np.arccos(np.clip(cos_q3, -1.0, 1.0))
        elevation = np.arctan2(z, x) + np.arctan2(l3 * np.sin(q3), l2 + l3 * np.cos(q3))
        q2 = -_wrap(elevation)  # a negative pitch about +y raises the arm
        q4 = _wrap(yaw - q1)
        q = np.stack([q1, q2, q3, q4], axis=1)
        q[~reach] = np.nan
        return q, rho, np.hypot(x, z)

    # --------------------------------------------------------------------------------------------- limits
    def limit_margins(self, q) -> np.ndarray:
        """Distance (rad) of each active joint to its nearest limit; negative when outside the range. Also for
        an N x 4 array of configurations (one row each)."""
        q = np.asarray(q, dtype=float)
        if q.ndim == 2 and q.shape[1] == 4:
            if not np.all(np.isfinite(q)):
                raise ValueError("q contains non-finite values")
        else:
            q = _vector(q, 4, "q")
        return np.minimum(q - Q_MIN, Q_MAX - q)

    def within_limits(self, q, margin: float = 0.0) -> bool:
        """True when every active joint is at least ``margin`` rad inside its range (limits included)."""
        margin = float(_vector([margin], 1, "margin")[0])
        return bool(np.all(self.limit_margins(q) >= margin))
