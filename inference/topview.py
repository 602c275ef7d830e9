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

from inference.locator import as_grey_u8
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


@dataclass
class TopView:
    """The merged top view of a cell's guidance images (belt_top_view): the picture
    (rows, cols, 3) BGR uint8 with its grid drawn, its TopGrid, the plane's height (mm
    above the belt) and, for each pair of cameras that overlap ("b vs a"), b's shift
    from a ({"dx_mm", "dy_mm", "overlap_px"} or {"problem"})."""

    picture: np.ndarray
    grid: TopGrid
    height_mm: float
    offsets: dict[str, dict]


#: The belt shown around the usable area, mm.
TOP_VIEW_MARGIN_MM = 150.0


def belt_top_view(cell, images: dict, height_mm: float = 0.0, mm_per_px: float = 2.0) -> TopView:
    """Each guidance image (by camera name: mixline.cell.Cell.views; (H, W) grey at the
    camera's resolution) rectified onto the plane z = height_mm of the cell's belt frame
    and merged, over the usable area and a margin, mm_per_px a pixel; a 100 mm grid
    (the belt frame's axes brighter) and the usable area drawn. ValueError for an
    unknown camera or an image of another size than its camera's."""
    if not (np.isfinite(mm_per_px) and mm_per_px > 0):
        raise ValueError(f"mm_per_px must be > 0, got {mm_per_px}")
    views = {v.name: v for v in cell.views}
    grid = TopGrid(cell.usable_area_mm + np.array([[-1.0, 1.0]]) * TOP_VIEW_MARGIN_MM, mm_per_px)
    warped = {}
    for name, image in images.items():
        if name not in views:
            raise ValueError(f"no guidance camera {name!r}; the cell has {list(views)}")
        v = views[name]
        T_eth_belt = se3.compose(se3.invert(v.T_base_eth), cell.T_base_belt)
        try:
            warped[name] = rectify(image, v.camera, T_eth_belt, grid, height_mm)
        except ValueError as exc:
            raise ValueError(f"{name}: {exc}") from None
    top = cv2.cvtColor(merge(list(warped.values())), cv2.COLOR_GRAY2BGR)
    for x in np.arange(np.ceil(grid.area_mm[0, 0] / 100) * 100, grid.area_mm[0, 1], 100):
        c = round(float(grid.pixel([[x, 0.0]])[0, 0]))
        cv2.line(top, (c, 0), (c, top.shape[0]), (0, 160, 255) if x == 0 else (0, 90, 150), 1)
    for y in np.arange(np.ceil(grid.area_mm[1, 0] / 100) * 100, grid.area_mm[1, 1], 100):
        r = round(float(grid.pixel([[0.0, y]])[0, 1]))
        cv2.line(top, (0, r), (top.shape[1], r), (0, 160, 255) if y == 0 else (0, 90, 150), 1)
    (x0, x1), (y0, y1) = cell.usable_area_mm
    a, b = np.round(grid.pixel([[x0, y1], [x1, y0]])).astype(int)
    cv2.rectangle(top, tuple(a), tuple(b), (80, 220, 80), 1)
    offsets = {}
    names = list(warped)
    for i, a_name in enumerate(names):
        for b_name in names[i + 1 :]:
            try:
                d, n = view_offset_mm(*warped[a_name], *warped[b_name], grid)
                offsets[f"{b_name} vs {a_name}"] = {"dx_mm": d[0], "dy_mm": d[1], "overlap_px": n}
            except ValueError as exc:
                offsets[f"{b_name} vs {a_name}"] = {"problem": str(exc)}
    return TopView(top, grid, float(height_mm), offsets)


def draw_plate(top: TopView, T_belt_object: np.ndarray, corners_mm: np.ndarray, colour) -> None:
    """The top plate's outline (corners_mm (4, 3), object frame) at T_belt_object (4, 4)
    drawn on the top view's picture in place, where it stands (its corners' x, y)."""
    xy = se3.transform_points(se3.as_array("T_belt_object", T_belt_object, (4, 4)), corners_mm)
    px = np.round(top.grid.pixel(xy[:, :2])).astype(np.int32)
    cv2.polylines(top.picture, [px.reshape(-1, 1, 2)], True, colour, 2, cv2.LINE_AA)
    cv2.circle(top.picture, tuple(int(v) for v in px[0]), 4, colour, -1, cv2.LINE_AA)


def located_top_view(cell, images: dict, product, T_base_object, mm_per_px: float = 3.0):
    """The belt from above for one unit of type ``product`` (mixline.config.Product)
    under several cameras: belt_top_view at its top plate's height, the images (by
    camera name, any image the locate pipeline takes: grey, BGR or BGRA, 8 or 16 bit,
    at any scale of their camera's field) made 8-bit grey and brought to their
    camera's resolution first, and the plate drawn green where T_base_object (4, 4) puts it
    (None: not located, nothing drawn). A TopView."""
    views = {v.name: v.camera for v in cell.views}
    full = {}
    for name, image in images.items():
        camera = views.get(name)
        if camera is None:
            raise ValueError(f"no guidance camera {name!r}; the cell has {list(views)}")
        full[name] = cv2.resize(as_grey_u8(image), (camera.width_px, camera.height_px))
    top = belt_top_view(cell, full, product.height_mm, mm_per_px)
    if T_base_object is not None:
        T_belt_object = se3.compose(se3.invert(cell.T_base_belt), T_base_object)
        draw_plate(top, T_belt_object, product.top_plate_corners_mm, (60, 220, 60))
    return top
