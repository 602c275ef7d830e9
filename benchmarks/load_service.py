"""Load on the locate service (a benchmark: prints, never asserts).

    .venv/bin/python benchmarks/load_service.py [--model M.onnx] [--clients 4]
        [--seconds 60] [--overload 10] [--overload-seconds 20] [--image PNG] [--json OUT]

Starts ``mixline serve`` on 127.0.0.1 (a free port, one worker), waits until it is
ready, then: ``--clients`` clients post the same guidance image back to back for
``--seconds`` (the steady load: errors, p50 and p99 latency, throughput), then
``--overload`` times as many for ``--overload-seconds`` (how many got 503 at once, that
the service still answers /healthz afterwards, and its resident memory before, at the
peak and after, read from /proc). Every request has a timeout; the run is bounded in
time and in requests.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rss_mb(pid: int) -> float:
    """Resident memory of pid and its children, MB (Linux /proc)."""
    total = 0
    pids = [pid]
    try:
        children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
        pids += [int(c) for c in children]
    except OSError:
        pass
    for p in pids:
        try:
            for line in Path(f"/proc/{p}/status").read_text().splitlines():
                if line.startswith("VmRSS:"):
                    total += int(line.split()[1])
        except OSError:
            pass
    return total / 1024


def _status(url: str, body: bytes | None = None, timeout: float = 30.0) -> int:
    """The HTTP status of a GET (or a POST of body as a PNG); -1 if no answer came."""
    request = urllib.request.Request(url, data=body, headers={"content-type": "image/png"})
    try:
        with urllib.request.urlopen(request, timeout=timeout) as response:
            response.read()
            return response.status
    except urllib.error.HTTPError as exc:
        return exc.code
    except OSError:
        return -1


def _load(url: str, body: bytes, clients: int, seconds: float, max_requests: int) -> dict:
    results: list[tuple[int, float]] = []
    lock = threading.Lock()
    stop_at = time.monotonic() + seconds

    def client() -> None:
        while time.monotonic() < stop_at:
            with lock:
                if len(results) >= max_requests:
                    return
            t0 = time.perf_counter()
            status = _status(url, body)
            with lock:
                results.append((status, time.perf_counter() - t0))

    threads = [threading.Thread(target=client) for _ in range(clients)]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    status = np.array([s for s, _ in results])
    lat = np.array([d for s, d in results if s == 200]) * 1000
    return {
        "clients": clients,
        "seconds": round(wall, 1),
        "requests": len(results),
        "ok": int((status == 200).sum()),
        "busy_503": int((status == 503).sum()),
        "errors": int(((status != 200) & (status != 503)).sum()),
        "throughput_per_s": round(float((status == 200).sum() / wall), 2),
        "p50_ms": round(float(np.percentile(lat, 50)), 1) if lat.size else None,
        "p99_ms": round(float(np.percentile(lat, 99)), 1) if lat.size else None,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", type=Path)
    parser.add_argument("--image", type=Path, help="a guidance image (default: one rendered)")
    parser.add_argument("--clients", type=int, default=4)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--overload", type=int, default=10)
    parser.add_argument("--overload-seconds", type=float, default=20.0)
    parser.add_argument("--max-requests", type=int, default=20000)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()

    if args.image:
        body = args.image.read_bytes()
    else:
        import cv2

        from data_synth.config import SynthSetup
        from data_synth.scene import Synthesizer

        synth = Synthesizer(SynthSetup(), 11)
        image, _ = synth.render(synth.sample(0))
        body = cv2.imencode(".png", image)[1].tobytes()
    port = _free_port()
    cmd = [sys.executable, "-m", "mixline.cli", "serve", "--port", str(port)]
    if args.model:
        cmd += ["--model", str(args.model)]
    server = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if _status(base + "/readyz", timeout=2) == 200:
                break
            if server.poll() is not None:
                raise SystemExit(f"the service exited: {server.stderr.read().decode()[-2000:]}")
            time.sleep(0.5)
        else:
            raise SystemExit("the service was not ready within 120 s")
        rss0 = _rss_mb(server.pid)
        url = base + "/v1/locate"
        steady = _load(url, body, args.clients, args.seconds, args.max_requests)
        rss1 = _rss_mb(server.pid)
        peak = {"mb": rss1}

        def watch(stop: threading.Event) -> None:
            while not stop.wait(0.5):
                peak["mb"] = max(peak["mb"], _rss_mb(server.pid))

        stop = threading.Event()
        watcher = threading.Thread(target=watch, args=(stop,), daemon=True)
        watcher.start()
        over = _load(
            url, body, args.clients * args.overload, args.overload_seconds, args.max_requests
        )
        stop.set()
        alive = _status(base + "/healthz", timeout=5) == 200
        out = {
            "cpu_count": os.cpu_count(),
            "steady": steady,
            "overload": over,
            "alive_after": alive,
            "rss_mb": {
                "ready": round(rss0, 1),
                "after_steady": round(rss1, 1),
                "peak_overload": round(peak["mb"], 1),
                "after": round(_rss_mb(server.pid), 1),
            },
        }
    finally:
        server.terminate()
        server.wait(10)
    print(json.dumps(out, indent=1))
    if args.json:
        args.json.write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
