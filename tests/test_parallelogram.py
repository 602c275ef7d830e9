"""inference.parallelogram: a plate's corners as a parallelogram, the corner the network
put off completed from the other three, through the lens and back."""

import numpy as np
import pytest

from inference.parallelogram import (
    TAU,
    complete_corners,
    completions,
    from_belt_plane,
    residuals,
    to_belt_plane,
)
from mixline import se3
from mixline.camera import Camera, distort_pixels, project_points, undistort_pixels
from mixline.cell import T_belt_object_on_belt

# TL, TR, BR, BL of a 10 x 5 rectangle: TL + BR = TR + BL.
PLATE = np.array([[[0.0, 0.0], [10.0, 0.0], [10.0, 5.0], [0.0, 5.0]]])
NO_LENS = Camera(648, 486, np.array([[500.0, 0, 323.5], [0, 500.0, 242.5], [0, 0, 1]]), np.zeros(5))


def plate_seen(camera: Camera, product, yaw_deg: float, tilt_deg: float = 0.0) -> np.ndarray:
    """(1, 4, 2) distorted pixels of ``product``'s top-plate corners, the plate facing
    the camera 1,700 mm away (a parallelogram in the ideal image when tilt_deg is 0),
    turned by yaw_deg about the optical axis and tilted by tilt_deg about its x axis."""
    centre = [product.width_mm / 2, product.depth_mm / 2, 0.0]
    R = se3.Rz(np.radians(yaw_deg)) @ se3.Rx(np.pi + np.radians(tilt_deg))
    T = se3.make_T(R, [0.0, 0.0, 1700.0] - R @ centre)
    return camera.project(se3.transform_points(T, product.top_plate_corners_mm))[None]


def test_each_corner_of_a_parallelogram_is_its_own_completion():
    sheared = PLATE + PLATE[..., 1:] * np.array([0.3, 0.0])  # a parallelogram, not a rectangle
    np.testing.assert_allclose(completions(sheared), sheared, atol=1e-12)
    assert residuals(sheared)[0] < 1e-12


def test_a_corner_moved_off_gives_the_residual_and_is_completed_back():
    moved = PLATE.copy()
    moved[0, 2] = [10.0, 7.0]  # BR 2 down
    # |TL + BR - TR - BL| = |(0, 2)| over |BL - TR| = sqrt(125)
    assert residuals(moved)[0] == pytest.approx(2 / np.sqrt(125), abs=1e-12)
    np.testing.assert_allclose(completions(moved)[0, 2], [10.0, 5.0])
    # Its two neighbours' completions carry BR's error: TL + BR - BL, TL + BR - TR.
    np.testing.assert_allclose(completions(moved)[0, [1, 3]], [[10.0, 2.0], [0.0, 7.0]])


def test_coinciding_diagonal_corners_give_no_residual():
    uv = np.array([[[0.0, 0.0], [5.0, 5.0], [10.0, 10.0], [5.0, 5.0]]])
    assert np.isnan(residuals(uv)[0])
    fixed, completed = complete_corners(uv, np.ones((1, 4), bool), np.ones((1, 4)), NO_LENS)
    assert not completed.any()
    np.testing.assert_array_equal(fixed, uv)


def test_distort_pixels_inverts_undistort_pixels_for_the_cells_lens(guidance):
    ideal = np.array([[5.0, 7.0], [323.0, 243.0], [640.0, 480.0], [100.0, 400.0]])
    distorted = distort_pixels(ideal, guidance.K, guidance.dist)
    assert np.max(np.abs(distorted - ideal)) > 5  # the lens moves the image's corners
    back = undistort_pixels(distorted, guidance.K, guidance.dist)
    np.testing.assert_allclose(back, ideal, atol=1e-6)


def test_distort_pixels_agrees_with_projecting_the_ray(guidance):
    xyz = np.array([[-600.0, 400.0, 1700.0], [10.0, -20.0, 1700.0]])
    ideal = project_points(xyz, guidance.K, np.zeros(5))
    np.testing.assert_allclose(
        distort_pixels(ideal, guidance.K, guidance.dist), guidance.project(xyz), atol=1e-9
    )


def test_the_off_corner_is_put_back_where_the_lens_shows_it(guidance, catalogue):
    product = catalogue.get("large-955")
    truth = plate_seen(guidance, product, yaw_deg=23.0)
    assert guidance.in_image(truth[0], margin_px=5).all()
    off = truth.copy()
    off[0, 2] += [4.0, -3.0]  # BR 5 px off, the lowest score
    score = np.array([[0.97, 0.95, 0.85, 0.99]])
    fixed, completed = complete_corners(off, np.ones((1, 4), bool), score, guidance)
    assert completed.tolist() == [[False, False, True, False]]
    np.testing.assert_allclose(fixed[0, 2], truth[0, 2], atol=1e-6)
    np.testing.assert_array_equal(fixed[0, [0, 1, 3]], off[0, [0, 1, 3]])
    assert off[0, 2].tolist() != fixed[0, 2].tolist()  # a new array: the input is kept


def test_a_plate_at_the_edge_of_the_field_is_measured_without_the_lens(guidance):
    # From the field's corner to its centre the lens bends a rectangle's distorted
    # corners off a parallelogram by more than TAU (2.3 %); undistorted they are one,
    # so nothing is changed.
    ideal_plate = np.array([[[10.0, 10.0], [330.0, 10.0], [330.0, 250.0], [10.0, 250.0]]])
    seen = distort_pixels(ideal_plate[0], guidance.K, guidance.dist)[None]
    assert residuals(seen)[0] > TAU
    fixed, completed = complete_corners(seen, np.ones((1, 4), bool), np.ones((1, 4)), guidance)
    assert not completed.any()
    np.testing.assert_array_equal(fixed, seen)


def test_a_tilt_within_what_the_cell_allows_stays_under_the_threshold(guidance, catalogue):
    # A plate tilted by the most that locate.yaml's max_tilt_deg lets through (2 deg):
    # its near edge is seen longer than its far one, 0.5 % and 0.75 % off a parallelogram.
    for name in ("compact-700", "large-955"):
        seen = plate_seen(guidance, catalogue.get(name), yaw_deg=-40.0, tilt_deg=2.0)
        ideal = undistort_pixels(seen[0], guidance.K, guidance.dist)[None]
        assert 0.004 < residuals(ideal)[0] < 0.7 * TAU
        _, completed = complete_corners(seen, np.ones((1, 4), bool), np.ones((1, 4)), guidance)
        assert not completed.any()


def test_only_images_with_all_four_found_and_off_are_changed():
    plate = PLATE * 20 + 100
    off = plate.copy()
    off[0, 2] += [0.0, 6.0]  # BR off by 6 px: 6 / 224 of |BL - TR|
    near = plate.copy()
    near[0, 2] += [0.0, 2.0]  # 2 / 224 = 0.9 %, under TAU
    uv = np.concatenate([plate, off, off, near])
    found = np.ones((4, 4), bool)
    found[2, 3] = False
    score = np.array(
        [[0.99, 0.98, 0.97, 0.99], [0.99, 0.98, 0.90, 0.99], [0.99, 0.98, 0.9, 0.5], [0.9] * 4]
    )
    fixed, completed = complete_corners(uv, found, score, NO_LENS)
    # on the mark; off; a corner not found; under the threshold
    assert completed.any(axis=1).tolist() == [False, True, False, False]
    np.testing.assert_allclose(fixed[1, 2], plate[0, 2], atol=1e-9)
    np.testing.assert_array_equal(fixed[[0, 2, 3]], uv[[0, 2, 3]])
    np.testing.assert_array_equal(fixed[1, [0, 1, 3]], uv[1, [0, 1, 3]])


def test_the_lowest_score_picks_the_corner_even_when_another_is_off():
    # The rule's choice: the network's least sure corner is replaced. Where that is not
    # the one off, the completion moves a good corner (a case the measurement counts).
    plate = PLATE * 20 + 100
    off = plate.copy()
    off[0, 2] += [0.0, 6.0]
    score = np.array([[0.82, 0.98, 0.95, 0.99]])
    fixed, completed = complete_corners(off, np.ones((1, 4), bool), score, NO_LENS)
    assert completed.tolist() == [[True, False, False, False]]
    # TL from TR + BL - BR: 6 px up from the truth.
    np.testing.assert_allclose(fixed[0, 0], plate[0, 0] - [0.0, 6.0], atol=1e-9)


def test_a_larger_tau_leaves_more_alone():
    off = PLATE * 20 + 100
    off[0, 2] += [0.0, 6.0]  # 2.7 %
    args = (np.ones((1, 4), bool), np.array([[0.9, 0.9, 0.8, 0.9]]), NO_LENS)
    assert complete_corners(off, *args, tau=0.02)[1].any()
    assert not complete_corners(off, *args, tau=0.03)[1].any()


@pytest.mark.parametrize(
    ("uv", "found", "score", "tau", "match"),
    [
        (np.zeros((4, 2)), np.ones((1, 4), bool), np.ones((1, 4)), TAU, r"\(N, 4, 2\)"),
        (np.zeros((2, 4, 2)), np.ones((1, 4), bool), np.ones((2, 4)), TAU, "found"),
        (np.zeros((1, 4, 2)), np.ones((1, 4), bool), np.ones((1, 3)), TAU, "score"),
        (np.zeros((1, 4, 2)), np.ones((1, 4), bool), np.ones((1, 4)), 0.0, "tau"),
    ],
)
def test_arrays_of_the_wrong_shape_are_refused(uv, found, score, tau, match):
    with pytest.raises(ValueError, match=match):
        complete_corners(uv, found, score, NO_LENS, tau=tau)
    with pytest.raises(ValueError, match="R_eth_belt"):
        complete_corners(
            np.zeros((1, 4, 2)), np.ones((1, 4), bool), np.ones((1, 4)), NO_LENS, np.eye(2)
        )


def test_the_belt_plane_is_where_a_pixels_ray_meets_it_and_back(guidance):
    R = se3.Rz(0.3) @ se3.Rx(np.pi + 0.05)  # the belt's axes, a camera 2.9 deg off vertical
    uv = np.array([[10.0, 20.0], [323.0, 243.0], [600.0, 450.0]])
    xy = to_belt_plane(uv, guidance.K, R)
    # The ray through each pixel, in the belt's axes, is a multiple of (x, y, 1).
    rays = np.linalg.solve(guidance.K, np.c_[uv, np.ones(3)].T).T @ R
    np.testing.assert_allclose(np.cross(rays, np.c_[xy, np.ones(3)]), 0.0, atol=1e-12)
    np.testing.assert_allclose(from_belt_plane(xy, guidance.K, R), uv, atol=1e-9)


def test_a_camera_off_the_vertical_sees_a_flat_plate_as_one_on_the_belts_plane(cell, catalogue):
    """Tilted 2 deg from the vertical, the cell's camera sees a flat plate 1.4 % off a
    parallelogram in its image, past TAU: on the belt's plane it is one, so it is left
    alone; and a corner put off is completed back to where the camera sees it."""
    from mixline.camera import scaled_camera

    camera = scaled_camera(cell.guidance, 0.25)
    product = catalogue.get("large-955")
    T_eth_belt = se3.make_T(se3.Rx(np.radians(2.0)), [0, 0, 0]) @ se3.compose(
        se3.invert(cell.T_base_eth), cell.T_base_belt
    )
    T = T_eth_belt @ T_belt_object_on_belt(product, np.array([100.0, -80.0]), np.radians(30))
    seen = camera.project(se3.transform_points(T, product.top_plate_corners_mm))[None]
    assert camera.in_image(seen[0], margin_px=5).all()
    ideal = undistort_pixels(seen[0], camera.K, camera.dist)[None]
    assert residuals(ideal)[0] > TAU
    R = T_eth_belt[:3, :3]
    assert residuals(to_belt_plane(ideal[0], camera.K, R)[None])[0] < 1e-9
    score = np.array([[0.95, 0.9, 0.97, 0.96]])
    _, completed = complete_corners(seen, np.ones((1, 4), bool), score, camera, R)
    assert not completed.any()
    off = seen.copy()
    off[0, 1] += [-4.0, 3.0]  # TR, the lowest score
    fixed, completed = complete_corners(off, np.ones((1, 4), bool), score, camera, R)
    assert completed.tolist() == [[False, True, False, False]]
    np.testing.assert_allclose(fixed[0, 1], seen[0, 1], atol=1e-6)
