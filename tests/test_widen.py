"""A network made twice as wide computes what the narrow one did, and its copies part."""

import pytest
import torch
from torch import nn

from models.corner_net import build_model
from models.widen import WidenError, copy_of, widen


def _narrow(name: str, width: int, stacks: int = 1) -> nn.Module:
    """A network whose normalisations and gates are not at their initial values (ones,
    zeros), so that a wrong copy of them shows."""
    torch.manual_seed(0)
    net = build_model(name, width=width, stacks=stacks)
    for m in net.modules():
        if isinstance(m, nn.GroupNorm):
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.normal_(0.0, 0.5)
    for stack in net.stacks:
        stack.gate.data.normal_(0.0, 0.05)
    return net.eval()


def test_copies_are_laid_out_in_blocks_of_four_twice():
    assert copy_of(16, 8).tolist() == [0, 1, 2, 3, 0, 1, 2, 3, 4, 5, 6, 7, 4, 5, 6, 7]
    assert copy_of(4, 4).tolist() == [0, 1, 2, 3]
    with pytest.raises(WidenError, match="12 channels cannot become 20"):
        copy_of(20, 12)
    with pytest.raises(WidenError, match="6 channels cannot become 12"):
        copy_of(12, 6)


@pytest.mark.parametrize(
    ("name", "width", "stacks"), [("fast", 8, 1), ("fast", 8, 2), ("paper", 8, 1)]
)
def test_the_wide_network_computes_what_the_narrow_one_did(name, width, stacks):
    narrow = _narrow(name, width, stacks)
    wide = build_model(name, width=2 * width, stacks=stacks).eval()
    widen(narrow, wide, seed=3)
    image = torch.rand(2, 1, 64, 96, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        a, b = narrow(image), wide(image)
        logit_a, logit_b = (net.heatmap(net.forward_features(image)) for net in (narrow, wide))
    assert torch.allclose(logit_a, logit_b, atol=1e-5)
    if a["offsets"] is not None:
        assert torch.allclose(a["offsets"], b["offsets"], atol=1e-5)
    # Not by chance: a fresh wide network computes something else.
    fresh = build_model(name, width=2 * width, stacks=stacks).eval()
    with torch.no_grad():
        assert not torch.allclose(a["heatmaps"], fresh(image)["heatmaps"], atol=1e-3)


def test_the_two_copies_of_a_channel_part_when_the_wide_network_trains():
    wide = build_model("fast", width=16).train()
    widen(_narrow("fast", 8), wide)
    conv = wide.stem[0][0]  # 1 -> 8 channels: wide channels 0 and 4 copy narrow 0
    assert torch.equal(conv.weight[0], conv.weight[4])
    opt = torch.optim.Adam(wide.parameters(), lr=1e-3)
    image = torch.rand(2, 1, 64, 96, generator=torch.Generator().manual_seed(2))
    wide(image)["heatmaps"][:, 0, 5, 7].sum().backward()
    opt.step()
    assert not torch.allclose(conv.weight[0], conv.weight[4], atol=1e-6)


def test_groups_that_cannot_keep_their_statistics_are_refused():
    # Narrow groups of 3 channels: blocks of 4 copied would mix two groups in one.
    narrow = nn.Sequential(nn.Conv2d(1, 24, 1), nn.GroupNorm(8, 24))
    wide = nn.Sequential(nn.Conv2d(1, 48, 1), nn.GroupNorm(8, 48))
    with pytest.raises(WidenError, match="1: group 0 of the wide GroupNorm"):
        widen(narrow, wide)
    with pytest.raises(WidenError, match="0: Conv2d in the narrow network, GroupNorm in the wide"):
        widen(nn.Sequential(nn.Conv2d(1, 8, 1)), nn.Sequential(nn.GroupNorm(2, 8)))
    with pytest.raises(WidenError, match="0: 6 channels cannot become 12"):
        widen(nn.Sequential(nn.Conv2d(1, 6, 1)), nn.Sequential(nn.Conv2d(1, 12, 1)))
    with pytest.raises(WidenError, match="differ in more than channels"):
        widen(nn.Sequential(nn.Conv2d(1, 8, 1)), nn.Sequential(nn.Conv2d(1, 16, 3)))


def test_networks_of_other_shapes_are_refused():
    # Two stacks into one: the narrow network's second stack has nowhere to go.
    with pytest.raises(WidenError, match=r"stacks\.0: only in the narrow network"):
        widen(_narrow("fast", 8, stacks=2), build_model("fast", width=16))
    # Attention: its scores would grow by sqrt(2) with every channel copied.
    with pytest.raises(WidenError, match=r"hourglass\.context: the attention block"):
        widen(
            build_model("fast", width=8, context=True), build_model("fast", width=16, context=True)
        )
