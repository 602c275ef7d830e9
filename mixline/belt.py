"""The running belt: its position over time, the encoder that measures it, and a pose
carried along it.

A unit on the belt moves with it: its pose at time t is its pose at the guidance
image's capture carried by the belt's travel since, along the belt frame's x. The
cell publishes each unit's targets with the encoder's reading at the capture
(``belt_mm``); a controller that follows the belt carries them by the encoder's travel
since that reading (``carry``), so the recognition's latency costs no accuracy. What
is left: the encoder's counts and its calibrated mm per count, and the error of the
capture's time stamp and of the controller's following, each times the belt's speed.

Units: mm, s; T_a_b is frame b in frame a (4, 4).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mixline import se3


def carry(T_base_x: np.ndarray, T_base_belt: np.ndarray, travel_mm: float) -> np.ndarray:
    """(4, 4) the pose T_base_x moved ``travel_mm`` along the belt's x (its direction of
    travel, the x column of T_base_belt): where a frame riding on the belt is after
    that travel, mm."""
    T = se3.as_array("T_base_x", T_base_x, (4, 4))
    along = se3.as_array("T_base_belt", T_base_belt, (4, 4))[:3, 0]
    return se3.compose(se3.translation(float(travel_mm) * along), T)


@dataclass(frozen=True)
class BeltMotion:
    """The belt's true position s(t) = v t + a sin(2 pi f t + phase), mm: a nominal
    speed v (mm/s) with a ripple of ``ripple`` times v in speed at ``ripple_hz`` (a
    drive's load changes, a roller's eccentricity)."""

    speed_mm_s: float
    ripple: float = 0.0
    ripple_hz: float = 1.0
    phase_rad: float = 0.0

    def position_mm(self, t_s: float) -> float:
        """s(t), mm."""
        w = 2 * np.pi * self.ripple_hz
        a = self.ripple * self.speed_mm_s / w if w > 0 else 0.0
        return float(self.speed_mm_s * t_s + a * np.sin(w * t_s + self.phase_rad))


@dataclass(frozen=True)
class Encoder:
    """An incremental encoder on the belt: it counts whole steps of ``mm_per_count``
    (the truth) and the cell reads counts times its calibrated mm per count, off the
    truth by the relative ``scale_error``."""

    mm_per_count: float
    scale_error: float = 0.0

    def __post_init__(self) -> None:
        if not self.mm_per_count > 0:
            raise ValueError(f"mm_per_count must be > 0, got {self.mm_per_count}")

    def reading_mm(self, position_mm: float) -> float:
        """The belt position as the cell reads it, mm, at the true position."""
        counts = np.floor(position_mm / self.mm_per_count)
        return float(counts * self.mm_per_count * (1.0 + self.scale_error))


def image_motion_px(camera, T_eth_belt: np.ndarray, xyz_eth_mm: np.ndarray, travel_mm: float):
    """(du, dv) px: how far the image of the point xyz_eth_mm (3,) (in the camera frame)
    moves while it travels ``travel_mm`` along the belt; camera: mixline.camera.Camera,
    T_eth_belt (4, 4)."""
    p = se3.as_array("xyz_eth_mm", xyz_eth_mm, (3,))
    along = se3.as_array("T_eth_belt", T_eth_belt, (4, 4))[:3, 0]
    uv = camera.project(np.stack([p - along * travel_mm / 2, p + along * travel_mm / 2]))
    return tuple(float(x) for x in uv[1] - uv[0])
