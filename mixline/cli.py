"""The ``mixline`` command line.

    mixline cycle [--product NAME] [--x-mm X --y-mm Y --yaw-deg A] [--json]
    mixline robot fk --joints-deg q1,...,q6
    mixline robot ik --pose-json FILE [--seed-deg q1,...,q6]
    mixline identify --light-screen W,H
    mixline targets --product NAME --object-pose-json FILE
    mixline synth --out DIR --n N --seed S [--config FILE] [--workers K] [--preview]
    mixline eval --data DIR [--model PATH] [--json OUT] [--gallery PNG]
    mixline export --checkpoint CKPT --out MODEL.onnx
    mixline locate --image IMG... [--model M.onnx] [--product NAME | --light-screen W,H]
                   [--json OUT] [--overlay OUT.png] [--config configs/locate.yaml]

Results go to stdout as JSON (``cycle`` prints a table unless ``--json``). Bad input
gives one line on stderr and exit code 2. Lengths in mm, angles in degrees; RPY is the
paper's (Rz, Ry, Rx).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import sys
import threading
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from inference.robot_link import LINK_NAME, LinkError
from inference.robot_sim import JOINT_SPEED_DEG_S
from mixline import se3
from mixline.cell import Cell, T_belt_object_on_belt, product_targets
from mixline.config import CONFIG_DIR, Catalogue, load_catalogue
from mixline.fileio import json_safe, read_image
from mixline.identify import check_distinguishable, identify
from mixline.yamlio import ConfigError

EXIT_BAD_INPUT = 2
#: A run stopped by Ctrl-C or SIGTERM (128 + SIGINT, as a shell reports Ctrl-C).
EXIT_STOPPED = 130
#: The trained reference corner network (train/train.py on configs/train.yaml).
REFERENCE_MODEL = Path(__file__).resolve().parent.parent / "models" / "reference" / "model.pt"


#: Images timed one at a time by `mixline eval` (after two warm-up runs).
EVAL_TIMED_IMAGES = 50


class UsageError(ValueError):
    """Bad input on the command line or in a file it names."""


# -- small parsers ----------------------------------------------------------------------


def _floats(text: str, n: int, what: str) -> np.ndarray:
    parts = [p for p in re.split(r"[,\s]+", text.strip()) if p]
    try:
        values = np.array([float(p) for p in parts])
    except ValueError:
        raise UsageError(
            f"{what}: expected {n} numbers separated by commas, got {text!r}"
        ) from None
    if values.size != n or not np.all(np.isfinite(values)):
        raise UsageError(f"{what}: expected {n} finite numbers, got {text!r}")
    return values


def _read_json(path: str, what: str) -> Any:
    try:
        text = sys.stdin.read() if path == "-" else Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise UsageError(f"{what}: cannot read {path} ({exc.strerror})") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise UsageError(f"{what}: {path} is not JSON ({exc.msg} at line {exc.lineno})") from None
    except RecursionError:
        raise UsageError(f"{what}: {path} is nested too deeply to be a pose") from None


def _pose_from_json(data: Any, key: str, what: str) -> np.ndarray:
    """A pose from ``{key: 4x4}``, ``{"xyz_mm": .., "rpy_deg": ..}`` or a bare 4x4 list."""
    if isinstance(data, dict) and key in data:
        matrix = data[key]
        if isinstance(matrix, dict) and "matrix" in matrix:  # the configs' {matrix: 4x4}
            matrix = matrix["matrix"]
    elif isinstance(data, dict) and {"xyz_mm", "rpy_deg"} <= data.keys():
        try:
            return se3.T_from_xyz_rpy_deg(data["xyz_mm"], data["rpy_deg"])
        except ValueError as exc:
            raise UsageError(f"{what}: {exc}") from None
    elif isinstance(data, list):
        matrix = data
    else:
        raise UsageError(
            f'{what}: expected {{"{key}": 4x4}} or {{"xyz_mm": [..], "rpy_deg": [..]}}'
        )
    try:
        return se3.orthonormalise_T(se3.as_array(key, matrix, (4, 4)))
    except ValueError as exc:
        raise UsageError(f"{what}: {key}: {exc}") from None


# -- output -----------------------------------------------------------------------------


def _dumps(obj: Any) -> str:
    """JSON with number lists on one line each (4x4 matrices read as rows)."""
    text = json.dumps(json_safe(obj), indent=2)
    return re.sub(
        r"\[\s+([-0-9.eE,\s]+?)\s+\]", lambda m: "[" + re.sub(r"\s+", " ", m[1]) + "]", text
    )


def _pose_json(T: np.ndarray) -> dict:
    xyz, rpy = se3.xyz_rpy_deg_from_T(T)
    return {"xyz_mm": xyz, "rpy_deg": rpy}


# -- commands ---------------------------------------------------------------------------


def cmd_robot_fk(args: argparse.Namespace, cell: Cell) -> dict:
    q = np.radians(_floats(args.joints_deg, 6, "--joints-deg"))
    T = cell.robot.fk(q)
    return {"T_base_robot": T, **_pose_json(T), "within_limits": cell.robot.within_limits(q)}


def cmd_robot_ik(args: argparse.Namespace, cell: Cell) -> dict:
    T = _pose_from_json(_read_json(args.pose_json, "--pose-json"), "T_base_robot", "--pose-json")
    seed = None if args.seed_deg is None else np.radians(_floats(args.seed_deg, 6, "--seed-deg"))
    result = cell.robot.ik(T, seed)
    out: dict[str, Any] = {
        "joints_deg": None if result.joints_rad is None else np.degrees(result.joints_rad),
        "reachable": result.reachable,
    }
    if not result.reachable:
        out["reason"] = result.reason
    return out


def cmd_identify(args: argparse.Namespace, cell: Cell, catalogue: Catalogue) -> dict:
    w, h = _floats(args.light_screen, 2, "--light-screen")
    m = identify(catalogue, w, h, cell.light_screen_tolerance_mm)
    return {
        "product": m.product.name,
        "measured_mm": [w, h],
        "nominal_mm": [m.product.width_mm, m.product.height_mm],
        "distance_mm": m.distance_mm,
        "tolerance_mm": cell.light_screen_tolerance_mm,
    }


def cmd_targets(args: argparse.Namespace, cell: Cell, catalogue: Catalogue) -> dict:
    product = _product(catalogue, args.product)
    data = _read_json(args.object_pose_json, "--object-pose-json")
    T_eth_object = _pose_from_json(data, "T_eth_object", "--object-pose-json")
    sols = product_targets(cell, product, T_eth_object)
    return {"product": product.name, "targets": [s.to_json() for s in sols]}


def cmd_cycle(args: argparse.Namespace, cell: Cell, catalogue: Catalogue) -> dict:
    """One cell cycle on the bundled defaults. For now the unit's pose is given (placed
    on the belt), not yet measured: the guidance image and the corner network come later."""
    product = _product(catalogue, args.product)
    T_belt_object = T_belt_object_on_belt(product, [args.x_mm, args.y_mm], np.radians(args.yaw_deg))
    T_eth_object = se3.compose(cell.T_eth_belt, T_belt_object)
    uv = cell.guidance.project(se3.transform_points(T_eth_object, product.top_plate_corners_mm))
    sols = product_targets(cell, product, T_eth_object)
    return {
        "product": product.name,
        "placement": {"belt_xy_mm": [args.x_mm, args.y_mm], "yaw_deg": args.yaw_deg},
        "T_eth_object": T_eth_object,
        "corners_uv_px": uv,
        "corners_in_image": bool(np.all(cell.guidance.in_image(uv))),
        "targets": [s.to_json() for s in sols],
    }


def cmd_reach(args: argparse.Namespace, cell: Cell, catalogue: Catalogue) -> dict:
    """The reach map (mixline.cell.reach_map) of one type or every type: per yaw, the
    placements in the usable area and the share of them where each target is reached."""
    from mixline.cell import reach_map

    if args.grid < 1:
        raise UsageError(f"--grid must be at least 1, got {args.grid}")
    products = [_product(catalogue, args.product)] if args.product else catalogue.products
    yaws_deg = np.arange(0.0, 360.0, args.yaw_step_deg)
    out = {"yaw_deg": yaws_deg.tolist(), "grid": args.grid, "products": []}
    for p in products:
        placements, reached = reach_map(cell, p, np.radians(yaws_deg), args.grid)
        share = reached / np.maximum(placements, 1)[:, None]
        out["products"].append(
            {
                "product": p.name,
                "placements": placements.tolist(),
                "targets": {
                    t.name: {
                        "reached_share": share[:, k].tolist(),
                        "overall": float(reached[:, k].sum() / max(placements.sum(), 1)),
                    }
                    for k, t in enumerate(p.targets)
                },
            }
        )
    return out


def _reach_text(out: dict) -> str:
    """The reach map as a table: % of placements reached, a column per yaw."""
    yaws = out["yaw_deg"]
    lines = [
        f"share of placements (% of up to {out['grid']}x{out['grid']} in the usable area) "
        "where the arm reaches each target, by the unit's yaw on the belt",
        f"  {'yaw deg':<22}" + "".join(f"{y:>4.0f}" for y in yaws) + "   all",
    ]
    for p in out["products"]:
        lines.append(f"{p['product']}")
        for name, t in p["targets"].items():
            row = "".join(f"{100 * v:>4.0f}" for v in t["reached_share"])
            lines.append(f"  {name:<22}{row}  {100 * t['overall']:>3.0f} %")
    return "\n".join(lines)


def _product(catalogue: Catalogue, name: str):
    try:
        return catalogue.get(name)
    except KeyError as exc:
        raise UsageError(exc.args[0]) from None


def _print_cycle(out: dict, catalogue: Catalogue) -> None:
    p = catalogue.get(out["product"])
    x, y = out["placement"]["belt_xy_mm"]
    print(
        f"{p.name}: {p.description}\n"
        f"  {p.width_mm:g} x {p.depth_mm:g} x {p.height_mm:g} mm (W x D x H), on the belt at "
        f"({x:g}, {y:g}) mm, yaw {out['placement']['yaw_deg']:g} deg"
    )
    xyz, rpy = se3.xyz_rpy_deg_from_T(out["T_eth_object"])
    print(f"  in the guidance camera: xyz {_fmt(xyz)} mm, rpy {_fmt(rpy)} deg")
    corners = ", ".join(
        f"{n} ({u:.0f}, {v:.0f})"
        for n, (u, v) in zip(("TL", "TR", "BR", "BL"), out["corners_uv_px"], strict=True)
    )
    seen = "all in the image" if out["corners_in_image"] else "NOT all in the image"
    print(f"  top-plate corners, px: {corners}: {seen}\n")
    print(f"  {'target':<14}{'gripper xyz mm':<28}{'rpy (Rz, Ry, Rx) deg':<26}joints deg")
    for t in out["targets"]:
        joints = _fmt(t["joints_deg"], 1) if t["reachable"] else f"out of reach: {t['reason']}"
        print(f"  {t['name']:<14}{_fmt(t['xyz_mm']):<28}{_fmt(t['rpy_deg']):<26}{joints}")


def _fmt(values, decimals: int = 1) -> str:
    return "(" + ", ".join(f"{v:.{decimals}f}" for v in values) + ")"


# -- entry point ------------------------------------------------------------------------


class _Parser(argparse.ArgumentParser):
    """argparse with its usage errors on one line, like every other error here."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_BAD_INPUT, f"mixline: error: {message} (see: {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="mixline", description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--cell", type=Path, default=CONFIG_DIR / "cell.yaml", help="cell config (YAML)"
    )
    parser.add_argument(
        "--products",
        type=Path,
        default=CONFIG_DIR / "products.yaml",
        help="product catalogue (YAML)",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    cycle = sub.add_parser("cycle", help="one cell cycle: a unit on the belt -> gripper targets")
    cycle.add_argument(
        "--product", default="compact-700", help="product type (default: the paper's unit)"
    )
    cycle.add_argument("--x-mm", type=_finite, default=0.0, help="top-plate centre along the belt")
    cycle.add_argument("--y-mm", type=_finite, default=0.0, help="top-plate centre across the belt")
    cycle.add_argument("--yaw-deg", type=_finite, default=0.0, help="unit's x axis from the belt's")
    cycle.add_argument("--json", action="store_true", help="print JSON instead of a table")

    reach = sub.add_parser(
        "reach", help="where on the belt, at which yaw, the arm reaches each type's targets"
    )
    reach.add_argument("--product", help="one type (default: every type)")
    reach.add_argument(
        "--yaw-step-deg", type=_positive, default=15.0, help="yaws from 0 to 360 in these steps"
    )
    reach.add_argument("--grid", type=int, default=7, help="unit centres per side of the area")
    reach.add_argument("--json", action="store_true", help="print JSON instead of a table")

    robot = sub.add_parser("robot", help="robot kinematics").add_subparsers(
        dest="robot_command", required=True, metavar="COMMAND"
    )
    fk = robot.add_parser("fk", help="joints -> flange pose")
    fk.add_argument("--joints-deg", required=True, metavar="Q1,...,Q6")
    ik = robot.add_parser("ik", help="flange pose -> joints")
    ik.add_argument(
        "--pose-json",
        required=True,
        metavar="FILE",
        help='{"T_base_robot": 4x4} or {"xyz_mm", "rpy_deg"} (mm, deg); - reads stdin',
    )
    ik.add_argument(
        "--seed-deg", metavar="Q1,...,Q6", help="pick the solution nearest these joints"
    )

    ident = sub.add_parser("identify", help="light-screen width, height -> product type")
    ident.add_argument("--light-screen", required=True, metavar="W,H", help="measured size, mm")

    targets = sub.add_parser(
        "targets", help="product pose in the guidance camera -> gripper targets"
    )
    targets.add_argument("--product", required=True)
    targets.add_argument(
        "--object-pose-json",
        required=True,
        metavar="FILE",
        help='{"T_eth_object": 4x4} in mm; - reads stdin',
    )
    synth = sub.add_parser(
        "synth", help="render a labelled synthetic dataset of guidance-camera images"
    )
    synth.add_argument(
        "--config", type=Path, default=CONFIG_DIR / "synth.yaml", help="synth config (YAML)"
    )
    synth.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    synth.add_argument("--n", type=int, required=True, help="number of images")
    synth.add_argument("--seed", type=int, required=True, help="same seed, same images")
    synth.add_argument(
        "--workers", type=int, default=os.cpu_count() or 1, help="rendering processes (all CPUs)"
    )
    synth.add_argument(
        "--preview", action="store_true", help="also write DIR/preview.png, labels drawn"
    )
    synth.add_argument(
        "overrides",
        nargs="*",
        metavar="KEY=VALUE",
        help="config changes, e.g. camera.scale=1.0 (the full sensor)",
    )
    ev = sub.add_parser("eval", help="accuracy and speed of a corner network on a dataset")
    ev.add_argument(
        "--model", type=Path, default=REFERENCE_MODEL, help="checkpoint (.pt) or ONNX (.onnx)"
    )
    ev.add_argument(
        "--data",
        type=Path,
        nargs="+",
        required=True,
        metavar="DIR",
        help="COCO keypoints; several: each set and all of them pooled",
    )
    ev.add_argument("--json", type=Path, metavar="OUT", help="also write the results here")
    ev.add_argument("--gallery", type=Path, metavar="PNG", help="the worst images, drawn")
    ev.add_argument("--limit", type=int, help="only the first N images")
    ev.add_argument(
        "--views",
        type=int,
        choices=[1, 2, 4],
        default=1,
        help="run the network on the image turned by quarter turns and merge (4: 0, 90, 180 "
        "and 270 degrees; 2: 0 and 180; inference.rotations); default 1",
    )
    ev.add_argument(
        "--threads",
        type=int,
        default=min(4, os.cpu_count() or 1),
        help="CPU threads (default: 4 as the paper's timing, or all if fewer)",
    )
    ev.add_argument(
        "--complete",
        action="store_true",
        help="complete a corner off the plate's parallelogram from the other three, as the "
        "locate pipeline's complete_parallelogram (inference.parallelogram; --cell's "
        "guidance camera and belt); default: the corners as decoded",
    )
    lo = sub.add_parser("locate", help="guidance image(s) -> the unit's pose and gripper targets")
    lo.add_argument(
        "--image",
        type=Path,
        nargs="+",
        required=True,
        metavar="IMG",
        help="files or a folder; or one unit under several guidance cameras, CAMERA=IMG each",
    )
    lo.add_argument("--model", type=Path, help="ONNX or checkpoint (default: locate.yaml's)")
    lo.add_argument(
        "--config", type=Path, default=CONFIG_DIR / "locate.yaml", help="locate config (YAML)"
    )
    which = lo.add_mutually_exclusive_group()
    which.add_argument("--product", help="the unit's type (default: told by its top plate)")
    which.add_argument("--light-screen", metavar="W,H", help="the light screen's width, height, mm")
    lo.add_argument("--json", type=Path, metavar="OUT", help="also write the results here")
    lo.add_argument(
        "--overlay",
        type=Path,
        metavar="OUT.png",
        help="draw the result (a folder for several images; with CAMERA=IMG, the belt from above)",
    )
    le = sub.add_parser(
        "locate-eval", help="the locate pipeline's poses on a labelled synthetic set vs the truth"
    )
    source = le.add_mutually_exclusive_group(required=True)
    source.add_argument(
        "--data",
        type=Path,
        nargs="+",
        metavar="DIR",
        help="mixline synth's output; several: each set and all of them pooled",
    )
    source.add_argument(
        "--pool",
        type=Path,
        nargs="+",
        metavar="REPORT",
        help="earlier reports (--rows --json), of one network and config: pooled as one run",
    )
    le.add_argument("--model", type=Path, help="ONNX or checkpoint (default: locate.yaml's)")
    le.add_argument(
        "--config", type=Path, default=CONFIG_DIR / "locate.yaml", help="locate config (YAML)"
    )
    le.add_argument("--json", type=Path, metavar="OUT", help="also write the results here")
    le.add_argument("--limit", type=int, help="only the first N images (of each folder)")
    le.add_argument(
        "--rows",
        action="store_true",
        help="keep each unit's row in the --json file, so that --pool can pool it later",
    )
    le.add_argument(
        "--views",
        type=int,
        choices=[1, 2, 4],
        help="quarter-turned views of each image the network runs on (default: locate.yaml's)",
    )
    se = sub.add_parser(
        "seam-eval",
        help="units rendered under every guidance camera, located by the joint fit vs the truth",
    )
    se.add_argument("--units", type=int, default=100, help="units to render (default 100)")
    se.add_argument("--seed", type=int, default=0, help="draws the units")
    se.add_argument("--model", type=Path, help="ONNX or checkpoint (default: locate.yaml's)")
    se.add_argument(
        "--config", type=Path, default=CONFIG_DIR / "locate.yaml", help="locate config (YAML)"
    )
    se.add_argument("--json", type=Path, metavar="OUT", help="also write the results here")
    tv = sub.add_parser(
        "topview",
        help="the guidance images warped onto the belt (or a top plate) and merged, in mm",
    )
    tv.add_argument(
        "--image",
        action="append",
        required=True,
        metavar="[CAMERA=]IMG",
        help="a guidance camera's image (CAMERA: its name, default guidance); once per camera",
    )
    tv.add_argument("--out", type=Path, required=True, metavar="PNG", help="the merged top view")
    tv.add_argument("--height-mm", type=float, help="the plane above the belt (default 0)")
    tv.add_argument("--product", help="the plane of this type's top plate instead")
    tv.add_argument("--mm-per-px", type=float, default=2.0, help="the top view's pixel (2 mm)")
    _add_calib(sub)
    ex = sub.add_parser("export", help="a checkpoint as an ONNX file, checked in onnxruntime")
    ex.add_argument("--checkpoint", type=Path, default=REFERENCE_MODEL, help="checkpoint (.pt)")
    ex.add_argument("--out", type=Path, required=True, metavar="MODEL.onnx", help="ONNX file")
    ex.add_argument(
        "--int8", type=Path, metavar="OUT.onnx", help="also an INT8 model (static quantization)"
    )
    ex.add_argument(
        "--calibration",
        type=Path,
        metavar="DIR",
        help="COCO folder of (synthetic) images to calibrate the INT8 model on",
    )
    ex.add_argument(
        "--calibration-images", type=int, default=64, help="how many of them (default 64)"
    )
    sv = sub.add_parser("serve", help="the locate service over HTTP (FastAPI on uvicorn)")
    sv.add_argument("--host", default="127.0.0.1", help="address to listen on (127.0.0.1)")
    sv.add_argument("--port", type=int, default=8000, help="port (8000)")
    sv.add_argument("--workers", type=int, default=1, help="processes, each with the model")
    sv.add_argument("--model", type=Path, help="network (.onnx or .pt; configs/locate.yaml's)")
    sv.add_argument(
        "--queue", type=int, default=4, help="requests that may wait per worker (4); more get 503"
    )
    rl = sub.add_parser(
        "run-line", help="demo: guidance images -> locate -> exchange area -> simulated robot"
    )
    src = rl.add_mutually_exclusive_group(required=True)
    src.add_argument("--images", type=Path, metavar="DIR", help="a folder of guidance images")
    src.add_argument("--render", type=int, metavar="N", help="N units rendered on the fly")
    rl.add_argument("--seed", type=int, default=0, help="the rendered units' seed")
    rl.add_argument("--product", help="the type of every image (default: told by the plate)")
    rl.add_argument("--model", type=Path, help="network (default: configs/locate.yaml's)")
    rl.add_argument(
        "--config", type=Path, default=CONFIG_DIR / "locate.yaml", help="locate config (YAML)"
    )
    rl.add_argument("--link", default=LINK_NAME, help=f"exchange area's name ({LINK_NAME})")
    rl.add_argument("--cycle-ms", type=_positive, default=4.0, help="the controller's cycle")
    rl.add_argument("--timeout-s", type=_positive, default=10.0, help="wait per unit, at most")
    ce = sub.add_parser(
        "cell", help="the closed loop in simulation: random units, located, reached, measured"
    )
    ce.add_argument("--trials", type=int, default=20, help="units (default 20)")
    ce.add_argument("--seed", type=int, default=0, help="draws units, calibration and noise")
    ce.add_argument("--product", default="mixed", help="one type, or mixed (the line's)")
    ce.add_argument("--out", type=Path, help="folder for the contact sheet and summary")
    ce.add_argument("--json", type=Path, help="write the trials and summary here")
    ce.add_argument("--model", type=Path, help="network (default: configs/locate.yaml's)")
    ce.add_argument(
        "--config", type=Path, default=CONFIG_DIR / "locate.yaml", help="locate config (YAML)"
    )
    ce.add_argument(
        "--budget", action="store_true", help="also each error source alone (the error budget)"
    )
    ce.add_argument(
        "--no-inspect", action="store_true", help="no inspection images (true errors only)"
    )
    ce.add_argument(
        "--label-missing", type=float, default=0.1, help="share of units without a label"
    )
    ce.add_argument(
        "--label-wrong", type=float, default=0.1, help="share of units with another type's"
    )
    ce.add_argument(
        "--belt-speed",
        type=float,
        metavar="MM_S",
        help="the belt runs at this speed, the arm follows it (default: the cell's, 0: stopped)",
    )
    ce.add_argument(
        "--no-second-look",
        action="store_true",
        help="no correction from the inspection camera's reading",
    )
    rs = sub.add_parser(
        "robot-sim", help="a simulated controller reading the exchange area every cycle"
    )
    rs.add_argument("--cycle-ms", type=_positive, default=4.0, help="its cycle (default 4 ms)")
    rs.add_argument("--link", default=LINK_NAME, help=f"exchange area's name ({LINK_NAME})")
    rs.add_argument("--duration-s", type=_positive, help="stop after this long (default: Ctrl-C)")
    rs.add_argument(
        "--joint-speed-deg-s", type=_positive, default=JOINT_SPEED_DEG_S, help="each joint's"
    )
    rs.add_argument(
        "--stale-ms", type=_positive, default=1000.0, help="heartbeat age that means stale"
    )
    return parser


BOARD_HELP = (
    "board SPEC: chessboard:9x6:23.6mm, charuco:7x5:30mm:22mm:DICT_5X5_100, "
    "circles:4x11:20mm:asymmetric"
)


def _add_calib(sub) -> None:
    calib = sub.add_parser(
        "calib", help="camera intrinsics and hand-eye calibration"
    ).add_subparsers(dest="calib_command", required=True, metavar="COMMAND")

    def common(p, images: str | None, poses: bool = True, intrinsics: bool = True) -> None:
        """The arguments the calib commands share; images: --images' help, if it has it."""
        if images:
            p.add_argument("--images", required=True, metavar="GLOB", help=images)
        p.add_argument("--board", required=True, metavar="SPEC", help=BOARD_HELP)
        if poses:
            p.add_argument(
                "--poses",
                required=True,
                metavar="FILE|GLOB",
                help="robot poses (YAML/JSON, or one file per station)",
            )
        if intrinsics:
            p.add_argument(
                "--intrinsics",
                required=True,
                metavar="FILE",
                help="camera intrinsics (mixline's or ViSP's XML)",
            )
        p.add_argument("--out", type=Path, required=True, metavar="FILE", help="result (YAML)")
        p.add_argument(
            "--update-cell",
            type=Path,
            metavar="CELL.yaml",
            help="also write it into this cell config (a backup kept)",
        )

    intr = calib.add_parser("intrinsics", help="board images -> K, distortion, per-view errors")
    common(intr, "board images", poses=False, intrinsics=False)
    intr.add_argument(
        "--coverage", type=Path, metavar="PNG", help="a picture of the corners' coverage"
    )
    intr.add_argument(
        "--camera",
        default="guidance",
        help="which camera --update-cell updates: guidance, inspection, or a further "
        "guidance camera's name (extra_guidance)",
    )
    eih = calib.add_parser(
        "eye-in-hand", help="the gripper camera's pose on the flange, T_robot_eih"
    )
    common(eih, "the gripper camera's board images")
    eih.add_argument(
        "--method",
        choices=[*METHOD_NAMES, "all"],
        default="park",
        help="calibrateHandEye's method (all: side by side; Park's kept)",
    )
    eth = calib.add_parser(
        "eye-to-hand", help="the fixed camera, classic: the board on the flange, T_base_eth"
    )
    common(eth, "the fixed camera's board images")
    eth.add_argument(
        "--method", choices=METHOD_NAMES, default="park", help="calibrateHandEye's method"
    )
    eth.add_argument(
        "--camera",
        default="guidance",
        help="which guidance camera --update-cell updates (a further one by its name)",
    )
    short = calib.add_parser(
        "eye-to-hand-from-eih",
        help="the fixed camera from views both cameras share (the paper's eq. 5)",
    )
    short.add_argument(
        "--eih-images", required=True, metavar="GLOB", help="the gripper camera's images"
    )
    short.add_argument(
        "--eth-images", required=True, metavar="GLOB", help="the fixed camera's images, same order"
    )
    short.add_argument("--eih-intrinsics", required=True, metavar="FILE")
    short.add_argument("--eth-intrinsics", required=True, metavar="FILE")
    short.add_argument(
        "--eih",
        type=Path,
        metavar="FILE",
        help="T_robot_eih (eye-in-hand's output; default: the cell's)",
    )
    common(short, None, intrinsics=False)
    short.add_argument(
        "--camera",
        default="guidance",
        help="which guidance camera --update-cell updates (a further one by its name)",
    )


METHOD_NAMES = ["tsai", "park", "horaud", "andreff", "daniilidis"]


def cmd_calib(args: argparse.Namespace) -> dict:
    from calib import cli as calib_cli

    try:
        if args.calib_command == "intrinsics":
            return calib_cli.cmd_intrinsics(args)
        if args.calib_command == "eye-in-hand":
            return calib_cli.cmd_eye_in_hand(args)
        if args.calib_command == "eye-to-hand":
            return calib_cli.cmd_eye_to_hand(args)
        if args.eih:
            data = (
                _read_json(str(args.eih), "--eih")
                if args.eih.suffix == ".json"
                else _read_yaml(args.eih)
            )
            T_robot_eih = _pose_from_json(data, "T_robot_eih", "--eih")
        else:
            T_robot_eih = Cell.load(args.cell).T_robot_eih
        return calib_cli.cmd_eye_to_hand_from_eih(args, T_robot_eih)
    except calib_cli.CalibError as exc:
        raise UsageError(str(exc)) from None


def _read_yaml(path: Path) -> Any:
    from mixline.yamlio import read_yaml

    return read_yaml(path)


def cmd_export(args: argparse.Namespace) -> dict:
    from inference.network import export_checked, quantize_int8

    if args.int8 and not args.calibration:
        raise UsageError("--int8 needs --calibration DIR (images to calibrate on)")
    out = export_checked(args.checkpoint, args.out)
    if args.int8:
        from models.corner_net import pad_to
        from train.data import CocoCorners, DataError

        try:
            data = CocoCorners(args.calibration)
            n = min(args.calibration_images, len(data))
            if n < 1:
                raise UsageError(f"--calibration: no images in {args.calibration}")
            images = [pad_to(data[i][0][None]).numpy() for i in range(n)]
        except DataError as exc:
            raise UsageError(str(exc)) from None
        quantize_int8(args.out, args.int8, images)
        out["int8"] = {"onnx": str(args.int8), "calibration_images": n}
    print(
        f"export: {out['onnx']}, largest difference from PyTorch {out['max_abs_difference']:.1e}",
        file=sys.stderr,
    )
    return out


def cmd_eval(args: argparse.Namespace) -> dict:
    import torch

    from inference.parallelogram import TAU
    from inference.rotations import RotationEnsemble
    from mixline.fileio import atomic_write_text
    from train.data import CocoCorners, DataError
    from train.evaluate import draw_gallery, evaluate, load_runner, pooled

    if args.threads < 1:
        raise UsageError(f"--threads must be at least 1, got {args.threads}")
    torch.set_num_threads(args.threads)
    if args.gallery and len(args.data) > 1:
        raise UsageError("--gallery draws one set: give one --data")
    cell = Cell.load(args.cell) if args.complete else None
    try:
        runner = load_runner(args.model, threads=args.threads)
        if args.views > 1:
            runner = RotationEnsemble(runner, args.views)
        datasets = [CocoCorners(d) for d in args.data]  # all read before any is run
        steps = [None if cell is None else _set_completion(cell, d) for d in datasets]
        results = [
            evaluate(runner, d, limit=args.limit, timed_images=EVAL_TIMED_IMAGES, complete=c)
            for d, c in zip(datasets, steps, strict=True)
        ]
    except DataError as exc:
        raise UsageError(str(exc)) from None
    if args.gallery:
        draw_gallery(datasets[0], results[0], args.gallery)
    keys = [
        "n_images",
        "n_scored_images",
        "n_scored_corners",
        "pckm",
        "ap",
        "per_corner_pck",
        "mean_error_px",
        "median_error_px",
        "miss_rate",
        "false_corner_rate",
        "false_positive_rate",
        "ms_per_image",
        "top_peak",
        "visibility",
        "images_completed",
    ]

    def figures(result: dict) -> dict:
        return {k: result[k] for k in keys}

    one = len(results) == 1
    out = {
        "model": str(args.model),
        "data": str(args.data[0]) if one else [str(d) for d in args.data],
        "views": args.views,
        # The plate's parallelogram (inference.parallelogram, --complete); null: not used.
        "complete_tau": TAU if args.complete else None,
    }
    if one:
        out.update(figures(results[0]))
    else:
        out["sets"] = [
            {"data": str(d), **figures(r)} for d, r in zip(args.data, results, strict=True)
        ]
        out["pooled"] = figures(pooled(results))
    out["timing"] = {"batch": 1, "threads": args.threads, "images": EVAL_TIMED_IMAGES}
    if args.json:
        atomic_write_text(args.json, _dumps(out) + "\n")
    return out


def _set_completion(cell: Cell, data):
    """The plate's parallelogram (train.evaluate.Completion) for a set's images
    (train.data.CocoCorners, all of one size): the cell's guidance camera at their size,
    and the belt's axes in its frame; None for a set without images (evaluate() says
    so); UsageError for images that are not the camera's field."""
    from functools import partial

    from inference.locator import image_camera
    from inference.parallelogram import complete_corners

    if data.image_size is None:
        return None
    try:
        camera = image_camera(cell.guidance, *data.image_size)
    except ValueError as exc:
        raise UsageError(f"{data.root}: {exc} (--complete needs it)") from None
    return partial(complete_corners, camera=camera, R_eth_belt=cell.T_eth_belt[:3, :3])


IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}


def _image_paths(paths: list[Path], option: str = "--image") -> list[Path]:
    """Files as given; a folder gives its images (by suffix), sorted. UsageError names
    ``option`` for a path that is neither."""
    out = []
    for p in paths:
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES)
            if not found:
                raise UsageError(
                    f"{option}: no images ({', '.join(sorted(IMAGE_SUFFIXES))}) in {p}"
                )
            out.extend(found)
        elif p.is_file():
            out.append(p)
        else:
            raise UsageError(f"{option}: no file or folder {p}")
    return out


def cmd_locate(args: argparse.Namespace, cell: Cell, catalogue: Catalogue) -> list[dict]:
    from inference.locator import LocateInputError, Locator, load_locate_config
    from inference.overlay import draw_location
    from mixline.fileio import atomic_write_bytes, atomic_write_text

    config, model = load_locate_config(args.config)
    model = args.model or model
    if args.product:
        products = [_product(catalogue, args.product)]
    elif args.light_screen:
        w, h = _floats(args.light_screen, 2, "--light-screen")
        products = [identify(catalogue, w, h, cell.light_screen_tolerance_mm).product]
    else:
        products = list(catalogue.products)
    named = [str(p) for p in args.image if "=" in str(p) and not Path(p).exists()]
    if named:
        return [_locate_views(args, cell, config, model, products, named)]
    paths = _image_paths(args.image)
    overlay_dir = args.overlay if args.overlay and len(paths) > 1 else None
    if overlay_dir:
        overlay_dir.mkdir(parents=True, exist_ok=True)
    from train.evaluate import load_runner

    locator = Locator(cell, load_runner(model, threads=config.threads), config)
    results = []
    for path in paths:
        image = read_image(path)
        try:
            loc = (
                locator.locate(image, products[0])
                if len(products) == 1
                else locator.locate_any(image, products)
            )
        except LocateInputError as exc:
            raise UsageError(f"{path}: {exc}") from None
        results.append({"image": str(path), **loc.to_json()})
        if args.overlay:
            import cv2

            target = overlay_dir / f"{path.stem}.png" if overlay_dir else args.overlay
            drawn = draw_location(image, loc, cell.guidance, catalogue.get(loc.product))
            ok, buf = cv2.imencode(".png", drawn)
            if not ok:
                raise UsageError(f"cannot encode the overlay of {path}")
            atomic_write_bytes(target, buf.tobytes())
    if args.json:
        text = _locate_text(results)
        atomic_write_text(args.json, text + "\n")
    return results


def _camera_paths(items: list[str], cell: Cell, default: str | None = None) -> dict[str, Path]:
    """--image's CAMERA=IMG items by guidance camera name (IMG alone: camera ``default``);
    UsageError for a camera the cell has not, one given twice, or a file not there."""
    names = [v.name for v in cell.views]
    paths: dict[str, Path] = {}
    for item in items:
        name, sep, path = item.partition("=")
        if not sep and default:
            name, path = default, item
        if name not in names:
            raise UsageError(f"--image {item}: no guidance camera {name!r}; the cell has {names}")
        if name in paths:
            raise UsageError(f"--image: camera {name!r} given twice")
        paths[name] = Path(path)
    for name, path in paths.items():
        if not path.is_file():
            raise UsageError(f"--image {name}={path}: no file {path}")
    return paths


def _locate_views(args, cell: Cell, config, model, products, named: list[str]) -> dict:
    """One unit from several guidance cameras' images, --image CAMERA=IMG each
    (inference.multiview): the joint fit's result."""
    from inference.multiview import MultiLocator
    from mixline.fileio import atomic_write_text
    from train.evaluate import load_runner

    if len(named) != len(args.image):
        raise UsageError("--image: give every image as CAMERA=IMG when one is")
    if len(products) != 1:
        raise UsageError(
            "one unit under several cameras needs its type: --product or --light-screen"
        )
    if args.overlay and args.overlay.suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise UsageError(f"--overlay {args.overlay}: the belt from above is a .png or .jpg")
    paths = _camera_paths(named, cell)
    images = {name: read_image(path) for name, path in paths.items()}
    multi = MultiLocator(cell, load_runner(model, threads=config.threads), config)
    try:
        loc = multi.locate(images, products[0])
    except ValueError as exc:  # LocateInputError: an image the pipeline cannot take
        raise UsageError(str(exc)) from None
    out = {"images": {name: str(path) for name, path in paths.items()}}
    out |= loc.to_json()
    if args.overlay:  # the belt from above, the plate drawn where it was placed
        import cv2

        from inference.topview import located_top_view
        from mixline.fileio import atomic_write_bytes

        grey = {name: read_image(path, grey=True) for name, path in paths.items()}
        top = located_top_view(cell, grey, products[0], loc.T_base_object)
        ok, buf = cv2.imencode(args.overlay.suffix.lower(), top.picture)
        if not ok:
            raise UsageError(f"--overlay {args.overlay}: could not encode the picture")
        atomic_write_bytes(args.overlay, buf.tobytes())
        out["overlay"] = str(args.overlay)
        out["topview_offsets"] = top.offsets
    if args.json:
        atomic_write_text(args.json, _dumps(out) + "\n")
    return out


def cmd_locate_eval(args: argparse.Namespace, cell: Cell, catalogue: Catalogue) -> dict:
    import hashlib

    from inference.accuracy import AccuracyError, locate_accuracy, pooled_accuracy
    from inference.locator import LocateInputError, Locator, load_locate_config
    from mixline.fileio import atomic_write_text
    from train.evaluate import load_runner

    if args.pool:
        return _pool_locate_reports(args)
    if args.rows and not args.json:
        raise UsageError("--rows keeps each unit's row in the --json file: give --json")
    if args.limit is not None and args.limit < 1:
        raise UsageError(f"--limit must be at least 1, got {args.limit}")
    config, model = load_locate_config(args.config)
    if args.views is not None:
        config = config.model_copy(update={"views": args.views})
    model = args.model or model
    locator = Locator(cell, load_runner(model, threads=config.threads), config)
    settings = config.model_dump_json(exclude={"model"}).encode()
    out = {
        "model": str(model),
        "views": config.views,
        # What --pool checks: the same weights and settings, wherever the files were.
        "model_sha256": _file_digest(model),
        "config_sha256": hashlib.sha256(settings).hexdigest()[:16],
    }
    try:
        if len(args.data) == 1:
            result = locate_accuracy(
                locator, args.data[0], catalogue, limit=args.limit, rows=args.rows
            )
        else:
            result = pooled_accuracy(
                locator, args.data, catalogue, limit=args.limit, rows=args.rows
            )
        out.update(result)
    except (AccuracyError, LocateInputError) as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        atomic_write_text(args.json, _dumps(out) + "\n")
    return _without_rows(out)


def _without_rows(report: dict) -> dict:
    """A locate-eval report as printed: its sets' rows are in the --json file only."""
    out = {k: v for k, v in report.items() if k != "rows"}
    if "sets" in out:
        out["sets"] = [{k: v for k, v in s.items() if k != "rows"} for s in out["sets"]]
    return out


def _pool_locate_reports(args: argparse.Namespace) -> dict:
    """locate-eval --pool: earlier reports with their rows, pooled (accuracy.pool_reports)."""
    from inference.accuracy import AccuracyError, pool_reports
    from mixline.fileio import atomic_write_text

    given = [k for k in ("model", "views", "limit") if getattr(args, k) is not None]
    if given:
        raise UsageError(
            f"--pool takes the reports' own network and settings; --{given[0]} does not apply"
        )
    reports = [(str(path), _read_json(str(path), "--pool")) for path in args.pool]
    try:
        out = pool_reports(reports)
    except AccuracyError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        atomic_write_text(args.json, _dumps(out) + "\n")
    return _without_rows(out)


def cmd_seam_eval(args: argparse.Namespace, cell: Cell, catalogue: Catalogue) -> dict:
    """The joint fit over the cell's guidance cameras on rendered units
    (inference.multiview.seam_accuracy): units straddling two fields of view against
    units seen whole by one camera."""
    from inference.locator import load_locate_config
    from inference.multiview import seam_accuracy
    from mixline.fileio import atomic_write_text
    from train.evaluate import load_runner

    if args.units < 1:
        raise UsageError(f"--units must be at least 1, got {args.units}")
    if len(cell.views) < 2:
        raise UsageError(
            f"{args.cell} has one guidance camera; the seam needs two (extra_guidance: "
            "configs/cell_wide.yaml)"
        )
    config, model = load_locate_config(args.config)
    network = load_runner(args.model or model, threads=config.threads)
    overrides = (f"cell={Path(args.cell).resolve()}", f"products={Path(args.products).resolve()}")
    out = {
        "model": str(args.model or model),
        "cell": str(args.cell),
        **seam_accuracy(cell, network, config, args.units, args.seed, overrides),
    }
    if args.json:
        atomic_write_text(args.json, _dumps(out) + "\n")
    return out


def cmd_topview(args: argparse.Namespace, cell: Cell, catalogue: Catalogue) -> dict:
    """Each guidance image rectified onto a plane of the belt frame (inference.topview),
    merged into --out with a 100 mm grid; where two cameras overlap, by how much their
    views disagree (their mutual calibration at that plane)."""
    import cv2

    from inference.topview import belt_top_view
    from mixline.fileio import atomic_write_bytes

    if args.product and args.height_mm is not None:
        raise UsageError("give --height-mm or --product, not both")
    height = _product(catalogue, args.product).height_mm if args.product else args.height_mm or 0.0
    if not (np.isfinite(args.mm_per_px) and args.mm_per_px > 0):
        raise UsageError(f"--mm-per-px must be > 0, got {args.mm_per_px}")
    paths = _camera_paths(args.image, cell, default="guidance")
    images = {name: read_image(path, grey=True) for name, path in paths.items()}
    try:
        top = belt_top_view(cell, images, height, args.mm_per_px)
    except ValueError as exc:
        raise UsageError(f"--image {exc}") from None
    _, buf = cv2.imencode(".png", top.picture)
    atomic_write_bytes(args.out, buf.tobytes())
    return {
        "out": str(args.out),
        "cameras": list(images),
        "height_mm": height,
        "mm_per_px": args.mm_per_px,
        "area_mm": top.grid.area_mm.tolist(),
        "offsets": top.offsets,
    }


def _locate_text(results: list[dict]) -> str:
    """One image: indented JSON; several: one compact JSON object per line."""
    if len(results) == 1:
        return _dumps(results[0])
    return "\n".join(json.dumps(json_safe(r), separators=(",", ":")) for r in results)


def _interrupt(signum, frame) -> NoReturn:
    raise KeyboardInterrupt


def cmd_synth(args: argparse.Namespace) -> dict:
    from data_synth.dataset import generate  # rendering needs the [render] extra

    # SIGTERM (a scheduler's or `kill`'s stop) ends the run as Ctrl-C does: the finished
    # images are kept, the workers stop with it and the folder's lock is released.
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, _interrupt) if main_thread else None
    try:
        summary = generate(
            args.config,
            args.out,
            args.n,
            args.seed,
            workers=args.workers,
            preview=args.preview,
            overrides=args.overrides,
        )
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
    rate = summary["images_per_s"]
    print(
        f"synth: {summary['n']} images in {args.out} ({summary['rendered']} rendered now"
        + (f", {rate:.2f} images/s" if rate else "")
        + f"; {summary['empty']} without a unit)",
        file=sys.stderr,
    )
    return summary


def _finite(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not np.isfinite(value):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return value


def _positive(text: str) -> float:
    value = _finite(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return value


def cmd_serve(args: argparse.Namespace) -> None:
    """Run uvicorn with the service's factory; the workers read their paths from the
    environment (each loads the model once)."""
    try:
        import uvicorn
    except ImportError:
        raise UsageError("mixline serve needs the serve extra: pip install -e '.[serve]'") from None
    if args.workers < 1 or args.queue < 0 or not 0 < args.port < 65536:
        raise UsageError("--workers must be at least 1, --queue at least 0, --port 1-65535")
    os.environ["MIXLINE_CELL"] = str(args.cell.resolve())
    os.environ["MIXLINE_PRODUCTS"] = str(args.products.resolve())
    os.environ["MIXLINE_QUEUE"] = str(args.queue)
    if args.model:
        if not args.model.is_file():
            raise UsageError(f"--model: no file {args.model}")
        os.environ["MIXLINE_MODEL"] = str(args.model.resolve())
    for path in (args.cell, args.products):
        if not path.is_file():
            raise UsageError(f"no file {path}")
    uvicorn.run(
        "inference.service:app_factory",
        factory=True,
        host=args.host,
        port=args.port,
        workers=args.workers,
        log_level="info",
    )


def cmd_run_line(args: argparse.Namespace, cell: Cell, catalogue: Catalogue) -> dict:
    """Each unit's record as a JSON line, then the summary."""
    from inference.line import Unit, rendered_units, run_line
    from inference.locator import LocateInputError, Locator, load_locate_config
    from train.evaluate import load_runner

    config, model = load_locate_config(args.config)
    if args.product:
        _product(catalogue, args.product)
    if args.render is not None and args.render < 1:
        raise UsageError(f"--render must be at least 1, got {args.render}")
    locator = Locator(cell, load_runner(args.model or model, threads=config.threads), config)

    def locate(unit: Unit) -> dict:
        name = args.product or unit.product
        try:
            if name:
                return locator.locate(unit.image, catalogue.get(name)).to_json()
            return locator.locate_any(unit.image, list(catalogue.products)).to_json()
        except LocateInputError as exc:
            return {"located": False, "reason": f"{unit.name}: {exc}", "product": name}

    if args.images:
        paths = _image_paths([args.images], "--images")
        units = (Unit(p.name, read_image(p)) for p in paths)
    else:
        units = rendered_units(args.render, args.seed)
    return run_line(
        units,
        locate,
        args.link,
        cycle_s=args.cycle_ms / 1000.0,
        timeout_s=args.timeout_s,
        on_result=lambda r: print(json.dumps(r), flush=True),
        cell_path=args.cell,
    )


def cmd_cell(args: argparse.Namespace, cell: Cell, catalogue: Catalogue) -> dict:
    """The closed loop over --trials units (mixline.closed_loop): the summary, and the
    trials in --json. With --out, each trial is written there as it ends
    (trials.jsonl, the label's inspection image in inspection/), a rerun of the same
    command goes on where it stopped, and the contact sheet and summary.json end it."""
    import cv2

    from inference.locator import load_locate_config
    from mixline.closed_loop import (
        ALL,
        BUDGET,
        BeltSim,
        CellSim,
        CellSimError,
        SecondLook,
        append_record,
        calibrated_cell,
        read_records,
        summarise,
        trial_record,
    )
    from mixline.fileio import atomic_write_text
    from mixline.progress import Progress
    from train.evaluate import load_runner

    if args.trials < 1:
        raise UsageError(f"--trials must be at least 1, got {args.trials}")
    rates = (args.label_missing, args.label_wrong)
    if min(rates) < 0 or sum(rates) > 1:
        raise UsageError(
            f"--label-missing and --label-wrong must be shares adding up to 1 at most, got {rates}"
        )
    overrides = [f"cell={Path(args.cell).resolve()}", f"products={Path(args.products).resolve()}"]
    if args.product != "mixed":
        _product(catalogue, args.product)
        overrides.append(f"unit.products=[{args.product}]")
    speed = cell.belt_speed_mm_s if args.belt_speed is None else args.belt_speed
    if not (np.isfinite(speed) and speed >= 0):
        raise UsageError(f"--belt-speed must be a speed >= 0 in mm/s, got {speed}")
    second_look = not (args.no_second_look or args.no_inspect)
    run = {
        "seed": args.seed,
        "belt_speed_mm_s": speed,
        "second_look": second_look,
        "product": args.product,
        "budget": bool(args.budget),
        "inspect": not args.no_inspect,
        "label_rates": list(rates),
        "model": str(args.model or ""),
        "config": _file_digest(args.config),  # the same settings, wherever the clone is
    }
    records: list[dict] = []
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "inspection").mkdir(exist_ok=True)
        run_file = args.out / "run.json"
        if run_file.exists() and json.loads(run_file.read_text()) != run:
            raise UsageError(
                f"{args.out} holds another run ({run_file}): give another --out, or remove it"
            )
        atomic_write_text(run_file, _dumps(run))
        records = read_records(args.out / "trials.jsonl")[: args.trials]
        if records:
            print(f"going on after {len(records)} trials in {args.out}", file=sys.stderr)
    config, model = load_locate_config(args.config)
    network = load_runner(args.model or model, threads=config.threads)
    print("calibrating the simulated cell ...", file=sys.stderr, flush=True)
    belief, calibration = calibrated_cell(cell, seed=args.seed)
    try:
        sim = CellSim(
            cell,
            belief,
            network,
            config,
            args.seed,
            tuple(overrides),
            label_rates=rates,
            belt=BeltSim(speed_mm_s=speed) if speed > 0 else None,
            second_look=SecondLook() if second_look else None,
        )
    except CellSimError as exc:
        raise UsageError(str(exc)) from None
    budget = BUDGET if args.budget else (ALL,)
    bar = Progress(args.trials - len(records), "cell", unit="units")
    try:
        for i in range(len(records), args.trials):
            trial = sim.trial(i, budget, inspect=run["inspect"])
            record = trial_record(trial, budget)
            label = trial["results"][trial["main"]]["targets"][:1]
            if args.out:
                if label and label[0].image is not None:
                    image = cv2.cvtColor(label[0].image, cv2.COLOR_RGB2BGR)
                    cv2.imwrite(str(args.out / "inspection" / f"{i:04d}.png"), image)
                append_record(args.out / "trials.jsonl", record)
            records.append(record)
            bar.update()
    finally:
        bar.close()
        sim.close()
    out = {
        "trials": records,
        "belt_speed_mm_s": speed,
        **summarise(records),
        "calibration": {k: {"mm": v[0], "deg": v[1]} for k, v in calibration.items()},
    }
    if args.out:
        _cell_sheet(args.out, records)
        _cell_table(args.out / "trials.csv", records)
        _cell_histograms(args.out / "histograms.png", records)
        _cell_error_map(args.out / "error_map.png", records, cell)
        atomic_write_text(
            args.out / "summary.json", _dumps({k: v for k, v in out.items() if k != "trials"})
        )
    if args.json:
        atomic_write_text(args.json, _dumps(out))
    return out


def _file_digest(path: Path) -> str:
    """sha256 of a file's bytes (16 hex digits); UsageError if it cannot be read."""
    import hashlib

    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]
    except OSError as exc:
        raise UsageError(f"cannot read {path}: {exc.strerror}") from None


def _cell_table(path: Path, records: list[dict]) -> None:
    """trials.csv: the paper's Table 3 row by row, one unit a row: the label target's
    true error (dx, dy, dz mm | dRz, dRy, dRx deg), the sticker's reading of it, the
    label check, the times; empty cells where the target was not reached."""
    import csv
    import io

    from mixline.fileio import atomic_write_text

    axes = ["dx_mm", "dy_mm", "dz_mm", "dRz_deg", "dRy_deg", "dRx_deg"]

    def six(e):
        if not e or e.get("position_error_mm") is None:
            return [""] * 6
        return [f"{v:.3f}" for v in [*e["position_error_mm"], *e["angle_error_deg"]]]

    f = io.StringIO()
    w = csv.writer(f, lineterminator="\n")
    w.writerow(
        ["trial", "product", "located", "reason", "target", *axes]
        + [f"sticker_{a}" for a in axes]
        + ["label", "label_verdict", "locate_ms", "motion_s"]
    )
    for r in records:
        label = r["label"]
        w.writerow(
            [
                *(r["index"], r["product"], int(r["located"]), r["reason"], r["target"] or ""),
                *six(r),
                *six(r["measured"]),
                *(label["truth"], label["verdict"] or ""),
                *(f"{r['locate_ms']:.1f}", f"{r['motion_s']:.2f}"),
            ]
        )
    atomic_write_text(path, f.getvalue())


def _cell_histograms(path: Path, records: list[dict], bins: int = 20) -> None:
    """histograms.png: the label's true position and angle errors per axis, and the
    angles as the sticker read them (counts per bin; lines, one per axis)."""
    import cv2

    from train.curves import line_panel

    def values(key, measured=False):
        rows = [(r["measured"] or {}) if measured else r for r in records]
        v = np.array([x[key] for x in rows if x.get(key) is not None])
        return v if v.size else np.zeros((1, 3))

    def panel(title, v, names, top, unit):
        edges = np.linspace(0.0, max(top, 1e-6), bins + 1)
        centres = (edges[:-1] + edges[1:]) / 2
        series = {n: np.histogram(v[:, k], edges)[0].astype(float) for k, n in enumerate(names)}
        return line_panel(title, centres, series, log=False, lo=0.0, xlabel=f"|error| {unit}")

    position = values("position_error_mm")
    angle, read = values("angle_error_deg"), values("angle_error_deg", measured=True)
    top = float(max(angle.max(), read.max()))  # the two angle panels on one scale
    image = np.hstack(
        [
            panel("true position error", position, ["x", "y", "z"], float(position.max()), "mm"),
            panel("true angle error", angle, ["Rz", "Ry", "Rx"], top, "deg"),
            panel("angle error, as the sticker reads it", read, ["Rz", "Ry", "Rx"], top, "deg"),
        ]
    )
    cv2.imwrite(str(path), image)


def _cell_error_map(path: Path, records: list[dict], cell: Cell) -> None:
    """error_map.png: the label's true error against where its unit stood in the
    guidance image (mixline.closed_loop.error_map), the first look and, beside it,
    after the second look when there was one."""
    import cv2

    from mixline.closed_loop import error_map

    T_eth_belt = se3.compose(se3.invert(cell.T_base_eth), cell.T_base_belt)
    args = (cell.guidance, T_eth_belt, cell.usable_area_mm)
    panels = [error_map(records, *args, title="first look")]
    if any(r.get("moves") for r in records):
        panels.append(error_map(records, *args, key="corrected", title="after the second look"))
    cv2.imwrite(str(path), np.hstack(panels))


def _cell_sheet(out: Path, records: list[dict], n: int = 25) -> None:
    """contact_sheet.png in ``out``: the label's inspection images of the n trials with
    the largest true position error, worst first."""
    import cv2

    from mixline.closed_loop import contact_sheet

    def error(r):
        e = r.get("position_error_mm")
        return float(np.linalg.norm(e)) if e else -1.0

    images, labels = [], []
    for r in sorted(records, key=error, reverse=True)[:n]:
        path = out / "inspection" / f"{r['index']:04d}.png"
        if path.exists() and error(r) >= 0:
            images.append(cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB))
            labels.append(f"{r['index']} {r['product']} {error(r):.2f} mm")
    if images:
        cv2.imwrite(str(out / "contact_sheet.png"), contact_sheet(images, labels))


def _cell_text(out: dict) -> str:
    """The closed loop's summary beside the paper's Table 3."""

    def row(name, s):
        if s.get("mean_position_error_mm") is None:
            return f"  {name:<22}no target measured"
        position = _fmt(s["mean_position_error_mm"], 2)
        angle = _fmt(s["mean_angle_error_deg"], 2)
        worst = f"{s['max_position_error_mm']:>6.2f} mm {s['max_angle_error_deg']:>6.2f} deg"
        return f"  {name:<22}{position:<24}{angle:<24}{worst}"

    lines = [
        f"{len(out['trials'])} units, {100 * out['located']:.0f} % located, "
        f"{100 * out['label_sent']:.0f} % with the label target sent; that target in the "
        "inspection camera against its preset",
        f"  {'':<22}{'mean (x, y, z) mm':<24}{'mean (Rz, Ry, Rx) deg':<24}worst",
        row("true error", out),
        row("sticker's measurement", out["measured"]),
        row("sticker's own error", out["sticker_error"]),
        row("every target, true", out["all_targets"]),
        row(f"paper ({out['paper']['trials']} trials)", out["paper"]),
    ]
    budget = out.get("budget", {})
    for name, s in budget.items() if len(budget) > 1 else ():
        lines.append(row(f"budget: {name}", s))
    labels = out["labels"]
    if labels["checked"]:
        lines.append(
            f"labels: {100 * labels['accuracy']:.0f} % of {labels['checked']} checked right "
            "(truth: verdicts present / missing / wrong)"
        )
        for truth, row_ in labels["matrix"].items():
            lines.append(f"  {truth:<9}" + " ".join(f"{n:>5}" for n in row_.values()))
    if out["not_located"]:
        lines.append(
            "not located: " + ", ".join(f"{n} ({why})" for why, n in out["not_located"].items())
        )
    if out["not_sent"]:
        lines.append(
            "targets not sent: "
            + ", ".join(f"{n} ({why})" for why, n in sorted(out["not_sent"].items()))
        )
    split = out.get("error_split") or {}
    if split.get("n"):
        lines.append(
            "true error split: systematic (signed mean) "
            f"{_fmt(split['systematic']['position_mm'], 2)} mm "
            f"{_fmt(split['systematic']['angle_deg'], 2)} deg, random (std) "
            f"{_fmt(split['random']['position_mm'], 2)} mm "
            f"{_fmt(split['random']['angle_deg'], 2)} deg"
        )
    look = out.get("second_look")
    if look:
        lines += [
            "second look (every target with an inspection image):",
            row("before", look["before"]),
            row("after", look["after"]),
            row("label before", look["label_before"]),
            row("label after", look["label_after"]),
            "  correction moves per target: "
            + ", ".join(f"{k}: {n}" for k, n in look["moves"].items())
            + (
                "; none made: "
                + ", ".join(f"{n} ({why})" for why, n in look["not_corrected"].items())
                if look["not_corrected"]
                else ""
            ),
        ]
    belt = out.get("belt")
    if belt:
        lines += [
            f"belt at {out['belt_speed_mm_s']:.0f} mm/s, the label target on the units reached "
            f"both ways ({belt['tracked']['n']}); the belt travelled "
            f"{belt['travel_mm_median']:.0f} mm by the arm's arrival (median; "
            f"{belt['travel_mm_max']:.0f} at most)",
            row("belt followed", belt["tracked"]),
            row("belt stopped", belt["stationary"]),
            row("belt not followed", belt["untracked"]),
        ]
    c = out["cycle"]
    lines.append(
        f"per unit: locate and targets {c['locate_ms_median']:.0f} ms (worst "
        f"{c['locate_ms_max']:.0f} ms), the arm's moves {c['motion_s_median']:.2f} s "
        f"(shortest {c['motion_s_min']:.2f} s)"
    )
    return "\n".join(lines)


def cmd_robot_sim(args: argparse.Namespace, cell: Cell) -> dict:
    """Run the simulated controller; its events as JSON lines, then the summary."""
    from inference.robot_link import LinkReader
    from inference.robot_sim import RobotSim

    def event(e: dict) -> None:
        print(json.dumps(e), flush=True)

    with LinkReader(args.link) as reader:
        sim = RobotSim(
            reader,
            cell.robot,
            cycle_s=args.cycle_ms / 1000.0,
            joint_speed_deg_s=args.joint_speed_deg_s,
            stale_s=args.stale_ms / 1000.0,
            on_event=event,
        )
        try:
            sim.run(duration_s=args.duration_s if args.duration_s else float("inf"))
        except KeyboardInterrupt:
            pass
    return sim.report.summary() | {"cycle_ms": args.cycle_ms}


#: Options whose value is a comma list that may start with a minus sign, which argparse
#: would otherwise take for an option ("--joints-deg -10,0,0,0,60,0").
_LIST_OPTIONS = ("--joints-deg", "--seed-deg", "--light-screen")


def _join_list_values(argv: list[str]) -> list[str]:
    out: list[str] = []
    it = iter(argv)
    for arg in it:
        if arg in _LIST_OPTIONS:
            value = next(it, None)
            out.append(arg if value is None else f"{arg}={value}")
        else:
            out.append(arg)
    return out


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = build_parser().parse_args(_join_list_values(argv))
    try:
        if args.command == "serve":
            cmd_serve(args)
            return 0
        if args.command == "calib":
            print(_dumps(cmd_calib(args)))
            return 0
        if args.command in ("eval", "export"):
            print(_dumps(cmd_eval(args) if args.command == "eval" else cmd_export(args)))
            return 0
        if args.command == "synth":
            from data_synth.dataset import SynthError

            try:
                out = cmd_synth(args)
            except SynthError as exc:
                raise UsageError(str(exc)) from None
            except KeyboardInterrupt:
                print(
                    f"mixline: synth stopped; the images finished in {args.out} are kept:"
                    " run the same command again to go on",
                    file=sys.stderr,
                )
                return EXIT_STOPPED
            print(_dumps(out))
            return 0
        cell = Cell.load(args.cell)
        if args.command == "robot":
            handler = cmd_robot_fk if args.robot_command == "fk" else cmd_robot_ik
            out = handler(args, cell)
        elif args.command == "robot-sim":
            out = cmd_robot_sim(args, cell)
        else:
            catalogue = load_catalogue(args.products)
            try:
                check_distinguishable(catalogue, cell.light_screen_tolerance_mm)
            except ValueError as exc:
                raise ConfigError(args.products, "products", str(exc)) from None
            handler = {
                "cycle": cmd_cycle,
                "identify": cmd_identify,
                "targets": cmd_targets,
                "locate": cmd_locate,
                "locate-eval": cmd_locate_eval,
                "seam-eval": cmd_seam_eval,
                "topview": cmd_topview,
                "run-line": cmd_run_line,
                "cell": cmd_cell,
                "reach": cmd_reach,
            }[args.command]
            out = handler(args, cell, catalogue)
            if args.command == "locate":
                print(_locate_text(out))
                return 0
            if args.command == "cell":
                print(_cell_text(out))
                return 0
            if args.command == "reach" and not args.json:
                print(_reach_text(out))
                return 0
            if args.command == "cycle" and not args.json:
                _print_cycle(out, catalogue)
                return 0
    except (ConfigError, UsageError, ValueError, LinkError) as exc:
        print(f"mixline: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(_dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
