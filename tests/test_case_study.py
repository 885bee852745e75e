"""The case study (paper Sec. IV-C, Fig. 6): command schedules of the system env, the
convergence time, and ``pake case-study`` on smoke artifacts."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import pytest
from helpers import error_line, run_main
from PIL import Image
from rich.console import Console

from pake.errors import PakeError
from pake.hlc.bezier import RationalBezier
from pake.hlc.env import HLCEnvConfig, SystemEnv
from pake.hlc.schedule import ConstantSchedule, LissajousSchedule, TrajectorySequence
from pake.mdp.commands import lerp_range
from pake.robot import load_spec
from stages import case_study, train_hlc
from stages.common import StageOptions

SPEC = load_spec()
GIF_LIMIT = 5 * 2**20  # bytes: the case study's GIF stays small
SMALL_DATASET = ("n_pairs=20000", "shard_size=10000")
SMALL_KNF = ("steps=60", "lr_step=30", "val_every=30", "ckpt_every=30", "log_every=10")


def opts(root: Path, *sets: str, profile: str = "smoke") -> StageOptions:
    return StageOptions(profile=profile, artifacts_dir=root, overrides=list(sets), console=Console(file=io.StringIO()))


@pytest.fixture(scope="module")
def pipeline(smoke_stack):
    """The shared smoke pipeline (tests/conftest.py): the case study needs a system that runs,
    not one that tracks."""
    return smoke_stack.root, smoke_stack.knf, smoke_stack.hlc


# ---- the Lissajous schedule ---------------------------------------------------------------
def _full_ranges():
    r = HLCEnvConfig().llc.commands
    return r, [lerp_range(x, 1.0) for x in (r.vx, r.vy, r.wz)]


def test_lissajous_schedule_stays_within_the_command_ranges_and_spans_them():
    ranges, boxes = _full_ranges()
    t = np.linspace(0.0, case_study.DURATION_S, 30_001)  # every millisecond of the case study
    for fill in (case_study.FILL, 1.0):
        s = LissajousSchedule.spanning(ranges, fill, case_study.PERIODS_S, case_study.PHASES)
        v = s.velocity(t)
        assert v.shape == (len(t), 3)
        low, high = s.bounds()
        for i, (lo, hi) in enumerate(boxes):
            assert lo - 1e-12 <= v[:, i].min() and v[:, i].max() <= hi + 1e-12, (fill, i)
            assert lo <= low[i] and high[i] <= hi
            # Within 30 s every component sweeps (nearly) all of its fill of the range.
            assert (v[:, i].max() - v[:, i].min()) / (hi - lo) >= 0.98 * fill, (fill, i)
    # The centre is each range's middle: vx's full range (-1, 2) is not symmetric.
    assert s.centre[0] == pytest.approx(0.5) and s.amplitude[0] == pytest.approx(1.5)
    assert np.allclose(s.velocity(0.0), [0.5, 0.0, 1.0])  # phases (0, 0, π/2) at full fill
    for bad in (0.0, 1.5, math.nan):
        with pytest.raises(ValueError, match="fill"):
            LissajousSchedule.spanning(ranges, bad, case_study.PERIODS_S, case_study.PHASES)


def test_a_constant_schedule_holds_its_command():
    s = ConstantSchedule((0.3, -0.2, 0.1))
    assert np.array_equal(s.velocity(np.array([0.0, 5.0])), [[0.3, -0.2, 0.1]] * 2)


def test_trajectory_sequence_plays_each_from_its_own_start():
    a, b = _fixed(np.array([0.5, 0.0, 0.5])), _fixed(np.array([0.4, 0.2, 0.6]), duration=2.0)
    moving = RationalBezier(np.array([[0.0, 0, 0], [0, 0, 0], [1, 0, 0], [1, 0, 0]]), np.ones(4), *_quats(), 1.0)
    seq = TrajectorySequence.of([(0.0, a), (1.0, b), (2.5, moving)])
    assert [seq.index(t) for t in (0.0, 0.99, 1.0, 2.49, 2.5, 99.0)] == [0, 0, 1, 1, 2, 2]
    assert np.allclose(seq.pose(0.5), a.pose(0.0)) and np.allclose(seq.pose(1.0), b.pose(0.0))
    assert np.allclose(seq.pose(2.5)[:3], 0.0) and np.allclose(seq.pose(3.5)[:3], [1, 0, 0])  # its own t = 0 … 1
    with pytest.raises(ValueError, match="first at 0 s"):
        TrajectorySequence.of([(0.5, a), (1.0, b)])
    with pytest.raises(ValueError, match="increasing"):
        TrajectorySequence.of([(0.0, a), (0.0, b)])


def _quats():
    q = np.array([1.0, 0.0, 0.0, 0.0])
    return q, q


def _fixed(p: np.ndarray, duration: float = 1.0, q: np.ndarray | None = None) -> RationalBezier:
    q = np.array([1.0, 0.0, 0.0, 0.0]) if q is None else q
    return RationalBezier(np.tile(p, (4, 1)), np.ones(4), q, q, duration)


# ---- the convergence time -----------------------------------------------------------------
DT = 0.01
T = np.round(np.arange(1, 301) * DT, 9)  # step end times over 3 s
POS_TOL, ORI_TOL = 0.05, math.radians(5.0)


def _conv(pos, ori, start=0.0, end=3.0):
    return case_study.convergence_time(T, pos, ori, start, end, POS_TOL, ORI_TOL)


def test_convergence_time_is_when_both_errors_stay_within_their_thresholds():
    pos = np.where(T < 0.6, 0.2, 0.01)
    pos[np.isclose(T, 0.8)] = 0.3  # a brief spike after the first drop
    ori = np.where(T < 1.3, math.radians(8.0), math.radians(1.0))
    assert _conv(pos, ori) == pytest.approx(1.3)  # orientation is the last to settle
    assert _conv(pos, np.zeros_like(T)) == pytest.approx(0.81)  # the spike restarts the clock
    assert _conv(np.full_like(T, POS_TOL), np.full_like(T, ORI_TOL)) == pytest.approx(DT)  # thresholds count as within
    never = np.where(T < 0.5, 0.2, 0.01)
    never[-1] = 0.06  # out again at the end of the segment
    assert _conv(never, np.zeros_like(T)) is None
    assert _conv(np.full_like(T, 0.2), np.zeros_like(T)) is None


def test_convergence_time_counts_from_each_switch_until_the_next():
    pos = np.where((T > 1.5) & (T <= 2.2), 0.2, 0.01)  # the new trajectory at 1.5 s takes 0.7 s
    pos[np.isclose(T, 2.9)] = 0.2  # after the segment (1.5, 2.5]: not its concern
    ori = np.zeros_like(T)
    assert _conv(pos, ori, 0.0, 1.5) == pytest.approx(DT)
    assert _conv(pos, ori, 1.5, 2.5) == pytest.approx(0.71)
    assert _conv(pos, ori, 2.5, 3.0) == pytest.approx(0.41)
    assert _conv(pos, ori, 3.0, 4.0) is None  # no samples: never reached


# ---- the system env's hook ----------------------------------------------------------------
def _system_env(pipeline, episode_s: float = 1.0) -> SystemEnv:
    from pake.knf.decode import Knf
    from pake.rl.frozen import FrozenPolicy

    root, knf_art, hlc = pipeline
    cfg = train_hlc.resolve_config(train_hlc.HLCTrainConfig, train_hlc.PROFILES, opts(root)).env
    cfg.llc.episode_s = episode_s
    knf = Knf.load(knf_art.id, root, SPEC)
    return SystemEnv(
        SPEC, cfg, knf, llc_policy=FrozenPolicy.load(hlc.path / "llc"), hlc_policy=FrozenPolicy.load(hlc.path / "hlc"),
        learner=None,
    )  # fmt: skip


def _velocity_obs(env: SystemEnv, obs: dict) -> np.ndarray:
    """The velocity-command block of the actor observation."""
    start = 0
    for name, size in env.llc.obs.layout("actor"):
        if name == "velocity_command":
            return obs["actor"][start : start + size]
        start += size
    raise AssertionError("no velocity_command block")


def test_the_schedule_sets_the_llc_velocity_command_every_step(pipeline):
    env = _system_env(pipeline)
    ranges = env.cfg.llc.commands
    schedule = LissajousSchedule.spanning(ranges, 0.8, (0.4, 0.3, 0.2), (0.0, 0.0, 0.0))  # fast: 30 steps vary
    a, b = _fixed(np.array([0.5, 0.0, 0.5])), _fixed(np.array([0.45, 0.15, 0.6]))
    obs, _ = env.reset(seed=3, options={"velocity_schedule": schedule, "trajectories": [(0.0, a), (0.2, b)]})
    dt = env.cfg.llc.world.control_dt
    seen = []
    for k in range(30):
        want = schedule.velocity(k * dt)
        assert np.allclose(env.llc.cmd.vel[0], want) and env.llc.t == k
        assert np.allclose(_velocity_obs(env, obs), want, atol=1e-6)  # what the LLC acts on this step
        assert np.allclose(env.llc.cmd.ee_pos[0], (a if k * dt < 0.2 - 1e-9 else b).pose(0.0)[:3])
        assert bool(env.llc.cmd.standing[0]) == (np.linalg.norm(want) < ranges.standing_speed)
        seen.append(env.llc.cmd.vel[0].copy())
        obs, _, terminated, truncated, _ = env.step(None)
        if terminated or truncated:
            break
    assert len(seen) >= 10 and np.ptp(np.array(seen), axis=0).min() > 0.1  # every component moved
    with pytest.raises(ValueError, match="velocity_schedule"):
        env.reset(seed=3, options={"velocity_schedule": schedule, "velocity": np.zeros(3)})
    env.close()


def test_a_constant_schedule_runs_as_the_held_command(pipeline):
    """An episode with a constant schedule is the episode with that command held, bit for bit:
    without a schedule the env does what it did before the hook. (Each in a fresh env: a
    PyBullet world reset in place does not replay an earlier episode to the last bit.)"""
    v = np.array([0.7, -0.2, 0.3])
    runs = []
    for options in ({"velocity": v}, {"velocity_schedule": ConstantSchedule(tuple(v))}):
        env = _system_env(pipeline)
        obs, _ = env.reset(seed=5, options={**options, "trajectory": _fixed(np.array([0.5, 0.05, 0.5]))})
        out = [obs["actor"]]
        for _ in range(20):
            obs, r, terminated, truncated, _ = env.step(None)
            out.append(np.r_[obs["actor"], r])
            if terminated or truncated:
                break
        runs.append(out)
        env.close()
    assert len(runs[0]) == len(runs[1]) > 1 and all(np.array_equal(x, y) for x, y in zip(*runs))


# ---- the stage and the command ------------------------------------------------------------
def test_case_study_runs_at_smoke_size_and_writes_its_outputs(pipeline):
    root, _, hlc = pipeline
    art = case_study.run(opts(root), hlc.id)
    for name in ("case_study.md", "case_study.json", "timeseries.png", "timeseries.csv", "system.gif", "log.txt"):
        assert (art.path / name).is_file(), name
    assert not art.verify()
    rec = json.loads((art.path / "case_study.json").read_text())
    cfg = case_study.resolve_config(case_study.CaseStudyConfig, case_study.PROFILES, opts(root))
    assert [s["start_s"] for s in rec["trajectories"]] == list(cfg.switch_s)
    fell = rec["fell_at_s"]
    # The run lasts the case study (not the HLC's training episodes of 0.5 s) unless it falls.
    assert (fell is None and rec["ran_s"] == pytest.approx(cfg.duration_s)) or fell == pytest.approx(rec["ran_s"])
    first = rec["trajectories"][0]
    assert first["reached"] and set(first["mean"]) == {
        "ee_pos",
        "ee_ori",
        "vel_xy",
        "yaw_rate",
        "height",
        "roll",
        "pitch",
    }
    for s in rec["trajectories"]:
        assert s["convergence_s"] is None or 0.0 < s["convergence_s"] <= s["end_s"] - s["start_s"]
    low, high = rec["schedule"]["low"], rec["schedule"]["high"]
    assert low[0] < 0.0 < 1.0 < high[0]  # vx sweeps backwards and forwards
    steps = round(rec["ran_s"] / DT)
    assert len((art.path / "timeseries.csv").read_text().splitlines()) == steps + 1  # a header, a row per step
    gif = art.path / "system.gif"
    assert gif.stat().st_size < GIF_LIMIT
    every = round(1 / (cfg.gif.fps * DT))  # LLC steps per frame
    assert Image.open(gif).n_frames == math.ceil(steps / every)
    md = (art.path / "case_study.md").read_text()
    assert "![time series](timeseries.png)" in md and "system.gif" in md
    assert art.metrics["convergence_s"] == [s["convergence_s"] for s in rec["trajectories"]]
    assert case_study.run(opts(root), hlc.id).path == art.path  # up to date: nothing rebuilt


def test_case_study_command_copies_its_outputs_and_refuses_bad_input(pipeline, tmp_path, monkeypatch, capsys):
    root, _, hlc = pipeline
    out = tmp_path / "out"
    common = ("case-study", "--hlc", hlc.id, "--profile", "smoke", "--artifacts-dir", root)
    code, stdout, err = run_main(monkeypatch, capsys, *common, "--out", out)
    assert code == 0, err
    assert sorted(p.name for p in out.iterdir()) == sorted(
        ["case_study.md", "case_study.json", "timeseries.png", "timeseries.csv", "system.gif"]
    )
    assert "Case study" in stdout
    code, _, err = run_main(monkeypatch, capsys, *common, "--set", "switch_s=[1.0, 2.0]")
    assert code == 1
    error_line(err, "switch_s=[1.0, 2.0]")
    code, _, err = run_main(monkeypatch, capsys, *common, "--set", "velocity.fill=1.5")
    assert code == 1
    error_line(err, "velocity.fill=1.5")
    with pytest.raises(PakeError, match="method='VBC'"):
        case_study.run(opts(root, "method='VBC'"), hlc.id)
