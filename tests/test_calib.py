"""Calibration: board specs and detection, pose files, eye-in-hand (calib/)."""

import os
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from calib.boards import BoardSpecError, detect, parse_board
from calib.handeye import HandEyeError, board_pose, check_stations, eye_in_hand
from calib.poses import PoseFileError, read_intrinsics, read_poses
from mixline import se3

#: The shared test data (../shared/data beside the repository; MIXLINE_SHARED_DATA
#: names it elsewhere, a clone in another folder for instance).
SHARED = Path(
    os.environ.get("MIXLINE_SHARED_DATA", Path(__file__).resolve().parents[2] / "shared" / "data")
)
VISP = SHARED / "visp_eye_in_hand"
NEEDS_VISP = pytest.mark.skipif(not VISP.is_dir(), reason=f"needs {VISP}")
K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])


def test_board_specs_and_their_points():
    b = parse_board("chessboard:9x6:0.0236m")
    assert (b.kind, b.cols, b.rows) == ("chessboard", 9, 6)
    assert b.square_mm == pytest.approx(23.6) and b.spec == "chessboard:9x6:23.6mm"
    pts = b.object_points()
    assert pts.shape == (54, 3)
    np.testing.assert_allclose(
        pts[[0, 1, 9, 53]], [[0, 0, 0], [23.6, 0, 0], [0, 23.6, 0], [188.8, 118.0, 0]]
    )
    grid = parse_board("circles:4x3:10mm:asymmetric").object_points()
    # Rows offset by half a pitch in turn: x = (2 j + i mod 2) s, y = i s.
    np.testing.assert_allclose(
        grid[[0, 1, 4, 5, 8]][:, :2], [[0, 0], [20, 0], [10, 10], [30, 10], [0, 20]]
    )
    c = parse_board("charuco:7x5:30mm:22mm:DICT_5X5_100")
    assert c.object_points().shape == (24, 3)  # (7 - 1) x (5 - 1) inner corners
    for bad, match in [
        ("chess:9x6:20mm", "expected chessboard"),
        ("chessboard:9by6:20mm", "not COLSxROWS"),
        ("chessboard:9x6:20", "not a length"),
        ("chessboard:1x6:20mm", "at least 2x2"),
        ("charuco:7x5:30mm:40mm:DICT_5X5_100", "smaller than the square"),
        ("charuco:7x5:30mm:22mm:DICT_9X9_1", "not an ArUco dictionary"),
        ("circles:4x11:20mm:hexagonal", "'asymmetric' or nothing"),
    ]:
        with pytest.raises(BoardSpecError, match=match):
            parse_board(bad)


def _chessboard_image(board, T_cam_board, size=(640, 480), ppm=6.0):
    """The board (a white margin one square wide; a white square diagonally beyond the
    first corner) drawn through K by a homography from a texture of ppm pixels per mm;
    (image, the true corners' pixels)."""
    s = board.square_mm
    w_mm, h_mm = (board.cols + 3) * s, (board.rows + 3) * s
    u, v = np.meshgrid(np.arange(int(w_mm * ppm)), np.arange(int(h_mm * ppm)))
    x, y = (u + 0.5) / ppm - 2 * s, (v + 0.5) / ppm - 2 * s  # board mm
    square = (np.floor(x / s) + np.floor(y / s)).astype(int) % 2
    inside = (x > -s) & (x < board.cols * s) & (y > -s) & (y < board.rows * s)
    texture = np.where(inside & (square == 1), 30, 225).astype(np.uint8)  # white beyond 0
    to_board = np.array(
        [[1 / ppm, 0, 0.5 / ppm - 2 * s], [0, 1 / ppm, 0.5 / ppm - 2 * s], [0, 0, 1]]
    )
    H = K @ np.column_stack([T_cam_board[:3, 0], T_cam_board[:3, 1], T_cam_board[:3, 3]]) @ to_board
    image = cv2.warpPerspective(texture, H, size, flags=cv2.INTER_AREA, borderValue=225)
    xyz = se3.transform_points(T_cam_board, board.object_points())
    return image, xyz[:, :2] / xyz[:, 2:] * K[0, 0] + K[:2, 2]


def test_a_chessboard_is_found_to_a_tenth_of_a_pixel_and_its_pose_recovered():
    board = parse_board("chessboard:9x6:20mm")
    # Seen from the front: the board's z (into it) points away from the camera.
    T = se3.make_T(se3.R_from_rpy(np.radians([10.0, 15.0, -10.0])), [-80.0, -50.0, 420.0])
    image, truth = _chessboard_image(board, T)
    found = detect(image, board)
    assert found is not None
    np.testing.assert_allclose(found.uv_px, truth, atol=0.1)
    d_mm, a_rad = se3.pose_difference(board_pose(found, K, np.zeros(5)), T)
    assert d_mm < 0.5 and np.degrees(a_rad) < 0.1
    assert detect(np.full((480, 640), 128, np.uint8), board) is None
    # Turned by 180 deg about its centre, the board still starts at the corner with the
    # white square beyond it: the physical corner, whichever way it lies.
    centre = np.array([4 * 20.0, 2.5 * 20.0, 0.0])
    turn = se3.compose(
        se3.translation(centre), se3.make_T(se3.Rz(np.pi), [0, 0, 0]), se3.translation(-centre)
    )
    image, truth = _chessboard_image(board, T @ turn)
    np.testing.assert_allclose(detect(image, board).uv_px, truth, atol=0.1)
    assert not board.symmetric and parse_board("chessboard:9x7:20mm").symmetric


def test_pose_files_in_mm_or_m_as_matrices_or_vectors(tmp_path):
    f = tmp_path / "poses.yaml"
    f.write_text(
        "units: m\nposes:\n"
        "  - [[1, 0, 0, 0.4], [0, 1, 0, 0], [0, 0, 1, 0.6], [0, 0, 0, 1]]\n"
        "  - [0.4, 0.0, 0.6, 0.0, 0.0, 1.5707963267948966]\n"
    )
    poses, numbers = read_poses(f)
    assert numbers is None
    np.testing.assert_allclose(poses[0][:3, 3], [400, 0, 600])
    np.testing.assert_allclose(poses[1][:3, :3], se3.Rz(np.pi / 2), atol=1e-12)
    (tmp_path / "bad.json").write_text('{"poses": [[1, 2, 3, 4, 5, 6]]}')
    with pytest.raises(PoseFileError, match="state the units"):
        read_poses(tmp_path / "bad.json")
    (tmp_path / "bad.yaml").write_text("units: mm\nposes:\n  - [1, 2, 3]\n")
    with pytest.raises(PoseFileError, match=r"poses\[0\]: a pose is a 4x4 matrix"):
        read_poses(tmp_path / "bad.yaml")
    with pytest.raises(PoseFileError, match="no file matches"):
        read_poses(tmp_path / "none_*.yaml")


@NEEDS_VISP
def test_visp_poses_and_camera_are_read_as_they_are():
    poses, numbers = read_poses(VISP / "franka_pose_rPe_*.yaml")
    assert numbers == list(range(1, 9))
    # franka_pose_rPe_1.yaml: 0.335091 -0.0321497 0.30857 m, theta-u -3.01226 0.0236777 -0.451343
    np.testing.assert_allclose(poses[0][:3, 3], [335.091, -32.1497, 308.57])
    np.testing.assert_allclose(
        se3.axis_angle_from_R(poses[0][:3, :3]), [-3.01226, 0.0236777, -0.451343], atol=1e-6
    )
    K_visp, dist, size = read_intrinsics(VISP / "franka_camera.xml")
    np.testing.assert_allclose(
        K_visp[[0, 1, 0, 1], [0, 1, 2, 2]],
        [607.5931396484375, 607.574951171875, 323.46282958984375, 243.25529479980469],
    )
    assert size == (640, 480) and np.all(dist == 0)


def _stations(n=8, seed=0):
    """Exact stations round a board: flange poses, the board seen from each."""
    rng = np.random.default_rng(seed)
    T_robot_eih = se3.make_T(se3.R_from_rpy(np.radians([90.5, 1.0, -2.0])), [55.0, -35.0, 42.0])
    T_base_board = se3.make_T(se3.Rx(np.pi), [600.0, 50.0, 0.0])
    flanges, boards = [], []
    for _ in range(n):
        R = se3.R_from_axis_angle(rng.normal(0, 0.35, 3)) @ se3.Rx(np.pi)
        T_base_robot = se3.make_T(R, np.array([600.0, 50.0, 450.0]) + rng.normal(0, 60, 3))
        flanges.append(T_base_robot)
        boards.append(se3.compose(se3.invert(T_robot_eih), se3.invert(T_base_robot), T_base_board))
    return flanges, boards, T_robot_eih


@pytest.mark.parametrize("method", ["tsai", "park", "horaud", "daniilidis"])
def test_eye_in_hand_from_exact_stations_closes_the_chain(method):
    flanges, boards, truth = _stations()
    r = eye_in_hand(flanges, boards, method)
    d_mm, a_rad = se3.pose_difference(r.T_robot_eih, truth)
    assert d_mm < 1e-4 and a_rad < 1e-6
    assert r.residual_mm["max"] < 1e-4 and r.residual_deg["max"] < 1e-5


def test_degenerate_stations_are_refused():
    flanges, boards, _ = _stations()
    with pytest.raises(HandEyeError, match="at least 3 needed"):
        check_stations(flanges[:2])
    turned_about_z = [se3.make_T(se3.Rz(a), [600.0, 0.0, 400.0 + a]) for a in (0.0, 0.4, 0.9, 1.3)]
    with pytest.raises(HandEyeError, match="parallel axes"):
        check_stations(turned_about_z)
    hardly = [se3.make_T(se3.Rz(a), [600.0, 0.0, 400.0]) for a in (0.0, 0.01, 0.02)]
    with pytest.raises(HandEyeError, match="turns at most"):
        check_stations(hardly)
    with pytest.raises(HandEyeError, match="8 robot poses but 7 board poses"):
        eye_in_hand(flanges, boards[:7])


@NEEDS_VISP
def test_visp_eye_in_hand_matches_the_published_result():
    """ViSP's Franka data (its README): Park within 1 mm and 0.1 deg of the published
    eMc, Tsai within 3 mm and 0.5 deg."""
    board = parse_board("chessboard:9x6:0.0236m")
    flanges, numbers = read_poses(VISP / "franka_pose_rPe_*.yaml")
    K_visp, dist, _ = read_intrinsics(VISP / "franka_camera.xml")
    views = [
        board_pose(detect(cv2.imread(str(VISP / f"franka_image-{n}.png"), 0), board), K_visp, dist)
        for n in numbers
    ]
    reference = se3.make_T(
        se3.R_from_axis_angle([0.001783530191, 0.009173747947, 1.581782359]),
        [57.71519632, -33.92488515, -42.27690244],
    )
    for method, mm, deg in (("park", 1.0, 0.1), ("tsai", 3.0, 0.5)):
        r = eye_in_hand(flanges, views, method)
        d_mm, a_rad = se3.pose_difference(r.T_robot_eih, reference)
        assert d_mm < mm and np.degrees(a_rad) < deg, (method, d_mm, np.degrees(a_rad))
        assert 0.2 < r.residual_deg["mean"] < 1.0 and 2.0 < r.residual_mm["mean"] < 10.0


GUIDANCE_K = np.array([[2400.0, 0.0, 1296.0], [0.0, 2400.0, 972.0], [0.0, 0.0, 1.0]])


def _shared_views(T_base_eth, T_robot_eih, places_mm, rng=None, noise_px=0.0):
    """Boards face up on the plane z = 0 at places_mm (x, y), each seen by the gripper
    camera from 500 mm above and by the guidance camera: (flanges, T_eih_board,
    guidance detections), the guidance corners moved by N(0, noise_px)."""
    from calib.boards import Detection

    xyz = parse_board("chessboard:9x6:30mm").object_points()
    flanges, boards, found = [], [], []
    for k, (x, y) in enumerate(places_mm):
        T_base_board = se3.make_T(se3.Rz(0.4 * k) @ se3.Rx(np.pi), [x, y, 0.0])
        G = se3.make_T(se3.Ry(0.1 * k) @ se3.Rx(np.pi), [x + 20.0, y - 10.0, 500.0])
        flanges.append(G)
        boards.append(se3.compose(se3.invert(T_robot_eih), se3.invert(G), T_base_board))
        T_eth_board = se3.compose(se3.invert(T_base_eth), T_base_board)
        uv, _ = cv2.projectPoints(
            se3.transform_points(T_eth_board, xyz), np.zeros(3), np.zeros(3), GUIDANCE_K, None
        )
        uv = uv.reshape(-1, 2)
        if noise_px:
            uv = uv + rng.normal(0, noise_px, uv.shape)
        found.append(Detection(uv, xyz))
    return flanges, boards, found


def test_the_papers_shortcut_and_the_classic_eye_to_hand_agree_on_exact_views():
    from calib.handeye import eye_to_hand, eye_to_hand_from_eih

    flanges, _, T_robot_eih = _stations()
    T_base_eth = se3.make_T(se3.Rx(np.pi) @ se3.Rz(0.03), [700.0, -90.0, 1640.0])
    G, C, found = _shared_views(T_base_eth, T_robot_eih, [(650.0, -40.0)])
    one = eye_to_hand_from_eih(G, T_robot_eih, C, found, GUIDANCE_K, np.zeros(5))
    d_mm, a_rad = se3.pose_difference(one.T_base_eth, T_base_eth)
    assert d_mm < 1e-6 and a_rad < 1e-9 and one.residual_mm["max"] < 1e-6
    assert one.reprojection_rms_px < 1e-6
    # The classic way: the board on the flange, the fixed camera sees it at each station.
    T_robot_board = se3.make_T(se3.Ry(0.2), [0.0, 30.0, 120.0])
    seen = [se3.compose(se3.invert(T_base_eth), G, T_robot_board) for G in flanges]
    classic = eye_to_hand(flanges, seen, "park")
    d_mm, a_rad = se3.pose_difference(classic.T_base_eth, T_base_eth)
    assert d_mm < 1e-4 and a_rad < 1e-6 and classic.residual_mm["max"] < 1e-4
    with pytest.raises(HandEyeError, match="each view needs"):
        eye_to_hand_from_eih(G * 2, T_robot_eih, C, found, GUIDANCE_K, np.zeros(5))


def test_the_shortcut_fits_all_views_at_once_not_their_mean():
    """Boards spread over the belt fix the guidance camera's tilt better than each
    board alone: with noisy guidance corners the joint fit lands closer than the mean
    of the per-view eq. 5 poses (the shortcut's spread)."""
    from calib.handeye import eye_to_hand_from_eih, mean_pose

    _, _, T_robot_eih = _stations()
    T_base_eth = se3.make_T(se3.Rx(np.pi) @ se3.Rz(0.03), [700.0, -90.0, 1640.0])
    places = [(400.0, -300.0), (1000.0, -300.0), (400.0, 150.0), (1000.0, 150.0), (700.0, -90.0)]
    G, C, found = _shared_views(T_base_eth, T_robot_eih, places, np.random.default_rng(5), 0.3)
    joint = eye_to_hand_from_eih(G, T_robot_eih, C, found, GUIDANCE_K, np.zeros(5))
    each = [
        se3.compose(g, T_robot_eih, c, se3.invert(board_pose(f, GUIDANCE_K, np.zeros(5))))
        for g, c, f in zip(G, C, found, strict=True)
    ]
    d_joint, a_joint = se3.pose_difference(joint.T_base_eth, T_base_eth)
    d_mean, a_mean = se3.pose_difference(mean_pose(each), T_base_eth)
    assert d_joint < 0.5 * d_mean and a_joint < 0.5 * a_mean, (d_joint, d_mean)
    # The 2-D noise's RMS is sqrt(2) * 0.3 = 0.42 px, a little less left after the fit.
    assert 0.35 < joint.reprojection_rms_px < 0.43


def test_intrinsics_from_rendered_views_recover_the_camera_and_set_aside_a_bad_view():
    from calib.intrinsics import CalibrationError, calibrate_intrinsics, coverage_image

    board = parse_board("chessboard:9x6:20mm")
    rng = np.random.default_rng(3)
    detections, names = [], []
    for i in range(12):
        R = se3.R_from_rpy(rng.uniform(-0.45, 0.45, 3))
        t = [rng.uniform(-110, -50), rng.uniform(-80, -30), rng.uniform(330, 480)]
        image, _ = _chessboard_image(board, se3.make_T(R, t))
        detections.append(detect(image, board))
        names.append(f"view{i}")
    assert all(d is not None for d in detections)
    bad = detections[5]
    bad.uv_px = bad.uv_px + rng.normal(0, 3.0, bad.uv_px.shape)  # a view gone wrong
    detections.append(None)
    names.append("blank")
    cal = calibrate_intrinsics(detections, names, (640, 480))
    fx_fy_cx_cy = ([0, 1, 0, 1], [0, 1, 2, 2])
    np.testing.assert_allclose(cal.K[fx_fy_cx_cy], K[fx_fy_cx_cy], rtol=0.005)  # 0.5 %
    assert cal.rms_px < 0.2
    by_name = {v.name: v for v in cal.views}
    assert not by_name["view5"].used and "(the 0.5 px floor)" in by_name["view5"].reason
    assert by_name["blank"].reason == "board not found" and by_name["view0"].used
    picture = coverage_image(detections, (640, 480))
    assert picture.shape == (480, 640, 3) and picture.std() > 10
    with pytest.raises(CalibrationError, match="at least 3 needed"):
        calibrate_intrinsics(detections[:2], names[:2], (640, 480))


@NEEDS_VISP
def test_the_calib_commands_write_results_and_update_a_cell_with_a_backup(tmp_path, capsys):
    import shutil

    import yaml

    from mixline.cell import Cell
    from mixline.cli import main
    from mixline.config import CONFIG_DIR

    cell = tmp_path / "cell.yaml"
    shutil.copy(CONFIG_DIR / "cell.yaml", cell)
    args = [
        "calib", "eye-in-hand", "--images", str(VISP / "franka_image-*.png"),
        "--poses", str(VISP / "franka_pose_rPe_*.yaml"),
        "--intrinsics", str(VISP / "franka_camera.xml"), "--board", "chessboard:9x6:23.6mm",
        "--method", "all", "--out", str(tmp_path / "eih.yaml"), "--update-cell", str(cell),
    ]  # fmt: skip
    assert main(args) == 0
    out = yaml.safe_load((tmp_path / "eih.yaml").read_text())
    assert out["method"] == "park" and set(out["methods"]) == {
        "tsai",
        "park",
        "horaud",
        "andreff",
        "daniilidis",
    }
    T = np.array(out["T_robot_eih"]["matrix"])
    np.testing.assert_allclose(Cell.load(cell).T_robot_eih, T, atol=1e-6)
    assert "# Hand-eye calibration" in cell.read_text()  # the comments kept
    assert len(list(tmp_path.glob("cell.yaml.bak-*"))) == 1
    capsys.readouterr()
    # Bad input: one line, exit 2.
    poses = tmp_path / "poses.yaml"
    poses.write_text("units: m\nposes:\n  - [0, 0, 0, 0, 0, 0]\n")
    for bad, match in [
        (["--poses", str(poses)], "8 images but 1 poses"),
        (["--images", str(tmp_path / "none*.png")], "no image matches"),
        (["--intrinsics", str(tmp_path / "none.xml")], "not a readable XML"),
    ]:
        changed = list(args[:-2])
        key = bad[0]
        changed[changed.index(key) + 1] = bad[1]
        assert main(changed) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and match in err[0], err


def test_a_simulated_eye_in_hand_calibration_recovers_the_cells_camera():
    from calib.sim import CalibrationSim, detect_all, noisy_board_poses, noisy_flanges
    from mixline.cell import Cell

    cell = Cell.load()
    sim = CalibrationSim(cell, parse_board("chessboard:9x6:30mm"), scale=0.5, seed=4)
    views = sim.eye_in_hand_views(8)
    for T_base_robot in views.T_base_robot:
        assert cell.robot.ik(T_base_robot).reachable
    rng = np.random.default_rng(0)
    boards = noisy_board_poses(detect_all(views, sim.board), sim.eih, 0.05, rng)
    for found, truth in zip(boards, views.T_cam_board, strict=True):
        d_mm, a_rad = se3.pose_difference(found, truth)
        assert d_mm < 1.0 and np.degrees(a_rad) < 0.1
    flanges = noisy_flanges(views.T_base_robot, cell.robot.repeatability_mm, rng)
    r = eye_in_hand(flanges, boards, "park")
    d_mm, a_rad = se3.pose_difference(r.T_robot_eih, cell.T_robot_eih)
    assert d_mm < 0.5 and np.degrees(a_rad) < 0.05, (d_mm, np.degrees(a_rad))


def test_both_eye_to_hand_commands_on_simulated_views(tmp_path, capsys):
    """Rendered views written as files, then the commands as a user runs them."""
    import json

    import yaml

    from calib.sim import CalibrationSim
    from mixline.cell import Cell
    from mixline.cli import main

    cell = Cell.load()
    sim = CalibrationSim(cell, parse_board("chessboard:9x6:30mm"), scale=0.5, seed=5)

    def write(views, folder, lens):
        (tmp_path / folder).mkdir()
        for i, image in enumerate(views.images, start=1):
            cv2.imwrite(str(tmp_path / folder / f"view_{i}.png"), image)
        cam = lens.camera
        intr = {
            "K": cam.K.tolist(),
            "dist": cam.dist.tolist(),
            "image_size": [cam.width_px, cam.height_px],
        }
        (tmp_path / f"{folder}.yaml").write_text(yaml.safe_dump(intr))

    eih, eth = sim.shared_views(3)
    write(eih, "eih", sim.eih)
    write(eth, "eth", sim.eth)
    (tmp_path / "shared.json").write_text(
        json.dumps({"units": "mm", "poses": [T.tolist() for T in eih.T_base_robot]})
    )
    eih_out = tmp_path / "eih_result.yaml"
    eih_out.write_text(yaml.safe_dump({"T_robot_eih": {"matrix": cell.T_robot_eih.tolist()}}))
    board = ["--board", "chessboard:9x6:30mm"]
    assert main([
        "calib", "eye-to-hand-from-eih", "--eih-images", str(tmp_path / "eih/*.png"),
        "--eth-images", str(tmp_path / "eth/*.png"), "--poses", str(tmp_path / "shared.json"),
        "--eih-intrinsics", str(tmp_path / "eih.yaml"),
        "--eth-intrinsics", str(tmp_path / "eth.yaml"),
        "--eih", str(eih_out), *board, "--out", str(tmp_path / "short.yaml"),
    ]) == 0  # fmt: skip
    short = np.array(yaml.safe_load((tmp_path / "short.yaml").read_text())["T_base_eth"]["matrix"])
    d_mm, a_rad = se3.pose_difference(short, cell.T_base_eth)
    assert d_mm < 5.0 and np.degrees(a_rad) < 0.2
    held = sim.eye_to_hand_views(6, se3.translation([0.0, 0.0, 60.0]))
    write(held, "held", sim.eth)
    (tmp_path / "held.json").write_text(
        json.dumps({"units": "mm", "poses": [T.tolist() for T in held.T_base_robot]})
    )
    assert main([
        "calib", "eye-to-hand", "--images", str(tmp_path / "held/*.png"),
        "--poses", str(tmp_path / "held.json"), "--intrinsics", str(tmp_path / "held.yaml"),
        *board, "--out", str(tmp_path / "classic.yaml"),
    ]) == 0  # fmt: skip
    classic = np.array(
        yaml.safe_load((tmp_path / "classic.yaml").read_text())["T_base_eth"]["matrix"]
    )
    d_mm, a_rad = se3.pose_difference(classic, cell.T_base_eth)
    assert d_mm < 2.0 and np.degrees(a_rad) < 0.1
    capsys.readouterr()


def test_the_cli_offers_calibrate_hand_eyes_methods():
    from calib.handeye import METHODS
    from mixline.cli import METHOD_NAMES  # listed there so that parsing needs no OpenCV

    assert METHOD_NAMES == list(METHODS)


def test_a_method_that_finds_too_few_motions_is_refused_not_passed_on():
    """Tsai drops station pairs of small rotation; where none is left OpenCV returns
    the identity, which must not become the calibration."""
    from calib.handeye import _calibrate_hand_eye

    tiny = [se3.make_T(se3.Rx(0.001 * k), [0.0, 0.0, 0.0]) for k in range(3)]
    with pytest.raises(HandEyeError, match="too few informative motions"):
        _calibrate_hand_eye(tiny, tiny, "tsai")


def _seen_tilted(sheet: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(image, P): a board sheet seen tilted; P maps sheet px to image px."""
    h, w = sheet.shape
    src = np.float32([[0, 0], [w, 0], [w, h], [0, h]])
    dst = np.float32([[60, 40], [w * 0.9 + 60, 70], [w * 0.95 + 40, h * 0.92 + 60], [30, h + 50]])
    P = cv2.getPerspectiveTransform(src, dst)
    image = cv2.warpPerspective(sheet, P, (w + 120, h + 120), borderValue=255)
    return cv2.GaussianBlur(image, (0, 0), 0.8), P


def _homography_residual_px(found, H: np.ndarray) -> float:
    """How far the detected points lie from where H puts their board points: small only
    if every point was found and named right."""
    xy = np.c_[found.xyz_mm[:, :2], np.ones(len(found.xyz_mm))] @ H.T
    return float(np.max(np.linalg.norm(xy[:, :2] / xy[:, 2:] - found.uv_px, axis=1)))


def test_a_charuco_board_is_found_with_its_corner_ids():
    board = parse_board("charuco:7x5:30mm:22mm:DICT_5X5_100")
    ppm = 4.0
    sheet = board.charuco().generateImage((int(7 * 30 * ppm), int(5 * 30 * ppm)), marginSize=0)
    image, P = _seen_tilted(sheet)
    # A square's edge at x mm is the border between sheet pixels: x * ppm - 0.5 in
    # OpenCV's pixel-centre coordinates.
    H = P @ np.array([[ppm, 0, -0.5], [0, ppm, -0.5], [0, 0, 1.0]])
    found = detect(image, board)
    assert found is not None and len(found.uv_px) == 24
    assert _homography_residual_px(found, H) < 0.5


def test_an_asymmetric_circle_grid_is_found_in_order():
    board = parse_board("circles:4x11:20mm:asymmetric")
    ppm, margin = 4.0, 20.0
    pts = board.object_points()[:, :2]
    size = (pts.max(axis=0) + 2 * margin) * ppm
    sheet = np.full((int(size[1]), int(size[0])), 255, np.uint8)
    for x, y in (pts + margin) * ppm:
        cv2.circle(sheet, (round(x * 16), round(y * 16)), round(5 * ppm * 16), 0, -1,
                   cv2.LINE_AA, shift=4)  # fmt: skip
    image, P = _seen_tilted(sheet)
    H = P @ np.array([[ppm, 0, margin * ppm], [0, ppm, margin * ppm], [0, 0, 1.0]])
    found = detect(image, board)
    assert found is not None and len(found.uv_px) == 44
    assert _homography_residual_px(found, H) < 0.5


def test_a_further_guidance_cameras_pose_and_intrinsics_are_updated_in_place(tmp_path):
    import shutil

    from calib.cli import CalibError, _intrinsics_key, _pose_key, _update_cell
    from mixline.cell import Cell
    from mixline.config import CONFIG_DIR

    cell = tmp_path / "cell_wide.yaml"
    shutil.copy(CONFIG_DIR / "cell_wide.yaml", cell)
    before = Cell.load(cell)
    T = se3.compose(se3.translation([1.5, -2.0, 0.5]), before.views[1].T_base_eth)
    K = np.array([[1600.0, 0, 1290.0], [0, 1601.0, 970.0], [0, 0, 1]])
    changes = {
        _pose_key("guidance_2"): T,
        _intrinsics_key("guidance_2"): {
            "K": K,
            "dist": [-0.1, 0.05, 0.0, 0.0, -0.01],
            "image_size": (2592, 1944),
        },
    }
    _update_cell(cell, changes)
    after = Cell.load(cell)
    np.testing.assert_allclose(after.views[1].T_base_eth, T, atol=1e-8)
    np.testing.assert_allclose(after.views[1].camera.K, K)
    np.testing.assert_allclose(after.views[1].camera.dist, [-0.1, 0.05, 0, 0, -0.01])
    # The first camera and the comments as they were.
    np.testing.assert_allclose(after.T_base_eth, before.T_base_eth)
    np.testing.assert_allclose(after.guidance.K, before.guidance.K)
    assert "# A wide belt" in cell.read_text()
    with pytest.raises(CalibError, match="no guidance camera 'guidance_9'"):
        _update_cell(cell, {_pose_key("guidance_9"): T})
    # K written in one line: refused, not left as it was beside a new dist.
    text = cell.read_text()
    rows = re.search(r"^      K:\n((?:        - .*\n)+)", text, re.M)
    flow = "[" + ", ".join(r.strip()[2:] for r in rows.group(1).splitlines()) + "]"
    cell.write_text(text[: rows.start()] + f"      K: {flow}\n" + text[rows.end() :])
    Cell.load(cell)  # valid YAML, a valid cell
    with pytest.raises(CalibError, match=r"'guidance_2''s K is not written as 'K:' and a line"):
        _update_cell(cell, {_intrinsics_key("guidance_2"): changes[_intrinsics_key("guidance_2")]})


def test_intrinsics_files_with_a_wrong_distortion_or_size_are_refused(tmp_path):
    K = [[1600.0, 0, 1290.0], [0, 1600.0, 970.0], [0, 0, 1]]
    for data, match in [
        ({"K": K, "dist": [0.1, 0.2, 0.3]}, "dist must be 4, 5, 8, 12, 14 finite numbers"),
        ({"K": K, "dist": [0.0] * 5, "image_size": [2592]}, "image_size must be"),
    ]:
        path = tmp_path / "k.yaml"
        path.write_text(yaml.safe_dump(data))
        with pytest.raises(PoseFileError, match=match):
            read_intrinsics(path)
    xml = tmp_path / "cam.xml"
    xml.write_text(
        "<root><camera><image_width/><image_height>1944</image_height><model>"
        "<px>1600</px><py>1600</py><u0>1290</u0><v0>970</v0></model></camera></root>"
    )
    with pytest.raises(PoseFileError, match="image_width and height must be whole numbers"):
        read_intrinsics(xml)


def test_results_are_not_written_when_their_places_are_not_there(tmp_path):
    from argparse import Namespace

    from calib.cli import CalibError, _write

    missing = Namespace(out=tmp_path / "out.yaml", update_cell=tmp_path / "none.yaml")
    with pytest.raises(CalibError, match="--update-cell: no file"):
        _write(missing, {"a": 1}, {})
    assert not (tmp_path / "out.yaml").exists()  # nothing written before the refusal
    no_folder = Namespace(out=tmp_path / "no" / "out.yaml", update_cell=None)
    with pytest.raises(CalibError, match=r"cannot write .*no/out\.yaml"):
        _write(no_folder, {"a": 1}, {})
