"""How well the locate pipeline places units: its poses against the rendered truth.

A labelled folder (COCO keypoints as mixline synth writes it, with each unit's
``T_eth_object``) is located image by image, the type given as the light screen would
give it (the annotation's ``product``); images without a unit are located without a
type (every type is tried), so that any target there is a false one. Errors are
those of T_eth_object: the distance between the two origins (mm) and the angle of the
rotation between them (deg), for the pose the pipeline chose and for every pose it
computed (by method).

A report can keep its rows (one per unit: located or not, why, the errors of each
pose), so that reports of sets located apart (on two machines, in two sessions) pool
into the figures one run over all of them gives (pool_reports). Errors are kept to
1e-6 mm and deg, the same in every report, so the two agree exactly.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import NamedTuple

import cv2
import numpy as np

from inference.locator import Locator
from mixline import se3
from mixline.config import Catalogue
from mixline.progress import Progress


class AccuracyError(ValueError):
    """A folder that is not a labelled synthetic set (no poses, unknown types), or
    reports that cannot be pooled."""


GROUPS = ("all_corners", "hidden_corner")
#: Decimals kept of each error (mm, deg) and time (ms): what a report's rows hold.
ERROR_DECIMALS = 6
MS_DECIMALS = 3


def _stats(values: list[float]) -> dict | None:
    if not values:
        return None
    v = np.asarray(values, float)
    return {
        "median": float(np.median(v)),
        "p99": float(np.percentile(v, 99)),
        "max": float(v.max()),
    }


def _summary(rows: list[dict]) -> dict:
    """rows: one per image, {"located", "method", "errors": {method: (mm, deg)}, ...}."""
    located = [r for r in rows if r["located"]]
    by_method: dict[str, list] = {}
    for r in rows:
        for method, e in r["errors"].items():
            by_method.setdefault(method, []).append(e)
    chosen = [r["errors"][r["method"]] for r in located]
    return {
        "n": len(rows),
        "located": len(located) / len(rows) if rows else None,
        "position_mm": _stats([e[0] for e in chosen]),
        "angle_deg": _stats([e[1] for e in chosen]),
        "methods_used": dict(Counter(r["method"] for r in located)),
        "by_method": {
            m: {
                "n": len(e),
                "position_mm": _stats([x[0] for x in e]),
                "angle_deg": _stats([x[1] for x in e]),
            }
            for m, e in sorted(by_method.items())
        },
        "reasons": dict(Counter(r["reason"] for r in rows if not r["located"]).most_common(8)),
        # Where the outline was fitted again (a corner not found, or one that no edge
        # confirms: Location.recheck_mm): how far that moved the plate's corners.
        "recheck_mm": _stats([r["recheck_mm"] for r in rows if r.get("recheck_mm") is not None]),
    }


class LabelledSet(NamedTuple):
    """A labelled set as read_labelled_set reads it: its images (COCO "images"), its
    units by image id (COCO "annotations") and synth: what names it wherever its folder
    is (synth_identity)."""

    images: list[dict]
    units: dict[int, dict]
    synth: dict | None


def synth_identity(info) -> dict | None:
    """{"seed", "config_fingerprint"} from a COCO "info" as mixline synth writes it
    (None: not there)."""
    try:
        return {"seed": int(info["seed"]), "config_fingerprint": str(info["config_fingerprint"])}
    except (KeyError, TypeError, ValueError):
        return None


def read_labelled_set(root: Path, catalogue: Catalogue, limit: int | None) -> LabelledSet:
    """The images of ``root`` (its COCO "images", the first ``limit``), its units by
    image id (COCO "annotations") and its synth_identity, checked: one unit per image,
    each with a pose, keypoints and a type of the catalogue, and every image file there.
    AccuracyError otherwise."""
    try:
        coco = json.loads((root / "annotations.json").read_text())
        images = coco["images"][:limit] if limit is not None else coco["images"]
        units: dict[int, dict] = {}
        for a in coco["annotations"]:
            if a["image_id"] in units:
                raise AccuracyError(f"{root}: image {a['image_id']} has two units (one expected)")
            units[a["image_id"]] = a
        files = [root / im["file_name"] for im in images]
        ids = [im["id"] for im in images]
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as exc:
        raise AccuracyError(f"{root}: not a labelled set ({type(exc).__name__}: {exc})") from None
    for i in ids:
        unit = units.get(i)
        if unit is None:
            continue
        missing = {"T_eth_object", "keypoints", "product"} - set(unit)
        if missing:
            raise AccuracyError(
                f"{root}: image {i}'s unit has no {', '.join(sorted(missing))} "
                "(not mixline synth's?)"
            )
        if unit["product"] not in catalogue.names:
            raise AccuracyError(
                f"{root}: image {i} shows {unit['product']!r}, not in the catalogue"
            )
    absent = [f for f in files if not f.is_file()]
    if absent:
        raise AccuracyError(f"{absent[0]}: no such image ({len(absent)} of {len(files)} missing)")
    return LabelledSet(images, units, synth_identity(coco.get("info")))


def _locate_set(
    locator: Locator,
    root: Path,
    labelled: LabelledSet,
    catalogue: Catalogue,
    progress: bool,
) -> tuple[dict[str, list], list[bool], list[float], int]:
    """Locate every image of ``root`` (labelled: read_labelled_set's): (rows by group,
    "all_corners" and "hidden_corner", each row {"located", "method", "errors",
    "reason"}; whether each image without a unit was located; ms per image; the number
    of images)."""
    images, units, _ = labelled
    products = list(catalogue.products)
    groups: dict[str, list] = {g: [] for g in GROUPS}
    no_unit, ms = [], []
    bar = Progress(len(images), f"locate {root.name}", unit="images") if progress else None
    for im in images:
        path = root / im["file_name"]
        image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise AccuracyError(f"{path}: not an image OpenCV can read")
        unit = units.get(im["id"])
        if unit is None:
            loc = locator.locate_any(image, products)
            no_unit.append(loc.located)
        else:
            loc = locator.locate(image, catalogue.get(unit["product"]))
            truth = np.asarray(unit["T_eth_object"], float)
            errors = {}
            for method, pose in loc.poses.items():
                d_mm, a_rad = se3.pose_difference(pose.T_eth_object, truth)
                errors[method] = (
                    round(float(d_mm), ERROR_DECIMALS),
                    round(float(np.degrees(a_rad)), ERROR_DECIMALS),
                )
            visible = np.asarray(unit["keypoints"]).reshape(4, 3)[:, 2] == 2
            group = "all_corners" if visible.all() else "hidden_corner"
            groups[group].append(
                {
                    "located": loc.located,
                    "method": loc.pose_method,
                    "errors": errors,
                    "reason": loc.reason,
                    "recheck_mm": None
                    if loc.recheck_mm is None
                    else round(float(loc.recheck_mm), ERROR_DECIMALS),
                }
            )
        ms.append(round(float(loc.timing_ms["total"]), MS_DECIMALS))
        if bar:
            bar.update()
    if bar:
        bar.close()
    return groups, no_unit, ms, len(images)


def _report(groups: dict[str, list], no_unit: list[bool], ms: list[float], n_images: int) -> dict:
    """_locate_set's output as the report's keys (locate_accuracy)."""
    return {
        "n_images": n_images,
        **{g: _summary(rows) for g, rows in groups.items()},
        "no_unit": {"n": len(no_unit), "located": int(sum(no_unit))},
        "ms_per_image": float(np.median(ms)) if ms else None,
    }


def _set_report(root: Path | str, found: tuple, rows: bool, synth: dict | None) -> dict:
    """One set's report from _locate_set's output (synth: synth_identity's), with its
    rows if asked."""
    groups, no_unit, ms, n_images = found
    out = {"data": str(root), "synth": synth, **_report(groups, no_unit, ms, n_images)}
    if rows:
        out["rows"] = {**groups, "no_unit": no_unit, "ms": ms}
    return out


def _pooled(data: list[str], found: list[tuple]) -> dict:
    """The pooled report over several sets' _locate_set outputs."""
    every: dict[str, list] = {g: [] for g in GROUPS}
    no_units, ms_all, n_all = [], [], 0
    for groups, no_unit, ms, n in found:
        for g in GROUPS:
            every[g] += groups[g]
        no_units += no_unit
        ms_all += ms
        n_all += n
    return {"data": data, **_report(every, no_units, ms_all, n_all)}


def locate_accuracy(
    locator: Locator,
    root: Path | str,
    catalogue: Catalogue,
    limit: int | None = None,
    progress: bool = True,
    rows: bool = False,
) -> dict:
    """Locate every image of ``root`` (module docstring). Returns {"data", "n_images",
    "all_corners" (units with their four corners visible), "hidden_corner" (units with
    one or more hidden), "no_unit" ({"n", "located"}: images without a unit where a unit
    was located anyway), "ms_per_image" (median)}; each of the first two
    {"n", "located" (share), "position_mm" and "angle_deg" ({median, p99, max} of the
    chosen pose), "methods_used", "by_method", "reasons" (why not located)}.
    limit: the first ``limit`` images only (None: all). One unit per image. rows: keep
    each unit's row ("rows": {"all_corners": [...], "hidden_corner": [...], "no_unit":
    [located anyway, per image without a unit], "ms": [per image]}) for pool_reports.
    AccuracyError for a folder that is not such a set."""
    root = Path(root)
    labelled = read_labelled_set(root, catalogue, limit)
    found = _locate_set(locator, root, labelled, catalogue, progress)
    return _set_report(root, found, rows, labelled.synth)


def pooled_accuracy(
    locator: Locator,
    roots: list[Path | str],
    catalogue: Catalogue,
    limit: int | None = None,
    progress: bool = True,
    rows: bool = False,
) -> dict:
    """locate_accuracy of several sets, and of all their units together: {"sets": [each
    set's result], "pooled": the same keys over every unit of every set, "data" the
    list of folders}. A 99th percentile over a few dozen units is their worst; pooled
    over sets rendered with different seeds, it is the pipeline's. limit: per set.
    rows: each set keeps its rows (locate_accuracy)."""
    roots = [Path(r) for r in roots]
    twice = [r for k, r in enumerate(roots) if r.resolve() in {q.resolve() for q in roots[:k]}]
    if twice:
        raise AccuracyError(f"{twice[0]}: given twice (its units would count twice)")
    labelled = [read_labelled_set(root, catalogue, limit) for root in roots]  # all before any work
    found = [
        _locate_set(locator, root, labels, catalogue, progress)
        for root, labels in zip(roots, labelled, strict=True)
    ]
    return {
        "sets": [
            _set_report(root, f, rows, labels.synth)
            for root, labels, f in zip(roots, labelled, found, strict=True)
        ],
        "pooled": _pooled([str(r) for r in roots], found),
    }


#: What makes two reports' figures comparable: the same network and locate settings.
FINGERPRINT = ("model_sha256", "config_sha256")


def pool_reports(reports: Sequence[tuple[str, dict]]) -> dict:
    """Earlier reports pooled, as pooled_accuracy gives them in one run: reports is
    [(name for messages, a report as ``mixline locate-eval --rows --json`` writes it:
    one set's or several's)]. Returns {"model", "views", "model_sha256",
    "config_sha256" (the reports' own), "sets" (every set of every report, in order,
    with its rows), "pooled"}: itself a report that pools again.

    AccuracyError: a report that is not locate-eval's, or has no rows; reports of
    another network or other locate settings than the first's (FINGERPRINT); a set in
    two reports (its units would count twice)."""
    if not reports:
        raise AccuracyError("no reports to pool")
    first_name, first = reports[0]
    sets: list[tuple] = []  # (folder, synth_identity, _locate_set's output)
    where: dict[str, str] = {}
    for name, report in reports:
        try:
            prints = {k: report[k] for k in FINGERPRINT}
            its = report["sets"] if "sets" in report else [report]
            bare = [str(s["data"]) for s in its if "rows" not in s]
        except (KeyError, TypeError) as exc:
            raise AccuracyError(
                f"{name}: not a locate-eval report ({type(exc).__name__}: {exc})"
            ) from None
        if bare:
            raise AccuracyError(
                f"{name}: {bare[0]} has no rows; run locate-eval on it again with --rows"
            )
        try:
            found = [_found_from_rows(s) for s in its]
        except (KeyError, TypeError, ValueError) as exc:
            raise AccuracyError(
                f"{name}: its rows are not locate-eval's ({type(exc).__name__}: {exc})"
            ) from None
        differ = [k for k in FINGERPRINT if prints[k] != first[k]]
        if differ:
            k = differ[0]
            raise AccuracyError(
                f"{name}: {k} {prints[k]}, but {first_name} has {first[k]}: "
                "only reports of one network and one locate config pool"
            )
        for s, f in zip(its, found, strict=True):
            data, synth = str(s["data"]), s.get("synth")
            # A set is the same by its folder, or by its seed and config where synth
            # wrote them (the same set rendered again elsewhere, under another name).
            keys = [data] + ([json.dumps(synth, sort_keys=True)] if synth else [])
            seen = [where[k] for k in keys if k in where]
            if seen:
                same = f"seed {synth['seed']}, " if synth and data not in where else ""
                raise AccuracyError(
                    f"{data}: in {seen[0]} and in {name} ({same}its units would count twice)"
                )
            where.update(dict.fromkeys(keys, name))
            sets.append((data, synth, f))
    return {
        "model": first.get("model"),
        "views": first.get("views"),
        **{k: first[k] for k in FINGERPRINT},
        "sets": [_set_report(data, f, True, synth) for data, synth, f in sets],
        "pooled": _pooled([data for data, _, _ in sets], [f for _, _, f in sets]),
    }


def _found_from_rows(report: dict) -> tuple:
    """A set report's rows as _locate_set's output (KeyError/TypeError if it has none)."""
    rows = report["rows"]
    groups = {g: [dict(r) for r in rows[g]] for g in GROUPS}
    for g in GROUPS:
        for r in groups[g]:
            r["errors"] = {m: (float(e[0]), float(e[1])) for m, e in r["errors"].items()}
            if r["located"] and r["method"] not in r["errors"]:
                raise ValueError(f"a located unit without its {r['method']} pose's errors")
    return (
        groups,
        [bool(x) for x in rows["no_unit"]],
        [float(x) for x in rows["ms"]],
        int(report["n_images"]),
    )
