"""The corner networks: a grey image in, four corner heatmaps out (TL, TR, BR, BL).

``paper``: the published network (cell.md): a 3x3 convolution, then three times a
feature module and a 2x2 max-pool, each keeping a same-scale branch that is added to
the decoder's upsampled map (hourglass, Newell et al.); a 3x3 convolution + ReLU and a
1x1 convolution + sigmoid give the heatmaps at the input's resolution.

``fast``: our variant from the same blocks. A stride-4 stem (two 3x3 stride-2
convolutions) puts the hourglass at a quarter of the resolution (16 times fewer
positions); three poolings, channels doubling at each, and a dilated bottleneck give
each output a receptive field of 635-667 px (by where its cell falls against the
upsamplings), more than the 486 px working image's height and about its 648 px width:
a corner's name (TL, TR, BR or BL of the product) depends on the unit's marks up to a
whole unit away (the large type is 400 px long there), and a narrower view cannot tell
TL from BR. The heatmaps come at stride 4 with a sub-pixel offset head, as in
CornerNet / CenterNet. (The paper's network sees 60 px; our first variant, two
poolings with channels 16, 24, 32, saw 315 px and stayed unsure which corner was which:
models/reference/experiments/fast-2pool.)

Both take (B, 1, H, W) float images in [0, 1] with H and W multiples of 16 (zero-pad
first, see ``pad_to``) and return a dict: ``heatmaps`` (B, 4, H / s, W / s) in (0, 1),
``offsets`` (B, 8, H / s, W / s) (x, y per corner, in output cells) or None,
``visibility`` (B, 4, H / s, W / s) in (0, 1) or None, and the ``stride`` s.

The visibility head (optional, a 1x1 convolution + sigmoid beside the heatmap head)
says, at each cell, how likely the corner whose peak lies there is seen rather than
hidden under something: a network trained with hidden corners spared finds most of
them, a few pixels off, and the pose must not take them as seen. It is fitted on a
trained network's features (train/visibility.py), not trained with it.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F  # noqa: N812 (the usual name)
from torch import nn

from models.blocks import ConvNormReLU, FeatureModule, group_norm

MULTIPLE = 16


def pad_to(image: torch.Tensor, multiple: int = MULTIPLE) -> torch.Tensor:
    """Zero-pad (B, C, H, W) on the right and bottom to multiples of ``multiple``.
    Pixel coordinates are unchanged (the padding is after the image)."""
    h, w = image.shape[-2:]
    return F.pad(image, (0, (-w) % multiple, 0, (-h) % multiple))


def cell_positions(h: int, w: int, periods: tuple[float, ...], like: torch.Tensor) -> torch.Tensor:
    """Sines and cosines of each cell's column and row: (1, 4 * len(periods), h, w).

    periods: in cells. The code depends on a cell's place counted from the image's top
    left, not on the image's size, so that a step of n cells reads the same everywhere
    and in every image size (a padded or turned view included)."""
    col = torch.arange(w, dtype=like.dtype, device=like.device)
    row = torch.arange(h, dtype=like.dtype, device=like.device)
    waves = []
    for period in periods:
        k = 2 * torch.pi / period
        waves += [
            torch.sin(k * col).expand(h, w),
            torch.cos(k * col).expand(h, w),
            torch.sin(k * row)[:, None].expand(h, w),
            torch.cos(k * row)[:, None].expand(h, w),
        ]
    return torch.stack(waves)[None]


#: How much faster a gate moves than the weights it gates: its steps under Adam (about
#: the learning rate each) are this many times larger, so that a gate that starts shut
#: can open within a short fine-tune (an untuned choice: in ft12, 2,500 steps at lr
#: 1.25e-4 took GATE_GAIN x gate to 0.001-0.045 per channel).
GATE_GAIN = 30.0


def gated_residual(x: torch.Tensor, gate: torch.Tensor, branch: torch.Tensor) -> torch.Tensor:
    """x + GATE_GAIN * gate * branch: a block that adds nothing while its gate is 0.

    x, branch: (B, C, H, W); gate: (1, C, 1, 1), one per channel, starting at 0, so
    that a network given the block computes exactly what it computed before."""
    return x + GATE_GAIN * gate * branch


class GatedAttention(nn.Module):
    """Self-attention over every cell of a map: x + GATE_GAIN * gate * attention(x).

    Each cell reads every other directly (scaled dot-product attention, ``heads``
    heads), its queries and keys told the cells' places (``cell_positions``, learnt
    into the channels by a 1x1 convolution). The network's convolutions reach as far,
    but a few cells at a time; this lets a corner whose own edge is lost (a plate over
    a rail of its own grey) be placed from the plate's far side. Tried for that (ft19,
    models/reference/experiments/ft19), it did not help. The gate (one per channel)
    starts at 0, so a network given this block computes exactly what it computed
    before (as ``GatedStack``)."""

    PERIODS = (4.0, 8.0, 16.0, 32.0)

    def __init__(self, channels: int, heads: int = 4) -> None:
        super().__init__()
        if channels % heads:
            raise ValueError(f"channels ({channels}) must split into {heads} heads")
        self.heads = heads
        self.norm = group_norm(channels)
        self.position = nn.Conv2d(4 * len(self.PERIODS), channels, 1)
        self.qkv = nn.Conv2d(channels, 3 * channels, 1)
        self.out = nn.Conv2d(channels, channels, 1)
        self.gate = nn.Parameter(torch.zeros(1, channels, 1, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        where = self.position(cell_positions(h, w, self.PERIODS, x))
        q, k, v = (
            self.qkv(self.norm(x) + where)
            .reshape(b, 3, self.heads, c // self.heads, h * w)
            .unbind(1)
        )
        weights = torch.softmax(q.transpose(-1, -2) @ k / (c // self.heads) ** 0.5, dim=-1)
        read = (v @ weights.transpose(-1, -2)).reshape(b, c, h, w)
        return gated_residual(x, self.gate, self.out(read))


class Hourglass(nn.Module):
    """Encoder-decoder with same-scale skips: len(channels) - 1 poolings.

    channels: per level, finest first. dilations: of the bottleneck's feature modules.
    context: a GatedAttention block after them (the bottleneck's cells read each other).
    """

    def __init__(
        self, channels: list[int], dilations: tuple[int, ...] = (1,), context: bool = False
    ) -> None:
        super().__init__()
        self.down = nn.ModuleList(
            FeatureModule(channels[i], channels[i + 1]) for i in range(len(channels) - 1)
        )
        self.skip = nn.ModuleList(FeatureModule(c, c) for c in channels[:-1])
        self.bottleneck = nn.Sequential(
            *(FeatureModule(channels[-1], channels[-1], dilation=d) for d in dilations)
        )
        self.context = GatedAttention(channels[-1]) if context else None
        self.up = nn.ModuleList(
            FeatureModule(channels[i + 1], channels[i]) for i in range(len(channels) - 1)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = []
        for down, skip in zip(self.down, self.skip, strict=True):
            skips.append(skip(x))
            x = F.max_pool2d(down(x), 2)
        x = self.bottleneck(x)
        if self.context is not None:
            x = self.context(x)
        for up, s in zip(reversed(self.up), reversed(skips), strict=True):
            x = F.interpolate(up(x), size=s.shape[-2:], mode="nearest") + s
        return x


class GatedStack(nn.Module):
    """A further hourglass on the features: x + GATE_GAIN * gate * hourglass(x).

    Stacked hourglasses (Newell et al.) let each one correct the one before with the
    whole image in view again. The gate (one per channel) starts at 0, so a network
    given a stack more computes exactly what it computed before: a fine-tune can start
    from a network with fewer stacks (``gated_residual``).
    """

    def __init__(self, channels: list[int], dilations: tuple[int, ...] = (1,)) -> None:
        super().__init__()
        self.hourglass = Hourglass(channels, dilations)
        self.gate = nn.Parameter(torch.zeros(1, channels[0], 1, 1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return gated_residual(x, self.gate, self.hourglass(x))


class CornerNet(nn.Module):
    """Stem -> hourglass (-> further gated hourglasses) -> heads (module docstring)."""

    def __init__(
        self,
        stem: nn.Module,
        stride: int,
        channels: list[int],
        dilations: tuple[int, ...] = (1,),
        head_channels: int = 32,
        offsets: bool = False,
        n_corners: int = 4,
        visibility: bool = False,
        stacks: int = 1,
        context: bool = False,
    ) -> None:
        super().__init__()
        if stacks < 1:
            raise ValueError(f"stacks must be at least 1, got {stacks}")
        self.stride = stride
        self.stem = stem
        self.hourglass = Hourglass(channels, dilations, context=context)
        self.stacks = nn.ModuleList(GatedStack(channels, dilations) for _ in range(stacks - 1))
        self.head = ConvNormReLU(channels[0], head_channels, k=3)
        self.heatmap = nn.Conv2d(head_channels, n_corners, 1)
        self.offset = nn.Conv2d(head_channels, 2 * n_corners, 1) if offsets else None
        self.visibility = nn.Conv2d(head_channels, n_corners, 1) if visibility else None
        # Start with every pixel at a background probability of about 0.01 (CornerNet),
        # so the focal loss does not begin by fighting 600k confident mistakes.
        nn.init.constant_(self.heatmap.bias, -4.6)

    def forward_features(self, image: torch.Tensor) -> torch.Tensor:
        """(B, 1, H, W) -> the head's features (B, head_channels, H / s, W / s)."""
        x = self.hourglass(self.stem(image))
        for stack in self.stacks:
            x = stack(x)
        return self.head(x)

    def forward_head(self, features: torch.Tensor) -> dict:
        heatmaps = torch.sigmoid(self.heatmap(features))
        offsets = self.offset(features) if self.offset is not None else None
        seen = torch.sigmoid(self.visibility(features)) if self.visibility is not None else None
        return {
            "heatmaps": heatmaps,
            "offsets": offsets,
            "visibility": seen,
            "stride": self.stride,
        }

    def forward(self, image: torch.Tensor) -> dict:
        if image.ndim != 4 or image.shape[1] != 1:
            raise ValueError(f"image must be (B, 1, H, W) grey, got {tuple(image.shape)}")
        h, w = image.shape[-2:]
        if h % MULTIPLE or w % MULTIPLE:
            raise ValueError(f"image size {w}x{h} is not a multiple of {MULTIPLE}: pad_to() it")
        return self.forward_head(self.forward_features(image))


def paper_net(
    width: int = 16, visibility: bool = False, stacks: int = 1, context: bool = False
) -> CornerNet:
    """The published network at input resolution (three poolings).

    One liberty: the head's 3x3 convolution is followed by GroupNorm before its ReLU,
    as every convolution here. The paper names no normalisation; keeping the same one
    in both networks makes their comparison one of shape, not of normalisation."""
    c = width
    return CornerNet(
        stem=ConvNormReLU(1, c, k=3),
        stride=1,
        channels=[c, 2 * c, 2 * c, 4 * c],
        head_channels=c,
        visibility=visibility,
        stacks=stacks,
        context=context,
    )


def fast_net(
    width: int = 16, visibility: bool = False, stacks: int = 1, context: bool = False
) -> CornerNet:
    """Our stride-4 variant with offsets (three poolings, channels c, 2c, 4c, 8c,
    dilated bottleneck).

    The stem's two stride-2 convolutions (padding 1) centre cell j's features on pixel
    4 j, while its label's centre is pixel 4 j + 1.5 (models.grid); the offset head
    learns that constant shift with the rest."""
    c = width
    stem = nn.Sequential(
        ConvNormReLU(1, c // 2, k=3, stride=2), ConvNormReLU(c // 2, c, k=3, stride=2)
    )
    return CornerNet(
        stem=stem,
        stride=4,
        channels=[c, 2 * c, 4 * c, 8 * c],
        dilations=(1, 2, 4),
        head_channels=c,
        offsets=True,
        visibility=visibility,
        stacks=stacks,
        context=context,
    )


def without_visibility_head(state: dict) -> dict:
    """A CornerNet state dict without the visibility head's weights (the head reads the
    features of the network it was fitted on: a new fit, or training, needs it anew)."""
    return {k: v for k, v in state.items() if not k.startswith("visibility.")}


def has_visibility_head(state: dict) -> bool:
    """Whether a CornerNet state dict holds a visibility head."""
    return len(without_visibility_head(state)) < len(state)


MODELS = {"paper": paper_net, "fast": fast_net}


def build_model(name: str, **kwargs) -> CornerNet:
    """A corner network by name: one of MODELS."""
    if name not in MODELS:
        raise ValueError(f"unknown model {name!r}; known: {sorted(MODELS)}")
    return MODELS[name](**kwargs)


def model_shape(model_config: dict) -> dict:
    """build_model's arguments from a run's ``model`` config section (a checkpoint's):
    name, width, stacks and context, the last two at their defaults for checkpoints
    written before them. KeyError without a name or width."""
    return {
        "name": model_config["name"],
        "width": model_config["width"],
        "stacks": model_config.get("stacks", 1),
        "context": model_config.get("context", False),
    }


def shape_of(model: CornerNet) -> dict:
    """What build_model needs besides the name and width to build ``model`` again."""
    return {"stacks": 1 + len(model.stacks), "context": model.hourglass.context is not None}
