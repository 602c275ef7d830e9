"""A corner network made twice as wide that computes what the narrow one computed.

Net2WiderNet (Chen, Goodfellow and Shlens, "Net2Net", 2016): each channel of the wide
network is a copy of one channel of the narrow one, every channel copied twice; a
convolution reading two copies of a channel shares that channel's weight between them,
so it sums to what it was. The shares are drawn at random (not halves), so the two
copies get different gradients and part as the wide network trains.

GroupNorm (models.blocks.group_norm) takes mean and variance over groups of channels:
the wide network's groups must each hold copies of one narrow group, and every channel
of it as often, for those to stay what they were. The copies are laid out for that
(``copy_of``), and ``widen`` checks it at each GroupNorm.

A channel count that is not doubled (the image's one channel in, the four heatmaps and
eight offsets out, a module's floor of 8 channels) is carried over as it is.
"""

from __future__ import annotations

import torch
from torch import nn

from models.corner_net import GatedAttention

BLOCK = 4  # the narrow network's channels are copied in blocks of this many


class WidenError(ValueError):
    """Two networks that ``widen`` cannot map onto each other; the message says where."""


def copy_of(n_wide: int, n_narrow: int) -> torch.Tensor:
    """(n_wide,) int64: the narrow channel that each wide channel copies.

    n_wide == 2 n_narrow: blocks of BLOCK narrow channels, each laid out twice in a row
    (narrow 0-3 -> wide 0-3 and 4-7, narrow 4-7 -> wide 8-15, ...); this keeps
    concatenated halves consistent (the first half of the wide tensor copies the first
    half of the narrow one). n_wide == n_narrow: each channel itself.
    """
    if n_wide == n_narrow:
        return torch.arange(n_wide)
    if n_wide != 2 * n_narrow or n_narrow % BLOCK:
        raise WidenError(
            f"{n_narrow} channels cannot become {n_wide}: only a doubling of a multiple "
            f"of {BLOCK} is mapped"
        )
    j = torch.arange(n_wide)
    return BLOCK * (j // (2 * BLOCK)) + j % BLOCK


def _shares(n_out: int, src: torch.Tensor, shape: tuple, gen: torch.Generator) -> torch.Tensor:
    """Weights (n_out, len(src), *shape) by which a convolution's input channels share
    their narrow channel's weight: the copies of one narrow channel sum to 1 for each
    output and tap, and a channel not copied gets 1."""
    n_in = len(src)
    share = torch.ones(n_out, n_in, *shape)
    for a in torch.unique(src):
        copies = torch.nonzero(src == a).flatten()
        if len(copies) == 2:
            f = 0.25 + 0.5 * torch.rand(n_out, *shape, generator=gen)
            share[:, copies[0]] = f
            share[:, copies[1]] = 1.0 - f
        elif len(copies) != 1:  # copy_of never gives this; a guard for the reader
            raise WidenError(f"channel {int(a)} copied {len(copies)} times")
    return share


def _check_groups(wide: nn.GroupNorm, narrow: nn.GroupNorm, src: torch.Tensor) -> None:
    """WidenError unless each of the wide GroupNorm's groups holds copies of a single
    narrow group, each of its channels equally often (so its mean and variance are that
    group's)."""
    size_w = wide.num_channels // wide.num_groups
    size_n = narrow.num_channels // narrow.num_groups
    for g in range(wide.num_groups):
        members = src[g * size_w : (g + 1) * size_w]
        groups = torch.unique(members // size_n)
        counts = torch.bincount(members % size_n, minlength=size_n)
        if len(groups) != 1 or len(torch.unique(counts)) != 1:
            raise WidenError(
                f"group {g} of the wide GroupNorm ({wide.num_groups} groups of "
                f"{size_w}) does not copy one narrow group ({narrow.num_groups} of {size_n})"
            )


@torch.no_grad()
def widen(narrow: nn.Module, wide: nn.Module, seed: int = 0) -> None:
    """Set ``wide``'s weights (in place) so that it computes what ``narrow`` computes.

    narrow, wide: the same network (same module names) at width w and 2 w. Every
    Conv2d and GroupNorm is mapped (module docstring), and each parameter of a module
    that is neither (a GatedStack's per-channel gate) is copied channel by channel.
    WidenError names the first module that does not map (the attention block never
    does). seed: the shares' draw.
    """
    gen = torch.Generator().manual_seed(seed)
    modules_n, modules_w = dict(narrow.named_modules()), dict(wide.named_modules())
    for only, there in (
        (set(modules_n) - set(modules_w), "narrow"),
        (set(modules_w) - set(modules_n), "wide"),
    ):
        if only:
            raise WidenError(f"{sorted(only)[0]}: only in the {there} network")
    for name, w_mod in modules_w.items():
        n_mod = modules_n[name]
        where = name or "the network"
        if type(n_mod) is not type(w_mod):
            raise WidenError(
                f"{where}: {type(n_mod).__name__} in the narrow network, "
                f"{type(w_mod).__name__} in the wide one"
            )
        try:
            _widen_module(w_mod, n_mod, gen)
        except WidenError as exc:
            raise WidenError(f"{where}: {exc}") from None


def _widen_module(w_mod: nn.Module, n_mod: nn.Module, gen: torch.Generator) -> None:
    """One module's own parameters (``widen``); WidenError says what does not map."""
    if isinstance(w_mod, GatedAttention):
        # Its scores are dot products over a head's channels, scaled by the square root
        # of their number: with every channel copied twice they come out sqrt(2) larger.
        raise WidenError(
            "the attention block (model.context) does not widen (its scores would grow by "
            "sqrt(2)): widen the network without it, then add it"
        )
    if isinstance(w_mod, nn.Conv2d):
        shape = ("kernel_size", "stride", "padding", "dilation", "groups")
        if w_mod.groups != 1 or any(getattr(w_mod, k) != getattr(n_mod, k) for k in shape):
            raise WidenError("the convolutions differ in more than channels (or are grouped)")
        out_src = copy_of(w_mod.out_channels, n_mod.out_channels)
        in_src = copy_of(w_mod.in_channels, n_mod.in_channels)
        weight = n_mod.weight[out_src][:, in_src]
        share = _shares(len(out_src), in_src, tuple(weight.shape[2:]), gen)
        w_mod.weight.copy_(weight * share)
        if w_mod.bias is not None:
            w_mod.bias.copy_(n_mod.bias[out_src])
    elif isinstance(w_mod, nn.GroupNorm):
        src = copy_of(w_mod.num_channels, n_mod.num_channels)
        _check_groups(w_mod, n_mod, src)
        if w_mod.affine:
            w_mod.weight.copy_(n_mod.weight[src])
            w_mod.bias.copy_(n_mod.bias[src])
    else:
        for p_name, p_wide in w_mod.named_parameters(recurse=False):
            p_narrow = getattr(n_mod, p_name)
            if p_wide.ndim != 4 or p_wide.shape[0] != 1:
                raise WidenError(f"{p_name}: only per-channel (1, C, 1, 1) parameters are mapped")
            p_wide.copy_(p_narrow[:, copy_of(p_wide.shape[1], p_narrow.shape[1])])
