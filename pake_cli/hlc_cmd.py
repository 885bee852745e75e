"""HLC commands: ``pake train-hlc``, ``pake evaluate`` and ``pake latent-headroom``."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Optional

import typer

from pake_cli import options as o
from pake_cli.app import app, bench_app, out


@app.command("train-hlc")
def train_hlc(
    knf: Annotated[str, typer.Option("--knf", help="KNF artifact id or path.")],
    llc: Annotated[str, typer.Option("--llc", help="Pretrained LLC artifact id or path.")],
    ablation: Annotated[
        Optional[str],
        typer.Option(
            "--ablation",
            help="A (-)HLC hlc artifact (id or path; built by --set ablation=true): the HLC trains on its "
            "fine-tuned LLC instead of fine-tuning the LLC in alternating phases (what make hlc does).",
        ),
    ] = None,
    profile: o.Profile = "local",
    artifacts_dir: o.ArtifactsDir = None,
    seed: o.Seed = None,
    set_: o.Set = None,
    force: o.Force = False,
    no_shipped: o.NoShipped = False,
    stamp: o.Stamp = None,
    resume: Annotated[
        bool,
        typer.Option(
            "--resume", help="Continue after the last finished half-phase (what every rerun does; --force starts over)."
        ),
    ] = False,
) -> None:
    """Train the HLC in the KNF latent space (z = 0.7·tanh(a)) and fine-tune the LLC with it.

    With --ablation (what make hlc passes) the HLC trains on the LLC that the (-)HLC run fine-tuned
    at z = 0; without it, alternating phases fine-tune the LLC with the HLC frozen, then the HLC
    with the LLC frozen (paper Sec. III-D).
    --set ablation=true trains the (-)HLC itself: stage 3 with no HLC.
    --set size=small picks HLC-small (actor [128, 64], critic [256, 128, 64]) instead of HLC-large.
    """
    from stages import train_hlc as stage

    o.check_stamp(stamp)
    art = stage.run(
        o.stage_options(profile, artifacts_dir, seed, set_, force, no_shipped),
        knf,
        llc,
        resume=resume,
        ablation_ref=ablation,
    )
    o.write_stamp(stamp, art.id)


@app.command("evaluate")
def evaluate_system(
    hlc: Annotated[
        Optional[str],
        typer.Option(
            "--hlc",
            help="HLC artifact id or path: evaluates PAKE and (-)HLC on PAKE's LLC (z = 0) from it "
            "(shorthand for the two --method flags).",
        ),
    ] = None,
    method: Annotated[
        Optional[list[str]],
        typer.Option(
            "--method",
            help="NAME=ARTIFACT, repeatable: a registered method and the artifact it runs, e.g. "
            "--method PAKE=local-… --method '(-)HLC=local-…'. The first is the reference of the paired differences.",
        ),
    ] = None,
    knf: Annotated[
        Optional[str],
        typer.Option(
            "--knf",
            help="KNF artifact id or path for a method whose artifact records none: 'LLC at z=0' "
            "(a pretrained LLC tracking the KNF's z = 0 references, before stage 3).",
        ),
    ] = None,
    profile: o.Profile = "local",
    artifacts_dir: o.ArtifactsDir = None,
    seed: o.Seed = None,
    set_: o.Set = None,
    force: o.Force = False,
    stamp: o.Stamp = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print Table I as JSON on stdout.")] = False,
) -> None:
    """The paper's evaluation (Sec. IV-B): Table I with paired differences, Table II (feasible
    workspace), violin plots, Fig. 5, report.md.

    Every method sees the same EE targets and velocity commands under one seed: fixed targets
    (Table I's protocol), or moving ones with --set targets=bezier. Methods: PAKE, HLC-small (hlc
    artifacts with an HLC), (-)HLC (an hlc artifact trained with ablation=true), (-)HLC on PAKE's
    LLC (z = 0 on a PAKE artifact's fine-tuned LLC), LLC at z=0 (an llc artifact, with --knf),
    VBC (an llc artifact), Umi-on-Legs (a umi artifact).
    """
    from stages import evaluate as stage

    o.check_stamp(stamp)
    art = stage.run(o.stage_options(profile, artifacts_dir, seed, set_, force), hlc, method, knf)
    o.write_stamp(stamp, art.id)
    if as_json:
        print(json.dumps(art.metrics["table"]))
    else:
        out.print((art.path / "table_i.md").read_text(), markup=False)
        out.print(f"report: {art.path / 'report.md'}", soft_wrap=True)


@app.command("latent-headroom")
def latent_headroom(
    hlc: Annotated[
        str, typer.Option("--hlc", help="hlc artifact id or path: its fine-tuned LLC runs (a (-)HLC's or PAKE's).")
    ],
    episodes: Annotated[int, typer.Option(help="Episodes per run (Table I's protocol).")] = 100,
    seed: Annotated[
        Optional[int],
        typer.Option("--seed", help="Seed of the episodes and the latents [default: 7, stage 3's validation seed]."),
    ] = None,
    latents: Annotated[int, typer.Option("--latents", "-k", help="Constant latents per group (K).")] = 3,
    std: Annotated[float, typer.Option(help="Std of the K latents, per coordinate (the HLC's range is ±0.7).")] = 0.3,
    control_std: Annotated[
        float, typer.Option(help="Std of the K control latents: they only perturb the episodes.")
    ] = 1e-3,
    workers: Annotated[int, typer.Option("--workers", "-j", help="Worker processes.")] = 2,
    artifacts_dir: o.ArtifactsDir = None,
    out_dir: Annotated[
        Optional[Path],
        typer.Option("--out", help="Output folder [default: <artifacts>/reports/latent-headroom-<id>]."),
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON on stdout.")] = False,
) -> None:
    """How much choosing the latent per target could gain over z = 0 on an hlc artifact's LLC.

    Runs the system at z = 0, at K constant latents of std --std and at K control latents of std
    --control-std, all on the same episodes, and keeps per episode the best run of each group (no
    fall first, then the least position error). The control's pick gains from chance alone; the
    gap between the two picks is the room an HLC has (docs/hlc.md). (2K + 1) runs of --episodes.
    """
    from pake_cli.app import err
    from stages.latent_headroom import HeadroomSettings, markdown, run

    cfg = HeadroomSettings(episodes=episodes, latents=latents, std=std, control_std=control_std, workers=workers,
                           out_dir=out_dir, **({} if seed is None else {"seed": seed}))  # fmt: skip
    res = run(hlc, o.artifacts_root(artifacts_dir), cfg, lambda line: err.print(line, soft_wrap=True))
    if as_json:
        print(json.dumps(res))
    else:
        out.print(markdown(res), markup=False)
        out.print(f"written: {res['outputs']['md']}", soft_wrap=True)


@bench_app.command("hlc")
def bench_hlc(
    as_json: Annotated[bool, typer.Option("--json", help="Print exactly one JSON object on stdout.")] = False,
    knf: Annotated[
        Optional[str],
        typer.Option("--knf", help="knf artifact or knf.safetensors file [default: an untrained local-profile flow]."),
    ] = None,
    llc: Annotated[
        Optional[str], typer.Option("--llc", help="llc artifact [default: an untrained local-profile policy].")
    ] = None,
    artifacts_dir: o.ArtifactsDir = None,
    n_envs: Annotated[
        int, typer.Option(help="Envs in the batch (a vector-env worker's share; half of it with ppo.overlap).")
    ] = 16,
    seconds: Annotated[float, typer.Option(help="Timing window per measurement [s].")] = 5.0,
) -> None:
    """System-env throughput for HLC training and evaluation: envs stepped one by one vs as one batch
    env (batched KNF decodes, LLC inference and LLC terms; one process, one torch thread, as in a
    vector-env worker), and that batch with its KNF decodes in torch instead of ONNX Runtime."""
    from pake.bench.hlc import bench_hlc as run_bench
    from pake.bench.report import emit
    from pake_cli.app import err

    emit(run_bench(knf, llc, str(o.artifacts_root(artifacts_dir)), n_envs, seconds), as_json, out, err)
