"""Rendering speed of `mixline synth` with 1 and 2 workers (not a test).

    .venv/bin/python benchmarks/bench_synth.py [--n 60] [--config configs/synth.yaml]

Renders n images at the guidance camera's working resolution into a temporary folder
with 1, then 2 worker processes, and prints images/s (start-up of the workers
included) and the speed-up.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from data_synth.config import SynthSetup
from data_synth.dataset import generate
from mixline.config import CONFIG_DIR


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=60)
    parser.add_argument("--config", type=Path, default=CONFIG_DIR / "synth.yaml")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    args = parser.parse_args()
    setup = SynthSetup(args.config)
    cam = setup.guidance
    print(f"{args.n} images of {cam.width_px} x {cam.height_px} px, {os.cpu_count()} CPUs")
    rates = {}
    for workers in args.workers:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            generate(
                args.config, Path(tmp) / "ds", args.n, seed=12345, workers=workers, progress=False
            )
            seconds = time.perf_counter() - t0
        rates[workers] = args.n / seconds
        print(f"workers {workers}: {seconds:6.1f} s, {rates[workers]:5.2f} images/s")
    base = rates[args.workers[0]]
    for workers, rate in rates.items():
        print(f"speed-up with {workers} workers: {rate / base:.2f}x")


if __name__ == "__main__":
    main()
