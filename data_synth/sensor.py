"""The guidance camera's monochrome sensor, applied to a rendered colour image.

Order as in a real camera: the lens blurs and vignettes the light, the sensor integrates
it with an exposure, adds shot and read noise, and its response curve (gamma) maps the
signal to 8-bit grey levels.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

#: Relative sensitivity of a monochrome sensor to linear R, G, B (Rec. 601 luma weights).
GREY_WEIGHTS = np.array([0.299, 0.587, 0.114], np.float32)


@dataclass(frozen=True)
class SensorParams:
    """One image's sensor settings.

    exposure: gain on the signal (1: unchanged). gamma: response exponent, output =
    signal ** (1 / gamma). blur_sigma_px: Gaussian blur of the optics. noise_std: read
    noise, grey levels. shot_noise: variance added per grey level of signal.
    vignetting: share of brightness lost at the image corners.
    """

    exposure: float = 1.0
    gamma: float = 1.0
    blur_sigma_px: float = 0.0
    noise_std: float = 0.0
    shot_noise: float = 0.0
    vignetting: float = 0.0
    #: Scale the signal so its 99th percentile sits at 0.8 before the exposure gain, as
    #: an installer sets a fixed exposure for the hall's light.
    auto_exposure: bool = True


def to_grey(colour: np.ndarray) -> np.ndarray:
    """(H, W, 3) RGB float -> (H, W) float32 grey as the monochrome sensor sees it."""
    return np.asarray(colour, np.float32) @ GREY_WEIGHTS


def vignetting_gain(width_px: int, height_px: int, strength: float) -> np.ndarray:
    """(H, W) gain, 1 at the centre falling smoothly to 1 - strength at the corners."""
    u = (np.arange(width_px) - (width_px - 1) / 2) / ((width_px - 1) / 2)
    v = (np.arange(height_px) - (height_px - 1) / 2) / ((height_px - 1) / 2)
    r2 = (u[None, :] ** 2 + v[:, None] ** 2) / 2.0  # 1 at the corners
    return (1.0 - strength * r2**1.5).astype(np.float32)


def expose(grey: np.ndarray, params: SensorParams, rng: np.random.Generator) -> np.ndarray:
    """(H, W) float grey in [0, 1] (linear light) -> (H, W) uint8 camera image."""
    signal = np.asarray(grey, np.float32)
    if params.blur_sigma_px > 0:
        signal = cv2.GaussianBlur(signal, (0, 0), params.blur_sigma_px)
    if params.vignetting > 0:
        signal = signal * vignetting_gain(signal.shape[1], signal.shape[0], params.vignetting)
    gain = params.exposure
    if params.auto_exposure:
        gain *= 0.8 / max(float(np.percentile(signal, 99)), 1e-3)
    signal = np.clip(signal * gain, 0.0, 1.0)
    if params.gamma != 1.0:
        signal = signal ** (1.0 / params.gamma)
    levels = signal * 255.0
    variance = params.noise_std**2 + params.shot_noise * levels
    if np.any(variance > 0):
        levels = levels + rng.standard_normal(levels.shape, dtype=np.float32) * np.sqrt(variance)
    return np.clip(np.rint(levels), 0, 255).astype(np.uint8)
