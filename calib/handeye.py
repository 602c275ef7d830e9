"""Hand-eye calibration: the inspection camera on the flange (eye-in-hand).

Each station i gives the flange pose T_base_robot_i (the robot's) and the board's pose
in the camera T_eih_board_i (PnP on the board's corners). The board does not move, so
T_base_board = T_base_robot_i @ T_robot_eih @ T_eih_board_i is the same for every i:
OpenCV's calibrateHandEye solves AX = XB for X = T_robot_eih. The residual is how far
the board's pose in the base, computed from each station, spreads about its mean: the
mean and the worst angle (deg) and distance (mm) from it.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from calib.boards import Detection
from mixline import se3

#: calibrateHandEye's methods by name (passed by keyword: OpenCV ignores a positional one).
METHODS = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
#: Fewer stations, or less rotation between them, leave X undetermined.
MIN_STATIONS = 3
MIN_ROTATION_DEG = 5.0
#: Relative rotation axes closer to one line than this leave X's translation free.
MIN_AXIS_SPREAD_DEG = 5.0


class HandEyeError(ValueError):
    """Stations that cannot determine the calibration; the message says why."""


def board_pose(detection: Detection, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """T_cam_board (4, 4), mm: the board's pose in the camera (iterative PnP)."""
    ok, rvec, tvec = cv2.solvePnP(
        detection.xyz_mm,
        detection.uv_px,
        np.asarray(K, float),
        np.asarray(dist, float),
        flags=cv2.SOLVEPNP_ITERATIVE,
    )
    if not ok:
        raise HandEyeError("PnP found no board pose")
    return se3.make_T(cv2.Rodrigues(rvec)[0], tvec.ravel())


def check_stations(T_base_robot: list[np.ndarray]) -> None:
    """HandEyeError unless the stations can determine T_robot_eih: at least
    MIN_STATIONS, the flange turned by MIN_ROTATION_DEG or more between some two, and
    about axes that are not all parallel (all rotations about one axis leave the
    camera's offset along it undetermined)."""
    n = len(T_base_robot)
    if n < MIN_STATIONS:
        raise HandEyeError(f"{n} station(s): at least {MIN_STATIONS} needed")
    axes, largest = [], 0.0
    for i in range(n):
        for j in range(i + 1, n):
            R = T_base_robot[i][:3, :3].T @ T_base_robot[j][:3, :3]
            rv = se3.axis_angle_from_R(R)
            angle = float(np.linalg.norm(rv))
            largest = max(largest, angle)
            if angle > np.radians(MIN_ROTATION_DEG):
                axes.append(rv / angle)
    if largest < np.radians(MIN_ROTATION_DEG):
        raise HandEyeError(
            f"the flange turns at most {np.degrees(largest):.1f} deg between stations "
            f"(at least {MIN_ROTATION_DEG:g} needed)"
        )
    a = np.array(axes)
    spread = max(float(np.arccos(np.clip(abs(x @ y), 0, 1))) for x in a for y in a)
    if spread < np.radians(MIN_AXIS_SPREAD_DEG):
        raise HandEyeError(
            "the flange turns about parallel axes only (within "
            f"{np.degrees(spread):.1f} deg): turn it about two different axes"
        )


@dataclass
class HandEyeResult:
    """T_robot_eih (4, 4) mm by one method, and the board's spread in the base."""

    method: str
    T_robot_eih: np.ndarray
    residual_deg: dict[str, float]
    residual_mm: dict[str, float]


def board_spread(
    T_base_robot: list[np.ndarray], T_eih_board: list[np.ndarray], T_robot_eih: np.ndarray
) -> tuple[dict[str, float], dict[str, float]]:
    """How T_base_board, computed from each station, spreads about its mean: ({"mean",
    "max"} angle deg, {"mean", "max"} distance mm)."""
    boards = [
        se3.compose(A, T_robot_eih, B) for A, B in zip(T_base_robot, T_eih_board, strict=True)
    ]
    return _spread(boards, mean_pose(boards))


def eye_in_hand(
    T_base_robot: list[np.ndarray], T_eih_board: list[np.ndarray], method: str = "park"
) -> HandEyeResult:
    """T_robot_eih from the stations (module docstring) by ``method`` (METHODS)."""
    if method not in METHODS:
        raise HandEyeError(f"unknown method {method!r}; one of {', '.join(METHODS)}")
    if len(T_base_robot) != len(T_eih_board):
        raise HandEyeError(f"{len(T_base_robot)} robot poses but {len(T_eih_board)} board poses")
    check_stations(T_base_robot)
    T = _calibrate_hand_eye(T_base_robot, T_eih_board, method)
    deg, mm = board_spread(T_base_robot, T_eih_board, T)
    return HandEyeResult(method, T, deg, mm)


def _calibrate_hand_eye(A: list[np.ndarray], B: list[np.ndarray], method: str) -> np.ndarray:
    """cv2.calibrateHandEye on gripper poses A and target poses B (4, 4 each), the
    method by keyword, as a 4x4. Where a method finds too few motions it likes (Tsai
    drops pairs of small rotation), OpenCV logs an error and returns the identity with
    a zero translation: that is refused (HandEyeError), never passed on."""
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    try:
        R, t = cv2.calibrateHandEye(
            [T[:3, :3] for T in A],
            [T[:3, 3] for T in A],
            [T[:3, :3] for T in B],
            [T[:3, 3] for T in B],
            method=METHODS[method],
        )
    finally:
        cv2.utils.logging.setLogLevel(level)
    R, t = np.asarray(R, float), np.asarray(t, float).ravel()
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))) or (
        np.array_equal(R, np.eye(3)) and not np.any(t)
    ):
        raise HandEyeError(
            f"OpenCV's {method} found too few informative motions in the stations: "
            "add stations with larger rotations between them"
        )
    return se3.make_T(se3.orthonormalise(R), t)


def mean_pose(Ts: list[np.ndarray]) -> np.ndarray:
    """The mean of poses (4, 4) close to each other: the rotation nearest the mean of
    the rotations, the mean translation."""
    R = se3.orthonormalise(np.mean([T[:3, :3] for T in Ts], axis=0), tolerance=np.inf)
    return se3.make_T(R, np.mean([T[:3, 3] for T in Ts], axis=0))


def _spread(Ts: list[np.ndarray], T_mean: np.ndarray) -> tuple[dict, dict]:
    angles = np.degrees([se3.rotation_angle(T_mean[:3, :3].T @ T[:3, :3]) for T in Ts])
    dists = np.array([np.linalg.norm(T[:3, 3] - T_mean[:3, 3]) for T in Ts])
    return (
        {"mean": float(angles.mean()), "max": float(angles.max())},
        {"mean": float(dists.mean()), "max": float(dists.max())},
    )


@dataclass
class EyeToHandResult:
    """T_base_eth (4, 4) mm and how the views (shortcut) or the stations (classic)
    spread about it: {"mean", "max"} angle deg and distance mm."""

    method: str
    T_base_eth: np.ndarray
    residual_deg: dict[str, float]
    residual_mm: dict[str, float]
    reprojection_rms_px: float | None = None  # the shortcut's joint PnP


def eye_to_hand_from_eih(
    T_base_robot: list[np.ndarray],
    T_robot_eih: np.ndarray,
    T_eih_board: list[np.ndarray],
    eth_found: list[Detection],
    K_eth: np.ndarray,
    dist_eth: np.ndarray,
) -> EyeToHandResult:
    """The paper's shortcut (eq. 5): the board where both cameras see it, the robot at
    G. Each view puts the board in the base through the gripper camera,
    T_base_board = G @ T_robot_eih @ T_eih_board, so the guidance camera's detected
    corners eth_found (uv_px, with the board's xyz_mm) become 2-D/3-D pairs in the
    base. One PnP over the pairs of all views gives T_eth_base: with one view it is
    eq. 5 (G @ T_robot_eih @ T_eih_board @ inv(T_eth_board)); with several, spread
    over the belt, the guidance camera's tilt is fixed by the whole spread instead of
    by each small board, which from the guidance camera's height a mean of per-view
    poses carries into the camera's position. Lists of equal length, one item per
    view; K_eth (3, 3) and dist_eth the guidance camera's intrinsics.

    The residual: how eq. 5 from each view alone spreads about the result ({"mean",
    "max"} deg and mm), and the guidance camera's reprojection RMS in px."""
    n = {len(T_base_robot), len(T_eih_board), len(eth_found)}
    if len(n) != 1 or 0 in n:
        raise HandEyeError(
            f"each view needs a robot pose and both cameras' boards: got "
            f"{len(T_base_robot)} robot poses, {len(T_eih_board)} gripper-camera and "
            f"{len(eth_found)} guidance-camera boards"
        )
    K, dist = np.asarray(K_eth, float), np.asarray(dist_eth, float)
    xyz_base, uv = [], []
    each = []
    for G, C, found in zip(T_base_robot, T_eih_board, eth_found, strict=True):
        T_base_board = se3.compose(G, T_robot_eih, C)
        xyz_base.append(se3.transform_points(T_base_board, found.xyz_mm))
        uv.append(found.uv_px)
        each.append(se3.compose(T_base_board, se3.invert(board_pose(found, K, dist))))
    start = se3.invert(mean_pose(each))
    xyz, uv = np.concatenate(xyz_base), np.concatenate(uv)
    ok, rvec, tvec = cv2.solvePnP(
        xyz,
        uv,
        K,
        dist,
        rvec=cv2.Rodrigues(start[:3, :3])[0],
        tvec=start[:3, 3].reshape(3, 1).copy(),
        useExtrinsicGuess=True,
        flags=cv2.SOLVEPNP_ITERATIVE,
    )
    if not ok:
        raise HandEyeError("PnP found no guidance-camera pose")
    T = se3.invert(se3.make_T(cv2.Rodrigues(rvec)[0], tvec.ravel()))
    projected, _ = cv2.projectPoints(xyz, rvec, tvec, K, dist)
    rms = float(np.sqrt(np.mean(np.sum((projected.reshape(-1, 2) - uv) ** 2, axis=1))))
    deg, mm = _spread(each, T)
    return EyeToHandResult("eih-shortcut", T, deg, mm, rms)


def eye_to_hand(
    T_base_robot: list[np.ndarray], T_eth_board: list[np.ndarray], method: str = "park"
) -> EyeToHandResult:
    """The classic way: the board on the flange, seen by the fixed camera from many
    stations. T_robot_board = inv(G_i) @ T_base_eth @ C_i is then the same for every
    station: calibrateHandEye with the flange poses inverted (base in the flange's
    frame) gives T_base_eth in place of the camera in the flange. The residual: the
    spread of the board in the flange over the stations."""
    if method not in METHODS:
        raise HandEyeError(f"unknown method {method!r}; one of {', '.join(METHODS)}")
    if len(T_base_robot) != len(T_eth_board):
        raise HandEyeError(f"{len(T_base_robot)} robot poses but {len(T_eth_board)} board poses")
    check_stations(T_base_robot)
    inv = [se3.invert(G) for G in T_base_robot]
    T = _calibrate_hand_eye(inv, T_eth_board, method)
    boards = [se3.compose(G, T, C) for G, C in zip(inv, T_eth_board, strict=True)]
    return EyeToHandResult(method, T, *_spread(boards, mean_pose(boards)))
