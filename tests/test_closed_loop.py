"""The closed-loop cell in simulation (mixline.closed_loop)."""

import numpy as np
import pytest

from mixline import se3
from mixline.cell import Cell, T_belt_object_on_belt, gripper_pose
from mixline.closed_loop import (
    ALL,
    BUDGET,
    NONE,
    BeltSim,
    SecondLook,
    T_cam_target_reached,
    error_split,
    light_screen,
    second_look_move,
    summary,
    target_delta,
    target_error,
)
from mixline.config import load_catalogue
from mixline.robot import reached_flange

CELL = Cell.load()
CATALOGUE = load_catalogue()
PRODUCT = CATALOGUE.get("medium-860")


def test_a_targets_error_is_per_axis_in_the_camera():
    preset = PRODUCT.targets[0].T_eih_target.T  # (0, 0, 270) mm, (0, 0, 180) deg
    moved = se3.compose(
        se3.make_T(se3.Rz(np.radians(0.3)), [1.0, -2.0, 0.5]), preset
    )  # turned 0.3 deg about the camera's z, moved in the camera frame
    d_xyz, d_rpy = target_error(moved, preset)
    np.testing.assert_allclose(d_xyz, [1.0, 2.0, 0.5], atol=1e-9)
    np.testing.assert_allclose(d_rpy, [0.3, 0.0, 0.0], atol=1e-9)
    # Rx near +180 and -180 is the same angle: no 360 deg error.
    flipped = se3.compose(preset, se3.make_T(se3.Rx(np.radians(0.2)), [0, 0, 0]))
    assert target_error(flipped, preset)[1][2] == pytest.approx(0.2, abs=1e-9)


def test_a_targets_delta_keeps_its_sign():
    preset = PRODUCT.targets[0].T_eih_target.T
    moved = se3.compose(se3.make_T(se3.Rz(np.radians(-0.4)), [1.0, -2.0, 0.5]), preset)
    d_xyz, d_rpy = target_delta(moved, preset)
    np.testing.assert_allclose(d_xyz, [1.0, -2.0, 0.5], atol=1e-9)
    np.testing.assert_allclose(d_rpy, [-0.4, 0.0, 0.0], atol=1e-9)


def test_the_second_look_puts_the_target_back_at_its_preset_but_keeps_the_tilt():
    preset = PRODUCT.targets[0].T_eih_target.T
    tilt = se3.make_T(se3.R_from_rpy(np.radians([0.0, 0.8, -0.5])), [0, 0, 0])
    off = se3.make_T(se3.Rz(np.radians(1.5)), [0.9, -0.6, 2.0])
    measured = se3.compose(off, preset, tilt)  # turned about the view, moved, tilted
    C = second_look_move(measured, preset)
    seen = se3.compose(se3.invert(C), measured)  # the target from the moved camera
    np.testing.assert_allclose(seen[:3, 3], preset[:3, 3], atol=1e-9)
    # The turn about the view is taken out; the tilt (which the sticker misreads) stays.
    np.testing.assert_allclose(seen[:3, :3], se3.compose(preset, tilt)[:3, :3], atol=1e-9)
    np.testing.assert_allclose(C[:3, 2], [0, 0, 1], atol=1e-12)  # the camera's axis kept
    # Within the tolerances nothing moves; an axis beyond is corrected alone.
    small = se3.compose(se3.translation([0.05, -0.05, 0.2]), preset)
    np.testing.assert_allclose(second_look_move(small, preset, (0.1, 0.1, 0.3), 0.2), np.eye(4))
    one = se3.compose(se3.translation([0.05, -0.5, 0.2]), preset)
    np.testing.assert_allclose(
        second_look_move(one, preset, (0.1, 0.1, 0.3), 0.2)[:3, 3], [0, -0.5, 0], atol=1e-12
    )


def test_the_error_splits_into_the_signed_mean_and_the_spread():
    deltas = [
        {"position_mm": [1.0, -2.0, 0.0], "angle_deg": [0.1, 0.0, 0.0]},
        {"position_mm": [3.0, -2.0, 0.0], "angle_deg": [-0.1, 0.0, 0.2]},
    ]
    split = error_split(deltas)
    assert split["n"] == 2
    np.testing.assert_allclose(split["systematic"]["position_mm"], [2.0, -2.0, 0.0])
    np.testing.assert_allclose(split["random"]["position_mm"], [np.sqrt(2), 0.0, 0.0])
    np.testing.assert_allclose(split["random"]["angle_deg"], [np.sqrt(0.02), 0.0, np.sqrt(0.02)])
    assert error_split([])["systematic"] is None


def test_the_controller_follows_the_belt_by_the_encoder():
    from mixline.closed_loop import _Clock

    still = _Clock(None, np.random.default_rng(0))
    assert still.travel(2.0) == still.followed(2.0) == still.planned(2.0) == 0.0
    belt = BeltSim(speed_mm_s=200.0, ripple=0.05, stamp_jitter_ms=0.1, follow_jitter_ms=0.2)
    clock = _Clock(belt, np.random.default_rng(1))
    assert clock.planned(1.5) == pytest.approx(300.0)
    for t in (0.5, 1.0, 2.0):
        travel = clock.travel(t)
        # The ripple: a sine of amplitude ripple v / (2 pi f), twice that from the start.
        assert abs(travel - 200.0 * t) < 2 * 0.05 * 200.0 / (2 * np.pi * 0.5) + 1e-9
        # What the controller follows: within two counts, the scale error and 5 sigma of
        # both time errors at 210 mm/s.
        bound = 2 * 0.05 + 1e-4 * travel + 5 * (0.1 + 0.2) * 1e-3 * 210
        assert abs(clock.followed(t) - travel) < bound


def test_the_chain_closes_both_ways():
    """The flange pose of cell.md's chain, reached exactly, puts every target at its
    preset in the inspection camera; and the camera there sees the unit where the
    guidance camera put it."""
    T_belt_object = T_belt_object_on_belt(PRODUCT, np.array([120.0, -80.0]), np.radians(35))
    T_base_object = se3.compose(CELL.T_base_belt, T_belt_object)
    T_eth_object = se3.compose(se3.invert(CELL.T_base_eth), T_base_object)
    for target in PRODUCT.targets:
        T_obj_t, preset = target.T_object_target.T, target.T_eih_target.T
        T_base_robot = gripper_pose(
            CELL.T_base_eth, T_eth_object, T_obj_t, preset, CELL.T_robot_eih
        )
        reached = reached_flange(T_base_robot, CELL.robot.repeatability_mm, None)
        T_cam_target = T_cam_target_reached(CELL, reached, T_base_object, T_obj_t)
        np.testing.assert_allclose(T_cam_target, preset, atol=1e-9)
        # The other way round: from the flange, through the camera at its preset and the
        # target, back to the unit, where the guidance camera put it.
        back = se3.compose(T_base_robot, CELL.T_robot_eih, preset, se3.invert(T_obj_t))
        np.testing.assert_allclose(back, se3.compose(CELL.T_base_eth, T_eth_object), atol=1e-8)


def test_the_arm_reaches_within_its_repeatability():
    T = se3.make_T(se3.Rz(0.4), [500.0, 100.0, 300.0])
    rng = np.random.default_rng(0)
    reached = np.array([reached_flange(T, 0.06, rng)[:3, 3] for _ in range(20000)])
    # ISO 9283's RP, from the returns themselves: mean + 3 std of their distance to the
    # mean pose is the 0.06 mm asked, and the spread is the same on every axis.
    distance = np.linalg.norm(reached - reached.mean(axis=0), axis=1)
    assert distance.mean() + 3 * distance.std() == pytest.approx(0.06, rel=0.02)
    np.testing.assert_allclose(reached.std(axis=0), reached.std(axis=0).mean(), rtol=0.03)
    np.testing.assert_allclose(reached.mean(axis=0), T[:3, 3], atol=0.003)
    np.testing.assert_array_equal(reached_flange(T, 0.06, rng)[:3, :3], T[:3, :3])


def test_the_light_screen_picks_the_type_or_says_why_not():
    rng = np.random.default_rng(1)
    seen, (w, h), why = light_screen(CATALOGUE, PRODUCT, 0.0, 15.0, rng)
    assert seen.name == PRODUCT.name and (w, h) == (PRODUCT.width_mm, PRODUCT.height_mm)
    assert why == ""
    seen, (w, h), why = light_screen(CATALOGUE, PRODUCT, 100.0, 15.0, rng)
    assert abs(w - PRODUCT.width_mm) > 15 or abs(h - PRODUCT.height_mm) > 15
    assert seen is None and "no product type" in why


def test_the_summary_is_the_means_and_the_worst():
    errors = [
        (np.array([1.0, 2.0, 2.0]), np.array([0.1, 0.5, 0.0])),
        (np.array([3.0, 0.0, 0.0]), np.array([0.3, 0.1, 0.2])),
    ]
    s = summary(errors)
    assert s["n"] == 2
    np.testing.assert_allclose(s["mean_position_error_mm"], [2.0, 1.0, 1.0])
    np.testing.assert_allclose(s["mean_angle_error_deg"], [0.2, 0.3, 0.1])
    assert s["max_position_error_mm"] == 3.0 and s["max_angle_error_deg"] == 0.5
    assert summary([])["mean_position_error_mm"] is None


def test_the_budget_is_nothing_each_source_alone_and_everything():
    assert [s.name for s in BUDGET] == ["none", "corners", "pose", "calibration", "robot", "all"]
    assert BUDGET[0] == NONE and BUDGET[-1] == ALL


@pytest.fixture(scope="module")
def sim():
    """The loop on the truth's own calibration (calibrating takes a minute), the
    reference network."""
    from inference.locator import load_locate_config
    from mixline.closed_loop import CellSim
    from train.evaluate import load_runner

    config, model = load_locate_config()
    s = CellSim(CELL, CELL, load_runner(model, threads=1), config, seed=0)
    yield s
    s.close()


def test_with_every_source_off_the_loop_closes_and_the_sticker_agrees(sim):
    trial = sim.trial(1, (NONE, ALL), inspect=True)
    assert trial["product"] == trial["product_seen"]
    exact = trial["results"]["none"]
    assert exact["located"] and exact["targets"]
    for t in exact["targets"]:
        assert t.sent and np.all(t.error[0] < 0.1) and np.all(t.error[1] < 0.01), t
    # Everything on (the network's corners, the outline fit, the arm's noise): the label
    # seen, and the sticker's reading of the error close to the truth across the view.
    label = trial["results"]["all"]["targets"][0]
    assert label.sent and label.image is not None and label.measured is not None
    assert np.all(np.abs(label.measured[0][:2] - label.error[0][:2]) < 0.3)
    # The sticker's own error: its reading against the true pose, the same across the view.
    assert label.sticker_error is not None and np.all(label.sticker_error[0][:2] < 0.3)
    assert trial["label"] == label.label == "present" and label.label_verdict == "present"


def test_on_a_running_belt_the_arm_follows_and_the_second_look_corrects():
    """One unit on a belt at 200 mm/s: the arm meets it 100s of mm down the belt, with
    about the stopped belt's error; not followed, the target would be off by the belt's
    travel; the second look leaves the label closer to its preset, within its bounds."""
    from inference.locator import load_locate_config
    from mixline.closed_loop import BELT, CellSim, trial_record
    from train.evaluate import load_runner

    config, model = load_locate_config()
    sim = CellSim(
        CELL,
        CELL,
        load_runner(model, threads=1),
        config,
        seed=0,
        belt=BeltSim(),
        second_look=SecondLook(),
    )
    try:
        trial = sim.trial(1, (ALL,), inspect=True)
    finally:
        sim.close()
    assert trial["main"] == BELT
    belt, still = trial["results"][BELT], trial["results"]["all"]
    assert belt["located"] and still["located"]
    label, label_still = belt["targets"][0], still["targets"][0]
    assert label.sent and label_still.sent
    # The belt's travel by the arm's arrival: the nominal speed's, up to its ripple.
    assert label.arrival_s > belt["locate_ms"] / 1000
    assert abs(label.travel_mm - 200.0 * label.arrival_s) < 2 * 0.02 * 200 / np.pi + 1e-6
    assert label.travel_mm > 100
    # Followed: the stopped belt's error up to a few tenths; not: the travel itself.
    assert np.linalg.norm(label.error[0] - label_still.error[0]) < 0.3
    assert np.linalg.norm(label.untracked[0]) == pytest.approx(label.travel_mm, rel=0.02)
    # The second look: as close as the sticker reads, or no move needed.
    assert label.corrected is not None and label.moves <= SecondLook().max_moves
    assert np.all(label.corrected[0][:2] <= np.maximum(label.error[0][:2], 0.2))
    record = trial_record(trial, (ALL,))
    assert record["results"] == BELT and record["stationary"]["located"]
    assert record["moves"] == label.moves and record["travel_mm"] == label.travel_mm


@pytest.mark.parametrize(
    "argv, message",
    [
        (["cell", "--trials", "0"], "--trials must be at least 1"),
        (["cell", "--product", "no-such-unit"], "no-such-unit"),
        (["cell", "--label-missing", "0.7", "--label-wrong", "0.5"], "adding up to 1"),
        (["cell", "--belt-speed", "-5"], "--belt-speed must be a speed >= 0"),
    ],
)
def test_the_cell_command_refuses_bad_input_in_one_line(argv, message, capsys):
    from mixline.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and err[0].startswith("mixline: error:")


def test_a_trials_file_keeps_whole_records_only(tmp_path):
    from mixline.closed_loop import append_record, read_records

    path = tmp_path / "trials.jsonl"
    assert read_records(path) == []
    append_record(path, {"index": 0})
    append_record(path, {"index": 1})
    with open(path, "a") as f:
        f.write('{"index": 2, "prod')  # the run stopped while writing
    assert read_records(path) == [{"index": 0}, {"index": 1}]
    # Resumed: the cut line goes, and the trial written again starts a line of its own.
    append_record(path, {"index": 2})
    append_record(path, {"index": 3})
    assert read_records(path) == [{"index": i} for i in range(4)]
    (tmp_path / "cut.jsonl").write_text('{"index": 0, "pro')  # cut before any line ended
    append_record(tmp_path / "cut.jsonl", {"index": 0})
    assert read_records(tmp_path / "cut.jsonl") == [{"index": 0}]


def test_an_out_folder_of_another_run_is_refused(tmp_path, capsys):
    from mixline.cli import main

    (tmp_path / "run.json").write_text('{"seed": 5}')
    assert main(["cell", "--out", str(tmp_path)]) == 2
    assert "holds another run" in capsys.readouterr().err


def _two_records():
    """A unit located and its label reached, and a unit not located (trial records)."""
    reached = {
        "index": 0,
        "product": "compact-700",
        "located": True,
        "reason": "",
        "target": "front-label",
        "position_error_mm": [0.5, 1.25, 2.0],
        "angle_error_deg": [0.1, 0.2, 0.3],
        "measured": {"position_error_mm": [0.5, 1.0, 2.0], "angle_error_deg": [0.1, 1.9, 1.5]},
        "label": {"truth": "missing", "verdict": "missing"},
        "locate_ms": 41.26,
        "motion_s": 1.5,
        "sticker_error": None,
        "targets": [{"name": "front-label", "sent": True}],
        "budget": {},
    }
    lost = {
        **reached,
        "index": 1,
        "located": False,
        "reason": "corners not found: TL, TR",
        "target": None,
        "position_error_mm": None,
        "angle_error_deg": None,
        "measured": None,
        "label": {"truth": "present", "verdict": None},
        "motion_s": 0.0,
        "targets": [],
    }
    return reached, lost


def test_the_trials_table_has_a_row_per_unit_with_the_papers_columns(tmp_path):
    import csv

    from mixline.cli import _cell_table

    reached, lost = _two_records()
    _cell_table(tmp_path / "t.csv", [reached, lost])
    rows = list(csv.DictReader(open(tmp_path / "t.csv")))
    assert [r["trial"] for r in rows] == ["0", "1"]
    assert float(rows[0]["dy_mm"]) == 1.25 and float(rows[0]["dRx_deg"]) == 0.3
    assert float(rows[0]["sticker_dRy_deg"]) == 1.9 and rows[0]["label_verdict"] == "missing"
    assert rows[1]["located"] == "0" and rows[1]["dx_mm"] == "" and rows[1]["sticker_dx_mm"] == ""
    assert rows[1]["reason"] == "corners not found: TL, TR"


def test_the_summary_text_says_why_units_were_not_located():
    from mixline.cli import _cell_text
    from mixline.closed_loop import summarise

    records = list(_two_records())
    records[0]["targets"][0] |= {k: records[0][k] for k in ("position_error_mm", "angle_error_deg")}
    text = _cell_text({"trials": records, **summarise(records)})
    assert text.startswith("2 units, 50 % located, 50 % with the label target sent")
    assert "not located: 1 (corners not found)" in text
    assert "  missing      0     1     0" in text  # the label check's matrix row


def _belt_records():
    """Two units on a running belt, their labels reached, corrected by the second look."""
    reached, _ = _two_records()
    first = {
        **reached,
        "results": "belt",
        "unit_uv_px": [600.0, 500.0],
        "delta": {"position_mm": [0.5, -1.25, 2.0], "angle_deg": [0.1, 0.2, -0.3]},
        "corrected": {"position_error_mm": [0.1, 0.25, 0.5], "angle_error_deg": [0.1, 0.2, 0.3]},
        "corrected_delta": {"position_mm": [0.1, -0.25, 0.5], "angle_deg": [0.1, 0.2, -0.3]},
        "moves": 1,
        "untracked": {"position_error_mm": [300.0, 0.0, 4.0], "angle_error_deg": [0.1, 0.2, 0.3]},
        "travel_mm": 300.0,
        "stationary": {
            "located": True,
            "reason": "",
            "position_error_mm": [0.25, 1.25, 1.0],
            "angle_error_deg": [0.1, 0.2, 0.3],
        },
    }
    first["targets"] = [
        {"name": "front-label", "sent": True, "moves": 1}
        | {k: first[k] for k in ("position_error_mm", "angle_error_deg", "corrected")}
    ]
    second = {**first, "index": 5, "unit_uv_px": [2000.0, 1500.0], "travel_mm": 200.0}
    second["delta"] = {"position_mm": [-0.5, -1.25, 2.0], "angle_deg": [0.1, 0.2, -0.3]}
    return [first, second]


def test_the_summary_shows_the_belt_and_the_second_look():
    from mixline.cli import _cell_text
    from mixline.closed_loop import summarise

    records = _belt_records()
    s = summarise(records)
    belt = s["belt"]
    assert belt["tracked"]["n"] == 2 and belt["travel_mm_median"] == 250.0
    np.testing.assert_allclose(
        belt["ratio_tracked_to_stationary"]["mean_position_error_mm"], [2, 1, 2]
    )
    np.testing.assert_allclose(belt["untracked"]["mean_position_error_mm"], [300.0, 0.0, 4.0])
    look = s["second_look"]
    assert look["moves"] == {"1": 2}
    np.testing.assert_allclose(look["label_after"]["mean_position_error_mm"], [0.1, 0.25, 0.5])
    np.testing.assert_allclose(s["error_split"]["systematic"]["position_mm"], [0.0, -1.25, 2.0])
    text = _cell_text({"trials": records, "belt_speed_mm_s": 200.0, **s})
    assert "belt at 200 mm/s" in text and "belt not followed" in text
    assert "correction moves per target: 1: 2" in text
    assert "systematic (signed mean) (0.00, -1.25, 2.00) mm" in text


def test_the_error_map_marks_each_unit_where_it_stood():
    from mixline.closed_loop import error_map

    records = _belt_records()
    T_eth_belt = se3.compose(se3.invert(CELL.T_base_eth), CELL.T_base_belt)
    image = error_map(records, CELL.guidance, T_eth_belt, CELL.usable_area_mm, scale=0.25)
    h = int(CELL.guidance.height_px * 0.25)
    assert image.shape == (h + 40, int(CELL.guidance.width_px * 0.25), 3)
    background = image[5, 5].tolist()
    for r in records:
        u, v = (np.asarray(r["unit_uv_px"]) * 0.25).round().astype(int)
        assert image[v, u].tolist() != background  # a dot where the unit stood
    # The same errors: the same colour, the scale's top (both are the largest).
    a, b = ((np.asarray(r["unit_uv_px"]) * 0.25).round().astype(int) for r in records)
    assert image[a[1], a[0]].tolist() == image[b[1], b[0]].tolist()
    corrected = error_map(records, CELL.guidance, T_eth_belt, CELL.usable_area_mm, key="corrected")
    assert corrected.shape == image.shape


def test_the_budgets_exact_corners_are_all_used_whatever_the_visibility_head_said():
    from inference.locator import Found
    from mixline.closed_loop import exact_corners

    camera = CELL.guidance
    found = Found(
        np.zeros((4, 2)),
        np.array([0.95, 0.3, 0.9, 0.9]),  # TR not found by the heatmaps
        camera,
        0.25,
        {},
        np.zeros((8, 8), np.float32),
        np.array([0.9, 0.9, 0.1, 0.9]),  # BR called hidden by the head
    )
    assert found.found.tolist() == [True, False, False, True]
    exact = np.arange(8.0).reshape(4, 2)
    out = exact_corners(found, exact)
    assert out.found.tolist() == [True] * 4 and not out.called_hidden.any()
    np.testing.assert_array_equal(out.uv_px, exact)
    assert out.camera is camera and out.r == 0.25
