"""Latency of the locate pipeline, stage by stage (a benchmark: prints, never asserts).

    .venv/bin/python benchmarks/bench_locate.py [--data data/test] [--frames 200]
        [--model models/reference/model.onnx] [--checkpoint models/reference/model.pt]
        [--paper CKPT] [--threads min(4, cores)] [--json OUT]

One run, the same frames (guidance images at the working resolution, 648 x 486) through
three pipelines that differ only in the network: the default model in onnxruntime,
the same model in eager PyTorch, and the paper's faithful network in eager PyTorch
(``--paper``: a checkpoint of it, else untrained weights of the same shape, which time
alike in the network; they find no corner, so that pipeline is given the pose and
targets stages' times of the default one, frame by frame: what a trained network
finding those corners would pay). The frames go through the three in turn, 25 at a
time, so that a machine whose speed drifts (a shared one) slows them alike. Per stage:
p50 and p99 in ms. Also the networks' achieved GFLOP/s (their convolutions' operations
per forward pass / the forward's median time) beside this machine's peak measured in
the same run by a large float32 matrix product.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from inference.locator import Locator, load_locate_config
from inference.network import OnnxNetwork
from mixline.cell import Cell
from mixline.config import CONFIG_DIR, load_catalogue
from models.checkpoint import load_checkpoint
from models.corner_net import build_model, pad_to
from models.flops import count_flops
from train.data import CocoCorners
from train.evaluate import TorchRunner

STAGES = ("preprocess", "network", "decode", "pose", "targets", "total")


def matmul_gflops(n: int = 2048, repeats: int = 5) -> float:
    a, b = torch.rand(n, n), torch.rand(n, n)
    a @ b
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t0)
    return 2 * n**3 / min(times) / 1e9


#: The stages after the network: a network that found the corners pays for them.
DOWNSTREAM = ("pose", "targets")


def run(locators: dict, frames: list, products: list, borrow: dict, block: int = 25) -> dict:
    """The frames through every pipeline, ``block`` frames at a time each in turn: a
    machine whose speed drifts slows them alike, and a pipeline seldom runs just after
    another (whose caches and threads it would inherit). borrow: pipeline -> the
    pipeline whose pose and targets stages it takes, frame by frame (an untrained
    network finds no corner and so would skip the stages a trained one pays for)."""
    times = {name: {s: [] for s in STAGES} for name in locators}
    located = dict.fromkeys(locators, 0)
    timings: list[dict] = [{} for _ in frames]
    for start in range(0, len(frames), block):
        for name, locator in locators.items():
            for i in range(start, min(start + block, len(frames))):
                loc = locator.locate(frames[i], products[i])
                located[name] += loc.located
                timings[i][name] = dict(loc.timing_ms)
    for timing in timings:
        for name, lender in borrow.items():
            own = timing[name]
            own["total"] -= sum(own.get(s, 0.0) for s in DOWNSTREAM)
            for s in DOWNSTREAM:
                own[s] = timing[lender].get(s, 0.0)
                own["total"] += own[s]
        for name in locators:
            for s in STAGES:
                times[name][s].append(timing[name].get(s, 0.0))
    return {
        name: {
            "stages_ms": {
                s: {"p50": float(np.percentile(v, 50)), "p99": float(np.percentile(v, 99))}
                for s, v in t.items()
            },
            "located": located[name],
            "frames": len(frames),
        }
        for name, t in times.items()
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", type=Path, default=Path("data/test"))
    parser.add_argument("--frames", type=int, default=200)
    root = Path(__file__).resolve().parent.parent
    parser.add_argument("--model", type=Path, default=root / "models/reference/model.onnx")
    parser.add_argument("--checkpoint", type=Path, default=root / "models/reference/model.pt")
    parser.add_argument("--paper", type=Path, help="a checkpoint of the paper's network")
    # The paper's 4 threads, or the cores there are: more threads than cores make
    # PyTorch's and onnxruntime's pools fight (a matrix product ran 30 times slower).
    parser.add_argument("--threads", type=int, default=min(4, os.cpu_count() or 1))
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    cell = Cell.load()
    catalogue = load_catalogue()
    config, _ = load_locate_config(CONFIG_DIR / "locate.yaml")
    data = CocoCorners(args.data)
    n = min(args.frames, len(data))
    frames = [cv2.imread(str(data.files[i]), cv2.IMREAD_GRAYSCALE) for i in range(n)]
    names = [data.products.get(data.image_ids[i]) or catalogue.products[0].name for i in range(n)]
    products = [catalogue.get(p) for p in names]

    fast, fast_cfg = load_checkpoint(args.checkpoint)
    if args.paper:
        paper, paper_cfg = load_checkpoint(args.paper)
        paper_sigma, paper_note = paper_cfg["target"]["sigma_cells"], str(args.paper)
    else:
        paper, paper_sigma, paper_note = build_model("paper", width=16), 4.0, "untrained"
    nets = {
        "onnxruntime": OnnxNetwork(args.model, threads=args.threads),
        "pytorch": TorchRunner(fast, fast_cfg["target"]["sigma_cells"]),
        "faithful": TorchRunner(paper, paper_sigma),
    }
    x = pad_to(torch.zeros(1, 1, 486, 648))
    flops = {"onnxruntime": count_flops(fast, x), "pytorch": count_flops(fast, x)}
    flops["faithful"] = count_flops(paper, x)
    peak = matmul_gflops()
    report = {"frames": n, "threads": args.threads, "peak_matmul_gflops": peak, "pipelines": {}}
    borrow = {} if args.paper else {"faithful": "onnxruntime"}
    locators = {name: Locator(cell, net, config) for name, net in nets.items()}
    for name, r in run(locators, frames, products, borrow).items():
        net_ms = r["stages_ms"]["network"]["p50"]
        r["gflop_per_frame"] = flops[name] / 1e9
        r["achieved_gflops"] = flops[name] / 1e9 / (net_ms / 1000)
        report["pipelines"][name] = r
        print(f"{name}: located {r['located']}/{n}", flush=True)
    report["pipelines"]["faithful"]["weights"] = paper_note
    if borrow:
        report["pipelines"]["faithful"]["pose_and_targets"] = (
            "the onnxruntime pipeline's, frame by frame (untrained weights find no corner)"
        )
        print("faithful: untrained weights; its pose and targets stages are the default's")
    p = report["pipelines"]
    total = {k: v["stages_ms"]["total"]["p50"] for k, v in p.items()}
    report["speedup_vs_faithful"] = total["faithful"] / total["onnxruntime"]
    report["speedup_onnx_vs_pytorch"] = total["pytorch"] / total["onnxruntime"]

    print(f"\n{n} frames, {args.threads} threads; ms p50 / p99 per stage")
    print(f"{'stage':12}" + "".join(f"{k:>22}" for k in p))
    for s in STAGES:
        cells = "".join(
            f"{v['stages_ms'][s]['p50']:>12.2f} / {v['stages_ms'][s]['p99']:>7.2f}"
            for v in p.values()
        )
        print(f"{s:12}{cells}")
    print(
        "GFLOP per frame: "
        + ", ".join(f"{k} {v['gflop_per_frame']:.2f}" for k, v in p.items())
        + "; achieved GFLOP/s: "
        + ", ".join(f"{k} {v['achieved_gflops']:.1f}" for k, v in p.items())
        + f"; this machine's float32 matmul peak: {peak:.1f} GFLOP/s"
    )
    print(
        f"end to end (p50): the default pipeline is {report['speedup_vs_faithful']:.1f}x faster "
        f"than the paper's network; onnxruntime is "
        f"{report['speedup_onnx_vs_pytorch']:.2f}x eager PyTorch"
    )
    if args.json:
        args.json.write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
