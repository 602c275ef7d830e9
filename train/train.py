"""Train the corner network.

    python train/train.py --config configs/train.yaml [section.key=value ...] [--resume]
    python train/train.py ... --init models/reference/model.pt   (fine-tune from weights)

Renders the synthetic datasets the config names if they are not there yet (`mixline
synth`, resumable), then trains with Adam, halving the learning rate when the
validation loss has not fallen for ``optim.plateau_patience`` epochs (or, with
``optim.schedule=cosine``, lowering it along half a cosine to ``optim.lr_final``). Each epoch
writes RUN/last.pt (and RUN/best.pt when the validation PCKm(0.01) improves), then
RUN/metrics.csv with a row more, each atomically, and redraws RUN/curves.png. A checkpoint holds
the weights, the optimizer and scheduler, the epoch, the best metric, the random
states and the resolved config; ``--resume`` goes on from RUN/last.pt.

Data-parallel on CPU: ``torchrun --nproc_per_node=2 train/train.py ...`` (gloo). Every
process draws the same global batch and augmentation and takes its share of it; the
loss is normalised by the positives of the whole batch and scaled by the number of
processes, so the averaged gradient is the one-process gradient (GroupNorm does not
depend on how the batch is split), up to floating-point noise.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import gc
import io
import os
import sys
import time
from pathlib import Path

import torch
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # run as a script

from mixline.fileio import atomic_write_bytes, atomic_write_text
from mixline.progress import Progress
from mixline.yamlio import ConfigError
from models.corner_net import (
    build_model,
    has_visibility_head,
    model_shape,
    pad_to,
    without_visibility_head,
)
from models.losses import CornerLoss, positive_mask
from models.widen import WidenError, widen
from train.augment import augment
from train.config import DataSource, TrainConfig, load_train_config
from train.curves import plot_curves
from train.data import CocoCorners, DataError, collate, mixed_sampler
from train.evaluate import evaluate

CSV_FIELDS = [
    "epoch",
    "lr",
    "train_loss",
    "val_loss",
    "pckm_0.01",
    "ap_0.01",
    "ap_0.02",
    "median_error_px",
    "miss_rate",
    "false_positive_rate",
    "seconds",
]


class TrainError(RuntimeError):
    """A run that cannot start or go on (bad data, a resume without a checkpoint)."""


#: Keys a resumed run may change: how long it goes on and how many threads it uses.
RESUMABLE_CHANGES = {"optim.epochs", "run.threads"}


def resumable_changes(cfg: TrainConfig) -> set[str]:
    """RESUMABLE_CHANGES, less ``optim.epochs`` under the cosine schedule, which spans them."""
    if cfg.optim.schedule == "cosine":
        return RESUMABLE_CHANGES - {"optim.epochs"}
    return RESUMABLE_CHANGES


def prepare_data(source: DataSource, render: bool = True) -> CocoCorners:
    """The dataset of one DataSource, rendered first when it names a synth run."""
    path = Path(source.path)
    if render and source.synth is not None:
        from data_synth.dataset import generate

        s = source.synth
        generate(s.config, path, s.n, s.seed, workers=s.workers, overrides=s.overrides)
    return CocoCorners(path, source.pixel_origin)


def save_checkpoint(path: Path, state: dict) -> None:
    """torch.save, fsynced, through a temporary file and a rename: never half a checkpoint."""
    buf = io.BytesIO()
    torch.save(state, buf)
    atomic_write_bytes(path, buf.getvalue())


#: What --resume reads from a run's last.pt (rng: "torch" and "generator").
RESUME_KEYS = ("model", "optimizer", "scheduler", "epoch", "best_metric", "rng", "config")


def load_checkpoint_state(path: Path, need: tuple[str, ...] = ()) -> dict:
    """A run's checkpoint (weights, optimizer, ...) as saved; TrainError if unreadable,
    not a checkpoint's dict, or without one of the keys ``need``."""
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises pickle's, zip's or its own errors
        raise TrainError(f"cannot read checkpoint {path} ({type(exc).__name__})") from None
    if not isinstance(ckpt, dict):
        raise TrainError(f"{path} is not a checkpoint (it holds a {type(ckpt).__name__})")
    missing = [k for k in need if k not in ckpt]
    if "rng" in need and "rng" in ckpt:
        rng = ckpt["rng"]
        missing += [
            f"rng.{k}" for k in ("torch", "generator") if not isinstance(rng, dict) or k not in rng
        ]
    if missing:
        raise TrainError(f"{path} is not a complete checkpoint: it has no {', '.join(missing)}")
    return ckpt


def load_init_weights(model: torch.nn.Module, path: Path, cfg: TrainConfig) -> None:
    """Load the weights of checkpoint ``path`` into ``model`` (built by ``cfg``);
    TrainError if it holds another network (name, a width neither the config's nor half
    of it, or more stacks) or no weights.

    A checkpoint with fewer stacks fills the first ones and the heads; the stacks it
    lacks keep their closed gates (models.corner_net.GatedStack), so the run starts
    from the network it holds. So does one without the bottleneck's attention block
    where the config asks for it (models.corner_net.GatedAttention); one with it, where
    the config does not, is refused. One of half the config's width is widened
    (models.widen; widths 8, 16, 32 and 64 map): the run starts from the network it
    holds, twice as wide. A visibility head (models.corner_net) is left behind: it
    reads the features of the network it was fitted on, which training changes; fit it
    again afterwards (train/visibility.py)."""
    ckpt = load_checkpoint_state(path, need=("model",))
    config = ckpt.get("config", {})
    saved = config.get("model", {}) if isinstance(config, dict) else None
    if not isinstance(saved, dict):
        raise TrainError(f"--init: {path}'s config holds no model section")
    want = cfg.model.model_dump()
    # What it holds as build_model takes it, with model_shape's defaults for checkpoints
    # written before a key; a width it does not give is taken to be the config's.
    held = model_shape({"name": want["name"], "width": want["width"]} | saved)
    saved_stacks, saved_width, saved_context = held["stacks"], held["width"], held["context"]
    if saved and (
        saved.get("name") != want["name"]
        or want["width"] not in (saved_width, 2 * saved_width)
        or saved_stacks > want["stacks"]
        or saved_context > want["context"]
    ):
        raise TrainError(f"--init: {path} holds model {saved}, the config asks for {want}")
    target = model
    if saved_width != want["width"]:
        if want["context"]:
            raise TrainError(
                f"--init: {path} cannot be widened with the bottleneck's attention "
                "(model.context): widen it first, then add it"
            )
        with torch.random.fork_rng():  # the run draws what a same-width --init draws
            target = build_model(want["name"], width=saved_width, stacks=want["stacks"])
    try:
        state = without_visibility_head(ckpt["model"])
        if has_visibility_head(ckpt["model"]):
            print(
                f"--init: {path}'s visibility head is left out: fit one again after "
                "training (train/visibility.py)",
                flush=True,
            )
        missing, unexpected = target.load_state_dict(state, strict=False)
    except (KeyError, TypeError, RuntimeError, AttributeError) as exc:
        raise TrainError(f"--init: {path} holds no weights for model {want} ({exc})") from None
    added = tuple(f"stacks.{i}." for i in range(saved_stacks - 1, want["stacks"] - 1))
    if want["context"] and not saved_context:
        added += ("hourglass.context.",)
    if unexpected or any(not k.startswith(added) for k in missing):
        lacking = [k for k in missing if not k.startswith(added)]
        raise TrainError(
            f"--init: {path} holds no weights for model {want} "
            f"(missing {lacking[:3]}, unexpected {unexpected[:3]})"
        )
    stacks_added = want["stacks"] - saved_stacks
    if stacks_added:
        print(
            f"--init: {path} holds {saved_stacks} stack(s); the {stacks_added} added start "
            "closed (the network computes what it held)",
            flush=True,
        )
    if want["context"] and not saved_context:
        print(
            f"--init: {path} has no attention at the bottleneck; the one added starts "
            "closed (the network computes what it held)",
            flush=True,
        )
    if target is not model:
        try:
            widen(target, model, seed=cfg.run.seed)
        except WidenError as exc:
            raise TrainError(
                f"--init: {path} cannot be widened to width {want['width']} ({exc})"
            ) from None
        print(
            f"--init: {path} holds width {saved_width}, widened to {want['width']} "
            "(the network computes what it held)",
            flush=True,
        )


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out |= _flat(v, f"{prefix}{k}.")
        else:
            out[f"{prefix}{k}"] = v
    return out


def config_changes(saved: dict, cfg: TrainConfig) -> list[str]:
    """Keys whose values differ between a checkpoint's config and ``cfg`` (both with
    defaults filled in), apart from those ``resumable_changes(cfg)`` allows."""
    try:
        before = _flat(TrainConfig.model_validate(saved).model_dump())
    except ValueError:
        return ["(the checkpoint's config is not a valid training config)"]
    now = _flat(cfg.model_dump())
    keys = sorted((before.keys() | now.keys()) - resumable_changes(cfg))
    return [k for k in keys if before.get(k) != now.get(k)]


def _check_image_sizes(
    train_sets: list[CocoCorners], val_set: CocoCorners, cfg: TrainConfig
) -> None:
    sizes = {s.path: d.image_size for s, d in zip(cfg.data.train, train_sets, strict=True)}
    sizes[cfg.data.val.path] = val_set.image_size
    if None in sizes.values() or len(set(sizes.values())) > 1:
        listed = ", ".join(f"{p}: {s[0]}x{s[1]}" if s else f"{p}: mixed" for p, s in sizes.items())
        raise TrainError(f"all datasets must be at one working resolution, got {listed}")


def _distributed() -> tuple[int, int]:
    """(rank, world size); joins the gloo process group when started by torchrun.
    The timeout is long: the other processes wait while the first renders the data."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("gloo", timeout=datetime.timedelta(hours=12))
    return (torch.distributed.get_rank() if world > 1 else 0), world


def _shared(world: int, value: object, src: int = 0) -> object:
    """``value`` as process ``src`` has it, on every process."""
    if world == 1:
        return value
    box = [value]
    torch.distributed.broadcast_object_list(box, src=src)
    return box[0]


def count_positives(kp: torch.Tensor, size_cells: tuple[int, int], stride: int) -> torch.Tensor:
    """Visible corners that get a heatmap target (inside the output map)."""
    return positive_mask(kp, size_cells, stride).sum()


def train(
    cfg: TrainConfig, resume: bool = False, overwrite: bool = False, init: Path | None = None
) -> dict:
    """Train by ``cfg`` (module docstring); returns the last epoch's metrics row.
    resume: go on from RUN/last.pt. overwrite: start afresh where a run already is.
    init: a checkpoint whose weights a fresh run starts from (fine-tuning: a new
    optimizer, epoch 1, the run's own config; the network the same, or one that grows
    into the config's: fewer stacks, no attention block, half the width, as
    ``load_init_weights`` says)."""
    if init is not None and resume:
        raise TrainError(
            "--init starts a new run from a model's weights; --resume goes on with one"
        )
    rank, world = _distributed()
    if cfg.optim.batch % world:
        raise TrainError(f"optim.batch {cfg.optim.batch} does not split over {world} processes")
    out = Path(cfg.run.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(cfg.run.threads)
    torch.manual_seed(cfg.run.seed)
    gen = torch.Generator().manual_seed(cfg.run.seed)

    # One process renders what is missing while the others wait for it; an error there
    # is passed on, so that no process waits for ever.
    problem = None
    if rank == 0:
        try:
            train_sets = [prepare_data(s) for s in cfg.data.train]
            val_set = prepare_data(cfg.data.val)
            _check_image_sizes(train_sets, val_set, cfg)
        except (DataError, TrainError, ValueError, RuntimeError) as exc:
            problem = f"{type(exc).__name__}: {exc}" if world > 1 else None
            if world == 1:
                raise
    problem = _shared(world, problem)
    if problem:
        raise TrainError(problem)
    if rank > 0:
        train_sets = [prepare_data(s, render=False) for s in cfg.data.train]
        val_set = prepare_data(cfg.data.val, render=False)
    concat = torch.utils.data.ConcatDataset(train_sets)
    epoch_samples = cfg.data.epoch_samples or len(concat)
    sampler = mixed_sampler(
        [len(d) for d in train_sets], [s.weight for s in cfg.data.train], epoch_samples, gen
    )
    loader = torch.utils.data.DataLoader(
        concat, batch_size=cfg.optim.batch, sampler=sampler, collate_fn=collate, num_workers=0
    )

    model = build_model(**cfg.model.model_dump())
    loss_fn = CornerLoss(
        cfg.target.sigma_cells,
        cfg.target.offset_weight,
        positives=cfg.target.positives,
        positive_weight=cfg.target.positive_weight,
        hidden=cfg.target.hidden,
        spared_sigma_cells=cfg.target.spared_sigma_cells,
    )
    opt = torch.optim.Adam(model.parameters(), lr=cfg.optim.lr)
    cosine = cfg.optim.schedule == "cosine"
    if cosine:  # a step per batch, to lr_final after the last one
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(
            opt, T_max=cfg.optim.epochs * len(loader), eta_min=cfg.optim.lr_final
        )
    else:
        sched = torch.optim.lr_scheduler.ReduceLROnPlateau(
            opt, factor=cfg.optim.plateau_factor, patience=cfg.optim.plateau_patience
        )

    start_epoch, best = 0, -1.0
    last = out / "last.pt"
    metrics_path = out / "metrics.csv"
    if resume:
        if not last.exists():
            raise TrainError(f"--resume: no checkpoint {last}")
        ckpt = load_checkpoint_state(last, need=RESUME_KEYS)
        changed = config_changes(ckpt["config"], cfg)
        if changed:
            why = " under the cosine schedule, which spans all the epochs" if cosine else ""
            raise TrainError(
                f"--resume: the config differs from {last}'s in {', '.join(changed)} "
                f"(only {', '.join(sorted(resumable_changes(cfg)))} may change{why})"
            )
        model.load_state_dict(ckpt["model"])
        opt.load_state_dict(ckpt["optimizer"])
        sched.load_state_dict(ckpt["scheduler"])
        start_epoch, best = ckpt["epoch"] + 1, ckpt["best_metric"]
        torch.set_rng_state(ckpt["rng"]["torch"])
        gen.set_state(ckpt["rng"]["generator"])
        if rank == 0:
            _resume_metrics(metrics_path, start_epoch, ckpt.get("metrics"))
    elif last.exists() and not overwrite:
        raise TrainError(f"{out} holds a run already: --resume it, or --overwrite it")
    elif rank == 0:
        metrics_path.unlink(missing_ok=True)  # a fresh run starts a fresh log
    if init is not None:
        load_init_weights(model, init, cfg)
    if rank == 0:
        atomic_write_text(out / "config.yaml", yaml.safe_dump(cfg.model_dump(), sort_keys=False))
    net = model
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(model)
    share = cfg.optim.batch // world

    summary = {}
    for epoch in range(start_epoch, cfg.optim.epochs):
        t0 = time.monotonic()
        model.train()
        total, batches = 0.0, 0
        bar = Progress(
            len(loader),
            f"epoch {epoch + 1}/{cfg.optim.epochs}",
            unit="batches",
            every_s=30.0,
            stream=None if rank == 0 else io.StringIO(),
        )
        for images, kp in loader:
            images, kp = augment(images, kp, cfg.augment, gen)  # the same on every process
            images = pad_to(images)
            cells = (images.shape[-2] // model.stride, images.shape[-1] // model.stride)
            n_pos = count_positives(kp, cells, model.stride)  # of the whole batch
            mine = slice(rank * share, (rank + 1) * share)
            losses = loss_fn(net(images[mine]), kp[mine], n_pos=n_pos)
            opt.zero_grad(set_to_none=True)
            (losses["total"] * world).backward()  # DDP averages: this makes it the batch's
            torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.optim.grad_clip)
            opt.step()
            if cosine:
                sched.step()
            batch_loss = losses["total"].detach()
            if world > 1:
                torch.distributed.all_reduce(batch_loss)
            total += batch_loss.item()
            batches += 1
            bar.update()
        bar.close()
        val = None
        if rank == 0:
            val = evaluate(
                model,
                val_set,
                loss_fn,
                cfg.optim.batch,
                cfg.data.val_samples,
                sigma_cells=cfg.target.sigma_cells,
            )
        val = _shared(world, val)
        if not cosine:
            sched.step(val["loss"])
        if rank > 0:
            continue
        row = {
            "epoch": epoch + 1,
            "lr": opt.param_groups[0]["lr"],
            "train_loss": total / max(batches, 1),
            "val_loss": val["loss"],
            "pckm_0.01": val["pckm"]["0.01"],
            "ap_0.01": val["ap"]["0.01"],
            "ap_0.02": val["ap"]["0.02"],
            "median_error_px": val["median_error_px"],
            "miss_rate": val["miss_rate"],
            "false_positive_rate": val["false_positive_rate"],
            "seconds": round(time.monotonic() - t0, 1),
        }
        score = val["pckm"]["0.01"] or 0.0  # None: nothing to score
        state = {
            "model": model.state_dict(),
            "optimizer": opt.state_dict(),
            "scheduler": sched.state_dict(),
            "epoch": epoch,
            "best_metric": max(best, score),
            "best_metric_name": "val pckm@0.01",
            "metrics": row,
            "config": cfg.model_dump(),
            "rng": {"torch": torch.get_rng_state(), "generator": gen.get_state()},
        }
        # best.pt before last.pt (last.pt records the best so far: a crash between the two
        # must not leave a stale best.pt for good), and the log after both (a resume
        # repeats an epoch whose checkpoint is missing and cuts its row, and writes the
        # row of the checkpoint's epoch if the log lacks it).
        if score > best:
            best = score
            save_checkpoint(out / "best.pt", state)
        save_checkpoint(last, state)
        _write_metrics(metrics_path, [*_read_metrics(metrics_path), _csv_row(row)])
        plot_curves(metrics_path, out / "curves.png")
        median = row["median_error_px"]
        print(
            f"epoch {epoch + 1}: train {row['train_loss']:.4f}, val {row['val_loss']:.4f}, "
            f"PCKm(0.01) {score:.4f}, AP(0.01) {row['ap_0.01'] or 0:.4f}, median "
            + (f"{median:.3f} px" if median is not None else "- (no corner found)")
            + f", {row['seconds']} s",
            flush=True,
        )
        summary = row
    if world > 1:
        # The first process still writes checkpoints and plots while the others are done:
        # all leave together, so that none tears the group down under a peer that uses it.
        # DDP's reducer goes first, while the interpreter is whole: gloo's work it holds,
        # freed during the interpreter's shutdown, can abort the process.
        torch.distributed.barrier()
        del net
        gc.collect()
        torch.distributed.destroy_process_group()
    return summary


def _csv_row(row: dict) -> dict:
    """An epoch's metrics as metrics.csv holds them (None empty, floats to 6 digits)."""
    return {
        k: "" if v is None else f"{v:.6g}" if isinstance(v, float) else v for k, v in row.items()
    }


def _read_metrics(path: Path) -> list[dict]:
    """metrics.csv's rows ([] if there is none); TrainError for a log that is not one."""
    if not path.exists():
        return []
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for i, r in enumerate(rows, start=2):
        if not str(r.get("epoch") or "").isdigit():
            raise TrainError(f"{path}, line {i}: no epoch number ({r.get('epoch')!r})")
    return rows


def _write_metrics(path: Path, rows: list[dict]) -> None:
    """metrics.csv written whole through a temporary file: never half a row."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, CSV_FIELDS, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    atomic_write_text(path, buf.getvalue())


def _resume_metrics(path: Path, done_epochs: int, last_row: dict | None) -> None:
    """The log of a run resumed after ``done_epochs`` epochs: their rows, the later ones
    (written after the last checkpoint) cut, and the checkpoint's own row (``last_row``)
    put back if a stop before the log's write lost it."""
    rows = [r for r in _read_metrics(path) if int(r["epoch"]) <= done_epochs]
    if last_row is not None and not any(int(r["epoch"]) == done_epochs for r in rows):
        rows.append(_csv_row(last_row))
    _write_metrics(path, rows)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--config", type=Path, default=Path("configs/train.yaml"))
    parser.add_argument("--resume", action="store_true", help="go on from RUN/last.pt")
    parser.add_argument(
        "--overwrite", action="store_true", help="start afresh in a folder that holds a run"
    )
    parser.add_argument(
        "--init", type=Path, metavar="CKPT", help="start from these weights (fine-tune)"
    )
    parser.add_argument("overrides", nargs="*", metavar="SECTION.KEY=VALUE")
    args = parser.parse_args(argv)
    try:
        cfg = load_train_config(args.config, args.overrides)
        train(cfg, resume=args.resume, overwrite=args.overwrite, init=args.init)
    except (ConfigError, DataError, TrainError, ValueError, RuntimeError) as exc:
        print(f"train: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
