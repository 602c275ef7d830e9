"""A picture of one locate result: what the network found and what the pose says.

Drawn on the guidance image: each corner found (TL red, TR green, BR blue, BL yellow,
with its score; a cross for one set aside or called hidden, a square for one completed
from the plate's parallelogram), the top plate's outline
and the object's axes (x red, y green, z blue, 200 mm) projected from the pose through
the camera's lens model, each target's position with its name, and a status line
(located, or the reason why not).
"""

from __future__ import annotations

import cv2
import numpy as np

from inference.locator import Location, as_grey_u8, image_camera
from mixline import se3
from mixline.config import CORNER_NAMES, Product

CORNER_BGR = [(40, 40, 230), (40, 200, 40), (230, 90, 30), (20, 210, 230)]
AXIS_BGR = [(40, 40, 230), (40, 200, 40), (230, 90, 30)]
AXIS_MM = 200.0


def draw_location(image: np.ndarray, loc: Location, camera_full, product: Product) -> np.ndarray:
    """(H, W, 3) uint8 BGR: ``image`` (any format Locator takes) with ``loc`` drawn on.
    camera_full: the guidance camera as calibrated (mixline.camera.Camera)."""
    grey = as_grey_u8(image)
    h, w = grey.shape
    camera = image_camera(camera_full, w, h)
    out = cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)
    s = max(1, round(w / 648))  # line widths and text size grow with the image
    if loc.T_eth_object is not None:
        T = loc.T_eth_object
        outline = _polyline(product.top_plate_corners_mm)
        uv = camera.project(se3.transform_points(T, outline))
        cv2.polylines(out, [_px(uv)], True, (255, 255, 255), s, cv2.LINE_AA)
        origin = se3.transform_points(T, np.zeros((1, 3)))
        for k in range(3):
            tip = se3.transform_points(T, np.eye(3)[k : k + 1] * AXIS_MM)
            a, b = camera.project(np.vstack([origin, tip]))
            cv2.arrowedLine(out, _pt(a), _pt(b), AXIS_BGR[k], 2 * s, cv2.LINE_AA, tipLength=0.1)
        for target, t in zip(product.targets, loc.targets, strict=False):
            p = se3.transform_points(T @ target.T_object_target.T, np.zeros((1, 3)))
            if p[0, 2] <= 0:
                continue
            q = camera.project(p)[0]
            colour = (255, 255, 255) if t["reachable"] else (60, 60, 255)
            cv2.drawMarker(out, _pt(q), colour, cv2.MARKER_DIAMOND, 14 * s, 2 * s)
            _text(out, t["name"], q + np.array([10 * s, -6 * s]), 0.45 * s, colour)
    for k, name in enumerate(CORNER_NAMES):
        if name in loc.set_aside_px:  # found, but not where the outline puts it
            p = loc.uv_px[k]
            cv2.drawMarker(out, _pt(p), CORNER_BGR[k], cv2.MARKER_TILTED_CROSS, 12 * s, 2 * s)
            _text(out, f"{name} set aside", p + np.array([8 * s, 16 * s]), 0.45 * s, CORNER_BGR[k])
        elif loc.called_hidden[k]:  # found, but the visibility head calls it hidden
            p = loc.uv_px[k]
            cv2.drawMarker(out, _pt(p), CORNER_BGR[k], cv2.MARKER_TILTED_CROSS, 12 * s, 2 * s)
            _text(out, f"{name} hidden", p + np.array([8 * s, 16 * s]), 0.45 * s, CORNER_BGR[k])
        elif loc.found[k] and loc.completed[k]:  # placed by the other three, not its peak
            p = loc.uv_px[k]
            cv2.drawMarker(out, _pt(p), CORNER_BGR[k], cv2.MARKER_SQUARE, 12 * s, 2 * s)
            _text(out, f"{name} completed", p + np.array([8 * s, 16 * s]), 0.45 * s, CORNER_BGR[k])
        elif loc.found[k]:
            p = loc.uv_px[k]
            cv2.circle(out, _pt(p), 6 * s, CORNER_BGR[k], 2 * s, cv2.LINE_AA)
            _text(
                out,
                f"{name} {loc.score[k]:.2f}",
                p + np.array([8 * s, 16 * s]),
                0.45 * s,
                CORNER_BGR[k],
            )
    status = f"{product.name}: " + ("located" if loc.located else "NOT located")
    if loc.reason:
        status += f" ({loc.reason})"
    _text(out, status, np.array([8.0, 22.0 * s]), 0.55 * s, (255, 255, 255))
    return out


def _polyline(corners_mm: np.ndarray, per_edge: int = 16) -> np.ndarray:
    """Points along the closed polygon (its edges bend under the lens's distortion)."""
    pts = []
    for a, b in zip(corners_mm, np.roll(corners_mm, -1, axis=0), strict=True):
        pts.extend(a + (b - a) * t for t in np.linspace(0, 1, per_edge, endpoint=False))
    return np.array(pts)


def _pt(uv: np.ndarray) -> tuple[int, int]:
    return round(float(uv[0])), round(float(uv[1]))


def _px(uv: np.ndarray) -> np.ndarray:
    return np.round(uv).astype(np.int32).reshape(-1, 1, 2)


def _text(img: np.ndarray, text: str, at: np.ndarray, scale: float, colour) -> None:
    p = _pt(at)
    cv2.putText(img, text, p, 0, scale, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, p, 0, scale, colour, 1, cv2.LINE_AA)
