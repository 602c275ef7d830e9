"""The running belt (mixline.belt): poses carried along it, its motion, the encoder."""

import numpy as np
import pytest

from mixline import se3
from mixline.belt import BeltMotion, Encoder, carry, image_motion_px
from mixline.camera import Camera
from mixline.cell import Cell

CELL = Cell.load()


def test_a_pose_is_carried_along_the_belts_x_and_back():
    T = se3.make_T(se3.R_from_rpy(np.radians([20, 5, -3])), [800.0, 40.0, 530.0])
    moved = carry(T, CELL.T_base_belt, 125.0)
    # Independently: in the belt frame the pose moves by (125, 0, 0).
    T_belt = se3.compose(se3.invert(CELL.T_base_belt), T)
    expected = se3.compose(CELL.T_base_belt, se3.translation([125.0, 0.0, 0.0]), T_belt)
    np.testing.assert_allclose(moved, expected, atol=1e-9)
    np.testing.assert_allclose(moved[:3, :3], T[:3, :3], atol=1e-12)  # no turn
    np.testing.assert_allclose(carry(moved, CELL.T_base_belt, -125.0), T, atol=1e-9)


def test_the_belt_runs_at_its_speed_on_average_with_its_ripple():
    belt = BeltMotion(200.0, ripple=0.05, ripple_hz=2.0, phase_rad=0.7)
    # Over whole ripple periods the travel is the nominal speed's.
    assert belt.position_mm(1.5) - belt.position_mm(0.5) == pytest.approx(200.0, abs=1e-9)
    t = np.linspace(0, 1, 20001)
    speed = np.gradient([belt.position_mm(x) for x in t], t)
    assert speed.max() == pytest.approx(210.0, rel=1e-3) and speed.min() == pytest.approx(
        190.0, rel=1e-3
    )
    assert BeltMotion(150.0).position_mm(2.0) == 300.0


def test_the_encoder_counts_whole_steps_with_its_scale_error():
    enc = Encoder(0.05)
    assert enc.reading_mm(12.3449) == pytest.approx(12.30)  # 246 whole counts
    assert enc.reading_mm(-0.01) == pytest.approx(-0.05)  # floor, also backwards
    scaled = Encoder(0.05, scale_error=1e-3)
    assert scaled.reading_mm(1000.0) == pytest.approx(1001.0)
    with pytest.raises(ValueError, match="mm_per_count"):
        Encoder(0.0)


def test_a_point_moving_along_the_belt_moves_in_the_image_as_the_pinhole_says():
    camera = Camera(
        1000, 800, np.array([[1200.0, 0, 500], [0, 1200.0, 400], [0, 0, 1]]), np.zeros(5)
    )
    # Looking straight down; the belt's x is the camera's x.
    T_eth_belt = se3.make_T(se3.Rx(np.pi), [0.0, 0.0, 1500.0])
    du, dv = image_motion_px(camera, T_eth_belt, np.array([30.0, -20.0, 1000.0]), 0.5)
    assert du == pytest.approx(1200.0 * 0.5 / 1000.0) and dv == pytest.approx(0.0, abs=1e-12)
