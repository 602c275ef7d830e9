"""Targets and losses of the corner network, against hand-computed values."""

import math

import pytest
import torch

from models.grid import to_cells, to_pixels
from models.losses import CornerLoss, corner_targets, focal_loss, hidden_gaussians, offset_loss


def test_focal_loss_matches_hand_computation():
    pred = torch.tensor([0.9, 0.2, 0.1]).view(1, 1, 1, 3)
    target = torch.tensor([1.0, 0.5, 0.0]).view(1, 1, 1, 3)
    pos = math.log(0.9) * 0.1**2  # (1 - p)^2 log p at the positive
    neg1 = math.log(0.8) * 0.2**2 * 0.5**4  # log(1 - p) p^2 (1 - y)^4
    neg2 = math.log(0.9) * 0.1**2 * 1.0
    assert focal_loss(pred, target).item() == pytest.approx(-(pos + neg1 + neg2), rel=1e-5)
    # Normalised by the positives: two images, two positives, twice the sum / 2.
    two = focal_loss(pred.repeat(2, 1, 1, 1), target.repeat(2, 1, 1, 1))
    assert two.item() == pytest.approx(-(pos + neg1 + neg2), rel=1e-5)
    assert focal_loss(pred, target, n_pos=4).item() == pytest.approx(
        -(pos + neg1 + neg2) / 4, rel=1e-5
    )


def test_positive_weight_scales_only_the_positive_term():
    pred = torch.tensor([0.7, 0.3]).view(1, 1, 1, 2)
    target = torch.tensor([1.0, 0.0]).view(1, 1, 1, 2)
    pos = math.log(0.7) * 0.3**2
    neg = math.log(0.7) * 0.3**2  # log(1 - 0.3) 0.3^2 (1 - 0)^4
    got = focal_loss(pred, target, positive_weight=3.0).item()
    assert got == pytest.approx(-(3 * pos + neg), rel=1e-5)


def test_focal_loss_gradients_are_right():
    torch.manual_seed(0)
    pred = torch.rand(1, 2, 3, 4, dtype=torch.float64).clamp(0.05, 0.95).requires_grad_()
    target = torch.rand(1, 2, 3, 4, dtype=torch.float64) * 0.9
    target[0, 0, 1, 2] = 1.0
    assert torch.autograd.gradcheck(lambda p: focal_loss(p, target), (pred,))


def test_cell_coordinates_round_trip_and_centre_convention():
    uv = torch.tensor([[10.3, 7.0], [-0.5, 3.5]])
    assert torch.allclose(to_pixels(to_cells(uv, 4), 4), uv)
    # Cell 0 at stride 4 covers pixels -0.5 .. 3.5, its centre is pixel 1.5.
    assert torch.allclose(to_cells(torch.tensor([1.5, 1.5]), 4), torch.zeros(2))


def test_targets_put_one_positive_per_visible_corner():
    kp = torch.tensor([[[10.3, 5.9, 2], [30.0, 6.0, 1], [30.0, 20.0, 2], [200.0, 8.0, 2]]])
    heat, off, cells, valid = corner_targets(kp, (8, 12), stride=4, sigma_cells=1.0)
    # TL: cells (10.3 + 0.5) / 4 - 0.5 = 2.2, (5.9 + 0.5) / 4 - 0.5 = 1.1 -> cell (1, 2).
    assert valid[..., 0].tolist() == [[True, False, True, False]]  # occluded, off-map: none
    assert cells[0, 0, 0].tolist() == [1, 2]
    assert torch.allclose(off[0, 0, 0], torch.tensor([0.2, 0.1]), atol=1e-6)
    assert heat[0, 0, 1, 2] == 1.0 and (heat[0, 0] == 1).sum() == 1
    assert heat[0, 1].max() == 0 and heat[0, 3].max() == 0
    # Elsewhere the Gaussian of the exact position: cell (1, 3) is 0.8 cells from it.
    assert heat[0, 0, 1, 3].item() == pytest.approx(math.exp(-(0.8**2 + 0.1**2) / 2), rel=1e-5)


def test_targets_around_put_the_four_cells_around_each_corner_to_one():
    # (10.3, 5.9) px is cell (2.2, 1.1): the cells with centres around it are columns
    # 2, 3 and rows 1, 2; from their centres the corner is (0.2 or -0.8, 0.1 or -0.9).
    kp = torch.tensor([[[10.3, 5.9, 2], [0, 0, 0], [0, 0, 0], [0, 0, 0]]])
    heat, off, cells, valid = corner_targets(kp, (8, 12), 4, 1.0, positives="around")
    assert sorted(map(tuple, cells[0, 0].tolist())) == [(1, 2), (1, 3), (2, 2), (2, 3)]
    assert {tuple(map(lambda x: round(x, 6), o)) for o in off[0, 0].tolist()} == {
        (0.2, 0.1),
        (-0.8, 0.1),
        (0.2, -0.9),
        (-0.8, -0.9),
    }
    assert (heat[0, 0] == 1).sum() == 4 and valid[0, 0].all() and not valid[0, 1:].any()
    # A corner on a cell's centre (1.5, 1.5 px at stride 4: cell 0, 0) in the map's
    # corner: of its four cells (0..1, 0..1), all lie in the map; at (-1.0, 1.5) px
    # (cell -0.625, 0) the nearest cell is outside: no target at all.
    kp = torch.tensor([[[1.5, 1.5, 2], [-1.0, 1.5, 2], [0, 0, 0], [0, 0, 0]]])
    _, _, _, valid = corner_targets(kp, (8, 12), 4, 1.0, positives="around")
    assert valid[0, 0].tolist() == [True, True, True, True] and not valid[0, 1].any()
    # (0.5, 1.5) px is cell (-0.25, 0): the nearest cell (0, 0) is in, column -1 is not.
    kp = torch.tensor([[[0.5, 1.5, 2], [0, 0, 0], [0, 0, 0], [0, 0, 0]]])
    _, _, cells, valid = corner_targets(kp, (8, 12), 4, 1.0, positives="around")
    assert sorted(map(tuple, cells[0, 0][valid[0, 0]].tolist())) == [(0, 0), (1, 0)]


def test_offset_loss_and_corner_loss():
    kp = torch.tensor([[[10.3, 5.9, 2], [0, 0, 0], [0, 0, 0], [0, 0, 0]]])
    offsets = torch.zeros(1, 8, 8, 12)
    offsets[0, 0, 1, 2], offsets[0, 1, 1, 2] = 0.5, 0.1  # x off by 0.3, y right
    _, off, cells, valid = corner_targets(kp, (8, 12), 4, 1.0)
    assert offset_loss(offsets, cells, off, valid).item() == pytest.approx(0.3, abs=1e-6)
    heat = torch.full((1, 4, 8, 12), 0.01)
    losses = CornerLoss(sigma_cells=1.0)({"heatmaps": heat, "offsets": offsets, "stride": 4}, kp)
    assert losses["total"].item() == pytest.approx(losses["focal"].item() + 0.3, abs=1e-5)


def test_offset_loss_around_is_the_mean_over_the_four_cells():
    # Zero predictions miss (0.2, 0.1), (-0.8, 0.1), (0.2, -0.9), (-0.8, -0.9) by
    # 0.3, 0.9, 1.1 and 1.7 (L1): mean 1.0. Exact predictions cost nothing.
    kp = torch.tensor([[[10.3, 5.9, 2], [0, 0, 0], [0, 0, 0], [0, 0, 0]]])
    _, off, cells, valid = corner_targets(kp, (8, 12), 4, 1.0, positives="around")
    zero = torch.zeros(1, 8, 8, 12)
    assert offset_loss(zero, cells, off, valid).item() == pytest.approx(1.0, abs=1e-6)
    exact = torch.zeros(1, 8, 8, 12)
    for (row, col), (dx, dy) in zip(cells[0, 0].tolist(), off[0, 0].tolist(), strict=True):
        exact[0, 0, row, col], exact[0, 1, row, col] = dx, dy
    assert offset_loss(exact, cells, off, valid).item() == pytest.approx(0.0, abs=1e-6)
    # The focal term counts corners, not cells: four positives at 0.9 cost what one
    # corner with one positive at 0.9 costs, four times, over one corner.
    heat = torch.full((1, 4, 8, 12), 1e-6)
    for row, col in cells[0, 0].tolist():
        heat[0, 0, row, col] = 0.9
    out = {"heatmaps": heat, "offsets": exact, "stride": 4}
    focal = CornerLoss(1.0, positives="around")(out, kp)["focal"].item()
    assert focal == pytest.approx(-4 * math.log(0.9) * 0.1**2, rel=1e-3)
    with pytest.raises(ValueError, match="positives"):
        CornerLoss(1.0, positives="all")


def test_offset_loss_gradients_are_right():
    torch.manual_seed(1)
    kp = torch.tensor([[[10.3, 5.9, 2], [30.2, 20.7, 2], [0, 0, 0], [17.0, 25.1, 2]]]).double()
    offsets = (torch.rand(1, 8, 8, 12, dtype=torch.float64) - 0.5).requires_grad_()
    for positives in ("nearest", "around"):
        _, off, cells, valid = corner_targets(kp, (8, 12), 4, 1.0, positives=positives)
        # L1 has a kink at 0: keep the predictions away from the targets (|t| < 1).
        assert torch.autograd.gradcheck(
            lambda o, c=cells, t=off, v=valid: offset_loss(o + 1.7, c, t, v), (offsets,)
        )


def test_corner_loss_focal_term_is_focal_loss_of_the_targets():
    torch.manual_seed(2)
    kp = torch.tensor([[[10.3, 5.9, 2], [30.2, 20.7, 2], [0, 0, 0], [17.0, 25.1, 1]]])
    heat = torch.rand(1, 4, 8, 12).clamp(0.02, 0.98)
    target = corner_targets(kp, (8, 12), 4, 1.5)[0]
    losses = CornerLoss(sigma_cells=1.5)({"heatmaps": heat, "offsets": None, "stride": 4}, kp)
    assert losses["focal"].item() == pytest.approx(focal_loss(heat, target).item(), rel=1e-6)


def test_hidden_gaussians_mark_only_the_hidden_corners_in_the_map():
    # Hidden TR on cell (2, 5)'s centre (pixel 4 * 5 + 1.5 = 21.5, 4 * 2 + 1.5 = 9.5);
    # visible TL, hidden BR beyond the map's right edge, BL outside the image.
    kp = torch.tensor([[[10.0, 6.0, 2], [21.5, 9.5, 1], [60.0, 10.0, 1], [0, 0, 0]]])
    g = hidden_gaussians(kp, (8, 12), stride=4, sigma_cells=2.0)
    assert g.shape == (1, 4, 8, 12)
    assert g[0, 1, 2, 5].item() == pytest.approx(1.0)
    assert g[0, 1, 2, 7].item() == pytest.approx(math.exp(-4 / 8), rel=1e-6)  # 2 cells away
    assert g[0, 1, 5, 1].item() == pytest.approx(math.exp(-25 / 8), rel=1e-6)  # 3, 4 cells
    assert g[0, 0].max() == 0 and g[0, 2].max() == 0 and g[0, 3].max() == 0


def test_spared_cells_weigh_their_negatives_by_one_minus_spared_to_the_beta():
    pred = torch.tensor([0.8, 0.4, 0.3]).view(1, 1, 1, 3)
    target = torch.tensor([1.0, 0.5, 0.0]).view(1, 1, 1, 3)
    spared = torch.tensor([0.7, 0.5, 0.25]).view(1, 1, 1, 3)
    pos = math.log(0.8) * 0.2**2  # the positive is never spared
    neg1 = math.log(0.6) * 0.4**2 * 0.5**4 * 0.5**4
    neg2 = math.log(0.7) * 0.3**2 * 1.0 * 0.75**4
    got = focal_loss(pred, target, spared=spared).item()
    assert got == pytest.approx(-(pos + neg1 + neg2), rel=1e-5)


# Three visible corners and the hidden BL on cell (4, 3)'s centre.
HIDDEN_BL = torch.tensor([[[10.0, 6.0, 2], [30.0, 6.0, 2], [41.5, 21.5, 2], [13.5, 17.5, 1]]])
# Unspared, a cell's negative term goes from -log(0.99) 0.01^2 to -log(0.1) 0.9^2.
UNSPARED = -math.log(0.1) * 0.9**2 + math.log(0.99) * 0.01**2


def bl_peak_cost(loss: CornerLoss, row: int, col: int) -> float:
    """What a BL peak of 0.9 at (row, col) adds to the focal loss of HIDDEN_BL over a
    flat 0.01 everywhere."""
    flat = torch.full((1, 4, 8, 12), 0.01)
    peak = flat.clone()
    peak[0, 3, row, col] = 0.9
    cost = (
        loss({"heatmaps": peak, "offsets": None, "stride": 4}, HIDDEN_BL)["focal"]
        - loss({"heatmaps": flat, "offsets": None, "stride": 4}, HIDDEN_BL)["focal"]
    )
    return cost.item()


def test_a_peak_on_a_hidden_corner_costs_nothing_when_hidden_corners_are_spared():
    for hidden, extra in (("negative", UNSPARED), ("spared", 0.0)):
        cost = bl_peak_cost(CornerLoss(1.0, positives="around", hidden=hidden), 4, 3)
        # n_pos = 3 visible corners.
        assert cost == pytest.approx(extra / 3, rel=1e-5, abs=1e-6), hidden
    with pytest.raises(ValueError, match="hidden must be one of"):
        CornerLoss(1.0, hidden="ignore")


def test_a_narrower_spared_radius_still_forbids_a_peak_beside_the_hidden_corner():
    for sigma in (0.5, 2.0):
        loss = CornerLoss(2.0, positives="around", hidden="spared", spared_sigma_cells=sigma)
        cost = bl_peak_cost(loss, 4, 5)  # two cells right of the hidden corner
        weight = (1 - math.exp(-4 / (2 * sigma**2))) ** 4
        assert cost == pytest.approx(UNSPARED * weight / 3, rel=1e-4), sigma
