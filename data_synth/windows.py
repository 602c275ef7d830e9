"""Full-resolution windows around a unit's top-plate corners: the corner refiner's data.

The corner network sees the guidance image at its working resolution (a quarter of the
sensor's side); a refiner looks again at each corner in the full-resolution image. Its
windows are drawn from the same scenes as the network's images (data_synth.scene), by
the renderer's window path (a crop of the full-resolution render, at a fraction of its
cost), around each visible corner's labelled position shifted by an error like the
network's, and exposed by the sensor model with the image's settings: blur in the
sensor's own pixels (the working image's sigma times the downscale), vignetting at
the window's place, auto-exposure from a small render of the whole image. Pixels
beyond the sensor are black, as the refiner's zero padding makes them.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from data_synth.scene import OCCLUSION_TOLERANCE_MM, Sample, Synthesizer, corner_labels
from data_synth.sensor import expose, to_grey, vignetting_gain
from mixline.camera import Camera, scaled_camera


@dataclass(frozen=True)
class CornerWindow:
    """One corner seen at full resolution.

    image: (S, S) uint8 grey. origin_px: (2,) int, the full image's pixel (u, v) at the
    window's pixel (0, 0). corner: 0..3 (TL, TR, BR, BL). uv_px: (2,) the corner's
    labelled position in the full image (distorted pixels, OpenCV centres).
    quad_uv_px: (4, 2) all four labelled corners, in the same pixels.
    """

    image: np.ndarray
    origin_px: np.ndarray
    corner: int
    uv_px: np.ndarray
    quad_uv_px: np.ndarray


def exposure_level(synth: Synthesizer, sample: Sample) -> float:
    """The 99th percentile of the whole image's signal (before the exposure gain, with
    the sample's vignetting), from a render at half the working resolution (the same
    lens: the same view)."""
    try:
        small = scaled_camera(synth.camera, 0.5)
    except ValueError:  # an odd working size
        small = synth.camera
    view = synth.renderer.render(sample.scene, small, sample.T_base_eth, shadows=sample.shadows)
    grey = to_grey(view.colour)
    if sample.sensor.vignetting > 0:
        grey = grey * vignetting_gain(small.width_px, small.height_px, sample.sensor.vignetting)
    return float(np.percentile(grey, 99))


def corner_windows(
    synth: Synthesizer,
    sample: Sample,
    camera: Camera,
    size_px: int = 96,
    error_px: float = 4.0,
    rng: np.random.Generator | None = None,
) -> list[CornerWindow]:
    """A window of size_px x size_px of ``camera`` (the full-resolution guidance camera)
    around each visible corner of the sample's unit (none for an empty scene, none for
    an occluded corner), centred within error_px (per axis, uniform) of the corner.

    rng: the windows' errors and noise (default: the sample's own generator).
    """
    if size_px < 8:
        raise ValueError(f"size_px must be at least 8, got {size_px}")
    if sample.product is None:
        return []
    rng = sample.rng if rng is None else rng
    labels = corner_labels(camera, sample.T_eth_object, sample.product, None)
    visible = np.flatnonzero(labels.visibility == 2)
    if visible.size == 0:
        return []
    level = exposure_level(synth, sample)
    downscale = camera.width_px / synth.camera.width_px
    params = replace(sample.sensor, blur_sigma_px=sample.sensor.blur_sigma_px * downscale)
    u = np.arange(size_px)
    windows = []
    for k in visible:
        centre = labels.uv_px[k] + rng.uniform(-error_px, error_px, 2)
        u0, v0 = (np.floor(centre + 0.5) - size_px // 2).astype(int)
        view = synth.renderer.render(
            sample.scene,
            camera,
            sample.T_base_eth,
            shadows=sample.shadows,
            window=(int(u0), int(v0), size_px, size_px),
        )
        col, row = (np.floor(labels.uv_px[k] + 0.5) - (u0, v0)).astype(int)
        depth = view.depth_mm[row, col]
        if 0 < depth < labels.depth_mm[k] - OCCLUSION_TOLERANCE_MM:
            continue  # something stands over the corner
        image = expose(
            to_grey(view.colour),
            params,
            rng,
            window=(int(u0), int(v0), camera.width_px, camera.height_px),
            level_p99=level,
        )
        outside = ~(
            ((u0 + u)[None, :] >= 0)
            & ((u0 + u)[None, :] < camera.width_px)
            & ((v0 + u)[:, None] >= 0)
            & ((v0 + u)[:, None] < camera.height_px)
        )
        image[outside] = 0
        windows.append(
            CornerWindow(
                image, np.array([u0, v0]), int(k), labels.uv_px[k].copy(), labels.uv_px.copy()
            )
        )
    return windows
