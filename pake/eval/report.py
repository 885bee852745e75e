"""The report of an evaluation, from its per-episode records: Table I (error statistics, fall and
success rates), the paired differences between methods with bootstrap intervals, Table II (the
feasible workspace), the violin plot (Fig. 4), the errors over the workspace (Fig. 5), and the
files that hold them (``table_i.*``, ``episodes.csv``, ``report.md``). ``pake evaluate``
(stages/evaluate.py) runs the episodes; everything here is a pure function of their records.
"""

from __future__ import annotations

import csv
import json
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Protocol

import numpy as np

from pake.errors import PakeError
from pake.eval.metrics import (
    BOOTSTRAP_RESAMPLES,
    CI_LEVEL,
    SUCCESS_THRESHOLD,
    WORKSPACE_THRESHOLDS,
    feasible_workspace,
    hull_volume_outside_box,
    paired_bootstrap,
    summarize,
)
from pake.kinematics.link_frames import link_pose

METRICS = {
    "ee_pos": ("position error", "m"),
    "ee_ori": ("orientation error", "rad"),
    "vel_xy": ("planar velocity error", "m/s"),
    "yaw_rate": ("angular velocity error", "rad/s"),
}
PAIRED = (*METRICS, "success")  # the per-episode values compared between methods
TARGET_WORDS = {"fixed": "fixed EE targets", "bezier": "moving EE targets (random rational Bézier curves)"}
MOVING_NOTE = (
    "\nTable II and Fig. 5 place each episode's error at its one target: with moving targets there is none, "
    "so they are left out (evaluate with the default targets=fixed for them).\n"
)
COLOUR_PERCENTILE = 95  # Fig. 5's colour scale ends here (of all methods' errors), larger ones saturate


class ReportSettings(Protocol):
    """The evaluation settings a report states (stages/evaluate.py's ``EvaluateConfig``)."""

    episodes: int
    seed: int
    episode_s: float
    settle_s: float
    targets: str  # "fixed" or "bezier"


# ---- the robot's footprint (Table II, Fig. 5) -------------------------------------------------
def torso_box(spec) -> np.ndarray:
    """Size of the base link's collision box (the torso), from the URDF."""
    root = ET.parse(spec.urdf_path).getroot()
    for link in root.findall("link"):
        if link.get("name") == spec.base_link:
            box = link.find("collision/geometry/box")
            if box is not None and (size := box.get("size")) is not None:
                return np.array([float(v) for v in size.split()])
    raise PakeError(f"{spec.urdf_path}: base link {spec.base_link!r} has no collision box (needed for the workspace)")


def torso_center(spec) -> np.ndarray:
    """The torso box's centre in H at the nominal stance: above the origin at the nominal height."""
    return np.array([0.0, 0.0, spec.nominal_base_height])


def nominal_feet(spec) -> np.ndarray:
    """(feet, 2): the feet's x, y in H at the nominal leg angles (the robot's footprint)."""
    angles = dict(zip(spec.legs, map(float, spec.nominal_legs)))
    return np.array(
        [link_pose(spec.urdf, spec.base_link, f, angles, "the spec's leg joints")[:2, 3] for f in spec.feet]
    )


# ---- tables ---------------------------------------------------------------------------------------
def _rows(records: list[dict], method: str) -> list[dict]:
    return sorted((r for r in records if r["method"] == method), key=lambda r: r["episode"])


def _column(rows: list[dict], key: str) -> np.ndarray:
    return np.array([r[key] for r in rows], dtype=float)


def _method_row(rows: list[dict], spec, all_m3: float) -> dict:
    fell = np.array([r["fell"] for r in rows], bool)
    # A fall meets no threshold, whatever its errors before it.
    pos = np.where(fell, np.inf, _column(rows, "ee_pos"))
    ori = np.where(fell, np.inf, _column(rows, "ee_ori"))
    ws = feasible_workspace(_targets(rows), pos, ori, torso_center(spec), torso_box(spec))
    return {
        "errors": {k: summarize(_column(rows, k)) for k in METRICS},
        "episodes": len(rows),
        "fall_rate": float(fell.mean()),
        "success_rate": float(_column(rows, "success").mean()),
        "fell_before_settling": int(sum(not r["settled"] for r in rows)),
        "arm_contact_rate": float(np.mean([r["arm_contact"] for r in rows])),
        "workspace_m3": ws,
        "workspace_share": {k: (v / all_m3 if all_m3 > 0 else None) for k, v in ws.items()},
        "workspace_all_targets_m3": all_m3,
    }


def _targets(rows: list[dict]) -> np.ndarray:
    return np.array([[r["x"], r["y"], r["z"]] for r in rows], dtype=float).reshape(-1, 3)


def build_table(records: list[dict], methods, spec, seed: int = 0) -> dict:
    """Per method: Table I's error statistics, fall and success rates, Table II's workspace and,
    for every method but the first, its paired differences from the first on the same episodes
    (``paired``: other − reference, mean and bootstrap interval, resamples seeded by ``seed``)."""
    methods = list(methods)
    by = {m: _rows(records, m) for m in methods}
    ref = methods[0]
    for m in methods[1:]:
        if [r["episode"] for r in by[m]] != [r["episode"] for r in by[ref]]:
            raise ValueError(f"build_table: {m} and {ref} did not run the same episodes")
    all_m3 = hull_volume_outside_box(_targets(by[ref]), torso_center(spec), torso_box(spec))
    table = {m: _method_row(by[m], spec, all_m3) for m in methods}
    others = methods[1:]
    if others:
        diffs = np.column_stack([_column(by[m], k) - _column(by[ref], k) for m in others for k in PAIRED])
        stats = iter(paired_bootstrap(diffs, seed))
        for m in others:
            table[m]["paired"] = {"reference": ref, **{k: next(stats) for k in PAIRED}}
    return table


def _stat_cell(s: dict) -> str:
    if s["mean"] is None:
        return "n/a"
    return f"{s['mean']:.3f} ± {s['std']:.3f} (med {s['median']:.3f}, p90 {s['p90']:.3f})"


def markdown_table(table: dict) -> str:
    """Table I: the four error columns, fall and success rates."""
    head = "| method | " + " | ".join(f"{n} [{u}]" for n, u in METRICS.values())
    lines = [head + " | fall rate | success rate | arm touches body |", "|" + " --- |" * (len(METRICS) + 4)]
    for m, row in table.items():
        cells = [_stat_cell(row["errors"][k]) for k in METRICS]
        rates = f"{row['fall_rate']:.1%} | {row['success_rate']:.1%} | {row['arm_contact_rate']:.1%}"
        lines.append(f"| {m} | " + " | ".join(cells) + f" | {rates} |")
    return "\n".join(lines)


def _diff_cell(s: dict, percent: bool) -> str:
    if s["mean"] is None:
        return "n/a"
    scale, unit = (100.0, " pp") if percent else (1.0, "")
    mean, lo, hi = (scale * s[k] for k in ("mean", "lo", "hi"))
    digits = 1 if percent else 3
    mark = " ≠ 0" if s["excludes_zero"] else ""
    return f"{mean:+.{digits}f}{unit} [{lo:+.{digits}f}, {hi:+.{digits}f}]{mark}"


def paired_table(table: dict) -> str:
    """Each other method minus the reference on the same episodes: mean [95 % CI]."""
    others = [(m, row["paired"]) for m, row in table.items() if "paired" in row]
    if not others:
        return "(one method: nothing to compare)"
    head = "| difference | " + " | ".join(f"{n} [{u}]" for n, u in METRICS.values()) + " | success rate |"
    lines = [head, "|" + " --- |" * (len(PAIRED) + 1)]
    for m, p in others:
        cells = [_diff_cell(p[k], percent=k == "success") for k in PAIRED]
        lines.append(f"| {m} − {p['reference']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def workspace_table(table: dict) -> str:
    """Table II: each threshold's volume and its share of the hull of all targets."""
    names = list(WORKSPACE_THRESHOLDS)
    lines = [f"| method | {' | '.join(names)} |", "|" + " --- |" * (len(names) + 1)]
    for m, row in table.items():
        cells = []
        for k in names:
            share = row["workspace_share"][k]
            cells.append(f"{row['workspace_m3'][k]:.3f} ({share:.0%})" if share is not None else "0.000")
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


# ---- outputs --------------------------------------------------------------------------------------
def write_outputs(
    root: Path, records: list[dict], table: dict, cfg: ReportSettings, spec, profile: str, paper_episodes: int
) -> None:
    (root / "table_i.json").write_text(json.dumps(table, indent=2) + "\n")
    (root / "table_i.md").write_text(markdown_table(table) + "\n")
    with open(root / "table_i.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["method", "metric", "mean", "std", "median", "p90", "n"])
        for m, row in table.items():
            for k, s in row["errors"].items():
                w.writerow([m, k, s["mean"], s["std"], s["median"], s["p90"], s["n"]])
    with open(root / "episodes.csv", "w", newline="") as f:
        per_episode = csv.DictWriter(f, fieldnames=list(records[0]))
        per_episode.writeheader()
        per_episode.writerows(records)
    violin(records, list(table), root / "violin.png")
    if cfg.targets == "fixed":
        errors_3d(records, list(table), spec, root / "errors_3d.png")
    (root / "report.md").write_text(report_text(table, cfg, profile, paper_episodes))


def report_text(table: dict, cfg: ReportSettings, profile: str, paper_episodes: int) -> str:
    early = ", ".join(f"{m} {row['fell_before_settling']}" for m, row in table.items())
    pmax, omax = WORKSPACE_THRESHOLDS[SUCCESS_THRESHOLD]
    return (
        f"# Evaluation report\n\n{cfg.episodes} episodes per method (profile {profile}; the paper profile evaluates "
        f"{paper_episodes}), seed {cfg.seed}, {cfg.episode_s:g} s each, the same {TARGET_WORDS[cfg.targets]} and velocity "
        f"commands for every method. Errors are averaged after {cfg.settle_s:g} s of settling (heading frame).\n\n"
        "Every episode enters every number. An episode that falls keeps its errors up to the fall; one that "
        f"falls before the settling time ends ({early}) is scored by its errors averaged over all its steps from "
        f"the start. A fall counts as a failure in the success rate (no fall, position < {pmax:g} m and "
        f"orientation < {omax:g} rad) and meets no workspace threshold.\n\n"
        f"## Table I\n\n{markdown_table(table)}\n\n"
        f"## Paired differences\n\nOn the same episodes, each method's per-episode value minus the reference's "
        f"({next(iter(table))}): mean [{CI_LEVEL:.0%} percentile-bootstrap interval over episodes, "
        f"{BOOTSTRAP_RESAMPLES:,} resamples, seed {cfg.seed}]; ≠ 0 marks an interval that excludes 0. "
        "Errors in their units, the success rate in percentage points (pp).\n\n"
        f"{paired_table(table)}\n\n"
        "## Error distributions\n\n![violin plot](violin.png)\n"
        + (_workspace_text(table) if cfg.targets == "fixed" else MOVING_NOTE)
    )


def _workspace_text(table: dict) -> str:
    first = next(iter(table.values()))
    return (
        "\n## Table II: feasible workspace [m³]\n\n"
        "The volume of the convex hull of the targets whose episodes meet each threshold, less the part of that "
        "hull inside the torso box (at the nominal stance), and in parentheses its share of the hull of all "
        f"{first['episodes']} targets, {first['workspace_all_targets_m3']:.3f} m³ (torso subtracted alike). A hull's "
        "volume grows with the number of targets, so only the shares compare across profiles.\n\n"
        f"{workspace_table(table)}\n\n"
        "## Errors over the workspace (Fig. 5)\n\n![errors over the workspace](errors_3d.png)\n"
    )


def violin(records: list[dict], methods: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(METRICS), figsize=(4 * len(METRICS), 4))
    for ax, (k, (name, unit)) in zip(axes, METRICS.items()):
        data = [[r[k] for r in records if r["method"] == m and not np.isnan(r[k])] or [np.nan] for m in methods]
        ax.violinplot(data, showmedians=True)
        ax.set_xticks(range(1, len(methods) + 1), methods)
        ax.set_title(f"{name} [{unit}]")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _extent(spec) -> np.ndarray:
    """Corners of what :func:`_footprint` draws: the torso box and the feet on the ground."""
    half = torso_box(spec) / 2.0
    feet = np.column_stack([nominal_feet(spec), np.zeros(len(spec.feet))])
    return np.vstack([torso_center(spec) - half, torso_center(spec) + half, feet])


def _footprint(ax, spec) -> None:
    """The torso box outline and the nominal feet rectangle (on the ground), for scale."""
    lo, hi = torso_center(spec) - torso_box(spec) / 2.0, torso_center(spec) + torso_box(spec) / 2.0
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    for a in range(8):
        for b in range(a + 1, 8):
            if np.sum(corners[a] != corners[b]) == 1:  # the 12 edges
                ax.plot(*corners[[a, b]].T, color="0.3", lw=1.0)
    feet = nominal_feet(spec)
    order = np.argsort(np.arctan2(*(feet - feet.mean(axis=0)).T[::-1]))
    ring = feet[np.r_[order, order[:1]]]
    ax.plot(ring[:, 0], ring[:, 1], np.zeros(len(ring)), color="0.3", lw=1.0, ls="--")


def errors_3d(records: list[dict], methods: list[str], spec, path: Path) -> None:
    """Fig. 5: per method (columns), the targets in H coloured by position error (top row) and by
    orientation error (bottom row), one colour scale per row; falls drawn as crosses."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import Normalize

    n = len(methods)
    fig = plt.figure(figsize=(4.2 * n + 1.0, 8.0))
    for i, (key, (name, unit)) in enumerate(list(METRICS.items())[:2]):
        values = np.array([r[key] for r in records if r["method"] in methods], float)
        finite = values[np.isfinite(values)]
        norm = Normalize(0.0, float(np.percentile(finite, COLOUR_PERCENTILE)) if len(finite) else 1.0)
        axes = []
        for j, m in enumerate(methods):
            rows = _rows(records, m)
            ax = fig.add_subplot(2, n, i * n + j + 1, projection="3d")
            pts, fell = _targets(rows), np.array([r["fell"] for r in rows], bool)
            sc = ax.scatter(*pts[~fell].T, c=_column(rows, key)[~fell], cmap="viridis", norm=norm, s=6)
            ax.scatter(*pts[fell].T, c=_column(rows, key)[fell], cmap="viridis", norm=norm, s=18, marker="x")
            _footprint(ax, spec)
            ax.set_box_aspect(np.ptp(np.vstack([pts, _extent(spec)]), axis=0))  # true scale: metres alike
            ax.set_title(f"{m}: {name}", fontsize=9)
            ax.set_xlabel("x [m]")
            ax.set_ylabel("y [m]")
            ax.set_zlabel("z [m]")
            axes.append(ax)
        fig.colorbar(sc, ax=axes, shrink=0.7, label=f"{name} [{unit}]", extend="max")
    fig.savefig(path, dpi=90)
    plt.close(fig)
