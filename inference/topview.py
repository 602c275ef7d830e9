"""The belt seen from above: each guidance image warped onto a plane parallel to the
belt (the belt itself, or a product's top plate), merged into one top view in mm.

For a pinhole camera a plane maps to the image by a homography (``plane_homography``);
the lens's distortion bends that map, so the warp projects each top-view point through
the calibrated camera model itself (``rectify``), which is the homography for an
undistorted camera. Where two cameras see the same plane, their warped views must
agree: ``view_offset_mm`` measures by how much they do not, a check of the cameras'
mutual calibration at that plane.

Top-view grid: ``TopGrid`` (belt frame, mm): column i at x = x_min + (i + 0.5) res,
row j at y = y_max - (j + 0.5) res, so the belt's travel (x) points right and its y up,
as seen from above.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from mixline import se3
from mixline.camera import Camera


def plane_homography(K: np.ndarray, T_eth_belt: np.ndarray, height_mm: float) -> np.ndarray:
    """(3, 3) H with (u, v, 1) ~ H (x, y, 1): belt-frame points (x, y) mm on the plane
    z = height_mm to undistorted pixels of the camera K (3, 3) at T_eth_belt (4, 4)."""
    K = se3.as_array("K", K, (3, 3))
    T = se3.as_array("T_eth_belt", T_eth_belt, (4, 4))
    R, t = T[:3, :3], T[:3, 3]
    return K @ np.column_stack([R[:, 0], R[:, 1], R[:, 2] * float(height_mm) + t])


@dataclass(frozen=True)
class TopGrid:
    """The top view's pixels: area_mm (2, 2) [[x_min, x_max], [y_min, y_max]] on the
    belt, res_mm the side of one pixel (module docstring for the axes)."""

    area_mm: np.ndarray
    res_mm: float

    def __post_init__(self) -> None:
        area = np.asarray(self.area_mm, float)
        if area.shape != (2, 2) or not np.all(area[:, 1] > area[:, 0]):
            raise ValueError(
                f"area_mm must be [[x_min, x_max], [y_min, y_max]], got {area.tolist()}"
            )
        if not self.res_mm > 0:
            raise ValueError(f"res_mm must be > 0, got {self.res_mm}")
        object.__setattr__(self, "area_mm", area)

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, columns)."""
        (x0, x1), (y0, y1) = self.area_mm
        return int(np.ceil((y1 - y0) / self.res_mm)), int(np.ceil((x1 - x0) / self.res_mm))

    def xy_mm(self) -> np.ndarray:
        """(rows, columns, 2) belt x, y of each pixel's centre, mm."""
        rows, cols = self.shape
        x = self.area_mm[0, 0] + (np.arange(cols) + 0.5) * self.res_mm
        y = self.area_mm[1, 1] - (np.arange(rows) + 0.5) * self.res_mm
        return np.stack(np.meshgrid(x, y), axis=-1)

    def pixel(self, xy_mm: np.ndarray) -> np.ndarray:
        """(N, 2) (column, row) of belt points xy_mm (N, 2), pixel centres at integers."""
        xy = np.asarray(xy_mm, float).reshape(-1, 2)
        col = (xy[:, 0] - self.area_mm[0, 0]) / self.res_mm - 0.5
        row = (self.area_mm[1, 1] - xy[:, 1]) / self.res_mm - 0.5
        return np.column_stack([col, row])


def rectify(
    image: np.ndarray, camera: Camera, T_eth_belt: np.ndarray, grid: TopGrid, height_mm: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """One guidance image (H, W) grey or (H, W, 3), at the camera's resolution, warped
    onto the plane z = height_mm of the belt frame: (the top view (rows, cols[, 3]) of
    the image's type, its mask (rows, cols) bool: where the camera sees the plane)."""
    image = np.asarray(image)
    if image.shape[:2] != (camera.height_px, camera.width_px):
        raise ValueError(
            f"the image is {image.shape[1]} x {image.shape[0]}, the camera "
            f"{camera.width_px} x {camera.height_px}"
        )
    xy = grid.xy_mm().reshape(-1, 2)
    xyz = np.column_stack([xy, np.full(len(xy), float(height_mm))])
    xyz_eth = se3.transform_points(se3.as_array("T_eth_belt", T_eth_belt, (4, 4)), xyz)
    front = xyz_eth[:, 2] > 0
    uv = np.full((len(xy), 2), -1e6)
    uv[front] = camera.project(xyz_eth[front])
    mask = front & camera.in_image(uv)
    maps = uv.reshape(*grid.shape, 2).astype(np.float32)
    top = cv2.remap(image, maps[..., 0], maps[..., 1], cv2.INTER_LINEAR, borderValue=0)
    return top, mask.reshape(grid.shape)


def merge(views: list[tuple[np.ndarray, np.ndarray]], feather_px: float = 20.0) -> np.ndarray:
    """One top view from several (rectify's (view, mask) each, one grid): each pixel the
    cameras' mean, weighted by how far it lies inside each camera's field (up to
    feather_px), so that no seam shows where they meet. 0 where no camera sees."""
    if not views:
        raise ValueError("no views to merge")
    acc, weight = None, None
    for view, mask in views:
        w = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, 3)
        w = np.minimum(w, feather_px).astype(np.float32)
        v = view.astype(np.float32)
        if v.ndim == 3:
            w = w[..., None]
        acc = v * w if acc is None else acc + v * w
        weight = w if weight is None else weight + w
    out = np.where(weight > 0, acc / np.maximum(weight, 1e-9), 0)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def view_offset_mm(
    view_a: np.ndarray, mask_a: np.ndarray, view_b: np.ndarray, mask_b: np.ndarray, grid: TopGrid
) -> tuple[np.ndarray, int]:
    """How far camera b's top view is shifted from camera a's where both see the plane:
    ((dx, dy) mm in the belt frame, the overlap's pixels), by phase correlation over the
    overlap's bounding box. (0, 0) for mutually consistent calibrations; ValueError when
    the views do not overlap by at least 32 x 32 pixels."""
    both = mask_a & mask_b
    rows, cols = np.nonzero(both)
    if rows.size == 0 or np.ptp(rows) < 31 or np.ptp(cols) < 31:
        raise ValueError("the two views overlap by less than 32 x 32 pixels")
    r0, r1, c0, c1 = rows.min(), rows.max() + 1, cols.min(), cols.max() + 1

    def patch(view):
        v = view.astype(np.float64)
        v = v.mean(axis=2) if v.ndim == 3 else v
        p = np.where(both, v, 0.0)[r0:r1, c0:c1]
        inside = both[r0:r1, c0:c1]
        return np.where(inside, p - p[inside].mean(), 0.0)

    a, b = patch(view_a), patch(view_b)
    window = cv2.createHanningWindow((a.shape[1], a.shape[0]), cv2.CV_64F)
    (dc, dr), _ = cv2.phaseCorrelate(a, b, window)
    # b's content sits (dc, dr) pixels from a's: columns are +x, rows -y.
    return np.array([dc, -dr]) * grid.res_mm, int(both.sum())
