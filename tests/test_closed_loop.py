"""The closed-loop cell in simulation (mixline.closed_loop)."""

import numpy as np
import pytest

from mixline import se3
from mixline.cell import Cell, T_belt_object_on_belt, gripper_pose
from mixline.closed_loop import (
    ALL,
    BUDGET,
    NONE,
    T_cam_target_reached,
    light_screen,
    summary,
    target_error,
)
from mixline.config import load_catalogue
from mixline.robot import reached_flange, repeatability_sigma_mm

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
        back = se3.compose(CELL.T_base_eth, T_eth_object)  # and from the guidance side
        np.testing.assert_allclose(back, T_base_object, atol=1e-9)


def test_the_arm_reaches_within_its_repeatability():
    T = se3.make_T(se3.Rz(0.4), [500.0, 100.0, 300.0])
    rng = np.random.default_rng(0)
    reached = np.array([reached_flange(T, 0.06, rng)[:3, 3] for _ in range(4000)])
    np.testing.assert_allclose(reached.std(axis=0), repeatability_sigma_mm(0.06), rtol=0.05)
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


@pytest.mark.parametrize(
    "argv, message",
    [
        (["cell", "--trials", "0"], "--trials must be at least 1"),
        (["cell", "--product", "no-such-unit"], "no-such-unit"),
        (["cell", "--label-missing", "0.7", "--label-wrong", "0.5"], "adding up to 1"),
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
