"""The typed training config (``configs/train.yaml``) and command-line overrides.

Overrides are ``section.key=value`` with the value read as YAML:
``python train/train.py --config configs/train.yaml optim.epochs=3 run.out=runs/try``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Literal

from annotated_types import Len
from pydantic import Field, model_validator

from mixline.config import CONFIG_DIR, Strict, load_model
from models.losses import Hidden, Positives

Positive = Annotated[float, Field(gt=0)]


class SynthSource(Strict):
    """Render this dataset first with `mixline synth` (resumes; nothing to do if done)."""

    n: Annotated[int, Field(ge=1)]
    seed: Annotated[int, Field(ge=0)]
    config: str = str(CONFIG_DIR / "synth.yaml")
    #: ``section.key=value`` changes to that config, as mixline synth's trailing
    #: arguments: ``[unit.rail_corner_probability=1.0]``.
    overrides: list[str] = []
    workers: Annotated[int, Field(ge=1)] = 2


class DataSource(Strict):
    """A COCO keypoints folder; weight: its share of each epoch's samples.

    pixel_origin: where the labelling tool puts (0, 0): "centre" of the top-left pixel
    (OpenCV, mixline synth) or its top-left "corner" (CVAT, Label Studio; see train.data).
    """

    path: str
    weight: Positive = 1.0
    synth: SynthSource | None = None
    pixel_origin: Literal["centre", "corner"] = "centre"


class DataConfig(Strict):
    train: Annotated[list[DataSource], Len(1)]
    val: DataSource
    #: Training samples per epoch (default: the training sets' total size).
    epoch_samples: Annotated[int, Field(ge=1)] | None = None
    #: Validation images used per epoch (default: all).
    val_samples: Annotated[int, Field(ge=1)] | None = None


class ModelConfig(Strict):
    name: Literal["paper", "fast"] = "fast"
    #: Channels of the first level; a multiple of 4 (the levels and branches split it).
    width: Annotated[int, Field(ge=8, le=128, multiple_of=4)] = 16
    #: Hourglasses one after another (models.corner_net.GatedStack); a fine-tune may
    #: start from a network with fewer (``--init``): the added ones start as identity.
    stacks: Annotated[int, Field(ge=1, le=4)] = 1
    #: A self-attention block at the bottleneck (models.corner_net.GatedAttention); a
    #: fine-tune may start from a network without it (``--init``): it starts as identity.
    context: bool = False


class TargetConfig(Strict):
    #: Gaussian radius of the heatmap targets, in output cells.
    sigma_cells: Positive = 1.0
    offset_weight: Annotated[float, Field(ge=0)] = 1.0
    #: The positives (target 1) of a corner: "nearest", the cell it lies in (CornerNet's,
    #: the paper's), or "around", the 2 x 2 cells around it (models.losses.POSITIVES).
    positives: Positives = "nearest"
    #: Weight of the focal loss's positive term against its negative one (CornerNet: 1).
    #: Above 1 it lifts the peaks (fewer corners under the 0.8 threshold) at the cost of
    #: more peaks where a corner is hidden.
    positive_weight: Positive = 1.0
    #: A hidden corner (visibility 1): "negative", background (CornerNet's), or "spared",
    #: its neighbourhood left out of the negatives (models.losses.HIDDEN).
    hidden: Hidden = "negative"
    #: The spared neighbourhood's Gaussian radius, in output cells (None: sigma_cells).
    #: Narrower than the targets, a peak where the plate's edge meets what hides the
    #: corner, a few pixels from it, is still a negative.
    spared_sigma_cells: Positive | None = None


class OptimConfig(Strict):
    lr: Positive = 1e-3
    batch: Annotated[int, Field(ge=1)] = 8
    epochs: Annotated[int, Field(ge=1)] = 300
    #: Epochs without a lower validation loss that are tolerated; the next one without
    #: halves the learning rate (PyTorch's ReduceLROnPlateau: 15 halves on the 16th).
    plateau_patience: Annotated[int, Field(ge=1)] = 15
    plateau_factor: Annotated[float, Field(gt=0, lt=1)] = 0.5
    #: plateau: the paper's halving above. cosine: the learning rate falls from ``lr``
    #: to ``lr_final`` along half a cosine over all ``epochs``, a step per batch (the
    #: plateau keys are then unused, and a resumed run cannot change ``epochs``).
    schedule: Literal["plateau", "cosine"] = "plateau"
    lr_final: Annotated[float, Field(ge=0)] = 0.0
    grad_clip: Positive = 10.0

    @model_validator(mode="after")
    def _cosine_falls(self) -> OptimConfig:
        if self.schedule == "cosine" and self.lr_final >= self.lr:
            raise ValueError(
                f"lr_final {self.lr_final:g} must be below lr {self.lr:g} for the cosine schedule"
            )
        return self


class AugmentConfig(Strict):
    rotation_deg: Annotated[float, Field(ge=0, le=180)] = 180.0
    scale: Annotated[list[Positive], Len(2, 2)] = [0.9, 1.1]
    shift_frac: Annotated[float, Field(ge=0, le=0.5)] = 0.05
    brightness: Annotated[float, Field(ge=0, le=1)] = 0.1
    contrast: Annotated[list[Positive], Len(2, 2)] = [0.75, 1.25]
    noise_std: Annotated[float, Field(ge=0, le=1)] = 0.02
    blur_sigma_px: Annotated[list[Annotated[float, Field(ge=0)]], Len(2, 2)] = [0.0, 1.0]
    #: Mirrors the product (a unit that does not exist); corner names are swapped.
    flip: bool = False


class RunConfig(Strict):
    out: str = "runs/fast"
    seed: Annotated[int, Field(ge=0)] = 0
    threads: Annotated[int, Field(ge=1)] = 2


class TrainConfig(Strict):
    model: ModelConfig = ModelConfig()
    data: DataConfig
    target: TargetConfig = TargetConfig()
    optim: OptimConfig = OptimConfig()
    augment: AugmentConfig = AugmentConfig()
    run: RunConfig = RunConfig()

    @model_validator(mode="after")
    def _positives_need_offsets(self) -> TrainConfig:
        # Without offsets the sub-pixel shift is read off the Gaussian around one peak:
        # a plateau of four positives would bias it.
        if self.target.positives == "around" and self.model.name == "paper":
            raise ValueError(
                "target.positives 'around' needs a network with offsets (model.name fast); "
                "the paper's network decodes from the Gaussian around one positive"
            )
        return self


def load_train_config(path: Path | str, overrides: Sequence[str] = ()) -> TrainConfig:
    """The config at ``path`` with ``section.key=value`` overrides applied; ConfigError
    naming the key on any fault (an override's key is checked like the file's)."""
    return load_model(TrainConfig, path, overrides)
