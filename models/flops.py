"""Counting a network's floating-point operations (for achieved GFLOP/s in benchmarks)."""

from __future__ import annotations

import torch
from torch import nn


def conv_flops(module: nn.Conv2d, out: torch.Tensor) -> int:
    """2 multiply-adds per weight per output position (+ the bias), for one forward."""
    k = module.kernel_size[0] * module.kernel_size[1] * (module.in_channels // module.groups)
    per_output = 2 * k + (1 if module.bias is not None else 0)
    return int(per_output * out.numel())


def count_flops(model: nn.Module, x: torch.Tensor) -> int:
    """Operations of the convolutions in one forward pass of ``model`` on ``x``
    (normalisation, activations, pooling and resampling are not counted: they are a
    few per element, against tens to hundreds per element for a convolution)."""
    total = 0

    def hook(module: nn.Module, _inputs, out: torch.Tensor) -> None:
        nonlocal total
        total += conv_flops(module, out)

    handles = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, nn.Conv2d)]
    try:
        with torch.no_grad():
            model(x)
    finally:
        for h in handles:
            h.remove()
    return total
