"""ONNX export of the corner networks and running them in onnxruntime."""

import json

import numpy as np
import onnx
import pytest
import torch

from inference import network
from inference.network import ExportError, OnnxNetwork, export_checked, export_onnx
from mixline.cli import main as mixline
from models.checkpoint import load_checkpoint
from models.corner_net import fast_net, paper_net


def _checkpoint(path, name="fast", width=8, seed=0):
    torch.manual_seed(seed)
    model = {"fast": fast_net, "paper": paper_net}[name](width)
    config = {"model": {"name": name, "width": width}, "target": {"sigma_cells": 1.5}}
    torch.save({"model": model.state_dict(), "config": config}, path)
    return model.eval()


@pytest.mark.parametrize(
    "name, stacks, context",
    [("fast", 1, False), ("paper", 1, False), ("fast", 2, False), ("fast", 1, True)],
)
def test_onnx_runs_like_pytorch_at_any_batch_and_size(tmp_path, name, stacks, context):
    torch.manual_seed(1)
    model = (fast_net(8, stacks=stacks, context=context) if name == "fast" else paper_net(4)).eval()
    gated = [*model.stacks, *([model.hourglass.context] if context else [])]
    for block in gated:  # an open gate, so that the block shows in the outputs
        torch.nn.init.constant_(block.gate, 0.02)
    path = export_onnx(model, tmp_path / "m.onnx", (64, 96), name)
    net = OnnxNetwork(path, threads=1)
    assert net.stride == model.stride and net.name == name
    for shape in [(1, 1, 64, 96), (3, 1, 48, 128)]:  # traced at one, run at others
        x = torch.rand(shape)
        with torch.no_grad():
            ref = model(x)
        got = net(x.numpy())
        np.testing.assert_allclose(got["heatmaps"], ref["heatmaps"].numpy(), atol=1e-5)
        if name == "fast":
            np.testing.assert_allclose(got["offsets"], ref["offsets"].numpy(), atol=1e-5)
        else:
            assert got["offsets"] is None
    props = {p.key: p.value for p in onnx.load(str(path)).metadata_props}
    assert props["mixline.corners"] == "TL,TR,BR,BL"
    names = [i.name for i in onnx.load(str(path)).graph.input]
    assert names == ["image"]
    with pytest.raises(ValueError, match="multiples of 16"):
        net(np.zeros((1, 1, 60, 96), np.float32))


def test_export_checked_reports_the_difference_and_names_outputs(tmp_path):
    _checkpoint(tmp_path / "c.pt")
    out = export_checked(tmp_path / "c.pt", tmp_path / "sub" / "m.onnx")
    assert out["max_abs_difference"] < 1e-4
    assert out["outputs"] == ["heatmaps", "offsets"] and out["stride"] == 4
    assert OnnxNetwork(tmp_path / "sub" / "m.onnx").sigma_cells == 1.5
    assert not list((tmp_path / "sub").glob(".*tmp"))  # nothing half-written left


def test_an_export_that_disagrees_leaves_the_old_file(tmp_path, monkeypatch):
    _checkpoint(tmp_path / "c.pt")
    with pytest.raises(ExportError, match="not written"):
        monkeypatch.setattr(network, "largest_difference", lambda *a: 1e-3)
        export_checked(tmp_path / "c.pt", tmp_path / "m.onnx")
    assert not (tmp_path / "m.onnx").exists()
    monkeypatch.undo()
    export_checked(tmp_path / "c.pt", tmp_path / "m.onnx")
    before = (tmp_path / "m.onnx").read_bytes()
    _checkpoint(tmp_path / "c.pt", seed=5)  # other weights
    monkeypatch.setattr(network, "largest_difference", lambda *a: 1e-3)
    with pytest.raises(ExportError):
        export_checked(tmp_path / "c.pt", tmp_path / "m.onnx")
    assert (tmp_path / "m.onnx").read_bytes() == before  # the good file is still there
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.pt", "m.onnx"]


def test_export_cli_and_bad_files(tmp_path, capsys):
    _checkpoint(tmp_path / "c.pt")
    assert (
        mixline(
            ["export", "--checkpoint", str(tmp_path / "c.pt"), "--out", str(tmp_path / "m.onnx")]
        )
        == 0
    )
    assert json.loads(capsys.readouterr().out)["max_abs_difference"] < 1e-4
    (tmp_path / "bad.pt").write_bytes(b"no")
    (tmp_path / "bad.onnx").write_bytes(b"no")
    plain = onnx.load(str(tmp_path / "m.onnx"))
    del plain.metadata_props[:]
    onnx.save(plain, str(tmp_path / "plain.onnx"))
    for argv in (
        ["export", "--checkpoint", str(tmp_path / "bad.pt"), "--out", str(tmp_path / "x.onnx")],
        ["export", "--checkpoint", str(tmp_path / "none.pt"), "--out", str(tmp_path / "x.onnx")],
        ["eval", "--model", str(tmp_path / "bad.onnx"), "--data", str(tmp_path)],
        ["eval", "--model", str(tmp_path / "plain.onnx"), "--data", str(tmp_path)],
    ):
        assert mixline(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("mixline: error:"), argv


def test_a_visibility_head_is_exported_and_loaded_with_its_checkpoint(tmp_path):
    torch.manual_seed(3)
    model = fast_net(8, visibility=True).eval()
    config = {"model": {"name": "fast", "width": 8}, "target": {"sigma_cells": 1.0}}
    torch.save({"model": model.state_dict(), "config": config}, tmp_path / "c.pt")
    loaded, _ = load_checkpoint(tmp_path / "c.pt")
    assert loaded.visibility is not None
    x = torch.rand(1, 1, 64, 96)
    with torch.no_grad():
        np.testing.assert_array_equal(loaded(x)["visibility"], model(x)["visibility"])
    out = export_checked(tmp_path / "c.pt", tmp_path / "m.onnx")
    assert out["outputs"] == ["heatmaps", "offsets", "visibility"]
    got = OnnxNetwork(tmp_path / "m.onnx")(x.numpy())
    with torch.no_grad():
        ref = model(x)
    np.testing.assert_allclose(got["visibility"], ref["visibility"].numpy(), atol=1e-5)
    np.testing.assert_allclose(got["heatmaps"], ref["heatmaps"].numpy(), atol=1e-5)
    plain = OnnxNetwork(export_onnx(fast_net(8), tmp_path / "n.onnx", (64, 96), "fast"))
    assert plain(x.numpy())["visibility"] is None  # a network without a head


def test_int8_quantization_keeps_the_metadata_and_stays_close(tmp_path):
    from inference.network import quantize_int8

    model = _checkpoint(tmp_path / "c.pt")
    fp32 = export_onnx(model, tmp_path / "m.onnx", (64, 96), "fast", 1.5)
    rng = np.random.default_rng(0)
    calib = [rng.random((1, 1, 64, 96), np.float32) for _ in range(8)]
    int8 = OnnxNetwork(quantize_int8(fp32, tmp_path / "m8.onnx", calib))
    assert int8.stride == 4 and int8.sigma_cells == 1.5
    x = calib[0]
    a, b = OnnxNetwork(fp32)(x), int8(x)
    assert np.abs(a["heatmaps"] - b["heatmaps"]).max() < 0.05
    with pytest.raises(ExportError, match="calibration"):
        quantize_int8(fp32, tmp_path / "x.onnx", [])
