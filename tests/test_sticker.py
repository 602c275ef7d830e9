"""The circle-and-axes sticker's pose from an image of it (inference.sticker)."""

import cv2
import numpy as np
import pytest

from data_synth.textures import sticker
from inference.sticker import StickerError, ellipse_conic, line_meets_conic, sticker_pose
from mixline import se3
from mixline.cell import Cell

CAMERA = Cell.load().inspection
SIDE_MM = 40.0


def _image(T_cam_sticker, size_px=400):
    """The 40 mm sticker at T_cam_sticker, seen by the inspection camera without
    distortion (a homography of its texture), on a grey face."""
    texture = sticker(size_px).astype(np.float32) / 255.0
    mm_per_px = SIDE_MM / size_px
    # Texture pixel (col, row) -> sticker (x, y) mm: the centre of the square at 0.
    S = np.array([[mm_per_px, 0, -SIDE_MM / 2], [0, mm_per_px, -SIDE_MM / 2], [0, 0, 1]])
    R, t = T_cam_sticker[:3, :3], T_cam_sticker[:3, 3]
    H = CAMERA.K @ np.column_stack([R[:, 0], R[:, 1], t]) @ S
    size = (CAMERA.width_px, CAMERA.height_px)
    face = np.full((size[1], size[0], 3), 0.6, np.float32)
    warped = cv2.warpPerspective(texture, H, size, flags=cv2.INTER_AREA)
    mask = cv2.warpPerspective(np.ones(texture.shape[:2], np.float32), H, size)
    return face * (1 - mask[..., None]) + warped * mask[..., None]


@pytest.mark.parametrize("rpy_deg", [(0, 0, 0), (10, 4, -3), (-30, -6, 5), (45, 0, 8)])
def test_the_stickers_pose_is_recovered_from_its_image(rpy_deg):
    """What a 15 mm circle seen from 270 mm resolves, on a clean image: its place across
    the view to hundredths of a mm and its turn about the view to hundredths of a
    degree; its distance to a few tenths of a mm, and its tilt to under a degree (a
    circle seen head-on hardly changes its shape as it tilts)."""
    T = se3.make_T(se3.R_from_rpy(np.radians(rpy_deg)), [3.0, -2.0, 270.0])
    found = sticker_pose(_image(T), CAMERA.K, np.zeros(5))
    dt = found[:3, 3] - T[:3, 3]
    turn = np.degrees(cv2.Rodrigues(found[:3, :3] @ T[:3, :3].T)[0].ravel())  # camera frame
    assert np.all(np.abs(dt[:2]) < 0.05) and abs(dt[2]) < 0.3, dt
    assert abs(turn[2]) < 0.05 and np.linalg.norm(turn[:2]) < 1.0, turn


def test_no_sticker_is_said_so():
    with pytest.raises(StickerError, match="no sticker"):
        sticker_pose(np.full((200, 300, 3), 0.5), CAMERA.K, np.zeros(5))


def test_a_line_meets_an_ellipse_where_worked_out_by_hand():
    # The ellipse x^2 / 4 + y^2 = 1 about (10, 5), turned by 0; the line y = 5 through
    # its centre meets it at x = 10 -+ 2.
    C = ellipse_conic(((10.0, 5.0), (4.0, 2.0), 0.0))
    t = line_meets_conic(C, np.array([0.0, 5.0]), np.array([1.0, 0.0]))
    np.testing.assert_allclose(t, [8.0, 12.0], atol=1e-9)
    with pytest.raises(StickerError):
        line_meets_conic(C, np.array([0.0, 7.0]), np.array([1.0, 0.0]))  # above it
