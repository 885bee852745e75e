"""PNG figures of ``pake eval-knf``: error histograms and the redundancy of one pose."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from pake.kinematics import PartialChain  # noqa: E402
from pake.kinematics.rotations import euler_rp_to_matrix  # noqa: E402


def error_histograms(errors: dict[str, dict[str, np.ndarray]], path: Path) -> Path:
    """errors[mode][kind] with kind in pos_mm, rot_deg, pos_mm_refined, rot_deg_refined."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 7))
    for col, (unit, label) in enumerate((("pos_mm", "position error [mm]"), ("rot_deg", "rotation error [deg]"))):
        for row, suffix in enumerate(("", "_refined")):
            ax = axes[row, col]
            vals = [np.clip(e[unit + suffix], 1e-6, None) for e in errors.values()]
            lo, hi = min(v.min() for v in vals), max(v.max() for v in vals)
            bins = np.logspace(np.log10(lo), np.log10(hi), 60)
            for mode, v in zip(errors, vals):
                ax.hist(v, bins=bins, histtype="step", lw=1.5, label=f"{mode} (median {np.median(v):.3g})")
            ax.set_xscale("log")
            ax.set_xlabel(label)
            ax.set_ylabel("solutions")
            ax.set_title(("decoded, clamped" if not suffix else "after refinement") + f": {label.split(' [')[0]}")
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def joint_points(chain: PartialChain, q: torch.Tensor) -> np.ndarray:
    """(N, 9) → (N, J + 2, 3): the base, every arm joint origin and the EE, in H (for drawing)."""
    pts = []
    for k in range(3, len(chain.joints) + 1):  # after the 3 virtual joints: the base origin, then each joint
        sub = PartialChain(
            chain.joints[:k], (0.0, 0.0, 0.0), ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)), chain.dof
        )
        pts.append(sub.pos_rot(q)[0])
    pts.append(chain.pos_rot(q)[0])
    return torch.stack(pts, dim=1).numpy()


def redundancy(chain: PartialChain, q: np.ndarray, target: np.ndarray, names, path: Path, title: str) -> Path:
    """One pose, many solutions: torso height/pitch/roll scatter and the arm drawn in side/top view."""
    qt = torch.as_tensor(q, dtype=torch.float64)
    pts = joint_points(chain, qt)
    base_rot = euler_rp_to_matrix(qt[:, 1], qt[:, 2])  # docs/design.md: R_y(pitch)·R_x(roll)
    fig, axes = plt.subplots(1, 3, figsize=(16, 5.2))
    ax = axes[0]
    sc = ax.scatter(q[:, 2], q[:, 0], c=q[:, 1], cmap="coolwarm", s=18, vmin=-0.26, vmax=0.26)
    ax.set_xlabel(f"torso {names[2]} [rad]")
    ax.set_ylabel(f"torso {names[0]} [m]")
    ax.set_title("torso part of each solution")
    fig.colorbar(sc, ax=ax, label=f"torso {names[1]} [rad]")
    colors = plt.cm.viridis(np.linspace(0, 1, len(q)))
    for ax, (i, j), view in ((axes[1], (0, 2), "side view (x–z)"), (axes[2], (0, 1), "top view (x–y)")):
        for n in range(len(q)):
            base = pts[n, 0]
            fwd = base_rot[n, :, 0].numpy()
            body = np.stack((base - 0.32 * fwd, base + 0.32 * fwd))  # the trunk as a 0.64 m bar
            ax.plot(body[:, i], body[:, j], color="0.6", lw=3, alpha=0.35)
            ax.plot(pts[n, :, i], pts[n, :, j], "-o", color=colors[n], ms=2, lw=1, alpha=0.7)
        ax.plot(target[i], target[j], "r*", ms=14, label="target EE")
        ax.set_aspect("equal")
        ax.set_xlabel("xyz"[i] + " in H [m]")
        ax.set_ylabel("xyz"[j] + " in H [m]")
        ax.set_title(view)
        ax.legend(loc="lower right", fontsize=8)
    axes[1].axhline(0.0, color="k", lw=0.8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
