"""Command schedules of the system env: what the velocity command and the EE target are at each
moment of an episode, for the case study's walk under varying commands (paper Sec. IV-C, Fig. 6).

Training and Table I hold one velocity command per episode; a schedule is what
:class:`pake.hlc.env.SystemEnv` asks every LLC step when an episode is given one
(``options={"velocity_schedule": ...}``). Likewise a :class:`TrajectorySequence` introduces EE
trajectories one after another (``options={"trajectories": [(t0, traj0), (t1, traj1), ...]}``).
Episodes without them run exactly as before.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from pake.mdp.commands import CommandRanges, lerp_range

FULL_RANGES = 1.0  # curriculum factor of the ranges a schedule spans: the maximum (Sec. III-D.2)


class VelocitySchedule(Protocol):
    """(vx, vy, wz) in H [m/s, m/s, rad/s] at episode time ``t`` [s] (a scalar or an array)."""

    def velocity(self, t) -> np.ndarray: ...


class PoseTrajectory(Protocol):
    """An EE target pose (x, y, z, qw, qx, qy, qz in H) at episode time ``t`` [s]."""

    def pose(self, t) -> np.ndarray: ...


@dataclass(frozen=True)
class ConstantSchedule:
    """One velocity command for the whole episode: what an episode without a schedule holds."""

    vel: tuple[float, ...]  # vx, vy [m/s], wz [rad/s]

    def velocity(self, t) -> np.ndarray:
        return np.broadcast_to(np.asarray(self.vel, dtype=float), (*np.shape(t), 3)).copy()


@dataclass(frozen=True)
class LissajousSchedule:
    """Velocity commands on a Lissajous curve, one sine per component i ∈ (vx, vy, wz):

        v_i(t) = c_i + a_i · sin(ω_i · t + φ_i)

    With ``c_i`` the middle of command range i and ``|a_i|`` at most its half width (see
    :meth:`spanning`), |sin| ≤ 1 keeps every command within [c_i − |a_i|, c_i + |a_i|] ⊆ the range.
    Frequencies in a rational ratio make the curve closed (it repeats after their common period).
    """

    centre: tuple[float, ...]  # vx [m/s], vy [m/s], wz [rad/s]
    amplitude: tuple[float, ...]
    omega: tuple[float, ...]  # rad/s
    phase: tuple[float, ...]  # rad

    def velocity(self, t) -> np.ndarray:
        t = np.asarray(t, dtype=float)[..., None]
        c, a, w, phi = (np.asarray(x, dtype=float) for x in (self.centre, self.amplitude, self.omega, self.phase))
        return c + a * np.sin(w * t + phi)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The box the commands stay in (and reach, given enough time): c ∓ |a|."""
        c, a = np.asarray(self.centre, dtype=float), np.abs(np.asarray(self.amplitude, dtype=float))
        return c - a, c + a

    @classmethod
    def spanning(
        cls,
        ranges: CommandRanges,
        fill: float,
        periods_s: Sequence[float],
        phases: Sequence[float],
    ) -> LissajousSchedule:
        """The schedule over ``fill`` ∈ (0, 1] of each full command range (curriculum 1, what the
        HLC trains with): c_i = (low_i + high_i) / 2, a_i = fill · (high_i − low_i) / 2,
        ω_i = 2π / period_i."""
        if not 0.0 < fill <= 1.0:
            raise ValueError(f"fill={fill}: expected a share of the ranges in (0, 1]")
        if len(periods_s) != 3 or len(phases) != 3 or min(periods_s) <= 0.0:
            raise ValueError(f"periods_s={list(periods_s)}, phases={list(phases)}: expected three each, periods > 0")
        boxes = [lerp_range(r, FULL_RANGES) for r in (ranges.vx, ranges.vy, ranges.wz)]
        centre = tuple(0.5 * (lo + hi) for lo, hi in boxes)
        amplitude = tuple(fill * 0.5 * (hi - lo) for lo, hi in boxes)
        omega = tuple(2.0 * np.pi / p for p in periods_s)
        return cls(centre, amplitude, omega, tuple(float(x) for x in phases))


@dataclass(frozen=True)
class TrajectorySequence:
    """EE trajectories introduced one after another: trajectory k is the target from
    ``starts[k]`` until the next start, played from its own t = 0 (``pose(t − starts[k])``), so
    each begins where it was drawn to begin and the target jumps at every switch."""

    starts: tuple[float, ...]  # s, the first 0, increasing
    trajectories: tuple[PoseTrajectory, ...]

    def __post_init__(self) -> None:
        s = np.asarray(self.starts, dtype=float)
        if len(s) == 0 or len(s) != len(self.trajectories) or s[0] != 0.0 or np.any(np.diff(s) <= 0.0):
            raise ValueError(
                f"starts={list(self.starts)} for {len(self.trajectories)} trajectories: expected one start "
                "each, the first at 0 s, increasing"
            )

    @classmethod
    def of(cls, pairs: Sequence[tuple[float, PoseTrajectory]]) -> TrajectorySequence:
        """From ``[(t0, traj0), (t1, traj1), ...]``, the system env's ``trajectories`` option."""
        return cls(tuple(float(t) for t, _ in pairs), tuple(traj for _, traj in pairs))

    def index(self, t: float) -> int:
        """Which trajectory is the target at time ``t``."""
        return max(0, int(np.searchsorted(self.starts, t, side="right")) - 1)

    def pose(self, t) -> np.ndarray:
        k = self.index(float(t))
        return self.trajectories[k].pose(float(t) - self.starts[k])
