"""A unit seen by several guidance cameras (inference.multiview)."""

import numpy as np
import pytest

from inference.pose import CornerView, PoseError, plane_pose_views
from mixline import se3
from mixline.cell import Cell
from mixline.config import CONFIG_DIR, load_catalogue

WIDE = Cell.load(CONFIG_DIR / "cell_wide.yaml")
PRODUCT = load_catalogue().get("standard-780")


def _view(camera_view, T_belt_object, corners):
    """Exact undistorted corners ``corners`` (indices) of the unit in one camera."""
    T_eth_belt = se3.compose(se3.invert(camera_view.T_base_eth), WIDE.T_base_belt)
    xyz = PRODUCT.top_plate_corners_mm[list(corners)]
    p = se3.transform_points(T_eth_belt @ T_belt_object, xyz) @ camera_view.camera.K.T
    return CornerView(xyz, p[:, :2] / p[:, 2:], camera_view.camera.K, T_eth_belt)


def test_the_wide_cell_has_two_guidance_cameras_across_the_belt():
    assert [v.name for v in WIDE.views] == ["guidance", "guidance_2"]
    d = WIDE.views[1].T_base_eth[:3, 3] - WIDE.views[0].T_base_eth[:3, 3]
    np.testing.assert_allclose(se3.invert(WIDE.T_base_belt)[:3, :3] @ d, [0, -700, 0], atol=1)


def test_every_unit_on_the_wide_belt_is_seen_whole_by_a_camera():
    """The wide cell's fields overlap by a unit's length: every footprint in the usable
    area (any type, any yaw) has its four corners 24 px inside one camera's image, and
    units across the middle line are seen whole by both cameras often."""
    from mixline.cell import T_belt_object_on_belt, footprint_in_area

    rng = np.random.default_rng(3)
    area = WIDE.usable_area_mm
    T_belt_eth = [se3.invert(WIDE.T_base_belt) @ v.T_base_eth for v in WIDE.views]
    products = load_catalogue().products
    seen, n = [], 0
    while n < 500:
        product = products[rng.integers(len(products))]
        xy, yaw = rng.uniform(area[:, 0], area[:, 1]), rng.uniform(0, 2 * np.pi)
        T = T_belt_object_on_belt(product, xy, yaw)
        if not footprint_in_area(product, T, area):
            continue
        n += 1
        whole = []
        for v, T_be in zip(WIDE.views, T_belt_eth, strict=True):
            xyz = se3.transform_points(se3.invert(T_be) @ T, product.top_plate_corners_mm)
            whole.append(bool(np.all(v.camera.in_image(v.camera.project(xyz), 24.0))))
        seen.append(whole)
    seen = np.array(seen)
    assert seen.any(axis=1).all()
    assert 0.2 < seen.all(axis=1).mean() < 0.6


def test_a_unit_across_the_seam_is_one_whose_corners_lie_nearest_to_different_cameras():
    from inference.multiview import across_seam

    T_base_belt = WIDE.T_base_belt
    W, D = PRODUCT.width_mm, PRODUCT.depth_mm
    # Its length across the belt, centred on the middle line: TL, BL towards the
    # first camera (belt y = +350), TR, BR towards the second (y = -350).
    T = se3.make_T(se3.Rz(np.radians(-90.0)), [-D / 2, W / 2, PRODUCT.height_mm])
    assert across_seam(WIDE, PRODUCT, T_base_belt @ T)
    # The same unit 400 mm further towards the first camera: every corner nearest it.
    T_near = se3.translation([0.0, 400.0, 0.0]) @ T
    assert not across_seam(WIDE, PRODUCT, T_base_belt @ T_near)
    # Along the belt on the middle line, 1 mm to the far side: nearest the second.
    T_along = se3.make_T(np.eye(3), [-W / 2, -D - 1.0, PRODUCT.height_mm])
    assert not across_seam(WIDE, PRODUCT, T_base_belt @ T_along)


def test_a_perturbation_moves_the_pose_alike_expressed_in_either_parent_frame():
    from inference.pose import perturb, perturbation_in

    T_a_b = se3.make_T(se3.Rz(0.7) @ se3.Rx(2.1), [300.0, -40.0, 900.0])
    T_b_obj = se3.make_T(se3.Ry(0.3), [10.0, 20.0, 1500.0])
    delta_a = np.array([0.01, -0.02, 0.005, 1.5, -0.7, 2.0])
    # As a covariance of one sample: delta_b is the row of A that perturbation_in uses.
    cov_b = perturbation_in(T_a_b[:3, :3], np.outer(delta_a, delta_a))
    delta_b = np.concatenate([T_a_b[:3, :3].T @ delta_a[:3], T_a_b[:3, :3].T @ delta_a[3:]])
    np.testing.assert_allclose(cov_b, np.outer(delta_b, delta_b), atol=1e-12)
    moved_in_a = perturb(se3.compose(T_a_b, T_b_obj), delta_a)
    moved_in_b = se3.compose(T_a_b, perturb(T_b_obj, delta_b))
    np.testing.assert_allclose(moved_in_a, moved_in_b, atol=1e-9)


def test_the_border_margin_is_in_full_resolution_pixels_whatever_the_image_size():
    from test_locator import PeaksAt

    from inference.multiview import MultiLocator

    # border_px 24 of the 2592 px sensor is 6 px of a 648 px image. TL 12 px from the
    # left border is kept; 4 px from it, it is not (the other corners well inside).
    inside = [(300.0, 200.0), (300.0, 400.0), (40.0, 400.0)]
    for u, kept in ((12.0, True), (4.0, False)):
        multi = MultiLocator(WIDE, PeaksAt([(u, 200.0), *inside]), border_px=24.0)
        out = multi.locate({"guidance": np.zeros((486, 648), np.uint8)}, PRODUCT)
        names = [c["name"] for c in out.corners["guidance"]]
        assert names == (["TL", "TR", "BR", "BL"] if kept else ["TR", "BR", "BL"]), u


def test_the_border_clearance_is_the_nearest_corners_distance_to_an_edge():
    from types import SimpleNamespace

    from inference.multiview import border_clearance_px

    camera = SimpleNamespace(width_px=100, height_px=80)
    # Pixel centres at integers: the image spans -0.5 .. 99.5 across, -0.5 .. 79.5 down.
    uv = np.array([[10.0, 20.0], [90.0, 20.0], [90.0, 75.0], [10.0, 70.0]])
    assert border_clearance_px(SimpleNamespace(uv_px=uv, camera=camera)) == pytest.approx(4.5)
    uv[2] = [96.0, 60.0]
    assert border_clearance_px(SimpleNamespace(uv_px=uv, camera=camera)) == pytest.approx(3.5)


def test_corners_split_between_two_cameras_give_the_pose_exactly():
    T = se3.make_T(se3.Rz(np.radians(20.0)), [-120.0, -200.0, PRODUCT.height_mm])
    views = [_view(WIDE.views[0], T, (0, 3)), _view(WIDE.views[1], T, (1, 2))]
    T_fit, cov, rms = plane_pose_views(views, PRODUCT.height_mm, 0.5)
    np.testing.assert_allclose(T_fit, T, atol=1e-6)
    assert rms < 1e-6 and cov.shape == (3, 3) and np.all(np.diag(cov) > 0)
    # Seen by both, the pose is surer than from either camera's two corners.
    one, _, _ = plane_pose_views(views[:1], PRODUCT.height_mm, 0.5)
    cov_one = plane_pose_views(views[:1], PRODUCT.height_mm, 0.5)[1]
    np.testing.assert_allclose(one, T, atol=1e-6)
    assert cov[2, 2] < cov_one[2, 2]
    with pytest.raises(PoseError, match="at least 2 corners"):
        plane_pose_views([_view(WIDE.views[0], T, (0,))], PRODUCT.height_mm, 0.5)


def _hide(image: np.ndarray, uv_px: np.ndarray, radius_px: int = 60) -> np.ndarray:
    """A copy of the image with a flat grey square over uv_px: a corner hidden."""
    out = image.copy()
    u, v = np.round(uv_px).astype(int)
    out[max(0, v - radius_px) : v + radius_px, max(0, u - radius_px) : u + radius_px] = 90
    return out


@pytest.fixture(scope="module")
def seam_unit():
    """Seed 1, unit 3 of the wide belt, rendered (across the middle line, seen whole by
    both cameras): (its Sample, [(image, Corners) per camera], images by camera name,
    the MultiLocator with the shipped model and config)."""
    from synth_helpers import render_wide_unit

    from inference.locator import load_locate_config
    from inference.multiview import MultiLocator
    from train.evaluate import load_runner

    sample, rendered = render_wide_unit(1, 3)
    config, model = load_locate_config()
    multi = MultiLocator(WIDE, load_runner(model, threads=1), config)
    images = {v.name: im for v, (im, _) in zip(WIDE.views, rendered, strict=True)}
    return sample, rendered, images, multi


def test_a_unit_across_the_seam_is_located_from_both_cameras(seam_unit):
    """Rendered on the wide belt (seed 1, unit 3: across the middle line, seen whole by
    both cameras): both cameras' corners and outlines place it, by the joint fit. From
    one camera's image alone, that camera's own pipeline places it, to the bit. With a
    corner hidden from each camera (TR from the first, BL from the second), no camera
    sees it whole, and the joint fit places it still."""
    from inference.multiview import MultiLocator, across_seam

    sample, rendered, images, multi = seam_unit
    config = multi.config
    assert [c.visibility.tolist() for _, c in rendered] == [[2, 2, 2, 2]] * 2
    assert across_seam(WIDE, sample.product, sample.T_base_object)
    loc = multi.locate(images, sample.product)
    assert loc.located, loc.reason
    assert loc.camera is None and set(loc.corners) == {"guidance", "guidance_2"}
    d_mm, a_rad = se3.pose_difference(loc.T_base_object, sample.T_base_object)
    assert d_mm < 1.0 and np.degrees(a_rad) < 0.1, (d_mm, np.degrees(a_rad))
    for name in images:
        seen = multi.locate({name: images[name]}, sample.product)
        alone = multi.locators[name].locate(images[name], sample.product)
        assert seen.camera == name and seen.located == alone.located
        T_alone = se3.compose(multi.locators[name].cell.T_base_eth, alone.T_eth_object)
        np.testing.assert_array_equal(seen.T_base_object, T_alone)
        assert [t["T_base_robot"] for t in seen.targets] == [
            t["T_base_robot"] for t in alone.targets
        ]

    hidden = {
        "guidance": _hide(images["guidance"], rendered[0][1].uv_px[1]),
        "guidance_2": _hide(images["guidance_2"], rendered[1][1].uv_px[3]),
    }
    joint = multi.locate(hidden, sample.product)
    assert joint.located, joint.reason
    assert joint.camera is None  # the joint fit: no camera saw it whole
    assert "TR" not in {c["name"] for c in joint.corners["guidance"]}
    assert "BL" not in {c["name"] for c in joint.corners["guidance_2"]}
    d_mm, a_rad = se3.pose_difference(joint.T_base_object, sample.T_base_object)
    assert d_mm < 1.5 and np.degrees(a_rad) < 0.2, (d_mm, np.degrees(a_rad))
    assert joint.targets and all("T_base_robot" in t for t in joint.targets)
    # With their uncertainty, as one camera's targets carry theirs (from the outline fit).
    for t in joint.targets:
        assert 0 < max(t["sigma_xyz_mm"]) < 2.0 and 0 < max(t["sigma_rpy_deg"]) < 0.5, t
    assert 0 < max(joint.sigma["xy_mm"]) < 2.0 and 0 < joint.sigma["yaw_deg"] < 0.5
    with pytest.raises(ValueError, match="no guidance camera"):
        multi.locate({"guidance_7": images["guidance"]}, sample.product)
    # A fit less sure of the plate's turn than asked is not trusted: no targets.
    tight = config.model_copy(update={"max_turn_sigma_deg": 1e-4})
    refused = MultiLocator(WIDE, multi.locators["guidance"].network, tight).locate(
        hidden, sample.product
    )
    assert not refused.located and "holds the plate's turn to" in refused.reason
    assert refused.targets == [] and refused.timing_ms["total"] > 0
    assert joint.recheck_mm is None  # every corner was found by a camera: no recheck


def test_a_turn_one_camera_holds_by_too_little_is_left_to_both(seam_unit):
    """max_turn_sigma_deg is one setting for every fit. Set between what the joint fit
    holds the plate's turn to and what the camera that judges the unit alone holds it
    to: that camera refuses the unit for the turn, and the joint fit over both cameras
    places it (no other refusal of a camera that sees the unit whole is overruled). With
    that camera's image alone the refusal stands."""
    from inference.locator import Locator
    from inference.multiview import MultiLocator

    sample, _, images, multi = seam_unit
    both = multi.locate(images, sample.product)
    assert both.located and both.camera is None, both.reason
    # The camera that judges it (of two that see it whole, the one clearer of its border).
    judge = max(images, key=lambda n: _clearance(multi, n, images[n]))
    one = multi.locators[judge].locate(images[judge], sample.product)
    assert one.located and one.turn_sigma_deg > both.turn_sigma_deg  # 0.032 and 0.027 deg
    assert one.to_json()["turn_sigma_deg"] == one.turn_sigma_deg
    limit = float(np.sqrt(one.turn_sigma_deg * both.turn_sigma_deg))
    config = multi.config.model_copy(update={"max_turn_sigma_deg": limit})
    alone = Locator(multi.locators[judge].cell, multi.locators[judge].network, config)
    refused = alone.locate(images[judge], sample.product)
    assert not refused.located and refused.turn_refused
    assert "holds the plate's turn to" in refused.reason and refused.targets == []
    wide = MultiLocator(WIDE, multi.locators[judge].network, config)
    placed = wide.locate(images, sample.product)
    assert placed.located and placed.camera is None, placed.reason
    np.testing.assert_allclose(placed.T_base_object, both.T_base_object, atol=1e-9)
    assert placed.to_json()["turn_sigma_deg"] == placed.turn_sigma_deg <= limit
    stands = wide.locate({judge: images[judge]}, sample.product)
    assert not stands.located and stands.camera == judge and stands.reason == refused.reason
    # Refused for anything else, a whole-view camera's refusal stands: the type's size.
    strict = multi.config.model_copy(update={"size_tolerance_mm": 1e-3})
    wrong = MultiLocator(WIDE, multi.locators[judge].network, strict).locate(images, sample.product)
    assert not wrong.located and wrong.camera == judge and "another type" in wrong.reason


def _clearance(multi, name, image) -> float:
    from inference.multiview import border_clearance_px

    return border_clearance_px(multi.locators[name].corners(image))


def test_a_corner_no_camera_found_is_rechecked_across_the_cameras(seam_unit):
    """TR hidden in both images: the joint fit places the unit from three corners and
    fits the outline again with half of the edges next to TR left out; on this clean
    plate the two fits agree (corners within 0.2 mm). Asked for agreement closer than
    they reach, the unit is refused as unsure, with the move in the reason; with
    recheck_mm 0 there is no second fit."""
    from inference.multiview import MultiLocator

    sample, rendered, images, multi = seam_unit
    hidden = {
        name: _hide(images[name], corners.uv_px[1])
        for name, (_, corners) in zip(images, rendered, strict=True)
    }
    loc = multi.locate(hidden, sample.product)
    assert loc.located and loc.camera is None, loc.reason
    assert loc.reason == "from 3 corners (TR not found)"
    assert loc.recheck_mm is not None and 0 < loc.recheck_mm < 0.2, loc.recheck_mm
    assert loc.to_json()["recheck_mm"] == loc.recheck_mm
    network, limit = multi.locators["guidance"].network, loc.recheck_mm / 2
    strict = MultiLocator(WIDE, network, multi.config.model_copy(update={"recheck_mm": limit}))
    refused = strict.locate(hidden, sample.product)
    assert not refused.located and refused.targets == []
    assert refused.reason == (
        f"unsure: with more of the edges next to TR left out, the plate's corners move "
        f"{loc.recheck_mm:.1f} mm (limit {limit:g})"
    )
    unchecked = MultiLocator(WIDE, network, multi.config.model_copy(update={"recheck_mm": 0.0}))
    off = unchecked.locate(hidden, sample.product)
    assert off.located and off.recheck_mm is None
    np.testing.assert_array_equal(off.T_base_object, loc.T_base_object)


@pytest.mark.parametrize(
    "argv, message",
    [
        (["guidance=a.png", "b.png", "--product", "compact-700"], "every image as CAMERA=IMG"),
        (["guidance=a.png", "guidance_2=b.png"], "needs its type"),
        (["guidance_9=a.png", "--product", "compact-700"], "no guidance camera 'guidance_9'"),
        (["guidance=a.png", "guidance=b.png", "--product", "compact-700"], "given twice"),
        (["guidance=a.png", "guidance_2=b.png", "--product", "compact-700"], "no file a.png"),
        (
            ["guidance=a.png", "guidance_2=b.png", "--product", "compact-700", "--overlay", "o"],
            "is a .png or .jpg",
        ),
    ],
)
def test_locating_from_several_cameras_refuses_bad_input_in_one_line(argv, message, capsys):
    from mixline.cli import main

    cell = str(CONFIG_DIR / "cell_wide.yaml")
    assert main(["--cell", cell, "locate", "--image", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


def test_the_top_view_of_an_image_not_there_is_refused_in_one_line(tmp_path, capsys):
    from mixline.cli import main

    argv = ["topview", "--image", str(tmp_path / "none.png"), "--out", str(tmp_path / "t.png")]
    assert main(["--cell", str(CONFIG_DIR / "cell_wide.yaml"), *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "none.png: no file" in err[0], err


def test_the_seam_needs_two_cameras(capsys):
    from mixline.cli import main

    assert main(["seam-eval", "--units", "1"]) == 2
    assert "one guidance camera" in capsys.readouterr().err


def test_locating_from_several_cameras_draws_the_belt_from_above(tmp_path, capsys):
    """--overlay with CAMERA=IMG: the merged top view at the type's top plate (here of
    two unrelated textures: nothing located, nothing drawn on the plate's place)."""
    import json

    import cv2

    from inference.topview import TOP_VIEW_MARGIN_MM, TopGrid
    from mixline.cli import main

    args = []
    for k, name in enumerate(("guidance", "guidance_2")):
        noise = np.random.default_rng(k).uniform(0, 255, (486, 648)).astype(np.float32)
        image = cv2.normalize(cv2.GaussianBlur(noise, (0, 0), 4), None, 0, 255, cv2.NORM_MINMAX)
        cv2.imwrite(str(tmp_path / f"{name}.png"), image.astype(np.uint8))
        args.append(f"{name}={tmp_path / f'{name}.png'}")
    out = tmp_path / "top.png"
    cell = str(CONFIG_DIR / "cell_wide.yaml")
    argv = ["--cell", cell, "locate", "--image", *args, "--product", "compact-700"]
    assert main([*argv, "--overlay", str(out)]) == 0
    result = json.loads(capsys.readouterr().out)
    assert not result["located"] and result["overlay"] == str(out)
    assert set(result["topview_offsets"]) == {"guidance_2 vs guidance"}
    grid = TopGrid(WIDE.usable_area_mm + np.array([[-1.0, 1.0]]) * TOP_VIEW_MARGIN_MM, 3.0)
    assert cv2.imread(str(out)).shape[:2] == grid.shape
