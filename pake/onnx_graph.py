"""Torch modules as ONNX graphs, and ONNX Runtime sessions that run them: shared by
``pake export`` (pake/deploy/export.py, graphs written to files) and the system env's KNF decode
(pake/knf/onnx_decoder.py, a graph built in memory).

The TorchScript-based exporter (``dynamo=False``) is chosen on purpose: the graphs are fixed
MLPs and coupling flows, which it traces completely, and it needs no extra packages. An ONNX file
holds operators and weights, so loading one runs no Python code.
"""

from __future__ import annotations

import tempfile
import warnings
from pathlib import Path

import torch
from torch import nn

OPSET = 17  # every operator used here exists there; ONNX Runtime releases since 1.12 run it


def export_graph(module: nn.Module, inputs: dict[str, int], outputs: list[str], path: Path) -> None:
    """Trace ``module`` (named inputs → row width) into an ONNX file at ``path``, with a free
    batch dimension on every input and output."""
    examples = tuple(torch.zeros((1, n)) for n in inputs.values())
    module.eval()
    with torch.no_grad(), warnings.catch_warnings():
        # The normalisers' and limits' tensors become constants of the graph, as intended.
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        # The TorchScript-based exporter is deprecated upstream in favour of dynamo (see above).
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            module,
            examples,
            str(path),
            input_names=list(inputs),
            output_names=outputs,
            dynamic_axes={n: {0: "batch"} for n in [*inputs, *outputs]},
            opset_version=OPSET,
            do_constant_folding=True,
            dynamo=False,
        )


def graph_bytes(module: nn.Module, inputs: dict[str, int], outputs: list[str]) -> bytes:
    """:func:`export_graph` into memory (through a temporary file: the exporter's documented
    target is a path)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "graph.onnx"
        export_graph(module, inputs, outputs, path)
        return path.read_bytes()


def session(model: Path | bytes, threads: int = 1):
    """An ONNX Runtime session of a graph file or serialised graph on ``threads`` CPU threads, run
    sequentially (one control step at a time)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    src = model if isinstance(model, bytes) else str(model)
    return ort.InferenceSession(src, opts, providers=["CPUExecutionProvider"])
