"""Reading the self-describing checkpoints that train/train.py writes."""

from __future__ import annotations

from pathlib import Path

import torch

from models.corner_net import CornerNet, build_model


class CheckpointError(ValueError):
    """A file that is not a corner-network checkpoint; the message names it."""


def load_checkpoint(path: Path | str) -> tuple[CornerNet, dict]:
    """(network in eval mode with its weights, the resolved training config as a dict)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint file {path}")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # torch raises pickle's, zip's or its own errors
        raise CheckpointError(f"{path} is not a checkpoint ({type(exc).__name__})") from None
    try:
        config = ckpt["config"]
        model = build_model(config["model"]["name"], width=config["model"]["width"])
        model.load_state_dict(ckpt["model"])
    except (KeyError, TypeError, RuntimeError, ValueError) as exc:
        raise CheckpointError(f"{path} is not a corner-network checkpoint ({exc})") from None
    return model.eval(), config
