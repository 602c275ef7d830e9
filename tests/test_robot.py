from dataclasses import replace

import numpy as np
import pytest

from mixline import se3
from mixline.robot import Robot, UnsupportedArmError, dh_link

# cell.md's D-H table by hand: at q = 0 the arm stands with the upper arm vertical and
# the forearm and wrist level along the base's x.
A1, A2, A3, D1, D4, D6 = 149.7985, 860.4977, 149.5159, 450.1373, 790.0969, 140.7968


def test_fk_at_zero_is_the_flange_position_of_cell_md(cell):
    T = cell.robot.fk(np.zeros(6))
    np.testing.assert_allclose(T[:3, 3], [1080.692, 0.0, 1460.151], atol=1e-3)
    np.testing.assert_allclose(T[:3, 3], [A1 + D4 + D6, 0.0, D1 + A2 + A3], atol=1e-9)
    # Flange z (approach) points along the base x; the wrist is level.
    np.testing.assert_allclose(T[:3, 2], [1, 0, 0], atol=1e-12)


def test_fk_turning_joint_1_turns_the_flange_about_the_base_z(cell):
    T = cell.robot.fk(np.radians([90, 0, 0, 0, 0, 0]))
    np.testing.assert_allclose(T[:3, 3], [0.0, A1 + D4 + D6, D1 + A2 + A3], atol=1e-9)


def test_fk_leaning_the_upper_arm_forward_by_90_deg(cell):
    # q2 = -90 deg lays the upper arm along +x; the forearm then points down (-z).
    T = cell.robot.fk(np.radians([0, -90, 0, 0, 0, 0]))
    np.testing.assert_allclose(T[:3, 3], [A1 + A2 + A3, 0.0, D1 - D4 - D6], atol=1e-9)


def test_dh_link_is_rz_tz_tx_rx():
    T = dh_link(0.3, 10.0, 0.7, 20.0)
    expected = se3.compose(
        se3.make_T(se3.Rz(0.3), [0, 0, 0]),
        se3.translation([0, 0, 10]),
        se3.translation([20, 0, 0]),
        se3.make_T(se3.Rx(0.7), [0, 0, 0]),
    )
    np.testing.assert_allclose(T, expected, atol=1e-12)


def random_joints(robot: Robot, rng, n: int) -> np.ndarray:
    lo, hi = robot.joint_limits_rad.T
    return rng.uniform(lo, hi, (n, 6))


def test_fk_of_ik_reproduces_poses_across_the_workspace(cell):
    robot = cell.robot
    rng = np.random.default_rng(7)
    for q in random_joints(robot, rng, 300):
        T = robot.fk(q)
        result = robot.ik(T)
        assert result.reachable, result.reason
        dist, angle = se3.pose_difference(robot.fk(result.joints_rad), T)
        assert dist < 1e-6 and angle < 1e-6
        assert robot.within_limits(result.joints_rad)


def test_ik_returns_the_solution_closest_to_the_seed(cell):
    robot = cell.robot
    rng = np.random.default_rng(8)
    for q in random_joints(robot, rng, 100):
        # Seeded at the posture itself, the closest of the (up to 8) solutions is that posture.
        result = robot.ik(robot.fk(q), seed_rad=q)
        np.testing.assert_allclose(result.joints_rad, q, atol=1e-7)


def test_ik_takes_another_branch_when_seeded_there(cell):
    robot = cell.robot
    q = np.radians([20, -30, 10, -40, 50, 60])
    flipped_wrist = q + np.radians([0, 0, 0, 180, -100, 180])  # (q4 + pi, -q5, q6 + pi)
    np.testing.assert_allclose(robot.fk(flipped_wrist), robot.fk(q), atol=1e-9)
    result = robot.ik(robot.fk(q), seed_rad=flipped_wrist)
    np.testing.assert_allclose(result.joints_rad, flipped_wrist, atol=1e-7)


def test_pose_beyond_reach_is_reported_as_such(cell):
    result = cell.robot.ik(se3.translation([3000.0, 0.0, 500.0]))
    assert not result.reachable and result.joints_rad is None
    assert "beyond the arm's reach" in result.reason


def test_pose_needing_joints_beyond_limits_names_the_joint(cell):
    # J1 limited to +/-10 deg: a pose 30 deg to the side needs J1 = 30 (or -150 reaching
    # back over the shoulder), 20 deg outside its range at best.
    limits = cell.robot.joint_limits_rad.copy()
    limits[0] = np.radians([-10, 10])
    narrow = replace(cell.robot, joint_limits_rad=limits)
    result = narrow.ik(cell.robot.fk(np.radians([30, -30, 10, 0, 40, 0])))
    assert not result.reachable and result.joints_rad is None
    assert result.reason.startswith("beyond the joint limits")
    assert result.reason.endswith("needs J1 = 30.0 deg, 20.0 deg outside [-10, 10]")


def test_joint_6_beyond_one_turn_is_used_when_the_limits_allow(cell):
    q = np.radians([10, -20, 30, 0, 40, 300])
    result = cell.robot.ik(cell.robot.fk(q), seed_rad=q)
    assert result.joints_rad[5] == pytest.approx(q[5], abs=1e-7)


def test_jacobian_matches_finite_differences(cell):
    robot = cell.robot
    q = np.radians([10, -20, 30, 40, 50, 60])
    J = robot.jacobian(q)
    h = 1e-6
    for i in range(6):
        dq = np.zeros(6)
        dq[i] = h
        T0, T1 = robot.fk(q - dq), robot.fk(q + dq)
        np.testing.assert_allclose(J[:3, i], (T1[:3, 3] - T0[:3, 3]) / (2 * h), atol=1e-4)
        w = se3.axis_angle_from_R(T1[:3, :3] @ T0[:3, :3].T) / (2 * h)
        np.testing.assert_allclose(J[3:, i], w, atol=1e-6)


def test_unsupported_arm_shape_is_refused(cell):
    r = cell.robot
    with pytest.raises(UnsupportedArmError, match="spherical wrist"):
        Robot(r.theta_offset_rad, r.d_mm, np.zeros(6), r.a_mm, r.joint_limits_rad)


def test_ik_refuses_a_matrix_that_is_not_a_pose(cell):
    T = cell.robot.fk(np.radians([10, -20, 30, 40, 50, 60]))
    scaled = T.copy()
    scaled[:3, :3] *= 1.5
    with pytest.raises(ValueError, match="not orthonormal"):
        cell.robot.ik(scaled)
    bad_row = T.copy()
    bad_row[3] = [1, 2, 3, 4]
    with pytest.raises(ValueError, match="last row"):
        cell.robot.ik(bad_row)


def test_wrist_centre_on_the_base_axis_takes_a_joint_1_within_limits(cell):
    # Wrist centre straight above the base: any J1 places it; a seed outside J1's range
    # must not make the pose look unreachable.
    robot = cell.robot
    q = np.radians([100, 60.98, -30.23, 144.87, 121.15, 81.51])
    T = robot.fk(q)
    w = T[:3, 3] - robot.d_mm[5] * T[:3, 2]
    assert np.hypot(w[0], w[1]) < 1.0  # (the posture was chosen so)
    T[:3, 3] -= [w[0], w[1], 0.0]  # exactly on the axis
    for seed_q1 in (175.0, 150.0, 100.0, -30.0):
        result = robot.ik(T, seed_rad=np.radians([seed_q1, 60, -30, 145, 121, 81]))
        assert result.reachable, (seed_q1, result.reason)
        assert max(se3.pose_difference(robot.fk(result.joints_rad), T)) < 1e-6


def test_wrist_singularity_splits_the_turn_closest_to_the_seed(cell):
    # q5 = 0: only q4 + q6 matters. Seeded at q4 = q6 = 40 deg for a pose with
    # q4 + q6 = 0, the closest split is q4 = q6 = 0 (56.6 deg away), not (40, -40) (80).
    q = np.radians([10, -20, 30, 0, 0, 0])
    result = cell.robot.ik(cell.robot.fk(q), seed_rad=np.radians([10, -20, 30, 40, 0, 40]))
    np.testing.assert_allclose(np.degrees(result.joints_rad), [10, -20, 30, 0, 0, 0], atol=1e-6)


def test_at_the_wrist_singularity_no_solution_is_further_from_the_seed_than_the_posture(cell):
    # q5 at (or 1e-10 from) 0 with random seeds: the posture itself is one valid answer,
    # so the answer returned is at most as far from the seed.
    robot = cell.robot
    lo, hi = robot.joint_limits_rad.T
    rng = np.random.default_rng(12)
    for i in range(200):
        q = rng.uniform(lo, hi)
        q[4] = (0.0, 1e-10)[i % 2]
        seed = rng.uniform(lo, hi)
        result = robot.ik(robot.fk(q), seed_rad=seed)
        assert result.reachable
        assert max(se3.pose_difference(robot.fk(result.joints_rad), robot.fk(q))) < 1e-6
        own = robot._nearest_within_limits(q, seed)
        assert np.linalg.norm(result.joints_rad - seed) <= np.linalg.norm(own - seed) + 1e-6
