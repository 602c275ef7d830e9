"""PCKm and AP (paper eq. 6, 7) on hand-made predictions."""

import numpy as np
import pytest

from train.metrics import corner_errors, pck_ap, reference_lengths


def test_pck_and_ap_count_visible_corners_only():
    kp = np.zeros((2, 4, 3))
    kp[:, :, 2] = 2
    kp[:, 3, :2] = [0, 0]  # BL
    kp[:, 1, :2] = [300, 400]  # TR: ref = 500 px
    kp[1, 2, 2] = 1  # image 1's BR is occluded: not counted
    pred = kp[..., :2].copy()
    pred[0, 0] += [2.0, 0.0]  # 0.004 ref: within 0.005
    pred[0, 2] += [0.0, 4.0]  # 0.008: within 0.01, not 0.005
    pred[1, 2] += [100.0, 0]  # occluded corner: ignored
    found = np.ones((2, 4), bool)
    found[1, 0] = False  # a visible corner missed: counts as wrong
    err = corner_errors(pred, found, kp)
    assert np.isnan(err[1, 2]) and np.isinf(err[1, 0])
    ref = reference_lengths(kp)
    np.testing.assert_allclose(ref, [500, 500])
    m = pck_ap(err, ref)
    # 7 counted pairs: image 0 has 4, image 1 has 3 (one missed).
    assert m["pckm"]["0.005"] == pytest.approx(5 / 7)
    assert m["pckm"]["0.01"] == pytest.approx(6 / 7)
    assert m["ap"]["0.01"] == pytest.approx(0.5) and m["ap"]["0.005"] == 0.0


def test_a_corner_exactly_at_the_threshold_fails_it():
    # cell.md's eq. 6-7: within T when the error is under T x ref, strictly.
    kp = np.zeros((1, 4, 3))
    kp[..., 2] = 2
    kp[0, 1, :2] = [300, 400]  # TR, BL at the origin: ref = 500 px
    pred = kp[..., :2].copy()
    pred[0, 0] += [2.5, 0.0]  # 0.005 x 500 exactly
    m = pck_ap(corner_errors(pred, np.ones((1, 4), bool), kp), reference_lengths(kp))
    assert m["pckm"]["0.005"] == pytest.approx(3 / 4) and m["ap"]["0.005"] == 0.0
    assert m["pckm"]["0.01"] == 1.0
