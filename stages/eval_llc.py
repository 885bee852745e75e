"""``pake eval-llc``: seeded episodes over the full command ranges (or a commands file).

Reports mean ± std (and median, p90) across episodes of the planar-velocity, yaw-rate, height,
roll and pitch tracking errors and of the EE position / orientation error against the FK of the
commanded reference (in H), each an episode mean after the settling time (docs/design.md), the
fall rate, the share of episodes in which the arm touches the body, and the mean mechanical
power Σ|τ·q̇|; writes JSON, a per-episode CSV and a PNG of one episode's time series.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from pake.artifacts import ArtifactStore
from pake.artifacts.store import PARTIAL_RUN, read_partial_run
from pake.config import check_seed, from_dict
from pake.errors import PakeError
from pake.eval.metrics import summarize as stats
from pake.llc.commands_file import load_commands
from pake.llc.env import ERROR_NAMES, LLCEnv, LLCEnvConfig
from pake.mdp.commands import Commands, CommandSampler
from pake.mdp.curriculum import range_growth
from pake.output_paths import check_writable_dir
from pake.rl.callbacks import CHECKPOINT_DIR, load_checkpoint_state
from pake.rl.frozen import FrozenPolicy
from pake.robot import load_spec
from pake.workers import worker_pool
from stages.common import note_other_robot, note_robot_version

ERRORS = ERROR_NAMES
UNITS = {
    "vel_xy": "m/s", "yaw_rate": "rad/s", "height": "m", "roll": "rad", "pitch": "rad", "ref_ee_pos": "m", "ref_ee_ori": "rad"
}  # fmt: skip


LOCKSTEP = 16  # episodes a worker runs at once in one batched env (one policy inference per step)


def _run_episodes(job: tuple) -> list[dict]:
    """One worker's episodes, ``LOCKSTEP`` at a time in one batched LLC env. Each episode is
    seeded on its own, so the grouping changes no commands; once the queue is empty, slots
    without an episode step on idle (their results unused)."""
    llc_dir, robot, env_cfg, items, trace_index, u = job
    import torch

    torch.set_num_threads(1)
    policy = FrozenPolicy.load(llc_dir)
    env = LLCEnv(load_spec(robot), env_cfg, num_envs=min(LOCKSTEP, len(items)))
    env.set_curriculum(1.0)
    dt = env_cfg.world.control_dt
    queue, active, records = list(items), {}, []
    obs = {k: np.zeros((env.num_envs, *space.shape), np.float32) for k, space in env.observation_space.items()}

    def start(j: int) -> None:
        index, seed, cmd = item = queue.pop(0)
        motion = episode_motion(env.sampler, seed, u, cmd, env.max_steps, dt)
        first, _ = env.reset_env(j, seed=seed, options={"commands": cmd, "motion": motion})
        for k in obs:
            obs[k][j] = first[k]
        active[j] = (item, [] if index == trace_index else None)

    for j in range(env.num_envs):
        start(j)
    while active:
        step_obs, _, terminated, truncated, infos = env.step_batch(policy(obs))
        for k in obs:
            obs[k][:] = step_obs[k]
        c = env.context
        for j, (_, trace) in active.items():
            if trace is not None:
                trace.append(
                    [env.steps[j] * dt, *c.lin_vel_h[j, :2], c.ang_vel_h[j, 2], c.height[j], c.roll[j], c.pitch[j]]
                    + [*env.cmd.vel[j], *env.cmd.base[j]]  # the commands of the step (a moving reference moves)
                )
        for j in np.flatnonzero(terminated | truncated):
            if j not in active:
                continue
            (index, seed, cmd), trace = active.pop(j)
            records.append(_record(index, seed, cmd, infos[j]["llc_episode"], trace))
            if queue:
                start(j)
    env.close()
    return records


def _policy(llc_ref: str, store: ArtifactStore, spec, console) -> tuple[str, Path, dict, int | None]:
    """(id, policy directory, config, steps) of ``--llc``: a finished artifact (id or path, its
    files hash-checked; steps None), or a training's partial directory, whose latest checkpoint
    is evaluated under the config it trains with (:data:`~pake.artifacts.store.PARTIAL_RUN`)."""
    if (Path(llc_ref) / PARTIAL_RUN).is_file():
        run = read_partial_run(Path(llc_ref), "llc", "--llc")
        state = load_checkpoint_state(run.path)
        if state is None:
            raise PakeError(f"--llc {llc_ref}: a partial llc run with no checkpoint yet")
        console.print(f"llc {run.id}: the partial run's checkpoint at {int(state['num_timesteps']):,} env steps")
        if run.robot is not None:  # a run described before the robot was recorded: not known
            note_robot_version(console, f"llc {run.id}", run.robot.get("hash"), spec, "llc")
        return run.id, run.path / CHECKPOINT_DIR, run.config, int(state["num_timesteps"])
    llc = store.load(llc_ref, "llc")
    note_other_robot(console, llc, spec, "llc")
    return llc.id, llc.path, llc.config, None


def episode_motion(sampler: CommandSampler, seed: int, u: float, cmd: Commands, steps: int, dt: float):
    """The episode's moving reference (``--moving-prob``; None: held), from a stream of its own
    seeded by the episode's seed, so the commands are those of the same seed with held references."""
    return sampler.motion(np.random.default_rng((seed, 1)), u, cmd, steps, dt)


def _record(index: int, seed: int, cmd: Commands, ep: dict, trace: list | None) -> dict:
    rec = {
        "episode": index,
        "seed": seed,
        **dict(zip(("vx", "vy", "wz"), cmd.vel.tolist())),
        **dict(zip(("h", "roll_cmd", "pitch_cmd"), cmd.base.tolist())),
        **{f"err_{k}": ep["errors"][k] for k in ERRORS},
        "vel_xy_drift": ep["vel_xy_drift"],
        "fell": ep["fell"],
        "arm_contact": ep["arm_contact"],
        "length": ep["length"],
        "power": ep["power"],
    }
    if trace is not None:
        rec["trace"] = [[float(v) for v in row] for row in trace]
    return rec


def _ranges_label(curriculum: float) -> str:
    if curriculum == 1.0:
        return "uniform over the full command ranges"
    return f"uniform over the command ranges at curriculum factor {curriculum}"


@dataclass
class LLCEvalConfig:
    """What ``pake eval-llc`` runs: how many seeded episodes, on how many workers, with which
    commands, and where the report goes (None: the artifact root's ``eval-llc-<id>``).

    ``curriculum``: sample the commands from the ranges at this curriculum factor λ_c (1: the
    paper's full ranges, the evaluation distribution; lower: how a policy does on the ranges it
    has been trained on so far). ``arm_uniform_prob``: the share of episodes with arm targets
    over the whole arm range (whatever the LLC was trained with, so that LLCs compare);
    ``arm_avoid_body``: those targets are drawn clear of the body, as the KNF's dataset is.
    ``moving_prob``: the share of episodes whose partial reference moves through waypoints
    (pake/mdp/reference_motion.py; 0: every reference held, the paper's protocol).
    ``commands_file``: the episodes' commands from a file instead (one episode each)."""

    episodes: int = 200
    seed: int = 0
    workers: int = 2
    commands_file: Path | None = None
    out_dir: Path | None = None
    curriculum: float = 1.0
    arm_uniform_prob: float = 0.0
    arm_avoid_body: bool = False
    moving_prob: float = 0.0

    def check(self) -> None:
        """The flags' ranges, before the LLC is hashed and the episodes run."""
        if self.episodes <= 0:
            raise PakeError(f"--episodes {self.episodes}: expected a positive number")
        if self.workers < 1:
            raise PakeError(f"--workers {self.workers}: expected at least 1 worker process")
        check_seed(self.seed, f"--seed {self.seed}")
        if self.out_dir is not None:
            check_writable_dir(self.out_dir, "--out")
        if not 0.0 <= self.arm_uniform_prob <= 1.0:
            raise PakeError(f"--arm-uniform-prob {self.arm_uniform_prob}: expected a share in [0, 1]")
        if not 0.0 <= self.moving_prob <= 1.0:
            raise PakeError(f"--moving-prob {self.moving_prob}: expected a share in [0, 1]")


def evaluate_llc(llc_ref: str, store: ArtifactStore, robot: str, cfg: LLCEvalConfig, console) -> dict:
    """Run ``cfg``'s episodes with the LLC ``llc_ref`` (id or path) on ``robot``; returns the
    summary that ``eval_llc.json`` holds, with the paths it wrote under ``outputs``."""
    cfg.check()
    episodes, seed, workers, curriculum = cfg.episodes, cfg.seed, cfg.workers, cfg.curriculum
    commands_file, out_dir = cfg.commands_file, cfg.out_dir
    arm_uniform_prob, arm_avoid_body = cfg.arm_uniform_prob, cfg.arm_avoid_body
    spec = load_spec(robot)
    llc_id, llc_dir, config, steps = _policy(llc_ref, store, spec, console)
    if out_dir is None:
        out_dir = store.report_dir(f"eval-llc-{llc_id}" + ("" if steps is None else f"-at-{steps}"))
        check_writable_dir(out_dir, "--artifacts-dir")
    env_cfg = from_dict(LLCEnvConfig, config["env"], source=f"llc {llc_ref} config:")
    if not env_cfg.curriculum.initial <= curriculum <= 1.0:
        raise PakeError(f"--curriculum {curriculum}: expected λ_c in [{env_cfg.curriculum.initial}, 1]")
    # Full command ranges, uniformly (no standing share): the evaluation distribution.
    env_cfg = replace(
        env_cfg,
        commands=replace(
            env_cfg.commands,
            standing_prob=0.0,
            arm_uniform_prob=arm_uniform_prob,
            arm_avoid_body=arm_avoid_body,
            moving_prob=cfg.moving_prob,
        ),
    )
    sampler = CommandSampler(spec, env_cfg.commands)
    if commands_file is not None:
        cmds: list[Commands] = load_commands(commands_file, sampler)
        episodes = len(cmds)
    u = range_growth(env_cfg.curriculum, curriculum)
    if commands_file is None:
        rng = np.random.default_rng(seed)
        cmds = [sampler.sample(rng, u=u) for _ in range(episodes)]
    items = [(i, seed * 100_003 + i, c) for i, c in enumerate(cmds)]
    jobs = [(llc_dir, robot, env_cfg, items[w::workers], 0, u) for w in range(workers) if items[w::workers]]
    console.print(f"evaluating llc {llc_id}: {episodes} episodes of {env_cfg.episode_s:.0f} s on {len(jobs)} worker(s)")
    if len(jobs) == 1:
        results = [_run_episodes(jobs[0])]
    else:
        with worker_pool(len(jobs)) as pool:  # Ctrl-C: one line from the parent, the workers end with it
            results = pool.map(_run_episodes, jobs)
    records = sorted((r for group in results for r in group), key=lambda r: r["episode"])
    trace = next(r.pop("trace") for r in records if "trace" in r)
    summary = {
        "llc": llc_id,
        "partial_run_steps": steps,  # None: a finished artifact; else the checkpoint's env steps
        "episodes": episodes,
        "seed": seed,
        "commands": str(commands_file) if commands_file else _ranges_label(curriculum),
        "arm_uniform_prob": arm_uniform_prob,
        "arm_avoid_body": arm_avoid_body,
        "moving_prob": cfg.moving_prob,
        "settle_s": env_cfg.settle_s,
        "episode_s": env_cfg.episode_s,
        "errors": {k: {**stats(np.array([r[f"err_{k}"] for r in records], float)), "unit": UNITS[k]} for k in ERRORS},
        "vel_xy_drift": {**stats(np.array([r["vel_xy_drift"] for r in records], float)), "unit": "m/s"},
        "fall_rate": float(np.mean([r["fell"] for r in records])),
        "arm_contact_rate": float(np.mean([r["arm_contact"] for r in records])),
        "power_w": stats(np.array([r["power"] for r in records], float)),
    }
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "eval_llc.json").write_text(json.dumps(summary, indent=2) + "\n")
    with open(out_dir / "episodes.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(records[0]))
        w.writeheader()
        w.writerows(records)
    plot_trace(np.array(trace), out_dir / "episode0.png", env_cfg.settle_s)
    summary["outputs"] = [str(out_dir / n) for n in ("eval_llc.json", "episodes.csv", "episode0.png")]
    return summary


def plot_trace(trace: np.ndarray, path: Path, settle_s: float) -> None:
    """Episode 0: each tracked quantity and its command over time (a moving reference moves)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = ["vx [m/s]", "vy [m/s]", "wz [rad/s]", "height [m]", "roll [rad]", "pitch [rad]"]
    fig, axes = plt.subplots(2, 3, figsize=(13, 6), sharex=True)
    for i, ax in enumerate(axes.flat):
        ax.plot(trace[:, 0], trace[:, i + 1], label="actual")
        ax.plot(trace[:, 0], trace[:, i + 7], color="tab:red", ls="--", label="command")
        ax.axvspan(0, settle_s, color="0.9", label="settling")
        ax.set_title(names[i])
        ax.grid(alpha=0.3)
    axes[1, 0].set_xlabel("time [s]")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("LLC tracking, episode 0 (heading frame)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
