"""Moving partial references for LLC pretraining (not the paper's: Sec. III-C.2 holds an
episode's commands fixed; docs/llc.md#moving-references).

In the system env the KNF decodes a reference that moves with the EE target, and at z = 0 it
moves fast: along random Bézier targets its arm joints sweep 1.6–4 rad per 10 s episode, at up
to 2–15 rad/s in the fastest 1 % of steps, where the decode switches between solutions. An LLC
that only ever saw a held reference falls under that. A moving episode's reference therefore
goes through waypoints, fresh draws of the same command distribution: it holds, moves to the
next waypoint with a cosine ease (zero speed at both ends) over a duration drawn log-uniformly,
so that near-jumps and slow sweeps both occur, and holds again, until the episode ends. The
velocity command stays the episode's.

Everything is computed at the reset: the reference at every control step and its FK, the EE
target, in one batched call; each step only looks them up.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from pake.kinematics import PartialChain

Range = tuple[float, float]
MAX_WAYPOINT_DRAWS = 20  # a move whose arm passes through the body is redrawn; then the reference holds
BODY_CHECK_EVERY = 5  # control steps between the arm postures of a move checked against the body


@dataclass(frozen=True)
class ReferenceMotion:
    """One episode's moving reference: ``refs[t]`` acts during control step t + 1 (``refs[0]``
    from the reset), ``poses[t]`` is its FK (x, y, z, qw, qx, qy, qz in H), the EE target."""

    refs: np.ndarray  # (steps + 1, ref_dim)
    poses: np.ndarray  # (steps + 1, 7)

    def at(self, step: int) -> tuple[np.ndarray, np.ndarray]:
        t = min(int(step), len(self.refs) - 1)
        return self.refs[t], self.poses[t]


def ease(s: np.ndarray) -> np.ndarray:
    """Cosine ease from 0 to 1 over s ∈ [0, 1]: zero speed at both ends."""
    return 0.5 * (1.0 - np.cos(np.pi * np.clip(s, 0.0, 1.0)))


def log_uniform(rng: np.random.Generator, r: Range) -> float:
    low, high = r
    return float(np.exp(rng.uniform(np.log(low), np.log(high))))


def sample_motion(
    rng: np.random.Generator,
    start: np.ndarray,
    draw_reference: Callable[[np.random.Generator], np.ndarray],
    chain: PartialChain,
    steps: int,
    dt: float,
    move_s: Range,
    hold_s: Range,
    in_body: Callable[[np.ndarray], np.ndarray] | None = None,
    n_torso: int = 3,
) -> ReferenceMotion:
    """A moving reference over ``steps`` control steps of ``dt`` from ``start``: holds of
    U(hold_s) and moves of logU(move_s) seconds in turn, each move to a waypoint from
    ``draw_reference``. ``in_body`` (arm postures → bool per row), if given, rejects a move whose
    arm passes through the body."""
    refs = np.empty((steps + 1, len(start)))
    current, t = np.asarray(start, dtype=np.float64), 0
    while t <= steps:
        hold = max(1, int(round(rng.uniform(*hold_s) / dt)))
        refs[t : t + hold] = current
        t += hold
        if t > steps:
            break
        n = max(1, int(round(log_uniform(rng, move_s) / dt)))
        path = _move(rng, current, draw_reference, n, in_body, n_torso)
        refs[t : t + n] = path[: max(0, min(n, steps + 1 - t))]
        current, t = path[-1], t + n
    with torch.no_grad():
        poses = chain.pose(torch.as_tensor(refs)).numpy()
    return ReferenceMotion(refs, poses)


def _move(rng, current, draw_reference, n, in_body, n_torso) -> np.ndarray:
    """(n, ref_dim): the eased path from ``current`` to a fresh waypoint, ending on it; ``current``
    held instead where every draw's arm passes through the body."""
    s = ease(np.arange(1, n + 1) / n)[:, None]
    for _ in range(MAX_WAYPOINT_DRAWS):
        path = current + s * (draw_reference(rng) - current)
        if in_body is None or not in_body(path[::BODY_CHECK_EVERY, n_torso:]).any():
            return path
    return np.repeat(current[None], n, axis=0)
