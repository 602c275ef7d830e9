"""Short training runs: the loss falls, checkpoints resume, the log is written."""

import csv

import numpy as np
import pytest
import torch
import yaml

from data_synth.dataset import generate
from mixline.config import CONFIG_DIR
from mixline.yamlio import ConfigError
from train.config import TrainConfig, load_train_config
from train.train import CSV_FIELDS, TrainError, main, train

QUIET = {
    "rotation_deg": 0,
    "scale": [1, 1],
    "shift_frac": 0,
    "brightness": 0,
    "contrast": [1, 1],
    "noise_std": 0,
    "blur_sigma_px": [0, 0],
}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("data") / "ds"
    generate(CONFIG_DIR / "synth.yaml", out, 4, seed=3, progress=False)
    return out


def _cfg(tiny, out, model=None, **optim):
    model = model or {"name": "fast", "width": 8}
    return TrainConfig.model_validate(
        {
            "model": model,
            # The recipe's positives for the fast network; the paper's needs one per corner.
            "target": {"positives": "around" if model["name"] == "fast" else "nearest"},
            "data": {
                "train": [{"path": str(tiny)}],
                "val": {"path": str(tiny)},
                "epoch_samples": 8,
            },
            "optim": {"batch": 2, "epochs": 3, "lr": 3e-3, **optim},
            "augment": QUIET,
            "run": {"out": str(out), "seed": 1, "threads": 2},
        }
    )


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rows(out):
    with open(out / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_loss_falls_and_a_run_resumes(tiny, tmp_path):
    out = tmp_path / "run"
    train(_cfg(tiny, out))
    rows = _rows(out)
    assert [r["epoch"] for r in rows] == ["1", "2", "3"]
    # The validation set is the 4 training images: learning them lowers its loss, epoch
    # after epoch.
    val = [float(r["val_loss"]) for r in rows]
    assert val[2] < val[1] < val[0] and val[2] < 0.95 * val[0]
    assert (out / "curves.png").stat().st_size > 0 and (out / "best.pt").exists()
    ckpt = torch.load(out / "last.pt", weights_only=False)
    assert {"model", "optimizer", "scheduler", "epoch", "best_metric", "config"} <= set(ckpt)
    assert ckpt["epoch"] == 2 and ckpt["config"]["model"]["width"] == 8
    # Going on to epoch 4 keeps the log and continues from the checkpoint, to the very
    # weights of a run that was never interrupted.
    train(_cfg(tiny, out, epochs=4), resume=True)
    rows2 = _rows(out)
    assert [r["epoch"] for r in rows2] == ["1", "2", "3", "4"] and rows2[:3] == rows
    assert torch.load(out / "last.pt", weights_only=False)["epoch"] == 3
    straight = tmp_path / "straight"
    train(_cfg(tiny, straight, epochs=4))
    wa = torch.load(out / "last.pt", weights_only=True)["model"]
    wb = torch.load(straight / "last.pt", weights_only=True)["model"]
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    assert (out / "config.yaml").exists()


def test_the_cosine_schedule_falls_to_its_final_rate_and_resumes(tiny, tmp_path, monkeypatch):
    import math

    import train.train as train_module

    lr, final = 3e-3, 1e-4
    out = tmp_path / "run"
    calls = []

    def crash_after_two(*args):  # after epoch 2's checkpoint and row: a crash there
        calls.append(args)
        if len(calls) == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(train_module, "plot_curves", crash_after_two)
    with pytest.raises(KeyboardInterrupt):
        train(_cfg(tiny, out, schedule="cosine", lr=lr, lr_final=final))
    monkeypatch.undo()
    refused = r"in optim\.epochs \(only run\.threads may change under the cosine"
    with pytest.raises(TrainError, match=refused):
        train(_cfg(tiny, out, schedule="cosine", lr=lr, lr_final=final, epochs=4), resume=True)
    train(_cfg(tiny, out, schedule="cosine", lr=lr, lr_final=final), resume=True)
    # 8 samples in batches of 2: 4 steps an epoch, 12 in all; the rate after epoch e is
    # the cosine at 4e / 12 of its half-period.
    want = [final + (lr - final) * (1 + math.cos(math.pi * e / 3)) / 2 for e in (1, 2, 3)]
    got = [float(r["lr"]) for r in _rows(out)]
    assert got == pytest.approx(want, rel=1e-6) and got[-1] == pytest.approx(final)
    straight = tmp_path / "straight"
    train(_cfg(tiny, straight, schedule="cosine", lr=lr, lr_final=final))
    wa = torch.load(out / "last.pt", weights_only=True)["model"]
    wb = torch.load(straight / "last.pt", weights_only=True)["model"]
    assert all(torch.equal(wa[k], wb[k]) for k in wa)
    with pytest.raises(ValueError, match=r"lr_final 0\.01 must be below lr 0\.003"):
        _cfg(tiny, out, schedule="cosine", lr=lr, lr_final=1e-2)


def test_runs_are_not_overwritten_or_resumed_with_another_config(tiny, tmp_path, capsys):
    out = tmp_path / "run"
    train(_cfg(tiny, out, epochs=1))
    with pytest.raises(TrainError, match="--resume it, or --overwrite"):
        train(_cfg(tiny, out, epochs=1))
    with pytest.raises(TrainError, match=r"optim\.lr"):
        train(_cfg(tiny, out, epochs=2, lr=1e-2), resume=True)
    train(_cfg(tiny, out, epochs=1), overwrite=True)
    assert [r["epoch"] for r in _rows(out)] == ["1"]
    # A log row written after the last checkpoint (a crash in between) is cut on resume.
    with open(out / "metrics.csv", "a") as f:
        f.write(",".join(["2"] + ["0"] * 10) + "\n")
    train(_cfg(tiny, out, epochs=2), resume=True)
    assert [r["epoch"] for r in _rows(out)] == ["1", "2"]
    # A stop after last.pt and before the log's row: the resume writes that row back.
    log = (out / "metrics.csv").read_text().splitlines()
    (out / "metrics.csv").write_text("\n".join(log[:-1]) + "\n")
    train(_cfg(tiny, out, epochs=3), resume=True)
    rows = _rows(out)
    assert [r["epoch"] for r in rows] == ["1", "2", "3"]
    assert rows[1]["val_loss"] == log[-1].split(",")[CSV_FIELDS.index("val_loss")]
    # A log or a checkpoint that is not one: the file named, and what is wrong with it.
    (out / "metrics.csv").write_text((out / "metrics.csv").read_text() + "x\n")
    with pytest.raises(TrainError, match=r"metrics\.csv, line 5: no epoch number \('x'\)"):
        train(_cfg(tiny, out, epochs=4), resume=True)
    state = torch.load(out / "last.pt", weights_only=True)
    del state["rng"]["generator"], state["optimizer"]
    torch.save(state, out / "last.pt")
    with pytest.raises(
        TrainError,
        match=r"last\.pt is not a complete checkpoint: it has no optimizer, rng\.generator",
    ):
        train(_cfg(tiny, out, epochs=4), resume=True)
    (out / "last.pt").write_bytes(b"broken")
    argv = ["--config", str(tmp_path / "c.yaml"), "--resume"]
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(_cfg(tiny, out, epochs=3).model_dump()))
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("train: error: cannot read checkpoint")


def test_a_run_starts_from_another_runs_weights(tiny, tmp_path, capsys):
    first = tmp_path / "first"
    train(_cfg(tiny, first, epochs=2))
    before = torch.load(first / "last.pt", weights_only=True)["model"]
    # Fine-tuning: epoch 1 of a new run, whose first step starts from those weights, so
    # its loss before training (one step at lr ~0) is the first run's, not a fresh net's.
    tuned = tmp_path / "tuned"
    train(_cfg(tiny, tuned, epochs=1, lr=1e-9), init=first / "last.pt")
    after = torch.load(tuned / "last.pt", weights_only=True)
    assert after["epoch"] == 0 and [r["epoch"] for r in _rows(tuned)] == ["1"]
    assert all(
        torch.allclose(before[k].float(), after["model"][k].float(), atol=1e-6) for k in before
    )
    # From a network with a visibility head: the head is left out (training changes the
    # features it reads), the rest is loaded.
    from models.corner_net import fast_net
    from train.visibility import with_head, write_checkpoint

    base = fast_net(8)
    base.load_state_dict(before)
    model = with_head(base, "fast", 8, np.ones((4, 8)), np.zeros(4), threshold=0.0)
    write_checkpoint(first / "last.pt", model, {"recall": 0.9}, tmp_path / "head.pt")
    capsys.readouterr()
    train(_cfg(tiny, tmp_path / "from_head", epochs=1, lr=1e-9), init=tmp_path / "head.pt")
    assert "visibility head is left out" in capsys.readouterr().out
    again = torch.load(tmp_path / "from_head" / "last.pt", weights_only=True)["model"]
    assert set(again) == set(before)
    assert all(torch.allclose(before[k].float(), again[k].float(), atol=1e-6) for k in before)
    fresh = tmp_path / "fresh"
    train(_cfg(tiny, fresh, epochs=1, lr=1e-9))
    assert float(_rows(tuned)[0]["val_loss"]) < float(_rows(fresh)[0]["val_loss"])
    # Another network, or both --init and --resume, are refused with the reason.
    with pytest.raises(TrainError, match="holds model"):
        train(
            _cfg(tiny, tmp_path / "w", model={"name": "fast", "width": 12}), init=first / "last.pt"
        )
    with pytest.raises(TrainError, match="--init"):
        train(_cfg(tiny, tuned, epochs=2), resume=True, init=first / "last.pt")


@pytest.mark.parametrize(
    "grown_model, said, holds, refused",
    [
        (
            {"name": "fast", "width": 8, "stacks": 2},
            "the 1 added start closed",
            lambda model, config: len(model.stacks) == 1 and config["model"]["stacks"] == 2,
            r"holds model.*'stacks': 2",
        ),
        (
            {"name": "fast", "width": 8, "context": True},
            "the one added starts closed",
            lambda model, config: (
                model.hourglass.context is not None and config["model"]["context"] is True
            ),
            r"holds model.*'context': True",
        ),
    ],
    ids=["a stack more", "attention"],
)
def test_a_grown_run_starts_from_the_network_it_grows(
    tiny, tmp_path, capsys, grown_model, said, holds, refused
):
    from models.checkpoint import load_checkpoint

    first = tmp_path / "first"
    train(_cfg(tiny, first, epochs=1))
    grown = tmp_path / "grown"
    capsys.readouterr()
    train(_cfg(tiny, grown, model=grown_model, epochs=1, lr=1e-9), init=first / "last.pt")
    assert said in capsys.readouterr().out
    # The gate barely moved (lr ~0), so the grown run's loss before training is the
    # first run's after it: the same network.
    assert float(_rows(grown)[0]["val_loss"]) == pytest.approx(
        float(_rows(first)[0]["val_loss"]), rel=1e-4
    )
    assert holds(*load_checkpoint(grown / "last.pt"))
    # Back to the network without what was added: refused, both named.
    with pytest.raises(TrainError, match=refused):
        train(_cfg(tiny, tmp_path / "shrunk", epochs=1), init=grown / "last.pt")


def test_a_network_is_not_widened_and_given_attention_at_once(tiny, tmp_path):
    first = tmp_path / "first"
    train(_cfg(tiny, first, epochs=1))
    with pytest.raises(TrainError, match="cannot be widened with the bottleneck's attention"):
        train(
            _cfg(tiny, tmp_path / "w", model={"name": "fast", "width": 16, "context": True}),
            init=first / "last.pt",
        )


def test_a_run_twice_as_wide_starts_from_the_network_it_widens(tiny, tmp_path, capsys):
    first = tmp_path / "first"
    train(_cfg(tiny, first, epochs=1))
    wide = tmp_path / "wide"
    capsys.readouterr()
    train(
        _cfg(tiny, wide, model={"name": "fast", "width": 16}, epochs=1, lr=1e-9),
        init=first / "last.pt",
    )
    assert "widened to 16" in capsys.readouterr().out
    # The validation loss after an epoch at lr ~0 is the narrow run's after its epoch.
    assert float(_rows(wide)[0]["val_loss"]) == pytest.approx(
        float(_rows(first)[0]["val_loss"]), rel=1e-4
    )
    # Half the width is not narrowed back; a width that does not map names its module.
    with pytest.raises(TrainError, match="holds model"):
        train(_cfg(tiny, tmp_path / "narrowed", epochs=1), init=wide / "last.pt")
    w12 = tmp_path / "w12"
    train(_cfg(tiny, w12, model={"name": "fast", "width": 12}, epochs=1))
    with pytest.raises(TrainError, match=r"cannot be widened to width 24 \(stem.0.0: 6 channels"):
        train(
            _cfg(tiny, tmp_path / "w24", model={"name": "fast", "width": 24}), init=w12 / "last.pt"
        )


def test_a_training_set_is_rendered_with_its_overrides(tmp_path):
    from train.config import DataSource
    from train.train import prepare_data

    overrides = ["unit.empty_fraction=1.0"]
    spec = {"path": str(tmp_path / "empty"), "synth": {"n": 2, "seed": 4, "overrides": overrides}}
    data = prepare_data(DataSource.model_validate(spec))
    assert len(data) == 2 and not data.has_unit.any()  # every image drawn empty


def test_a_fixed_seed_gives_a_repeatable_run(tiny, tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    train(_cfg(tiny, a, epochs=1))
    train(_cfg(tiny, b, epochs=1))
    wa = torch.load(a / "last.pt", weights_only=False)["model"]
    wb = torch.load(b / "last.pt", weights_only=False)["model"]
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


def test_the_paper_network_trains(tiny, tmp_path):
    cfg = _cfg(tiny, tmp_path / "paper", epochs=2, model={"name": "paper", "width": 8})
    train(cfg)
    rows = _rows(tmp_path / "paper")
    assert float(rows[-1]["val_loss"]) < float(rows[0]["val_loss"])


def test_config_errors_and_overrides(tmp_path, capsys):
    cfg = load_train_config(CONFIG_DIR / "train.yaml", ["optim.epochs=3", "run.out=/tmp/x"])
    assert cfg.optim.epochs == 3 and cfg.run.out == "/tmp/x"
    with pytest.raises(ConfigError, match=r"optim\.epochz: unknown key"):
        load_train_config(CONFIG_DIR / "train.yaml", ["optim.epochz=3"])
    with pytest.raises(ConfigError, match=r"optim\.lr"):
        load_train_config(CONFIG_DIR / "train.yaml", ["optim.lr=fast"])
    with pytest.raises(
        ConfigError, match=r"target\.positives 'around' needs a network with offsets"
    ):
        load_train_config(CONFIG_DIR / "train.yaml", ["model.name=paper"])
    cfg = load_train_config(
        CONFIG_DIR / "train.yaml", ["model.name=paper", "target.positives=nearest"]
    )
    assert cfg.target.positives == "nearest"
    with pytest.raises(ConfigError, match=r"target\.hidden"):
        load_train_config(CONFIG_DIR / "train.yaml", ["target.hidden=ignore"])
    assert load_train_config(CONFIG_DIR / "train.yaml", ["target.hidden=spared"]).target.hidden == (
        "spared"
    )
    assert (
        main(
            [
                "--config",
                str(CONFIG_DIR / "train.yaml"),
                "--resume",
                f"run.out={tmp_path / 'none'}",
                "data.train=[{path: /nonexistent}]",
            ]
        )
        == 2
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("train: error:")


def test_eval_reports_the_issue_keys_and_draws_the_worst(tiny, tmp_path, capsys):
    import json
    import shutil

    from mixline.cli import main as mixline

    out = tmp_path / "run"
    train(_cfg(tiny, out, epochs=1))
    capsys.readouterr()  # the run's own log
    report, gallery = tmp_path / "eval.json", tmp_path / "worst.png"
    assert (
        mixline(
            [
                "eval",
                "--model",
                str(out / "last.pt"),
                "--data",
                str(tiny),
                "--json",
                str(report),
                "--gallery",
                str(gallery),
            ]
        )
        == 0
    )
    result = json.loads(report.read_text())
    assert result == json.loads(capsys.readouterr().out)
    for key in (
        "n_images",
        "pckm",
        "ap",
        "median_error_px",
        "miss_rate",
        "false_positive_rate",
        "ms_per_image",
    ):
        assert key in result
    assert set(result["pckm"]) == {"0.005", "0.01", "0.02", "0.05"}
    assert result["n_images"] == 4 and gallery.stat().st_size > 0
    # The same network exported to ONNX predicts the same in onnxruntime: compare the
    # decoded positions and scores (they exist even where nothing passes 0.8).
    from train.data import CocoCorners
    from train.evaluate import evaluate, load_runner

    onnx_file = tmp_path / "m.onnx"
    assert mixline(["export", "--checkpoint", str(out / "last.pt"), "--out", str(onnx_file)]) == 0
    capsys.readouterr()
    data = CocoCorners(tiny)
    a = evaluate(load_runner(out / "last.pt"), data)
    b = evaluate(load_runner(onnx_file), data)
    np.testing.assert_allclose(b["pred_uv"], a["pred_uv"], atol=1e-3)
    np.testing.assert_allclose(b["score"], a["score"], atol=1e-5)
    assert mixline(["eval", "--model", str(onnx_file), "--data", str(tiny)]) == 0
    assert json.loads(capsys.readouterr().out)["n_images"] == 4
    # Four views: the same through the CLI and with either runner (inference.rotations).
    from inference.rotations import RotationEnsemble

    assert mixline(["eval", "--model", str(onnx_file), "--data", str(tiny), "--views", "4"]) == 0
    four = json.loads(capsys.readouterr().out)
    assert four["views"] == 4 and four["n_images"] == 4
    assert four["complete_tau"] is None and four["images_completed"] == 0
    assert mixline(["eval", "--model", str(onnx_file), "--data", str(tiny), "--complete"]) == 0
    completed = json.loads(capsys.readouterr().out)
    assert completed["complete_tau"] == 0.012 and 0 <= completed["images_completed"] <= 4
    # The images must be the guidance camera's field, at some scale, for the parallelogram.
    small = tmp_path / "small"
    shutil.copytree(tiny, small)
    coco = json.loads((small / "annotations.json").read_text())
    for image in coco["images"]:
        image["width"], image["height"] = 648, 400  # not 4:3
    (small / "annotations.json").write_text(json.dumps(coco))
    assert mixline(["eval", "--model", str(onnx_file), "--data", str(small)]) == 0
    capsys.readouterr()
    assert mixline(["eval", "--model", str(onnx_file), "--data", str(small), "--complete"]) == 2
    err = capsys.readouterr().err
    assert "not the guidance camera's" in err and "--complete" in err
    # Two sets: each, and pooled (the same set twice: the same figures, twice the images).
    assert mixline(["eval", "--model", str(onnx_file), "--data", str(tiny), str(tiny)]) == 0
    two = json.loads(capsys.readouterr().out)
    assert [s["n_images"] for s in two["sets"]] == [4, 4] and two["pooled"]["n_images"] == 8
    assert two["pooled"]["pckm"] == two["sets"][0]["pckm"]
    argv = ["eval", "--model", str(onnx_file), "--data", str(tiny), str(tiny), "--gallery", "g.png"]
    assert mixline(argv) == 2
    assert "--gallery draws one set" in capsys.readouterr().err
    c = evaluate(RotationEnsemble(load_runner(out / "last.pt"), 4), data)
    d = evaluate(RotationEnsemble(load_runner(onnx_file), 4), data)
    np.testing.assert_allclose(d["pred_uv"], c["pred_uv"], atol=1e-3)
    np.testing.assert_allclose(d["score"], c["score"], atol=1e-5)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    assert mixline(["eval", "--model", str(bad), "--data", str(tiny)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mixline: error:")


def test_data_parallel_run_matches_one_process(tiny, tmp_path):
    """torchrun --nproc_per_node=2 (gloo) trains to the weights of one process, up to
    floating-point noise: same batches, same augmentation, the batch's loss."""
    import subprocess
    import sys
    from pathlib import Path

    import yaml

    one, two = tmp_path / "one", tmp_path / "two"
    cfg = _cfg(tiny, one, epochs=1)
    train(cfg)
    config = tmp_path / "train.yaml"
    data = cfg.model_dump()
    data["run"]["out"] = str(two)
    config.write_text(yaml.safe_dump(data))
    script = Path(__file__).resolve().parent.parent / "train" / "train.py"
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--nproc_per_node=2",
            f"--master_port={_free_port()}",
            str(script),
            "--config",
            str(config),
            "run.threads=1",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stderr  # all of it: a process's own error comes first
    wa = torch.load(one / "last.pt", weights_only=False)["model"]
    wb = torch.load(two / "last.pt", weights_only=False)["model"]
    # Adam divides each update by the gradient's own size, so where a gradient is near
    # zero its rounding noise can move that weight by up to lr (3e-3) a step. Almost
    # all weights agree to rounding; another batch split or loss would move them all.
    diff = torch.cat([(wb[k] - wa[k]).abs().flatten() for k in wa if wa[k].is_floating_point()])
    assert diff.median() < 1e-6 and diff.max() < 2e-3 and (diff > 1e-5).float().mean() < 0.1
    ra, rb = _rows(one)[0], _rows(two)[0]
    assert float(rb["train_loss"]) == pytest.approx(float(ra["train_loss"]), rel=1e-4)
