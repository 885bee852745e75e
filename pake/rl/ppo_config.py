"""PPO settings as data, shared by the LLC and HLC stages."""

from __future__ import annotations

from dataclasses import dataclass

from pake import ranges
from pake.config import added_field
from pake.errors import PakeError

# Learning rates above this are nonsense for PPO's Adam updates here: the largest any profile
# uses is 5e-4, and training diverges long before 1e-2.
MAX_LEARNING_RATE = 1e-2


@dataclass
class PPOConfig:
    total_timesteps: int = 20_000_000
    n_envs: int = 32  # 16 per worker: amortises the per-step policy inference in the main process
    n_workers: int = 2  # processes stepping the envs (one per core); 0 = in the main process
    n_steps: int = 256  # per env per rollout: batch = n_envs × n_steps = 8192
    batch_size: int = 2048
    n_epochs: int = 4
    learning_rate: float = 5e-4
    lr_final: float = 1e-4  # linear decay to this over total_timesteps
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.003
    vf_coef: float = 1.0  # rsl_rl value
    max_grad_norm: float = 1.0  # rsl_rl value
    target_kl: float = 0.05  # early stop of an update's epochs (SB3 has no adaptive-KL lr)
    log_std_init: float = -1.0
    pi: tuple[int, ...] = (256, 128)  # actor (Sec. III-C.1)
    vf: tuple[int, ...] = (512, 256, 128)  # critic (Sec. III-C.1)
    norm_reward: bool = True
    clip_obs: float = 10.0
    checkpoint_every: int = 10  # PPO iterations between checkpoints
    torch_threads: int = 2
    # Double-buffered rollouts (pake.rl.rollout): one half of the envs steps in the workers while
    # the main process computes the other half's actions. Same data, different interleaving, so
    # a run's figures differ from a serial one's: off for the runs it would change.
    overlap: bool = added_field(False)
    # Generalised state-dependent exploration (SB3's gSDE, Raffin et al. 2022): the action noise
    # is a linear map of the actor's last features, its matrix redrawn every ``sde_sample_freq``
    # steps (-1: once per rollout), so exploration is correlated in time instead of fresh at every
    # step. ``log_std_init`` then sets the map's entries, not the action std. Rollouts are serial.
    use_sde: bool = added_field(False)
    sde_sample_freq: int = added_field(-1)
    # Concurrent state estimation (pake.rl.estimator): the hidden sizes of a network regressing
    # the critic's base velocity from the actor's observation, fitted on every rollout with its
    # own Adam (estimator_lr, estimator_epochs passes of batch_size minibatches); the actor reads
    # its estimate. () = none.
    estimator: tuple[int, ...] = added_field(())
    estimator_lr: float = added_field(1e-3)
    estimator_epochs: int = added_field(2)
    # Critic warm-up: over the first ``critic_warmup_steps`` env steps of a run (of each stage-3
    # half-phase) PPO's updates train the critic alone and the action distribution stays as it
    # started, so the actor's first steps follow advantages from a critic that has seen returns.
    critic_warmup_steps: int = added_field(0)

    def validate(self, key: str) -> None:
        """Range checks before any env starts (``key``: where this config sits, e.g. ``ppo``)."""
        for name in ("total_timesteps", "n_envs", "n_steps", "batch_size", "n_epochs", "checkpoint_every",
                     "torch_threads"):  # fmt: skip
            ranges.at_least(f"{key}.{name}", getattr(self, name), 1)
        ranges.at_least(f"{key}.n_workers", self.n_workers, 0)
        if self.sde_sample_freq < -1 or self.sde_sample_freq == 0:
            raise PakeError(f"{key}.sde_sample_freq={self.sde_sample_freq}: expected -1 (once per rollout) or >= 1")
        if (self.n_envs * self.n_steps) % self.batch_size:
            raise PakeError(
                f"{key}.batch_size={self.batch_size}: must divide the rollout size n_envs × n_steps = "
                f"{self.n_envs * self.n_steps}"
            )
        ranges.between(f"{key}.learning_rate", self.learning_rate, 0.0, MAX_LEARNING_RATE, low_open=True)
        ranges.between(f"{key}.lr_final", self.lr_final, 0.0, MAX_LEARNING_RATE)
        ranges.between(f"{key}.gamma", self.gamma, 0.0, 1.0, low_open=True)
        ranges.share(f"{key}.gae_lambda", self.gae_lambda)
        ranges.between(f"{key}.clip_range", self.clip_range, 0.0, 1.0, low_open=True)
        for name in ("vf_coef", "max_grad_norm", "target_kl", "clip_obs"):
            ranges.positive(f"{key}.{name}", getattr(self, name))
        ranges.non_negative(f"{key}.ent_coef", self.ent_coef)
        ranges.finite(f"{key}.log_std_init", self.log_std_init)
        ranges.layer_sizes(f"{key}.pi", self.pi)
        ranges.layer_sizes(f"{key}.vf", self.vf)
        if self.estimator:
            ranges.layer_sizes(f"{key}.estimator", self.estimator)
        ranges.between(f"{key}.estimator_lr", self.estimator_lr, 0.0, MAX_LEARNING_RATE, low_open=True)
        ranges.at_least(f"{key}.estimator_epochs", self.estimator_epochs, 1)
        ranges.at_least(f"{key}.critic_warmup_steps", self.critic_warmup_steps, 0)
