"""The locate pipeline around the network: input checks, coordinate mapping, checks,
pose choice and targets, with a stand-in network whose peaks are placed by hand."""

import cv2
import numpy as np
import pytest
from plate_image import render_plate

from inference.edges import EdgeFit
from inference.locator import (
    LocateConfig,
    LocateInputError,
    Locator,
    as_grey,
    corner_offsets_px,
    corner_shift_mm,
    image_camera,
    outline_fit_problem,
    quad_problem,
    turn_sigma_deg,
)
from inference.overlay import CORNER_BGR, draw_location
from mixline import se3
from mixline.camera import scaled_camera
from mixline.cell import Cell, T_belt_object_on_belt
from mixline.config import load_catalogue
from models.grid import to_cells

CELL = Cell.load()
CATALOGUE = load_catalogue()
LARGE = CATALOGUE.get("large-955")
T_ETH_BELT = se3.compose(se3.invert(CELL.T_base_eth), CELL.T_base_belt)
WORK = scaled_camera(CELL.guidance, 0.25)  # 648 x 486
ON = LocateConfig(pose="edges", complete_parallelogram=True)  # the plate's parallelogram


class PeaksAt:
    """A stride-4 network whose heatmaps peak exactly at given working-resolution
    pixels (None: that corner is not seen), corner k's peak at scores[k]; with ``seen``
    (4,), a visibility head whose value is seen[k] at corner k's peak cell and 1
    elsewhere."""

    stride = 4

    def __init__(self, uv_px, seen=None, scores=(0.97,) * 4):
        self.uv_px = uv_px
        self.seen = seen
        self.scores = scores
        self.calls = []

    def __call__(self, x):
        self.calls.append(x.shape)
        b, _, h, w = x.shape
        heat = np.full((b, 4, h // 4, w // 4), 0.01, np.float32)
        off = np.zeros((b, 8, h // 4, w // 4), np.float32)
        vis = np.ones_like(heat) if self.seen is not None else None
        for k, uv in enumerate(self.uv_px):
            if uv is None:
                continue
            xy = to_cells(np.asarray(uv, float), 4)
            cell = np.floor(xy + 0.5).astype(int)
            heat[:, k, cell[1], cell[0]] = self.scores[k]
            off[:, 2 * k : 2 * k + 2, cell[1], cell[0]] = xy - cell
            if self.seen is not None:
                vis[:, k, cell[1], cell[0]] = self.seen[k]
        return {"heatmaps": heat, "offsets": off, "visibility": vis, "stride": 4}


def _unit(product=LARGE, xy=(150.0, -120.0), yaw_deg=28.0, tilt_deg=0.0):
    T = T_belt_object_on_belt(product, np.array(xy), np.radians(yaw_deg))
    if tilt_deg:
        T = T @ se3.make_T(se3.Rx(np.radians(tilt_deg)), [0, 0, 0])
    return se3.compose(T_ETH_BELT, T)


def _seen(T, product=LARGE, camera=WORK):
    """The corners' distorted pixels in ``camera`` for the unit at T (all in the image)."""
    uv = camera.project(se3.transform_points(T, product.top_plate_corners_mm))
    assert np.all(camera.in_image(uv, margin_px=4)), "test placement leaves the image"
    return uv


def _blank(camera=WORK):
    return np.zeros((camera.height_px, camera.width_px), np.uint8)


class GaussiansAt:
    """A stride-4 network without offsets whose heatmaps are the training targets'
    Gaussians (sigma_cells wide) at given working-resolution pixels, saturated at the
    top as a sigmoid's output is (the peak's own cell flattened to 0.99)."""

    stride, sigma_cells = 4, 1.5

    def __init__(self, uv_px):
        self.uv_px = uv_px

    def __call__(self, x):
        b, _, h, w = x.shape
        rows, cols = np.mgrid[0 : h // 4, 0 : w // 4]
        heat = np.empty((b, 4, h // 4, w // 4), np.float32)
        for k, uv in enumerate(self.uv_px):
            cx, cy = to_cells(np.asarray(uv, float), 4)
            d2 = (cols - cx) ** 2 + (rows - cy) ** 2
            heat[:, k] = np.minimum(1.08 * np.exp(-d2 / (2 * self.sigma_cells**2)), 0.99)
        return {"heatmaps": heat, "offsets": None, "stride": 4}


def test_a_network_without_offsets_is_decoded_with_its_targets_width():
    # From the two neighbours and the known width the shift is exact; a parabola through
    # the flattened top would not be. The corners 0.05-0.3 cell off their cells' centres.
    uv = [(102.3, 77.9), (402.7, 78.5), (405.7, 301.7), (100.7, 302.7)]
    found = Locator(CELL, GaussiansAt(uv)).corners(_blank(WORK))
    np.testing.assert_allclose(found.uv_px, uv, atol=1e-3)


def test_grey_conversion_of_the_accepted_formats():
    g = np.full((4, 6), 51, np.uint8)
    np.testing.assert_allclose(as_grey(g), 0.2, atol=1e-7)
    assert as_grey(g).dtype == np.float32 and as_grey(g.astype(np.uint16)).dtype == np.float32
    np.testing.assert_allclose(as_grey(g[..., None]), 0.2, atol=1e-7)
    bgr = np.zeros((4, 6, 3), np.uint8)
    bgr[..., 1] = 255  # pure green: 0.587 of white (ITU-R BT.601, OpenCV's weights)
    np.testing.assert_allclose(as_grey(bgr), 150 / 255, atol=1e-7)  # round(0.587 * 255)
    assert as_grey(np.dstack([bgr, np.zeros((4, 6), np.uint8)])).shape == (4, 6)
    np.testing.assert_allclose(as_grey(np.full((2, 2), 65535, np.uint16)), 1.0)
    for bad, match in [
        (np.zeros((0, 5), np.uint8), "empty"),
        (np.zeros((4, 6, 2), np.uint8), "grey, BGR or BGRA"),
        (np.zeros((4, 6), bool), "pixel type"),
        (np.zeros((4, 6, 3), np.int32), "pixel type"),  # checked before the colour's
        (np.full((4, 6), 2.0), r"\[0, 1\]"),
        ([[0, 1]], "numpy array"),
    ]:
        with pytest.raises(LocateInputError, match=match):
            as_grey(bad)


def test_image_camera_scales_the_calibration_or_refuses():
    cam = image_camera(CELL.guidance, 648, 486)
    np.testing.assert_allclose(cam.K, WORK.K)
    # the synthetic images' own K, worked out by hand: (1291.3 + 0.5) / 4 - 0.5
    assert cam.K[0, 2] == pytest.approx(322.45)
    assert image_camera(CELL.guidance, 640, 480).width_px == 640  # 4:3 as well
    for w, h in [(640, 500), (5184, 3888)]:
        with pytest.raises(LocateInputError, match="field at any scale"):
            image_camera(CELL.guidance, w, h)
    with pytest.raises(LocateInputError, match="too small"):
        image_camera(CELL.guidance, 1, 1)


def test_quadrilateral_checks():
    square = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])  # TL TR BR BL, v down
    assert quad_problem(square) == ""
    assert "wrong way" in quad_problem(square[::-1])
    assert "convex" in quad_problem(square[[0, 1, 3, 2]])


@pytest.mark.parametrize("pose", ["pnp", "plane"])
def test_exact_peaks_give_the_pose_and_targets(pose):
    T = _unit()
    net = PeaksAt(_seen(T))
    loc = Locator(CELL, net, LocateConfig(pose=pose)).locate(_blank(), LARGE)
    assert loc.located and loc.reason == "" and loc.pose_method == pose
    assert net.calls == [(1, 1, 496, 656)]  # padded to multiples of 16
    np.testing.assert_allclose(loc.uv_px, _seen(T), atol=1e-3)
    d_mm, a_rad = se3.pose_difference(loc.T_eth_object, T)
    assert d_mm < 0.05 and a_rad < 1e-4
    assert loc.tilt_deg < 0.01
    np.testing.assert_allclose(loc.plate_size_mm, [LARGE.width_mm, LARGE.depth_mm], atol=0.05)
    assert [t["name"] for t in loc.targets] == LARGE.target_names
    for t in loc.targets:
        assert all(s > 0 for s in t["sigma_xyz_mm"]) and len(t["sigma_rpy_deg"]) == 3
    out = loc.to_json()
    assert out["corners"][0]["name"] == "TL" and set(out["timing_ms"]) >= {"network", "total"}


def test_full_resolution_image_maps_back_exactly():
    """A 2592 x 1944 image is shrunk to 648 x 486 for the network; the corners come back
    in full-resolution pixels: u = (u_work + 0.5) * 4 - 0.5."""
    T = _unit(xy=(-60.0, -40.0), yaw_deg=200.0)
    uv_work = _seen(T)
    loc = Locator(CELL, PeaksAt(uv_work)).locate(_blank(CELL.guidance), LARGE)
    np.testing.assert_allclose(loc.uv_px, (uv_work + 0.5) * 4 - 0.5, atol=4e-3)
    np.testing.assert_allclose(loc.uv_px, _seen(T, camera=CELL.guidance), atol=4e-3)
    assert loc.located and se3.pose_difference(loc.T_eth_object, T)[0] < 0.05


def test_found_corners_carry_their_peak_cells_at_the_working_resolution():
    uv_work = _seen(_unit(xy=(-60.0, -40.0), yaw_deg=200.0))
    found = Locator(CELL, PeaksAt(uv_work)).corners(_blank(CELL.guidance))  # full size
    peak_cells = np.floor(to_cells(uv_work, 4) + 0.5).astype(int)  # where PeaksAt peaks
    assert found.cell.tolist() == peak_cells.tolist()


def test_four_views_run_the_network_on_the_image_turned_four_ways():
    net = PeaksAt([None] * 4)
    Locator(CELL, net, LocateConfig(views=4)).corners(_blank())
    assert net.calls == [(1, 1, 496, 656), (1, 1, 656, 496)] * 2
    with pytest.raises(ValueError, match="views"):
        LocateConfig(views=3)


def test_missing_corners():
    T = _unit()
    uv = list(_seen(T))
    uv[3] = None
    plane = Locator(CELL, PeaksAt(uv), LocateConfig(pose="auto")).locate(_blank(), LARGE)
    assert plane.located and plane.pose_method == "plane" and "BL not found" in plane.reason
    assert se3.pose_difference(plane.T_eth_object, T)[0] < 0.05
    strict = Locator(CELL, PeaksAt(uv), LocateConfig(pose="pnp")).locate(_blank(), LARGE)
    assert not strict.located and strict.reason == "corners not found: BL"
    assert strict.targets == []
    none = Locator(CELL, PeaksAt([None] * 4)).locate(_blank(), LARGE)
    assert not none.located and none.reason.startswith("no unit") and none.targets == []


def test_a_corner_the_visibility_head_calls_hidden_is_not_used():
    T = _unit()
    uv = list(_seen(T))
    without = Locator(CELL, PeaksAt([*uv[:3], None]), LocateConfig(pose="auto"))
    without = without.locate(_blank(), LARGE)
    head = PeaksAt(uv, seen=[0.9, 0.6, 0.5, 0.1])  # BL under 0.5: hidden; BR at it: seen
    loc = Locator(CELL, head, LocateConfig(pose="auto")).locate(_blank(), LARGE)
    assert loc.found.tolist() == [True, True, True, False]
    assert loc.located and loc.pose_method == "plane" == without.pose_method
    assert "BL (called hidden) not found" in loc.reason
    np.testing.assert_allclose(loc.T_eth_object, without.T_eth_object, atol=1e-9)
    bl = loc.to_json()["corners"][3]
    assert bl["called_hidden"] and not bl["found"] and bl["seen"] == pytest.approx(0.1)
    assert loc.to_json()["corners"][2]["seen"] == pytest.approx(0.5)
    # The overlay marks it with a cross (centre in BL's colour), as a corner set aside.
    p = tuple(np.round(uv[3]).astype(int))
    assert draw_location(_blank(), loc, WORK, LARGE)[p[1], p[0]].tolist() == list(CORNER_BGR[3])
    assert draw_location(_blank(), without, WORK, LARGE)[p[1], p[0]].tolist() != list(CORNER_BGR[3])
    # Four corners all called hidden: something is there, not "no unit".
    none = Locator(CELL, PeaksAt(uv, seen=[0.2] * 4)).locate(_blank(), LARGE)
    assert not none.located and none.targets == []
    assert none.reason == "corners not found: " + ", ".join(
        f"{n} (called hidden)" for n in ("TL", "TR", "BR", "BL")
    )


def test_the_outline_places_a_unit_from_three_corners_not_from_two():
    """BL not found: the outline fit places the unit from the other three. BR not found
    as well: by default (min_corners 3) no targets; with min_corners 2, the outline
    fit places it from two."""
    T = _unit(xy=(20.0, -20.0), yaw_deg=28.0)
    image = render_plate(LARGE, T, WORK.K, WORK.dist, (WORK.width_px, WORK.height_px))
    image = (image * 255).round().astype(np.uint8)
    uv = list(_seen(T))
    uv[3] = None
    three = Locator(CELL, PeaksAt(uv)).locate(image, LARGE)
    assert three.located and three.pose_method == "edges"
    assert three.reason == "from 3 corners (BL not found)"
    assert se3.pose_difference(three.T_eth_object, T)[0] < 0.5
    uv[2] = None
    two = Locator(CELL, PeaksAt(uv)).locate(image, LARGE)
    assert not two.located and two.reason == "corners not found: BR, BL" and two.targets == []
    loose = Locator(CELL, PeaksAt(uv), LocateConfig(min_corners=2)).locate(image, LARGE)
    assert loose.located and loose.pose_method == "edges"
    assert loose.reason == "from 2 corners (BR, BL not found)"


def test_a_wrong_type_or_a_tilted_unit_gets_no_targets():
    compact = CATALOGUE.get("compact-700")
    wrong = Locator(CELL, PeaksAt(_seen(_unit()))).locate(_blank(), compact)
    assert not wrong.located and "measures" in wrong.reason and "compact-700" in wrong.reason
    tilted = _unit(tilt_deg=4.0)
    loc = Locator(CELL, PeaksAt(_seen(tilted))).locate(_blank(), LARGE)
    assert not loc.located and loc.reason.startswith("not seated flat")
    assert loc.tilt_deg == pytest.approx(4.0, abs=0.05) and loc.targets == []


def test_mirrored_corners_are_refused():
    uv = _seen(_unit())[[1, 0, 3, 2]]  # TL <-> TR, BR <-> BL: a mirror image
    loc = Locator(CELL, PeaksAt(uv)).locate(_blank(), LARGE)
    assert not loc.located and "wrong way" in loc.reason


def test_the_outline_refines_the_pose_far_past_the_corners():
    """Corners half a working pixel off leave PnP millimetres out; the plate's outline,
    drawn exactly in the image, brings the pose back to a few hundredths of one."""
    T = _unit(xy=(20.0, -20.0), yaw_deg=28.0, tilt_deg=0.6)
    image = render_plate(LARGE, T, WORK.K, WORK.dist, (WORK.width_px, WORK.height_px))
    uv = _seen(T) + np.array([[0.5, -0.4], [-0.5, 0.3], [0.4, 0.5], [-0.3, -0.5]])
    loc = Locator(CELL, PeaksAt(uv)).locate((image * 255).round().astype(np.uint8), LARGE)
    assert (
        loc.located and loc.pose_method == "edges" and set(loc.poses) == {"pnp", "plane", "edges"}
    )
    d_pnp, a_pnp = se3.pose_difference(loc.poses["pnp"].T_eth_object, T)
    d_mm, a_rad = se3.pose_difference(loc.T_eth_object, T)
    assert d_pnp > 2.0 and np.degrees(a_pnp) > 0.2  # what the corners alone give
    assert d_mm < 0.3 and np.degrees(a_rad) < 0.02, (d_mm, np.degrees(a_rad))
    assert loc.tilt_deg == pytest.approx(0.6, abs=0.02)
    outline = loc.to_json()["poses"]["edges"]["outline"]
    assert set(outline["points"]) == {"back", "right", "front", "left"} and outline["rms_px"] < 0.1
    # Without an outline in the image: "auto" falls back on the plane; "edges" says why not.
    auto = Locator(CELL, PeaksAt(uv)).locate(_blank(), LARGE)
    assert auto.located and auto.pose_method == "plane" and "edges" not in auto.poses
    strict = Locator(CELL, PeaksAt(uv), LocateConfig(pose="edges")).locate(_blank(), LARGE)
    assert not strict.located and strict.reason.startswith("the top plate's outline: too little")


def test_an_outline_at_the_wrong_height_is_not_trusted():
    """A unit 12 mm taller than its type: the outline fits, with the corners, a plate
    12 mm too high, which the pose on the belt cannot see. Not used, and the reason
    says why."""
    T_belt = T_belt_object_on_belt(LARGE, np.array([20.0, -20.0]), np.radians(28.0))
    T = se3.compose(T_ETH_BELT, se3.translation([0.0, 0.0, 12.0]), T_belt)
    image = render_plate(LARGE, T, WORK.K, WORK.dist, (WORK.width_px, WORK.height_px))
    image = (image * 255).round().astype(np.uint8)
    loose = LocateConfig(size_tolerance_mm=40.0)  # the corners' spacing lets it pass
    loc = Locator(CELL, PeaksAt(_seen(T)), loose).locate(image, LARGE)
    assert loc.located and "edges" not in loc.poses and loc.pose_method == "plane"
    assert "outline not used: it puts the plate 712 mm above the belt" in loc.reason
    strict = LocateConfig(size_tolerance_mm=40.0, pose="edges")
    out = Locator(CELL, PeaksAt(_seen(T)), strict).locate(image, LARGE)
    assert not out.located and out.reason.startswith("the top plate's outline: it puts")


def test_a_corner_off_the_outline_is_set_aside():
    """BL found 4 working pixels along the front edge from the true corner (where an
    occluder's side would meet the edge): its prior drags the fit; set aside (8 corner
    sigmas off the outline's corner, limit 4), the other three and the outline place
    the unit. When the others are too few (min_corners), no targets."""
    T = _unit(xy=(20.0, -20.0), yaw_deg=28.0)
    image = render_plate(LARGE, T, WORK.K, WORK.dist, (WORK.width_px, WORK.height_px))
    image = (image * 255).round().astype(np.uint8)
    uv = _seen(T)
    along_front = (uv[2] - uv[3]) / np.linalg.norm(uv[2] - uv[3])
    uv[3] = uv[3] + 4.0 * along_front
    loc = Locator(CELL, PeaksAt(uv)).locate(image, LARGE)
    assert loc.located and loc.pose_method == "edges" and "pnp" not in loc.poses
    assert loc.reason.startswith("from 3 corners (BL set aside, ")
    assert set(loc.set_aside_px) == {"BL"} and 3.0 < loc.set_aside_px["BL"] < 5.0
    assert loc.recheck_mm is not None and loc.recheck_mm < 0.05  # from three: rechecked
    corners = {c["name"]: c for c in loc.to_json()["corners"]}
    assert corners["BL"]["set_aside"] and not corners["BL"]["found"]
    assert not corners["TL"]["set_aside"] and corners["TL"]["found"]
    d_mm, a_rad = se3.pose_difference(loc.T_eth_object, T)
    assert d_mm < 0.3 and np.degrees(a_rad) < 0.03, (d_mm, np.degrees(a_rad))
    # The overlay marks it with a cross (centre in BL's colour), not a found corner's ring.
    bl = tuple(np.round(uv[3]).astype(int))
    drawn = draw_location(image, loc, WORK, LARGE)
    assert drawn[bl[1], bl[0]].tolist() == list(CORNER_BGR[3])
    kept = Locator(CELL, PeaksAt(uv), LocateConfig(stray_corner_sigma=20.0)).locate(image, LARGE)
    assert draw_location(image, kept, WORK, LARGE)[bl[1], bl[0]].tolist() != list(CORNER_BGR[3])
    assert kept.located and kept.set_aside_px == {} and kept.reason == ""
    assert se3.pose_difference(kept.T_eth_object, T)[0] > 2 * d_mm
    uv3 = list(uv)
    uv3[0] = None  # TL not found: without BL two are left, too few to trust
    three = Locator(CELL, PeaksAt(uv3)).locate(image, LARGE)
    assert not three.located and three.targets == [] and three.set_aside_px == {}
    assert three.reason.startswith("BL is 3.") and three.reason.endswith(
        "px from the outline's corner, and without it 2 corners are too few"
    )


def test_a_corner_off_the_plates_parallelogram_is_completed_where_the_outline_decides():
    """BR found 7.5 working pixels off (1.8 % of |BL - TR|, past the parallelogram's 1.2 %)
    with the lowest score: with the pose from the outline (locate.yaml's edges) it is
    put back from the other three and the outline confirms it: four corners place the
    unit. Without the completion (locate.yaml's default) BR is set aside and three do;
    with a pose from the corners alone (auto, pnp) it is never completed: a tilted unit
    looks the same."""
    T = _unit(xy=(20.0, -20.0), yaw_deg=28.0)
    image = render_plate(LARGE, T, WORK.K, WORK.dist, (WORK.width_px, WORK.height_px))
    image = (image * 255).round().astype(np.uint8)
    uv = _seen(T)
    off = uv.copy()
    off[2] += [4.5, 6.0]
    net = PeaksAt(off, scores=(0.97, 0.95, 0.88, 0.96))
    loc = Locator(CELL, net, ON).locate(image, LARGE)
    assert loc.completed.tolist() == [False, False, True, False]
    np.testing.assert_allclose(loc.uv_px[2], uv[2], atol=0.05)  # a flat plate: exact
    assert loc.located and loc.reason == "" and loc.set_aside_px == {}
    corners = {c["name"]: c for c in loc.to_json()["corners"]}
    assert corners["BR"]["completed"] and corners["BR"]["found"]
    assert not any(corners[n]["completed"] for n in ("TL", "TR", "BL"))
    d_mm, a_rad = se3.pose_difference(loc.T_eth_object, T)
    assert d_mm < 0.3 and np.degrees(a_rad) < 0.03, (d_mm, np.degrees(a_rad))
    # The overlay marks it with a square in BR's colour, at the completed position.
    drawn = draw_location(image, loc, WORK, LARGE)
    q = np.round(loc.uv_px[2]).astype(int) + np.array([6, 0])  # the square's right side
    assert drawn[q[1], q[0]].tolist() == list(CORNER_BGR[2])
    plain = LocateConfig(pose="edges")
    without = Locator(CELL, PeaksAt(off, scores=net.scores), plain).locate(image, LARGE)
    assert not without.completed.any() and set(without.set_aside_px) == {"BR"}
    assert without.located and without.reason.startswith("from 3 corners (BR set aside")
    for pose in ("auto", "pnp"):
        config = LocateConfig(pose=pose, complete_parallelogram=True)
        other = Locator(CELL, PeaksAt(off, scores=net.scores), config)
        assert not other.corners(image).completed.any()
    # Only the corners used take part: with BL called hidden, three are left.
    hidden = PeaksAt(off, seen=[1.0, 1.0, 1.0, 0.2], scores=net.scores)
    assert not Locator(CELL, hidden, ON).corners(image).completed.any()


def test_a_tilted_unit_is_refused_though_its_corners_are_completed():
    """Tilted by 3 deg or more, a plate's corners are over 1.2 % off a parallelogram, as
    if one were put off: the lowest-scored is completed, but the outline fit, which sees
    the tilted edges, is not trusted (it does not hold the plate's turn, or it puts the
    plate too high): no targets, as without the completion."""
    for tilt_deg in (3.0, 6.0):
        T = _unit(xy=(20.0, -20.0), yaw_deg=28.0, tilt_deg=tilt_deg)
        image = render_plate(LARGE, T, WORK.K, WORK.dist, (WORK.width_px, WORK.height_px))
        image = (image * 255).round().astype(np.uint8)
        for scores in ((0.97, 0.95, 0.88, 0.96), (0.87, 0.95, 0.98, 0.96)):
            net = PeaksAt(_seen(T), scores=scores)
            loc = Locator(CELL, net, ON).locate(image, LARGE)
            assert loc.completed.tolist() == [s == min(scores) for s in scores]
            assert not loc.located and loc.targets == []
            assert loc.reason.startswith("the top plate's outline: "), loc.reason
            plain = LocateConfig(pose="edges")
            without = Locator(CELL, PeaksAt(_seen(T), scores=scores), plain).locate(image, LARGE)
            assert not without.located and not without.completed.any()


def test_a_corner_far_off_pulls_the_outline_no_harder_than_one_two_sigmas_off():
    """BL found d working pixels along the front edge from the true corner, every other
    check out of the way. Gaussian prior: the fit's error grows with d (3 px drags it
    three times as far as 1 px). Huber's at 2 sigmas (1 px): up to 1 px the same fit to
    the last digit; at 3 px the pull is capped at about a 1 px corner's, and the fit shows
    the corner nearly the whole 3 px off the outline's."""
    T = _unit(xy=(20.0, -20.0), yaw_deg=28.0)
    image = render_plate(LARGE, T, WORK.K, WORK.dist, (WORK.width_px, WORK.height_px))
    image = (image * 255).round().astype(np.uint8)

    def fit(d_px, huber):
        uv = _seen(T)
        uv[3] = uv[3] + d_px * (uv[2] - uv[3]) / np.linalg.norm(uv[2] - uv[3])
        config = LocateConfig(corner_huber_sigma=huber, stray_corner_sigma=20.0)
        loc = Locator(CELL, PeaksAt(uv), config).locate(image, LARGE)
        assert loc.located and loc.pose_method == "edges"
        off_px = corner_offsets_px(WORK, loc.T_eth_object, LARGE, loc.uv_px)[3]
        return se3.pose_difference(loc.T_eth_object, T)[0], off_px

    gauss_1, gauss_3 = fit(1.0, None), fit(3.0, None)
    huber_1, huber_3 = fit(1.0, 2.0), fit(3.0, 2.0)
    assert huber_1 == gauss_1
    assert gauss_3[0] == pytest.approx(3 * gauss_1[0], rel=0.15)
    assert huber_3[0] < 1.3 * huber_1[0] and huber_3[0] < 0.5 * gauss_3[0]
    assert huber_3[1] == pytest.approx(3.0, abs=0.1) and huber_3[1] > gauss_3[1]


def _bulge(image, a_px, b_px, inside_px, width_px, value=0.8):
    """image with a strip of plate grey ``width_px`` wide just outside the edge from
    a_px to b_px (working pixels, a the hidden corner), over 25-50 % of its length from
    a: what an occluder's side next to a hidden corner looks like to the edge search."""
    along = (b_px - a_px) / np.linalg.norm(b_px - a_px)
    length = np.linalg.norm(b_px - a_px)
    out = np.array([along[1], -along[0]])
    if np.dot(out, a_px - inside_px) < 0:
        out = -out
    p0, p1 = a_px + 0.25 * length * along, a_px + 0.5 * length * along
    strip = np.array([p0 - out, p1 - out, p1 + width_px * out, p0 + width_px * out])
    mask = np.zeros(image.shape, np.uint8)
    cv2.fillConvexPoly(mask, np.round(strip * 16).astype(np.int32), 1, cv2.LINE_AA, 4)
    return np.where(mask > 0, value, image).astype(np.float32)


def test_a_pose_that_leans_on_the_edges_next_to_a_hidden_corner_is_refused():
    """BL not found, and a false edge 4 px outside the front and left edges over 25-50 %
    of their length from BL (the part the pose's own fit keeps, the recheck leaves
    out): the pose leans on it, 3.7 mm off at the plate's corners; fitted again
    without it, the plate's corners move by as much, over the 3 mm limit: no targets.
    On the clean image the two fits agree; with four corners there is no recheck."""
    T = _unit(xy=(20.0, -20.0), yaw_deg=28.0)
    clean = render_plate(LARGE, T, WORK.K, WORK.dist, (WORK.width_px, WORK.height_px))
    uv = _seen(T)
    image = _bulge(clean, uv[3], uv[2], uv.mean(0), 4.0)
    image = _bulge(image, uv[3], uv[0], uv.mean(0), 4.0)
    image = (cv2.GaussianBlur(image, (0, 0), 0.7) * 255).round().astype(np.uint8)
    peaks = list(uv)
    peaks[3] = None
    corners = LARGE.top_plate_corners_mm
    unchecked = Locator(CELL, PeaksAt(peaks), LocateConfig(recheck_mm=0.0)).locate(image, LARGE)
    assert unchecked.located and unchecked.recheck_mm is None
    leaning_mm = corner_shift_mm(unchecked.T_eth_object, T, corners)
    assert leaning_mm > 3.3, leaning_mm
    loc = Locator(CELL, PeaksAt(peaks)).locate(image, LARGE)
    assert not loc.located and loc.targets == [] and loc.T_eth_object is None
    assert abs(loc.recheck_mm - leaning_mm) < 0.3, (loc.recheck_mm, leaning_mm)
    assert loc.reason == (
        "unsure: with more of the edges next to BL left out, the plate's corners move "
        f"{loc.recheck_mm:.1f} mm (limit 3)"
    )
    assert loc.to_json()["recheck_mm"] == loc.recheck_mm
    edges = Locator(CELL, PeaksAt(peaks), LocateConfig(pose="edges")).locate(image, LARGE)
    assert not edges.located and edges.reason == loc.reason
    plane = Locator(CELL, PeaksAt(peaks), LocateConfig(pose="plane")).locate(image, LARGE)
    assert plane.located and plane.recheck_mm is None  # the corners' pose has no outline
    clean8 = (clean * 255).round().astype(np.uint8)
    fine = Locator(CELL, PeaksAt(peaks)).locate(clean8, LARGE)
    assert fine.located and fine.recheck_mm < 0.05
    assert fine.reason == "from 3 corners (BL not found)"
    four = Locator(CELL, PeaksAt(uv)).locate(clean8, LARGE)
    assert four.located and four.recheck_mm is None


def _no_edge_beyond(image, a_px, b_px, inside_px, width_px=12.0, value=0.8):
    """image with plate grey ``width_px`` beyond the edge from a_px to b_px (working
    pixels) and a little past its ends: no edge left there for the outline fit."""
    along = (b_px - a_px) / np.linalg.norm(b_px - a_px)
    out = np.array([along[1], -along[0]])
    if np.dot(out, a_px - inside_px) < 0:
        out = -out
    a, b = a_px - 10 * along, b_px + 10 * along
    band = np.array([a - out, b - out, b + width_px * out, a + width_px * out])
    mask = np.zeros(image.shape, np.uint8)
    cv2.fillConvexPoly(mask, np.round(band * 16).astype(np.int32), 1, cv2.LINE_AA, 4)
    return np.where(mask > 0, value, image).astype(np.float32)


def test_a_corner_found_where_neither_of_its_edges_is_seen_is_checked_without_it():
    """The front and left edges (BL's) lost against a ground of the plate's grey, and
    BL found 3 px outwards of its place (where a hidden corner's peak lies): the fit
    follows it unopposed, 3.9 mm off at the plate's corners. Fitted again without BL
    (TL, TR, BR and the back and right edges), the corners move by as much: no targets.
    BL found in its place: the two fits agree and the unit is placed from four. (The
    turn check is off: with two of its edges lost, this working-resolution fit holds the
    plate's turn to 0.24 deg, and max_turn_sigma_deg would refuse it first.)"""
    no_turn_check = LocateConfig(max_turn_sigma_deg=None)
    T = _unit(xy=(20.0, -20.0), yaw_deg=28.0)
    clean = render_plate(LARGE, T, WORK.K, WORK.dist, (WORK.width_px, WORK.height_px))
    uv = _seen(T)
    image = _no_edge_beyond(clean, uv[2], uv[3], uv.mean(0))
    image = _no_edge_beyond(image, uv[3], uv[0], uv.mean(0))
    image = (image * 255).round().astype(np.uint8)
    corners = LARGE.top_plate_corners_mm
    true_bl = Locator(CELL, PeaksAt(list(uv)), no_turn_check).locate(image, LARGE)
    assert true_bl.located and true_bl.reason == "", true_bl.reason
    assert true_bl.poses["edges"].outline["points"]["front"] == 0
    assert true_bl.poses["edges"].outline["points"]["left"] == 0
    assert true_bl.recheck_mm < 0.05 and corner_shift_mm(true_bl.T_eth_object, T, corners) < 0.05
    peaks = list(uv)
    peaks[3] = uv[3] + 3.0 * (uv[3] - uv.mean(0)) / np.linalg.norm(uv[3] - uv.mean(0))
    unchecked = Locator(
        CELL, PeaksAt(peaks), LocateConfig(recheck_mm=0.0, max_turn_sigma_deg=None)
    ).locate(image, LARGE)
    assert unchecked.located and unchecked.recheck_mm is None and unchecked.set_aside_px == {}
    leaning_mm = corner_shift_mm(unchecked.T_eth_object, T, corners)
    assert leaning_mm > 3.5, leaning_mm
    loc = Locator(CELL, PeaksAt(peaks), no_turn_check).locate(image, LARGE)
    assert not loc.located and loc.targets == []
    assert abs(loc.recheck_mm - leaning_mm) < 0.1, (loc.recheck_mm, leaning_mm)
    assert loc.reason == (
        "unsure: BL is found where neither of its edges is seen, and without it the "
        f"plate's corners move {loc.recheck_mm:.1f} mm (limit 3)"
    )
    three = list(peaks)
    three[0] = None  # TL not found either: without BL two corners are left
    few = Locator(CELL, PeaksAt(three), no_turn_check).locate(image, LARGE)
    assert not few.located and few.reason == (
        "unsure: BL is found where neither of its edges is seen, and without it 2 corners "
        "are too few"
    )
    turn = Locator(CELL, PeaksAt(list(uv))).locate(image, LARGE)  # the default: checked
    assert "edges" not in turn.poses and turn.reason.startswith(
        "outline not used: it holds the plate's turn to 0.2"
    )


def test_corner_shift_is_the_largest_distance():
    """Two poses a pure 10 mm shift and a 90 deg turn apart: worked by hand."""
    pts = np.array([[0.0, 0.0, 0.0], [100.0, 0.0, 0.0]])
    shifted = se3.translation([0.0, 10.0, 0.0])
    assert corner_shift_mm(np.eye(4), shifted, pts) == pytest.approx(10.0)
    turned = se3.make_T(se3.Rz(np.pi / 2), [0, 0, 0])  # (100, 0, 0) -> (0, 100, 0)
    assert corner_shift_mm(np.eye(4), turned, pts) == pytest.approx(100.0 * np.sqrt(2))


def test_a_type_the_corners_cannot_be_is_tried_only_when_no_type_is_located(monkeypatch):
    """locate_any runs the pose of a type only where some set of the corners that the
    pose may end on (down to min_corners) has its spacing; the others would fail the
    size check. With the unit located, that is the one type, and the result is locate's
    for it; with none located, every type is tried, as before the screen."""
    products = list(CATALOGUE.products)
    T = _unit(xy=(20.0, -20.0), yaw_deg=28.0)
    image = render_plate(LARGE, T, WORK.K, WORK.dist, (WORK.width_px, WORK.height_px))
    image = (image * 255).round().astype(np.uint8)
    uv = _seen(T)
    locator = Locator(CELL, PeaksAt(uv))
    found = locator.corners(image)
    assert [locator.spacing_may_fit(found, p) for p in products] == [p is LARGE for p in products]
    stray = uv.copy()  # BL where an occluder meets the front edge: three still fit
    stray[3] += 4.0 * (uv[2] - uv[3]) / np.linalg.norm(uv[2] - uv[3])
    assert Locator(CELL, PeaksAt(stray)).spacing_may_fit(
        Locator(CELL, PeaksAt(stray)).corners(image), LARGE
    )
    tried = []
    original = Locator.from_corners

    def spy(self, found, product, t_start=None):
        tried.append(product.name)
        return original(self, found, product, t_start)

    monkeypatch.setattr(Locator, "from_corners", spy)
    loc = locator.locate_any(image, products)
    assert tried == ["large-955"] and loc.located and loc.product == "large-955"
    np.testing.assert_array_equal(loc.T_eth_object, locator.locate(image, LARGE).T_eth_object)
    tried.clear()
    tilted = Locator(CELL, PeaksAt(_seen(_unit(tilt_deg=4.0))))  # not seated flat: no type
    none = tilted.locate_any(_blank(), products)
    assert sorted(tried) == sorted(p.name for p in products) and not none.located
    first = tilted.locate(_blank(), products[0])
    assert none.product == first.product and none.reason == first.reason


def test_an_outline_fit_that_does_not_hold_the_plates_turn_is_not_trusted():
    """max_turn_sigma_deg: the largest 1-sigma rotation of the fit's covariance, about
    any of the camera's axes, set here by hand (0.1 and 0.2 deg); None checks nothing."""
    T_belt_object = T_belt_object_on_belt(LARGE, np.array([0.0, 0.0]), 0.3)
    points = {"back": 40, "right": 20, "front": 40, "left": 20}

    def fit(turn_deg):
        cov = np.diag([np.radians(0.01), np.radians(turn_deg), np.radians(0.02), 0.1, 0.1, 0.1])
        return EdgeFit(np.eye(4), points, 0.1, 0.1, cov**2)

    def problem(turn_deg, limit):
        return outline_fit_problem(fit(turn_deg), 0.2, T_belt_object, LARGE, 0.25, 0.5, 10.0, limit)

    assert problem(0.1, 0.15) == "" and problem(0.2, None) == ""
    why = "it holds the plate's turn to 0.20 deg only (1 sigma; at most 0.15)"
    assert problem(0.2, 0.15) == why
    assert turn_sigma_deg(fit(0.2)) == pytest.approx(0.2, rel=1e-12)
    assert turn_sigma_deg(fit(0.005)) == pytest.approx(0.02, rel=1e-12)  # the largest axis


def test_a_refusal_for_the_turn_says_so():
    """Location.turn_sigma_deg is the outline fit's turn (turn_sigma_deg). With pose
    "edges" and a limit under it the unit is refused for the turn (turn_refused: the
    wide cell leaves such a unit to its joint fit); refused for anything else, or with
    "auto", which falls back on the plane pose, it is not."""
    T = _unit(xy=(20.0, -20.0), yaw_deg=28.0)
    image = render_plate(LARGE, T, WORK.K, WORK.dist, (WORK.width_px, WORK.height_px))
    image = (image * 255).round().astype(np.uint8)
    edges = LocateConfig(pose="edges")
    loc = Locator(CELL, PeaksAt(_seen(T)), edges).locate(image, LARGE)
    assert loc.located and not loc.turn_refused and 0 < loc.turn_sigma_deg < 0.15
    assert loc.to_json()["turn_sigma_deg"] == loc.turn_sigma_deg
    limit = 0.9 * loc.turn_sigma_deg
    tight = LocateConfig(pose="edges", max_turn_sigma_deg=limit)
    refused = Locator(CELL, PeaksAt(_seen(T)), tight).locate(image, LARGE)
    assert not refused.located and refused.turn_refused and refused.targets == []
    assert refused.turn_sigma_deg == loc.turn_sigma_deg
    assert refused.reason.startswith("the top plate's outline: it holds the plate's turn")
    auto = LocateConfig(pose="auto", max_turn_sigma_deg=limit)
    fallback = Locator(CELL, PeaksAt(_seen(T)), auto).locate(image, LARGE)
    assert fallback.located and fallback.pose_method == "plane" and not fallback.turn_refused
    assert fallback.reason.startswith("outline not used: it holds the plate's turn")
    other = LocateConfig(pose="edges", max_turn_sigma_deg=limit, height_tolerance_mm=1e-9)
    wrong = Locator(CELL, PeaksAt(_seen(T)), other).locate(image, LARGE)
    assert not wrong.located and wrong.turn_refused  # the turn is checked first
    over = LocateConfig(pose="edges", height_tolerance_mm=1e-9)
    high = Locator(CELL, PeaksAt(_seen(T)), over).locate(image, LARGE)
    assert not high.located and not high.turn_refused and "above the belt" in high.reason
