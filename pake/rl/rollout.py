"""Double-buffered rollout collection: PPO whose rollouts keep the workers busy.

In SB3's loop every step is serial: the workers step all envs, then wait while the main process
normalises the observations, runs the policy and fills the rollout buffer (≈ a third of a
rollout step on 2 cores, see ``pake bench sim``). Here the envs are split in two parts (half of
every worker's envs each) and the parts are pipelined: while part 0 steps, the main process
computes part 1's actions, and the other way round. The transitions and the normaliser's
running statistics (updated part by part, which merges to the same statistics) are SB3's; a
part is normalised with the statistics of the parts stepped so far, not of the whole step, and
the policy draws its noise part by part, so a run is not bit-identical to a serial one.
"""

from __future__ import annotations

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.buffers import DictRolloutBuffer, RolloutBuffer
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.utils import obs_as_tensor
from stable_baselines3.common.vec_env import VecEnv, VecNormalize

from pake.rl.vec_env import BatchedSubprocVecEnv


def _normalized_part(
    norm: VecNormalize, idx: np.ndarray, obs: dict, rewards: np.ndarray, dones: np.ndarray, infos: list
):
    """What :meth:`VecNormalize.step_wait` does, for the envs ``idx`` only."""
    if norm.training and norm.norm_obs:
        assert norm.norm_obs_keys is not None and isinstance(norm.obs_rms, dict)  # dict observations
        for key in norm.norm_obs_keys:
            norm.obs_rms[key].update(obs[key])
    normalized = norm.normalize_obs(obs)
    if norm.training:
        norm.returns[idx] = norm.returns[idx] * norm.gamma + rewards
        norm.ret_rms.update(norm.returns[idx])
    rewards = norm.normalize_reward(rewards)
    for info, done in zip(infos, dones):
        if done and "terminal_observation" in info:
            info["terminal_observation"] = norm.normalize_obs(info["terminal_observation"])
    norm.returns[idx[dones]] = 0.0
    return normalized, rewards


class OverlappedPPO(PPO):
    """SB3 PPO with double-buffered rollouts when its env is a VecNormalize over a
    :class:`BatchedSubprocVecEnv` with workers and dict observations; otherwise SB3's own loop."""

    def _overlappable(self, env: VecEnv) -> BatchedSubprocVecEnv | None:
        """The batched env under ``env`` if its rollouts can be double-buffered, else None."""
        inner = getattr(env, "venv", None)
        if not (isinstance(env, VecNormalize) and isinstance(inner, BatchedSubprocVecEnv)):
            return None
        ok = (
            inner.local is None
            and (not env.norm_obs or isinstance(env.obs_rms, dict))
            and all(len(p) for p in inner.part_indices)
            and not self.use_sde
        )
        return inner if ok else None

    def _act(self, obs: dict):
        with th.no_grad():
            actions, values, log_probs = self.policy(obs_as_tensor(obs, self.device))
        actions = actions.cpu().numpy()
        space = self.action_space
        assert isinstance(space, spaces.Box)
        return actions, values.flatten(), log_probs, np.clip(actions, space.low, space.high)

    def collect_rollouts(
        self, env: VecEnv, callback: BaseCallback, rollout_buffer: RolloutBuffer, n_rollout_steps: int
    ) -> bool:
        inner = self._overlappable(env)
        if inner is None or not isinstance(env, VecNormalize):
            return super().collect_rollouts(env, callback, rollout_buffer, n_rollout_steps)
        # Dict observations (a BatchedSubprocVecEnv's), hence SB3's dict buffer and a Box action space.
        assert isinstance(self._last_obs, dict) and isinstance(rollout_buffer, DictRolloutBuffer)
        assert isinstance(self.action_space, spaces.Box)
        parts = inner.part_indices
        n = env.num_envs
        self.policy.set_training_mode(False)
        rollout_buffer.reset()
        callback.on_rollout_start()

        obs = {k: v.copy() for k, v in self._last_obs.items()}  # normalised, all envs
        starts = np.asarray(self._last_episode_starts, dtype=bool).copy()
        keys = list(obs)
        actions = np.zeros((n, *self.action_space.shape), dtype=np.float32)
        values, log_probs = th.zeros(n), th.zeros(n)
        for p, idx in enumerate(parts):  # prime the pipeline
            a, v, lp, clipped = self._act({k: obs[k][idx] for k in keys})
            actions[idx], values[idx], log_probs[idx] = a, v, lp
            inner.step_part_async(p, clipped)

        for step in range(n_rollout_steps):
            last = step == n_rollout_steps - 1
            new_obs = {k: np.zeros_like(v) for k, v in obs.items()}
            rewards = np.zeros(n, dtype=np.float32)
            dones = np.zeros(n, dtype=bool)
            infos: list[dict] = [{} for _ in range(n)]
            next_actions, next_values, next_log_probs = np.zeros_like(actions), th.zeros(n), th.zeros(n)
            for p, idx in enumerate(parts):
                raw, r, d, part_infos = inner.step_part_wait(p)
                o, r = _normalized_part(env, idx, raw, r.astype(np.float32), d.copy(), part_infos)
                for pos, (info, done) in enumerate(zip(part_infos, d)):
                    infos[idx[pos]] = info
                    if done and info.get("terminal_observation") is not None and info.get("TimeLimit.truncated"):
                        term = self.policy.obs_to_tensor(info["terminal_observation"])[0]
                        with th.no_grad():  # a time-out is bootstrapped, as in SB3 (its issue #633)
                            r[pos] += self.gamma * self.policy.predict_values(term)[0].item()
                for k in keys:
                    new_obs[k][idx] = o[k]
                rewards[idx], dones[idx] = r, d
                if not last:  # this part's next actions while the other part steps
                    a, v, lp, clipped = self._act({k: o[k] for k in keys})
                    next_actions[idx], next_values[idx], next_log_probs[idx] = a, v, lp
                    inner.step_part_async(p, clipped)

            self.num_timesteps += n
            callback.update_locals(locals())
            if not callback.on_step():
                if not last:  # collect the steps already started (their transitions are dropped)
                    for p in range(len(parts)):
                        inner.step_part_wait(p)
                return False
            self._update_info_buffer(infos, dones)
            rollout_buffer.add(obs, actions, rewards, starts, values, log_probs)
            obs, starts = new_obs, dones
            actions, values, log_probs = next_actions, next_values, next_log_probs

        self._last_obs, self._last_episode_starts = obs, starts
        with th.no_grad():
            last_values = self.policy.predict_values(obs_as_tensor(obs, self.device))
        rollout_buffer.compute_returns_and_advantage(last_values=last_values, dones=starts)
        callback.update_locals(locals())
        callback.on_rollout_end()
        return True
