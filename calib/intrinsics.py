"""A camera's intrinsics from board images: K, distortion, and how well each view fits.

OpenCV's calibrateCamera on every view where the board was found; a view whose RMS
reprojection error is more than OUTLIER_FACTOR times the median (and above
MIN_OUTLIER_PX) is set aside with its reason, and the calibration run again without it,
up to MAX_ROUNDS times. Distortion: OpenCV's five terms (k1, k2, p1, p2, k3).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from calib.boards import Detection

OUTLIER_FACTOR = 3.0
MIN_OUTLIER_PX = 0.5
MAX_ROUNDS = 3
MIN_VIEWS = 3


class CalibrationError(ValueError):
    """Too few usable views; the message lists why views were not used."""


@dataclass
class View:
    """One image: its name, RMS reprojection error (px, None if unused before the
    fit), whether the final fit used it, and why not."""

    name: str
    rms_px: float | None
    used: bool
    reason: str = ""


@dataclass
class Intrinsics:
    """K (3, 3), dist (5,), image_size (w, h), rms_px over the views used, the views."""

    K: np.ndarray
    dist: np.ndarray
    image_size: tuple[int, int]
    rms_px: float
    views: list[View] = field(default_factory=list)

    def to_json(self) -> dict:
        return {
            "K": self.K.tolist(),
            "dist": self.dist.tolist(),
            "image_size": list(self.image_size),
            "rms_px": self.rms_px,
            "views": [v.__dict__ for v in self.views],
        }


def _view_rms(det: Detection, rvec, tvec, K, dist) -> float:
    uv, _ = cv2.projectPoints(det.xyz_mm, rvec, tvec, K, dist)
    return float(np.sqrt(np.mean(np.sum((uv.reshape(-1, 2) - det.uv_px) ** 2, axis=1))))


def calibrate_intrinsics(
    detections: list[Detection | None], names: list[str], image_size: tuple[int, int]
) -> Intrinsics:
    """Intrinsics from the board found in each view (None: not found), module
    docstring. CalibrationError when fewer than MIN_VIEWS views are usable."""
    if len(detections) != len(names):
        raise ValueError(f"{len(detections)} detections but {len(names)} names")
    views = {n: View(n, None, False, "board not found") for n in names}
    usable = {n: d for n, d in zip(names, detections, strict=True) if d is not None}
    for n, d in usable.items():
        if len(d.uv_px) < 6:
            views[n].reason = f"only {len(d.uv_px)} board points"
    usable = {n: d for n, d in usable.items() if len(d.uv_px) >= 6}
    for round_ in range(MAX_ROUNDS + 1):
        if len(usable) < MIN_VIEWS:
            why = "; ".join(f"{v.name}: {v.reason}" for v in views.values() if v.reason)
            raise CalibrationError(
                f"{len(usable)} usable view(s), at least {MIN_VIEWS} needed ({why})"
            )
        obj = [d.xyz_mm.astype(np.float32) for d in usable.values()]
        img = [d.uv_px.astype(np.float32) for d in usable.values()]
        rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(obj, img, image_size, None, None)
        errors = {
            n: _view_rms(d, r, t, K, dist)
            for (n, d), r, t in zip(usable.items(), rvecs, tvecs, strict=True)
        }
        limit = max(OUTLIER_FACTOR * float(np.median(list(errors.values()))), MIN_OUTLIER_PX)
        for n, e in errors.items():
            views[n].rms_px = e
            views[n].used, views[n].reason = True, ""
        outliers = [n for n, e in errors.items() if e > limit]
        if not outliers or round_ == MAX_ROUNDS:
            break
        for n in outliers:
            views[n].used = False
            floor = f"the {MIN_OUTLIER_PX:g} px floor"
            why = f"{OUTLIER_FACTOR:g}x the median" if limit > MIN_OUTLIER_PX else floor
            views[n].reason = f"RMS {errors[n]:.2f} px, above {limit:.2f} px ({why})"
            del usable[n]
    return Intrinsics(
        np.asarray(K, float),
        np.asarray(dist, float).ravel()[:5],
        image_size,
        float(rms),
        list(views.values()),
    )


def coverage_image(
    detections: list[Detection | None], image_size: tuple[int, int], cells: tuple[int, int] = (8, 6)
) -> np.ndarray:
    """A picture (H, W, 3) BGR of where the board's points fell over the image, one
    colour per view, on a grid of cells shaded by whether any point fell in them: a
    calibration wants the corners and borders covered, where distortion is largest."""
    w, h = image_size
    out = np.full((h, w, 3), 40, np.uint8)
    hit = np.zeros(cells[::-1], bool)
    colours = [
        tuple(int(c) for c in cv2.applyColorMap(np.uint8([[i * 37 % 256]]), cv2.COLORMAP_HSV)[0, 0])
        for i in range(len(detections))
    ]
    for d in detections:
        if d is None:
            continue
        cx = np.clip((d.uv_px[:, 0] / w * cells[0]).astype(int), 0, cells[0] - 1)
        cy = np.clip((d.uv_px[:, 1] / h * cells[1]).astype(int), 0, cells[1] - 1)
        hit[cy, cx] = True
    for j in range(cells[1]):
        for i in range(cells[0]):
            if hit[j, i]:
                p0 = (i * w // cells[0], j * h // cells[1])
                p1 = ((i + 1) * w // cells[0] - 1, (j + 1) * h // cells[1] - 1)
                cv2.rectangle(out, p0, p1, (70, 90, 70), -1)
    for d, colour in zip(detections, colours, strict=True):
        if d is None:
            continue
        hull = cv2.convexHull(d.uv_px.astype(np.float32)).astype(np.int32)
        cv2.polylines(out, [hull], True, colour, 1, cv2.LINE_AA)
        for u, v in d.uv_px:
            cv2.circle(out, (round(float(u)), round(float(v))), 2, colour, -1, cv2.LINE_AA)
    text = f"{hit.mean():.0%} of {cells[0]}x{cells[1]} cells covered"
    cv2.putText(
        out,
        text,
        (10, h - 12),
        cv2.FONT_HERSHEY_SIMPLEX,
        max(0.5, w / 1400),
        (255, 255, 255),
        1,
        cv2.LINE_AA,
    )
    return out
