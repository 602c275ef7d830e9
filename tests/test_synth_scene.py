"""Drawing scenes: where units stand, how many images are empty, the camera's error."""

import numpy as np
import pytest
import yaml

from data_synth.config import SynthSetup
from data_synth.scene import Synthesizer, kelvin_rgb, rectangles_overlap
from mixline import se3
from mixline.config import CONFIG_DIR
from mixline.yamlio import ConfigError

N = 160


def _setup(tmp_path, **sections) -> SynthSetup:
    """configs/synth.yaml with some sections changed, written beside copies of the cell
    and catalogue."""
    data = yaml.safe_load((CONFIG_DIR / "synth.yaml").read_text())
    for key, value in sections.items():
        data[key] = {**data.get(key, {}), **value}
    data["cell"] = str(CONFIG_DIR / "cell.yaml")
    data["products"] = str(CONFIG_DIR / "products.yaml")
    path = tmp_path / "synth.yaml"
    path.write_text(yaml.safe_dump(data))
    return SynthSetup(path)


@pytest.fixture(scope="module")
def samples():
    synth = Synthesizer(SynthSetup(), seed=11)
    return synth, [synth.sample(i) for i in range(N)]


def test_units_stand_in_the_usable_area_tilted_at_most_one_degree(samples, cell):
    synth, drawn = samples
    T_belt_base = se3.invert(cell.T_base_belt)
    lo, hi = cell.usable_area_mm.T
    units = [s for s in drawn if s.product is not None]
    for s in units:
        T_belt_object = se3.compose(T_belt_base, s.T_base_object)
        xy = se3.transform_points(T_belt_object, s.product.top_plate_corners_mm)[:, :2]
        assert np.all(xy >= lo - 10) and np.all(xy <= hi + 10)  # tilt moves corners < 10 mm
        tilt = np.degrees(np.arccos(np.clip(T_belt_object[2, 2], -1, 1)))
        assert tilt <= 1.0 + 1e-9
        # The bottom stays on the belt: its lowest corner within tilt of z = 0.
        bottom = se3.transform_points(T_belt_object, s.product.box_corners_mm[4:])[:, 2]
        assert abs(bottom.min()) < 10.0
    yaws = [
        np.degrees(np.arctan2(*se3.compose(T_belt_base, s.T_base_object)[[1, 0], 0])) % 360
        for s in units
    ]
    assert np.histogram(yaws, bins=4, range=(0, 360))[0].min() >= len(units) / 8  # all round
    assert {s.product.name for s in units} == set(synth.setup.product_names)


def test_about_five_percent_of_images_are_empty(samples):
    _, drawn = samples
    empty = sum(s.product is None for s in drawn)
    # Binomial(160, 0.05): mean 8, P(outside 1..19) < 0.1 %.
    assert 1 <= empty <= 19


def test_camera_pose_error_has_the_configured_size(samples, cell):
    _, drawn = samples
    rot_deg, shift_mm = [], []
    for s in drawn:
        delta = se3.compose(se3.invert(cell.T_base_eth), s.T_base_eth)
        rot_deg.append(np.degrees(se3.axis_angle_from_R(delta[:3, :3])))
        shift_mm.append(delta[:3, 3])
    # Defaults: 0.15 deg and 2 mm standard deviation per axis.
    assert np.std(rot_deg, axis=0) == pytest.approx([0.15] * 3, rel=0.3)
    assert np.std(shift_mm, axis=0) == pytest.approx([2.0] * 3, rel=0.3)


def test_same_seed_and_index_give_the_same_scene():
    a, b = Synthesizer(SynthSetup(), 5), Synthesizer(SynthSetup(), 5)
    for i in (0, 7):
        sa, sb = a.sample(i), b.sample(i)
        np.testing.assert_array_equal(sa.T_base_eth, sb.T_base_eth)
        assert [p.part.name for p in sa.scene.placed] == [p.part.name for p in sb.scene.placed]
        assert sa.sensor == sb.sensor
        # The unit and every part where it was, as it looked.
        assert (sa.T_base_object is None) == (sb.T_base_object is None)
        if sa.T_base_object is not None:
            np.testing.assert_array_equal(sa.T_base_object, sb.T_base_object)
        for pa, pb in zip(sa.scene.placed, sb.scene.placed, strict=True):
            np.testing.assert_array_equal(pa.T_world_part, pb.T_world_part)
            assert pa.look == pb.look
    assert not np.array_equal(a.sample(1).T_base_eth, a.sample(2).T_base_eth)


def test_empty_fraction_and_yaw_range_are_obeyed(tmp_path):
    synth = Synthesizer(
        _setup(
            tmp_path,
            unit={
                "empty_fraction": 0.0,
                "yaw_deg": [80, 100],
                "tilt_max_deg": 0.0,
                "products": ["large-955"],
            },
        ),
        1,
    )
    for i in range(15):
        s = synth.sample(i)
        assert s.product.name == "large-955"
        T = se3.compose(se3.invert(synth.cell.T_base_belt), s.T_base_object)
        assert 80 <= np.degrees(np.arctan2(T[1, 0], T[0, 0])) <= 100
        assert T[2, 2] == pytest.approx(1.0)
    none = Synthesizer(_setup(tmp_path, unit={"empty_fraction": 1.0}), 1)
    assert all(none.sample(i).product is None for i in range(5))


def test_units_placed_for_the_rail_show_a_corner_over_it(tmp_path, cell):
    unit = {"empty_fraction": 0.0, "tilt_max_deg": 0.0, "rail_corner_probability": 1.0}
    synth = Synthesizer(_setup(tmp_path, unit=unit), 1)
    half = synth.belt_half_width_mm
    eye = se3.transform_points(se3.invert(cell.T_base_belt), cell.T_base_eth[None, :3, 3])[0]
    sides = []
    for i in range(12):
        s = synth.sample(i)
        T = se3.compose(se3.invert(cell.T_base_belt), s.T_base_object)
        plate = se3.transform_points(T, s.product.top_plate_corners_mm)
        assert np.all(np.abs(plate[:, 1]) <= half + 1e-6)  # the unit stands on the belt
        # The sight line from the camera through one of the corners meets a rail's top.
        y = [(eye + (60.0 - eye[2]) / (c[2] - eye[2]) * (c - eye))[1] for c in plate]
        over = [y_k for y_k in y if half - 1e-6 <= abs(y_k) <= half + 70 + 1e-6]
        assert over  # (a large unit may show one over each rail)
        sides.append(over[0] > 0)
    assert 0 < sum(sides) < len(sides)  # both rails, not always one
    # At 0 the key changes nothing: the same fingerprint as a config without it.
    without = _setup(tmp_path).fingerprint()
    assert _setup(tmp_path, unit={"rail_corner_probability": 0.0}).fingerprint() == without
    assert _setup(tmp_path, unit={"rail_corner_probability": 0.5}).fingerprint() != without


def test_rail_corners_names_the_corner_put_over_the_rail(tmp_path, cell):
    unit = {
        "empty_fraction": 0.0,
        "tilt_max_deg": 0.0,
        "rail_corner_probability": 1.0,
        "rail_corners": ["BR"],
    }
    synth = Synthesizer(_setup(tmp_path, unit=unit), 3)
    half = synth.belt_half_width_mm
    eye = se3.transform_points(se3.invert(cell.T_base_belt), cell.T_base_eth[None, :3, 3])[0]
    for i in range(12):
        s = synth.sample(i)
        T = se3.compose(se3.invert(cell.T_base_belt), s.T_base_object)
        plate = se3.transform_points(T, s.product.top_plate_corners_mm)
        # BR, (W, 0, 0) in the object frame, lies farthest across the belt on its side
        side = np.sign(plate[2, 1])
        assert np.argmax(side * plate[:, 1]) == 2
        # ... and the camera sees it in front of that side's rail top (60 mm high).
        br = plate[2]
        y = (eye + (60.0 - eye[2]) / (br[2] - eye[2]) * (br - eye))[1]
        assert half - 1e-6 <= abs(y) <= half + 70 + 1e-6
    without = _setup(tmp_path).fingerprint()
    assert _setup(tmp_path, unit={"rail_corners": []}).fingerprint() == without
    assert _setup(tmp_path, unit={"rail_corners": ["BR"]}).fingerprint() != without
    with pytest.raises(ConfigError, match=r"unit\.rail_corners"):
        _setup(tmp_path, unit={"rail_corners": ["FR"]})


def test_rail_grey_sets_the_rails_look(tmp_path):
    synth = Synthesizer(_setup(tmp_path, scene={"rail_grey": [0.05, 0.2]}), 2)
    greys = [
        np.mean(p.look.rgb)
        for i in range(4)
        for p in synth.sample(i).scene.placed
        if p.part.kind == "rail"
    ]
    assert len(greys) >= 8  # both rails in every image
    # Each channel is the drawn grey times 1 + 5 % noise: the mean of three stays within
    # 25 % of the range (8 sigma).
    assert min(greys) >= 0.05 * 0.75 and max(greys) <= 0.2 * 1.25
    # At its default the key changes nothing: the fingerprint of a config without it.
    without = _setup(tmp_path).fingerprint()
    assert _setup(tmp_path, scene={"rail_grey": [0.3, 0.8]}).fingerprint() == without
    assert _setup(tmp_path, scene={"rail_grey": [0.05, 0.2]}).fingerprint() != without


def test_rectangles_overlap():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    assert rectangles_overlap(square, square + 0.5)
    assert not rectangles_overlap(square, square + np.array([1.01, 0.0]))
    diamond = np.array([[0, -1], [1, 0], [0, 1], [-1, 0]], float) * 0.7 + [1.9, 1.9]
    assert not rectangles_overlap(square, diamond)  # bounding boxes overlap, shapes do not


def test_kelvin_rgb_is_warm_to_cool():
    warm, cool = kelvin_rgb(3000), kelvin_rgb(6500)
    assert warm[0] == 1.0 and warm[2] < 0.7
    assert max(cool) == 1.0 and min(cool) > 0.9


def test_view_from_the_inspection_camera_at_the_label_target(tmp_path, cell):
    """Synthesizer.view renders a drawn scene from any camera: at the front label's preset
    viewpoint the inspection camera sees the sticker at 270 mm on its optical axis."""
    from mixline.camera import scaled_camera

    setup = _setup(
        tmp_path,
        unit={"empty_fraction": 0.0, "products": ["compact-700"]},
        scene={"distractors": [0, 0], "occluder_probability": 0.0, "neighbour_probability": 0.0},
    )
    synth = Synthesizer(setup, 3)
    sample = synth.sample(0)
    target = sample.product.target("front-label")
    T_base_eih = se3.compose(
        sample.T_base_object, target.T_object_target.T, se3.invert(target.T_eih_target.T)
    )
    eih = scaled_camera(cell.inspection, 0.25)
    view = synth.view(sample, eih, T_base_eih)
    cx, cy = np.rint(eih.K[:2, 2]).astype(int)
    assert view.depth_mm[cy, cx] == pytest.approx(268.8, abs=0.5)
    assert view.colour.shape == (eih.height_px, eih.width_px, 3)


def _ray_meets(triangles: np.ndarray, end: np.ndarray) -> bool:
    """Whether the segment from the camera (the origin) to ``end`` (3,) meets any of
    the triangles (T, 3, 3), all in the camera's frame (Moller-Trumbore)."""
    length = float(np.linalg.norm(end))
    d = end / length
    a, e1, e2 = (
        triangles[:, 0],
        triangles[:, 1] - triangles[:, 0],
        triangles[:, 2] - triangles[:, 0],
    )
    p = np.cross(d, e2)
    det = np.einsum("ij,ij->i", e1, p)
    ok = np.abs(det) > 1e-9
    inv = 1.0 / np.where(ok, det, 1.0)
    u = np.einsum("ij,ij->i", -a, p) * inv
    q = np.cross(-a, e1)
    v = (q @ d) * inv
    t = np.einsum("ij,ij->i", e2, q) * inv
    return bool(np.any(ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0) & (t < length)))


def test_hanging_cables_cross_a_corner_sight_line_below_the_camera(tmp_path):
    synth = Synthesizer(
        _setup(
            tmp_path,
            unit={"empty_fraction": 0.0},
            scene={"distractors": [0, 0], "occluder_probability": 1.0},
        ),
        2,
    )
    hanging = 0
    for i in range(40):
        s = synth.sample(i)
        T_eth_base = se3.invert(s.T_base_eth)
        for p in s.scene.placed:
            if p.part.name == "cable":
                hanging += 1
                xyz = se3.transform_points(
                    se3.compose(T_eth_base, p.T_world_part), p.part.mesh.vertices
                )
                assert xyz[:, 2].min() > 250.0  # well in front of the lens
                # It hides one of the plate's corners: that corner's line of sight from
                # the camera meets the cable on its way.
                T_eth_object = se3.compose(T_eth_base, s.T_base_object)
                corners = se3.transform_points(T_eth_object, s.product.top_plate_corners_mm)
                triangles = xyz[p.part.mesh.faces]
                assert sum(_ray_meets(triangles, c) for c in corners) == 1
    assert hanging >= 10


def test_exposures_of_one_rendering_differ_only_by_the_motion():
    synth = Synthesizer(SynthSetup(), 5)
    try:
        image, _ = synth.render(synth.sample(2))
        still, moving = synth.render_exposures(synth.sample(2), [(0.0, 0.0), (6.0, 0.0)])
    finally:
        synth.close()
    np.testing.assert_array_equal(still, image)  # no motion: render()'s image, its noise
    # The same noise: flat parts alike to a grey level, the edges smeared.
    d = np.abs(moving.astype(int) - still.astype(int))
    assert np.median(d) <= 1 and d.max() > 20
