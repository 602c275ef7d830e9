"""Reading the self-describing checkpoints that train/train.py writes."""

from __future__ import annotations

from pathlib import Path

import torch

from models.corner_net import CornerNet, build_model, has_visibility_head, model_shape


class CheckpointError(ValueError):
    """A file that is not a corner-network checkpoint; the message names it."""


def load_checkpoint(path: Path | str) -> tuple[CornerNet, dict]:
    """(network in eval mode with its weights, the resolved training config as a dict)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint file {path}")
    try:
        # weights_only: a checkpoint is data; never run code from a file given to us.
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises pickle's, zip's or its own errors
        raise CheckpointError(f"{path} is not a checkpoint ({type(exc).__name__})") from None
    try:
        config = ckpt["config"]
        shape = model_shape(config["model"])
        # A visibility head is fitted after training (train/visibility.py): its weights
        # say whether the network has one.
        model = build_model(**shape, visibility=has_visibility_head(ckpt["model"]))
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise CheckpointError(f"{path} is not a corner-network checkpoint ({first})") from None
    try:
        model.load_state_dict(ckpt["model"])
    except (KeyError, RuntimeError):
        raise CheckpointError(
            f"{path}: its weights do not fit the {shape['name']!r} network of width "
            f"{shape['width']} with {shape['stacks']} stack(s)"
            + (" and the bottleneck's attention" if shape["context"] else "")
        ) from None
    return model.eval(), config
