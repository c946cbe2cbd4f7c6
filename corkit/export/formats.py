"""The two file formats: ONNX (onnxruntime on the robot, no torch) and TorchScript (libtorch).

Each has a writer (the module and its metadata into one file), a runner (the file's actions
for a batch of observations, used to verify the file before it is renamed into place) and a
metadata reader. The metadata is a flat ``str → str`` table (numbers and lists JSON-encoded):
in ONNX the model's ``metadata_props``, in TorchScript the extra file ``corkit.json``.

ONNX uses torch's TorchScript-based exporter (``dynamo=False``, opset 17): the policy is a
fixed feed-forward graph, and the newer torch.export path needs onnxscript, which corkit does
not depend on. The batch axis is dynamic.
"""

from __future__ import annotations

import io
import json
import warnings
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from corkit.errors import CorkitError

INPUT, OUTPUT = "obs", "action"
OPSET = 17
TORCHSCRIPT_META = "corkit.json"


def require_onnx():
    try:
        import onnx
        import onnxruntime
    except ImportError:
        raise CorkitError("ONNX export needs onnx and onnxruntime; install them with "
                          "pip install -e '.[export]' (or use --format torchscript)") from None
    return onnx, onnxruntime


def _write_file(path: Path, data: bytes) -> None:
    # Both formats are serialised in memory (a policy is small) and written here by Python:
    # torch's C++ writers abort the process or raise a bare RuntimeError when the disk fills,
    # where a Python write raises the OSError (ENOSPC) the CLI turns into one line.
    with open(path, "wb") as fh:
        fh.write(data)


# ----------------------------------------------------------------------------- ONNX
def write_onnx(module: torch.nn.Module, path: Path, obs_dim: int, metadata: dict[str, str]) -> None:
    onnx, _ = require_onnx()
    example = torch.zeros(2, int(obs_dim), dtype=torch.float32)
    with warnings.catch_warnings():  # the deprecation notice of the TorchScript-based exporter
        warnings.simplefilter("ignore")
        buffer = io.BytesIO()
        torch.onnx.export(module, (example,), buffer, dynamo=False, opset_version=OPSET,
                          input_names=[INPUT], output_names=[OUTPUT],
                          dynamic_axes={INPUT: {0: "batch"}, OUTPUT: {0: "batch"}}, do_constant_folding=True)
    model = onnx.load_from_string(buffer.getvalue())
    del model.metadata_props[:]
    for key, value in metadata.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    model.producer_name = "corkit"
    onnx.checker.check_model(model)
    _write_file(path, model.SerializeToString())


def run_onnx(path: Path) -> Callable[[np.ndarray], np.ndarray]:
    _, ort = require_onnx()
    options = ort.SessionOptions()
    options.intra_op_num_threads = options.inter_op_num_threads = 1
    session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    return lambda obs: session.run([OUTPUT], {INPUT: np.asarray(obs, np.float32)})[0]


def onnx_metadata(path: Path) -> dict[str, str]:
    _, ort = require_onnx()
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    return dict(session.get_modelmeta().custom_metadata_map)


# ----------------------------------------------------------------------------- TorchScript
def write_torchscript(module: torch.nn.Module, path: Path, obs_dim: int, metadata: dict[str, str]) -> None:
    # traced, not scripted: the graph has no branches (the stages were chosen when it was
    # built), and tracing does not compile the policies' other methods and module globals;
    # run_export checks the file on a batch of another size than the example's
    example = torch.zeros(2, int(obs_dim), dtype=torch.float32)
    with warnings.catch_warnings():  # torch.jit's deprecation notices
        warnings.simplefilter("ignore")
        with torch.no_grad():
            traced = torch.jit.trace(module, (example,), check_trace=False)
        buffer = io.BytesIO()
        torch.jit.save(traced, buffer, _extra_files={TORCHSCRIPT_META: json.dumps(metadata, sort_keys=True)})
    _write_file(path, buffer.getvalue())


def _load_torchscript(path: Path, extra: dict[str, str] | None = None):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return torch.jit.load(str(path), map_location="cpu", _extra_files=extra if extra is not None else {})


def run_torchscript(path: Path) -> Callable[[np.ndarray], np.ndarray]:
    module = _load_torchscript(path)

    @torch.no_grad()
    def run(obs: np.ndarray) -> np.ndarray:
        return module(torch.from_numpy(np.asarray(obs, np.float32))).numpy()

    return run


def torchscript_metadata(path: Path) -> dict[str, str]:
    extra = {TORCHSCRIPT_META: ""}
    _load_torchscript(path, extra)
    raw = extra[TORCHSCRIPT_META]
    return json.loads(raw.decode() if isinstance(raw, bytes) else raw) if raw else {}


FORMATS: dict[str, dict[str, Callable]] = {
    "onnx": {"write": write_onnx, "run": run_onnx, "metadata": onnx_metadata},
    "torchscript": {"write": write_torchscript, "run": run_torchscript, "metadata": torchscript_metadata},
}
SUFFIXES = {"onnx": ".onnx", "torchscript": ".pt"}
