"""KNF commands: ``pake train-knf``, ``pake eval-knf``, ``pake sample-knf`` and ``pake bench knf``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from pake_cli import options as o
from pake_cli.app import app, bench_app

Threads = Annotated[
    Optional[int], typer.Option("--threads", help="torch threads [default: min(2, CPUs)]; not part of the id.")
]


@app.command("train-knf")
def train_knf(
    dataset: Annotated[str, typer.Option("--dataset", help="Dataset artifact id or path.")],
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
            "--resume",
            help="If no interrupted run of this config is waiting (those always resume), continue the finished knf "
            "artifact of the same config with the most steps (in the store or in pretrained/).",
        ),
    ] = False,
    resume_from: Annotated[
        Optional[str],
        typer.Option("--resume-from", help="Continue from this knf artifact (id or path) or checkpoint file."),
    ] = None,
    threads: Threads = None,
    device: Annotated[
        str, typer.Option("--device", help="Training device, e.g. cuda for the paper profile; not part of the id.")
    ] = "cpu",
) -> None:
    """Train the Kinematic Normalizing Flow on a dataset artifact (paper Sec. III-B.2).

    Sizes: smoke (seconds), local (a 2-core CPU, docs/knf.md#how-the-local-profile-was-sized), paper
    (12 × 1024, IKFlow's schedule).
    """
    from pake.errors import PakeError
    from stages import train_knf as stage

    if threads is not None and threads < 1:
        raise PakeError(f"--threads {threads}: expected at least 1 torch thread")
    o.check_stamp(stamp)
    art = stage.run(
        o.stage_options(profile, artifacts_dir, seed, set_, force, no_shipped),
        dataset,
        resume,
        resume_from,
        threads,
        device,
    )
    o.write_stamp(stamp, art.id)


@app.command("eval-knf")
def eval_knf(
    knf: Annotated[str, typer.Option("--knf", help="knf artifact id or path, or a knf.safetensors file.")],
    profile: o.Profile = "local",
    artifacts_dir: o.ArtifactsDir = None,
    seed: o.Seed = None,
    set_: o.Set = None,
    out_dir: Annotated[
        Optional[Path], typer.Option("--out", help="Output folder [default: <artifacts>/reports/<id>/eval-knf].")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the result as one JSON object on stdout.")] = False,
) -> None:
    """Accuracy, limits, diversity and speed of a KNF on held-out poses (IKFlow protocol), ± refinement.

    500 poses × 50 samples for each latent mode: z = 0, Gaussian × 0.75, 0.7·tanh(N(0, I)). Writes
    eval_knf.json, errors.png and redundancy.png.
    """
    import json

    from pake.output_paths import check_writable_dir
    from pake_cli.app import out
    from stages import eval_knf as stage

    if out_dir is not None:
        check_writable_dir(out_dir, "--out")
    opts = o.stage_options(profile, artifacts_dir, seed, set_, False)
    result, where = stage.run(opts, knf, out_dir)
    if as_json:
        print(json.dumps(result))
        return
    out.print(stage_table(result))
    st = result["modes"]["z0"]["stability"]
    out.print(
        f"z = 0: deterministic {st['deterministic']}, {st['outside_limits_before_clamp_pct']:.2f} % outside limits "
        f"before clamping, max |Δx| for a pose 1 mm / 0.5° away: median {st['change_for_1mm_0.5deg']['median']:.4f}, "
        f"p99 {st['change_for_1mm_0.5deg']['p99']:.4f} (normalised units)"
    )
    for f in result["files"] + [stage.RESULT_FILE]:
        out.print(f"wrote {where / f}", soft_wrap=True)


def stage_table(result: dict):
    from rich.table import Table

    table = Table(title=f"eval-knf {result['knf']}  ({result['protocol']['poses']} poses × "
                  f"{result['protocol']['samples_per_pose']} samples)")  # fmt: skip
    cols = ("latent", "variant", "pos mean / median / p90 [mm]", "rot mean / median / p90 [deg]",
            "outside limits [%]", "arm in body [%]", "diversity torso / arm", "ms / 1000")  # fmt: skip
    for c in cols:
        table.add_column(c, justify="left" if c in ("latent", "variant") else "right")
    for name, entry in result["modes"].items():
        for variant in [k for k, v in entry.items() if isinstance(v, dict) and "pos_mm" in v]:
            e = entry[variant]
            p, r, d = e["pos_mm"], e["rot_deg"], e["diversity"]
            table.add_row(
                name,
                variant,
                " / ".join(f"{p[k]:.3g}" for k in ("mean", "median", "p90")),
                " / ".join(f"{r[k]:.3g}" for k in ("mean", "median", "p90")),
                f"{e['outside_limits_pct']:.2f}",
                f"{e['self_collision_pct']:.2f}",
                f"{d['torso']:.3f} / {d['arm']:.3f}",
                f"{e['ms_per_1000']:.1f}",
            )
    return table


@app.command("sample-knf")
def sample_knf(
    knf: Annotated[str, typer.Option("--knf", help="knf artifact id or path, or a knf.safetensors file.")],
    poses: Annotated[Path, typer.Option("--poses", help="(M, 7) .npy of (x, y, z, qw, qx, qy, qz) in H.")],
    n: Annotated[int, typer.Option("--n", help="Samples per pose.")] = 10,
    out_path: Annotated[Path, typer.Option("--out", help="Output .npy: (M, n, 9) float32 partial references.")] = Path(
        "refs.npy"
    ),
    latent: Annotated[str, typer.Option(help="zero | gaussian | tanh (0.7·tanh(N(0, I)), Eq. 1) | uniform.")] = "tanh",
    scale: Annotated[
        Optional[float], typer.Option(help="Latent scale [default: 0.75 gaussian, 0.7 tanh/uniform].")
    ] = None,
    refine: Annotated[int, typer.Option("--refine", help="Damped-least-squares steps on each reference.")] = 0,
    clamp: Annotated[bool, typer.Option("--clamp/--no-clamp", help="Clip to the spec's limits.")] = True,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the latent draws.")] = 0,
    artifacts_dir: o.ArtifactsDir = None,
) -> None:
    """Partial references for given EE poses: (M, 7) poses → (M, n, 9) in the docs/design.md order."""
    import math

    import numpy as np
    import torch

    from pake.config import check_seed
    from pake.errors import PakeError
    from pake.knf import Knf, check_poses
    from pake.knf.decode import DEFAULT_SCALE
    from pake.output_paths import check_writable_file
    from pake_cli.app import out

    if latent not in DEFAULT_SCALE:
        raise PakeError(f"--latent {latent!r}: expected one of {list(DEFAULT_SCALE)}")
    if n <= 0:
        raise PakeError(f"--n {n}: expected a positive number of samples")
    if refine < 0:
        raise PakeError(f"--refine {refine}: expected >= 0")
    if scale is not None and not (math.isfinite(scale) and scale >= 0):
        raise PakeError(f"--scale {scale}: expected a finite latent scale >= 0")
    check_seed(seed, f"--seed {seed}")
    check_writable_file(out_path, "--out")
    try:
        arr = np.load(poses, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise PakeError(f"--poses {poses}: cannot read a .npy array ({exc})") from None
    target = check_poses(arr, f"--poses {poses}")
    root = o.artifacts_root(artifacts_dir)
    model = Knf.load(knf, root)  # a bare model file inside an artifact is checked with that artifact
    torch.set_num_threads(2)
    gen = torch.Generator().manual_seed(seed)
    refs = model.sample(target.float(), n, latent=latent, scale=scale, clamp=clamp, refine=refine, generator=gen)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    np.save(out_path, refs.numpy().astype(np.float32))
    out.print(f"wrote {out_path}: {tuple(refs.shape)} partial references", soft_wrap=True)


@bench_app.command("knf")
def bench_knf(
    as_json: Annotated[bool, typer.Option("--json", help="Print exactly one JSON object on stdout.")] = False,
    knf: Annotated[
        Optional[str],
        typer.Option("--knf", help="knf artifact or knf.safetensors file [default: an untrained local-profile flow]."),
    ] = None,
    artifacts_dir: o.ArtifactsDir = None,
    seconds: Annotated[float, typer.Option(help="Timing window per measurement [s].")] = 3.0,
    threads: Annotated[int, typer.Option(help="torch threads.")] = 2,
) -> None:
    """KNF training samples/s (bf16 vs float32), decode / refine throughput at batch 64 and 65536,
    and the system env's decode (16 rows, one thread) in ONNX Runtime vs torch."""
    from pake.bench.knf import bench_knf as run_bench
    from pake.bench.report import emit
    from pake_cli.app import err, out

    emit(run_bench(knf, str(o.artifacts_root(artifacts_dir)), seconds, threads), as_json, out, err)
