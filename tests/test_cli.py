"""The commissioning CLI: JSON out, one-line errors with exit code 2."""

import json

import numpy as np
import pytest

from mixline import se3
from mixline.cli import main


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def run_json(capsys, *argv):
    code, out, err = run(capsys, *argv)
    assert code == 0, err
    return json.loads(out)


def test_fk_at_zero(capsys):
    out = run_json(capsys, "robot", "fk", "--joints-deg", "0,0,0,0,0,0")
    np.testing.assert_allclose(out["xyz_mm"], [1080.692, 0.0, 1460.151], atol=1e-3)
    assert np.array(out["T_base_robot"]).shape == (4, 4)
    assert out["within_limits"] is True
    np.testing.assert_allclose(
        se3.T_from_xyz_rpy_deg(out["xyz_mm"], out["rpy_deg"]), out["T_base_robot"], atol=1e-9
    )


def test_ik_takes_what_fk_prints(capsys, tmp_path):
    q = [12.0, -25.0, 18.0, -30.0, 45.0, 70.0]
    fk = run_json(capsys, "robot", "fk", "--joints-deg", ",".join(map(str, q)))
    pose = tmp_path / "pose.json"
    pose.write_text(json.dumps(fk))
    ik = run_json(
        capsys, "robot", "ik", "--pose-json", str(pose), "--seed-deg", ",".join(map(str, q))
    )
    assert ik["reachable"] is True
    np.testing.assert_allclose(ik["joints_deg"], q, atol=1e-6)
    # xyz + rpy alone work too
    pose.write_text(json.dumps({"xyz_mm": fk["xyz_mm"], "rpy_deg": fk["rpy_deg"]}))
    ik = run_json(
        capsys, "robot", "ik", "--pose-json", str(pose), "--seed-deg", ",".join(map(str, q))
    )
    np.testing.assert_allclose(ik["joints_deg"], q, atol=1e-6)


def test_ik_out_of_reach_says_so(capsys, tmp_path):
    pose = tmp_path / "far.json"
    pose.write_text(json.dumps({"T_base_robot": se3.translation([2500, 0, 500]).tolist()}))
    out = run_json(capsys, "robot", "ik", "--pose-json", str(pose))
    assert out["reachable"] is False and out["joints_deg"] is None
    assert "beyond the arm's reach" in out["reason"]


def test_identify(capsys):
    out = run_json(capsys, "identify", "--light-screen", "953,703")
    assert out["product"] == "large-955"


def test_targets_from_an_object_pose_file(capsys, tmp_path, cell):
    T_eth_object = np.array([[1, 0, 0, -350], [0, -1, 0, 140], [0, 0, -1, 1108], [0, 0, 0, 1.0]])
    f = tmp_path / "obj.json"
    f.write_text(json.dumps({"T_eth_object": T_eth_object.tolist()}))
    out = run_json(capsys, "targets", "--product", "compact-700", "--object-pose-json", str(f))
    assert [t["name"] for t in out["targets"]] == ["front-label", "valve-nuts"]
    for t in out["targets"]:
        assert set(t) >= {"name", "T_base_robot", "xyz_mm", "rpy_deg", "joints_deg", "reachable"}
        if t["reachable"]:
            np.testing.assert_allclose(
                cell.robot.fk(np.radians(t["joints_deg"])), t["T_base_robot"], atol=1e-6
            )


def test_cycle_prints_the_targets_of_the_paper_unit(capsys):
    code, out, err = run(capsys, "cycle")
    assert code == 0, err
    assert "compact-700" in out and "front-label" in out and "valve-nuts" in out
    assert "out of reach" not in out
    data = run_json(capsys, "cycle", "--json", "--yaw-deg", "30")
    assert data["corners_in_image"] is True
    assert all(t["reachable"] for t in data["targets"])


@pytest.mark.parametrize(
    ("argv", "words"),
    [
        (["robot", "fk", "--joints-deg", "1,2,3"], "--joints-deg: expected 6"),
        (["robot", "fk", "--joints-deg", "a,b,c,d,e,f"], "expected 6 numbers"),
        (["robot", "ik", "--pose-json", "/nonexistent.json"], "cannot read"),
        (["identify", "--light-screen", "740,550"], "no product type within"),
        (["identify", "--light-screen", "700"], "expected 2"),
        (["targets", "--product", "nope", "--object-pose-json", "-"], "unknown product 'nope'"),
        (["reach", "--product", "nope"], "unknown product 'nope'"),
        (["reach", "--grid", "0"], "--grid must be at least 1"),
        (
            ["--cell", "/nonexistent/cell.yaml", "robot", "fk", "--joints-deg", "0,0,0,0,0,0"],
            "cannot read the file",
        ),
    ],
)
def test_bad_input_is_one_line_and_exit_2(capsys, argv, words):
    code, out, err = run(capsys, *argv)
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and err.startswith("mixline: error: ") and words in err


def test_bad_pose_files(capsys, tmp_path):
    f = tmp_path / "p.json"
    f.write_text("{not json")
    code, _, err = run(capsys, "robot", "ik", "--pose-json", str(f))
    assert code == 2 and "is not JSON" in err
    f.write_text(
        json.dumps({"T_base_robot": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]]})
    )
    code, _, err = run(capsys, "robot", "ik", "--pose-json", str(f))
    assert code == 2 and "T_base_robot: not a rotation: det(R) < 0" in err
    f.write_text(json.dumps({"pose": 1}))
    code, _, err = run(capsys, "robot", "ik", "--pose-json", str(f))
    assert code == 2 and 'expected {"T_base_robot": 4x4}' in err


def test_negative_first_joint_is_a_value_not_an_option(capsys):
    out = run_json(capsys, "robot", "fk", "--joints-deg", "-10,0,0,0,60,0")
    assert out["within_limits"] is True
    np.testing.assert_allclose(
        np.hypot(*out["xyz_mm"][:2]),
        np.hypot(*run_json(capsys, "robot", "fk", "--joints-deg", "10,0,0,0,60,0")["xyz_mm"][:2]),
        atol=1e-9,
    )


def test_usage_errors_are_one_line_and_exit_2(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["cycle", "--yaw-deg", "inf"])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and err.count("\n") == 1 and "must be finite" in err


def test_pose_files_that_are_not_poses(capsys, tmp_path):
    f = tmp_path / "p.json"
    cases = {
        "[" * 100000 + "]" * 100000: "nested too deeply",
        '{"xyz_mm": [1' + "0" * 400 + ', 0, 1000], "rpy_deg": [0, 180, 0]}': "must be numbers",
        '{"xyz_mm": [true, "2", 1000], "rpy_deg": [0, 180, 0]}': "must be numbers",
        '{"T_base_robot": [[1, 0, 0], [0, 1, 0]]}': "shape (4, 4)",
    }
    for text, words in cases.items():
        f.write_text(text)
        code, out, err = run(capsys, "robot", "ik", "--pose-json", str(f))
        assert code == 2 and out == "" and err.count("\n") == 1, text[:40]
        assert words in err, err


def test_look_alike_product_types_are_refused(capsys, tmp_path):
    import yaml

    from mixline.config import CONFIG_DIR

    data = yaml.safe_load((CONFIG_DIR / "products.yaml").read_text())
    twin = dict(data["products"][0], name="compact-700b", width_mm=720, depth_mm=300)
    data["products"].append(twin)
    path = tmp_path / "products.yaml"
    path.write_text(yaml.safe_dump(data))
    code, out, err = run(capsys, "--products", str(path), "identify", "--light-screen", "700,530")
    assert code == 2 and out == ""
    assert f"{path}: products: compact-700 and compact-700b differ by only 20 mm in width" in err
