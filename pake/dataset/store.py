"""Zarr v3 layout of a dataset artifact: ``data.zarr/{q,pose}`` chunked by shard.

``q`` (N, 9) float32 partial references and ``pose`` (N, 7) float32 EE poses in the heading
frame; the root attributes name columns, units, ranges and frame. ``shards/NNNNN.json`` marks a
finished shard (rows, file hashes, column statistics), which is what makes generation resumable.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import zarr

from pake.artifacts.atomic import write_atomic
from pake.artifacts.store import file_sha256
from pake.errors import PakeError

ZARR_DIR = "data.zarr"
SHARD_DIR = "shards"
POSE_COLUMNS = ("x", "y", "z", "qw", "qx", "qy", "qz")
POSE_UNITS = ("m", "m", "m", "1", "1", "1", "1")
REJECTION_KEY = "self_collision"  # shard stats and root attribute: the arm–body rejection's counts


@dataclass(frozen=True)
class ShardPlan:
    """Rows [start, stop) of every shard of an N-pair dataset."""

    n_pairs: int
    shard_size: int

    @property
    def n_shards(self) -> int:
        return -(-self.n_pairs // self.shard_size)

    def rows(self, shard: int) -> tuple[int, int]:
        start = shard * self.shard_size
        return start, min(start + self.shard_size, self.n_pairs)


def create_store(root: Path, plan: ShardPlan, attrs: dict) -> None:
    """Create the empty arrays (metadata only; chunks are written by shard workers)."""
    group = zarr.open_group(root / ZARR_DIR, mode="w", zarr_format=3, attributes=attrs)
    for name, width in (("q", len(attrs["q_columns"])), ("pose", len(POSE_COLUMNS))):
        group.create_array(
            name, shape=(plan.n_pairs, width), chunks=(plan.shard_size, width), dtype="float32", compressors=None
        )


def ensure_store(root: Path, plan: ShardPlan, attrs: dict) -> None:
    """Create the store unless it exists. Built aside and renamed, so cluster parts that start
    together never wipe each other's chunks (the loser of the rename just drops its copy)."""
    if (root / ZARR_DIR / "zarr.json").exists():
        return
    tmp = root / f".{ZARR_DIR}.{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    create_store(tmp, plan, attrs)
    try:
        (tmp / ZARR_DIR).rename(root / ZARR_DIR)
    except OSError:
        if not (root / ZARR_DIR / "zarr.json").exists():
            raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def chunk_files(group: zarr.Group, shard: int) -> list[str]:
    """Paths (relative to the artifact) of the chunk files that hold one shard."""
    return [f"{ZARR_DIR}/{name}/{_array(group, name).metadata.encode_chunk_key((shard, 0))}" for name in ("q", "pose")]


def _array(group: zarr.Group, name: str) -> zarr.Array:
    """The store's array ``name`` (zarr types a member as an array or a group); a group there is
    a ValueError, which :meth:`Dataset.open` reports as a store it cannot open."""
    found = group[name]
    if not isinstance(found, zarr.Array):
        raise ValueError(f"{name} is not an array")
    return found


def remove_stray_files(root: Path, chunks: set[str]) -> list[str]:
    """Delete every file in the store that is neither zarr metadata nor one of ``chunks`` (paths
    relative to the artifact), and return their paths. A writer killed mid-chunk leaves zarr's
    temporary ``*.partial`` file behind; the finished artifact must hold exactly its data."""
    stray = [
        f.relative_to(root).as_posix()
        for f in sorted((root / ZARR_DIR).rglob("*"))
        if f.is_file() and f.name != "zarr.json" and f.relative_to(root).as_posix() not in chunks
    ]
    for rel in stray:
        (root / rel).unlink()
    return stray


def marker_path(root: Path, shard: int) -> Path:
    return root / SHARD_DIR / f"{shard:05d}.json"


class ColumnStats:
    """Running per-column min / max / sum / sum of squares, fed chunk by chunk while the data is
    still in cache (a second pass over a finished shard would cost more than the FK)."""

    def __init__(self, width: int):
        self.min = torch.full((width,), math.inf, dtype=torch.float64)
        self.max = torch.full((width,), -math.inf, dtype=torch.float64)
        self.sum = torch.zeros(width, dtype=torch.float64)
        self.sumsq = torch.zeros(width, dtype=torch.float64)

    def update(self, x: torch.Tensor) -> None:
        lo, hi = torch.aminmax(x, dim=0)
        x64 = x.double()
        self.min = torch.minimum(self.min, lo.double())
        self.max = torch.maximum(self.max, hi.double())
        self.sum += x64.sum(0)
        self.sumsq += (x64 * x64).sum(0)

    def to_dict(self) -> dict:
        return {k: getattr(self, k).tolist() for k in ("min", "max", "sum", "sumsq")}


def update_attrs(root: Path, attrs: dict) -> None:
    """Merge ``attrs`` into the store's root attributes (what is known only once all shards are done)."""
    group = zarr.open_group(root / ZARR_DIR, mode="r+")
    group.attrs.update(attrs)


def write_shard(root: Path, shard: int, start: int, q: np.ndarray, pose: np.ndarray, stats: dict) -> dict:
    """Write one shard's chunks, hash them and atomically drop its completion marker."""
    group = zarr.open_group(root / ZARR_DIR, mode="r+")
    _array(group, "q")[start : start + len(q)] = q
    _array(group, "pose")[start : start + len(pose)] = pose
    marker = {
        "shard": shard,
        "start": start,
        "rows": len(q),
        "files": {rel: file_sha256(root / rel) for rel in chunk_files(group, shard)},
        "stats": stats,
    }
    path = marker_path(root, shard)
    path.parent.mkdir(exist_ok=True)
    write_atomic(path, json.dumps(marker))
    return marker


def read_marker(root: Path, shard: int, check_hashes: bool) -> dict | None:
    """A shard's marker if the shard is complete and intact, else None (to be redone)."""
    path = marker_path(root, shard)
    try:
        marker = json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError, UnicodeDecodeError):
        return None
    if not isinstance(marker, dict) or not isinstance(marker.get("files"), dict) or marker.get("shard") != shard:
        return None  # damaged or foreign: redo the shard rather than trust (or crash on) it
    for rel, digest in marker["files"].items():
        f = root / rel
        if not f.is_file() or (check_hashes and file_sha256(f) != digest):
            return None
    return marker


def aggregate_stats(markers: list[dict]) -> dict:
    """Per-column min / max / mean / std over all shards, from the shard markers."""
    out = {}
    n = sum(m["rows"] for m in markers)
    for key in ("q", "pose"):
        lo = np.min([m["stats"][key]["min"] for m in markers], axis=0)
        hi = np.max([m["stats"][key]["max"] for m in markers], axis=0)
        s = np.sum([m["stats"][key]["sum"] for m in markers], axis=0)
        ss = np.sum([m["stats"][key]["sumsq"] for m in markers], axis=0)
        mean = s / n
        std = np.sqrt(np.maximum(ss / n - mean**2, 0.0))
        out[key] = {"min": lo.tolist(), "max": hi.tolist(), "mean": mean.tolist(), "std": std.tolist()}
    counts = [m["stats"][REJECTION_KEY] for m in markers if REJECTION_KEY in m["stats"]]
    if counts:  # draws checked for self-collision and rejected; shards before the check have none
        checked, rejected = sum(c["checked"] for c in counts), sum(c["rejected"] for c in counts)
        share = rejected / checked if checked else None
        out[REJECTION_KEY] = {"checked": checked, "rejected": rejected, "rejected_share": share}
    return out


@dataclass
class Dataset:
    """Read access to a dataset artifact's arrays (lazy: nothing is loaded until sliced)."""

    path: Path
    q: zarr.Array
    pose: zarr.Array
    attrs: dict

    @classmethod
    def open(cls, artifact_path: Path) -> Dataset:
        try:
            group = zarr.open_group(Path(artifact_path) / ZARR_DIR, mode="r")
            return cls(Path(artifact_path), _array(group, "q"), _array(group, "pose"), dict(group.attrs))
        except (FileNotFoundError, KeyError, ValueError) as exc:
            raise PakeError(f"dataset {artifact_path}: cannot open {ZARR_DIR} ({exc})") from exc

    def __len__(self) -> int:
        return self.q.shape[0]

    @property
    def shard_size(self) -> int:
        return self.q.chunks[0]

    def shard(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        """One shard's (q, pose) as NumPy arrays: the unit of streaming reads."""
        start = i * self.shard_size
        stop = min(start + self.shard_size, len(self))
        return np.asarray(self.q[start:stop]), np.asarray(self.pose[start:stop])
