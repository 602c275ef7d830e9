"""The locate service: ``mixline serve`` (FastAPI on uvicorn).

Each worker process loads the model once, warms it up on a blank image and only then
reports ready. Requests are located one at a time per worker, on one thread beside
the event loop; at most ``queue`` more wait, and any beyond are answered 503 at once
(overload never piles requests up in memory).

Routes:

- ``POST /v1/locate?product=NAME`` or ``?light_screen_mm=W,H`` (or neither: the type is
  told by the top plate), ``&overlay=true`` to get the picture: the body is the image
  (PNG, JPEG or PGM, raw or as the ``image`` field of a multipart form) -> the
  ``mixline locate`` JSON, with ``overlay_png_base64`` when asked. On a running belt,
  ``&capture_s=T&belt_mm=S``: the image's capture time (Unix s) and the belt encoder's
  reading then, mm, returned as ``capture`` with the targets they refer to (the
  targets are where the unit was at the capture; a controller following the belt
  carries them by its travel since).
- ``POST /v1/locate_views?product=NAME`` (or ``light_screen_mm``; the type must be told),
  on a cell with several guidance cameras (configs/cell_wide.yaml): a multipart body
  with one file field per camera, named as the cell names it -> the
  ``mixline locate --image CAMERA=IMG ...`` JSON (inference.multiview), and with
  ``&overlay=true`` ``topview_png_base64``: the cameras' merged top view at the type's
  top plate, the plate drawn where it was placed (inference.topview), and the cameras'
  mutual offset there as ``topview_offsets``. ``capture_s``/``belt_mm`` as above.
- ``GET /v1/cameras`` (the cell's guidance cameras), ``GET /v1/products``,
  ``GET /healthz`` (the process answers), ``GET /readyz`` (model loaded and warmed up),
  ``GET /metrics`` (Prometheus text, this worker's), ``GET /`` (the operator page).

Bad input is answered with its reason and never 500: too large a body 413; not an
image, or a corrupt one, 400; an image whose size is not the guidance camera's field,
an unknown product or light-screen sizes that match no type 422. The image's size is
read from its header before it is decoded, so a small file that claims a huge image
costs nothing.
"""

from __future__ import annotations

import asyncio
import base64
import os
import struct
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse, PlainTextResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.requests import ClientDisconnect

from inference.locator import LocateInputError, Locator, image_camera
from inference.multiview import MultiLocator
from mixline.cell import Cell
from mixline.config import Catalogue
from mixline.fileio import json_safe
from mixline.identify import IdentificationError, identify

#: The largest body taken (a 5 MP 16-bit PNG is about 10 MB).
MAX_BODY_BYTES = 32 * 1024 * 1024
#: The most images one POST /v1/locate_views takes (one per guidance camera).
MAX_CAMERAS = 8
#: Requests that may wait for the locator, per worker, beyond the one it runs.
QUEUE = 4
#: A body that takes longer than this to arrive is refused (408), and the place in the
#: queue that its request holds while it arrives is given back: a slow client holds one
#: for this long at most.
BODY_TIMEOUT_S = 30.0
#: Latency histogram's upper bounds, s.
LATENCY_BUCKETS_S = (0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)
PAGE = Path(__file__).with_name("operator.html")


class ApiError(Exception):
    """A request answered with ``status`` and ``message`` (never a traceback)."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status, self.message = status, message


def image_header_size(data: bytes) -> tuple[int, int]:
    """(width, height) px from a PNG, JPEG or PGM/PPM header, without decoding;
    ApiError 400 for anything else or a header cut short."""
    if not data:
        raise ApiError(400, "the body is empty: send a PNG, JPEG or PGM image")
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        if len(data) < 24 or data[12:16] != b"IHDR":
            raise ApiError(400, "a corrupt PNG: no image header")
        return struct.unpack(">II", data[16:24])
    if data[:2] == b"\xff\xd8":
        return _jpeg_size(data)
    if data[:2] in (b"P2", b"P5", b"P3", b"P6"):
        return _pnm_size(data)
    raise ApiError(400, "not an image: the body must be a PNG, JPEG or PGM file")


def _jpeg_size(data: bytes) -> tuple[int, int]:
    """The first frame header's size; markers may be preceded by 0xFF fill bytes."""
    at = 2
    while at + 1 < len(data):
        if data[at] != 0xFF:
            break
        while at + 1 < len(data) and data[at + 1] == 0xFF:  # fill bytes
            at += 1
        marker = data[at + 1] if at + 1 < len(data) else None
        if marker is None or marker in (0xD9, 0xDA):  # end of image, start of scan
            break
        if marker == 0x01 or 0xD0 <= marker <= 0xD8:  # no length
            at += 2
            continue
        if at + 4 > len(data):
            break
        (length,) = struct.unpack(">H", data[at + 2 : at + 4])
        if length < 2:
            break
        # Start of frame (baseline, progressive, ...), not DHT (C4), JPG (C8), DAC (CC).
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            if at + 9 > len(data):
                break
            h, w = struct.unpack(">HH", data[at + 5 : at + 9])
            return w, h
        at += 2 + length
    raise ApiError(400, "a corrupt JPEG: no frame header")


def _pnm_size(data: bytes) -> tuple[int, int]:
    """Width and height from a PGM/PPM header (comments from # to the line's end)."""
    tokens: list[bytes] = []
    for line in data[2:512].splitlines():
        tokens += line.split(b"#", 1)[0].split()
        if len(tokens) >= 2:
            break
    try:
        return int(tokens[0]), int(tokens[1])
    except (IndexError, ValueError):
        raise ApiError(400, "a corrupt PGM/PPM: no width and height") from None


def decode_image(data: bytes) -> np.ndarray:
    """The body as OpenCV reads it (grey, BGR or BGRA, 8 or 16 bit); ApiError 400."""
    if not data:
        raise ApiError(400, "the body is empty: send a PNG, JPEG or PGM image")
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise ApiError(400, "a corrupt image: OpenCV cannot decode it")
    return image


class Metrics:
    """This worker's counters, as Prometheus text."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.requests: dict[tuple[str, int], int] = {}
        self.buckets = [0] * (len(LATENCY_BUCKETS_S) + 1)
        self.latency_sum = 0.0
        self.latency_count = 0
        self.located = 0
        self.not_located = 0

    def observe(self, route: str, status: int, seconds: float) -> None:
        with self._lock:
            self.requests[(route, status)] = self.requests.get((route, status), 0) + 1
            if route == "/v1/locate":
                k = next(
                    (i for i, b in enumerate(LATENCY_BUCKETS_S) if seconds <= b),
                    len(LATENCY_BUCKETS_S),
                )
                self.buckets[k] += 1
                self.latency_sum += seconds
                self.latency_count += 1

    def result(self, located: bool) -> None:
        with self._lock:
            if located:
                self.located += 1
            else:
                self.not_located += 1

    def text(self) -> str:
        with self._lock:
            lines = [
                "# HELP mixline_requests_total Requests answered, by route and status.",
                "# TYPE mixline_requests_total counter",
            ]
            for (route, status), n in sorted(self.requests.items()):
                lines.append(f'mixline_requests_total{{route="{route}",status="{status}"}} {n}')
            lines += [
                "# HELP mixline_locate_seconds Time to answer POST /v1/locate.",
                "# TYPE mixline_locate_seconds histogram",
            ]
            total = 0
            for bound, n in zip(LATENCY_BUCKETS_S, self.buckets, strict=False):
                total += n
                lines.append(f'mixline_locate_seconds_bucket{{le="{bound:g}"}} {total}')
            total += self.buckets[-1]
            lines.append(f'mixline_locate_seconds_bucket{{le="+Inf"}} {total}')
            lines.append(f"mixline_locate_seconds_sum {self.latency_sum:.6f}")
            lines.append(f"mixline_locate_seconds_count {self.latency_count}")
            lines += [
                "# HELP mixline_units_total Units answered, by whether they were located.",
                "# TYPE mixline_units_total counter",
                f'mixline_units_total{{located="true"}} {self.located}',
                f'mixline_units_total{{located="false"}} {self.not_located}',
            ]
        return "\n".join(lines) + "\n"


@dataclass
class LocateService:
    """What a worker holds: the cell, the catalogue and the locator (framework-free:
    locate() takes the body's bytes and the query's values)."""

    cell: Cell
    catalogue: Catalogue
    locator: Locator
    #: The joint fit over the cell's guidance cameras; None for a one-camera cell.
    multi: MultiLocator | None = None

    def products(self, product: str | None, light_screen_mm: str | None):
        """The types to try; ApiError 422 for an unknown one or sizes matching none."""
        if product is not None and light_screen_mm is not None:
            raise ApiError(422, "give product or light_screen_mm, not both")
        if product is not None:
            names = [p.name for p in self.catalogue.products]
            if product not in names:
                raise ApiError(422, f"unknown product {product!r}; one of {', '.join(names)}")
            return [self.catalogue.get(product)]
        if light_screen_mm is not None:
            try:
                w, h = (float(x) for x in light_screen_mm.split(","))
            except ValueError:
                raise ApiError(
                    422, f"light_screen_mm must be W,H in mm, got {light_screen_mm!r}"
                ) from None
            try:
                tol = self.cell.light_screen_tolerance_mm
                return [identify(self.catalogue, w, h, tol).product]
            except (IdentificationError, ValueError) as exc:
                raise ApiError(422, str(exc)) from None
        return list(self.catalogue.products)

    def check_size(self, width_px: int, height_px: int, camera=None) -> None:
        """ApiError 422 unless the size is the camera's field (default: the first
        guidance camera) at some scale."""
        try:
            image_camera(camera or self.cell.guidance, width_px, height_px)
        except LocateInputError as exc:
            raise ApiError(422, str(exc)) from None

    def image(self, data: bytes, camera=None) -> np.ndarray:
        """The body's image, its size checked (check_size) from its header before it is
        decoded, and again after (the header may lie)."""
        self.check_size(*image_header_size(data), camera)
        image = decode_image(data)
        self.check_size(image.shape[1], image.shape[0], camera)
        return image

    def locate_views(
        self,
        files: dict[str, bytes],
        product: str | None,
        light_screen_mm: str | None,
        overlay: bool,
        capture: dict | None = None,
    ) -> dict:
        """One unit from one image per guidance camera (files: by camera name)."""
        if self.multi is None:
            raise ApiError(422, "this cell has one guidance camera: POST /v1/locate")
        if product is None and light_screen_mm is None:
            raise ApiError(422, "one unit under several cameras needs its type: give "
                           "product or light_screen_mm")  # fmt: skip
        kind = self.products(product, light_screen_mm)[0]
        views = {v.name: v for v in self.cell.views}
        images = {}
        for name, data in files.items():
            if name not in views:
                raise ApiError(422, f"no guidance camera {name!r}; the cell has {list(views)}")
            images[name] = self.image(data, views[name].camera)
        if not images:
            raise ApiError(400, f"no image: send one file field per camera ({list(views)})")
        loc, out = _answer(lambda: self.multi.locate(images, kind), capture)
        if overlay:
            from inference.topview import located_top_view

            top = located_top_view(self.cell, images, kind, loc.T_base_object)
            out["topview_png_base64"] = _png_base64(top.picture)
            out["topview_offsets"] = top.offsets
        return out

    def locate(
        self,
        data: bytes,
        product: str | None,
        light_screen_mm: str | None,
        overlay: bool,
        capture: dict | None = None,
    ) -> dict:
        products = self.products(product, light_screen_mm)
        image = self.image(data)
        if len(products) == 1:
            loc, out = _answer(lambda: self.locator.locate(image, products[0]), capture)
        else:
            loc, out = _answer(lambda: self.locator.locate_any(image, products), capture)
        if overlay:
            from inference.overlay import draw_location

            drawn = draw_location(image, loc, self.cell.guidance, self.catalogue.get(loc.product))
            out["overlay_png_base64"] = _png_base64(drawn)
        return out


def _answer(locate: Callable, capture: dict | None):
    """(locate()'s result, its JSON with the capture when given); ApiError 422 for what
    the locator refuses to take (LocateInputError)."""
    try:
        loc = locate()
    except LocateInputError as exc:
        raise ApiError(422, str(exc)) from None
    out = loc.to_json()
    if capture:
        out["capture"] = capture
    return loc, out


def _png_base64(image: np.ndarray) -> str:
    """The image as a PNG, base64 (ASCII)."""
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise ValueError(f"could not encode a {image.shape} image as PNG")
    return base64.b64encode(buf.tobytes()).decode("ascii")


def load_service(
    cell_path: Path | None = None,
    products_path: Path | None = None,
    model: Path | None = None,
    config_path: Path | None = None,
) -> LocateService:
    """The service from the configs (defaults: configs/) and the model they name."""
    from inference.locator import load_locate_config
    from mixline.config import CONFIG_DIR, load_catalogue
    from train.evaluate import load_runner

    cell = Cell.load(cell_path or CONFIG_DIR / "cell.yaml")
    catalogue = load_catalogue(products_path or CONFIG_DIR / "products.yaml")
    config, named = load_locate_config(config_path or CONFIG_DIR / "locate.yaml")
    runner = load_runner(model or named, threads=config.threads)
    multi = MultiLocator(cell, runner, config) if len(cell.views) > 1 else None
    return LocateService(cell, catalogue, Locator(cell, runner, config), multi)


def create_app(
    make_service: Callable[[], LocateService],
    max_body_bytes: int = MAX_BODY_BYTES,
    queue: int = QUEUE,
    body_timeout_s: float = BODY_TIMEOUT_S,
):
    """The FastAPI app. make_service runs once, at start-up, in the worker."""
    from contextlib import asynccontextmanager

    state: dict = {"service": None, "ready": False, "failed": None, "executor": None}
    metrics = Metrics()
    slots = {"taken": 0, "limit": 1 + queue}
    # Taken on the event loop's thread, given back on the locate thread's: one lock.
    slots_lock = threading.Lock()

    def give_back(_job=None) -> None:
        with slots_lock:
            slots["taken"] -= 1

    def load() -> None:
        """In the locate thread: the service, then one locate on a blank image."""
        try:
            service = make_service()
            w, h = service.cell.guidance.width_px, service.cell.guidance.height_px
            service.locator.corners(np.zeros((h, w), np.uint8))  # warm-up
        except Exception as exc:  # /readyz reports it; no crash
            state["failed"] = f"{type(exc).__name__}: {exc}"
            return
        state["service"], state["ready"] = service, True

    @asynccontextmanager
    async def lifespan(_app):
        # The port opens at once: /healthz answers, /readyz says 503 until loaded.
        executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="locate")
        state["executor"] = executor
        executor.submit(load)
        yield
        executor.shutdown(wait=False, cancel_futures=True)

    app = FastAPI(title="mixline", version="1", lifespan=lifespan)

    def error(status: int, message: str) -> JSONResponse:
        return JSONResponse({"error": message, "status": status}, status_code=status)

    @app.exception_handler(ApiError)
    async def _api_error(_request, exc: ApiError):
        return error(exc.status, exc.message)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(_request, exc: StarletteHTTPException):
        return error(exc.status_code, str(exc.detail))

    @app.exception_handler(RequestValidationError)
    async def _query_error(_request, exc: RequestValidationError):
        parts = [
            f"{'.'.join(str(x) for x in e.get('loc', ()))}: {e.get('msg', '')}"
            for e in exc.errors()
        ]
        return error(422, "; ".join(parts) or "invalid request")

    @app.exception_handler(Exception)
    async def _unexpected(_request, exc: Exception):
        return error(500, f"internal error: {type(exc).__name__}: {exc}")

    @app.middleware("http")
    async def _observe(request: Request, call_next):
        t0 = time.perf_counter()
        try:
            response = await call_next(request)
        except Exception as exc:  # counted and answered, never re-raised
            response = error(500, f"internal error: {type(exc).__name__}: {exc}")
        # The route's own path, never the raw one: a scan of odd URLs must not grow
        # the metrics (or write into them).
        route = request.scope.get("route")
        label = getattr(route, "path", None) or "other"
        metrics.observe(label, response.status_code, time.perf_counter() - t0)
        return response

    async def read_raw(request: Request) -> bytes:
        """The body as sent, at most max_body_bytes, within body_timeout_s."""
        length = request.headers.get("content-length", "")
        if length.isascii() and length.isdigit() and int(length) > max_body_bytes:
            raise ApiError(413, f"the body is {int(length)} bytes; at most {max_body_bytes}")
        chunks = []

        async def collect() -> None:
            size = 0
            async for chunk in request.stream():
                size += len(chunk)
                if size > max_body_bytes:
                    raise ApiError(413, f"the body is over {max_body_bytes} bytes")
                chunks.append(chunk)

        try:
            await asyncio.wait_for(collect(), body_timeout_s)
        except asyncio.TimeoutError:
            raise ApiError(408, f"the body took over {body_timeout_s:g} s to arrive") from None
        except ClientDisconnect:
            raise ApiError(400, "the client went away before the body arrived") from None
        return b"".join(chunks)

    def is_multipart(request: Request) -> bool:
        ctype = request.headers.get("content-type", "").split(";")[0].strip().lower()
        return ctype == "multipart/form-data"

    async def read_body(request: Request) -> bytes:
        """The image: the body itself, or a multipart body's ``image`` field."""
        data = await read_raw(request)
        if not is_multipart(request):
            return data
        image = (await _multipart_files(request, data, max_body_bytes, 1)).get("image")
        if image is None:
            raise ApiError(400, "the multipart body needs a file field named 'image'")
        return image

    async def read_files(request: Request) -> dict[str, bytes]:
        """A multipart body's file fields, by name (one per guidance camera)."""
        if not is_multipart(request):
            raise ApiError(400, "send a multipart body: one file field per guidance camera")
        data = await read_raw(request)
        return await _multipart_files(request, data, max_body_bytes, MAX_CAMERAS)

    async def run_locate(method: str, request: Request, reader, *args):
        """service.<method>(what reader(request) read, *args) on the locate thread, one
        place in the queue held while it runs."""
        if not state["ready"]:
            raise ApiError(503, _not_ready(state))
        with slots_lock:
            taken = slots["taken"]
            if taken < slots["limit"]:
                slots["taken"] += 1
        if taken >= slots["limit"]:
            raise ApiError(503, f"busy: {taken} requests in hand; try again shortly")
        job = None
        try:
            body = await reader(request)
            service: LocateService = state["service"]
            job = state["executor"].submit(getattr(service, method), body, *args)
            # The place is given back when the locate itself ends, even if this
            # request is cancelled meanwhile (the thread goes on with it).
            job.add_done_callback(give_back)
            out = await asyncio.wrap_future(job)
        finally:
            if job is None:
                give_back()
        metrics.result(out["located"])
        return JSONResponse(json_safe(out))

    def locate_route(method: str, reader):
        """The route that runs service.<method> on what reader reads of the request."""

        async def route(
            request: Request,
            product: str | None = None,
            light_screen_mm: str | None = None,
            overlay: bool = False,
            capture_s: float | None = None,
            belt_mm: float | None = None,
        ):
            capture = _capture(capture_s, belt_mm)
            return await run_locate(
                method, request, reader, product, light_screen_mm, overlay, capture
            )

        return route

    app.post("/v1/locate")(locate_route("locate", read_body))
    app.post("/v1/locate_views")(locate_route("locate_views", read_files))

    @app.get("/v1/cameras")
    async def cameras():
        service: LocateService | None = state["service"]
        if service is None:
            raise ApiError(503, _not_ready(state))
        return [
            {"name": v.name, "width_px": v.camera.width_px, "height_px": v.camera.height_px}
            for v in service.cell.views
        ]

    @app.get("/v1/products")
    async def products():
        service: LocateService | None = state["service"]
        if service is None:
            raise ApiError(503, _not_ready(state))
        return [
            {"name": p.name, "width_mm": p.width_mm, "height_mm": p.height_mm}
            for p in service.catalogue.products
        ]

    @app.get("/healthz")
    async def healthz():
        return {"status": "ok", "pid": os.getpid()}

    @app.get("/readyz")
    async def readyz():
        if not state["ready"]:
            return error(503, _not_ready(state))
        return {"status": "ready", "pid": os.getpid()}

    @app.get("/metrics")
    async def metrics_text():
        return PlainTextResponse(metrics.text(), media_type="text/plain; version=0.0.4")

    @app.get("/", response_class=HTMLResponse)
    async def page():
        return HTMLResponse(PAGE.read_text())

    return app


def _capture(capture_s: float | None, belt_mm: float | None) -> dict | None:
    """The request's capture time and belt position, checked: {"time_s", "belt_mm"}
    (either None when not given), or None when neither is; ApiError 422 for a value
    that is not finite."""
    if capture_s is None and belt_mm is None:
        return None
    for name, value in (("capture_s", capture_s), ("belt_mm", belt_mm)):
        if value is not None and not np.isfinite(value):
            raise ApiError(422, f"{name} must be a finite number, got {value}")
    return {"time_s": capture_s, "belt_mm": belt_mm}


def _not_ready(state: dict) -> str:
    if state["failed"]:
        return f"the model failed to load: {state['failed']}"
    return "the model is not loaded yet"


async def _multipart_files(request, data: bytes, max_bytes: int, max_files: int):
    """The file fields of a multipart body already read (and size-checked), by name
    ({name: bytes}); at most max_files of them (the parser refuses more: 400)."""
    sent = False

    async def receive():
        nonlocal sent
        if sent:
            return {"type": "http.disconnect"}
        sent = True
        return {"type": "http.request", "body": data, "more_body": False}

    try:
        form = await Request(request.scope, receive).form(
            max_files=max_files, max_fields=8, max_part_size=max_bytes
        )
    except Exception as exc:  # the parser's errors are not one class across versions
        raise ApiError(400, f"a malformed multipart body: {exc}") from None
    try:
        files = {}
        for name, value in form.multi_items():
            if isinstance(value, str):
                continue
            if name in files:
                raise ApiError(400, f"the multipart body has two files named {name!r}")
            files[name] = await value.read()
        return files
    finally:
        await form.close()


def app_factory():
    """uvicorn's factory (mixline serve): the service from the environment's paths."""
    env = os.environ.get

    def make() -> LocateService:
        return load_service(
            Path(env("MIXLINE_CELL")) if env("MIXLINE_CELL") else None,
            Path(env("MIXLINE_PRODUCTS")) if env("MIXLINE_PRODUCTS") else None,
            Path(env("MIXLINE_MODEL")) if env("MIXLINE_MODEL") else None,
        )

    return create_app(make, queue=int(env("MIXLINE_QUEUE", QUEUE)))
