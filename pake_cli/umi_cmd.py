"""Baseline commands: ``pake train-umi`` (Umi-on-Legs, Ha et al. 2024; docs/baselines.md)."""

from __future__ import annotations

from pake_cli import options as o
from pake_cli.app import app


@app.command("train-umi")
def train_umi(
    profile: o.Profile = "local",
    artifacts_dir: o.ArtifactsDir = None,
    seed: o.Seed = None,
    set_: o.Set = None,
    force: o.Force = False,
    no_shipped: o.NoShipped = False,
    stamp: o.Stamp = None,
) -> None:
    """Train the Umi-on-Legs baseline: one PPO policy on all 18 joints (legs and arm) tracking EE
    trajectories in the heading frame, no velocity command (Ha et al. 2024).

    The EE reward 4·exp(−e_p²/σ_p)·exp(−e_o/σ_o) narrows its σ as the tracking errors fall (the
    σ curriculum, env.sigma.*). Checkpoints every few PPO iterations; a rerun continues an
    interrupted run, --force starts over. The result is an artifact of kind umi, which
    pake evaluate can compare with PAKE on the same episodes.
    """
    from stages import train_umi as stage

    o.check_stamp(stamp)
    art = stage.run(o.stage_options(profile, artifacts_dir, seed, set_, force, no_shipped))
    o.write_stamp(stamp, art.id)
