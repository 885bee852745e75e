"""``pake case-study``: the paper's case study (Sec. IV-C, Fig. 6), one ``case-study`` artifact.

For 30 s the whole system walks under velocity commands that follow Lissajous equations
(:class:`pake.hlc.schedule.LissajousSchedule`, spanning the full command ranges) while three EE
trajectories are introduced one after another, at 0, 10 and 20 s. The paper reports torso
velocity and partial reference tracked, and the EE error within 5 cm and 5° about 2 s after each
new trajectory. Outputs: ``timeseries.png`` (commanded vs actual velocity, torso height, roll,
pitch and the EE errors against time, switches marked), ``timeseries.csv`` (every LLC step),
``case_study.json`` (per trajectory: convergence time and mean errors), ``system.gif`` and
``case_study.md`` embedding them. A fall ends the run; when is recorded.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import torch

from pake import ranges
from pake.artifacts import Artifact, ArtifactStore
from pake.config import from_dict
from pake.errors import PakeError
from pake.eval.methods import METHODS, MethodInputs
from pake.eval.metrics import orientation_error, position_error
from pake.hlc.bezier import RationalBezier, sample_trajectory, uniform_references
from pake.hlc.env import HLCEnvConfig, SystemEnv
from pake.hlc.schedule import LissajousSchedule, PoseTrajectory
from pake.robot import DEFAULT_SPEC, load_spec
from stages.common import StageOptions, StageRun, resolve_config, summary_table

KIND = "case-study"
DURATION_S = 30.0  # Sec. IV-C: 30 s of walking
SWITCH_S = (0.0, 10.0, 20.0)  # Sec. IV-C: three EE trajectories, introduced at 0, 10 and 20 s
POS_TOL_M = 0.05  # Sec. IV-C: the EE error converges within 5 cm ...
ORI_TOL_DEG = 5.0  # ... and 5° (about 2 s after each new trajectory)
SETTLE_S = 2.0  # the settling time of the mean errors after each switch (Sec. IV-C, docs/design.md)
# The Lissajous constants are ours: 80 % of each full command range, periods in the ratio 3:4:6
# (a closed curve, repeating every 24 s), vx and vy in phase, wz a quarter period ahead.
FILL = 0.8
PERIODS_S = (8.0, 6.0, 4.0)  # vx, vy, wz
PHASES = (0.0, 0.0, math.pi / 2)  # rad
GIF_FPS = 4  # frames per second of the GIF: 120 frames for 30 s
GIF_SCALE = 0.75  # of the 480 × 360 renders: the overlay stays readable, the GIF a few MB
# The traces: what was commanded in a step, what the robot did by its end.
SERIES = ("vx", "vy", "wz", "height", "roll", "pitch")
TIME_DIGITS = 9  # step end times rounded so that k · dt lands on the switch times exactly


@dataclass
class VelocityScheduleConfig:
    """The Lissajous velocity schedule: v_i(t) = c_i + fill · w_i/2 · sin(2π t / period_i + φ_i)."""

    fill: float = FILL  # share of each full command range spanned (c_i, w_i: its middle and width)
    periods_s: tuple[float, ...] = PERIODS_S  # vx, vy, wz
    phases: tuple[float, ...] = PHASES  # rad

    def validate(self, key: str) -> None:
        ranges.between(f"{key}.fill", self.fill, 0.0, 1.0, low_open=True)
        for name in ("periods_s", "phases"):
            if len(getattr(self, name)) != len(SERIES[:3]):
                raise PakeError(f"{key}.{name}={list(getattr(self, name))}: expected 3 values (vx, vy, wz)")
        for i, p in enumerate(self.periods_s):
            ranges.positive(f"{key}.periods_s[{i}]", p)
        for i, phi in enumerate(self.phases):
            ranges.finite(f"{key}.phases[{i}]", phi)


@dataclass
class GifConfig:
    fps: int = GIF_FPS
    scale: float = GIF_SCALE

    def validate(self, key: str) -> None:
        ranges.at_least(f"{key}.fps", self.fps, 1)
        ranges.between(f"{key}.scale", self.scale, 0.0, 1.0, low_open=True)


@dataclass
class CaseStudyConfig:
    robot: str = DEFAULT_SPEC
    seed: int = 0
    method: str = "PAKE"
    duration_s: float = DURATION_S
    switch_s: tuple[float, ...] = SWITCH_S
    # "bezier": rational Bézier curves as in HLC training (pake/hlc/bezier.py), each over its
    # segment; "fixed": one target per segment, FK of a uniform random partial reference (Table I's).
    targets: Literal["bezier", "fixed"] = "bezier"
    pos_tol_m: float = POS_TOL_M
    ori_tol_deg: float = ORI_TOL_DEG
    settle_s: float = SETTLE_S
    velocity: VelocityScheduleConfig = field(default_factory=VelocityScheduleConfig)
    gif: GifConfig = field(default_factory=GifConfig)

    def validate(self) -> None:
        hlc_methods = [name for name, m in METHODS.items() if m.kind == "hlc"]
        if self.method not in hlc_methods:
            raise PakeError(f"method={self.method!r}: expected a method that runs an hlc artifact: {hlc_methods}")
        ranges.positive("duration_s", self.duration_s)
        s = list(self.switch_s)
        if not s or s[0] != 0.0 or any(b <= a for a, b in zip(s, s[1:])) or s[-1] >= self.duration_s:
            raise PakeError(
                f"switch_s={s}: expected increasing times, the first 0, all before duration_s={self.duration_s}"
            )
        ranges.positive("pos_tol_m", self.pos_tol_m)
        ranges.between("ori_tol_deg", self.ori_tol_deg, 0.0, 180.0, low_open=True)
        ranges.non_negative("settle_s", self.settle_s)

    def segments(self) -> list[tuple[float, float]]:
        """(start, end) of each trajectory's time."""
        return list(zip(self.switch_s, [*self.switch_s[1:], self.duration_s]))


PROFILES = {
    "smoke": {
        "duration_s": 3.0,
        "switch_s": [0.0, 1.0, 2.0],
        "settle_s": 0.2,
        "gif.fps": 2,
        "gif.scale": 0.25,
    },
    "local": {},
    "paper": {},
}


# ---- building blocks --------------------------------------------------------------------
def convergence_time(
    t: np.ndarray, pos_err: np.ndarray, ori_err: np.ndarray, start: float, end: float, pos_tol: float, ori_tol: float
) -> float | None:
    """Seconds after ``start`` from which both errors stay within their thresholds (position
    ≤ ``pos_tol``, orientation ≤ ``ori_tol``) until ``end``: the time of the first sample of the
    segment's last run of samples within both; None if its last sample is outside (or it has
    none). A sample at time t is the state at the end of a step, so the segment's samples are
    those with start < t ≤ end."""
    t = np.asarray(t, dtype=float)
    seg = (t > start) & (t <= end)
    ok = (np.asarray(pos_err)[seg] <= pos_tol) & (np.asarray(ori_err)[seg] <= ori_tol)
    if len(ok) == 0 or not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    first = 0 if len(bad) == 0 else int(bad[-1]) + 1
    return float(t[seg][first] - start)


def segment_trajectories(
    cfg: CaseStudyConfig, env: SystemEnv, rng: np.random.Generator
) -> list[tuple[float, PoseTrajectory]]:
    """(start, trajectory) of each segment: Bézier curves as in training, each spanning its
    segment, or fixed targets (constant curves)."""
    out: list[tuple[float, PoseTrajectory]] = []
    for start, end in cfg.segments():
        if cfg.targets == "bezier":
            traj = sample_trajectory(env.chain, env.robot, rng, end - start, env.cfg.bezier_weights)
        else:
            with torch.no_grad():
                pose = env.chain.pose(torch.as_tensor(uniform_references(env.robot, rng, 1)))[0].numpy()
            p, q = pose[:3], pose[3:]
            traj = RationalBezier(np.tile(p, (4, 1)), np.ones(4), q, q, end - start)
        out.append((start, traj))
    return out


@dataclass
class Trace:
    """Per LLC step: its end time, the commands in effect during it and the state at its end."""

    t: list[float] = field(default_factory=list)
    cmd: list[np.ndarray] = field(default_factory=list)  # vx, vy, wz, h, roll, pitch commanded
    act: list[np.ndarray] = field(default_factory=list)  # the same, as the robot did
    ee: list[tuple[float, float]] = field(default_factory=list)  # EE position [m], orientation [rad] errors
    frames: list[np.ndarray] = field(default_factory=list)
    fell_at_s: float | None = None

    def arrays(self) -> dict[str, np.ndarray]:
        n = len(self.t)
        cmd, act = np.reshape(self.cmd, (n, len(SERIES))), np.reshape(self.act, (n, len(SERIES)))
        ee = np.reshape(self.ee, (n, 2))
        return {"t": np.asarray(self.t), "cmd": cmd, "act": act, "ee_pos": ee[:, 0], "ee_ori": ee[:, 1]}


def step_errors(a: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Every step's tracking errors (docs/design.md): EE pose, planar velocity, yaw rate, torso."""
    d = a["act"] - a["cmd"]
    return {
        "ee_pos": a["ee_pos"],
        "ee_ori": a["ee_ori"],
        "vel_xy": np.hypot(d[:, 0], d[:, 1]),
        "yaw_rate": np.abs(d[:, 2]),
        "height": np.abs(d[:, 3]),
        "roll": np.abs(d[:, 4]),
        "pitch": np.abs(d[:, 5]),
    }


def _means(errs: dict[str, np.ndarray], mask: np.ndarray) -> dict[str, float | None]:
    return {k: (float(np.mean(v[mask])) if mask.any() else None) for k, v in errs.items()}


def summarize(trace: Trace, cfg: CaseStudyConfig) -> dict:
    """The JSON record: per trajectory, the convergence time and the mean errors over its segment
    (all of it, and after ``settle_s``); a segment the run did not finish (a fall) has no
    convergence time, one it did not reach no errors."""
    a = trace.arrays()
    errs, t = step_errors(a), a["t"]
    ori_tol = math.radians(cfg.ori_tol_deg)
    end_t = float(t[-1]) if len(t) else 0.0
    segments = []
    for k, (start, end) in enumerate(cfg.segments()):
        seg = (t > start) & (t <= end)
        finished = trace.fell_at_s is None or trace.fell_at_s > end
        conv = convergence_time(t, a["ee_pos"], a["ee_ori"], start, end, cfg.pos_tol_m, ori_tol) if finished else None
        segments.append(
            {
                "index": k,
                "start_s": start,
                "end_s": end,
                "reached": bool(seg.any()),
                "finished": bool(finished and end_t >= end - 1e-9),
                "convergence_s": conv,
                "mean": _means(errs, seg),
                "mean_settled": _means(errs, seg & (t > start + cfg.settle_s)),
            }
        )
    return {
        "method": cfg.method,
        "seed": cfg.seed,
        "duration_s": cfg.duration_s,
        "ran_s": end_t,
        "fell_at_s": trace.fell_at_s,
        "thresholds": {"pos_m": cfg.pos_tol_m, "ori_rad": ori_tol, "ori_deg": cfg.ori_tol_deg},
        "targets": cfg.targets,
        "trajectories": segments,
        "overall": _means(errs, np.ones(len(t), dtype=bool)),
    }


# ---- the run ----------------------------------------------------------------------------
def _snapshot_command(env: SystemEnv) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Env 0's commands for the coming step (copies: the env rewrites them after the step)."""
    c = env.llc.cmd
    return np.r_[c.vel[0], c.base[0]], c.ee_pos[0].copy(), c.ee_rot[0].copy()


def _frame(env: SystemEnv, marker: int, cfg: CaseStudyConfig, trace: Trace) -> np.ndarray:
    """A render of env 0 with the EE target drawn (stages/render.py's way), scaled down."""
    import pybullet as p
    from PIL import Image

    from pake.mdp.frames import rot_z
    from pake.sim.render import overlay, render_frame

    c, world = env.llc.ctx, env.llc.world
    target_w = rot_z(c.yaw) @ c.cmd.ee_pos + np.array([c.state.base_pos[0], c.state.base_pos[1], 0.0])
    p.resetBasePositionAndOrientation(marker, target_w.tolist(), [0, 0, 0, 1], physicsClientId=world.cid)
    t, (pos, ori) = trace.t[-1], trace.ee[-1]
    k = int(np.searchsorted(cfg.switch_s, t, side="right"))
    line = f"{cfg.method}  trajectory {k}/{len(cfg.switch_s)}  EE error {pos:.3f} m {math.degrees(ori):.1f} deg  t {t:.1f} s"
    img = Image.fromarray(overlay(render_frame(world, c), [line], bottom=True))
    size = (max(1, round(img.width * cfg.gif.scale)), max(1, round(img.height * cfg.gif.scale)))
    return np.asarray(img.resize(size, Image.Resampling.BILINEAR))


def rollout(env: SystemEnv, cfg: CaseStudyConfig, stage: StageRun) -> Trace:
    """One episode of ``duration_s`` on the schedule and trajectories, recorded step by step;
    frames for the GIF at ``gif.fps``; a fall ends it."""
    from stages.render import _target_marker

    dt = env.cfg.llc.world.control_dt
    every = max(1, round(1.0 / (cfg.gif.fps * dt)))
    marker = _target_marker(env.llc.world)
    trace, n = Trace(), int(round(cfg.duration_s / dt))
    with stage.progress() as bar:
        task = bar.add_task(KIND, total=n, rate="")
        for k in range(n):
            cmd, ee_pos, ee_rot = _snapshot_command(env)
            _, _, terminated, truncated, _ = env.step(None)
            c = env.llc.ctx
            trace.t.append(round((k + 1) * dt, TIME_DIGITS))
            trace.cmd.append(cmd)
            trace.act.append(np.r_[c.lin_vel_h[:2], c.ang_vel_h[2], c.torso])
            trace.ee.append((float(position_error(c.ee_pos_h, ee_pos)), float(orientation_error(c.ee_rot_h, ee_rot))))
            if k % every == 0:
                trace.frames.append(_frame(env, marker, cfg, trace))
            bar.update(task, advance=1, rate=f"t {trace.t[-1]:.1f} s")
            if terminated:
                trace.fell_at_s = trace.t[-1]
                stage.log(f"fell at {trace.fell_at_s:.2f} s: the run stops there")
            if terminated or truncated:
                break
    return trace


def run(opts: StageOptions, hlc_ref: str) -> Artifact:
    cfg: CaseStudyConfig = resolve_config(CaseStudyConfig, PROFILES, opts)
    spec = load_spec(cfg.robot)
    store = ArtifactStore(opts.artifacts_dir)
    hlc = store.load(hlc_ref, "hlc", robot_hash=spec.hash)
    if (why := METHODS[cfg.method].check(hlc.config)) is not None:
        raise PakeError(f"--hlc {hlc_ref}: method {cfg.method} cannot run it: it {why}")
    knf = store.load_input(hlc, "knf", "knf", robot_hash=spec.kinematic_hash)
    # The env the system was trained in; the episode lasts the case study (not the 6 s of Table I).
    env_cfg = from_dict(HLCEnvConfig, hlc.config["env"], source=f"hlc {hlc.path} config:")
    env_cfg.llc.episode_s = cfg.duration_s
    stage = StageRun(KIND, cfg, opts, inputs={"hlc": hlc, "knf": knf})
    if (done := stage.existing()) is not None:
        stage.console.print(f"[green]case-study {stage.id} is up to date[/] ({done.path})")
        return done
    root = stage.begin(fresh=True).dir
    env = METHODS[cfg.method].build(MethodInputs(spec, env_cfg, hlc.path, str(knf.path), str(store.root)))
    try:
        rng = np.random.default_rng(cfg.seed)
        schedule = LissajousSchedule.spanning(
            env_cfg.llc.commands, cfg.velocity.fill, cfg.velocity.periods_s, cfg.velocity.phases
        )
        env.reset(
            seed=cfg.seed,
            options={"velocity_schedule": schedule, "trajectories": segment_trajectories(cfg, env, rng)},
        )
        stage.log(
            f"{cfg.method}: {cfg.duration_s:g} s, trajectories at {list(cfg.switch_s)} s, Lissajous velocity commands: "
            + ", ".join(f"{n} {lo:+.2f}..{hi:+.2f}" for n, lo, hi in zip(SERIES, *schedule.bounds()))
        )
        trace = rollout(env, cfg, stage)
    finally:
        env.close()
    record = {**summarize(trace, cfg), "schedule": _schedule_record(schedule)}
    write_outputs(root, trace, record, cfg)
    art = stage.commit(
        {
            "fell_at_s": record["fell_at_s"],
            "ran_s": record["ran_s"],
            "convergence_s": [s["convergence_s"] for s in record["trajectories"]],
        }
    )
    stage.console.print(summary_table(f"case-study {art.id}", _summary_rows(record)))
    return art


def _schedule_record(s: LissajousSchedule) -> dict:
    low, high = s.bounds()
    return {
        "equation": "v_i(t) = c_i + a_i * sin(omega_i * t + phi_i), i = vx, vy, wz",
        "centre": list(s.centre),
        "amplitude": list(s.amplitude),
        "omega_rad_s": list(s.omega),
        "phase_rad": list(s.phase),
        "low": low.tolist(),
        "high": high.tolist(),
    }


def _summary_rows(record: dict) -> dict:
    fell = record["fell_at_s"]
    rows: dict = {"ran [s]": record["ran_s"], "fell at [s]": "no fall" if fell is None else fell}
    for s in record["trajectories"]:
        conv = s["convergence_s"]
        rows[f"trajectory {s['index']} convergence [s]"] = "never" if conv is None else conv
    return rows


# ---- outputs ----------------------------------------------------------------------------
def write_outputs(root: Path, trace: Trace, record: dict, cfg: CaseStudyConfig) -> None:
    from stages.render import write_video

    (root / "case_study.json").write_text(json.dumps(record, indent=2) + "\n")
    _write_csv(root / "timeseries.csv", trace)
    plot_timeseries(trace, record, cfg, root / "timeseries.png")
    write_video(trace.frames, root / "system.gif", cfg.gif.fps)
    (root / "case_study.md").write_text(markdown(record, cfg))


def _write_csv(path: Path, trace: Trace) -> None:
    a = trace.arrays()
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", *(f"cmd_{s}" for s in SERIES), *(f"act_{s}" for s in SERIES), "ee_pos_err", "ee_ori_err"])
        for i, t in enumerate(a["t"]):
            w.writerow(
                [f"{t:.2f}", *(f"{v:.5g}" for v in (*a["cmd"][i], *a["act"][i], a["ee_pos"][i], a["ee_ori"][i]))]
            )


def plot_timeseries(trace: Trace, record: dict, cfg: CaseStudyConfig, path: Path) -> None:
    """Fig. 6's panels: commanded (dashed) vs actual per quantity, then the EE errors with their
    thresholds; trajectory switches dotted, convergence green, a fall red."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a = trace.arrays()
    units = ("vx [m/s]", "vy [m/s]", "wz [rad/s]", "height [m]", "roll [rad]", "pitch [rad]")
    fig, axes = plt.subplots(4, 2, figsize=(12, 10), sharex=True)
    for i, (ax, label) in enumerate(zip(axes.flat, units)):
        ax.plot(a["t"], a["cmd"][:, i], "--", color="black", lw=1, label="commanded")
        ax.plot(a["t"], a["act"][:, i], color="tab:blue", lw=1, label="actual")
        ax.set_ylabel(label)
    axes.flat[0].legend(loc="upper right", fontsize=8)
    err_axes = axes.flat[6:]
    for ax, values, tol, label in zip(
        err_axes,
        (a["ee_pos"], np.degrees(a["ee_ori"])),
        (cfg.pos_tol_m, cfg.ori_tol_deg),
        ("EE position error [m]", "EE orientation error [deg]"),
    ):
        ax.plot(a["t"], values, color="tab:orange", lw=1)
        ax.axhline(tol, color="gray", lw=0.8)
        ax.set_ylabel(label)
        ax.set_yscale("log")
    for ax in axes.flat:
        for s in record["trajectories"]:
            ax.axvline(s["start_s"], color="gray", ls=":", lw=1)
            if s["convergence_s"] is not None and ax in err_axes:
                ax.axvline(s["start_s"] + s["convergence_s"], color="tab:green", lw=1)
        if record["fell_at_s"] is not None:
            ax.axvline(record["fell_at_s"], color="tab:red", lw=1.5)
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("t [s]")
    fig.suptitle(f"case study: {cfg.method}, Lissajous velocity commands, EE trajectories at {list(cfg.switch_s)} s")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _fmt(v: float | None, digits: int = 3) -> str:
    return "n/a" if v is None else f"{v:.{digits}f}"


def markdown(record: dict, cfg: CaseStudyConfig) -> str:
    fell = record["fell_at_s"]
    outcome = f"fell at {fell:.2f} s (the run stopped there)" if fell is not None else "did not fall"
    head = (
        "| trajectory | from [s] | convergence [s] | EE position [m] | EE orientation [deg] | planar velocity [m/s] "
        "| yaw rate [rad/s] | height [m] |\n|" + " --- |" * 8
    )
    rows = []
    for s in record["trajectories"]:
        m = s["mean_settled"]
        conv = "never" if s["convergence_s"] is None else f"{s['convergence_s']:.2f}"
        ori = None if m["ee_ori"] is None else math.degrees(m["ee_ori"])
        rows.append(
            f"| {s['index']} | {s['start_s']:g} | {conv} | {_fmt(m['ee_pos'])} | {_fmt(ori, 1)} | "
            f"{_fmt(m['vel_xy'])} | {_fmt(m['yaw_rate'])} | {_fmt(m['height'])} |"
        )
    return (
        f"# Case study (paper Sec. IV-C)\n\n{cfg.method}, seed {cfg.seed}: {cfg.duration_s:g} s under Lissajous "
        f"velocity commands, {len(cfg.switch_s)} EE trajectories ({cfg.targets}) introduced at "
        f"{', '.join(f'{s:g}' for s in cfg.switch_s)} s. The robot {outcome}.\n\n"
        f"Convergence: the time after a switch from which the EE error stays within {cfg.pos_tol_m * 100:g} cm and "
        f"{cfg.ori_tol_deg:g}° until the next one (the paper: about 2 s). Mean errors after {cfg.settle_s:g} s of "
        f"each trajectory:\n\n{head}\n" + "\n".join(rows) + "\n\n![time series](timeseries.png)\n\n"
        "![the system (EE target in red)](system.gif)\n"
    )
