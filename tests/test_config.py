"""Every config error names the file and the key. Each case edits the bundled config."""

import copy
from pathlib import Path

import numpy as np
import pytest
import yaml

from mixline.config import CONFIG_DIR, load_catalogue, load_cell
from mixline.yamlio import ConfigError

CELL = yaml.safe_load((CONFIG_DIR / "cell.yaml").read_text())
PRODUCTS = yaml.safe_load((CONFIG_DIR / "products.yaml").read_text())


def write(tmp_path: Path, data: dict, name: str) -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_bundled_configs_load(cell, catalogue):
    assert len(catalogue.products) >= 4
    assert "compact-700" in catalogue.names
    paper = catalogue.get("compact-700")
    assert (paper.width_mm, paper.height_mm) == (700, 530)
    assert all(len(p.targets) >= 2 for p in catalogue.products)
    # Re-orthonormalised on load.
    for T in (cell.T_base_eth, cell.T_robot_eih):
        np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)
        assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)


def test_product_sizes_are_distinct_and_realistic(catalogue):
    sizes = {(p.width_mm, p.depth_mm, p.height_mm) for p in catalogue.products}
    assert len(sizes) == len(catalogue.products)
    for p in catalogue.products:
        assert 500 <= p.width_mm <= 1100 and 200 <= p.depth_mm <= 450 and 400 <= p.height_mm <= 800


def _set(path: list, value):
    def edit(data):
        node = data
        for k in path[:-1]:
            node = node[k]
        node[path[-1]] = value

    return edit


def _delete(path: list):
    def edit(data):
        node = data
        for k in path[:-1]:
            node = node[k]
        del node[path[-1]]

    return edit


CELL_CASES = {
    "unknown key": (_set(["robot", "payload_kg"], 20), "robot.payload_kg", "unknown key"),
    "unknown top-level key": (_set(["lighting"], {}), "lighting", "unknown key"),
    "missing field": (
        _delete(["light_screen", "tolerance_mm"]),
        "light_screen.tolerance_mm",
        "missing",
    ),
    "missing camera": (_delete(["cameras", "inspection"]), "cameras.inspection", "missing"),
    "string for a number": (
        _set(["robot", "repeatability_mm"], "0.04"),
        "robot.repeatability_mm",
        "valid number",
    ),
    "list too short": (_set(["robot", "home_deg"], [0, 0, 0]), "robot.home_deg", "at least 6"),
    "wrong type in a table": (
        _set(["robot", "dh", 2, "a_mm"], "long"),
        "robot.dh[2].a_mm",
        "valid number",
    ),
    "infinite number": (
        _set(["light_screen", "tolerance_mm"], float("inf")),
        "light_screen.tolerance_mm",
        "finite number",
    ),
    "negative tolerance": (
        _set(["light_screen", "tolerance_mm"], -1),
        "light_screen.tolerance_mm",
        "greater than 0",
    ),
    "not a rotation": (
        _set(["T_robot_eih", "matrix", 0, 0], 0.9),
        "T_robot_eih",
        "not a rotation",
    ),
    "a reflection": (
        _set(["T_base_eth", "matrix"], [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]]),
        "T_base_eth",
        "det(R) < 0",
    ),
    "both pose forms": (
        _set(["T_base_eth", "xyz_mm"], [0, 0, 0]),
        "T_base_eth",
        "either 'matrix' or",
    ),
    "malformed K": (
        _set(["cameras", "guidance", "K", 0, 1], 5.0),
        "cameras.guidance",
        "K must be",
    ),
    "principal point off the image": (
        _set(["cameras", "inspection", "K", 0, 2], 9000.0),
        "cameras.inspection",
        "principal point",
    ),
    "joint limits inverted": (
        _set(["robot", "joint_limits_deg", 4], [125, -125]),
        "robot",
        "joint 5 needs min < max",
    ),
    "D-H table the IK cannot solve": (
        _set(["robot", "dh", 3, "alpha_deg"], 90),
        "robot",
        "closed-form IK needs",
    ),
    "belt upside down": (
        _set(["conveyor", "T_base_belt", "rpy_deg"], [0, 0, 180]),
        "conveyor",
        "z axis must point up",
    ),
}


@pytest.mark.parametrize("case", sorted(CELL_CASES))
def test_cell_config_errors_name_the_key(tmp_path, case):
    edit, key, words = CELL_CASES[case]
    data = copy.deepcopy(CELL)
    edit(data)
    path = write(tmp_path, data, "cell.yaml")
    with pytest.raises(ConfigError) as err:
        load_cell(path)
    message = str(err.value)
    assert message.startswith(f"{path}: {key}: "), message
    assert words in message, message


def _product_edit(index: int, key: str, value):
    return _set(["products", index, key], value)


def _duplicate_name(data):
    data["products"][1]["name"] = data["products"][0]["name"]


def _duplicate_target(data):
    data["products"][0]["targets"][1]["name"] = data["products"][0]["targets"][0]["name"]


def _target_below_the_unit(data):
    data["products"][2]["targets"][0]["T_object_target"]["xyz_mm"] = [705, 0, 110]


def _label_off_the_face(data):
    data["products"][0]["label"]["centre_mm"] = [690, -95]


PRODUCT_CASES = {
    "duplicate product name": (
        _duplicate_name,
        "products",
        "duplicate product name(s) ['compact-700']",
    ),
    "duplicate target name": (
        _duplicate_target,
        "products[0] (compact-700)",
        "duplicate target name",
    ),
    "unknown product key": (
        _product_edit(1, "colour", "white"),
        "products[1] (standard-780).colour",
        "unknown key",
    ),
    "wrong type": (
        _product_edit(3, "height_mm", "700"),
        "products[3] (large-955).height_mm",
        "valid number",
    ),
    "missing": (_delete(["products", 0, "label"]), "products[0] (compact-700).label", "missing"),
    "target off the body": (
        _target_below_the_unit,
        "products[2] (medium-860)",
        "off the unit's body",
    ),
    "feature off its face": (
        _label_off_the_face,
        "products[0] (compact-700)",
        "does not fit on the front face",
    ),
    "target rotation": (
        _set(["products", 0, "targets", 0, "T_eih_target", "matrix", 1, 1], 1),
        "products[0] (compact-700).targets[0] (front-label).T_eih_target",
        "det(R) < 0",
    ),
    "one target only": (
        lambda d: d["products"][1]["targets"].pop(),
        "products[1] (standard-780).targets",
        "at least 2",
    ),
}


@pytest.mark.parametrize("case", sorted(PRODUCT_CASES))
def test_product_config_errors_name_the_key(tmp_path, case):
    edit, key, words = PRODUCT_CASES[case]
    data = copy.deepcopy(PRODUCTS)
    edit(data)
    path = write(tmp_path, data, "products.yaml")
    with pytest.raises(ConfigError) as err:
        load_catalogue(path)
    message = str(err.value)
    assert message.startswith(f"{path}: {key}: "), message
    assert words in message, message


def test_duplicate_yaml_key_is_an_error_with_its_line(tmp_path):
    path = tmp_path / "cell.yaml"
    text = (CONFIG_DIR / "cell.yaml").read_text()
    path.write_text(text + "light_screen:\n  tolerance_mm: 5\n")
    line = text.count("\n") + 1
    with pytest.raises(ConfigError, match=rf"line {line}: duplicate key 'light_screen'"):
        load_cell(path)


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match="cannot read the file"):
        load_cell(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("robot: [1, 2\n")
    with pytest.raises(ConfigError, match=r"bad.yaml: line \d+"):
        load_cell(bad)
    listy = tmp_path / "list.yaml"
    listy.write_text("- 1\n- 2\n")
    with pytest.raises(ConfigError, match="must be a mapping"):
        load_catalogue(listy)


def test_yaml_merge_keys_may_be_overridden_but_written_keys_not_repeated(tmp_path):
    from mixline.yamlio import read_yaml

    path = tmp_path / "a.yaml"
    path.write_text("base: &b {x: 1, y: 2}\nother: {<<: *b, y: 3}\n")
    assert read_yaml(path) == {"base": {"x": 1, "y": 2}, "other": {"x": 1, "y": 3}}
    path.write_text("other: {x: 1, y: 2, x: 3}\n")
    with pytest.raises(ConfigError, match="line 1: duplicate key 'x'"):
        read_yaml(path)


def test_boolean_key_is_explained(tmp_path):
    data = copy.deepcopy(CELL)
    data["light_screen"][True] = 1  # what an unquoted `on: 1` becomes in YAML 1.1
    path = write(tmp_path, data, "cell.yaml")
    with pytest.raises(ConfigError, match=r"light_screen\.true \(a YAML boolean: quote the key\)"):
        load_cell(path)
