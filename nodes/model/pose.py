"""Pose utilities: elementary rotations, Z-Y-X Euler angles, the paper's 9-vector f(R)
(eq. 4), projection onto SO(3), the orientation metric of eq. (16), and quaternions for the
wire (ROS order x, y, z, w). All numpy, all plain functions.

Conventions
- Rotations are 3x3 numpy arrays that map vectors of the child frame into the parent
  frame (``p_world = R_world_ee @ p_ee``).
- Table 1's "Z-Y-X Euler angles" ``(a, b, c)`` are read as ``R = Rz(a) Ry(b) Rx(c)``
  (yaw about z, then pitch about the new y, then roll about the newest x).
- ``theta = f(R)`` is the three COLUMNS of R stacked, ``[R[:,0], R[:,1], R[:,2]]`` (eq. 4);
  with numpy that is ``R.reshape(9, order="F")``.
"""
from __future__ import annotations

import numpy as np
import numpy.typing as npt

from mmpc.errors import ModelError

__all__ = [
    "rot_x", "rot_y", "rot_z", "rot_zyx", "zyx_from_rot", "skew",
    "vec9", "mat_from_vec9", "project_so3", "so3_distance",
    "orientation_error_metric", "rotation_angle", "quat_from_rot", "rot_from_quat",
    "is_rotation",
]


def rot_x(angle_rad: float) -> np.ndarray:
    """Rotation about x by ``angle_rad``."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle_rad: float) -> np.ndarray:
    """Rotation about y by ``angle_rad``."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle_rad: float) -> np.ndarray:
    """Rotation about z by ``angle_rad``."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_zyx(a_rad: float, b_rad: float, c_rad: float) -> np.ndarray:
    """Table 1's Z-Y-X Euler angles: ``R = Rz(a) Ry(b) Rx(c)``."""
    return rot_z(a_rad) @ rot_y(b_rad) @ rot_x(c_rad)


def zyx_from_rot(R: np.ndarray) -> np.ndarray:
    """Inverse of :func:`rot_zyx`: ``(a, b, c)`` with b in [-pi/2, pi/2], a, c in (-pi, pi].

    At the gimbal lock (|b| = pi/2) only a -/+ c is defined: c is set to 0.
    """
    R = np.asarray(R, dtype=float)
    cos_b = np.hypot(R[0, 0], R[1, 0])
    b = np.arctan2(-R[2, 0], cos_b)
    if cos_b > 1e-12:
        a = np.arctan2(R[1, 0], R[0, 0])
        c = np.arctan2(R[2, 1], R[2, 2])
    else:  # gimbal lock: column 1 of R is Rz(a) e_y whatever the sign of b
        a = np.arctan2(-R[0, 1], R[1, 1])
        c = 0.0
    return np.array([a, b, c])


def skew(v: np.ndarray) -> np.ndarray:
    """S(v) with ``S(v) @ x == np.cross(v, x)``."""
    x, y, z = np.asarray(v, dtype=float).reshape(3)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def vec9(R: np.ndarray) -> np.ndarray:
    """The paper's f(R), eq. (4): the three columns of R stacked into a 9-vector."""
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        raise ModelError(f"vec9: expected a 3x3 matrix, got shape {R.shape}")
    return R.reshape(9, order="F").copy()


def mat_from_vec9(theta: np.ndarray) -> np.ndarray:
    """Inverse of :func:`vec9`: the 3x3 matrix whose columns are theta[0:3], [3:6], [6:9].

    The result is not projected: an Euler-integrated theta is in general not on SO(3)
    (use :func:`project_so3`).
    """
    theta = np.asarray(theta, dtype=float).reshape(-1)
    if theta.size != 9:
        raise ModelError(f"mat_from_vec9: expected 9 numbers, got {theta.size}")
    return theta.reshape(3, 3, order="F").copy()


def project_so3(M: np.ndarray) -> np.ndarray:
    """Nearest rotation to M in the Frobenius norm (SVD, determinant forced to +1).

    M may be one 3x3 matrix or a stack (..., 3, 3), projected each in one batched SVD.
    """
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=float))
    s = np.sign(np.linalg.det(U @ Vt))
    U[..., :, 2] *= np.where(s == 0.0, 1.0, s)[..., None]  # U diag(1, 1, s)
    return U @ Vt


def so3_distance(M: np.ndarray) -> float:
    """Frobenius distance from M to the nearest rotation, ``||M - project_so3(M)||_F``."""
    return float(np.linalg.norm(np.asarray(M, dtype=float) - project_so3(M)))


def is_rotation(R: np.ndarray, tol: float = 1e-9) -> bool:
    """True if R is 3x3 with R R^T = I and det R = +1 (within ``tol``)."""
    R = np.asarray(R, dtype=float)
    return (R.shape == (3, 3) and np.allclose(R @ R.T, np.eye(3), atol=tol)
            and abs(np.linalg.det(R) - 1.0) < tol)


def orientation_error_metric(R: np.ndarray, R_ref: np.ndarray) -> float:
    """E = 3 - tr(R R_ref^T), eq. (16): 0 when aligned, 4 at a half turn (= 2 (1 - cos angle)).

    Equals half the squared norm of the paper's 9-vector error f(I) - f(R^T R_ref).
    """
    return float(3.0 - np.trace(np.asarray(R, dtype=float) @ np.asarray(R_ref, dtype=float).T))


def rotation_angle(R: np.ndarray, R_ref: np.ndarray | None = None) -> float:
    """Geodesic angle (rad) of R, or of R R_ref^T when a reference is given, in [0, pi]."""
    M = np.asarray(R, dtype=float) if R_ref is None else np.asarray(R, dtype=float) @ np.asarray(R_ref).T
    return float(np.arccos(np.clip((np.trace(M) - 1.0) / 2.0, -1.0, 1.0)))


def quat_from_rot(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w), ROS order, with w >= 0 (Shepperd's method)."""
    R = np.asarray(R, dtype=float)
    tr = np.trace(R)
    if tr > 0.0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s]
    q_xyzw = np.array(q)
    q_xyzw /= np.linalg.norm(q_xyzw)
    return -q_xyzw if q_xyzw[3] < 0.0 else q_xyzw


def rot_from_quat(q: npt.ArrayLike) -> np.ndarray:
    """Rotation matrix of the quaternion (x, y, z, w), ROS order; q is normalised first."""
    q = np.asarray(q, dtype=float).reshape(-1)
    n = np.linalg.norm(q) if q.size == 4 else 0.0
    if not np.isfinite(n) or n < 1e-12:
        raise ModelError(f"rot_from_quat: expected a non-zero finite quaternion (x, y, z, w), got {q.tolist()}")
    x, y, z, w = q / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
