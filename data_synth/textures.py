"""Procedural textures: (H, W, 3) uint8 RGB images drawn from a numpy Generator.

Nothing is loaded from disk: belt, floor, cardboard, label print and the inspection
sticker are all made here, so a dataset depends only on its seed.
"""

from __future__ import annotations

import cv2
import numpy as np

_TEXT = "ABCDEFGHJKLMNPRSTUVWXYZ0123456789-/ "


def value_noise(rng: np.random.Generator, size_px: int, octaves: int = 4) -> np.ndarray:
    """(size, size) float32 in about [0, 1]: smooth noise summed over octaves."""
    out = np.zeros((size_px, size_px), np.float32)
    weight, total = 1.0, 0.0
    cells = 4
    for _ in range(octaves):
        grid = rng.random((cells, cells)).astype(np.float32)
        # Wrap-around so the texture tiles without a seam.
        grid = np.pad(grid, ((0, 1), (0, 1)), mode="wrap")
        up = cv2.resize(grid, (size_px + size_px // cells,) * 2, interpolation=cv2.INTER_CUBIC)
        out += weight * up[:size_px, :size_px]
        total += weight
        weight *= 0.5
        cells *= 2
    return np.clip(out / total, 0.0, 1.0)


def _tint(grey: np.ndarray, rgb: np.ndarray) -> np.ndarray:
    return np.clip(grey[..., None] * np.asarray(rgb, np.float32) * 255.0, 0, 255).astype(np.uint8)


def belt(rng: np.random.Generator, size_px: int = 256) -> np.ndarray:
    """Rubber conveyor belt: dark, fine grain, faint ribs across the travel direction."""
    level = rng.uniform(0.12, 0.35)
    grain = value_noise(rng, size_px, octaves=5)
    ribs = 0.5 + 0.5 * np.sin(np.arange(size_px) * 2 * np.pi / rng.choice([8, 16, 32]))
    grey = level * (0.75 + 0.35 * grain + 0.12 * ribs[None, :] * rng.uniform(0, 1))
    tint = 1.0 + rng.uniform(-0.08, 0.08, 3)
    out = _tint(grey, tint)
    for _ in range(rng.integers(0, 6)):  # scuffs and dust
        c = rng.integers(0, size_px, 2)
        cv2.ellipse(
            out,
            (int(c[0]), int(c[1])),
            (int(rng.integers(3, 30)), int(rng.integers(1, 6))),
            float(rng.uniform(0, 180)),
            0,
            360,
            (int(rng.uniform(50, 140)),) * 3,
            -1,
        )
    return cv2.GaussianBlur(out, (3, 3), 0)


def concrete(rng: np.random.Generator, size_px: int = 256) -> np.ndarray:
    """Factory floor: grey concrete with blotches, sometimes a painted safety line."""
    grey = rng.uniform(0.35, 0.7) * (0.7 + 0.6 * value_noise(rng, size_px, octaves=6))
    out = _tint(grey, 1.0 + rng.uniform(-0.06, 0.06, 3))
    if rng.random() < 0.5:
        y = int(rng.integers(0, size_px - 40))
        colour = [(40, 190, 230), (230, 200, 40), (240, 240, 240), (60, 160, 60)][rng.integers(4)]
        out[y : y + int(rng.integers(12, 40))] = colour
    return out


def cardboard(rng: np.random.Generator, size_px: int = 128) -> np.ndarray:
    """Brown corrugated cardboard, sometimes with a strip of tape."""
    grey = 0.75 + 0.25 * value_noise(rng, size_px, octaves=3)
    rgb = np.array([0.62, 0.46, 0.30]) * rng.uniform(0.7, 1.2)
    out = _tint(grey, rgb)
    if rng.random() < 0.6:
        x = int(rng.integers(0, size_px - 24))
        out[:, x : x + 20] = np.clip(out[:, x : x + 20] * 1.3 + 20, 0, 255).astype(np.uint8)
    return out


def label(rng: np.random.Generator, width_px: int = 384, height_px: int = 256) -> np.ndarray:
    """A rating label: white, a heading, lines of small print and a barcode."""
    out = np.full((height_px, width_px, 3), 245, np.uint8)
    cv2.rectangle(out, (4, 4), (width_px - 5, height_px - 5), (20, 20, 20), 3)
    cv2.rectangle(out, (4, 4), (width_px - 5, height_px // 6), (30, 30, 30), -1)
    cv2.putText(out, "OUTDOOR UNIT", (14, height_px // 6 - 10), 0, 1.0, (245,) * 3, 2)
    y = height_px // 6 + 26
    while y < height_px * 0.66:
        text = "".join(rng.choice(list(_TEXT), int(rng.integers(10, 22))))
        cv2.putText(out, text, (14, y), 0, 0.6, (25,) * 3, 1)
        y += 22
    x = 14
    top = int(height_px * 0.72)
    while x < width_px - 20:
        w = int(rng.integers(2, 6))
        cv2.rectangle(out, (x, top), (x + w - 1, height_px - 14), (15,) * 3, -1)
        x += w + int(rng.integers(2, 6))
    return out


def sticker(size_px: int = 400, radius_frac: float = 15.0 / 40.0) -> np.ndarray:
    """The circle-and-axes target sticker: a black circle centred on the square, x axis
    to the right and y axis down (the target frame's axes as the camera sees its face).

    radius_frac: circle radius over the square's side (15 mm on a 40 mm sticker).
    """
    out = np.full((size_px, size_px, 3), 250, np.uint8)
    c = size_px // 2
    r = round(radius_frac * size_px)
    thick = max(2, size_px // 50)  # 0.8 mm lines on a 40 mm sticker
    cv2.circle(out, (c, c), r, (10, 10, 10), thick, cv2.LINE_AA)
    tip = int(size_px * 0.46)
    cv2.arrowedLine(out, (c, c), (c + tip, c), (200, 20, 20), thick, cv2.LINE_AA, tipLength=0.08)
    cv2.arrowedLine(out, (c, c), (c, c + tip), (20, 160, 20), thick, cv2.LINE_AA, tipLength=0.08)
    return out


def top_face(width_mm: float, depth_mm: float, marks, px_per_mm: float = 0.5) -> np.ndarray:
    """The top face's print: white (the paint shows through) with its marks drawn
    (mixline.config.TopMark). Row 0 is the back edge (y = depth), column 0 the left
    (x = 0), as meshes.quad maps it."""
    w, h = round(width_mm * px_per_mm), round(depth_mm * px_per_mm)
    out = np.full((h, w, 3), 255, np.uint8)
    for mark in marks:
        (x, y), (mw, md) = mark.centre_mm, mark.size_mm
        c = (round(x * px_per_mm), round((depth_mm - y) * px_per_mm))
        half = (max(1, round(mw * px_per_mm / 2)), max(1, round(md * px_per_mm / 2)))
        p0, p1 = (c[0] - half[0], c[1] - half[1]), (c[0] + half[0], c[1] + half[1])
        if mark.kind == "screw":
            cv2.circle(out, c, half[0], (60, 60, 60), -1, cv2.LINE_AA)
        elif mark.kind == "logo":
            cv2.rectangle(out, p0, p1, (40, 40, 45), -1)
            scale = 0.9 * (2 * half[1]) / 30.0
            cv2.putText(
                out,
                "MIX",
                (p0[0] + 3, p1[1] - 3),
                0,
                scale,
                (230, 230, 230),
                max(1, round(scale * 2)),
                cv2.LINE_AA,
            )
        else:  # label
            cv2.rectangle(out, p0, p1, (250, 250, 250), -1)
            cv2.rectangle(out, p0, p1, (30, 30, 30), 1)
            for k in range(1, 4):
                yy = p0[1] + k * (p1[1] - p0[1]) // 4
                cv2.line(out, (p0[0] + 3, yy), (p1[0] - 3 - 6 * k, yy), (40, 40, 40), 1)
    return out
