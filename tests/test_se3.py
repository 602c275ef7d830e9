import numpy as np
import pytest

from mixline import se3

PAPER_R_BASE_ETH = [
    [-0.0203, 0.9995, -0.0203],
    [0.9996, -0.0199, -0.0200],
    [0.0195, 0.0207, -0.9996],
]
PAPER_R_ROBOT_EIH = [
    [-0.0859, -0.0392, 0.9955],
    [-0.9959, -0.0322, -0.0847],
    [0.0288, -0.9987, -0.0418],
]


def random_T(rng: np.random.Generator) -> np.ndarray:
    return se3.make_T(se3.R_from_axis_angle(rng.uniform(-2, 2, 3)), rng.uniform(-1000, 1000, 3))


def test_rotations_about_axes_turn_basis_vectors_by_right_hand_rule():
    q = np.pi / 2
    np.testing.assert_allclose(se3.Rz(q) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(se3.Rx(q) @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    np.testing.assert_allclose(se3.Ry(q) @ [0, 0, 1], [1, 0, 0], atol=1e-15)


def test_invert_and_compose_close_to_identity():
    rng = np.random.default_rng(1)
    for _ in range(20):
        T = random_T(rng)
        np.testing.assert_allclose(se3.compose(T, se3.invert(T)), np.eye(4), atol=1e-12)
        np.testing.assert_allclose(se3.invert(T), np.linalg.inv(T), atol=1e-9)


def test_compose_maps_points_through_frames():
    # Frame b sits 100 mm along a's x, turned 90 deg about z: b's x is a's y.
    T_a_b = se3.make_T(se3.Rz(np.pi / 2), [100, 0, 0])
    np.testing.assert_allclose(
        se3.transform_points(T_a_b, np.array([[10.0, 0, 0]])), [[100, 10, 0]], atol=1e-12
    )
    T_b_c = se3.translation([0, 0, 5])
    p = se3.transform_points(se3.compose(T_a_b, T_b_c), np.array([[10.0, 0, 0]]))
    np.testing.assert_allclose(p, [[100, 10, 5]], atol=1e-12)


def test_paper_preset_pose_is_rpy_180_0_0():
    # cell.md: T_eih_target = diag(-1, -1, 1) is the preset "(+/-180, 0, 0) deg" as (Rz, Ry, Rx).
    rpy = np.degrees(se3.rpy_from_R(np.diag([-1.0, -1.0, 1.0])))
    assert abs(abs(rpy[0]) - 180) < 1e-9 and abs(rpy[1]) < 1e-9 and abs(rpy[2]) < 1e-9


def test_rpy_order_is_rz_ry_rx():
    rz, ry, rx = 0.3, -0.2, 0.1
    R = se3.R_from_rpy([rz, ry, rx])
    np.testing.assert_allclose(R, se3.Rz(rz) @ se3.Ry(ry) @ se3.Rx(rx), atol=1e-15)
    np.testing.assert_allclose(se3.rpy_from_R(R), [rz, ry, rx], atol=1e-12)


def test_rpy_round_trip_and_gimbal_lock():
    rng = np.random.default_rng(2)
    for _ in range(100):
        rpy = rng.uniform([-np.pi, -np.pi / 2, -np.pi], [np.pi, np.pi / 2, np.pi])
        R = se3.R_from_rpy(rpy)
        np.testing.assert_allclose(se3.R_from_rpy(se3.rpy_from_R(R)), R, atol=1e-9)
    R_lock = se3.R_from_rpy([0.4, np.pi / 2, 0.1])
    np.testing.assert_allclose(se3.R_from_rpy(se3.rpy_from_R(R_lock)), R_lock, atol=1e-9)


def test_axis_angle_known_value_and_round_trip_near_pi():
    np.testing.assert_allclose(
        se3.R_from_axis_angle([0, 0, np.pi / 2]), se3.Rz(np.pi / 2), atol=1e-15
    )
    rng = np.random.default_rng(3)
    for angle in [1e-8, 0.5, 2.0, np.pi - 1e-7, np.pi]:
        axis = rng.normal(size=3)
        v = axis / np.linalg.norm(axis) * angle
        R = se3.R_from_axis_angle(v)
        np.testing.assert_allclose(se3.R_from_axis_angle(se3.axis_angle_from_R(R)), R, atol=1e-9)
        assert se3.rotation_angle(R) == pytest.approx(angle, abs=1e-7)


def test_orthonormalise_returns_a_rotation_near_the_input():
    rng = np.random.default_rng(4)
    R = se3.R_from_axis_angle([0.3, -0.5, 1.1])
    noisy = R + rng.uniform(-1e-4, 1e-4, (3, 3))
    Ro = se3.orthonormalise(noisy)
    np.testing.assert_allclose(Ro.T @ Ro, np.eye(3), atol=1e-12)
    assert np.linalg.det(Ro) == pytest.approx(1.0)
    assert se3.rotation_angle(Ro.T @ R) < 3e-4


def test_paper_matrices_are_accepted_after_reorthonormalisation():
    for R in (PAPER_R_BASE_ETH, PAPER_R_ROBOT_EIH):
        Ro = se3.orthonormalise(np.array(R))
        assert se3.rotation_error(Ro) < 1e-12
        assert np.max(np.abs(Ro - R)) < 0.03


def test_non_rotations_are_refused():
    with pytest.raises(se3.NotARotationError, match="det"):
        se3.orthonormalise(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(se3.NotARotationError, match="not a rotation"):
        se3.orthonormalise(np.array([[1.0, 0.2, 0], [0, 1, 0], [0, 0, 1]]))
    with pytest.raises(se3.NotARotationError, match="last row"):
        se3.orthonormalise_T(np.vstack([np.eye(4)[:3], [0, 0, 1, 1]]))


def test_shape_errors_name_the_argument():
    with pytest.raises(ValueError, match=r"T must have shape \(4, 4\)"):
        se3.invert(np.eye(3))


def test_pose_difference():
    T_a = se3.make_T(np.eye(3), [0, 0, 0])
    T_b = se3.make_T(se3.Rx(0.25), [3, 4, 0])
    d, a = se3.pose_difference(T_a, T_b)
    assert d == pytest.approx(5.0) and a == pytest.approx(0.25)


def test_rpy_keeps_precision_next_to_gimbal_lock():
    rpy = [0.3, np.pi / 2 - 1e-8, -0.2]
    assert se3.rpy_from_R(se3.R_from_rpy(rpy))[1] == pytest.approx(rpy[1], abs=1e-13)


def test_as_array_refuses_what_numpy_would_quietly_convert():
    for bad in ([True, 2.0, 3.0], ["1", 2.0, 3.0], [10**400, 0, 0]):
        with pytest.raises(ValueError, match="must be numbers"):
            se3.as_array("v", bad, (3,))
    np.testing.assert_array_equal(se3.as_array("v", [1, 2, 3.5], (3,)), [1.0, 2.0, 3.5])
