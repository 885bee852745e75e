"""A vector env with one worker process per core, each stepping a batch of envs.

Why not SB3's SubprocVecEnv: it has one process per env and pickles every observation, so with
2 cores the per-message IPC and context switches cost more than the simulation (measured: 2
single-env workers ≈ 1.5 k steps/s). Here a worker steps its whole group per message, and
actions, observations, rewards and dones live in shared memory; only (rare) info dicts are pickled.

With a ``batch_fn`` a worker holds its envs as one batch env — or two, one per half, when it
is built for two-part stepping — each stepping all of its envs in one call
(:class:`pake.llc.env.LLCEnv` with ``num_envs`` > 1: the MDP terms run once on arrays instead of
once per env; the system env batches its KNF decodes and frozen-policy inference too).
"""

from __future__ import annotations

import multiprocessing as mp
import time
import traceback
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from pake.workers import context

EnvFn = Callable[[int], gym.Env]
# indices -> one env holding len(indices) envs, with ``num_envs``, ``reset_env(j, seed, options)``
# -> (obs, info) and ``step_batch(actions)`` -> (obs, rewards, terminated, truncated, infos).
BatchFn = Callable[[list[int]], gym.Env]


def _shared(shape: tuple[int, ...], dtype) -> tuple:
    """A shared-memory block and how to view it; the views are built in each process, because a
    pickled NumPy view (spawn start method) would be a private copy."""
    dtype = np.dtype(dtype)
    return mp.RawArray("b", int(np.prod(shape)) * dtype.itemsize), shape, dtype.str


def _view(block: tuple) -> np.ndarray:
    raw, shape, dtype = block
    return np.frombuffer(raw, dtype=np.dtype(dtype)).reshape(shape)


def _views(blocks: dict) -> dict:
    return {k: _views(v) if isinstance(v, dict) else _view(v) for k, v in blocks.items()}


def part0_size(n: int) -> int:
    """Envs of a worker's group in part 0 of two-part stepping (the first half, rounded up)."""
    return (n + 1) // 2


def _shape(space: gym.Space) -> tuple[int, ...]:
    """A space's shape (every space these envs have is a Box)."""
    if space.shape is None:
        raise TypeError(f"{space}: expected a space with a shape")
    return space.shape


class _EnvList:
    """Single gymnasium envs behind the batch interface, each stepping on its own."""

    def __init__(self, envs: list[gym.Env]):
        self.envs, self.num_envs = envs, len(envs)

    def reset_env(self, j: int, seed=None, options=None):
        kw = {"options": options} if options else {}
        return self.envs[j].reset(seed=seed, **kw)

    def step_batch(self, actions: np.ndarray):
        obs, rew, term, trunc, infos = zip(*[env.step(a) for env, a in zip(self.envs, actions)])
        keys = obs[0].keys()
        return (
            {k: np.stack([o[k] for o in obs]) for k in keys},
            np.array(rew),
            np.array(term),
            np.array(trunc),
            list(infos),
        )


class _Group:
    """The envs of one worker, in one part or in two (the first and second half of its envs, for
    two-part stepping), and the loop that serves the main process. Each part is one batch env
    (``batch_fn``) or a list of single envs; the group keeps SB3's episode statistics
    (``info["episode"]``, what a Monitor would add) and resets envs whose episode ended.

    A batch env's methods and attributes are shared by its envs: ``call`` / ``get`` / ``set``
    reach the batch once for each part that holds a requested env.
    """

    def __init__(
        self, env_fn: EnvFn, indices: list[int], blocks: dict, batch_fn: BatchFn | None = None, two_part: bool = True
    ):
        self.indices = indices
        half = part0_size(len(indices)) if two_part else len(indices)
        slices = [indices[:half], indices[half:]] if two_part else [indices]
        self.part_indices = [list(ix) for ix in slices]  # a group of one env has an empty part 1
        self.parts: list[gym.Env | _EnvList | None]  # a batch env, or single envs behind its interface
        if batch_fn is not None:
            self.parts = [batch_fn(ix) if ix else None for ix in self.part_indices]
        else:
            self.parts = [_EnvList([env_fn(i) for i in ix]) if ix else None for ix in self.part_indices]
        self.returns = np.zeros(len(indices))
        self.lengths = np.zeros(len(indices), dtype=np.int64)
        self.t0 = time.time()
        self.b = _views(blocks)

    def _members(self):
        """(part, row in the part, position in the group, global index) of every env."""
        pos = 0
        for part, ix in zip(self.parts, self.part_indices):
            for row, i in enumerate(ix):
                yield part, row, pos, i
                pos += 1  # (an empty part has no rows)

    def _write(self, i: int, obs: dict) -> None:
        for k, v in obs.items():
            self.b["obs"][k][i] = v

    def reset(self, seeds: list, options: list) -> list[dict]:
        infos = []
        for part, row, pos, i in self._members():
            obs, info = part.reset_env(row, seeds[i], options[i] or None)
            self.returns[pos], self.lengths[pos] = 0.0, 0
            self._write(i, obs)
            infos.append(info)
        return infos

    def _step_part(self, part, ix: list[int], offset: int) -> list[dict]:
        if not ix:
            return []
        b = self.b
        obs, rew, terminated, truncated, infos = part.step_batch(b["actions"][ix])
        for k, v in obs.items():
            b["obs"][k][ix] = v
        b["rewards"][ix] = rew
        b["dones"][ix] = terminated | truncated
        for row in range(len(ix)):
            pos, info = offset + row, infos[row]
            self.returns[pos] += rew[row]
            self.lengths[pos] += 1
            info["TimeLimit.truncated"] = bool(truncated[row] and not terminated[row])
            if terminated[row] or truncated[row]:
                info["terminal_observation"] = {k: v[row].copy() for k, v in obs.items()}
                info["episode"] = {
                    "r": float(self.returns[pos]),
                    "l": int(self.lengths[pos]),
                    "t": round(time.time() - self.t0, 6),
                }
                self.returns[pos], self.lengths[pos] = 0.0, 0
                self._write(ix[row], part.reset_env(row)[0])
        return infos

    def step(self, part: int | None = None) -> list[dict]:
        """Step the group's envs, or only those of ``part`` (see :meth:`BatchedSubprocVecEnv.step_part_async`)."""
        if part is not None:
            offset = sum(len(ix) for ix in self.part_indices[:part])
            return self._step_part(self.parts[part], self.part_indices[part], offset)
        infos, offset = [], 0
        for p, ix in zip(self.parts, self.part_indices):
            infos += self._step_part(p, ix, offset)
            offset += len(ix)
        return infos

    def _targets(self, idx: set[int]):
        """(object, count) for each env object holding requested envs: a single env once, a
        batch env once for all of its requested envs."""
        for part, ix in zip(self.parts, self.part_indices):
            if part is None:
                continue
            if isinstance(part, _EnvList):
                yield from ((e, 1) for e, i in zip(part.envs, ix) if i in idx)
            elif n := sum(i in idx for i in ix):
                yield part, n

    def handle(self, cmd: str, data: Any) -> Any:
        """Run one command from the main process; the return value is the reply."""
        if cmd == "step":
            return self.step()
        if cmd == "step_part":
            return self.step(data)
        if cmd == "reset":
            return self.reset(*data)
        if cmd == "call":
            name, args, kwargs, idx = data
            return [r for obj, n in self._targets(idx) for r in [getattr(obj, name)(*args, **kwargs)] * n]
        if cmd == "get":
            name, idx = data
            return [v for obj, n in self._targets(idx) for v in [getattr(obj, name)] * n]
        if cmd == "set":
            name, value, idx = data
            for obj, _ in self._targets(idx):
                setattr(obj, name, value)
            return None
        if cmd == "close":
            for part in (q for q in self.parts if q is not None):
                envs: list[gym.Env] = part.envs if isinstance(part, _EnvList) else [part]
                for e in envs:
                    e.close()
            return None
        raise ValueError(f"unknown vec env command {cmd!r}")

    def serve(self, remote) -> None:
        """Reply ("ok", value) to each command; on an exception reply ("error", traceback) and stop."""
        try:
            while True:
                cmd, data = remote.recv()
                try:
                    reply = ("ok", self.handle(cmd, data))
                except Exception:  # noqa: BLE001 — reported to the main process, which raises it
                    remote.send(("error", traceback.format_exc()))
                    return
                remote.send(reply)
                if cmd == "close":
                    return
        except (EOFError, KeyboardInterrupt, BrokenPipeError):
            return


def _worker(remote, parent_remote, env_fn: EnvFn, indices: list[int], blocks: dict, batch_fn, two_part: bool) -> None:
    parent_remote.close()
    import torch

    torch.set_num_threads(1)
    try:
        group = _Group(env_fn, indices, blocks, batch_fn, two_part)
    except Exception:  # noqa: BLE001
        remote.send(("error", traceback.format_exc()))
        return
    remote.send(("ok", None))
    group.serve(remote)


class BatchedSubprocVecEnv(VecEnv):
    """``n_envs`` envs over ``n_workers`` processes (0 workers: everything in this process).
    ``env_fn(i)`` builds one env (also for the spaces); ``batch_fn``, if given, builds a worker's
    envs as batch envs instead: one per worker, or two with ``two_part`` (two-part stepping)."""

    def __init__(
        self, env_fn: EnvFn, n_envs: int, n_workers: int, batch_fn: BatchFn | None = None, two_part: bool = True
    ):
        self.two_part = two_part
        probe = env_fn(-1)  # spaces only
        obs_space, act_space = probe.observation_space, probe.action_space
        probe.close()
        if not isinstance(obs_space, gym.spaces.Dict):
            raise TypeError(f"expected a Dict observation space, got {obs_space}")
        self.num_envs = n_envs
        self.keys = list(obs_space.spaces)
        self.blocks = {
            "obs": {k: _shared((n_envs, *_shape(obs_space[k])), np.float32) for k in self.keys},
            "actions": _shared((n_envs, *_shape(act_space)), np.float32),
            "rewards": _shared((n_envs,), np.float32),
            "dones": _shared((n_envs,), np.bool_),
        }
        self.buffers = _views(self.blocks)
        groups = [list(g) for g in np.array_split(np.arange(n_envs), max(n_workers, 1)) if len(g)]
        self.local: _Group | None = None
        self.remotes, self.procs = [], []
        self.closed = False
        if n_workers == 0:
            self.local = _Group(env_fn, groups[0], self.blocks, batch_fn, two_part)
        else:
            ctx = context()
            for g in groups:
                remote, work_remote = ctx.Pipe()
                proc = ctx.Process(
                    target=_worker,
                    args=(work_remote, remote, env_fn, [int(i) for i in g], self.blocks, batch_fn, two_part),
                    daemon=True,
                )
                proc.start()
                work_remote.close()
                self.remotes.append(remote)
                self.procs.append(proc)
            try:
                for r in self.remotes:
                    self._reply(r)  # each worker reports that its envs were built
            except Exception:
                self.close()
                raise
        self.groups = groups
        # Two-part stepping: part 0 / 1 = the first / second half of every worker's envs (as
        # _Group.parts), so that each worker has work in both parts.
        halves = [
            [int(i) for g in groups for i in g[: part0_size(len(g))]],
            [int(i) for g in groups for i in g[part0_size(len(g)) :]],
        ]
        self.part_indices = [np.array(h, dtype=np.int64) for h in halves]
        super().__init__(n_envs, obs_space, act_space)  # after the workers: it queries their render_mode

    # ---- VecEnv API --------------------------------------------------------------------
    def _reply(self, remote) -> Any:
        try:
            status, value = remote.recv()
        except EOFError:
            raise RuntimeError("a vector-env worker died without a reply") from None
        if status == "error":
            raise RuntimeError(f"a vector-env worker failed:\n{value}")
        return value

    def _broadcast(self, cmd: str, data: Any = None) -> list:
        if self.local is not None:
            return [self.local.handle(cmd, data)]
        for r in self.remotes:
            r.send((cmd, data))
        return [self._reply(r) for r in self.remotes]

    def _obs(self) -> dict[str, np.ndarray]:
        return {k: v.copy() for k, v in self.buffers["obs"].items()}

    def reset(self):
        infos = self._broadcast("reset", (list(self._seeds), list(self._options)))
        self.reset_infos = [i for group in infos for i in group]
        self._reset_seeds()
        self._reset_options()
        return self._obs()

    def step_async(self, actions: np.ndarray) -> None:
        self.buffers["actions"][:] = actions
        if self.local is None:
            for r in self.remotes:
                r.send(("step", None))

    def step_wait(self):
        if self.local is not None:
            infos = self.local.step()
        else:
            infos = [i for r in self.remotes for i in self._reply(r)]
        b = self.buffers
        return self._obs(), b["rewards"].copy(), b["dones"].copy(), infos

    # ---- two-part stepping (double-buffered rollouts, pake.rl.rollout) -------------------
    def step_part_async(self, part: int, actions: np.ndarray) -> None:
        """Start stepping the envs of ``part`` (0 or 1) with ``actions`` (rows in part order); the
        workers queue it behind the other part, so the main process can compute one part's
        actions while the other part steps."""
        if self.local is not None:
            raise RuntimeError("two-part stepping needs worker processes (n_workers ≥ 1)")
        if not self.two_part:
            raise RuntimeError("this vector env was built for full steps only (two_part=False)")
        self.buffers["actions"][self.part_indices[part]] = actions
        for r in self.remotes:
            r.send(("step_part", part))

    def step_part_wait(self, part: int):
        """(obs, rewards, dones, infos) of the envs of ``part``, in part order."""
        infos = [i for r in self.remotes for i in self._reply(r)]
        idx, b = self.part_indices[part], self.buffers
        return {k: v[idx] for k, v in b["obs"].items()}, b["rewards"][idx], b["dones"][idx], infos

    def close(self) -> None:
        """Close every env; workers that are dead or do not answer are terminated."""
        if self.closed:
            return
        self.closed = True
        if self.local is not None:
            self.local.handle("close", None)
            return
        for r in self.remotes:
            try:
                r.send(("close", None))
            except (OSError, EOFError):
                pass
        for r in self.remotes:
            try:
                if r.poll(10):
                    r.recv()
            except (OSError, EOFError):
                pass
        for p in self.procs:
            p.join(timeout=5)
            if p.is_alive():
                p.terminate()

    def _idx(self, indices: VecEnvIndices) -> set[int]:
        if indices is None:
            return set(range(self.num_envs))
        if isinstance(indices, int):
            return {indices}
        return set(indices)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [v for g in self._broadcast("get", (attr_name, self._idx(indices))) for v in g]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        self._broadcast("set", (attr_name, value, self._idx(indices)))

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        data = (method_name, method_args, method_kwargs, self._idx(indices))
        return [v for g in self._broadcast("call", data) for v in g]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._idx(indices)]  # the group records episode statistics itself

    def get_images(self) -> Sequence[np.ndarray | None]:
        return self.env_method("render")
