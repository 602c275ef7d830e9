"""The monochrome sensor model."""

import numpy as np
import pytest

from data_synth.sensor import SensorParams, expose, to_grey, vignetting_gain


def test_grey_weights_sum_to_one():
    assert to_grey(np.ones((2, 2, 3)))[0, 0] == pytest.approx(1.0)
    assert to_grey(np.array([[[1.0, 0.0, 0.0]]]))[0, 0] == pytest.approx(0.299)


def test_vignetting_is_one_at_the_centre_and_one_minus_strength_at_the_corners():
    g = vignetting_gain(101, 61, 0.3)
    assert g[30, 50] == pytest.approx(1.0)
    for r, c in [(0, 0), (0, 100), (60, 0), (60, 100)]:
        assert g[r, c] == pytest.approx(0.7)


def test_plain_exposure_maps_levels_exactly():
    grey = np.linspace(0.0, 1.0, 256, dtype=np.float32).reshape(16, 16)
    params = SensorParams(exposure=0.5, auto_exposure=False)
    out = expose(grey, params, np.random.default_rng(0))
    np.testing.assert_array_equal(out.ravel(), np.rint(np.linspace(0, 127.5, 256)).astype(np.uint8))


def test_gamma_brightens_mid_grey():
    grey = np.full((4, 4), 0.25, np.float32)
    out = expose(grey, SensorParams(gamma=2.0, auto_exposure=False), np.random.default_rng(0))
    assert out[0, 0] == round(0.5 * 255)


def test_read_noise_has_the_configured_spread():
    grey = np.full((200, 200), 0.5, np.float32)
    out = expose(grey, SensorParams(noise_std=3.0, auto_exposure=False), np.random.default_rng(1))
    assert out.astype(float).std() == pytest.approx(3.0, rel=0.05)
    assert out.astype(float).mean() == pytest.approx(127.5, abs=0.2)


def test_auto_exposure_puts_the_99th_percentile_at_eighty_percent():
    rng = np.random.default_rng(2)
    grey = rng.uniform(0, 0.2, (100, 100)).astype(np.float32)
    out = expose(grey, SensorParams(), rng)
    assert np.percentile(out, 99) == pytest.approx(0.8 * 255, abs=1.5)


def test_vignetting_of_a_window_is_that_part_of_the_whole_image():
    whole = vignetting_gain(101, 61, 0.3)
    np.testing.assert_allclose(vignetting_gain(101, 61, 0.3, (70, 5, 20, 30)), whole[5:35, 70:90])


def test_a_window_exposed_with_the_whole_image_level_is_that_part_of_its_exposure():
    rng = np.random.default_rng(3)
    grey = rng.uniform(0, 0.6, (60, 80)).astype(np.float32)
    params = SensorParams(exposure=0.9, gamma=1.2, vignetting=0.3)
    whole = expose(grey, params, np.random.default_rng(0))
    part = expose(
        grey[10:30, 40:75],
        params,
        np.random.default_rng(0),
        window=(40, 10, 80, 60),
        level_p99=float(np.percentile(grey * vignetting_gain(80, 60, 0.3), 99)),
    )
    np.testing.assert_array_equal(part, whole[10:30, 40:75])


def test_a_motion_kernel_is_the_moving_segment_centred():
    from data_synth.sensor import motion_kernel

    k = motion_kernel(6.0, 0.0)
    c = (np.array(k.shape) - 1) / 2
    rows, cols = np.mgrid[: k.shape[0], : k.shape[1]]
    assert k.sum() == pytest.approx(1.0, abs=1e-6)
    assert (k * (cols - c[1])).sum() == pytest.approx(0.0, abs=1e-6)  # centred on the middle
    assert np.all(k[rows != c[0]] == 0)  # along u only
    # A uniform segment of 6 px: variance 36 / 12, and the bilinear splat of points spread
    # evenly over the pixels adds the mean of f (1 - f), 1 / 6.
    assert (k * (cols - c[1]) ** 2).sum() == pytest.approx(3.0 + 1 / 6, abs=0.005)
    diagonal = motion_kernel(3.0, 4.0)
    assert (diagonal * (rows - (diagonal.shape[0] - 1) / 2)).sum() == pytest.approx(0.0, abs=1e-6)


def test_motion_blurs_edges_across_it_and_not_along_it():
    from dataclasses import replace

    grey = np.zeros((40, 40), np.float32)
    grey[:, 20:] = 0.5  # a vertical edge
    grey[30:, :] = 0.25  # and a horizontal one
    plain = SensorParams(auto_exposure=False)
    moving = replace(plain, motion_px=(8.0, 0.0))
    still, blurred = (expose(grey, p, np.random.default_rng(0)) for p in (plain, moving))
    row = blurred[10].astype(int)
    assert row[14] == 0 and 0 < row[18] < row[22] < 127 and row[26] == 127  # an 8 px ramp
    np.testing.assert_array_equal(blurred[28:32, 5], still[28:32, 5])  # along: unchanged
