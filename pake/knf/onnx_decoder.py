"""The KNF decode as the system env runs it: the decode graph in ONNX Runtime.

The system env decodes one row per env every LLC step (100 Hz), 16–64 rows at a time. At that
batch the local flow is ≈ 300 small operators (12 couplings × 2 coefficient nets × 4 layers),
and torch's per-operator dispatch costs more than their arithmetic. ONNX Runtime runs the same
graph, the one ``pake export`` deploys, in a fraction of the time (``pake bench knf`` measures the
two side by side) and agrees with :meth:`Knf.decode` to ≈ 1e-6 (tests/test_knf_onnx.py). The graph
is traced in memory from the loaded KNF, so an artifact stays a safetensors file and nothing new
is stored or loaded.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from torch import nn

from pake.knf.decode import Knf
from pake.knf.normalize import POSE_DIM
from pake.onnx_graph import graph_bytes, session

# (z, poses, clear) → float64 references: what the system env calls, whichever runs the decode.
Decoder = Callable[[np.ndarray, np.ndarray, bool], np.ndarray]


class KnfDecoderGraph(nn.Module):
    """The KNF decode of latents and EE targets into clamped partial references (:meth:`Knf.decode_rows`)."""

    def __init__(self, knf: Knf):
        super().__init__()
        self.knf, self.flow = knf, knf.flow  # the flow registered, so that its weights are the graph's

    def forward(self, latent: torch.Tensor, ee_target: torch.Tensor) -> torch.Tensor:
        return self.knf.decode_rows(latent, ee_target)

    @staticmethod
    def io(knf: Knf) -> tuple[dict[str, int], dict[str, int]]:
        """The graph's named inputs and outputs (name → row width)."""
        return {"latent": knf.latent_dim, "ee_target": POSE_DIM}, {"reference": knf.ref_dim}


class OnnxDecoder:
    """``knf.decode(z, pose, clear=...)`` on NumPy rows (clamped to the limits, as the system env
    needs it), with the decode itself in ONNX Runtime on one thread."""

    def __init__(self, knf: Knf):
        self.knf = knf
        inputs, outputs = KnfDecoderGraph.io(knf)
        self._session = session(graph_bytes(KnfDecoderGraph(knf), inputs, list(outputs)))

    def __call__(self, z: np.ndarray, poses: np.ndarray, clear: bool = False) -> np.ndarray:
        """Latents (N, latent) and EE poses (N, 7) in H → float64 partial references (N, 9);
        ``clear`` moves arm-in-body references out as :meth:`Knf.decode` does."""
        z32, p32 = np.ascontiguousarray(z, np.float32), np.ascontiguousarray(poses, np.float32)
        (q,) = self._session.run(None, {"latent": z32, "ee_target": p32})
        if clear:
            q = self.knf.clear(torch.from_numpy(q), torch.from_numpy(p32)).numpy()
        return q.astype(np.float64)


class TorchDecoder:
    """The same call on :meth:`Knf.decode` itself: the baseline that ``pake bench knf`` and
    ``pake bench hlc`` measure the ONNX decoder against, and the reference its tests compare with."""

    def __init__(self, knf: Knf):
        self.knf = knf

    def __call__(self, z: np.ndarray, poses: np.ndarray, clear: bool = False) -> np.ndarray:
        z_t, p_t = torch.as_tensor(z, dtype=torch.float32), torch.as_tensor(poses, dtype=torch.float32)
        with torch.no_grad():
            return self.knf.decode(z_t, p_t, clear=clear).double().numpy()
