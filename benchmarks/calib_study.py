"""How good each calibration gets, in simulation (a study: prints, never asserts).

    .venv/bin/python benchmarks/calib_study.py [--stations 3 5 8 12 15 20 25]
        [--noise 0.05 0.1 0.2 0.5] [--trials 3] [--scale 0.5] [--json OUT] [--png OUT]

For every number of stations and every corner noise (px), ``--trials`` simulated
calibrations of the cell (calib/sim.py: the cell config is the truth, views rendered
through each camera's lens at ``--scale`` of its resolution, the arm's repeatability on
every flange pose): the error of T_robot_eih by each of OpenCV's methods, and of
T_base_eth the paper's shortcut (from as many shared views) against the classic
eye-to-hand (Park). Median over the trials (a trial whose stations a solver refuses
is left out of it and counted in ``refused``; the JSON also holds the worst trial of
Park, the shortcut and the classic way). Prints a table; --png plots error against
stations, one panel per calibration and unit, one line per method and noise.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from calib.boards import parse_board
from calib.handeye import METHODS
from calib.sim import CalibrationSim, one_trial
from mixline.cell import Cell
from mixline.progress import Progress


def study(stations, noises, trials, scale, seed=0) -> dict:
    sim = CalibrationSim(Cell.load(), parse_board("chessboard:9x6:30mm"), scale=scale, seed=seed)
    rng = np.random.default_rng(seed)
    runs: dict = {}
    bar = Progress(len(stations) * trials, "calib study", unit="trials")
    for n in stations:
        for _ in range(trials):
            for noise, r in one_trial(sim, n, noises, list(METHODS), rng).items():
                runs.setdefault((n, noise), []).append(r)
            bar.update()
    bar.close()
    table = []
    for (n, noise), rs in sorted(runs.items()):
        row = {"stations": n, "noise_px": noise}
        for m in METHODS:
            row[f"eih_{m}"] = _median([r["eye_in_hand"][m] for r in rs])
        row["eth_shortcut"] = _median([r["shortcut"] for r in rs])
        row["eth_classic_park"] = _median([r["classic"]["park"] for r in rs])
        row["worst"] = {
            "eih_park": _worst([r["eye_in_hand"]["park"] for r in rs]),
            "eth_shortcut": _worst([r["shortcut"] for r in rs]),
            "eth_classic_park": _worst([r["classic"]["park"] for r in rs]),
        }
        row["refused"] = sum(
            np.isnan(r["shortcut"][0]) or any(np.isnan(v[0]) for v in r["eye_in_hand"].values())
            for r in rs
        )
        table.append(row)
    return {"scale": scale, "trials": trials, "rows": table}


def _median(errors: list[tuple[float, float]]) -> list[float]:
    """The median (mm, deg) over the trials that were not refused (nan if all were)."""
    e = np.array(errors, float)
    kept = e[~np.isnan(e[:, 0])]
    return np.median(kept, axis=0).tolist() if len(kept) else [float("nan")] * 2


def _worst(errors: list[tuple[float, float]]) -> list[float]:
    """The largest mm and the largest deg over the trials not refused."""
    e = np.array(errors, float)
    kept = e[~np.isnan(e[:, 0])]
    return kept.max(axis=0).tolist() if len(kept) else [float("nan")] * 2


def print_table(result: dict) -> None:
    keys = [k for k in result["rows"][0] if k not in ("stations", "noise_px", "refused", "worst")]
    print("median error, mm / deg, over", result["trials"], "trials")
    print("stations noise " + " ".join(f"{k:>18}" for k in keys) + " refused")
    for row in result["rows"]:
        cells = " ".join(f"{row[k][0]:8.3f} /{row[k][1]:7.4f}" for k in keys)
        print(f"{row['stations']:8d} {row['noise_px']:5.2f} {cells} {row['refused']:7d}")


def plot(result: dict, path: Path) -> None:
    """Error against stations, a grid of panels (train.curves'): a row for each of
    T_robot_eih mm and deg (Park, Tsai) and T_base_eth mm and deg (the shortcut, the
    classic way), a column for each corner noise."""
    import cv2

    from train.curves import line_panel

    rows = result["rows"]
    noises = sorted({r["noise_px"] for r in rows})
    lines = {
        "T_robot_eih": {"park": "eih_park", "tsai": "eih_tsai"},
        "T_base_eth": {"shortcut": "eth_shortcut", "classic": "eth_classic_park"},
    }
    grid = []
    for what, keys in lines.items():
        for unit, k in (("mm", 0), ("deg", 1)):
            panels = []
            for noise in noises:
                sub = [r for r in rows if r["noise_px"] == noise]
                n = np.array([r["stations"] for r in sub], float)
                series = {m: np.array([r[key][k] for r in sub]) for m, key in keys.items()}
                title = f"{what}, {unit}, {noise:g} px"
                panels.append(line_panel(title, n, series, log=True, xlabel="stations"))
            grid.append(np.hstack(panels))
    _, buf = cv2.imencode(".png", np.vstack(grid))
    path.write_bytes(buf.tobytes())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--stations", type=int, nargs="+", default=[3, 5, 8, 12, 15, 20, 25])
    parser.add_argument("--noise", type=float, nargs="+", default=[0.05, 0.1, 0.2, 0.5])
    parser.add_argument("--trials", type=int, default=3)
    parser.add_argument("--scale", type=float, default=0.5)
    parser.add_argument("--json", type=Path)
    parser.add_argument("--png", type=Path)
    args = parser.parse_args()
    t0 = time.perf_counter()
    result = study(args.stations, args.noise, args.trials, args.scale)
    result["seconds"] = time.perf_counter() - t0
    print_table(result)
    if args.json:
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    if args.png:
        plot(result, args.png)


if __name__ == "__main__":
    main()
