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
    np.testing.assert_allclose(se3.invert(WIDE.T_base_belt)[:3, :3] @ d, [0, -1100, 0], atol=1)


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


def test_a_unit_straddling_the_seam_is_located_from_both_cameras():
    """Rendered on the wide belt (seed 1, unit 6: TL and BL in the first camera's view,
    TR and BR in the second's), the reference network's corners from both images fit
    one pose, refined on both outlines."""
    from data_synth.config import SynthSetup
    from data_synth.scene import Synthesizer
    from inference.locator import load_locate_config
    from inference.multiview import MultiLocator
    from train.evaluate import load_runner

    overrides = [
        f"cell={CONFIG_DIR / 'cell_wide.yaml'}",
        "unit.empty_fraction=0",
        "camera.scale=1.0",
        "camera.pose_error.rotation_deg=0",
        "camera.pose_error.translation_mm=0",
    ]
    synth = Synthesizer(SynthSetup(overrides=overrides), 1)
    try:
        sample = synth.sample(6)
        rendered = synth.render_views(sample)
        whole = synth.sample(0)  # seen whole by the first camera
        whole_images = [im for im, _ in synth.render_views(whole)]
    finally:
        synth.close()
    visible = [c.visibility.tolist() for _, c in rendered]
    assert visible == [[2, 0, 0, 2], [0, 2, 2, 0]]  # no camera sees it whole
    config, model = load_locate_config()
    multi = MultiLocator(WIDE, load_runner(model, threads=1), config)
    images = {v.name: im for v, (im, _) in zip(WIDE.views, rendered, strict=True)}
    loc = multi.locate(images, sample.product)
    assert loc.located, loc.reason
    assert loc.camera is None  # the joint fit: no camera saw it whole
    assert {c["name"] for c in loc.corners["guidance"]} <= {"TL", "BL"}
    assert {c["name"] for c in loc.corners["guidance_2"]} <= {"TR", "BR"}
    d_mm, a_rad = se3.pose_difference(loc.T_base_object, sample.T_base_object)
    assert d_mm < 1.5 and np.degrees(a_rad) < 0.2, (d_mm, np.degrees(a_rad))
    assert loc.targets and all("T_base_robot" in t for t in loc.targets)
    with pytest.raises(ValueError, match="no guidance camera"):
        multi.locate({"guidance_7": images["guidance"]}, sample.product)
    # Seen whole by one camera: that camera's own pipeline places it, to the bit.
    seen = multi.locate(dict(zip(images, whole_images, strict=True)), whole.product)
    alone = multi.locators["guidance"].locate(whole_images[0], whole.product)
    assert seen.located and seen.camera == "guidance" and alone.located
    T_alone = se3.compose(WIDE.T_base_eth, alone.T_eth_object)
    np.testing.assert_array_equal(seen.T_base_object, T_alone)
    assert [t["T_base_robot"] for t in seen.targets] == [t["T_base_robot"] for t in alone.targets]
    # A fit less sure of the plate's turn than asked is not trusted: no targets.
    strict = MultiLocator(WIDE, multi.locators["guidance"].network, config, max_turn_sigma_deg=1e-4)
    refused = strict.locate(images, sample.product)
    assert not refused.located and "holds the plate's turn to" in refused.reason
    assert refused.targets == []


@pytest.mark.parametrize(
    "argv, message",
    [
        (["guidance=a.png", "b.png", "--product", "compact-700"], "every image as CAMERA=IMG"),
        (["guidance=a.png", "guidance_2=b.png"], "needs its type"),
        (["guidance_9=a.png", "--product", "compact-700"], "no guidance camera 'guidance_9'"),
        (["guidance=a.png", "guidance=b.png", "--product", "compact-700"], "given twice"),
    ],
)
def test_locating_from_several_cameras_refuses_bad_input_in_one_line(argv, message, capsys):
    from mixline.cli import main

    cell = str(CONFIG_DIR / "cell_wide.yaml")
    assert main(["--cell", cell, "locate", "--image", *argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


def test_the_seam_needs_two_cameras(capsys):
    from mixline.cli import main

    assert main(["seam-eval", "--units", "1"]) == 2
    assert "one guidance camera" in capsys.readouterr().err
