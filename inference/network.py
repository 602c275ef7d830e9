"""The corner network as an ONNX file: export from a checkpoint, run in onnxruntime.

The exported graph takes ``image`` (B, 1, H, W) float32 grey in [0, 1], H and W
multiples of 16 (zero-padded, see models.corner_net.pad_to), with the batch, height and
width dynamic, and returns ``heatmaps`` (B, 4, H / s, W / s), for a network with an
offset head ``offsets`` (B, 8, H / s, W / s), and for one with a visibility head
``visibility`` (B, 4, H / s, W / s) (models.corner_net). The file's metadata records the stride,
the network's name and the corner order, so that a runner needs nothing else.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from mixline.fileio import atomic_write_bytes
from models.corner_net import MULTIPLE, CornerNet

CORNER_ORDER = "TL,TR,BR,BL"


class ExportError(ValueError):
    """The export failed or its result disagrees with PyTorch."""


class ExportWrapper(nn.Module):
    """A CornerNet with tensor outputs in a fixed order (ONNX has no dicts)."""

    def __init__(self, model: CornerNet) -> None:
        super().__init__()
        self.model = model

    def forward(self, image: torch.Tensor) -> tuple[torch.Tensor, ...]:
        out = self.model.forward_head(self.model.forward_features(image))
        return tuple(out[name] for name in output_names(self.model))


def output_names(model: CornerNet) -> list[str]:
    """The exported graph's outputs: heatmaps, then offsets and visibility where the
    network has those heads."""
    names = ["heatmaps"]
    names += ["offsets"] if model.offset is not None else []
    names += ["visibility"] if model.visibility is not None else []
    return names


def export_onnx(
    model: CornerNet,
    path: Path | str,
    size_hw: tuple[int, int],
    name: str,
    sigma_cells: float | None = None,
    check=None,
) -> Path:
    """Write ``model`` to ``path``, traced at size_hw = (H, W) pixels, multiples of 16;
    returns the path. sigma_cells: the training targets' width, recorded for decoding a
    network without offsets. check: called with the written file before it takes the
    name ``path``; if it raises, ``path`` is left as it was. Nothing half-written stays."""
    import onnx

    h, w = size_hw
    if h % MULTIPLE or w % MULTIPLE or h <= 0 or w <= 0:
        raise ExportError(f"export size {w}x{h} must be positive multiples of {MULTIPLE}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}.onnx")
    names = output_names(model)
    axes = {"image": {0: "batch", 2: "height", 3: "width"}}
    axes |= {n: {0: "batch", 2: "rows", 3: "cols"} for n in names}
    model = model.eval()
    try:
        with warnings.catch_warnings():
            # The TorchScript exporter: our graph has no control flow to lose, and the
            # torch.export path needs onnxscript, which the field machines do not carry.
            warnings.simplefilter("ignore")
            torch.onnx.export(
                ExportWrapper(model),
                (torch.zeros(1, 1, h, w),),
                str(tmp),
                input_names=["image"],
                output_names=names,
                dynamic_axes=axes,
                opset_version=17,
                dynamo=False,
            )
        graph = onnx.load(str(tmp))
        meta = {"mixline.stride": str(model.stride), "mixline.model": name}
        meta |= {"mixline.corners": CORNER_ORDER, "mixline.export_hw": f"{h},{w}"}
        if sigma_cells is not None:
            meta["mixline.sigma_cells"] = repr(float(sigma_cells))
        onnx.helper.set_model_props(graph, meta)
        atomic_write_bytes(tmp, graph.SerializeToString())
        if check is not None:
            check(tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


class OnnxNetwork:
    """An exported corner network in onnxruntime: images (B, 1, H, W) -> outputs.

    Called like the PyTorch network: returns {"heatmaps", "offsets" (or None),
    "visibility" (or None), "stride"} as numpy arrays. ``threads``: onnxruntime's
    intra-op threads (0: its default).
    """

    def __init__(self, path: Path | str, threads: int = 0) -> None:
        import onnxruntime as ort

        path = Path(path)
        if not path.is_file():
            raise ExportError(f"no ONNX file {path}")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        # Idle threads sleep instead of spinning: the pose and target stages that follow
        # each run need the same cores.
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        opts.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own types for a bad file
            raise ExportError(f"{path} is not an ONNX model ({type(exc).__name__})") from None
        meta = self.session.get_modelmeta().custom_metadata_map
        if "mixline.stride" not in meta or meta.get("mixline.corners") != CORNER_ORDER:
            raise ExportError(f"{path} is not a mixline corner network (no mixline metadata)")
        self.stride = int(meta["mixline.stride"])
        self.name = meta.get("mixline.model", "?")
        sigma = meta.get("mixline.sigma_cells")
        self.sigma_cells = float(sigma) if sigma is not None else None
        self.outputs = [o.name for o in self.session.get_outputs()]

    def __call__(self, images: np.ndarray) -> dict:
        """images (B, 1, H, W) float32 (or anything numpy turns into that)."""
        x = np.ascontiguousarray(np.asarray(images, np.float32))
        if x.ndim != 4 or x.shape[1] != 1 or x.shape[2] % MULTIPLE or x.shape[3] % MULTIPLE:
            raise ValueError(
                f"image must be (B, 1, H, W), H and W multiples of {MULTIPLE}; got {x.shape}"
            )
        got = dict(zip(self.outputs, self.session.run(self.outputs, {"image": x}), strict=True))
        return {
            "heatmaps": got["heatmaps"],
            "offsets": got.get("offsets"),
            "visibility": got.get("visibility"),
            "stride": self.stride,
        }

    def eval(self):  # evaluate() calls model.eval()
        return self


def largest_difference(model: CornerNet, net: OnnxNetwork, images: torch.Tensor) -> float:
    """Largest absolute difference between PyTorch's and onnxruntime's outputs."""
    with torch.no_grad():
        ref = model.eval()(images)
    got = net(images.numpy())
    names = [n for n in ("heatmaps", "offsets", "visibility") if ref[n] is not None]
    return max(float(np.max(np.abs(got[n] - ref[n].numpy()))) for n in names)


#: Largest difference from PyTorch an export may show (issue 5: below 1e-4).
EXPORT_TOLERANCE = 1e-4
#: The size an export is traced at: the guidance camera's working resolution (648 x 486),
#: zero-padded to multiples of 16. The graph accepts any multiple of 16.
TRACE_HW = (496, 656)


def export_checked(checkpoint: Path | str, out: Path | str, seed: int = 0) -> dict:
    """Export a checkpoint, run the file in onnxruntime on random images (two batch sizes,
    two image sizes) and compare with PyTorch. Returns the figures; ExportError, with
    ``out`` left as it was, if the difference reaches EXPORT_TOLERANCE."""
    from models.checkpoint import load_checkpoint

    model, config = load_checkpoint(checkpoint)
    name = config["model"]["name"]
    sigma = config.get("target", {}).get("sigma_cells")
    gen = torch.Generator().manual_seed(seed)
    shapes = [(2, 1, *TRACE_HW), (1, 1, TRACE_HW[0] - 16, TRACE_HW[1] - 32)]
    found = {}

    def check(path: Path) -> None:
        net = OnnxNetwork(path)
        found["outputs"] = net.outputs
        diff = max(largest_difference(model, net, torch.rand(s, generator=gen)) for s in shapes)
        found["diff"] = diff
        if not diff < EXPORT_TOLERANCE:
            raise ExportError(
                f"onnxruntime differs from PyTorch by {diff:.2e} (limit {EXPORT_TOLERANCE:g}): "
                f"{out} not written"
            )

    path = export_onnx(model, out, TRACE_HW, name, sigma, check=check)
    return {
        "onnx": str(path),
        "model": name,
        "stride": model.stride,
        "outputs": found["outputs"],
        "max_abs_difference": found["diff"],
        "checked_shapes": [list(s) for s in shapes],
        "bytes": path.stat().st_size,
    }


def quantize_int8(onnx_in: Path | str, onnx_out: Path | str, calibration: list[np.ndarray]) -> Path:
    """onnxruntime's static INT8 quantization (QDQ, per-channel weights, activations
    calibrated by min/max on ``calibration``: (1, 1, H, W) float32 images, padded to
    multiples of 16). The mixline metadata is kept; the file is written atomically."""
    import onnx
    from onnxruntime.quantization import (
        CalibrationDataReader,
        QuantFormat,
        QuantType,
        quantize_static,
    )

    if not calibration:
        raise ExportError("INT8 quantization needs calibration images")

    class Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self.items = iter(calibration)

        def get_next(self) -> dict | None:
            x = next(self.items, None)
            return None if x is None else {"image": np.ascontiguousarray(x, np.float32)}

    onnx_out = Path(onnx_out)
    tmp = onnx_out.with_name(f".{onnx_out.name}.tmp-{os.getpid()}.onnx")
    try:
        quantize_static(
            str(onnx_in),
            str(tmp),
            Reader(),
            quant_format=QuantFormat.QDQ,
            activation_type=QuantType.QUInt8,
            weight_type=QuantType.QInt8,
            per_channel=True,
        )
        graph = onnx.load(str(tmp))
        meta = {p.key: p.value for p in onnx.load(str(onnx_in)).metadata_props}
        onnx.helper.set_model_props(graph, meta | {"mixline.quantized": "int8"})
        atomic_write_bytes(onnx_out, graph.SerializeToString())
    finally:
        tmp.unlink(missing_ok=True)
    return onnx_out
