"""Rigid transforms: SE(3) in 4x4 homogeneous matrices, rotations in 3x3.

Conventions (cell.md): ``T_a_b`` is the pose of frame b in frame a, so that
``p_a = T_a_b @ p_b``; lengths in mm, angles in radians. Degrees appear only in the
``*_deg`` helpers meant for configs and reports.

The paper's RPY convention is (Rz, Ry, Rx): ``R = Rz(rz) @ Ry(ry) @ Rx(rx)``, written
in that order, ``rpy = (rz, ry, rx)``. The inspection camera's preset pose of the
label, "(+/-180, 0, 0) deg", is ``R = Rz(pi)`` in this convention.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

#: Largest ``|R^T R - I|`` entry accepted as a rotation printed with rounded entries
#: (4 decimals leave about 2e-4, but the paper's own T_base_eth is 0.041 from orthonormal,
#: its x and y columns 92.3 deg apart, and T_robot_eih 0.0067; a wrong sign, a swapped
#: row or a wrong digit in a large entry goes well beyond 0.05).
ROTATION_TOLERANCE = 0.05


class NotARotationError(ValueError):
    """A matrix that should be a rotation is not one, beyond rounding."""


def as_array(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    """``value`` as a float64 array of exactly ``shape``; a readable error otherwise."""
    if isinstance(value, np.ndarray) and value.dtype == np.float64 and value.shape == shape:
        if np.isfinite(value).all():  # the common case, in inner loops: no conversion
            return value
        raise ValueError(f"{name} must be finite, got {value.tolist()}")
    if _has_non_number(value):
        raise ValueError(f"{name} must be numbers of shape {shape}, got {value!r}")
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"{name} must be numbers of shape {shape}, got {value!r}") from exc
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def _has_non_number(value: object) -> bool:
    """True for nested lists holding a bool or a string, which numpy would convert."""
    if isinstance(value, (bool, str, bytes, np.bool_)):
        return True
    if isinstance(value, np.ndarray):
        return value.dtype.kind not in "iuf"
    if isinstance(value, (list, tuple)):
        return any(_has_non_number(v) for v in value)
    return False


def make_T(R: np.ndarray, t_mm: Sequence[float] | np.ndarray) -> np.ndarray:
    """Homogeneous transform from a rotation (3, 3) and a translation (3,) in mm -> (4, 4)."""
    T = np.eye(4)
    T[:3, :3] = as_array("R", R, (3, 3))
    T[:3, 3] = as_array("t_mm", t_mm, (3,))
    return T


def translation(t_mm: Sequence[float] | np.ndarray) -> np.ndarray:
    """Pure translation by ``t_mm`` (3,) -> (4, 4)."""
    return make_T(np.eye(3), t_mm)


def invert(T_a_b: np.ndarray) -> np.ndarray:
    """``T_b_a`` from ``T_a_b`` (4, 4), using R^T instead of a general inverse."""
    T_a_b = as_array("T", T_a_b, (4, 4))
    R = T_a_b[:3, :3]
    t = T_a_b[:3, 3]
    return make_T(R.T, -R.T @ t)


def compose(*Ts: np.ndarray) -> np.ndarray:
    """Product of transforms left to right: ``compose(T_a_b, T_b_c) = T_a_c``."""
    if not Ts:
        raise ValueError("compose needs at least one transform")
    out = np.eye(4)
    for i, T in enumerate(Ts):
        out = out @ as_array(f"transform {i}", T, (4, 4))
    return out


def transform_points(T_a_b: np.ndarray, xyz_b_mm: np.ndarray) -> np.ndarray:
    """Points (N, 3) in frame b -> the same points (N, 3) in frame a."""
    T_a_b = as_array("T_a_b", T_a_b, (4, 4))
    pts = np.asarray(xyz_b_mm, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
    return pts @ T_a_b[:3, :3].T + T_a_b[:3, 3]


def rotation_error(R: np.ndarray) -> float:
    """Largest entry of ``|R^T R - I|``; 0 for an exact rotation."""
    R = as_array("R", R, (3, 3))
    return float(np.max(np.abs(R.T @ R - np.eye(3))))


def orthonormalise(R: np.ndarray, tolerance: float = ROTATION_TOLERANCE) -> np.ndarray:
    """The rotation nearest to ``R`` (3, 3) in the Frobenius norm (SVD projection).

    Raises NotARotationError when ``R`` is further from a rotation than rounding
    explains (``rotation_error(R) > tolerance``) or is a reflection (det < 0).
    """
    R = as_array("R", R, (3, 3))
    err = rotation_error(R)
    if err > tolerance:
        raise NotARotationError(
            f"not a rotation: |R^T R - I| reaches {err:.3g}, more than the {tolerance:g} "
            "that rounding explains"
        )
    if np.linalg.det(R) < 0:
        raise NotARotationError("not a rotation: det(R) < 0 (a reflection)")
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


def orthonormalise_T(T: np.ndarray, tolerance: float = ROTATION_TOLERANCE) -> np.ndarray:
    """``T`` (4, 4) with its rotation re-orthonormalised and its last row checked."""
    T = as_array("T", T, (4, 4))
    if not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise NotARotationError(
            f"last row of a transform must be [0, 0, 0, 1], got {T[3].tolist()}"
        )
    return make_T(orthonormalise(T[:3, :3], tolerance), T[:3, 3])


def Rx(angle_rad: float) -> np.ndarray:
    """Rotation about x by ``angle_rad`` -> (3, 3)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def Ry(angle_rad: float) -> np.ndarray:
    """Rotation about y by ``angle_rad`` -> (3, 3)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def Rz(angle_rad: float) -> np.ndarray:
    """Rotation about z by ``angle_rad`` -> (3, 3)."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def R_from_rpy(rpy_rad: Sequence[float] | np.ndarray) -> np.ndarray:
    """The paper's RPY (rz, ry, rx) in radians -> ``Rz(rz) @ Ry(ry) @ Rx(rx)`` (3, 3)."""
    rz, ry, rx = as_array("rpy_rad", rpy_rad, (3,))
    return Rz(rz) @ Ry(ry) @ Rx(rx)


def rpy_from_R(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> the paper's RPY (rz, ry, rx) in radians, ry in [-pi/2, pi/2].

    At gimbal lock (ry = +/-pi/2) only rz -/+ rx is defined; rx is then set to 0.
    """
    R = as_array("R", R, (3, 3))
    cos_ry = np.hypot(R[0, 0], R[1, 0])
    ry = np.arctan2(-R[2, 0], cos_ry)  # not arcsin: keeps its precision near +/-pi/2
    if cos_ry > 1e-9:
        rz = np.arctan2(R[1, 0], R[0, 0])
        rx = np.arctan2(R[2, 1], R[2, 2])
    else:  # gimbal lock: R = Rz(rz -/+ rx) @ Ry(+/-pi/2)
        rz = np.arctan2(-R[0, 1], R[1, 1])
        rx = 0.0
    return np.array([rz, ry, rx])


def R_from_axis_angle(rotvec_rad: Sequence[float] | np.ndarray) -> np.ndarray:
    """Axis-angle vector (3,) (unit axis times angle in radians) -> (3, 3) (Rodrigues)."""
    v = as_array("rotvec_rad", rotvec_rad, (3,))
    angle = float(np.linalg.norm(v))
    if angle < 1e-12:
        return np.eye(3)
    k = v / angle
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def axis_angle_from_R(R: np.ndarray) -> np.ndarray:
    """(3, 3) rotation -> axis-angle vector (3,) in radians, angle in [0, pi]."""
    R = as_array("R", R, (3, 3))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])  # 2 sin(a) k
    sin_angle = np.linalg.norm(w) / 2.0
    cos_angle = (np.trace(R) - 1.0) / 2.0
    angle = float(np.arctan2(sin_angle, cos_angle))  # accurate near 0 and near pi
    if angle < 1e-15:
        return np.zeros(3)
    if cos_angle > -0.5:  # below 120 deg, w / (2 sin a) is the axis to rounding
        return w / (2.0 * sin_angle) * angle
    # Towards pi, w vanishes; the symmetric part still holds the axis:
    # (R + R^T) / 2 - cos(a) I = (1 - cos(a)) k k^T. Its sign comes from w.
    S = (R + R.T) / 2.0 - cos_angle * np.eye(3)
    i = int(np.argmax(np.diag(S)))
    axis = S[:, i] / np.sqrt(S[i, i] * (1.0 - cos_angle))
    axis /= np.linalg.norm(axis)
    if axis @ w < 0:
        axis = -axis
    return axis * angle


def rotation_angle(R: np.ndarray) -> float:
    """Angle in radians, in [0, pi], of the rotation R (3, 3)."""
    return float(np.linalg.norm(axis_angle_from_R(R)))


def pose_difference(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(translation distance in mm, rotation angle in rad) between two poses (4, 4)."""
    T_a = as_array("T_a", T_a, (4, 4))
    T_b = as_array("T_b", T_b, (4, 4))
    dist = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
    return dist, rotation_angle(T_a[:3, :3].T @ T_b[:3, :3])


def T_from_xyz_rpy_deg(xyz_mm: Sequence[float], rpy_deg: Sequence[float]) -> np.ndarray:
    """Pose from a position in mm and the paper's RPY (rz, ry, rx) in degrees -> (4, 4)."""
    return make_T(R_from_rpy(np.radians(as_array("rpy_deg", rpy_deg, (3,)))), xyz_mm)


def xyz_rpy_deg_from_T(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(4, 4) pose -> (position (3,) in mm, the paper's RPY (rz, ry, rx) (3,) in degrees)."""
    T = as_array("T", T, (4, 4))
    return T[:3, 3].copy(), np.degrees(rpy_from_R(T[:3, :3]))
