"""Full-resolution corner windows: crops of the full image, around the visible corners."""

from dataclasses import replace

import numpy as np
import pytest

from data_synth.config import SynthSetup
from data_synth.scene import Synthesizer
from data_synth.sensor import SensorParams, expose, to_grey
from data_synth.windows import corner_windows, exposure_level
from mixline.camera import scaled_camera


@pytest.fixture(scope="module")
def synth():
    s = Synthesizer(SynthSetup(), seed=11)
    yield s
    s.close()


def _unit_sample(synth, start=1):
    for i in range(start, start + 20):
        s = synth.sample(i)
        if s.product is not None:
            return s
    raise AssertionError("no unit in 20 scenes")


def test_windows_are_crops_of_the_full_resolution_image(synth, cell):
    """At half the sensor's side (a quick stand-in for full resolution) and without
    noise, each window is the crop of the whole image exposed alike."""
    camera = scaled_camera(cell.guidance, 0.5)
    sample = _unit_sample(synth)
    quiet = SensorParams(exposure=1.1, gamma=1.1, blur_sigma_px=0.5, vignetting=0.3)
    sample.sensor = quiet
    windows = corner_windows(synth, sample, camera, size_px=64, error_px=4.0)
    assert windows, "the unit's corners should be visible"
    view = synth.renderer.render(sample.scene, camera, sample.T_base_eth, shadows=sample.shadows)
    blur = quiet.blur_sigma_px * camera.width_px / synth.camera.width_px
    level = exposure_level(synth, sample)
    params = replace(quiet, blur_sigma_px=blur)
    whole = expose(to_grey(view.colour), params, sample.rng, level_p99=level)
    for w in windows:
        u0, v0 = w.origin_px
        offset = w.uv_px - w.origin_px
        assert np.all(np.abs(offset - 32) <= 4.5), "the corner lies within the error of the centre"
        # Away from the window's border, where the blur sees beyond the window.
        inner = (slice(4, 60), slice(4, 60))
        crop = whole[v0 + 4 : v0 + 60, u0 + 4 : u0 + 60].astype(int)
        diff = np.abs(w.image[inner].astype(int) - crop)
        assert diff.max() <= 2, f"corner {w.corner}: {diff.max()} grey levels apart"
        assert w.image.std() > 20, "a corner's window holds the plate and its background"
