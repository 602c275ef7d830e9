"""Building blocks of the corner networks (paper section 3.2, cell.md)."""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn


def group_norm(channels: int) -> nn.GroupNorm:
    """GroupNorm with groups of 4 channels (at most 8 groups).

    Not BatchNorm: its statistics depend on the batch, so training data-parallel (each
    process sees part of the batch) would not give the results of one process, and
    SyncBatchNorm has no CPU implementation.
    """
    groups = max(1, min(8, channels // 4))
    while channels % groups:
        groups -= 1
    return nn.GroupNorm(groups, channels)


class ConvNormReLU(nn.Sequential):
    """k x k convolution, normalisation (group_norm by default), ReLU."""

    def __init__(
        self,
        c_in: int,
        c_out: int,
        k: int = 3,
        stride: int = 1,
        dilation: int = 1,
        norm_layer: Callable[[int], nn.Module] = group_norm,
    ) -> None:
        pad = dilation * (k // 2)
        super().__init__(
            nn.Conv2d(c_in, c_out, k, stride, pad, dilation=dilation, bias=False),
            norm_layer(c_out),
            nn.ReLU(inplace=True),
        )


class FeatureModule(nn.Module):
    """The paper's feature module: a 1x1 convolution reduces the channels, a 1x1 and a
    3x3 branch run on the result, their outputs are concatenated and added to the
    module's input (residual). When c_out differs from c_in, a 1x1 projection adapts
    the residual (the paper's modules "also adapt channel counts").

    dilation: of the 3x3 branch (1 in the paper; more widens the view at no cost).
    """

    def __init__(self, c_in: int, c_out: int, dilation: int = 1) -> None:
        super().__init__()
        if c_out % 2:
            raise ValueError(f"c_out must be even (two branches of c_out / 2), got {c_out}")
        mid = max(c_out // 2, 8)
        self.reduce = ConvNormReLU(c_in, mid, k=1)
        self.branch1 = ConvNormReLU(mid, c_out // 2, k=1)
        self.branch3 = ConvNormReLU(mid, c_out // 2, k=3, dilation=dilation)
        self.project = (
            nn.Identity()
            if c_in == c_out
            else nn.Sequential(nn.Conv2d(c_in, c_out, 1, bias=False), group_norm(c_out))
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.reduce(x)
        return self.project(x) + torch.cat([self.branch1(y), self.branch3(y)], dim=1)
