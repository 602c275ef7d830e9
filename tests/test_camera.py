import numpy as np
import pytest

from mixline.camera import Camera, project_points, scaled_camera, undistort_pixels

K = np.array([[1000.0, 0.0, 640.0], [0.0, 1000.0, 480.0], [0.0, 0.0, 1.0]])


def test_point_on_the_optical_axis_lands_on_the_principal_point():
    uv = project_points(np.array([[0.0, 0.0, 500.0]]), K, np.array([-0.3, 0.1, 0.0, 0.0, 0.0]))
    np.testing.assert_allclose(uv, [[640.0, 480.0]], atol=1e-9)


def test_pinhole_projection_without_distortion():
    # (100, -50, 1000) mm: x/z = 0.1, y/z = -0.05 -> u = 640 + 100, v = 480 - 50.
    uv = project_points(np.array([[100.0, -50.0, 1000.0]]), K, np.zeros(5))
    np.testing.assert_allclose(uv, [[740.0, 430.0]], atol=1e-9)


def test_radial_distortion_follows_opencv_model():
    # x = 0.2, y = 0: r^2 = 0.04, x_d = x (1 + k1 r^2 + k2 r^4) = 0.2 (1 - 0.004 + 0.00016)
    k1, k2 = -0.1, 0.1
    uv = project_points(np.array([[200.0, 0.0, 1000.0]]), K, np.array([k1, k2, 0.0, 0.0]))
    x_d = 0.2 * (1 + k1 * 0.04 + k2 * 0.04**2)
    np.testing.assert_allclose(uv, [[640.0 + 1000.0 * x_d, 480.0]], atol=1e-9)


def test_undistort_inverts_the_distortion(cell):
    cam = cell.guidance
    rng = np.random.default_rng(0)
    xyz = np.c_[rng.uniform(-600, 600, (50, 2)), np.full(50, 1000.0)]
    ideal = project_points(xyz, cam.K, np.zeros(5))
    distorted = cam.project(xyz)
    assert np.max(np.abs(distorted - ideal)) > 10  # the guidance lens distorts visibly
    np.testing.assert_allclose(undistort_pixels(distorted, cam.K, cam.dist), ideal, atol=1e-6)


def test_points_behind_the_camera_are_refused():
    with pytest.raises(ValueError, match=r"points \[1\] are not in front"):
        project_points(np.array([[0, 0, 100.0], [0, 0, -5.0]]), K, np.zeros(5))


def test_in_image_respects_border_and_margin():
    cam = Camera(100, 50, K, np.zeros(5))
    uv = np.array([[0.0, 0.0], [99.4, 49.4], [-0.6, 10.0], [50.0, 49.6], [5.0, 5.0]])
    assert cam.in_image(uv).tolist() == [True, True, False, False, True]
    assert cam.in_image(uv, margin_px=10).tolist() == [False, False, False, False, False]


def test_distortion_length_is_checked():
    with pytest.raises(ValueError, match="coefficients"):
        Camera(10, 10, K, np.zeros(3))


def test_scaled_camera_keeps_pixel_centres():
    K = np.array([[1000.0, 0, 1295.5], [0, 1000.0, 971.5], [0, 0, 1]])
    cam = Camera(2592, 1944, K, np.zeros(5))
    quarter = scaled_camera(cam, 0.25)
    assert (quarter.width_px, quarter.height_px) == (648, 486)
    # The image centre stays the image centre: (2592 - 1) / 2 -> (648 - 1) / 2.
    np.testing.assert_allclose(quarter.K[:2, 2], [323.5, 242.5])
    assert quarter.K[0, 0] == 250.0
    # A point seen at full-resolution pixel u sees the quarter pixel (u + 0.5) / 4 - 0.5.
    p = np.array([[120.0, -80.0, 1500.0]])
    np.testing.assert_allclose(quarter.project(p), (cam.project(p) + 0.5) / 4 - 0.5, atol=1e-9)


def test_scaled_camera_refuses_fractional_sizes():
    cam = Camera(2592, 1944, np.eye(3), np.zeros(5))
    with pytest.raises(ValueError, match="not whole pixels"):
        scaled_camera(cam, 0.3)
    with pytest.raises(ValueError, match=r"\(0, 1\]"):
        scaled_camera(cam, 1.5)
