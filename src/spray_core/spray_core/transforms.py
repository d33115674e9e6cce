"""Homogeneous transforms with numpy (4x4 matrices, REP-103 right-handed frames)."""

import math

import numpy as np


def rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll), the URDF/REP-103 fixed-axis convention."""
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def make_transform(rotation: np.ndarray | None = None, translation=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    if rotation is not None:
        T[:3, :3] = rotation
    T[:3, 3] = translation
    return T


def invert(T: np.ndarray) -> np.ndarray:
    R, p = T[:3, :3], T[:3, 3]
    Ti = np.eye(4)
    Ti[:3, :3] = R.T
    Ti[:3, 3] = -R.T @ p
    return Ti


def apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Transform an (N, 3) array (or a single 3-vector) of points."""
    pts = np.asarray(points, dtype=float)
    return pts @ T[:3, :3].T + T[:3, 3]


def quaternion_of(R: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix, w >= 0. Shepperd's method: the largest of the four diagonal
    combinations is the square root taken, the rest come from off-diagonal sums, so every component is exact to
    rounding (a square root of each loses half the digits of a small component: 1e-8 instead of 1e-16)."""
    m = np.asarray(R, dtype=float)[:3, :3].tolist()  # plain floats: 10x faster than numpy scalars here
    trace = m[0][0] + m[1][1] + m[2][2]
    diagonal = (m[0][0], m[1][1], m[2][2], trace)
    i = diagonal.index(max(diagonal))
    if i == 3:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = [(m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s, s / 4.0]
    else:
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + m[i][i] - m[j][j] - m[k][k], 0.0))
        q = [0.0, 0.0, 0.0, (m[k][j] - m[j][k]) / s]
        q[i], q[j], q[k] = s / 4.0, (m[j][i] + m[i][j]) / s, (m[k][i] + m[i][k]) / s
    if q[3] < 0.0:
        q = [-v for v in q]
    return float(q[0]), float(q[1]), float(q[2]), float(q[3])


def rpy_of(R: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) with R = rpy_matrix(roll, pitch, yaw), pitch in [-pi/2, pi/2] (URDF's convention)."""
    pitch = float(np.arctan2(-R[2, 0], np.hypot(R[0, 0], R[1, 0])))
    if np.hypot(R[0, 0], R[1, 0]) < 1e-12:  # gimbal lock: only roll - yaw (or roll + yaw) is defined
        return float(np.arctan2(-R[1, 2], R[1, 1])), pitch, 0.0
    return float(np.arctan2(R[2, 1], R[2, 2])), pitch, float(np.arctan2(R[1, 0], R[0, 0]))


def yaw_of(R: np.ndarray) -> float:
    """Rotation about z of a rotation matrix (exact when R is a pure yaw)."""
    return float(np.arctan2(R[1, 0], R[0, 0]))


# Optical frame (z forward, x right, y down) of a camera whose body frame looks along +x (REP-103 camera link).
OPTICAL_FROM_BODY = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]).T
