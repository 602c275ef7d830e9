"""The circle-and-axes sticker in an inspection image: its pose, as the paper measured
the cell's accuracy (a 15 mm circle with its axes at the label's centre).

The sticker (data_synth.textures.sticker, 40 mm square): a black circle of radius
15 mm about its centre, a red arrow along its x axis and a green one along y, from the
centre out to 18.4 mm. Seen by a colour camera near its preset view:

1. the red and the green pixels each give a line (their principal axis), and their
   crossing is the centre; the side each lies on gives the axis' sign;
2. the ring's outer and inner edges (where it is darker than half-way between paper
   and ink) give two ellipses;
3. each line meets each ellipse twice, and half-way between the outer and the inner
   meeting lies the circle's line: the points (+-15, 0) and (0, +-15) mm;
4. planar PnP (IPPE) on those four and the centre gives the sticker's pose.

Lines and conics stay lines and conics through a pinhole, so all of it is done on
undistorted pixels, and the points are exact images of the sticker's (the centre of
the fitted ellipse is not the circle centre's image, and is not used).

Frames: the sticker's x and y as printed, z into the face it is stuck on; mm.
"""

from __future__ import annotations

import cv2
import numpy as np

from mixline import se3
from mixline.camera import undistort_pixels

RADIUS_MM = 15.0
#: How far the arrows reach from the centre, mm (0.46 of the 40 mm side).
ARROW_MM = 18.4


#: The circle's line width, mm (where an arrow crosses it, the arrow stands in for it).
LINE_MM = 0.8


class StickerError(ValueError):
    """No sticker found, or one whose parts do not fit together; the message says why."""


def _line(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Principal axis of points (N, 2): (a point on it, its unit direction)."""
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    return c, vt[0]


def _crossing(p: np.ndarray, d: np.ndarray, q: np.ndarray, e: np.ndarray) -> np.ndarray:
    """Where the lines p + s d and q + t e meet (2,)."""
    A = np.column_stack([d, -e])
    if abs(np.linalg.det(A)) < 1e-6:
        raise StickerError("the sticker's axes are parallel in the image")
    s, _ = np.linalg.solve(A, q - p)
    return p + s * d


def ellipse_conic(ellipse) -> np.ndarray:
    """cv2.fitEllipse's ((cx, cy), (width, height), angle_deg) -> the conic C (3, 3) with
    x^T C x = 0 for points x = (u, v, 1) on it."""
    (cx, cy), (w, h), angle = ellipse
    a, b = w / 2.0, h / 2.0
    t = np.radians(angle)
    R = np.array([[np.cos(t), -np.sin(t)], [np.sin(t), np.cos(t)]])
    M = R @ np.diag([1 / a**2, 1 / b**2]) @ R.T
    c = np.array([cx, cy])
    C = np.zeros((3, 3))
    C[:2, :2] = M
    C[:2, 2] = C[2, :2] = -M @ c
    C[2, 2] = c @ M @ c - 1.0
    return C


def line_meets_conic(C: np.ndarray, p: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The parameters t (2,) where p + t d meets the conic C, ascending."""
    P = np.r_[p, 1.0]
    D = np.r_[d, 0.0]
    a, b, c = D @ C @ D, 2 * P @ C @ D, P @ C @ P
    disc = b * b - 4 * a * c
    if a == 0 or disc <= 0:
        raise StickerError("an axis of the sticker does not cross its circle")
    r = np.sqrt(disc)
    return np.sort([(-b - r) / (2 * a), (-b + r) / (2 * a)])


def fit_ellipse(uv: np.ndarray, rounds: int = 2) -> np.ndarray:
    """The conic (3, 3) of the ellipse through points uv (N, 2), robustly: fitted, then
    refitted without the points more than 3 robust sigmas (and 0.5 px) off it."""
    keep = np.ones(len(uv), bool)
    for _ in range(rounds + 1):
        C = ellipse_conic(cv2.fitEllipse(uv[keep].astype(np.float32)))
        x = np.column_stack([uv, np.ones(len(uv))])
        grad = 2 * x @ C[:, :2]
        off = np.abs(np.einsum("ni,ij,nj->n", x, C, x)) / np.linalg.norm(grad, axis=1)
        limit = max(0.5, 3 * 1.4826 * float(np.median(off[keep])))
        if np.all(keep == (off < limit)):
            break
        keep = off < limit
        if keep.sum() < 20:
            raise StickerError("the sticker's circle is not an ellipse in the image")
    return C


def _ring_edges(contours, hierarchy, origin, K, dist, centre, radius) -> tuple:
    """The ring's outer and inner edges, undistorted pixels (N, 2) each: the region
    about the centre at about the circle's radius, and the hole inside it."""
    if hierarchy is None:
        raise StickerError("no circle about the sticker's centre")
    for i, c in enumerate(contours):
        if hierarchy[0][i][3] != -1:  # a hole: not an outer edge
            continue
        outer = undistort_pixels(c.reshape(-1, 2).astype(float) + origin, K, dist)
        d = np.linalg.norm(outer - centre, axis=1)
        if len(outer) < 20 or not (0.8 * radius < np.median(d) < 1.25 * radius):
            continue
        child = hierarchy[0][i][2]
        holes = []
        while child != -1:
            holes.append(contours[child])
            child = hierarchy[0][child][0]
        if not holes:
            continue
        inner = undistort_pixels(max(holes, key=len).reshape(-1, 2).astype(float) + origin, K, dist)
        d_in = np.median(np.linalg.norm(inner - centre, axis=1))
        if 0.7 * radius < d_in < 1.1 * radius:
            return outer, inner
    raise StickerError("no circle about the sticker's centre")


def sticker_pose(rgb: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """T_cam_sticker (4, 4), mm, of the sticker in a colour image.

    rgb: (H, W, 3) float in [0, 1] (or uint8), the camera (K, dist) at the image's size.
    Raises StickerError when the arrows or the ring are not found, or do not agree."""
    rgb = np.asarray(rgb, np.float32)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"the image must be (H, W, 3) colour, got shape {rgb.shape}")
    if rgb.max() > 1.5:
        rgb = rgb / 255.0
    r, g, b = rgb[..., 0], rgb[..., 1], rgb[..., 2]
    red = (r > 0.2) & (r > 2.0 * g) & (r > 2.0 * b)
    green = (g > 0.15) & (g > 1.6 * r) & (g > 1.6 * b)
    if red.sum() < 30 or green.sum() < 30:
        raise StickerError(
            f"no sticker: {int(red.sum())} red and {int(green.sum())} green pixels (30 needed)"
        )
    K = se3.as_array("K", K, (3, 3))

    def pixels(mask, box=None):
        v, u = np.nonzero(mask)
        uv = np.column_stack([u, v]).astype(float)
        if box is not None:
            uv = uv[np.all((uv >= box[0]) & (uv <= box[1]), axis=1)]
        return undistort_pixels(uv, K, dist)

    red_uv, green_uv = pixels(red), pixels(green)
    p, dx = _line(red_uv)
    q, dy = _line(green_uv)
    centre = _crossing(p, dx, q, dy)
    # Signs: each arrow lies on its positive side of the centre.
    dx *= np.sign((red_uv.mean(axis=0) - centre) @ dx) or 1.0
    dy *= np.sign((green_uv.mean(axis=0) - centre) @ dy) or 1.0
    reach = np.percentile(np.r_[(red_uv - centre) @ dx, (green_uv - centre) @ dy], 99)
    radius = reach * RADIUS_MM / ARROW_MM
    # The ring lies within the arrows' reach of where they meet (a margin for the lens:
    # the box is in the image's own pixels).
    box = (centre - 1.5 * reach, centre + 1.5 * reach)
    grey = rgb.mean(axis=2)
    # Paper and ink as they are about the centre (the face around may be as bright).
    (bx0, by0), (bx1, by1) = np.clip(box[0], 0, None).astype(int), box[1].astype(int) + 1
    near = grey[by0:by1, bx0:bx1]
    white, black = np.percentile(near, 90), np.percentile(near, 1)
    # The circle's radius in the image: where the dark pixels about the centre crowd
    # (their distances' mode), from about the arrows' reach down.
    dark = pixels((grey < (white + black) / 2) & ~red & ~green, box)
    d = np.linalg.norm(dark - centre, axis=1)
    counts, bins = np.histogram(d, bins=np.arange(0.5 * radius, 1.3 * radius, 1.0))
    if counts.max() < 20:
        raise StickerError("no circle about the sticker's centre")
    radius = float(bins[np.argmax(counts)] + 0.5)
    # The ring as a region: its pixels darker than half-way, with the arrows where they
    # cross it (drawn over it), within the box about the centre.
    ring = (grey < (white + black) / 2) & ~red & ~green
    for mask, uv in ((red, red_uv), (green, green_uv)):
        v, u = np.nonzero(mask)
        d = np.abs(np.linalg.norm(uv - centre, axis=1) / radius - 1.0)
        on = d < 0.5 * LINE_MM / RADIUS_MM  # where the arrow covers the ring
        ring[v[on], u[on]] = True
    (x0, y0), (x1, y1) = np.clip(box[0], 0, None).astype(int), box[1].astype(int) + 1
    contours, hierarchy = cv2.findContours(
        ring[y0:y1, x0:x1].astype(np.uint8), cv2.RETR_CCOMP, cv2.CHAIN_APPROX_NONE
    )
    edges = _ring_edges(contours, hierarchy, np.array([x0, y0]), K, dist, centre, radius)
    # Each axis meets the outer and the inner edge; half-way between lies the line's
    # centre, at the radius whatever the line's width and however the edges are traced.
    outer, inner = (fit_ellipse(e) for e in edges)
    pts, obj = [centre], [[0.0, 0.0, 0.0]]
    for direction, axis in ((dx, 0), (dy, 1)):
        t_out = line_meets_conic(outer, centre, direction)
        t_in = line_meets_conic(inner, centre, direction)
        for k, sign in ((1, 1.0), (0, -1.0)):
            pts.append(centre + 0.5 * (t_out[k] + t_in[k]) * direction)
            xyz = [0.0, 0.0, 0.0]
            xyz[axis] = sign * RADIUS_MM
            obj.append(xyz)
    ok, rvec, tvec = cv2.solvePnP(np.array(obj), np.array(pts), K, None, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise StickerError("PnP failed on the sticker's points")
    return se3.make_T(cv2.Rodrigues(rvec)[0], tvec.ravel())
