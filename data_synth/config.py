"""The typed config of synthetic-image generation (``configs/synth.yaml``).

Every range is ``[min, max]``; the renderer draws uniformly from it for each image.
``cell`` and ``products`` are paths relative to the synth config's own folder.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated

from annotated_types import Len
from pydantic import AfterValidator, Field

from mixline.camera import scaled_camera
from mixline.config import (
    CONFIG_DIR,
    Catalogue,
    CellConfig,
    CornerName,
    Strict,
    load_catalogue,
    load_cell,
    load_model,
)
from mixline.yamlio import ConfigError


def _ordered(value: list) -> list:
    if not value[0] <= value[1]:
        raise ValueError(f"must be [min, max] with min <= max, got {value}")
    return value


def _range(**bounds) -> object:
    """[min, max] of floats within ``bounds`` (pydantic Field constraints), ordered."""
    return Annotated[list[Annotated[float, Field(**bounds)]], Len(2, 2), AfterValidator(_ordered)]


Range = _range()
PositiveRange = _range(gt=0)
NonNegativeRange = _range(ge=0)
UnitRange = _range(ge=0, le=1)
KelvinRange = _range(ge=1500, le=12000)
IntRange = Annotated[list[Annotated[int, Field(ge=0)]], Len(2, 2), AfterValidator(_ordered)]
NonNegative = Annotated[float, Field(ge=0)]
Probability = Annotated[float, Field(ge=0, le=1)]


class PoseError(Strict):
    """Standard deviations of the guidance camera's pose error, per axis."""

    rotation_deg: NonNegative = 0.15
    translation_mm: NonNegative = 2.0


class CameraSynth(Strict):
    """The guidance camera as rendered: its working resolution and calibration error."""

    #: Working resolution as a fraction of the sensor's (0.25: 2592x1944 -> 648x486).
    scale: Annotated[float, Field(gt=0, le=1)] = 0.25
    #: Draw at this many times the resolution and average down, on top of the 4x
    #: multisampling (1: 4 samples per pixel; 2: 16, at about four times the time).
    supersample: Annotated[int, Field(ge=1, le=4)] = 1
    pose_error: PoseError = PoseError()


class UnitSynth(Strict):
    """Where and how the unit stands on the belt."""

    #: Product types to draw from, uniformly; empty: every type of the catalogue.
    products: list[str] = []
    yaw_deg: Range = [0.0, 360.0]
    tilt_max_deg: Annotated[float, Field(ge=0, le=10)] = 1.0
    #: Share of images with no unit at all (for false-positive tests).
    empty_fraction: Probability = 0.05
    #: Chance that a unit is placed with its top plate's outermost corner across the
    #: belt seen over a rail (the unit still on the belt): the hard kind where the
    #: plate meets a rail of its own grey, rendered on purpose for training. At 0
    #: nothing more is drawn: the images, and the fingerprint, are those of a config
    #: without the key.
    rail_corner_probability: Probability = 0.0
    #: Which of the plate's corners (TL, TR, BR, BL) may be the one placed over the
    #: rail: the unit is turned (within yaw_deg) until one of them is outermost.
    #: Empty: whichever corner is outermost at the drawn yaw. Left empty, the images
    #: and the fingerprint are those of a config without the key.
    rail_corners: list[CornerName] = []


class SceneSynth(Strict):
    """Lights, distractors and clutter around the unit."""

    lights: IntRange = [1, 4]
    light_height_mm: PositiveRange = [1400.0, 3500.0]
    #: Relative brightness of the lights (1: a well-lit hall).
    light_intensity: NonNegativeRange = [0.5, 1.6]
    #: Correlated colour temperature of each light, kelvin.
    light_kelvin: KelvinRange = [3000.0, 6500.0]
    ambient: UnitRange = [0.05, 0.35]
    shadow_probability: Probability = 0.5
    #: Boxes, cables and tools on the belt near the unit.
    distractors: IntRange = [0, 5]
    #: Chance that one distractor lies over, or hangs above, one of the corners.
    occluder_probability: Probability = 0.25
    #: Chance of part of another unit at the image border (its corners outside).
    neighbour_probability: Probability = 0.3
    #: Things on the floor beyond the belt.
    clutter: IntRange = [3, 10]
    #: The grey of the belt's guide rails (albedo: 0 black, 1 white). The bundled
    #: products' plates are 0.80-0.96, and a rail that looks as bright as a plate hides
    #: the plate's edge against it. For a cell with dark rails, render them so, e.g.
    #: [0.05, 0.2].
    rail_grey: UnitRange = [0.3, 0.8]


class SensorSynth(Strict):
    """The monochrome sensor: exposure, gamma, blur and noise applied to the render."""

    exposure: PositiveRange = [0.55, 1.25]
    gamma: PositiveRange = [0.8, 1.25]
    blur_sigma_px: NonNegativeRange = [0.0, 0.9]
    #: Standard deviation of the read noise, grey levels (of 255).
    noise_std: NonNegativeRange = [0.5, 3.5]
    #: Shot noise: variance per grey level of signal.
    shot_noise: NonNegativeRange = [0.0, 0.08]
    #: Brightness lost at the image corners (cos^4-like fall-off).
    vignetting: UnitRange = [0.0, 0.35]


#: Keys added after datasets were rendered without them, with the value that draws the
#: images of before. At that value they are left out of the fingerprint, so that those
#: datasets stay valid.
LATER_KEYS = {
    ("unit", "rail_corner_probability"): 0.0,
    ("unit", "rail_corners"): [],
    ("scene", "rail_grey"): [0.3, 0.8],
}


class SynthConfig(Strict):
    """configs/synth.yaml: what to render and how."""

    #: Cell and catalogue, relative to this file; left out: the bundled configs/ ones.
    cell: str | None = None
    products: str | None = None
    camera: CameraSynth = CameraSynth()
    unit: UnitSynth = UnitSynth()
    scene: SceneSynth = SceneSynth()
    sensor: SensorSynth = SensorSynth()


class SynthSetup:
    """A loaded synth config with the cell and catalogue it names (paths resolved)."""

    def __init__(
        self, path: Path | str = CONFIG_DIR / "synth.yaml", overrides: Sequence[str] = ()
    ) -> None:
        self.path = Path(path)
        self.config: SynthConfig = load_model(SynthConfig, self.path, overrides)
        base = self.path.resolve().parent
        cell, products = self.config.cell, self.config.products
        self.cell_path = base / cell if cell else CONFIG_DIR / "cell.yaml"
        self.products_path = base / products if products else CONFIG_DIR / "products.yaml"
        self.cell_config: CellConfig = load_cell(self.cell_path)
        self.catalogue: Catalogue = load_catalogue(self.products_path)
        names = self.config.unit.products or self.catalogue.names
        for i, name in enumerate(names):
            if name not in self.catalogue.names:
                raise ConfigError(
                    self.path,
                    f"unit.products[{i}]",
                    f"unknown product {name!r}; {self.products_path.name} has "
                    f"{self.catalogue.names}",
                )
        self.product_names: list[str] = list(names)
        try:
            self.guidance = scaled_camera(
                self.cell_config.cameras.guidance.camera(), self.config.camera.scale
            )
        except ValueError as exc:
            raise ConfigError(self.path, "camera.scale", str(exc)) from None

    def resolved(self) -> dict:
        """Everything that decides the images: the synth config, cell and catalogue.
        A dataset holds the first guidance camera's images: the cell's further guidance
        cameras (extra_guidance) do not decide them and are left out."""
        cell = self.cell_config.model_dump()
        cell.pop("extra_guidance", None)
        synth = self.config.model_dump()
        for (section, key), default in LATER_KEYS.items():
            if synth[section][key] == default:  # the images of before the key
                del synth[section][key]
        return {
            "synth": synth,
            "cell": cell,
            "products": self.catalogue.model_dump(),
        }

    def fingerprint(self) -> str:
        """sha256 of resolved(): two datasets with the same seed and fingerprint are equal."""
        text = json.dumps(self.resolved(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]
