"""``pake train-llc``: pretrain the low-level imitation controller (paper Sec. III-C).

SB3 PPO with the asymmetric actor-critic on :class:`pake.llc.env.LLCEnv`, vectorised as one
worker process per core stepping a batch of envs; observation (and reward) normalisation is
saved with the policy. Checkpoints land in the artifact's partial directory; rerunning the same
command continues the step counter, the curriculum and the learning curve from the last one
(with or without ``--resume``; only ``--force`` starts over).
"""

from __future__ import annotations

import dataclasses
import functools
import json
from dataclasses import dataclass, field

from pake.artifacts import Artifact, ArtifactStore
from pake.errors import PakeError
from pake.llc.env import LLCEnv, LLCEnvConfig
from pake.mdp.curriculum import Curriculum, passes_gate
from pake.rl.ppo_config import PPOConfig
from pake.robot import DEFAULT_SPEC, load_spec
from stages.common import StageOptions, StageRun, note_other_robot, resolve_config
from stages.policy_stage import (
    PolicyTraining,
    WarmStart,
    commit,
    finished_metrics,
    open_run,
    policy_run_started,
    save_summary,
)

KIND = "llc"
LABEL = "train-llc"


def locomotion_ppo() -> PPOConfig:
    """PPO of a 100 Hz whole-body policy (the LLC, Umi-on-Legs). Initial action std e^-0.5 ≈ 0.6
    (× 0.25 rad action scale): e^-1 explored too little to leave the standing optimum. γ = 0.995:
    a 2 s horizon at the paper's 100 Hz policy rate (legged_gym's 0.99 at 50 Hz); with 0.99 (1 s)
    a topple foreseen more than a second ahead cost the policy almost nothing."""
    return PPOConfig(log_std_init=-0.5, gamma=0.995)


@dataclass
class LLCTrainConfig:
    robot: str = DEFAULT_SPEC
    seed: int = 0
    env: LLCEnvConfig = field(default_factory=LLCEnvConfig)
    ppo: PPOConfig = field(default_factory=locomotion_ppo)


PROFILES = {
    "smoke": {
        "ppo.total_timesteps": 2048,
        "ppo.n_envs": 4,
        "ppo.n_workers": 2,
        "ppo.n_steps": 256,
        "ppo.batch_size": 512,
        "ppo.n_epochs": 2,
        "ppo.checkpoint_every": 1,
        "env.episode_s": 2.0,
        "env.settle_s": 0.5,
    },
    # Sized to finish in one ~2 h sitting on 2 cores (≈ 1.5 k env steps/s); resumable anyway.
    "local": {"ppo.total_timesteps": 10_000_000},
    # The paper pretrains for ≈ 9 B steps on a GPU (Sec. IV-A); here: many cores, many envs.
    "paper": {
        "ppo.total_timesteps": 9_000_000_000,
        "ppo.n_envs": 256,
        "ppo.n_workers": 16,
        "ppo.n_steps": 128,
        "ppo.batch_size": 8192,
    },
}


# A profile's later legs: each continues the leg before (as ``--init-from`` would) with these
# settings on top of the profile's and the user's; a leg with ``"init"`` continues that LLC
# instead (an artifact id, shipped), which may have been trained on an earlier version of the
# robot with the same observation and action layouts.
# The local LLC was trained so, in runs of a few hours each: 10 M steps with the tracking gate at 0.65, which
# held λ_c near 0.6 for its last 6 M steps, then on to 20 M with the gate at 0.6 so that the
# curriculum reaches the full ranges (λ_c ≈ 1 from 18 M on), then on to 26 M on the full ranges,
# then on to 32 M with half of the episodes' arm targets uniform over the arm's reference ranges
# (the KNF decodes whole-workspace arm postures, which the 26 M LLC fell under) and the gate back
# at its default (λ_c stays at 1). Those four legs ran on pybullet_data's 2020 Aliengo; leg 5
# continues the 32 M LLC on Unitree's current Aliengo (heavier trunk, rotors, rated joints,
# configured friction, arm–body contact) with three episodes in four reaching over the whole arm
# range, where the 32 M LLC fell most. Leg 6 continues leg 5 with a state estimator in the
# actor's input and moving arm references in half of the episodes (docs/llc.md#leg-6-the-state-estimator-and-moving-references).
# Leg 4 of the 2020 robot (its evaluations: docs/llc.md#results).
PREVIOUS_ROBOT_LLC = "local-fbc6e7c82c"
LEGS: dict[str, list[dict]] = {
    "local": [
        {"ppo.total_timesteps": 20_000_000, "env.curriculum.gate_tracking": 0.6},
        {"ppo.total_timesteps": 26_000_000, "env.curriculum.gate_tracking": 0.6},
        {"ppo.total_timesteps": 32_000_000, "env.commands.arm_uniform_prob": 0.5, "ppo.overlap": True},
        {
            "init": PREVIOUS_ROBOT_LLC,
            "ppo.total_timesteps": 40_000_000,
            "env.commands.arm_uniform_prob": 0.75,
            "ppo.overlap": True,
        },
        {
            "ppo.total_timesteps": 50_000_000,
            "env.commands.arm_uniform_prob": 0.75,
            "env.commands.moving_prob": 0.5,
            "ppo.estimator": [128, 64],
            "ppo.overlap": True,
        },
    ],
}


def leg_options(opts: StageOptions, leg: dict) -> StageOptions:
    """The options of a later leg: the profile's and the user's ``--set`` and then the leg's."""
    settings = {k: v for k, v in leg.items() if k != "init"}
    return dataclasses.replace(
        opts, overrides=[*opts.overrides, *(f"{k}={json.dumps(v)}" for k, v in settings.items())]
    )


def profile_legs(opts: StageOptions) -> tuple[list[StageOptions], list[StageRun], list[str | None]]:
    """The profile's legs: their options, their runs (each known by id; its input is the leg
    before or the leg's ``init``) and the ``init`` each names (None: the leg before)."""
    plan = [{}] + LEGS.get(opts.profile, [])
    legs = [opts] + [leg_options(opts, leg) for leg in plan[1:]]
    inits: list[str | None] = [leg.get("init") for leg in plan]
    stages: list[StageRun] = []
    for leg, init in zip(legs, inits):
        cfg = resolve_config(LLCTrainConfig, PROFILES, leg)
        source = init or (stages[-1].id if stages else None)
        stages.append(StageRun(KIND, cfg, leg, input_ids={"init": source} if source else None))
    return legs, stages, inits


def curriculum_gate(env: LLCEnvConfig, summary: dict) -> bool:
    """The curriculum advances while recent episodes track velocity and stay upright."""
    scale = env.rewards.velocity_tracking
    tracking = summary.get("term_velocity_tracking")
    return passes_gate(
        env.curriculum, tracking / scale if tracking is not None and scale else None, summary.get("fall_rate")
    )


def make_env(robot: str, env_cfg: LLCEnvConfig, index: int) -> LLCEnv:
    return LLCEnv(load_spec(robot), env_cfg)


def make_batch(robot: str, env_cfg: LLCEnvConfig, indices: list[int]) -> LLCEnv:
    """One env object for ``indices``: a worker's envs, stepped as one batch."""
    return LLCEnv(load_spec(robot), env_cfg, num_envs=len(indices))


def env_fn(cfg: LLCTrainConfig):
    return functools.partial(make_env, cfg.robot, cfg.env)


def batch_fn(cfg: LLCTrainConfig):
    return functools.partial(make_batch, cfg.robot, cfg.env)


def warm_start(opts: StageOptions, cfg: LLCTrainConfig, ref: str) -> Artifact:
    """The finished LLC a run continues from (``--init-from``): fewer steps than this run's
    budget. Its policy, normaliser, step counter, curriculum level and learning curve carry over,
    so runs of a few hours each add up to one longer training. An LLC of another version of
    the robot continues too, as long as its observation and action layouts are this robot's
    (checked when its policy is loaded onto this run's env)."""
    init = find_llc(opts, ref)
    note_other_robot(opts.console, init, load_spec(cfg.robot), "--init-from")
    steps = int(init.metrics.get("env_steps", 0))
    if steps >= cfg.ppo.total_timesteps:
        raise PakeError(
            f"--init-from {ref}: it has trained {steps:,} env steps, ppo.total_timesteps={cfg.ppo.total_timesteps:,} "
            "leaves nothing to train (the budget counts the steps carried over); raise it"
        )
    return init


def find_llc(opts: StageOptions, ref: str) -> Artifact:
    """An LLC by id or path: in the artifact store, else shipped in ``pretrained/`` (any robot)."""
    return ArtifactStore(opts.artifacts_dir).load(ref, KIND)


def run(opts: StageOptions, resume: bool = False, init_from: str | None = None) -> Artifact:
    """The profile's run and then its later legs (:data:`LEGS`); with ``init_from`` only the one
    run continuing that LLC. Each leg is an artifact of its own; training starts after the latest
    leg that is built or shipped, so a shipped last leg needs none of the earlier ones.
    ``resume`` (the CLI's --resume) changes nothing: every rerun continues an interrupted run."""
    if init_from is not None:
        return run_leg(opts, init_from)
    legs, stages, inits = profile_legs(opts)
    art, start = None, 0
    for k in reversed(range(len(stages))):
        if (art := stages[k].existing() or stages[k].shipped()) is not None:
            stages[k].console.print(f"[green]llc {art.id} (leg {k + 1} of {len(legs)}) is up to date[/] ({art.path})")
            start = k + 1
            break
        if inits[k] is not None:  # this leg starts from a named LLC, not from the legs before it
            start = k
            break
    if art is None and start == 0:
        art, start = run_leg(legs[0]), 1
    for k in range(start, len(legs)):
        art = run_leg(legs[k], inits[k] or str(art.path))
    return art


def run_leg(opts: StageOptions, init_from: str | None = None) -> Artifact:
    cfg: LLCTrainConfig = resolve_config(LLCTrainConfig, PROFILES, opts)
    init = warm_start(opts, cfg, init_from) if init_from else None
    stage = StageRun(KIND, cfg, opts, {"init": init} if init else None)
    if (done := stage.existing() or stage.shipped()) is not None:
        stage.console.print(f"[green]llc {stage.id} is up to date[/] ({done.path}); --force retrains it")
        return done
    root = open_run(stage, policy_run_started)
    if (finished := finished_metrics(root)) is not None:  # killed between the last save and the commit
        stage.log("the partial run had finished: committing it")
        return finish(stage, root, finished)
    training = PolicyTraining(
        stage, cfg.ppo, cfg.seed, env_fn(cfg), batch_fn(cfg), LABEL, LLCEnv.EPISODE_KEY,
        curriculum=lambda level: Curriculum(cfg.env.curriculum, functools.partial(curriculum_gate, cfg.env), level),
    )  # fmt: skip
    steps, cb, curriculum = training.train(root, WarmStart(init) if init else None)
    metrics = {
        "env_steps": steps,
        "wall_s": round(cb.wall_s, 1),
        "curriculum": curriculum.factor,
        "curriculum_level": cb.level,
        **cb.summary(),
    }
    save_summary(root, metrics)
    return finish(stage, root, metrics)


def finish(stage: StageRun, root, metrics: dict) -> Artifact:
    rows = {k: v for k, v in metrics.items() if k.startswith(("err_", "fall", "reward"))}
    return commit(stage, root, metrics, LABEL, rows)
