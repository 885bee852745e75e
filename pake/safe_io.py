"""Tensors and JSON in one safetensors file: what every saved model and checkpoint is made of.

``torch.load`` (without ``weights_only``) and pickle run code from the file they read; a
safetensors file is a JSON header and raw tensor bytes, so reading one runs nothing. A bundle
is such a file whose header also carries a JSON document (``metadata["pake"]``) for everything
that is not a tensor: hyperparameters, counters, normaliser settings, the optimiser's groups.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors import safe_open
from safetensors.torch import save_file

from pake.artifacts.atomic import atomic_path
from pake.errors import PakeError

META_KEY = "pake"


def save_bundle(path: Path, tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> None:
    """Write ``tensors`` and ``meta`` to ``path`` atomically (a crash leaves the old file)."""
    contiguous = {k: v.detach().cpu().contiguous() for k, v in tensors.items()}
    with atomic_path(path) as tmp:
        save_file(contiguous, str(tmp), metadata={META_KEY: json.dumps(meta)})


def load_bundle(path: Path, what: str) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """The tensors and the JSON document of a bundle; ``what`` names it in a one-line error."""
    try:
        with safe_open(str(path), framework="pt", device="cpu") as f:
            tensors = {k: f.get_tensor(k) for k in f.keys()}
            header = f.metadata() or {}
        meta = json.loads(header.get(META_KEY, "{}"))
    except FileNotFoundError:
        raise PakeError(f"{what}: {path} not found") from None
    except Exception as exc:  # noqa: BLE001 — any unreadable file is one user-facing error
        raise PakeError(f"{what}: cannot read {path.name} ({type(exc).__name__}: {exc})") from None
    if not isinstance(meta, dict):
        raise PakeError(f"{what}: {path.name} carries no pake header")
    return tensors, meta


def flatten_optimizer(state_dict: dict, prefix: str) -> tuple[dict[str, torch.Tensor], dict]:
    """A torch optimiser state dict as tensors (``<prefix><param>.<name>``) and JSON-able groups."""
    tensors = {}
    for index, entry in state_dict["state"].items():
        for name, value in entry.items():
            tensors[f"{prefix}{index}.{name}"] = torch.as_tensor(value)
    groups = [{k: (list(v) if isinstance(v, tuple) else v) for k, v in g.items()} for g in state_dict["param_groups"]]
    return tensors, {"param_groups": groups}


def unflatten_optimizer(tensors: dict[str, torch.Tensor], meta: dict, prefix: str) -> dict:
    """The inverse of :func:`flatten_optimizer` (``tensors`` may hold other keys too)."""
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in tensors.items():
        if key.startswith(prefix):
            index, name = key[len(prefix) :].split(".", 1)
            state.setdefault(int(index), {})[name] = value
    groups = [{k: (tuple(v) if k == "betas" else v) for k, v in g.items()} for g in meta["param_groups"]]
    return {"state": state, "param_groups": groups}
