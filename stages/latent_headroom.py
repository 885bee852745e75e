"""``pake latent-headroom``: how much a per-target choice of latent could gain over z = 0 on an
hlc artifact's LLC, before any HLC is asked to find it.

The system runs stage 3's validation episodes (Table I's protocol on the validation seed, which
neither training nor Table I uses) at z = 0, then at K constant latents drawn with std σ, then at
K control latents of a tiny std; per episode the best run of each group is kept
(pake/eval/latent_headroom.py). The two picks' gap is the room an HLC has on this LLC.
Writes ``latent_headroom.json`` and ``latent_headroom.md`` into ``reports/latent-headroom-<id>/``.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pake.artifacts import ArtifactStore, code_version
from pake.config import check_seed, from_dict
from pake.errors import PakeError
from pake.eval.episodes import LOCKSTEP, episode_specs, run_episodes, with_timing
from pake.eval.latent_headroom import best_of, draw_group
from pake.eval.methods import MethodInputs
from pake.hlc.env import HLCEnvConfig
from pake.hlc.selection import VALIDATION_SEED, ValidationEpisodes, score
from pake.output_paths import check_writable_dir
from pake.robot import DEFAULT_SPEC, load_spec

GROUPS = ("latents", "control")  # the K latents of std σ, and the K of the control's tiny std


@dataclass(frozen=True)
class HeadroomSettings:
    """The flags of ``pake latent-headroom``; the seed sets the episodes and the latents."""

    episodes: int = 100  # stage 3's validation count (make hlc)
    seed: int = VALIDATION_SEED
    latents: int = 3  # K per group
    std: float = 0.3  # about half the HLC's latent range λ = 0.7 (Eq. 1)
    control_std: float = 1e-3  # moves each reference by far less than the LLC tracks
    workers: int = 2
    out_dir: Path | None = None

    def check(self) -> None:
        for flag, value, low in (("--episodes", self.episodes, 1), ("--latents", self.latents, 1)):
            if value < low:
                raise PakeError(f"{flag} {value}: expected at least {low}")
        if self.workers < 1:
            raise PakeError(f"--workers {self.workers}: expected at least 1 worker process")
        for flag, value in (("--std", self.std), ("--control-std", self.control_std)):
            if not value > 0:
                raise PakeError(f"{flag} {value}: expected a positive std")
        check_seed(self.seed, f"--seed {self.seed}")
        if self.out_dir is not None:
            check_writable_dir(self.out_dir, "--out")


def run(hlc_ref: str, artifacts_dir: Path, cfg: HeadroomSettings, echo: Callable[[str], None]) -> dict:
    """Run the groups on the artifact ``hlc_ref``'s LLC and write the summary; returns it, with the
    files it wrote under ``outputs``."""
    cfg.check()
    spec = load_spec(DEFAULT_SPEC)
    store = ArtifactStore(artifacts_dir)
    art = store.load(hlc_ref, "hlc", spec.hash)
    knf = store.load_input(art, "knf", "knf", spec.kinematic_hash)
    out_dir = cfg.out_dir or store.report_dir(f"latent-headroom-{art.id}")
    check_writable_dir(out_dir, "--artifacts-dir" if cfg.out_dir is None else "--out")
    episodes = ValidationEpisodes(seed=cfg.seed, episodes=cfg.episodes)
    env = with_timing(from_dict(HLCEnvConfig, art.config["env"], source=f"hlc {art.path} config:"), episodes)
    specs = episode_specs(episodes, spec, env)
    method = "(-)HLC" if art.config.get("ablation") else "(-)HLC on PAKE's LLC"  # both: the KNF at a fixed z
    inputs = MethodInputs(spec, env, art.path, str(knf.path), str(store.root))

    def scored(latent) -> tuple[dict, list[dict]]:
        records = run_episodes(method, dataclasses.replace(inputs, latent=latent), specs, cfg.workers, LOCKSTEP)
        return score(records), records

    zero, _ = scored(None)
    echo(f"z = 0: {_line(zero)}")
    summary: dict = {"hlc": art.id, "knf": knf.id, "code_version": code_version(), "settings": _settings(cfg)}
    summary.update(z0=zero, groups={})
    dim = _latent_dim(knf.path, store, spec)
    for g, (name, std) in enumerate(zip(GROUPS, (cfg.std, cfg.control_std))):
        latents = draw_group(cfg.seed, g, cfg.latents, std, dim, env.latent_scale)
        alone, runs = [], []
        for k, z in enumerate(latents):
            s, records = scored(tuple(float(v) for v in z))
            alone.append(s)
            runs.append(records)
            echo(f"{name} {k + 1}/{cfg.latents} (std {std:g}): {_line(s)}")
        summary["groups"][name] = {"std": std, "latents": latents.tolist(), "alone": alone, "best_of": best_of(runs)}
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "latent_headroom.json").write_text(json.dumps(summary, indent=2) + "\n")
    (out_dir / "latent_headroom.md").write_text(markdown(summary) + "\n")
    summary["outputs"] = {"json": str(out_dir / "latent_headroom.json"), "md": str(out_dir / "latent_headroom.md")}
    return summary


def _latent_dim(knf_path: Path, store: ArtifactStore, spec) -> int:
    """The KNF's latent dimension (the HLC's action size)."""
    from pake.knf.decode import Knf

    return Knf.load(str(knf_path), str(store.root), spec).latent_dim


def _settings(cfg: HeadroomSettings) -> dict:
    d = dataclasses.asdict(cfg)
    d["out_dir"] = None if cfg.out_dir is None else str(cfg.out_dir)
    return d


def _line(s: dict) -> str:
    return (
        f"success {s['success_rate']:.1%}, falls {s['fall_rate']:.1%}, "
        f"position {s['ee_pos']:.4f} m, orientation {s['ee_ori']:.4f} rad"
    )


def markdown(summary: dict) -> str:
    """The summary as one table: z = 0, each group's latents alone and its best-of-K pick."""
    rows = ["| run | success | falls | position [m] | orientation [rad] |", "| --- | --- | --- | --- | --- |"]

    def row(label: str, s: dict) -> str:
        return f"| {label} | {s['success_rate']:.1%} | {s['fall_rate']:.1%} | {s['ee_pos']:.4f} | {s['ee_ori']:.4f} |"

    rows.append(row("z = 0", summary["z0"]))
    for name, group in summary["groups"].items():
        for k, s in enumerate(group["alone"]):
            rows.append(row(f"{name} {k + 1} (std {group['std']:g})", s))
        rows.append(row(f"**{name}: best of {len(group['alone'])} per episode**", group["best_of"]))
    settings = summary["settings"]
    head = (
        f"hlc {summary['hlc']}: {settings['episodes']} episodes of Table I's protocol, seed {settings['seed']}; "
        "every episode counted; a best-of pick prefers a run that did not fall, then the least position error"
    )
    return head + "\n\n" + "\n".join(rows)
