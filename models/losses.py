"""Training targets and losses of the corner networks (CornerNet, Law and Deng 2018).

Coordinates: image pixels and output cells as in models.grid.
"""

from __future__ import annotations

from typing import Literal, get_args

import torch
from torch import nn

from models.grid import to_cells


def positive_mask(
    keypoints: torch.Tensor, size_cells: tuple[int, int], stride: int
) -> torch.Tensor:
    """(B, 4) bool: the visible corners whose nearest output cell lies in the map.

    keypoints: (B, 4, 3) u_px, v_px, visibility (COCO: 2 visible, 1 occluded, 0 out).
    """
    if keypoints.ndim != 3 or keypoints.shape[1:] != (4, 3):
        raise ValueError(f"keypoints must be (B, 4, 3), got {tuple(keypoints.shape)}")
    h, w = size_cells
    cell = torch.floor(to_cells(keypoints[..., :2], stride) + 0.5)
    mask = (keypoints[..., 2] == 2) & (cell[..., 0] >= 0) & (cell[..., 0] < w)
    return mask & (cell[..., 1] >= 0) & (cell[..., 1] < h)


#: Which cells are a corner's positives (target exactly 1): "nearest", the cell it lies
#: in (CornerNet's); "around", the 2 x 2 cells whose centres surround it. With one
#: positive, a corner near a cell's border leaves the network unsure which cell is
#: meant, and it splits its score between them; of the four cells around it, at least
#: one is certain wherever the corner lies.
Positives = Literal["nearest", "around"]
POSITIVES = get_args(Positives)


def positive_cells(
    keypoints: torch.Tensor, size_cells: tuple[int, int], stride: int, positives: str = "nearest"
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The positives of each corner: cells (B, 4, P, 2) long (row, col), offsets (B, 4,
    P, 2) (x, y) in cells from each cell's centre to the corner, valid (B, 4, P) (a
    visible corner whose nearest cell lies in the map, the cell inside it). P is 1 for
    "nearest", 4 for "around" (POSITIVES)."""
    if positives not in POSITIVES:
        raise ValueError(f"positives must be one of {POSITIVES}, got {positives!r}")
    h, w = size_cells
    mask = positive_mask(keypoints, size_cells, stride)
    xy = to_cells(keypoints[..., :2], stride)
    if positives == "nearest":
        cell = torch.floor(xy + 0.5)[..., None, :]
    else:
        steps = torch.tensor([[0, 0], [1, 0], [0, 1], [1, 1]], dtype=xy.dtype, device=xy.device)
        cell = torch.floor(xy)[..., None, :] + steps
    col, row = cell[..., 0], cell[..., 1]
    valid = mask[..., None] & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    cells = torch.stack([row.clamp(0, h - 1), col.clamp(0, w - 1)], dim=-1).long()
    return cells, xy[..., None, :] - cell, valid


def corner_targets(
    keypoints: torch.Tensor,
    size_cells: tuple[int, int],
    stride: int,
    sigma_cells: float,
    positives: str = "nearest",
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Heatmap and offset targets for a batch.

    keypoints: (B, 4, 3) u_px, v_px, visibility (COCO: 2 visible, 1 occluded, 0 out).
    Only visible corners get a target: a 2-D Gaussian of sigma_cells centred on the exact
    corner, its positive cells (positive_cells) set to exactly 1 (the focal loss's
    positives). Returns heatmaps (B, 4, h, w) and positive_cells' offsets, cells, valid.
    """
    cells, offsets, valid = positive_cells(keypoints, size_cells, stride, positives)
    mask = valid.any(dim=-1)  # every corner that counts has its nearest cell valid
    heat = _gaussians(to_cells(keypoints[..., :2], stride), mask, size_cells, sigma_cells)
    b, k, j = torch.nonzero(valid, as_tuple=True)
    heat[b, k, cells[b, k, j, 0], cells[b, k, j, 1]] = 1.0
    return heat, offsets, cells, valid


def hidden_gaussians(
    keypoints: torch.Tensor, size_cells: tuple[int, int], stride: int, sigma_cells: float
) -> torch.Tensor:
    """(B, 4, h, w): a 2-D Gaussian of sigma_cells on each hidden corner (visibility 1)
    whose nearest cell lies in the map, 0 elsewhere; the map that focal_loss's ``spared``
    takes to leave the hidden corners' neighbourhoods out of its negatives.

    keypoints: (B, 4, 3) u_px, v_px, visibility (COCO: 2 visible, 1 occluded, 0 out).
    """
    hidden = keypoints.clone()  # the hidden corners as if visible, for positive_mask
    hidden[..., 2] = torch.where(keypoints[..., 2] == 1, 2.0, 0.0)
    mask = positive_mask(hidden, size_cells, stride)
    return _gaussians(to_cells(keypoints[..., :2], stride), mask, size_cells, sigma_cells)


def _gaussians(
    xy_cells: torch.Tensor, mask: torch.Tensor, size_cells: tuple[int, int], sigma_cells: float
) -> torch.Tensor:
    """(B, 4, h, w): a 2-D Gaussian of sigma_cells centred on each corner's xy_cells
    (B, 4, 2) (x, y in cells) where mask (B, 4) is true, 0 elsewhere."""
    h, w = size_cells
    ys = torch.arange(h, dtype=xy_cells.dtype, device=xy_cells.device).view(1, 1, h, 1)
    xs = torch.arange(w, dtype=xy_cells.dtype, device=xy_cells.device).view(1, 1, 1, w)
    d2 = (xs - xy_cells[..., 0, None, None]) ** 2 + (ys - xy_cells[..., 1, None, None]) ** 2
    return torch.exp(-d2 / (2 * sigma_cells**2)) * mask[..., None, None]


def focal_loss(
    pred: torch.Tensor,
    target: torch.Tensor,
    alpha: float = 2.0,
    beta: float = 4.0,
    n_pos: torch.Tensor | float | None = None,
    eps: float = 1e-6,
    positive_weight: float = 1.0,
    spared: torch.Tensor | None = None,
) -> torch.Tensor:
    """CornerNet's focal loss, normalised by the number of positives (cell.md; the
    paper's printed positive term has a typo: it is (1 - p)^alpha log p).

    pred, target: (B, C, h, w); a positive is where target == 1.
    n_pos: the count to normalise by (default: the positive cells here). CornerLoss
    passes the number of corners (CornerNet's N, the objects), which is the same with
    one positive cell per corner; pass the count over all processes when training
    data-parallel, so the loss is that of the whole batch. positive_weight scales the
    positive term (1: CornerNet's loss). spared: (B, C, h, w) in [0, 1] or None; the
    negatives are weighed by (1 - spared)^beta as well, as CornerNet spares the cells
    near a corner (hidden_gaussians: near a hidden one).
    """
    p = pred.clamp(eps, 1 - eps)
    pos = target == 1
    pos_term = torch.log(p) * (1 - p) ** alpha * pos
    neg_weight = (1 - target) ** beta
    if spared is not None:
        neg_weight = neg_weight * (1 - spared) ** beta
    neg_term = torch.log(1 - p) * p**alpha * neg_weight * (~pos)
    if n_pos is None:
        n_pos = pos.sum()
    return -(positive_weight * pos_term.sum() + neg_term.sum()) / torch.clamp(
        torch.as_tensor(n_pos), min=1
    )


def offset_loss(
    offsets: torch.Tensor,
    cells: torch.Tensor,
    target: torch.Tensor,
    valid: torch.Tensor,
    n_pos: torch.Tensor | float | None = None,
) -> torch.Tensor:
    """L1 loss of the predicted sub-cell offsets at each corner's positive cells.

    offsets: (B, 8, h, w) predicted (x, y) per corner; cells (B, 4, P, 2) (row, col),
    target (B, 4, P, 2) (x, y) in cells, valid (B, 4, P): positive_cells'. Per corner,
    the mean over its valid cells; summed over corners and divided by n_pos (default:
    the corners with a valid cell).
    """
    has = valid.any(dim=-1)
    if n_pos is None:
        n_pos = has.sum()
    b, k, j = torch.nonzero(valid, as_tuple=True)
    if b.numel() == 0:
        return offsets.sum() * 0.0
    row, col = cells[b, k, j, 0], cells[b, k, j, 1]
    pred = torch.stack([offsets[b, 2 * k, row, col], offsets[b, 2 * k + 1, row, col]], dim=-1)
    per_cell = (pred - target[b, k, j]).abs().sum(dim=-1)
    weight = 1.0 / valid.sum(dim=-1)[b, k]  # each corner's cells share its weight
    return (per_cell * weight).sum() / torch.clamp(torch.as_tensor(n_pos), min=1)


#: What the focal loss makes of a hidden corner (visibility 1): "negative", background
#: like any cell away from a visible corner; "spared", its neighbourhood weighed as
#: lightly as a visible corner's (hidden_gaussians), with no positive: the network is
#: neither asked nor forbidden to find it. A corner a few pixels from an occluder looks
#: the same whether it lies just outside or just under it.
Hidden = Literal["negative", "spared"]
HIDDEN = get_args(Hidden)


class CornerLoss(nn.Module):
    """Focal loss on the heatmaps plus offset_weight x L1 on the offsets (if predicted),
    both normalised by the number of corners; ``positives`` as in positive_cells,
    ``hidden`` as in HIDDEN; spared_sigma_cells: the spared neighbourhoods' Gaussian
    radius (None: sigma_cells)."""

    def __init__(
        self,
        sigma_cells: float,
        offset_weight: float = 1.0,
        alpha: float = 2.0,
        beta: float = 4.0,
        positives: str = "nearest",
        positive_weight: float = 1.0,
        hidden: str = "negative",
        spared_sigma_cells: float | None = None,
    ) -> None:
        super().__init__()
        if positives not in POSITIVES:
            raise ValueError(f"positives must be one of {POSITIVES}, got {positives!r}")
        if hidden not in HIDDEN:
            raise ValueError(f"hidden must be one of {HIDDEN}, got {hidden!r}")
        self.hidden = hidden
        self.spared_sigma_cells = spared_sigma_cells or sigma_cells
        self.sigma_cells, self.offset_weight = sigma_cells, offset_weight
        self.positives = positives
        self.alpha, self.beta = alpha, beta
        self.positive_weight = positive_weight

    def forward(
        self, out: dict, keypoints: torch.Tensor, n_pos: torch.Tensor | float | None = None
    ) -> dict:
        heat = out["heatmaps"]
        target, off_target, cells, valid = corner_targets(
            keypoints, tuple(heat.shape[-2:]), out["stride"], self.sigma_cells, self.positives
        )
        if n_pos is None:
            n_pos = valid.any(dim=-1).sum()  # the corners, however many cells each has
        spared = None
        if self.hidden == "spared":
            spared = hidden_gaussians(
                keypoints, tuple(heat.shape[-2:]), out["stride"], self.spared_sigma_cells
            )
        losses = {
            "focal": focal_loss(
                heat,
                target,
                self.alpha,
                self.beta,
                n_pos,
                positive_weight=self.positive_weight,
                spared=spared,
            )
        }
        total = losses["focal"]
        if out.get("offsets") is not None:
            losses["offset"] = offset_loss(out["offsets"], cells, off_target, valid, n_pos)
            total = total + self.offset_weight * losses["offset"]
        losses["total"] = total
        return losses
