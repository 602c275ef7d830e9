"""The belt seen from above (inference.topview)."""

import cv2
import numpy as np
import pytest

from inference.topview import TopGrid, merge, plane_homography, rectify, view_offset_mm
from mixline import se3
from mixline.camera import Camera, undistort_pixels
from mixline.cell import Cell

CELL = Cell.load()
T_ETH_BELT = se3.compose(se3.invert(CELL.T_base_eth), CELL.T_base_belt)


def test_the_homography_is_the_pinhole_projection_of_the_plane():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-600, 600, (20, 2))
    H = plane_homography(CELL.guidance.K, T_ETH_BELT, 530.0)
    uvw = np.column_stack([xy, np.ones(20)]) @ H.T
    pinhole = Camera(CELL.guidance.width_px, CELL.guidance.height_px, CELL.guidance.K, np.zeros(5))
    xyz = se3.transform_points(T_ETH_BELT, np.column_stack([xy, np.full(20, 530.0)]))
    np.testing.assert_allclose(uvw[:, :2] / uvw[:, 2:], pinhole.project(xyz), atol=1e-6)


def test_a_mark_on_the_belt_lands_where_the_grid_puts_it():
    """A spot drawn where the real (distorted) camera sees a belt point, at a product's
    top-plate height, is in the top view at that point."""
    camera = CELL.guidance
    grid = TopGrid(np.array([[-650.0, 650.0], [-550.0, 550.0]]), 2.0)
    for point, height in (([400.0, -300.0], 530.0), ([-550.0, 450.0], 0.0)):
        uv = camera.project(se3.transform_points(T_ETH_BELT, np.array([[*point, height]])))[0]
        image = np.zeros((camera.height_px, camera.width_px), np.uint8)
        cv2.circle(image, tuple(int(c) for c in np.round(uv)), 4, 255, -1)
        top, mask = rectify(image, camera, T_ETH_BELT, grid, height)
        assert top.shape == mask.shape == grid.shape == (550, 650)
        blurred = cv2.GaussianBlur(top.astype(np.float32), (0, 0), 1.5)
        row, col = np.unravel_index(np.argmax(blurred), blurred.shape)
        np.testing.assert_allclose([col, row], grid.pixel([point])[0], atol=1.0)
        assert mask[row, col]


def test_rectify_refuses_an_image_of_another_size():
    grid = TopGrid(np.array([[0.0, 10.0], [0.0, 10.0]]), 1.0)
    with pytest.raises(ValueError, match="the camera 2592 x 1944"):
        rectify(np.zeros((10, 10), np.uint8), CELL.guidance, T_ETH_BELT, grid)
    with pytest.raises(ValueError, match="res_mm"):
        TopGrid(np.array([[0.0, 10.0], [0.0, 10.0]]), 0.0)


def test_merged_views_blend_where_both_see_and_keep_each_alone_elsewhere():
    a, b = np.full((10, 30), 100, np.uint8), np.full((10, 30), 200, np.uint8)
    ma, mb = np.zeros((10, 30), bool), np.zeros((10, 30), bool)
    ma[:, :20], mb[:, 10:28] = True, True
    out = merge([(a, ma), (b, mb)], feather_px=50)
    assert out[5, 2] == 100 and out[5, 25] == 200 and out[5, 29] == 0
    assert 100 < out[5, 15] < 200  # both: between, by how deep in each field


def _camera_view(texture, grid, camera, T_eth_belt):
    """What a camera without distortion sees of a textured belt plane (z = 0)."""
    v, u = np.mgrid[: camera.height_px, : camera.width_px]
    rays = np.column_stack([u.ravel(), v.ravel(), np.ones(u.size)]) @ np.linalg.inv(camera.K).T
    T_belt_eth = se3.invert(T_eth_belt)
    d, o = rays @ T_belt_eth[:3, :3].T, T_belt_eth[:3, 3]
    xy = o[:2] + (-o[2] / d[:, 2])[:, None] * d[:, :2]
    cr = grid.pixel(xy).astype(np.float32).reshape(camera.height_px, camera.width_px, 2)
    return cv2.remap(texture, cr[..., 0], cr[..., 1], cv2.INTER_LINEAR)


def test_two_cameras_agree_on_the_belt_unless_one_is_miscalibrated():
    rng = np.random.default_rng(3)
    grid = TopGrid(np.array([[-600.0, 600.0], [-300.0, 300.0]]), 2.0)
    texture = cv2.GaussianBlur(rng.uniform(0, 255, grid.shape).astype(np.float32), (0, 0), 2)
    texture = cv2.normalize(texture, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    camera = Camera(640, 480, K, np.zeros(5))
    down = se3.Rx(np.pi)  # looking down at the belt

    def pose(x):  # T_eth_belt of a camera 1 m above belt point (x, 0)
        return se3.invert(se3.make_T(down, [x, 0.0, 1000.0]))

    T_a, T_b = pose(-250.0), pose(250.0)
    views = [rectify(_camera_view(texture, grid, camera, T), camera, T, grid) for T in (T_a, T_b)]
    offset, overlap = view_offset_mm(*views[0], *views[1], grid)
    assert overlap > 5000 and np.all(np.abs(offset) < 0.3)
    # Camera b believed 3 mm further along x than it is: its view of the belt lands 3 mm on.
    wrong = rectify(_camera_view(texture, grid, camera, T_b), camera, pose(253.0), grid)
    offset, _ = view_offset_mm(*views[0], *wrong, grid)
    np.testing.assert_allclose(offset, [3.0, 0.0], atol=0.4)


def test_the_topview_command_merges_the_cameras_and_checks_them(tmp_path, capsys):
    """Two guidance images of a textured belt plane, each drawn through its own camera
    model: the merged view is written, and the cameras agree where they overlap."""
    import json

    from mixline.cli import main
    from mixline.config import CONFIG_DIR

    wide = Cell.load(CONFIG_DIR / "cell_wide.yaml")
    rng = np.random.default_rng(5)
    grid = TopGrid(np.array([[-900.0, 900.0], [-1300.0, 1300.0]]), 2.0)
    texture = cv2.GaussianBlur(rng.uniform(0, 255, grid.shape).astype(np.float32), (0, 0), 3)
    texture = cv2.normalize(texture, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    args = []
    for v in wide.views:
        # Each camera pixel's belt point (undistorted, on z = 0), looked up in the texture.
        cam = v.camera
        T_eth_belt = se3.compose(se3.invert(v.T_base_eth), wide.T_base_belt)
        vv, uu = np.mgrid[0 : cam.height_px : 4, 0 : cam.width_px : 4]
        uv = np.column_stack([uu.ravel(), vv.ravel()]).astype(float)
        ideal = undistort_pixels(uv, cam.K, cam.dist)
        rays = np.column_stack([ideal, np.ones(len(ideal))]) @ np.linalg.inv(cam.K).T
        T_belt_eth = se3.invert(T_eth_belt)
        d, o = rays @ T_belt_eth[:3, :3].T, T_belt_eth[:3, 3]
        xy = o[:2] + (-o[2] / d[:, 2])[:, None] * d[:, :2]
        cr = grid.pixel(xy).astype(np.float32).reshape(*uu.shape, 2)
        small = cv2.remap(texture, cr[..., 0], cr[..., 1], cv2.INTER_LINEAR)
        image = cv2.resize(small, (cam.width_px, cam.height_px), interpolation=cv2.INTER_LINEAR)
        path = tmp_path / f"{v.name}.png"
        cv2.imwrite(str(path), image)
        args += ["--image", f"{v.name}={path}"]
    out = tmp_path / "top.png"
    cell = str(CONFIG_DIR / "cell_wide.yaml")
    assert main(["--cell", cell, "topview", *args, "--out", str(out), "--mm-per-px", "4"]) == 0
    result = json.loads(capsys.readouterr().out)
    offset = result["offsets"]["guidance_2 vs guidance"]
    assert offset["overlap_px"] > 1000
    # Resized from a quarter-resolution drawing: agreed to a few mm, not to the pixel.
    assert abs(offset["dx_mm"]) < 4 and abs(offset["dy_mm"]) < 4
    margin = np.array([[-150.0, 150.0]])  # the command's belt around the usable area
    assert cv2.imread(str(out)).shape[:2] == TopGrid(wide.usable_area_mm + margin, 4).shape
    assert main(["--cell", cell, "topview", "--image", f"guidance_5={out}", "--out", str(out)]) == 2


def test_the_located_top_view_takes_colour_and_16_bit_images_as_their_grey():
    from inference.topview import located_top_view
    from mixline.config import CONFIG_DIR, load_catalogue

    wide = Cell.load(CONFIG_DIR / "cell_wide.yaml")
    product = load_catalogue().get("compact-700")
    rng = np.random.default_rng(4)
    grey = {v.name: rng.integers(0, 256, (486, 648), dtype=np.uint8) for v in wide.views}
    want = located_top_view(wide, grey, product, None).picture
    for kind in (
        {n: cv2.merge([g, g, g]) for n, g in grey.items()},  # BGR
        {n: g.astype(np.uint16) * 257 for n, g in grey.items()},  # 16 bit, full scale
    ):
        np.testing.assert_array_equal(located_top_view(wide, kind, product, None).picture, want)
