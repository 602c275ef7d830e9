"""The guidance camera's monochrome sensor, applied to a rendered colour image.

The lens blurs and vignettes the image, the sensor integrates it with an exposure, its
response curve (gamma) maps it to grey levels, and shot and read noise are added to
those levels before they are rounded to 8 bits. The input is the renderer's colour,
which pyrender gives gamma-encoded (1 / 2.2), not linear light: the blur, vignetting
and exposure act on it as on light, an approximation, and the noise's variance is per
grey level of the output, as a camera's is seen in its images.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Relative sensitivity of a monochrome sensor to R, G, B (Rec. 601 luma weights).
GREY_WEIGHTS = np.array([0.299, 0.587, 0.114], np.float32)


@dataclass(frozen=True)
class SensorParams:
    """One image's sensor settings.

    exposure: gain on the signal (1: unchanged). gamma: response exponent, output =
    signal ** (1 / gamma). blur_sigma_px: Gaussian blur of the optics. noise_std: read
    noise, grey levels. shot_noise: variance added per grey level of the output.
    vignetting: share of brightness lost at the image corners. motion_px: (du, dv) how
    far the scene moves across the image during the exposure (a unit on a running
    belt), centred on the exposure's middle; (0, 0) for a still scene.
    """

    exposure: float = 1.0
    gamma: float = 1.0
    blur_sigma_px: float = 0.0
    noise_std: float = 0.0
    shot_noise: float = 0.0
    vignetting: float = 0.0
    motion_px: tuple[float, float] = (0.0, 0.0)
    #: Scale the signal so its 99th percentile sits at 0.8 before the exposure gain, as
    #: an installer sets a fixed exposure for the hall's light.
    auto_exposure: bool = True


def motion_kernel(du_px: float, dv_px: float) -> np.ndarray:
    """(k, k) float32 kernel, summing to 1, of a scene moving by (du, dv) px during the
    exposure at a constant speed: the segment from -(du, dv) / 2 to +(du, dv) / 2,
    sampled every 0.1 px and splatted bilinearly, so its centroid is the centre and its
    spread along the motion that of a uniform segment (length^2 / 12)."""
    length = float(np.hypot(du_px, dv_px))
    half = int(np.ceil(length / 2)) + 1
    k = np.zeros((2 * half + 1, 2 * half + 1), np.float64)
    n = max(2, int(np.ceil(length / 0.1)) + 1)
    s = (np.arange(n) + 0.5) / n - 0.5  # midpoints of n equal parts of the exposure
    for x, y in zip(half + s * du_px, half + s * dv_px, strict=True):
        x0, y0 = int(np.floor(x)), int(np.floor(y))
        fx, fy = x - x0, y - y0
        k[y0, x0] += (1 - fx) * (1 - fy)
        k[y0, x0 + 1] += fx * (1 - fy)
        k[y0 + 1, x0] += (1 - fx) * fy
        k[y0 + 1, x0 + 1] += fx * fy
    return (k / k.sum()).astype(np.float32)


def to_grey(colour: np.ndarray) -> np.ndarray:
    """(H, W, 3) RGB float -> (H, W) float32 grey as the monochrome sensor sees it."""
    return np.asarray(colour, np.float32) @ GREY_WEIGHTS


def vignetting_gain(
    width_px: int, height_px: int, strength: float, window: tuple[int, int, int, int] | None = None
) -> np.ndarray:
    """(H, W) gain, 1 at the centre falling smoothly to 1 - strength at the corners.

    window: (u0, v0, w, h): the gain of that window of the (width_px, height_px) image,
    (h, w) then.
    """
    u0, v0, w, h = window if window is not None else (0, 0, width_px, height_px)
    u = (np.arange(u0, u0 + w) - (width_px - 1) / 2) / ((width_px - 1) / 2)
    v = (np.arange(v0, v0 + h) - (height_px - 1) / 2) / ((height_px - 1) / 2)
    r2 = (u[None, :] ** 2 + v[:, None] ** 2) / 2.0  # 1 at the corners
    return (1.0 - strength * r2**1.5).astype(np.float32)


def expose(
    grey: np.ndarray,
    params: SensorParams,
    rng: np.random.Generator,
    window: tuple[int, int, int, int] | None = None,
    level_p99: float | None = None,
) -> np.ndarray:
    """(H, W) float grey in [0, 1] (the renderer's, module docstring) -> (H, W) uint8
    camera image.

    For a window of a larger image: window (u0, v0, width_px, height_px) places ``grey``
    at (u0, v0) of an image of that size (vignetting), and level_p99 is the whole
    image's 99th percentile (auto-exposure), from a render of it at any resolution.
    """
    signal = np.asarray(grey, np.float32)
    if np.hypot(*params.motion_px) > 0:
        signal = cv2.filter2D(
            signal, -1, motion_kernel(*params.motion_px), borderType=cv2.BORDER_REFLECT
        )
    if params.blur_sigma_px > 0:
        signal = cv2.GaussianBlur(signal, (0, 0), params.blur_sigma_px)
    if params.vignetting > 0:
        h, w = signal.shape
        u0, v0, full_w, full_h = window if window is not None else (0, 0, w, h)
        signal = signal * vignetting_gain(full_w, full_h, params.vignetting, (u0, v0, w, h))
    gain = params.exposure
    if params.auto_exposure:
        level = float(np.percentile(signal, 99)) if level_p99 is None else level_p99
        gain *= 0.8 / max(level, 1e-3)
    signal = np.clip(signal * gain, 0.0, 1.0)
    if params.gamma != 1.0:
        signal = signal ** (1.0 / params.gamma)
    levels = signal * 255.0
    variance = params.noise_std**2 + params.shot_noise * levels
    if np.any(variance > 0):
        levels = levels + rng.standard_normal(levels.shape, dtype=np.float32) * np.sqrt(variance)
    return np.clip(np.rint(levels), 0, 255).astype(np.uint8)
