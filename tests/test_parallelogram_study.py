"""benchmarks/parallelogram_study.py: a plate's corners as a parallelogram, the corner
placed off completed from the other three, and the lens put back."""

import importlib.util
from pathlib import Path

import numpy as np

from mixline.camera import Camera, scaled_camera, undistort_pixels
from mixline.config import load_cell

PATH = Path(__file__).resolve().parent.parent / "benchmarks" / "parallelogram_study.py"
spec = importlib.util.spec_from_file_location("parallelogram_study", PATH)
study = importlib.util.module_from_spec(spec)
spec.loader.exec_module(study)

# TL, TR, BR, BL of a 10 x 5 rectangle: TL + BR = TR + BL.
PLATE = np.array([[[0.0, 0.0], [10.0, 0.0], [10.0, 5.0], [0.0, 5.0]]])
NO_LENS = Camera(648, 486, np.array([[500.0, 0, 323.5], [0, 500.0, 242.5], [0, 0, 1]]), np.zeros(5))


def test_each_corner_of_a_parallelogram_is_its_own_completion():
    sheared = PLATE + PLATE[..., 1:] * np.array([0.3, 0.0])  # a parallelogram, not a rectangle
    np.testing.assert_allclose(study.completions(sheared), sheared, atol=1e-12)
    assert study.residuals(sheared)[0] < 1e-12


def test_a_corner_moved_off_gives_the_residual_and_is_completed_back():
    moved = PLATE.copy()
    moved[0, 2] = [10.0, 7.0]  # BR 2 down
    # |TL + BR - TR - BL| = |(0, 2)| over |BL - TR| = sqrt(125)
    assert abs(study.residuals(moved)[0] - 2 / np.sqrt(125)) < 1e-12
    np.testing.assert_allclose(study.completions(moved)[0, 2], [10.0, 5.0])


def test_distort_is_the_inverse_of_undistort_for_the_cells_lens():
    camera = scaled_camera(load_cell().cameras.guidance.camera(), 0.25)
    ideal = np.array([[5.0, 7.0], [323.0, 243.0], [640.0, 480.0], [100.0, 400.0]])
    back = undistort_pixels(study.distort_pixels(ideal, camera), camera.K, camera.dist)
    np.testing.assert_allclose(back, ideal, atol=1e-6)


def test_complete_replaces_the_lowest_scored_corner_only_when_off():
    plate = PLATE * 20 + 100
    off = plate.copy()
    off[0, 2] += [0.0, 6.0]  # BR off by 6 px: 6 / 224 of |BL - TR|
    uv = np.concatenate([plate, off, off])
    found = np.array([[True] * 4, [True] * 4, [True, True, True, False]])
    score = np.array([[0.99, 0.98, 0.97, 0.99], [0.99, 0.98, 0.90, 0.99], [0.99, 0.98, 0.9, 0.5]])
    fixed, changed = study.complete(uv, found, score, NO_LENS)
    assert changed.tolist() == [False, True, False]  # on the mark; off; a corner not found
    np.testing.assert_allclose(fixed[1, 2], plate[0, 2], atol=1e-6)
    np.testing.assert_allclose(fixed[[0, 2]], uv[[0, 2]])
    np.testing.assert_allclose(fixed[1, [0, 1, 3]], uv[1, [0, 1, 3]])


def test_complete_leaves_an_image_under_the_threshold():
    off = PLATE * 20 + 100
    off[0, 2] += [0.0, 2.0]  # 2 / 224 = 0.9 % < TAU
    fixed, changed = study.complete(off, np.ones((1, 4), bool), np.full((1, 4), 0.9), NO_LENS)
    assert not changed[0]
    np.testing.assert_allclose(fixed, off)
