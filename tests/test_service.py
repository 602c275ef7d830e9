"""The locate service over HTTP: routes, every bad input's status and message, overload."""

from __future__ import annotations

import contextlib
import struct
import threading

import cv2
import numpy as np
import pytest

fastapi = pytest.importorskip("fastapi")
from fastapi.testclient import TestClient  # noqa: E402
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from inference.locator import Locator  # noqa: E402
from inference.service import (  # noqa: E402
    ApiError,
    LocateService,
    create_app,
    image_header_size,
)
from mixline.cell import Cell  # noqa: E402
from mixline.config import load_catalogue  # noqa: E402

W, H = 648, 486  # the guidance camera's field at a quarter of its 2592 x 1944


class SlowNetwork:
    """A real (untrained, tiny) corner network that can be held mid-request."""

    def __init__(self) -> None:
        import torch

        from models.corner_net import build_model
        from train.evaluate import TorchRunner

        torch.manual_seed(0)
        self.runner = TorchRunner(build_model("fast", width=4), 1.0)
        self.hold = threading.Event()
        self.hold.set()
        self.entered = threading.Event()

    def __call__(self, images):
        self.entered.set()
        self.hold.wait(10)
        return self.runner(images)


@pytest.fixture(scope="module")
def parts():
    cell, catalogue = Cell.load(), load_catalogue()
    return cell, catalogue


class _Started:
    """A TestClient entered and waited on until /readyz (the model loads after the
    port opens)."""

    def __init__(self, client):
        self.client = client

    def __enter__(self):
        self.client.__enter__()
        for _ in range(600):
            if self.client.get("/readyz").status_code == 200:
                return self.client
            threading.Event().wait(0.05)
        raise AssertionError("the service was not ready within 30 s")

    def __exit__(self, *exc):
        return self.client.__exit__(*exc)


def _client(parts, **kwargs):
    cell, catalogue = parts
    net = SlowNetwork()
    service = LocateService(cell, catalogue, Locator(cell, net))
    app = create_app(lambda: service, **kwargs)
    return _Started(TestClient(app, raise_server_exceptions=False)), net


@pytest.fixture(scope="module")
def served(parts):
    started, _ = _client(parts)
    with started as client:
        yield client


def _png(w=W, h=H, value=90) -> bytes:
    image = np.full((h, w), value, np.uint8)
    cv2.rectangle(image, (200, 150), (450, 330), 200, -1)
    return cv2.imencode(".png", image)[1].tobytes()


def test_the_routes_answer_and_a_png_is_located_or_says_why(parts):
    started, _ = _client(parts)
    with started as client:
        assert client.get("/healthz").json()["status"] == "ok"
        assert client.get("/readyz").status_code == 200
        names = [p["name"] for p in client.get("/v1/products").json()]
        assert "compact-700" in names
        r = client.post(
            "/v1/locate?product=compact-700",
            content=_png(),
            headers={"content-type": "image/png"},
        )
        assert r.status_code == 200, r.text
        out = r.json()
        assert {"located", "reason", "product", "corners", "targets", "timing_ms"} <= set(out)
        assert out["product"] == "compact-700" and [c["name"] for c in out["corners"]] == [
            "TL", "TR", "BR", "BL"
        ]  # fmt: skip
        assert out["located"] is False and out["targets"] == [] and out["reason"]
        assert "capture" not in out
        r = client.post(
            "/v1/locate",
            params={"product": "compact-700", "capture_s": 1765000000.25, "belt_mm": 4210.5},
            content=_png(),
        )
        assert r.json()["capture"] == {"time_s": 1765000000.25, "belt_mm": 4210.5}
        page = client.get("/")
        assert page.status_code == 200 and "<form" in page.text


def test_a_multipart_upload_with_the_overlay(parts):
    started, _ = _client(parts)
    with started as client:
        r = client.post(
            "/v1/locate",
            params={"light_screen_mm": _light_screen(parts, "compact-700"), "overlay": "true"},
            files={"image": ("unit.png", _png(), "image/png")},
        )
        assert r.status_code == 200, r.text
        import base64

        png = base64.b64decode(r.json()["overlay_png_base64"])
        drawn = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
        assert drawn.shape == (H, W, 3)


def _light_screen(parts, name):
    p = parts[1].get(name)
    return f"{p.width_mm},{p.height_mm}"


@pytest.mark.parametrize(
    "body, query, status, message",
    [
        (b"", {}, 400, "empty"),
        (b"hello, not an image", {}, 400, "not an image"),
        (b"\x89PNG\r\n\x1a\n" + b"\x00" * 4, {}, 400, "corrupt PNG"),
        (_png()[:40], {}, 400, "corrupt image"),
        (b"\xff\xd8\xff\xe0\x00\x10JFIF", {}, 400, "corrupt JPEG"),
        (_png(100, 100), {}, 422, "not the guidance camera's"),
        (_png(), {"product": "no-such-unit"}, 422, "unknown product 'no-such-unit'"),
        (_png(), {"light_screen_mm": "5,5"}, 422, "no product type within"),
        (_png(), {"light_screen_mm": "wide"}, 422, "W,H in mm"),
        (_png(), {"product": "compact-700", "light_screen_mm": "1,1"}, 422, "not both"),
        (_png(), {"belt_mm": "nan"}, 422, "belt_mm must be a finite number"),
    ],
)
def test_bad_input_gets_its_status_and_says_why(served, body, query, status, message):
    r = served.post("/v1/locate", params=query, content=body)
    assert r.status_code == status, r.text
    assert message in r.json()["error"]


def test_too_large_a_body_is_refused_before_it_is_read(parts):
    started, _ = _client(parts, max_body_bytes=10_000)
    with started as client:
        r = client.post("/v1/locate", content=b"\x00" * 20_000)
        assert r.status_code == 413 and "at most 10000" in r.json()["error"]
        r = client.post("/v1/locate", files={"image": ("x.png", b"\x00" * 20_000, "image/png")})
        assert r.status_code == 413


def test_a_multipart_body_without_an_image_field_is_refused(served):
    r = served.post("/v1/locate", files={"picture": ("x.png", _png(), "image/png")})
    assert r.status_code == 400 and "'image'" in r.json()["error"]


def test_a_multipart_body_with_more_than_one_file_is_refused(served):
    one = ("x.png", _png(), "image/png")
    r = served.post("/v1/locate", files=[("image", one), ("extra", one)])
    assert r.status_code == 400 and "malformed multipart" in r.json()["error"]


def test_requests_beyond_the_queue_get_503_at_once(parts):
    started, net = _client(parts, queue=0)
    with started as client:
        net.hold.clear()
        net.entered.clear()
        first: dict = {}
        t = threading.Thread(
            target=lambda: first.update(r=client.post("/v1/locate", content=_png()))
        )
        t.start()
        assert net.entered.wait(10)  # the first is being located
        r = client.post("/v1/locate", content=_png())
        assert r.status_code == 503 and "busy" in r.json()["error"]
        net.hold.set()
        t.join(30)
        assert first["r"].status_code == 200
        text = client.get("/metrics").text
        assert 'mixline_requests_total{route="/v1/locate",status="503"} 1' in text
        assert 'mixline_requests_total{route="/v1/locate",status="200"} 1' in text
        assert 'mixline_units_total{located="false"} 1' in text
        assert 'mixline_locate_seconds_bucket{le="+Inf"} 2' in text


def test_image_sizes_are_read_from_the_headers():
    png = _png(123, 45)
    assert image_header_size(png) == (123, 45)
    jpg = cv2.imencode(".jpg", np.zeros((45, 123), np.uint8))[1].tobytes()
    assert image_header_size(jpg) == (123, 45)
    pgm = cv2.imencode(".pgm", np.zeros((45, 123), np.uint8))[1].tobytes()
    assert image_header_size(pgm) == (123, 45)
    with pytest.raises(ApiError, match="not an image"):
        image_header_size(b"GIF89a")
    # A marker may follow any number of 0xFF fill bytes: the frame is still found.
    assert image_header_size(jpg[:2] + b"\xff\xff\xff" + jpg[2:]) == (123, 45)
    assert image_header_size(b"P5\n# made by GIMP\n123 45\n255\n") == (123, 45)


def test_a_jpeg_cannot_hide_a_huge_frame_behind_fill_bytes():
    """FF FF C0 ...: read without skipping the fill byte, "C0 00" would be a segment
    length that jumps over the real frame header to a made-up one."""
    real = b"\xff\xc0\x00\x11\x08" + struct.pack(">HH", 4000, 4000)
    fake = b"\xff\xc0\x00\x11\x08" + struct.pack(">HH", 486, 648)
    data = b"\xff\xd8\xff" + real + b"\x00" * (0xC000 - 9) + fake
    assert image_header_size(data) == (4000, 4000)


@settings(max_examples=60, deadline=None)
@given(
    body=st.one_of(
        st.binary(max_size=300),
        st.builds(lambda b: b"\x89PNG\r\n\x1a\n" + b, st.binary(max_size=200)),
        st.builds(lambda b: b"\xff\xd8" + b, st.binary(max_size=200)),
        st.builds(lambda b: b"P5" + b, st.binary(max_size=100)),
    ),
    query=st.dictionaries(
        st.sampled_from(["product", "light_screen_mm", "overlay"]),
        st.text(max_size=20),
        max_size=3,
    ),
)
def test_fuzzed_bodies_and_queries_never_get_a_500(served, body, query):
    r = served.post("/v1/locate", params=query, content=body)
    assert r.status_code in (200, 400, 413, 422), (r.status_code, r.text)
    assert r.status_code == 200 or r.json()["error"]


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def operator_page(service: LocateService):
    """The service on a free port and its operator page open in a real headless browser
    (Debian's chromium, driven by chromedriver; skipped without them): yields the
    browser (selenium) once the service is ready and the page loaded."""
    import shutil
    import time
    import urllib.request

    import uvicorn

    chromedriver = shutil.which("chromedriver")
    if chromedriver is None or shutil.which("chromium") is None:
        pytest.skip("needs Debian's chromium and chromium-driver (scripts/setup.sh installs them)")
    webdriver = pytest.importorskip("selenium.webdriver")
    port = _free_port()
    server = uvicorn.Server(
        uvicorn.Config(create_app(lambda: service), host="127.0.0.1", port=port, log_level="error")
    )
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    options = webdriver.ChromeOptions()
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"):
        options.add_argument(flag)
    options.binary_location = shutil.which("chromium")
    browser = webdriver.Chrome(service=webdriver.ChromeService(chromedriver), options=options)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/readyz", timeout=2):
                    break  # 200: ready (a 503 raises)
            except OSError:
                time.sleep(0.1)
        browser.get(f"http://127.0.0.1:{port}/")
        yield browser
    finally:
        browser.quit()
        server.should_exit = True
        thread.join(10)


def picture_size(browser) -> list[int]:
    """The operator page's picture, once shown and loaded: [width, height] px."""
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    wait = WebDriverWait(browser, 60)
    wait.until(lambda b: b.find_element(By.ID, "overlay").is_displayed())
    wait.until(lambda b: b.execute_script("return document.getElementById('overlay').complete"))
    return browser.execute_script(
        "const i = document.getElementById('overlay');return [i.naturalWidth, i.naturalHeight];"
    )


def test_the_operator_page_uploads_an_image_and_shows_the_overlay(parts, tmp_path):
    cell, catalogue = parts
    image = tmp_path / "unit.png"
    image.write_bytes(_png())
    with operator_page(LocateService(cell, catalogue, Locator(cell, SlowNetwork()))) as browser:
        from selenium.webdriver.common.by import By
        from selenium.webdriver.support.ui import WebDriverWait

        wait = WebDriverWait(browser, 60)
        wait.until(lambda b: len(b.find_elements(By.CSS_SELECTOR, "#product option")) > 1)
        browser.find_element(By.ID, "image").send_keys(str(image))
        browser.find_element(By.ID, "go").click()
        assert picture_size(browser) == [W, H]
        status = browser.find_element(By.ID, "status").text
        assert status.startswith("Not located:") and "ms" in status
        corners = browser.find_elements(By.CSS_SELECTOR, "#tables table:first-child tr")
        assert len(corners) == 5  # the head and TL, TR, BR, BL


def test_metrics_name_routes_not_raw_paths(served):
    served.get("/no/such/page")
    served.get("/a%22%7D%201%0Afake_metric%7Bx%3D%22")
    text = served.get("/metrics").text
    assert "fake_metric" not in text and "/no/such/page" not in text
    assert 'route="other",status="404"' in text


def test_a_place_in_the_queue_is_given_back_after_a_refused_request(parts):
    started, _ = _client(parts, queue=0)
    with started as client:
        for _ in range(3):  # with one place only, a leak would answer 503 the second time
            assert client.post("/v1/locate", content=b"not an image").status_code == 400
        assert client.post("/v1/locate", content=_png()).status_code == 200


def test_readyz_says_503_while_loading_and_why_a_load_failed(parts):
    def broken():
        raise OSError("no such model file: m.onnx")

    with TestClient(create_app(broken), raise_server_exceptions=False) as client:
        assert client.get("/healthz").status_code == 200
        for _ in range(100):
            r = client.get("/readyz")
            if "failed" in r.json()["error"]:
                break
            threading.Event().wait(0.05)
        assert r.status_code == 503 and "no such model file" in r.json()["error"]
        assert client.post("/v1/locate", content=_png()).status_code == 503
