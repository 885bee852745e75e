"""Learning-curve plots from a training run's ``learning_curve*.csv`` (reward, tracking errors and
fall rate against env steps)."""

from __future__ import annotations

import csv
from pathlib import Path

from pake.errors import PakeError

PANELS = (
    ("reward", "episode reward", ""),
    ("fall_rate", "fall rate", ""),
    ("err_vel_xy", "planar velocity error", "m/s"),
    ("err_yaw_rate", "yaw-rate error", "rad/s"),
    ("err_height", "height error", "m"),
    ("err_roll", "roll error", "rad"),
    ("err_pitch", "pitch error", "rad"),
    ("err_ee_pos", "EE position error", "m"),
    ("err_ee_ori", "EE orientation error", "rad"),
    ("curriculum", "curriculum: λ_c (Umi-on-Legs: σ level)", ""),  # what each env writes as "curriculum"
)


def read_curve(path: Path) -> dict[str, list[float]]:
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    except FileNotFoundError as exc:
        raise PakeError(f"{path}: no learning curve") from exc
    if not rows:
        raise PakeError(f"{path}: the learning curve is empty (no finished episodes yet)")
    return {k: [float(r[k]) if r[k] not in ("", "nan") else float("nan") for r in rows] for k in rows[0]}


def plot_curve(csv_path: Path, out: Path, title: str | None = None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = read_curve(csv_path)
    panels = [p for p in PANELS if p[0] in data]
    cols = 4
    rows = -(-len(panels) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3 * rows), squeeze=False)
    steps = [s / 1e6 for s in data["steps"]]
    runs = run_segments(steps)
    for ax, (key, name, unit) in zip(axes.flat, panels):
        for k, (a, b) in enumerate(runs):
            ax.plot(steps[a:b], data[key][a:b], lw=1.2, label=f"phase {k + 1}" if len(runs) > 1 else None)
        if len(runs) > 1:
            ax.legend(fontsize=8)
        ax.set_title(f"{name} [{unit}]" if unit else name, fontsize=10)
        ax.set_xlabel("env steps [M]")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(panels) :]:
        ax.axis("off")
    fig.suptitle(title or csv_path.parent.name)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=90)
    plt.close(fig)
    return out


def run_segments(steps: list[float]) -> list[tuple[int, int]]:
    """[start, end) row ranges of the training runs in one curve: the HLC stage's phases each
    count their steps from 0 again, and are drawn as separate lines rather than joined."""
    cuts = [0] + [i for i in range(1, len(steps)) if steps[i] < steps[i - 1]] + [len(steps)]
    return list(zip(cuts, cuts[1:]))


def plot_run(directory: Path, out_dir: Path | None = None) -> list[Path]:
    """One PNG per ``learning_curve*.csv`` in a run directory (finished or partial)."""
    csvs = sorted(Path(directory).glob("learning_curve*.csv"))
    if not csvs:
        raise PakeError(f"{directory}: no learning_curve*.csv (not a training run, or no iteration finished yet)")
    return [
        plot_curve(
            c, (out_dir or c.parent) / (c.stem + ".png"), f"{Path(directory).name.removeprefix('.partial-')}: {c.stem}"
        )
        for c in csvs
    ]
