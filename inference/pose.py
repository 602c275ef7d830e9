"""The unit's pose from its top-plate corners: the paper's PnP and a plane-constrained fit.

Inputs are undistorted pixels ``uv_px`` (N, 2) of the guidance camera (an ideal pinhole
with the camera's K; see mixline.camera.undistort_pixels) and the corners' object
coordinates ``xyz_object_mm`` (N, 3) on the top plate (z = 0; cell.md's frame). Poses
are ``T_eth_object`` (4, 4), mm: the object in the guidance camera's frame.

- ``pnp``: the paper's way. Planar PnP (IPPE) gives the two poses a plane can have;
  each is refined (Levenberg-Marquardt) and the one with the smaller reprojection error
  whose top plate faces the camera wins. Needs 4 corners.
- ``plane``: ours. The unit stands on the calibrated belt and its height is known from
  its type, so its top plate lies in the plane z = height of the belt frame and only
  x, y and yaw are unknown: each corner's ray meets that plane, a 2-D rigid fit places
  the plate, and Gauss-Newton steps minimise the reprojection error. Needs 2 corners.

Uncertainty: corners with independent pixel noise sigma_px give the covariance of a
local pose perturbation ``delta`` (6,) = (rotation vector rad, translation mm), both in
the camera frame, T = [exp(delta_rot) R | t + delta_t] (first-order, from the
projection's Jacobian).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from mixline import se3

#: Central-difference steps of a 6-DoF local perturbation (perturb): rad, then mm.
DELTA_STEPS = np.array([1e-6] * 3 + [1e-3] * 3)


class PoseError(ValueError):
    """Not enough or degenerate corners for a pose; the message says which."""


@dataclass(frozen=True)
class PoseEstimate:
    """One pose of the unit and how well it explains the corners.

    method: "pnp", "plane" or "edges" (refined on the outline, inference.edges).
    T_eth_object: (4, 4), mm.
    reprojection_error_px: RMS distance of the projected model corners from the
    measured ones, over ``corners`` (indices into TL, TR, BR, BL).
    cov_delta: (6, 6) covariance of the local perturbation (module docstring) for the
    sigma_px it was computed with (rad^2, mm^2).
    alternative_error_px: (pnp) the reprojection error of IPPE's other solution, or None:
    after refinement if it stayed a distinct pose, else before (the refinement merged it).
    outline: (edges) how the top plate's outline fitted: points per edge, rms_px.
    """

    method: str
    T_eth_object: np.ndarray
    reprojection_error_px: float
    corners: tuple[int, ...]
    cov_delta: np.ndarray
    alternative_error_px: float | None = None
    outline: dict | None = None


def perturb(T: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """T (4, 4) moved by delta (6,): rotation vector (rad) applied on the left, then
    translation (mm), both in T's parent frame."""
    out = T.copy()
    out[:3, :3] = se3.R_from_axis_angle(delta[:3]) @ T[:3, :3]
    out[:3, 3] = T[:3, 3] + delta[3:]
    return out


def perturbation_in(R_a_b: np.ndarray, cov_delta_a: np.ndarray) -> np.ndarray:
    """A pose's perturbation covariance (6, 6; perturb's: rotation vector
    and shift in the pose's parent frame a) with the parent frame b instead, b's axes
    R_a_b (3, 3) in a: a turn w_a and a shift d_a are R_a_b^T w_a and R_a_b^T d_a in b."""
    A = np.zeros((6, 6))
    A[:3, :3] = A[3:, 3:] = np.asarray(R_a_b, float).T
    return A @ cov_delta_a @ A.T


def project(T_eth_object: np.ndarray, xyz_object_mm: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Object points (N, 3), mm -> ideal (undistorted) pixels (N, 2) through K (3, 3)."""
    p = se3.transform_points(T_eth_object, xyz_object_mm)
    if np.any(p[:, 2] <= 0):
        raise PoseError("a corner lies behind the camera for this pose")
    uv = p @ np.asarray(K, float).T
    return uv[:, :2] / uv[:, 2:]


def reprojection_rms(T: np.ndarray, xyz_object_mm: np.ndarray, uv_px: np.ndarray, K) -> float:
    return float(np.sqrt(np.mean(np.sum((project(T, xyz_object_mm, K) - uv_px) ** 2, axis=1))))


def jacobian(f, x0: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """Central-difference Jacobian of f: (n,) -> (m,) at x0."""
    cols = []
    for i, h in enumerate(steps):
        e = np.zeros_like(x0)
        e[i] = h
        cols.append((f(x0 + e) - f(x0 - e)) / (2 * h))
    return np.stack(cols, axis=-1)


def delta_covariance(
    T: np.ndarray, xyz_object_mm: np.ndarray, K: np.ndarray, sigma_px: float
) -> np.ndarray:
    """(6, 6) covariance of the 6-DoF local perturbation of T for pixel noise sigma_px
    (Gauss-Newton: sigma^2 (J^T J)^-1, J the projection's Jacobian)."""

    def f(d):
        return project(perturb(T, d), xyz_object_mm, K).ravel()

    J = jacobian(f, np.zeros(6), DELTA_STEPS)
    return sigma_px**2 * np.linalg.pinv(J.T @ J)


def _faces_camera(T_eth_object: np.ndarray) -> bool:
    """The plate's outward normal (object +z) points back towards the camera."""
    normal = T_eth_object[:3, 2]
    return bool(normal @ T_eth_object[:3, 3] < 0)


def pnp(
    xyz_object_mm: np.ndarray, uv_px: np.ndarray, K: np.ndarray, sigma_px: float
) -> PoseEstimate:
    """The paper's pose: IPPE's two solutions, each refined, the better one kept
    (module docstring). xyz_object_mm (4, 3) with z = 0, uv_px (4, 2) undistorted."""
    obj = np.asarray(xyz_object_mm, np.float64).reshape(-1, 3)
    img = np.asarray(uv_px, np.float64).reshape(-1, 2)
    if len(obj) != 4 or len(img) != 4:
        raise PoseError(f"PnP needs the 4 corners, got {len(img)}")
    if np.any(np.abs(obj[:, 2]) > 1e-9):
        raise PoseError("PnP's model points must lie in the plane z = 0")
    K = np.asarray(K, np.float64)
    n, rvecs, tvecs, raw = cv2.solvePnPGeneric(obj, img, K, None, flags=cv2.SOLVEPNP_IPPE)
    candidates = []  # (refined error, IPPE's own error, pose)
    for rvec, tvec, e in zip(rvecs[:n], tvecs[:n], np.ravel(raw)[:n], strict=True):
        rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, None, rvec.copy(), tvec.copy())
        T = se3.make_T(cv2.Rodrigues(rvec)[0], tvec.ravel())
        if np.all(se3.transform_points(T, obj)[:, 2] > 0):
            candidates.append((reprojection_rms(T, obj, img, K), float(e), T))
    if not candidates:
        raise PoseError("PnP found no pose with the corners in front of the camera")
    facing = [c for c in candidates if _faces_camera(c[2])] or candidates
    best = min(facing, key=lambda c: c[0])
    # The other solution: its refined error if refinement kept it apart, else (both
    # refined to one pose) IPPE's own error for it, a measure of the ambiguity.
    alternative = None
    for c in candidates:
        if c is best:
            continue
        d_mm, a_rad = se3.pose_difference(c[2], best[2])
        alternative = c[0] if d_mm > 0.1 or a_rad > 1e-4 else c[1]
    T = best[2]
    return PoseEstimate(
        "pnp", T, best[0], (0, 1, 2, 3), delta_covariance(T, obj, K, sigma_px), alternative
    )


def T_belt_object(p: np.ndarray, height_mm: float) -> np.ndarray:
    """(4, 4) the object frame on the belt for p = (x mm, y mm, yaw rad), its origin on
    the plane z = height_mm (the top plate's)."""
    return se3.make_T(se3.Rz(float(p[2])), [float(p[0]), float(p[1]), float(height_mm)])


def _plane_pose(T_eth_belt: np.ndarray, height_mm: float, p: np.ndarray) -> np.ndarray:
    """T_eth_object for belt-frame parameters p = (x mm, y mm, yaw rad) of the object
    origin on the plane z = height_mm."""
    return T_eth_belt @ T_belt_object(p, height_mm)


@dataclass(frozen=True)
class CornerView:
    """One camera's corners of a unit: xyz_object_mm (N, 3) the corners' places on the
    product, uv_px (N, 2) where they were found (undistorted pixels), K (3, 3),
    T_eth_belt (4, 4) the belt in this camera (its calibration)."""

    xyz_object_mm: np.ndarray
    uv_px: np.ndarray
    K: np.ndarray
    T_eth_belt: np.ndarray


def plane_residual(
    views: list[CornerView], height_mm: float, p: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The corners' reprojection residuals for belt-frame parameters p = (x mm, y mm,
    yaw rad) of the object (T_belt_object) and their exact Jacobian: (r (2N,) px, the
    projected corners less the found ones, x and y of each corner of each view in turn;
    J (2N, 3), d r / d p). PoseError when a corner lies behind a camera.

    A corner P of the product is at R_eb (Rz(yaw) P + (x, y, height)) + t_eb in a camera
    (T_eth_belt = [R_eb | t_eb]), so d/dx, d/dy are R_eb's first two columns and d/dyaw
    is R_eb (dRz/dyaw P); the pinhole u = (K c)_0 / (K c)_2 of a point c in the camera
    has d u / d c = (K_0 - u K_2) / (K c)_2 (K_i: K's row i), and likewise v."""
    c, s = np.cos(p[2]), np.sin(p[2])
    r, J = [], []
    for v in views:
        P = np.asarray(v.xyz_object_mm, float)
        K = np.asarray(v.K, float)
        R_eb, t_eb = v.T_eth_belt[:3, :3], v.T_eth_belt[:3, 3]
        x, y = P[:, 0], P[:, 1]
        on_belt = np.column_stack([c * x - s * y + p[0], s * x + c * y + p[1], P[:, 2] + height_mm])
        d_yaw = np.column_stack([-s * x - c * y, c * x - s * y, np.zeros(len(P))])
        cam = on_belt @ R_eb.T + t_eb
        if np.any(cam[:, 2] <= 0):
            raise PoseError("a corner lies behind the camera for this pose")
        k = cam @ K.T
        uv = k[:, :2] / k[:, 2:]
        # d uv / d cam (N, 2, 3), then d cam / d p (N, 3, 3): columns x, y, yaw.
        d_uv = (K[None, :2, :] - uv[:, :, None] * K[None, 2:, :]) / k[:, 2, None, None]
        d_cam = np.stack(
            [np.broadcast_to(R_eb[:, 0], cam.shape), np.broadcast_to(R_eb[:, 1], cam.shape),
             d_yaw @ R_eb.T], axis=2
        )  # fmt: skip
        r.append((uv - v.uv_px).ravel())
        J.append((d_uv @ d_cam).reshape(-1, 3))
    return np.concatenate(r), np.concatenate(J)


def _plane_fit(views: list[CornerView], height_mm: float, iterations: int) -> np.ndarray:
    """Gauss-Newton on the corners' reprojection errors in every view for the belt-frame
    parameters p = (x mm, y mm, yaw rad) (T_belt_object), started from each corner's ray
    on the plane: p (3,)."""
    on_plane = np.concatenate([rays_on_plane(v.uv_px, v.K, v.T_eth_belt, height_mm) for v in views])
    on_product = np.concatenate([v.xyz_object_mm[:, :2] for v in views])
    yaw, t = fit_rigid_2d(on_product, on_plane)
    p = np.array([t[0], t[1], yaw])
    for _ in range(iterations):
        r, J = plane_residual(views, height_mm, p)
        step = np.linalg.lstsq(J, -r, rcond=None)[0]
        p = p + step
        if np.all(np.abs(step) < [1e-7, 1e-7, 1e-10]):
            break
    return p


def plane_pose_views(
    views: list[CornerView], height_mm: float, sigma_px: float, iterations: int = 10
) -> tuple[np.ndarray, np.ndarray, float]:
    """The plane-constrained pose from several cameras' corners at once (a unit under
    several guidance cameras, inference.multiview), at least two corners in all:
    (T_belt_object (4, 4) mm, the 1-sigma covariance (3, 3) of (x mm, y mm, yaw rad) for
    corners sigma_px off, the reprojection error's rms over all corners, px). PoseError
    when there are too few corners or a ray misses the plane."""
    views = [v for v in views if len(v.uv_px)]
    n = sum(len(v.uv_px) for v in views)
    if n < 2:
        raise PoseError(f"the joint fit needs at least 2 corners, got {n}")
    p = _plane_fit(views, height_mm, iterations)
    r, J = plane_residual(views, height_mm, p)
    rms = float(np.sqrt(np.mean(r.reshape(-1, 2) ** 2) * 2))
    return T_belt_object(p, height_mm), sigma_px**2 * np.linalg.pinv(J.T @ J), rms


def rays_on_plane(
    uv_px: np.ndarray, K: np.ndarray, T_eth_belt: np.ndarray, height_mm: float
) -> np.ndarray:
    """Where the rays through undistorted pixels uv_px (N, 2) meet the belt-frame plane
    z = height_mm: (N, 2) belt x, y in mm. PoseError for rays parallel to or away from it."""
    uv1 = np.column_stack([np.asarray(uv_px, float), np.ones(len(uv_px))])
    d_cam = uv1 @ np.linalg.inv(np.asarray(K, float)).T
    T_belt_eth = se3.invert(T_eth_belt)
    d = d_cam @ T_belt_eth[:3, :3].T
    o = T_belt_eth[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (height_mm - o[2]) / d[:, 2]
    if not np.all(np.isfinite(s) & (s > 0)):
        raise PoseError("a corner's ray does not meet the top plate's plane in front of the camera")
    return (o + s[:, None] * d)[:, :2]


def fit_rigid_2d(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray]:
    """Least-squares rotation angle (rad) and translation (2,) with dst ~ R(angle) src + t;
    src, dst (N, 2), N >= 2."""
    cs, cd = src.mean(0), dst.mean(0)
    a, b = src - cs, dst - cd
    angle = np.arctan2(np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]), np.sum(a * b))
    c, s = np.cos(angle), np.sin(angle)
    return float(angle), cd - np.array([[c, -s], [s, c]]) @ cs


def plane_pose(
    xyz_object_mm: np.ndarray,
    uv_px: np.ndarray,
    K: np.ndarray,
    T_eth_belt: np.ndarray,
    height_mm: float,
    sigma_px: float,
    corners: tuple[int, ...] = (0, 1, 2, 3),
    iterations: int = 10,
) -> PoseEstimate:
    """Our pose for a unit standing flat on the belt (module docstring).

    xyz_object_mm (N, 3), uv_px (N, 2) undistorted, N >= 2: the corners seen, whose
    indices (TL 0 .. BL 3) ``corners`` names. T_eth_belt (4, 4): the belt frame in the
    camera's (calibration). height_mm: the top plate's height above the belt.
    """
    obj = np.asarray(xyz_object_mm, np.float64).reshape(-1, 3)
    img = np.asarray(uv_px, np.float64).reshape(-1, 2)
    if len(obj) < 2 or len(obj) != len(img):
        raise PoseError(f"the plane-constrained pose needs at least 2 corners, got {len(img)}")
    T_eth_belt = se3.as_array("T_eth_belt", T_eth_belt, (4, 4))
    view = CornerView(obj, img, np.asarray(K, np.float64), T_eth_belt)
    p = _plane_fit([view], height_mm, iterations)
    T = _plane_pose(T_eth_belt, height_mm, p)
    J = plane_residual([view], height_mm, p)[1]
    cov_p = sigma_px**2 * np.linalg.pinv(J.T @ J)
    # The 6-DoF local perturbation that takes T to the pose at p + dp, exactly linear:
    # a turn of d yaw about the belt's normal, a shift along the belt's x and y.
    R_eb = T_eth_belt[:3, :3]
    L = np.zeros((6, 3))
    L[:3, 2] = R_eb[:, 2]
    L[3:, 0], L[3:, 1] = R_eb[:, 0], R_eb[:, 1]
    return PoseEstimate(
        "plane", T, reprojection_rms(T, obj, img, K), tuple(corners), L @ cov_p @ L.T
    )


def propagate(f, T: np.ndarray, cov_delta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """1-sigma of a pose-valued function of T: f maps (4, 4) -> (4, 4) (a gripper target,
    say). Returns (sigma of its position (3,) mm, sigma of its RPY (rz, ry, rx) (3,) rad)."""
    T0 = f(T)
    rpy0 = se3.rpy_from_R(T0[:3, :3])

    def g(d):
        Td = f(perturb(T, d))
        drpy = (se3.rpy_from_R(Td[:3, :3]) - rpy0 + np.pi) % (2 * np.pi) - np.pi
        return np.concatenate([Td[:3, 3] - T0[:3, 3], drpy])

    G = jacobian(g, np.zeros(6), DELTA_STEPS)
    cov = G @ cov_delta @ G.T
    sigma = np.sqrt(np.clip(np.diag(cov), 0, None))
    return sigma[:3], sigma[3:]


def tilt_rad(T_eth_object: np.ndarray, T_eth_belt: np.ndarray) -> float:
    """Angle between the unit's up axis and the belt's normal, rad."""
    up = T_eth_object[:3, 2]
    normal = T_eth_belt[:3, 2]
    return float(np.arccos(np.clip(up @ normal, -1.0, 1.0)))


def plate_size_mm(
    uv_px: np.ndarray, K: np.ndarray, T_eth_belt: np.ndarray, height_mm: float
) -> np.ndarray:
    """(width, depth) mm of the quadrilateral TL, TR, BR, BL uv_px (4, 2) measured on the
    plane z = height_mm: the mean of its two opposite sides each."""
    xy = rays_on_plane(uv_px, K, T_eth_belt, height_mm)
    tl, tr, br, bl = xy
    width = (np.linalg.norm(tr - tl) + np.linalg.norm(br - bl)) / 2
    depth = (np.linalg.norm(tl - bl) + np.linalg.norm(tr - br)) / 2
    return np.array([width, depth])


def size_error_mm(
    uv_px: np.ndarray,
    xyz_object_mm: np.ndarray,
    K: np.ndarray,
    T_eth_belt: np.ndarray,
    height_mm: float,
) -> float:
    """How far the seen corners' spacing is from the model's: the largest difference,
    mm, between the distance of any two corners measured on the plane z = height_mm and
    their distance in the model. uv_px (N, 2) undistorted, xyz_object_mm (N, 3), N >= 2."""
    xy = rays_on_plane(uv_px, K, T_eth_belt, height_mm)
    model = np.asarray(xyz_object_mm, float)[:, :2]
    i, j = np.triu_indices(len(xy), k=1)
    measured = np.linalg.norm(xy[i] - xy[j], axis=1)
    nominal = np.linalg.norm(model[i] - model[j], axis=1)
    return float(np.max(np.abs(measured - nominal)))
