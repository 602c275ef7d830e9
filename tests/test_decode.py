"""Peak decoding shared by evaluation and inference."""

import numpy as np
import pytest

from inference.decode import decode, nms3x3


def _gaussian(h, w, x0, y0, sigma=1.5, peak=0.95):
    y, x = np.mgrid[0:h, 0:w]
    return peak * np.exp(-((x - x0) ** 2 + (y - y0) ** 2) / (2 * sigma**2))


def test_nms_keeps_only_local_maxima():
    hm = np.zeros((7, 7), np.float32)
    hm[3, 3], hm[3, 4], hm[0, 6] = 0.9, 0.5, 0.7
    out = nms3x3(hm)
    assert out[3, 3] == pytest.approx(0.9) and out[3, 4] == 0 and out[0, 6] == pytest.approx(0.7)


def test_sub_pixel_peak_of_a_gaussian_at_stride_one():
    heat = np.stack(
        [
            _gaussian(30, 40, 12.3, 7.8),
            _gaussian(30, 40, 30.0, 20.0),
            _gaussian(30, 40, 5.49, 25.51),
            _gaussian(30, 40, 20, 10, peak=0.5),
        ]
    )
    peaks = decode(heat[None], None, stride=1)
    np.testing.assert_allclose(
        peaks.uv_px[0, :3], [[12.3, 7.8], [30.0, 20.0], [5.49, 25.51]], atol=1e-3
    )
    assert peaks.found.tolist() == [[True, True, True, False]]  # 0.5 is below 0.8


def test_offsets_place_the_corner_inside_its_cell_at_stride_four():
    heat = np.zeros((1, 4, 10, 12), np.float32)
    offsets = np.zeros((1, 8, 10, 12), np.float32)
    heat[0, 0, 3, 5] = 0.9
    offsets[0, 0, 3, 5], offsets[0, 1, 3, 5] = 0.25, -0.4
    peaks = decode(heat, offsets, stride=4)
    # Cell (3, 5) has its centre at pixel ((5 + 0.5) 4 - 0.5, (3 + 0.5) 4 - 0.5) = (21.5, 13.5).
    np.testing.assert_allclose(peaks.uv_px[0, 0], [21.5 + 1.0, 13.5 - 1.6], atol=1e-6)
    assert peaks.found[0].tolist() == [True, False, False, False]


def test_the_peak_cell_is_where_the_peak_is_not_where_its_offset_points():
    heat = np.zeros((1, 4, 10, 12), np.float32)
    offsets = np.zeros((1, 8, 10, 12), np.float32)
    heat[0, 0, 3, 5], heat[0, 1, 7, 2] = 0.9, 0.6
    offsets[0, 0, 3, 5], offsets[0, 1, 3, 5] = -0.8, 0.9  # the corner lies in cell (4, 4)
    peaks = decode(heat, offsets, stride=4)
    assert peaks.cell[0, :2].tolist() == [[5, 3], [2, 7]]  # (column, row)
    assert peaks.uv_px[0, 0].tolist() == pytest.approx([21.5 - 3.2, 13.5 + 3.6])


def test_visibility_is_read_at_each_peak_cell():
    heat = np.zeros((1, 4, 10, 12), np.float32)
    heat[0, 0, 3, 5], heat[0, 1, 7, 2], heat[0, 2, 1, 1] = 0.9, 0.95, 0.5
    vis = np.full_like(heat, 0.9)
    vis[0, 0, 3, 5], vis[0, 1, 7, 2], vis[0, 1, 3, 5] = 0.2, 0.7, 0.0
    peaks = decode(heat, None, stride=4, visibility=vis)
    assert peaks.seen[0, :3].tolist() == pytest.approx([0.2, 0.7, 0.9])
    assert peaks.found[0].tolist() == [True, True, False, False]  # the heatmaps' call alone
    assert (decode(heat, None, stride=4).seen == 1).all()  # no head: every corner seen
    with pytest.raises(ValueError, match="must match"):
        decode(heat, None, stride=4, visibility=vis[:, :, :5])


@pytest.mark.parametrize("stride", [1, 4])
def test_training_targets_decode_back_to_the_labels(stride):
    """corner_targets -> decode is the identity: at stride 4 through the offsets, at
    stride 1 through the Gaussian's neighbours although the centre is forced to 1."""
    import torch

    from models.losses import corner_targets

    kp = torch.tensor([[[40.3, 30.8, 2], [81.7, 29.2, 2], [80.45, 60.05, 2], [41.0, 61.5, 2]]])
    h, w = 96 // stride, 128 // stride
    heat, off, cells, _ = corner_targets(kp, (h, w), stride, sigma_cells=1.5)
    offsets = None
    if stride > 1:
        offsets = np.zeros((1, 8, h, w), np.float32)
        for k in range(4):
            r, c = cells[0, k, 0].tolist()
            offsets[0, 2 * k : 2 * k + 2, r, c] = off[0, k, 0].numpy()
    peaks = decode(heat.numpy(), offsets, stride, sigma_cells=1.5)
    np.testing.assert_allclose(peaks.uv_px[0], kp[0, :, :2].numpy(), atol=1e-4)
    if stride == 1:  # the three-point parabola is fooled by the forced centre
        biased = decode(heat.numpy(), None, stride)
        assert np.abs(biased.uv_px[0] - kp[0, :, :2].numpy()).max() > 0.05


def test_targets_with_four_positives_decode_back_to_the_labels():
    """With the 2 x 2 positives, the plateau's first peak and its offset give the label."""
    import torch

    from models.losses import corner_targets

    kp = torch.tensor([[[40.3, 30.8, 2], [81.7, 29.2, 2], [80.45, 60.05, 2], [41.0, 61.5, 2]]])
    heat, off, cells, _ = corner_targets(kp, (24, 32), 4, 1.0, positives="around")
    offsets = np.zeros((1, 8, 24, 32), np.float32)
    for k in range(4):
        for j in range(4):
            r, c = cells[0, k, j].tolist()
            offsets[0, 2 * k : 2 * k + 2, r, c] = off[0, k, j].numpy()
    peaks = decode(heat.numpy(), offsets, 4)
    assert peaks.found.all()
    np.testing.assert_allclose(peaks.uv_px[0], kp[0, :, :2].numpy(), atol=1e-4)
