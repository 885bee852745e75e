"""LLC commands: ``pake train-llc``, ``pake eval-llc``, ``pake render``, ``pake play`` and ``pake bench sim``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from pake.config import check_seed
from pake.errors import PakeError
from pake.robot.spec import DEFAULT_SPEC
from pake_cli import options as o
from pake_cli.app import app, bench_app, err, out


@app.command("train-llc")
def train_llc(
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
            help="Continue an interrupted run (what every rerun of the same config does; --force starts over).",
        ),
    ] = False,
    init_from: Annotated[
        Optional[str],
        typer.Option(
            "--init-from",
            metavar="ID_OR_PATH",
            help="Continue training a finished LLC (policy, normaliser, step counter, curriculum level, "
            "learning curve) up to ppo.total_timesteps in all; the result is a new artifact.",
        ),
    ] = None,
) -> None:
    """Pretrain the low-level imitation controller with PPO (asymmetric actor-critic, PyBullet).

    The LLC tracks base-velocity commands and torso (height, roll, pitch) commands while the arm
    holds the partial reference's joints (paper Sec. III-C). Checkpoints every few PPO iterations;
    a rerun continues an interrupted run, --force starts over. The local profile trains in legs,
    each continuing the one before (each leg an artifact; a shipped one is used by id): 10 M steps,
    on to 20 M with a looser curriculum tracking gate, on to 26 M, on to 32 M with whole-range arm
    targets in half of the episodes (those four on the 2020 robot), then leg 5 continues that LLC
    on the corrected robot to 40 M with whole-range arm targets in three episodes of four.
    Example: train a finished LLC further (of an earlier robot version too, layouts permitting):
    pake train-llc --init-from artifacts/pretrained/llc-local --set ppo.total_timesteps=48000000
    """
    from stages import train_llc as stage

    o.check_stamp(stamp)
    art = stage.run(
        o.stage_options(profile, artifacts_dir, seed, set_, force, no_shipped), resume=resume, init_from=init_from
    )
    o.write_stamp(stamp, art.id)


@bench_app.command("sim")
def bench_sim(
    as_json: Annotated[bool, typer.Option("--json", help="Print exactly one JSON object on stdout.")] = False,
    seconds: Annotated[float, typer.Option(help="Timing window per measurement [s].")] = 5.0,
    n_envs: Annotated[int, typer.Option(help="Envs in the vector env and PPO.")] = 32,
    workers: Annotated[int, typer.Option(help="Worker processes of the vector env.")] = 2,
    ppo_iterations: Annotated[int, typer.Option(help="Timed PPO iterations (after one warm-up).")] = 2,
) -> None:
    """Physics only vs full env step vs vector env vs end-to-end PPO, in one run.

    The env step is timed on a worker's batch (n_envs / workers envs in one LLCEnv, as training
    steps them) and on one env alone; throughputs count env steps per second."""
    from pake.bench.report import emit
    from pake.bench.sim import bench_sim as run_bench

    emit(run_bench(seconds, n_envs, workers, ppo_iterations), as_json, out, err)


@app.command("eval-llc")
def eval_llc(
    llc: Annotated[
        str,
        typer.Option(
            "--llc",
            help="LLC artifact id or path, or a training's partial directory (artifacts/llc/.partial-<id>, "
            "or a shipped llc-partial-<id>): its latest checkpoint, under the config it trains with.",
        ),
    ],
    episodes: Annotated[int, typer.Option(help="Seeded episodes (ignored with --commands).")] = 200,
    commands: Annotated[
        Optional[Path],
        typer.Option(
            "--commands", help="CSV/JSON rows of vx, vy, wz, h, roll, pitch (+ joint1..joint6), one per episode."
        ),
    ] = None,
    seed: o.Seed = None,
    workers: Annotated[int, typer.Option("--workers", "-j", help="Worker processes.")] = 2,
    artifacts_dir: o.ArtifactsDir = None,
    robot: Annotated[str, typer.Option(help="Robot spec the LLC was trained for.")] = DEFAULT_SPEC,
    out_dir: Annotated[
        Optional[Path], typer.Option("--out", help="Output folder [default: <artifacts>/reports/eval-llc-<id>].")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON on stdout.")] = False,
    curriculum: Annotated[
        float,
        typer.Option(
            "--curriculum",
            metavar="LAMBDA",
            help="Sample commands from the ranges at this curriculum factor (1 = the paper's full ranges; "
            "a training run's λ_c shows how it does on the ranges it has seen).",
        ),
    ] = 1.0,
    arm_uniform_prob: Annotated[
        float,
        typer.Option(
            "--arm-uniform-prob",
            metavar="P",
            help="Share of episodes with arm targets uniform over the arm's reference ranges (0 = near the "
            "home posture, the paper's LLC commands; 1 = the whole arm workspace, what the KNF decodes).",
        ),
    ] = 0.0,
    arm_avoid_body: Annotated[
        bool,
        typer.Option(
            "--arm-avoid-body",
            help="Redraw uniform arm targets that put the arm into the body, as the KNF's dataset does "
            "(the KNF never decodes them); without it they stay in, as the arm's joint ranges allow.",
        ),
    ] = False,
    moving_prob: Annotated[
        float,
        typer.Option(
            "--moving-prob",
            metavar="P",
            help="Share of episodes whose partial reference moves through waypoints of the same command "
            "distribution, held and eased in turn (0 = held all episode, the paper's protocol; 1 = always "
            "moving, like the KNF's references under moving EE targets).",
        ),
    ] = 0.0,
) -> None:
    """Evaluate an LLC: tracking errors (after 2 s settling), fall rate and power over seeded episodes."""
    import json

    from rich.table import Table

    from pake.artifacts import ArtifactStore
    from stages.eval_llc import LLCEvalConfig, evaluate_llc

    store = ArtifactStore(o.artifacts_root(artifacts_dir))
    cfg = LLCEvalConfig(
        episodes=episodes, seed=seed or 0, workers=workers, commands_file=commands, out_dir=out_dir,
        curriculum=curriculum, arm_uniform_prob=arm_uniform_prob, arm_avoid_body=arm_avoid_body,
        moving_prob=moving_prob,
    )  # fmt: skip
    res = evaluate_llc(llc, store, robot, cfg, err)
    if as_json:
        print(json.dumps(res))
        return
    table = Table(
        title=f"eval-llc {res['llc']}: {res['episodes']} episodes, fall rate {res['fall_rate']:.1%}, "
        f"arm touches the body in {res['arm_contact_rate']:.1%}"
    )
    for col in ("error", "unit", "mean ± std", "median", "p90"):
        table.add_column(col)
    for k, s in [*res["errors"].items(), ("vel_xy drift ‖mean‖", res["vel_xy_drift"])]:
        if s["mean"] is None:
            table.add_row(k, s["unit"], "n/a", "", "")
            continue
        table.add_row(k, s["unit"], f"{s['mean']:.3f} ± {s['std']:.3f}", f"{s['median']:.3f}", f"{s['p90']:.3f}")
    p = res["power_w"]
    table.add_row("power |τ·q̇|", "W", f"{p['mean']:.1f} ± {p['std']:.1f}", f"{p['median']:.1f}", f"{p['p90']:.1f}")
    out.print(table)
    for f in res["outputs"]:
        out.print(f"wrote {f}", soft_wrap=True)


def _command(vx, vy, wz, h, roll, pitch, arm: str | None = None) -> dict | None:
    """The flags' command: velocity and torso (all six or none: sampled), the arm's targets."""
    given = [v is not None for v in (vx, vy, wz, h, roll, pitch)]
    if any(given) and not all(given):
        raise PakeError("--vx/--vy/--wz/--h/--roll/--pitch: give all six or none (none samples a command)")
    command: dict = {"vel": [vx, vy, wz], "base": [h, roll, pitch]} if all(given) else {}
    if arm is not None:
        try:
            command["arm"] = [float(v) for v in arm.split(",")]
        except ValueError:
            raise PakeError(f"--arm {arm}: expected comma-separated joint angles [rad], e.g. 0,1.5,-1,0,0,0") from None
    return command or None


Vx = Annotated[Optional[float], typer.Option("--vx", help="Forward velocity command [m/s] (heading frame).")]
Vy = Annotated[Optional[float], typer.Option("--vy", help="Lateral velocity command [m/s].")]
Wz = Annotated[Optional[float], typer.Option("--wz", help="Yaw-rate command [rad/s].")]
H = Annotated[Optional[float], typer.Option("--h", help="Torso height command [m].")]
Roll = Annotated[Optional[float], typer.Option("--roll", help="Torso roll command [rad].")]
Pitch = Annotated[Optional[float], typer.Option("--pitch", help="Torso pitch command [rad].")]
Arm = Annotated[
    Optional[str],
    typer.Option(
        "--arm",
        metavar="Q1,...,Q6",
        help="Arm joint targets [rad], the spec's arm joints in order (default: the home posture; with "
        "no velocity and torso flags, those are sampled).",
    ),
]
Robot = Annotated[str, typer.Option(help="Robot spec the policy was trained for.")]


@app.command("render")
def render(
    llc: Annotated[Optional[str], typer.Option("--llc", help="LLC artifact id or path.")] = None,
    hlc: Annotated[
        Optional[str], typer.Option("--hlc", help="HLC artifact: the whole system tracking a Bézier EE trajectory.")
    ] = None,
    out_file: Annotated[Path, typer.Option("--out", help="Output .gif or .mp4.")] = Path("llc.gif"),
    seconds: Annotated[float, typer.Option(help="Duration [s].")] = 6.0,
    fps: Annotated[int, typer.Option(help="Frames per second of the video.")] = 20,
    seed: o.Seed = None,
    artifacts_dir: o.ArtifactsDir = None,
    robot: Robot = DEFAULT_SPEC,
    vx: Vx = None,
    vy: Vy = None,
    wz: Wz = None,
    h: H = None,
    roll: Roll = None,
    pitch: Pitch = None,
    arm: Arm = None,
) -> None:
    """Render a policy headless (TinyRenderer) to a GIF/MP4: an LLC with its commands overlaid,
    or (--hlc) the whole system tracking a random Bézier EE trajectory, the target drawn in red."""
    from pake.artifacts import ArtifactStore
    from stages.render import render_hlc, render_llc

    if (llc is None) == (hlc is None):
        raise PakeError("render: give exactly one of --llc or --hlc")
    if seed is not None:
        check_seed(seed, f"--seed {seed}")
    store = ArtifactStore(o.artifacts_root(artifacts_dir))
    if hlc is not None:
        path = render_hlc(hlc, store, robot, out_file, seconds, fps, seed or 0)
    else:
        command = _command(vx, vy, wz, h, roll, pitch, arm)
        path = render_llc(llc, store, robot, out_file, seconds, fps, seed or 0, command)
    out.print(f"wrote {path}", soft_wrap=True)


@app.command("play")
def play(
    llc: Annotated[str, typer.Option("--llc", help="LLC artifact id or path.")],
    gui: Annotated[bool, typer.Option("--gui", help="Open a PyBullet window (required: play is interactive).")] = False,
    seed: o.Seed = None,
    artifacts_dir: o.ArtifactsDir = None,
    robot: Robot = DEFAULT_SPEC,
    vx: Vx = None,
    vy: Vy = None,
    wz: Wz = None,
    h: H = None,
    roll: Roll = None,
    pitch: Pitch = None,
    arm: Arm = None,
) -> None:
    """Run a policy live in a PyBullet window (Ctrl-C to quit)."""
    from pake.artifacts import ArtifactStore
    from stages.render import play_llc

    if not gui:
        raise PakeError("play: pass --gui (a window is needed); for a headless video use `pake render`")
    if seed is not None:
        check_seed(seed, f"--seed {seed}")
    store = ArtifactStore(o.artifacts_root(artifacts_dir))
    play_llc(llc, store, robot, seed or 0, _command(vx, vy, wz, h, roll, pitch, arm))


@app.command("learning-curve")
def learning_curve(
    run: Annotated[str, typer.Argument(help="llc/hlc artifact id, or a run directory (a partial one too).")],
    artifacts_dir: o.ArtifactsDir = None,
    out_dir: Annotated[Optional[Path], typer.Option("--out", help="Folder for the PNGs [default: the run's].")] = None,
) -> None:
    """Plot reward, tracking errors, fall rate and λ_c against env steps from a run's learning curve."""
    from pake.artifacts import ArtifactStore
    from pake.output_paths import check_writable_dir
    from pake.rl.curves import plot_run

    path = Path(run)
    if not path.is_dir():
        store = ArtifactStore(o.artifacts_root(artifacts_dir))
        path = store.resolve(run)
        out_dir = out_dir or store.report_dir(path.name)
    if out_dir is not None:
        check_writable_dir(out_dir, "--out")
    for f in plot_run(path, out_dir):
        out.print(f"wrote {f}", soft_wrap=True)
