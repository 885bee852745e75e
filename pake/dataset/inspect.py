"""Dataset inspection: per-column statistics, EE workspace bounds, histogram and scatter PNGs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rich.markup import escape
from rich.table import Table

from pake.artifacts import Artifact
from pake.dataset.store import Dataset, aggregate_stats, read_marker
from pake.errors import PakeError


def sample_rows(data: Dataset, max_points: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Up to ``max_points`` rows spread evenly over all shards (one contiguous slice per shard)."""
    n_shards = -(-len(data) // data.shard_size)
    per = max(1, max_points // n_shards)
    rng = np.random.default_rng(seed)
    qs, ps = [], []
    for s in range(n_shards):
        start = s * data.shard_size
        rows = min(data.shard_size, len(data) - start)
        k = min(per, rows)
        off = start + int(rng.integers(0, rows - k + 1))
        qs.append(data.q[off : off + k])
        ps.append(data.pose[off : off + k])
    return np.concatenate(qs), np.concatenate(ps)


def _stats(art: Artifact, data: Dataset) -> dict:
    stats = art.metrics.get("stats")
    if stats is None:  # older manifests: aggregate from the shard markers
        n_shards = -(-len(data) // data.shard_size)
        markers = [read_marker(art.path, s, check_hashes=False) for s in range(n_shards)]
        missing = [s for s, m in enumerate(markers) if m is None]
        if missing:
            raise PakeError(
                f"dataset {art.id}: no column statistics in the manifest, and shards {missing} lack a marker"
            )
        stats = aggregate_stats([m for m in markers if m is not None])
    return stats


def inspect_dataset(art: Artifact, out_dir: Path, max_points: int = 200_000) -> tuple[Table, list[Path]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = Dataset.open(art.path)
    stats = _stats(art, data)
    q_cols, p_cols = data.attrs["q_columns"], data.attrs["pose_columns"]
    q_units, p_units = data.attrs["q_units"], data.attrs["pose_units"]

    table = Table(title=f"dataset {art.id}: {len(data):,} pairs (frame: heading frame H)")
    for col in ("array", "column", "unit", "min", "max", "mean", "std"):
        table.add_column(col, justify="right" if col in ("min", "max", "mean", "std") else "left")
    for key, cols, units in (("q", q_cols, q_units), ("pose", p_cols, p_units)):
        s = stats[key]
        for i, (c, u) in enumerate(zip(cols, units)):
            table.add_row(key, c, u, *(f"{s[k][i]:+.4f}" for k in ("min", "max", "mean", "std")))
    lo, hi = stats["pose"]["min"][:3], stats["pose"]["max"][:3]
    table.caption = escape("EE workspace bounds [m]: ") + ", ".join(
        f"{a} ∈ [{lo[i]:+.3f}, {hi[i]:+.3f}]" for i, a in enumerate("xyz")
    )

    q, pose = sample_rows(data, max_points)
    out_dir.mkdir(parents=True, exist_ok=True)
    files = []

    fig, axes = plt.subplots(4, 4, figsize=(14, 11))
    columns = [(q[:, i], f"q.{c} [{u}]") for i, (c, u) in enumerate(zip(q_cols, q_units))]
    columns += [(pose[:, i], f"pose.{c} [{u}]") for i, (c, u) in enumerate(zip(p_cols, p_units))]
    for ax, (values, label) in zip(axes.flat, columns):
        ax.hist(values, bins=80, color="tab:blue" if label.startswith("q") else "tab:orange")
        ax.set_title(label, fontsize=9)
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[len(columns) :]:
        ax.axis("off")
    fig.suptitle(f"dataset {art.id}: column histograms ({len(q):,} sampled rows)")
    fig.tight_layout()
    files.append(out_dir / "histograms.png")
    fig.savefig(files[-1], dpi=90)
    plt.close(fig)

    fig, axes = plt.subplots(1, 3, figsize=(15, 5))
    pts = pose[: min(len(pose), 50_000)]
    for ax, (i, j) in zip(axes, ((0, 1), (0, 2), (1, 2))):
        ax.scatter(pts[:, i], pts[:, j], s=0.3, alpha=0.25, c=pts[:, 2], cmap="viridis", rasterized=True)
        ax.set_xlabel(f"{'xyz'[i]} in H [m]")
        ax.set_ylabel(f"{'xyz'[j]} in H [m]")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
    fig.suptitle(f"EE positions in the heading frame ({len(pts):,} samples)")
    fig.tight_layout()
    files.append(out_dir / "ee_scatter.png")
    fig.savefig(files[-1], dpi=90)
    plt.close(fig)
    return table, files
