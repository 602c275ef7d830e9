"""The corner networks: every variant builds, runs, and gives the documented outputs."""

import pytest
import torch
import torch.nn.functional as F  # noqa: N812 (the usual name)
from torch import nn

from models.blocks import FeatureModule
from models.corner_net import GATE_GAIN, MODELS, build_model, cell_positions, pad_to


@pytest.mark.parametrize("name", sorted(MODELS))
def test_every_variant_builds_runs_and_keeps_the_output_contract(name):
    torch.manual_seed(0)
    model = build_model(name, width=8).eval()
    image = pad_to(torch.rand(2, 1, 50, 70))
    assert image.shape[-2:] == (64, 80)
    with torch.no_grad():
        out = model(image)
    s = out["stride"]
    assert out["heatmaps"].shape == (2, 4, 64 // s, 80 // s)
    assert torch.all((out["heatmaps"] > 0) & (out["heatmaps"] < 1))
    assert not torch.isnan(out["heatmaps"]).any()
    if out["offsets"] is not None:
        assert out["offsets"].shape == (2, 8, 64 // s, 80 // s)
    # Untrained, every pixel starts near the background probability 0.01 (bias prior).
    assert out["heatmaps"].mean() < 0.05


def test_sizes_that_are_not_multiples_of_16_are_refused():
    model = build_model("fast", width=8)
    with pytest.raises(ValueError, match="multiple of 16"):
        model(torch.rand(1, 1, 50, 64))
    with pytest.raises(ValueError, match="grey"):
        model(torch.rand(1, 3, 64, 64))
    with pytest.raises(ValueError, match="unknown model"):
        build_model("resnet")


def test_an_added_stack_starts_closed_and_then_refines():
    torch.manual_seed(0)
    one = build_model("fast", width=8).eval()
    two = build_model("fast", width=8, stacks=2).eval()
    missing, unexpected = two.load_state_dict(one.state_dict(), strict=False)
    assert not unexpected and missing and all(k.startswith("stacks.0.") for k in missing)
    image = torch.rand(1, 1, 64, 96)
    with torch.no_grad():
        ref, got = one(image), two(image)
        # Closed gate: exactly the one-stack network, whatever the new hourglass holds.
        assert torch.equal(got["heatmaps"], ref["heatmaps"])
        assert torch.equal(got["offsets"], ref["offsets"])
        # Opened, the second hourglass adds its output to the features, gain times gate.
        two.stacks[0].gate.fill_(0.01)
        x = two.hourglass(two.stem(image))
        want = two.forward_head(two.head(x + 0.3 * two.stacks[0].hourglass(x)))
        assert torch.allclose(two(image)["heatmaps"], want["heatmaps"], atol=1e-6)
        assert not torch.allclose(want["heatmaps"], ref["heatmaps"], atol=1e-4)
    with pytest.raises(ValueError, match="stacks"):
        build_model("fast", width=8, stacks=0)


def test_an_added_attention_block_starts_closed_and_then_reads_the_whole_map():
    torch.manual_seed(0)
    plain = build_model("fast", width=8).eval()
    wide_view = build_model("fast", width=8, context=True).eval()
    missing, unexpected = wide_view.load_state_dict(plain.state_dict(), strict=False)
    assert not unexpected and missing
    assert all(k.startswith("hourglass.context.") for k in missing)
    image = torch.rand(1, 1, 64, 96)
    with torch.no_grad():
        ref, got = plain(image), wide_view(image)
    # Closed gate: exactly the network without the block, whatever the block holds.
    assert torch.equal(got["heatmaps"], ref["heatmaps"])
    assert torch.equal(got["offsets"], ref["offsets"])

    # Opened, a cell reads the far end of the map: 11 cells away, beyond any 3x3 reach.
    # GroupNorm's statistics link every cell to every other too: without it, only the
    # attention does.
    block = wide_view.hourglass.context
    block.norm = nn.Identity()
    with torch.no_grad():
        block.gate.fill_(0.01)
    x = torch.rand(1, 64, 2, 12, requires_grad=True)
    block(x)[0, :, 0, 11].sum().backward()
    assert x.grad[0, :, 1, 0].abs().sum() > 0


def test_attention_with_equal_scores_adds_the_mean_over_the_cells():
    torch.manual_seed(0)
    block = build_model("fast", width=8, context=True).hourglass.context
    c = block.out.in_channels
    with torch.no_grad():
        # Queries and keys 0 (every score equal), values the normalised map, the read
        # passed through: each cell gets gain x gate x the map's mean, per channel.
        block.qkv.weight.zero_()
        block.qkv.bias.zero_()
        block.qkv.weight[2 * c :, :, 0, 0] = torch.eye(c)
        block.position.weight.zero_()
        block.position.bias.zero_()
        block.out.weight.copy_(torch.eye(c)[:, :, None, None])
        block.out.bias.zero_()
        block.gate.fill_(0.5)
        x = torch.rand(2, c, 3, 5)
        got = block(x)
        mean = block.norm(x).mean(dim=(2, 3), keepdim=True)
    assert torch.allclose(got, x + GATE_GAIN * 0.5 * mean, atol=1e-5)


def test_attention_reads_as_pytorch_scaled_dot_product_attention():
    torch.manual_seed(2)
    block = build_model("fast", width=8, context=True).hourglass.context
    with torch.no_grad():
        block.gate.fill_(0.1)
        for p in (block.qkv.weight, block.position.weight):
            p.mul_(5.0)  # scores far from equal
        x = torch.rand(2, 64, 3, 4)
        got = block(x)
        # The same projections, then PyTorch's attention over the 12 cells, 4 heads.
        where = block.position(cell_positions(3, 4, block.PERIODS, x))
        q, k, v = (
            t.reshape(2, 4, 16, 12).transpose(-1, -2)
            for t in block.qkv(block.norm(x) + where).chunk(3, dim=1)
        )
        read = F.scaled_dot_product_attention(q, k, v).transpose(-1, -2).reshape(2, 64, 3, 4)
        want = x + GATE_GAIN * 0.1 * block.out(read)
    assert torch.allclose(got, want, atol=1e-5)


def test_cell_positions_code_each_cell_by_its_place_from_the_top_left():
    codes = cell_positions(3, 5, (4.0,), torch.zeros(1))
    assert codes.shape == (1, 4, 3, 5)
    # A period of 4 cells: column 1 is a quarter turn, column 2 half a turn (sin, cos).
    assert codes[0, 0, 0, 1] == pytest.approx(1.0) and codes[0, 1, 0, 1] == pytest.approx(
        0.0, abs=1e-6
    )
    assert codes[0, 1, 0, 2] == pytest.approx(-1.0)
    assert codes[0, 2, 1, 0] == pytest.approx(1.0) and codes[0, 3, 2, 0] == pytest.approx(-1.0)
    assert torch.equal(codes[0, 0, 0], codes[0, 0, 2])  # a column's code down every row
    # Padding on the right and the bottom leaves every cell's code as it was.
    small = cell_positions(3, 5, (4.0, 8.0), torch.zeros(1))
    assert torch.equal(cell_positions(4, 7, (4.0, 8.0), torch.zeros(1))[..., :3, :5], small)


def test_feature_module_is_residual_and_adapts_channels():
    fm = FeatureModule(16, 16)
    x = torch.rand(1, 16, 8, 8)
    # With both branches zeroed, the module is the identity (the residual path).
    for conv in (fm.branch1[0], fm.branch3[0]):
        torch.nn.init.zeros_(conv.weight)
    for norm in (fm.branch1[1], fm.branch3[1]):
        torch.nn.init.zeros_(norm.bias)
    assert torch.allclose(fm(x), x)
    assert FeatureModule(16, 24)(x).shape == (1, 24, 8, 8)


def test_padding_is_after_the_image():
    image = torch.rand(1, 1, 5, 7)
    padded = pad_to(image)
    assert padded.shape[-2:] == (16, 16)
    assert torch.equal(padded[..., :5, :7], image) and padded[..., 5:, :].abs().sum() == 0


def test_flop_count_of_a_hand_worked_convolution():
    from models.flops import count_flops

    # 3x3, 2 -> 5 channels, bias, on 1 x 2 x 8 x 6 with padding 1: 5 * 8 * 6 = 240
    # outputs, each 2 * (3 * 3 * 2) + 1 = 37 operations.
    conv = nn.Conv2d(2, 5, 3, padding=1)
    assert count_flops(conv, torch.zeros(1, 2, 8, 6)) == 240 * 37
    # Grouped, no bias: 4 -> 4 in 2 groups, 1x1: each output 2 * 2 operations.
    grouped = nn.Conv2d(4, 4, 1, groups=2, bias=False)
    assert count_flops(nn.Sequential(conv, nn.ReLU()), torch.zeros(1, 2, 8, 6)) == 240 * 37
    assert count_flops(grouped, torch.zeros(1, 4, 3, 3)) == 4 * 9 * 4
