import numpy as np
import pytest

from mixline import se3
from mixline.cell import (
    T_belt_object_on_belt,
    T_eih_object,
    footprint_in_area,
    gripper_pose,
    product_targets,
    reach_map,
)


def T_eth_object_on_belt(cell, product, xy_mm, yaw_deg):
    T_belt_object = T_belt_object_on_belt(product, xy_mm, np.radians(yaw_deg))
    return se3.compose(se3.invert(cell.T_base_eth), cell.T_base_belt, T_belt_object)


def test_chain_closes_both_ways(cell, catalogue):
    rng = np.random.default_rng(11)
    for product in catalogue.products:
        for target in product.targets:
            T_eth_object = T_eth_object_on_belt(
                cell, product, rng.uniform(-100, 100, 2), rng.uniform(0, 360)
            )
            T_object_target, T_eih_target = target.T_object_target.T, target.T_eih_target.T
            T_base_robot = gripper_pose(
                cell.T_base_eth, T_eth_object, T_object_target, T_eih_target, cell.T_robot_eih
            )
            via_robot = se3.compose(T_base_robot, cell.T_robot_eih, T_eih_target)
            via_camera = se3.compose(cell.T_base_eth, T_eth_object, T_object_target)
            np.testing.assert_allclose(via_robot, via_camera, atol=1e-9)
            # and back: the target seen from the inspection camera is the preset
            T_eih_target_back = se3.compose(
                se3.invert(cell.T_robot_eih), se3.invert(T_base_robot), via_camera
            )
            np.testing.assert_allclose(T_eih_target_back, T_eih_target, atol=1e-9)


def test_T_eih_object_of_the_paper_label():
    # Label at (560, 0, -95) on the front plate, camera 270 mm in front of it, turned
    # 180 deg about its axis. The object's origin (the top plate's front-left corner) is
    # 560 mm to the label's left and 95 mm above it: left is the camera's +x once turned,
    # up is its +y (image down), and the front plate lies 270 mm deep.
    T_object_target = np.array([[1, 0, 0, 560], [0, 0, 1, 0], [0, -1, 0, -95], [0, 0, 0, 1.0]])
    T_eih_target = np.array([[-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 1, 270], [0, 0, 0, 1.0]])
    T = T_eih_object(T_eih_target, T_object_target)
    np.testing.assert_allclose(T[:3, 3], [560, 95, 270], atol=1e-12)


def test_paper_unit_under_the_camera_front_label_is_reachable_and_in_view(cell, catalogue):
    product = catalogue.get("compact-700")
    for yaw_deg in (0, 30, 270, 330):
        T_eth_object = T_eth_object_on_belt(cell, product, [0.0, 0.0], yaw_deg)
        label = next(
            s for s in product_targets(cell, product, T_eth_object) if s.name == "front-label"
        )
        assert label.reachable, label.reason
        # Where the arm really puts the inspection camera, through FK of the IK joints:
        T_base_eih = se3.compose(cell.robot.fk(label.joints_rad), cell.T_robot_eih)
        T_base_label = se3.compose(
            cell.T_base_eth, T_eth_object, product.target("front-label").T_object_target.T
        )
        label_in_eih = se3.transform_points(se3.invert(T_base_eih), T_base_label[:3, 3][None])[0]
        np.testing.assert_allclose(
            label_in_eih, [0.0, 0.0, 270.0], atol=1e-6
        )  # on the optical axis
        uv = cell.inspection.project(label_in_eih[None])
        np.testing.assert_allclose(uv, cell.inspection.K[:2, 2][None], atol=1e-6)


def test_unit_stands_on_the_belt():
    class P:
        width_mm, depth_mm, height_mm = 700.0, 300.0, 530.0
        top_plate_corners_mm = np.array([[0, 300, 0], [700, 300, 0], [700, 0, 0], [0, 0, 0.0]])

    T = T_belt_object_on_belt(P, [100.0, -50.0], np.pi / 2)
    # Top-plate centre above (100, -50); turned 90 deg: the unit's x runs along the belt's y.
    centre = se3.transform_points(T, np.array([[350.0, 150.0, 0.0]]))[0]
    np.testing.assert_allclose(centre, [100, -50, 530], atol=1e-9)
    bottom_left_floor = se3.transform_points(T, np.array([[0.0, 0.0, -530.0]]))[0]
    np.testing.assert_allclose(bottom_left_floor, [100 + 150, -50 - 350, 0], atol=1e-9)
    assert footprint_in_area(P, T, np.array([[-200, 400], [-400, 300]]))
    assert not footprint_in_area(P, T, np.array([[-200, 400], [-399, 300]]))


def test_guidance_camera_sees_every_unit_anywhere_on_the_usable_area(cell, catalogue):
    """The whole unit (its bounding box) stays in the image for every type, yaw and
    position that keeps its footprint inside the usable area."""
    (x0, x1), (y0, y1) = cell.usable_area_mm
    rng = np.random.default_rng(5)
    for product in catalogue.products:
        checked = 0
        for yaw_deg in np.arange(0, 360, 7.5):
            T0 = T_belt_object_on_belt(product, [0.0, 0.0], np.radians(yaw_deg))
            xy = se3.transform_points(T0, product.top_plate_corners_mm)[:, :2]
            lo, hi = np.array([x0, y0]) - xy.min(0), np.array([x1, y1]) - xy.max(0)
            assert np.all(lo <= hi), f"{product.name} does not fit the area at yaw {yaw_deg}"
            # the extreme positions (corners of the feasible box) and a few inside
            offsets = [[a, b] for a in (lo[0], hi[0]) for b in (lo[1], hi[1])]
            offsets += list(rng.uniform(lo, hi, (4, 2)))
            for off in offsets:
                T_eth_object = T_eth_object_on_belt(cell, product, off, yaw_deg)
                assert footprint_in_area(
                    product,
                    T_belt_object_on_belt(product, off, np.radians(yaw_deg)),
                    cell.usable_area_mm,
                )
                uv = cell.guidance.project(
                    se3.transform_points(T_eth_object, product.box_corners_mm)
                )
                assert np.all(cell.guidance.in_image(uv, margin_px=10)), (
                    product.name,
                    yaw_deg,
                    off,
                )
                checked += 1
        assert checked >= 48 * 8


def test_targets_are_solved_in_turn_with_reasons_when_unreachable(cell, catalogue):
    product = catalogue.get("compact-700")
    # Front facing the robot (yaw 180): the camera would have to sit inside the robot's
    # own footprint, 300 mm from its axis, which the joint limits do not allow.
    sols = product_targets(cell, product, T_eth_object_on_belt(cell, product, [0, 0], 180))
    label = sols[0]
    assert label.name == "front-label" and not label.reachable
    assert label.joints_rad is None and "joint limits" in label.reason
    assert sols[1].reachable


@pytest.mark.parametrize("name", ["compact-700", "standard-780", "medium-860", "large-955"])
def test_every_target_is_reachable_for_some_yaw(cell, catalogue, name):
    product = catalogue.get(name)
    reachable = {t: False for t in product.target_names}
    for yaw in range(0, 360, 15):
        for s in product_targets(cell, product, T_eth_object_on_belt(cell, product, [0, 0], yaw)):
            reachable[s.name] |= s.reachable
    assert all(reachable.values()), reachable


def test_the_reach_map_counts_placements_that_fit_and_targets_the_arm_reaches(cell, catalogue):
    from dataclasses import replace

    product = catalogue.get("compact-700")
    yaws = np.radians([0.0, 90.0, 180.0])
    # One centre per axis: the area's middle, where a 700 x 285 mm unit fits either way
    # round in the 1300 x 1100 mm area.
    placements, reached = reach_map(cell, product, yaws, grid=1)
    assert placements.tolist() == [1, 1, 1]
    direct = [
        [
            s.reachable
            for s in product_targets(cell, product, T_eth_object_on_belt(cell, product, [0, 0], y))
        ]
        for y in (0, 90, 180)
    ]
    assert reached.tolist() == np.array(direct, int).tolist()
    assert reached[2, 0] == 0  # the label at yaw 180 (the test above)
    # The belt 3 m further away than the arm's reach: every placement, no target.
    far = replace(cell, T_base_belt=se3.compose(se3.translation([3000.0, 0, 0]), cell.T_base_belt))
    p_far, r_far = reach_map(far, product, yaws, grid=3)
    assert p_far.sum() > 0 and r_far.sum() == 0
    # Joints free to turn all the way: at least as much reached, never less.
    free = np.tile(np.radians([-359.0, 359.0]), (6, 1))
    loose = replace(cell, robot=replace(cell.robot, joint_limits_rad=free))
    p3, r3 = reach_map(cell, product, yaws, grid=3)
    p_loose, r_loose = reach_map(loose, product, yaws, grid=3)
    assert (p_loose == p3).all() and (r_loose >= r3).all() and r_loose.sum() > r3.sum()
