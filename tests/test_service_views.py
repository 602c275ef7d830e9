"""The locate service on a cell with several guidance cameras: POST /v1/locate_views,
GET /v1/cameras and the operator page's top view (inference.service)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

fastapi = pytest.importorskip("fastapi")
from fastapi.testclient import TestClient  # noqa: E402
from test_service import SlowNetwork, _Started, operator_page, picture_size  # noqa: E402

from inference.locator import Locator, load_locate_config  # noqa: E402
from inference.multiview import MultiLocator  # noqa: E402
from inference.service import LocateService, create_app  # noqa: E402
from inference.topview import TOP_VIEW_MARGIN_MM, TopGrid  # noqa: E402
from mixline import se3  # noqa: E402
from mixline.cell import Cell  # noqa: E402
from mixline.config import CONFIG_DIR, load_catalogue  # noqa: E402

WIDE = Cell.load(CONFIG_DIR / "cell_wide.yaml")
CATALOGUE = load_catalogue()
#: The picture's grid: the usable area and its margin at 3 mm a pixel.
GRID = TopGrid(WIDE.usable_area_mm + np.array([[-1.0, 1.0]]) * TOP_VIEW_MARGIN_MM, 3.0)


def _service(cell: Cell, network) -> LocateService:
    config, _ = load_locate_config()
    multi = MultiLocator(cell, network, config) if len(cell.views) > 1 else None
    return LocateService(cell, CATALOGUE, Locator(cell, network, config), multi)


def _png(w=648, h=486, seed=0) -> bytes:
    """A blurred noise image (phase correlation needs texture), w x h grey."""
    noise = np.random.default_rng(seed).uniform(0, 255, (h, w)).astype(np.float32)
    image = cv2.GaussianBlur(noise, (0, 0), 4)
    image = cv2.normalize(image, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return cv2.imencode(".png", image)[1].tobytes()


@pytest.fixture(scope="module")
def wide_fake():
    """The wide cell's service on a tiny untrained network (it finds nothing)."""
    started = _Started(
        TestClient(create_app(lambda: _service(WIDE, SlowNetwork())), raise_server_exceptions=False)
    )
    with started as client:
        yield client


def test_the_cameras_are_listed(wide_fake):
    cameras = wide_fake.get("/v1/cameras").json()
    assert cameras == [
        {"name": "guidance", "width_px": 2592, "height_px": 1944},
        {"name": "guidance_2", "width_px": 2592, "height_px": 1944},
    ]


@pytest.mark.parametrize(
    "files, query, status, message",
    [
        ({"guidance": _png(), "guidance_2": _png()}, {}, 422, "needs its type"),
        ({"guidance_9": _png()}, {"product": "compact-700"}, 422, "no guidance camera"),
        ({"guidance": _png(100, 100)}, {"product": "compact-700"}, 422, "field at any scale"),
        ({"guidance": b"not an image"}, {"product": "compact-700"}, 400, "image"),
        ({"guidance": _png()}, {"product": "no-such"}, 422, "unknown product"),
    ],
)
def test_bad_requests_for_several_cameras_say_why(wide_fake, files, query, status, message):
    sent = {name: (f"{name}.png", data, "image/png") for name, data in files.items()}
    r = wide_fake.post("/v1/locate_views", params=query, files=sent)
    assert r.status_code == status, r.text
    assert message in r.json()["error"]


def test_a_body_that_is_not_a_form_or_names_a_camera_twice_is_refused(wide_fake):
    r = wide_fake.post("/v1/locate_views", params={"product": "compact-700"}, content=_png())
    assert r.status_code == 400 and "multipart" in r.json()["error"]
    one = ("a.png", _png(), "image/png")
    twice = [("guidance", one), ("guidance", one)]
    r = wide_fake.post("/v1/locate_views", params={"product": "compact-700"}, files=twice)
    assert r.status_code == 400 and "two files named 'guidance'" in r.json()["error"]
    many = [(f"guidance_{k}", one) for k in range(9)]  # more than any cell's cameras
    r = wide_fake.post("/v1/locate_views", params={"product": "compact-700"}, files=many)
    assert r.status_code == 400 and "malformed multipart" in r.json()["error"]
    # A form with a text field and no file.
    body = b'--B\r\nContent-Disposition: form-data; name="note"\r\n\r\nx\r\n--B--\r\n'
    r = wide_fake.post(
        "/v1/locate_views",
        params={"product": "compact-700"},
        content=body,
        headers={"content-type": "multipart/form-data; boundary=B"},
    )
    assert r.status_code == 400 and "one file field per camera" in r.json()["error"]


def test_a_one_camera_cell_sends_several_images_back(tmp_path):
    cell = Cell.load()
    app = create_app(lambda: _service(cell, SlowNetwork()))
    with _Started(TestClient(app, raise_server_exceptions=False)) as client:
        files = {"guidance": ("g.png", _png(), "image/png")}
        r = client.post("/v1/locate_views", params={"product": "compact-700"}, files=files)
    assert r.status_code == 422 and "one guidance camera: POST /v1/locate" in r.json()["error"]


def test_a_unit_across_the_seam_is_located_and_drawn_on_the_top_view():
    """Rendered on the wide belt (seed 1, unit 3, as tests/test_multiview.py), both
    images sent at once: located by the reference network, the plate drawn on the
    merged top view where the truth puts it, the cameras agreeing there."""
    from synth_helpers import render_wide_unit

    from train.evaluate import load_runner

    sample, rendered = render_wide_unit(1, 3)
    _, model = load_locate_config()
    app = create_app(lambda: _service(WIDE, load_runner(model, threads=1)))
    files = {
        v.name: (f"{v.name}.png", cv2.imencode(".png", im)[1].tobytes(), "image/png")
        for v, (im, _) in zip(WIDE.views, rendered, strict=True)
    }
    query = {"product": sample.product.name, "overlay": "true", "belt_mm": "12.5"}
    with _Started(TestClient(app, raise_server_exceptions=False)) as client:
        r = client.post("/v1/locate_views", params=query, files=files)
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["located"], out["reason"]
    assert out["camera"] is None and out["capture"]["belt_mm"] == 12.5  # the joint fit
    d_mm, _ = se3.pose_difference(np.array(out["T_base_object"]), sample.T_base_object)
    assert d_mm < 1.5
    import base64

    top = cv2.imdecode(np.frombuffer(base64.b64decode(out["topview_png_base64"]), np.uint8), 1)
    assert top.shape[:2] == GRID.shape
    # The plate's outline is drawn green (60, 220, 60 BGR) through its true corners.
    T_belt_object = se3.invert(WIDE.T_base_belt) @ sample.T_base_object
    xy = se3.transform_points(T_belt_object, sample.product.top_plate_corners_mm)[:, :2]
    green = np.all(np.abs(top.astype(int) - [60, 220, 60]) < 40, axis=2)
    for col, row in np.round(GRID.pixel(xy)).astype(int):
        assert green[row - 3 : row + 4, col - 3 : col + 4].any(), (col, row)
    offset = out["topview_offsets"]["guidance_2 vs guidance"]
    assert abs(offset["dx_mm"]) < 1.5 and abs(offset["dy_mm"]) < 1.5


def test_the_operator_page_takes_an_image_per_camera_and_shows_the_belt_from_above(tmp_path):
    paths = {}
    for k, name in enumerate(("guidance", "guidance_2")):
        paths[name] = tmp_path / f"{name}.png"
        paths[name].write_bytes(_png(seed=k))
    with operator_page(_service(WIDE, SlowNetwork())) as browser:
        from selenium.webdriver.common.by import By
        from selenium.webdriver.support.ui import Select, WebDriverWait

        wait = WebDriverWait(browser, 60)
        wait.until(lambda b: len(b.find_elements(By.CSS_SELECTOR, "input[data-camera]")) == 2)
        wait.until(lambda b: len(b.find_elements(By.CSS_SELECTOR, "#product option")) > 1)
        for name, path in paths.items():
            field = browser.find_element(By.CSS_SELECTOR, f"input[data-camera='{name}']")
            field.send_keys(str(path))
        Select(browser.find_element(By.ID, "product")).select_by_value("compact-700")
        browser.find_element(By.ID, "go").click()
        # The top view, not a camera's image.
        assert picture_size(browser) == [GRID.shape[1], GRID.shape[0]]
        status = browser.find_element(By.ID, "status").text
        assert status.startswith("Not located:") and "by the cameras together" in status
        assert "shifted" in browser.find_element(By.ID, "offsets").text
