"""Quarter-turn ensembling: the corner network run on the image turned by 0, 90, 180 and
270 degrees, each view's outputs turned back and merged, for fewer corners missed and
a finer position, at one network run per view.

A unit's corners keep their names whichever way it lies (the network is trained with
any rotation, configs/train.yaml), so a view turned by a quarter turn is one more look
at the same four corners. The padded image (models.corner_net.pad_to) has both sides a
multiple of 16, so each turned view's output grid is the image's grid turned, cell for
cell: turning the outputs back is exact. Merged per cell:

- ``heatmaps``: the largest of the views' values. A corner counts as found when one view
  finds it above the threshold: with the reference network, four views miss 0.11 % of
  the visible corners of a held-out set (500 images, seed 43) against 0.38 % with one,
  and find a corner in 1 of 300 images without a unit (seed 44) against none (the
  README, issue 4, and docs/corner_network_history.md, "Four views").
- ``offsets``: the mean of the views' vectors, each turned back into the image's frame.
- ``visibility``: the mean of the views'.

Pixels follow inference.decode (the centre of the top-left pixel is (0, 0)).
"""

from __future__ import annotations

import numpy as np
import torch

#: The quarter turns (np.rot90's sense) of each ensemble size that may be asked for.
TURNS = {1: (0,), 2: (0, 2), 4: (0, 1, 2, 3)}


def turn_back_offsets(offsets: torch.Tensor, k: int) -> torch.Tensor:
    """offsets (B, 2C, h, w), (x, y) per corner in cells, read in a view turned by k
    quarter turns and already turned back cell by cell (torch.rot90(., -k)) -> the same
    vectors in the image's frame.

    A view turned once has out[i, j] = image[j, w - 1 - i]: a point (x', y') of the view
    is (w - 1 - y', x') of the image, so a vector (dx', dy') is (-dy', dx')."""
    b, c2, h, w = offsets.shape
    xy = offsets.reshape(b, c2 // 2, 2, h, w)
    dx, dy = xy[:, :, 0], xy[:, :, 1]
    for _ in range(k % 4):
        dx, dy = -dy, dx
    return torch.stack([dx, dy], dim=2).reshape(b, c2, h, w)


class RotationEnsemble:
    """A corner network (a PyTorch CornerNet or inference.network.OnnxNetwork) run on
    ``views`` quarter-turned views of each image (1, 2: 0 and 180 degrees, or 4), called
    like it: images (B, 1, H, W), H and W multiples of 16 -> {"heatmaps", "offsets",
    "visibility", "stride"}, merged as the module docstring says (torch tensors).

    ``turns`` names the quarter turns to run instead (each 0-3, for instance ``(1,)``: the
    view turned once alone, as benchmarks/view_failures.py studies each view)."""

    def __init__(self, network, views: int = 4, turns: tuple[int, ...] | None = None) -> None:
        if turns is None:
            if views not in TURNS:
                raise ValueError(f"views must be one of {sorted(TURNS)}, got {views}")
            turns = TURNS[views]
        elif not turns or any(k not in (0, 1, 2, 3) for k in turns):
            raise ValueError(f"turns must be quarter turns 0-3, at least one, got {turns}")
        self.network = network
        self.turns = tuple(turns)
        # Decoding a network without offsets needs its targets' width (train.evaluate).
        self.sigma_cells = getattr(network, "sigma_cells", None)

    def eval(self) -> RotationEnsemble:
        self.network.eval()
        return self

    @torch.no_grad()
    def __call__(self, images) -> dict:
        x = torch.as_tensor(np.asarray(images, np.float32))
        heat, offsets, visibility = [], [], []
        for k in self.turns:
            out = self.network(torch.rot90(x, k, dims=(2, 3)).contiguous())
            heat.append(torch.rot90(torch.as_tensor(out["heatmaps"]), -k, dims=(2, 3)))
            if out.get("offsets") is not None:
                back = torch.rot90(torch.as_tensor(out["offsets"]), -k, dims=(2, 3))
                offsets.append(turn_back_offsets(back, k))
            if out.get("visibility") is not None:
                visibility.append(torch.rot90(torch.as_tensor(out["visibility"]), -k, dims=(2, 3)))
        return {
            "heatmaps": torch.stack(heat).amax(dim=0),
            "offsets": torch.stack(offsets).mean(dim=0) if offsets else None,
            "visibility": torch.stack(visibility).mean(dim=0) if visibility else None,
            "stride": out["stride"],
        }
