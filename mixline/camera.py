"""Pinhole cameras with OpenCV lens distortion.

Camera frame (OpenCV, cell.md): x right, y down, z forward along the optical axis,
mm. Pixels: ``uv_px`` (N, 2), u right and v down, origin at the centre of the
top-left pixel (OpenCV's convention). Distortion: OpenCV's coefficients
(k1, k2, p1, p2[, k3[, k4, k5, k6[, s1..s4[, tx, ty]]]]).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from mixline import se3

DIST_LENGTHS = (4, 5, 8, 12, 14)


@dataclass(frozen=True)
class Camera:
    """One calibrated camera.

    width_px, height_px: image size.
    K: (3, 3) intrinsic matrix [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], pixels.
    dist: (n,) OpenCV distortion coefficients, n in DIST_LENGTHS.
    """

    width_px: int
    height_px: int
    K: np.ndarray
    dist: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", se3.as_array("K", self.K, (3, 3)))
        dist = np.asarray(self.dist, dtype=np.float64).ravel()
        if dist.size not in DIST_LENGTHS:
            raise ValueError(f"dist must have {DIST_LENGTHS} coefficients, got {dist.size}")
        object.__setattr__(self, "dist", dist)

    def project(self, xyz_cam_mm: np.ndarray) -> np.ndarray:
        """Points (N, 3) in this camera's frame -> distorted pixels (N, 2)."""
        return project_points(xyz_cam_mm, self.K, self.dist)

    def in_image(self, uv_px: np.ndarray, margin_px: float = 0.0) -> np.ndarray:
        """(N,) bool: pixel lies inside the image, at least margin_px from its border."""
        uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
        lo = -0.5 + margin_px
        return (
            (uv[:, 0] >= lo)
            & (uv[:, 0] <= self.width_px - 0.5 - margin_px)
            & (uv[:, 1] >= lo)
            & (uv[:, 1] <= self.height_px - 0.5 - margin_px)
        )


def project_points(xyz_cam_mm: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Points (N, 3), mm, in a camera's frame -> distorted pixels (N, 2) (cv2.projectPoints).

    Raises ValueError for points on or behind the camera plane (z <= 0), which have
    no meaningful projection.
    """
    pts = np.asarray(xyz_cam_mm, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must have shape (N, 3), got {pts.shape}")
    behind = np.flatnonzero(pts[:, 2] <= 0)
    if behind.size:
        raise ValueError(f"points {behind.tolist()} are not in front of the camera (z <= 0)")
    uv, _ = cv2.projectPoints(
        pts.reshape(-1, 1, 3),
        np.zeros(3),
        np.zeros(3),
        np.asarray(K, float),
        np.asarray(dist, float),
    )
    return uv.reshape(-1, 2)


def undistort_pixels(uv_px: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Distorted pixels (N, 2) -> the pixels (N, 2) an ideal camera with the same K sees."""
    uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
    # OpenCV's default is a fixed 5 iterations, too few for a wide lens's corners.
    out = cv2.undistortPoints(
        uv,
        np.asarray(K, float),
        np.asarray(dist, float),
        R=None,
        P=np.asarray(K, float),
        criteria=criteria,
    )
    return out.reshape(-1, 2)


def distort_pixels(uv_px: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """The pixels (N, 2) an ideal camera with K sees -> where the lens ``dist`` puts them
    (N, 2): undistort_pixels' inverse."""
    uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
    K = np.asarray(K, float)
    y = (uv[:, 1] - K[1, 2]) / K[1, 1]
    x = (uv[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return project_points(np.c_[x, y, np.ones(len(uv))], K, dist)


def scaled_camera(camera: Camera, scale: float) -> Camera:
    """The same camera with its image resampled by ``scale`` (0.25: a quarter of each side).

    Pixel centres keep OpenCV's convention (the centre of the top-left pixel is (0, 0)):
    u' = (u + 0.5) * scale - 0.5, so cx' = (cx + 0.5) * scale - 0.5 and fx' = fx * scale.
    Distortion acts on normalised coordinates and is unchanged. The scaled size must be
    whole pixels.
    """
    if not 0 < scale <= 1:
        raise ValueError(f"scale must be in (0, 1], got {scale}")
    size = np.array([camera.width_px, camera.height_px], float) * scale
    if not np.allclose(size, np.round(size), atol=1e-9):
        raise ValueError(
            f"scale {scale} turns {camera.width_px}x{camera.height_px} px into "
            f"{size[0]:g}x{size[1]:g}: not whole pixels"
        )
    K = camera.K.copy()
    K[0, 0] *= scale
    K[1, 1] *= scale
    K[0, 1] *= scale
    K[:2, 2] = (K[:2, 2] + 0.5) * scale - 0.5
    return Camera(round(size[0]), round(size[1]), K, camera.dist.copy())
