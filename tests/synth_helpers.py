"""Test helpers for the synthetic-image tests: scenes of one unit and edge measurements."""

from __future__ import annotations

import numpy as np

from data_synth.meshes import product_parts
from data_synth.render import Look, Placed, SceneSpec
from mixline import se3
from mixline.cell import T_belt_object_on_belt

WHITE, BLACK = Look((1.0, 1.0, 1.0)), Look((0.0, 0.0, 0.0))


def top_face_mask_scene(product, T_base_object) -> SceneSpec:
    """The unit alone: its flat top face white, every other part black, on black."""
    placed = [
        Placed(p, T_base_object, WHITE if p.name == "top" else BLACK)
        for p in product_parts(product)
    ]
    return SceneSpec(placed, lights=[], ambient=1.0)


def unit_pose(cell, product, xy_mm, yaw_deg) -> np.ndarray:
    """T_base_object of a unit standing flat on the belt at xy_mm (belt frame)."""
    T_belt_object = T_belt_object_on_belt(product, np.asarray(xy_mm, float), np.radians(yaw_deg))
    return se3.compose(cell.T_base_belt, T_belt_object)


def bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Values of a (H, W) image at sub-pixel points (N, 2), OpenCV pixel centres."""
    u, v = uv[:, 0], uv[:, 1]
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    a, b = u - u0, v - v0
    h, w = image.shape
    u0, v0 = np.clip(u0, 0, w - 2), np.clip(v0, 0, h - 2)
    return (
        image[v0, u0] * (1 - a) * (1 - b)
        + image[v0, u0 + 1] * a * (1 - b)
        + image[v0 + 1, u0] * (1 - a) * b
        + image[v0 + 1, u0 + 1] * a * b
    )


def edge_corner(coverage: np.ndarray, corner: np.ndarray, neighbours) -> tuple[np.ndarray, int]:
    """Where the two edges of a bright region leaving ``corner`` meet, measured.

    coverage: (H, W) in [0, 1], the region's antialiased mask. corner: (2,) px, where
    to look; neighbours: the next corners along each edge, (2,) px each. For each
    edge, points where the mask crosses 0.5 are found across the edge, 4 to 24 px from
    the corner (within +-3 px of the expected edge), a line is fitted to them, and the
    two lines are intersected. Returns (uv (2,), points used).
    """
    lines, used = [], 0
    for other in neighbours:
        d = np.asarray(other, float) - corner
        length = np.linalg.norm(d)
        d /= length
        n = np.array([-d[1], d[0]])
        ts = np.linspace(-3.0, 3.0, 121)
        points = []
        for s in np.arange(4.0, min(24.0, length / 2)):
            p0 = corner + s * d
            values = bilinear(coverage, p0 + ts[:, None] * n) - 0.5
            cross = np.flatnonzero(np.diff(np.sign(values)) != 0)
            if len(cross) != 1:
                continue
            i = cross[0]
            t = ts[i] - values[i] * (ts[i + 1] - ts[i]) / (values[i + 1] - values[i])
            points.append(p0 + t * n)
        points = np.array(points)
        used += len(points)
        centre = points.mean(axis=0)
        direction = np.linalg.svd(points - centre)[2][0]
        lines.append((centre, direction))
    (p, a), (q, b) = lines
    s, _ = np.linalg.solve(np.column_stack([a, -b]), q - p)
    return p + s * a, used


def render_wide_unit(seed: int, index: int):
    """Unit ``index`` of ``seed`` on the wide belt (configs/cell_wide.yaml), rendered
    as `mixline seam-eval` renders it (full resolution, the cameras where the cell has
    them): (its Sample, [(image, Corners) per guidance camera])."""
    from data_synth.config import SynthSetup
    from data_synth.scene import Synthesizer
    from inference.multiview import SEAM_RENDER
    from mixline.config import CONFIG_DIR

    overrides = [f"cell={CONFIG_DIR / 'cell_wide.yaml'}", *SEAM_RENDER]
    synth = Synthesizer(SynthSetup(overrides=overrides), seed)
    try:
        sample = synth.sample(index)
        return sample, synth.render_views(sample)
    finally:
        synth.close()
