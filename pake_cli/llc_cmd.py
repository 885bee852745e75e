"""LLC commands: ``pake train-llc``, ``pake eval-llc``, ``pake render``, ``pake play`` and ``pake bench sim``."""

from __future__ import annotations

from typing import Annotated

import typer

from pake_cli import options as o
from pake_cli.app import app, bench_app, err, out


@app.command("train-llc")
def train_llc(
    profile: o.Profile = "local",
    artifacts_dir: o.ArtifactsDir = None,
    seed: o.Seed = None,
    set_: o.Set = None,
    force: o.Force = False,
    stamp: o.Stamp = None,
    resume: Annotated[
        bool, typer.Option("--resume", help="Continue from the last checkpoint of an interrupted run (same config).")
    ] = False,
) -> None:
    """Pretrain the low-level imitation controller with PPO (asymmetric actor-critic, PyBullet).

    The LLC tracks base-velocity commands and torso (height, roll, pitch) commands while the arm
    holds the partial reference's joints (paper Sec. III-C). Checkpoints every few PPO iterations.
    """
    from stages import train_llc as stage

    art = stage.run(o.stage_options(profile, artifacts_dir, seed, set_, force), resume=resume)
    o.write_stamp(stamp, art.id)


@bench_app.command("sim")
def bench_sim(
    as_json: Annotated[bool, typer.Option("--json", help="Print exactly one JSON object on stdout.")] = False,
    seconds: Annotated[float, typer.Option(help="Timing window per measurement [s].")] = 5.0,
    n_envs: Annotated[int, typer.Option(help="Envs in the vector env and PPO.")] = 16,
    workers: Annotated[int, typer.Option(help="Worker processes of the vector env.")] = 2,
    ppo_iterations: Annotated[int, typer.Option(help="Timed PPO iterations (after one warm-up).")] = 2,
) -> None:
    """Physics only vs full env step vs vector env vs end-to-end PPO, in one run."""
    from pake.bench.report import emit
    from pake.bench.sim import bench_sim as run_bench

    emit(run_bench(seconds, n_envs, workers, ppo_iterations), as_json, out, err)
