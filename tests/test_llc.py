"""The sim world, the LLC env, the batched vector env and the LLC stages (train / eval / render)."""

from __future__ import annotations

import csv
import functools
import io
import json
import shutil
import signal
from dataclasses import replace

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from helpers import REPO, Payload, default_sigint, error_line, run_main
from rich.console import Console

from pake.artifacts import ArtifactStore
from pake.errors import PakeError
from pake.llc.env import LLCEnv, LLCEnvConfig
from pake.mdp.commands import CommandRanges, CommandSampler
from pake.robot import load_spec
from pake.sim.world import SimWorld, WorldConfig
from stages import train_llc
from stages.common import StageOptions

SPEC = load_spec()
SHORT = LLCEnvConfig(episode_s=0.3, settle_s=0.1)


def test_explicit_pd_torques_are_clipped_to_the_effort_limits():
    world = SimWorld(SPEC, WorldConfig(substeps=1))
    try:
        q0 = np.concatenate((SPEC.nominal_legs, SPEC.nominal_arm))
        world.reset(np.array([0, 0, 0.6]), np.array([0, 0, 0, 1.0]), q0)
        # One physics step from rest: q̇ = 0, so τ = clip(kp (q* − q)).
        target = q0 + 3.0  # a huge error on every joint
        world.step(target)
        state = world.state()
        effort = np.concatenate((SPEC.legs_effort, SPEC.arm_effort))
        assert np.allclose(np.abs(state.tau), effort)
        # A small error: τ = kp (q* − q) − kd q̇ before clipping, per joint.
        world.reset(np.array([0, 0, 0.6]), np.array([0, 0, 0, 1.0]), q0)
        world.step(q0 + 0.01)
        kp = np.concatenate((np.full(12, SPEC.legs_kp), SPEC.arm_kp))
        assert np.allclose(world.state().tau, kp * 0.01, rtol=1e-6)
    finally:
        world.close()


def test_gymnasium_env_checker():
    env = LLCEnv(SPEC, SHORT)
    try:
        check_env(env, skip_render_check=True)
    finally:
        env.close()


def test_spaces_and_actor_critic_sizes():
    env = LLCEnv(SPEC, SHORT)
    obs, _ = env.reset(seed=0)
    assert env.action_space.shape == (12,)  # leg actuators only (Sec. III-C.1)
    assert obs["actor"].shape == env.observation_space["actor"].shape
    assert obs["critic"].shape[0] > obs["actor"].shape[0]
    env.close()


def test_time_limit_is_a_truncation_and_a_fall_is_terminal():
    env = LLCEnv(SPEC, SHORT)
    env.reset(seed=0)
    for _ in range(env.max_steps - 1):
        _, _, term, trunc, _ = env.step(np.zeros(12))
        assert not term and not trunc
    _, _, term, trunc, info = env.step(np.zeros(12))
    assert trunc and not term
    assert info["llc_episode"]["length"] == env.max_steps and not info["llc_episode"]["fell"]
    # Drop the robot upside down: the trunk touches the ground → terminated, not truncated.
    env.reset(seed=1)
    env.world.reset(
        np.array([0, 0, 0.2]), np.array([1.0, 0, 0, 0]), np.concatenate((SPEC.nominal_legs, SPEC.nominal_arm))
    )
    for _ in range(20):
        _, _, term, trunc, info = env.step(np.zeros(12))
        if term:
            break
    assert term and not trunc and info["llc_episode"]["fell"]
    env.close()


def test_same_seed_same_rollout():
    def rollout(seed):
        env = LLCEnv(SPEC, SHORT)
        obs, _ = env.reset(seed=seed)
        out = [obs["critic"]]
        for k in range(10):
            obs, r, *_ = env.step(np.full(12, 0.1 * np.sin(k)))
            out.append(obs["actor"])
            out.append(np.array([r]))
        env.close()
        return np.concatenate(out)

    assert np.array_equal(rollout(3), rollout(3))
    assert not np.array_equal(rollout(3), rollout(4))


@pytest.mark.parametrize("n_envs", [4, 5])
def test_batched_vec_env_matches_in_process_envs(n_envs):
    """Single envs in this process, single envs in workers, and batch envs (a worker's envs
    stepped as one LLCEnv) in this process or in workers: the same observations and rewards."""
    from pake.rl.vec_env import BatchedSubprocVecEnv

    fn = functools.partial(train_llc.make_env, str(SPEC.path), SHORT)
    batch = functools.partial(train_llc.make_batch, str(SPEC.path), SHORT)
    results = []
    for workers, batch_fn, two_part in (
        (0, None, True),
        (2, None, True),
        (0, batch, False),
        (2, batch, True),
        (2, batch, False),
    ):
        venv = BatchedSubprocVecEnv(fn, n_envs, workers, batch_fn, two_part)
        venv.seed(7)
        obs, rewards = [venv.reset()["actor"]], []
        dones = 0
        for k in range(40):  # crosses an episode end (30 steps): auto-reset with terminal obs
            o, r, d, infos = venv.step(np.full((n_envs, 12), 0.05 * k, np.float32))
            obs.append(o["actor"])
            rewards.append(r)
            dones += d.sum()
            for i in np.flatnonzero(d):
                assert infos[i]["TimeLimit.truncated"] and "terminal_observation" in infos[i]
                assert infos[i]["terminal_observation"]["actor"].shape == o["actor"].shape[1:]
                assert "episode" in infos[i] and "llc_episode" in infos[i]  # Monitor statistics for SB3
        assert dones == n_envs
        assert venv.env_method("set_curriculum", 0.5) == [None] * n_envs
        assert venv.get_attr("lambda_c") == [0.5] * n_envs
        venv.close()
        results.append((np.stack(obs), np.stack(rewards)))
    for obs, rewards in results[1:]:
        np.testing.assert_allclose(obs, results[0][0], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(rewards, results[0][1], rtol=1e-6, atol=1e-7)


def test_two_part_stepping_of_batch_envs_matches_full_steps():
    """Double-buffered rollouts step each worker's two batch envs separately: the same as full
    steps of one batch env per worker."""
    from pake.rl.vec_env import BatchedSubprocVecEnv

    fn = functools.partial(train_llc.make_env, str(SPEC.path), SHORT)
    batch = functools.partial(train_llc.make_batch, str(SPEC.path), SHORT)
    runs = []
    for parts in (False, True):
        venv = BatchedSubprocVecEnv(fn, 6, 2, batch, two_part=parts)
        venv.seed(3)
        obs = [venv.reset()["critic"]]
        for k in range(35):
            actions = np.full((6, 12), 0.03 * k, np.float32)
            if parts:
                out = np.zeros_like(obs[0])
                for part in (0, 1):
                    idx = venv.part_indices[part]
                    venv.step_part_async(part, actions[idx])
                for part in (0, 1):
                    o, _, _, _ = venv.step_part_wait(part)
                    out[venv.part_indices[part]] = o["critic"]
                obs.append(out)
            else:
                obs.append(venv.step(actions)[0]["critic"])
        venv.close()
        runs.append(np.stack(obs))
    assert np.array_equal(runs[0], runs[1])


def test_batch_env_steps_each_env_as_its_own_env():
    """An LLCEnv of 3 envs gives each env what a one-env LLCEnv with the same seed gives."""
    batch = LLCEnv(SPEC, SHORT, num_envs=3)
    singles = [LLCEnv(SPEC, SHORT) for _ in range(3)]
    for j, env in enumerate(singles):
        a, _ = batch.reset_env(j, seed=10 + j)
        b, _ = env.reset(seed=10 + j)
        assert np.array_equal(a["critic"], b["critic"])
    rng = np.random.default_rng(0)
    for _ in range(35):  # through the 30-step episode end
        actions = rng.normal(0.0, 0.5, (3, 12))
        obs, r, term, trunc, infos = batch.step_batch(actions)
        for j, env in enumerate(singles):
            o, rj, tj, uj, info = env.step(actions[j])
            np.testing.assert_allclose(obs["critic"][j], o["critic"], rtol=1e-6, atol=1e-6)
            assert r[j] == pytest.approx(rj, rel=1e-9, abs=1e-12)
            assert (term[j], trunc[j]) == (tj, uj) and ("llc_episode" in infos[j]) == ("llc_episode" in info)
            if tj or uj:
                batch.reset_env(j)
                env.reset()
    with pytest.raises(RuntimeError, match="num_envs=3"):
        batch.step(np.zeros(12))
    batch.close()
    for env in singles:
        env.close()


# ---- stages --------------------------------------------------------------------------------
SMOKE = [
    "ppo.n_envs=2",
    "ppo.n_steps=64",
    "ppo.batch_size=64",
    "ppo.n_workers=0",
    "ppo.total_timesteps=256",
    "env.episode_s=0.5",
    "env.settle_s=0.1",
]


def opts(root, *extra, force=False) -> StageOptions:
    return StageOptions(
        profile="smoke",
        artifacts_dir=root,
        overrides=[*SMOKE, *extra],
        force=force,
        console=Console(file=io.StringIO(), width=200),
    )


@pytest.fixture(scope="module")
def smoke_llc(tmp_path_factory):
    root = tmp_path_factory.mktemp("llc")
    return root, train_llc.run(opts(root))


def test_train_llc_writes_a_complete_artifact(smoke_llc):
    root, art = smoke_llc
    for name in ("policy.safetensors", "policy.json", "training.safetensors"):
        assert (art.path / name).is_file(), name
    assert not list(art.path.glob("*.zip")) and not list(art.path.glob("*.pkl"))
    assert art.metrics["env_steps"] == 256
    assert not art.verify()
    assert (art.path / "learning_curve.csv").is_file() and (art.path / "learning_curve.png").is_file()
    # Up to date: a second run is a no-op returning the same artifact.
    again = train_llc.run(opts(root))
    assert again.id == art.id and again.manifest["created"] == art.manifest["created"]


# 3 iterations of 128 steps, with a curriculum gate every iteration passes (the smoke policy
# does not track), so the curriculum advances once per iteration.
THREE = (
    "ppo.checkpoint_every=1",
    "ppo.total_timesteps=384",
    "env.curriculum.gate_tracking=0.0",
    "env.curriculum.gate_fall_rate=1.0",
)


def interrupted_run(tmp_path, monkeypatch):
    """A smoke training interrupted at the end of its second rollout; returns the partial directory."""
    from pake.rl import callbacks

    calls = {"n": 0}
    orig = callbacks.TrainingCallback._on_rollout_end

    def interrupt_after_two(self):
        orig(self)
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(callbacks.TrainingCallback, "_on_rollout_end", interrupt_after_two)
    with pytest.raises(KeyboardInterrupt):
        train_llc.run(opts(tmp_path, *THREE))
    monkeypatch.setattr(callbacks.TrainingCallback, "_on_rollout_end", orig)
    return next((tmp_path / "llc").glob(".partial-*"))


def test_a_plain_rerun_continues_the_step_counter_and_curriculum(tmp_path, monkeypatch):
    """The Ctrl-C hint ("rerun the same command") is true: no --resume needed."""
    partial = interrupted_run(tmp_path, monkeypatch)
    state = json.loads((partial / "checkpoint" / "state.json").read_text())
    assert state["num_timesteps"] == 128  # checkpointed after the first update, not mid-iteration
    assert state["curriculum_level"] == 1
    art = train_llc.run(opts(tmp_path, *THREE))
    assert art.metrics["curriculum_level"] == 3
    assert art.metrics["env_steps"] == 384
    rows = (art.path / "learning_curve.csv").read_text().splitlines()
    header = rows[0].split(",")
    steps = [int(r.split(",")[0]) for r in rows[1:]]
    lambda_c = [float(r.split(",")[header.index("curriculum")]) for r in rows[1:]]
    assert steps == [128, 256, 384]
    assert lambda_c == sorted(lambda_c) and lambda_c[-1] > lambda_c[0]  # the curriculum continued, not restarted
    assert "resuming from step 128" in (art.path / "log.txt").read_text()


def test_a_shipped_partial_run_continues_in_another_store(tmp_path, monkeypatch, capsys):
    """``pake artifacts ship <partial dir> --to <store>/pretrained/llc-partial-<id>`` (without tb/,
    and only under that name); the same command in that store, whose own partial directory is
    empty, continues the run from its checkpoint instead of starting over."""
    partial = interrupted_run(tmp_path / "a", monkeypatch)
    run_id = json.loads((partial / "run.json").read_text())["id"]
    other = tmp_path / "b"
    code, _, err = run_main(monkeypatch, capsys, "artifacts", "ship", partial, "--to", other / "pretrained" / "llc-x")
    assert code == 1 and error_line(err, "--to", f"ships as llc-partial-{run_id}")
    (tmp_path / "empty").mkdir()
    code, _, err = run_main(monkeypatch, capsys, "artifacts", "ship", tmp_path / "empty", "--to", other / "x")
    assert code == 1 and error_line(err, "empty", "neither an artifact nor a partial run")
    dest = other / "pretrained" / f"llc-partial-{run_id}"
    for _ in range(2):  # a second ship replaces the first
        code, out, _ = run_main(monkeypatch, capsys, "artifacts", "ship", partial, "--to", dest)
        assert code == 0 and "shipped the partial" in out
    assert (dest / "checkpoint" / "state.json").is_file() and not (dest / "tb").exists()
    assert not list(other.glob("pretrained/.*"))  # nothing left beside it
    art = train_llc.run(opts(other, *THREE))
    log = (art.path / "log.txt").read_text()
    assert "continuing the run shipped in" in log and "resuming from step 128" in log
    assert art.metrics["env_steps"] == 384 and art.metrics["curriculum_level"] == 3


def test_eval_llc_evaluates_a_partial_runs_checkpoint_under_its_config(tmp_path, monkeypatch):
    """A running (here: interrupted) training's partial directory describes itself in run.json;
    eval-llc runs its latest checkpoint under that config, and the commit drops run.json."""
    from stages.eval_llc import LLCEvalConfig, evaluate_llc

    partial = interrupted_run(tmp_path, monkeypatch)
    run = json.loads((partial / "run.json").read_text())
    assert run["kind"] == "llc" and partial.name.endswith(run["id"]) and run["config"]["env"]["episode_s"] == 0.5
    store, quiet = ArtifactStore(tmp_path), Console(file=io.StringIO(), width=300)
    cfg = LLCEvalConfig(episodes=2, workers=1, out_dir=tmp_path / "e")
    res = evaluate_llc(str(partial), store, str(SPEC.path), cfg, quiet)
    assert res["llc"] == run["id"] and res["partial_run_steps"] == 128 and res["episode_s"] == 0.5
    assert run["robot"]["hash"] == SPEC.hash and "another version" not in quiet.file.getvalue()
    # A partial run of another version of the robot is evaluated on this one with one line saying so.
    (partial / "run.json").write_text(json.dumps({**run, "robot": {**run["robot"], "hash": "0" * 64}}))
    evaluate_llc(str(partial), store, str(SPEC.path), replace(cfg, out_dir=tmp_path / "e2"), quiet)
    assert "trained on another version of the robot (spec hash 000000000000" in quiet.file.getvalue()
    (partial / "run.json").write_text(json.dumps({**run, "kind": "hlc"}))
    with pytest.raises(PakeError, match=r"--llc .*: a partial hlc run, expected llc"):
        evaluate_llc(str(partial), store, str(SPEC.path), cfg, quiet)
    (partial / "run.json").write_text("{not json")
    with pytest.raises(PakeError, match=r"--llc .*: not a readable partial run"):
        evaluate_llc(str(partial), store, str(SPEC.path), cfg, quiet)
    art = train_llc.run(opts(tmp_path, *THREE))  # the rerun describes the run again, then commits
    assert not (art.path / "run.json").exists() and "run.json" not in art.manifest["files"]


def eval_llc(art, store: ArtifactStore, console, **settings) -> dict:
    """``pake eval-llc`` of ``art`` on one worker, with these LLCEvalConfig settings."""
    from stages.eval_llc import LLCEvalConfig, evaluate_llc

    return evaluate_llc(art.id, store, str(SPEC.path), LLCEvalConfig(workers=1, **settings), console)


def test_eval_llc_and_render_on_the_smoke_policy(smoke_llc, tmp_path):
    from stages.eval_llc import LLCEvalConfig, evaluate_llc
    from stages.render import render_llc

    root, art = smoke_llc
    store = ArtifactStore(root)
    res = evaluate_llc(
        art.id,
        store,
        str(SPEC.path),
        LLCEvalConfig(episodes=2, workers=1, out_dir=tmp_path / "eval"),
        Console(file=io.StringIO()),
    )
    assert res["episodes"] == 2
    assert set(res["errors"]) == {"vel_xy", "yaw_rate", "height", "roll", "pitch", "ref_ee_pos", "ref_ee_ori"}
    assert 0.0 <= res["fall_rate"] <= 1.0 and 0.0 <= res["arm_contact_rate"] <= 1.0
    assert res["vel_xy_drift"]["unit"] == "m/s"
    for name in ("eval_llc.json", "episodes.csv", "episode0.png"):
        assert (tmp_path / "eval" / name).is_file()
    gif = render_llc(art.id, store, str(SPEC.path), tmp_path / "a.gif", 0.3, 10, 0, None)
    assert gif.is_file() and gif.stat().st_size > 1000


def test_render_holds_the_arm_where_arm_says_and_refuses_a_posture_out_of_range(
    smoke_llc, tmp_path, monkeypatch, capsys
):
    from stages.render import _setup

    root, art = smoke_llc
    store = ArtifactStore(root)
    arm = list(SPEC.ref_high[3:] * 0.9)
    env, _, cmd = _setup(art.id, store, str(SPEC.path), False, {"arm": arm}, 0)
    np.testing.assert_allclose(cmd.arm, arm)
    assert not np.allclose(
        cmd.ee_pos, CommandSampler(SPEC, CommandRanges()).sample(np.random.default_rng(0), 1.0).ee_pos
    )
    env.close()
    code, _, err = run_main(
        monkeypatch, capsys, "render", "--llc", str(art.path), "--arm", "9,0,0,0,0,0", "--out", str(tmp_path / "v.gif")
    )
    assert code == 1
    error_line(err, "--arm 9,0,0,0,0,0", "6 joint angles [rad] within")
    code, _, err = run_main(
        monkeypatch, capsys, "render", "--llc", str(art.path), "--arm", "up", "--out", str(tmp_path / "v.gif")
    )
    assert code == 1 and "--arm up: expected comma-separated" in err


def test_velocity_drift_is_the_norm_of_the_mean_settled_velocity_error(smoke_llc):
    """The episode's drift, ‖mean(v_xy − v*_xy)‖ over the settled steps, recomputed by hand from
    the context of every step; it is at most the mean error ‖v_xy − v*_xy‖ (triangle inequality)."""
    from pake.config import from_dict
    from pake.rl.frozen import FrozenPolicy

    _, art = smoke_llc
    cfg = replace(from_dict(LLCEnvConfig, art.config["env"], source="test"), episode_s=3.0)
    env, policy = LLCEnv(SPEC, cfg), FrozenPolicy.load(art.path)
    obs, _ = env.reset(seed=4)
    errors, ep = [], None
    while ep is None:
        obs, _, terminated, truncated, info = env.step(policy(obs))
        if env.steps[0] > env.settle_steps:
            c = env.context
            errors.append(c.lin_vel_h[0, :2] - c.cmd.vel[0, :2])
        ep = info.get(LLCEnv.EPISODE_KEY)
    env.close()
    errors = np.array(errors)
    assert len(errors) == ep["length"] - env.settle_steps
    assert ep["vel_xy_drift"] == pytest.approx(np.linalg.norm(errors.mean(0)), rel=1e-9)
    assert ep["vel_xy_drift"] <= ep["errors"]["vel_xy"] + 1e-12
    assert ep["errors"]["vel_xy"] == pytest.approx(np.linalg.norm(errors, axis=1).mean(), rel=1e-9)


def test_eval_llc_commands_file_and_bad_input(smoke_llc, tmp_path):
    from stages.eval_llc import LLCEvalConfig, evaluate_llc

    root, art = smoke_llc
    store = ArtifactStore(root)
    quiet = Console(file=io.StringIO())
    good = tmp_path / "cmds.csv"
    good.write_text("vx,vy,wz,h,roll,pitch\n0.5,0,0,0.4,0,0\n-0.5,0.2,0.3,0.35,0.1,-0.1\n")
    res = eval_llc(art, store, quiet, episodes=99, commands_file=good, out_dir=tmp_path / "e")
    assert res["episodes"] == 2
    missing = tmp_path / "missing.csv"
    missing.write_text("vx,vy,h,roll,pitch\n0.5,0,0.4,0,0\n")
    with pytest.raises(PakeError, match=r"--commands .*missing.csv: row 1 lacks column\(s\) \['wz'\]"):
        eval_llc(art, store, quiet, episodes=1, commands_file=missing)
    out_of_range = tmp_path / "far.json"
    out_of_range.write_text(json.dumps([{"vx": 3.0, "vy": 0, "wz": 0, "h": 0.4, "roll": 0, "pitch": 0}]))
    with pytest.raises(PakeError, match=r"row 1 vx=3.0 is outside \[-1.0, 2.0\]"):
        eval_llc(art, store, quiet, episodes=1, commands_file=out_of_range)
    with pytest.raises(PakeError, match="not found"):
        evaluate_llc("no-such-llc", store, str(SPEC.path), LLCEvalConfig(episodes=1, workers=1), quiet)
    with pytest.raises(PakeError, match="--episodes 0"):
        eval_llc(art, store, quiet, episodes=0)
    with pytest.raises(PakeError, match=r"--curriculum 1.5: expected λ_c in \[0.3, 1\]"):
        eval_llc(art, store, quiet, episodes=1, curriculum=1.5)


def test_eval_llc_at_a_curriculum_factor_samples_the_narrower_ranges(smoke_llc, tmp_path):
    """--curriculum λ draws the commands from the ranges a training run has reached (λ_0: the
    start box), the same seed drawing the same episodes."""
    import csv

    root, art = smoke_llc
    store, quiet = ArtifactStore(root), Console(file=io.StringIO())
    res = eval_llc(art, store, quiet, episodes=6, out_dir=tmp_path / "e", curriculum=0.3)
    assert "curriculum factor 0.3" in res["commands"]
    with open(tmp_path / "e" / "episodes.csv") as f:
        rows = list(csv.DictReader(f))
    assert all(-0.3 <= float(r["vx"]) <= 0.6 and abs(float(r["wz"])) <= 0.3 for r in rows)
    assert all(0.42 <= float(r["h"]) <= 0.5 for r in rows)


def test_batch_size_must_divide_the_rollout(tmp_path):
    with pytest.raises(PakeError, match="ppo.batch_size=100"):
        train_llc.run(opts(tmp_path, "ppo.batch_size=100"))


def test_env_config_round_trips_through_a_manifest():
    from pake.config import from_dict, to_dict

    cfg = replace(LLCEnvConfig(), episode_s=3.0)
    assert from_dict(LLCEnvConfig, json.loads(json.dumps(to_dict(cfg)))) == cfg


def _broken_env(index: int):
    if index >= 0:
        raise RuntimeError("no robot here")
    return LLCEnv(SPEC, SHORT)


def test_vec_env_reports_a_worker_failure_instead_of_hanging():
    from pake.rl.vec_env import BatchedSubprocVecEnv

    with pytest.raises(RuntimeError, match="no robot here"):
        BatchedSubprocVecEnv(_broken_env, 2, 2)


def test_a_run_killed_before_its_commit_is_committed_by_the_rerun(smoke_llc, tmp_path):
    """Killed after the final policy and summary were saved (and the checkpoint dropped) but before
    the commit: the rerun commits what is there and trains nothing; --force starts over."""
    root, art = smoke_llc
    o = opts(tmp_path)
    partial = ArtifactStore(tmp_path).partial_dir("llc", art.id)
    shutil.copytree(art.path, partial)
    (partial / "manifest.json").unlink()
    got = train_llc.run(o)
    assert got.id == art.id and got.metrics["env_steps"] == art.metrics["env_steps"]
    assert "the partial run had finished: committing it" in (got.path / "log.txt").read_text()
    forced = train_llc.run(opts(tmp_path, force=True))
    assert "the partial run had finished" not in (forced.path / "log.txt").read_text()


def test_resume_picks_up_a_shipped_partial_run(tmp_path, monkeypatch):
    """A partial run copied to ``pretrained/llc-partial-<id>`` (as the repository ships one)
    continues on another machine with --resume."""
    partial = interrupted_run(tmp_path, monkeypatch)
    shipped = tmp_path / "pretrained" / f"llc-partial-{partial.name.removeprefix('.partial-')}"
    shipped.parent.mkdir()
    partial.rename(shipped)
    art = train_llc.run(opts(tmp_path, *THREE), resume=True)
    assert art.metrics["env_steps"] == 384
    assert (
        f"continuing the run shipped in pretrained/{shipped.name}" in (art.path / "log.txt").read_text()
    )  # no machine path


def test_a_shipped_finished_llc_counts_as_built(smoke_llc, tmp_path):
    """`make all` on a fresh clone uses `pretrained/llc-local` (any name, matched by id) instead
    of retraining, installed into the store so later stages find it by id; a corrupted one is
    refused with a one-line error."""
    root, art = smoke_llc
    shipped = tmp_path / "pretrained" / "llc-local"
    shutil.copytree(art.path, shipped)
    got = train_llc.run(opts(tmp_path))
    assert got.id == art.id and got.path == tmp_path / "llc" / art.id
    assert not got.verify()
    shutil.rmtree(got.path)
    (shipped / "policy.safetensors").write_bytes(b"not a policy")
    with pytest.raises(PakeError, match="corrupted"):
        train_llc.run(opts(tmp_path))


def test_a_profile_with_legs_continues_its_first_run(smoke_llc, tmp_path, monkeypatch):
    """A profile's later legs each continue the leg before (as --init-from); the first leg is
    the profile's plain run, found up to date here, and each leg's settings win over --set."""
    root, base = smoke_llc
    shutil.copytree(base.path, tmp_path / "llc" / base.id)
    monkeypatch.setitem(train_llc.LEGS, "smoke", [{"ppo.total_timesteps": 384}, {"ppo.total_timesteps": 512}])
    art = train_llc.run(opts(tmp_path))
    assert art.metrics["env_steps"] == 512 and art.config["ppo"]["total_timesteps"] == 512
    middle = ArtifactStore(tmp_path).load(art.manifest["inputs"]["init"]["id"], "llc")
    assert middle.metrics["env_steps"] == 384
    assert middle.manifest["inputs"]["init"]["id"] == base.id
    assert train_llc.run(opts(tmp_path)).id == art.id  # up to date: every leg by id
    # A fresh store with only the last leg shipped: no earlier leg is needed (or trained).
    fresh = tmp_path / "fresh"
    shutil.copytree(art.path, fresh / "pretrained" / "llc-smoke")
    assert train_llc.run(opts(fresh)).id == art.id
    assert [d.name for d in (fresh / "llc").iterdir()] == [art.id]


def test_a_leg_naming_its_init_starts_from_that_llc_and_skips_the_legs_before(smoke_llc, tmp_path, monkeypatch):
    """A leg with ``init`` continues the named LLC (here shipped, as the 2020 robot's LLC is):
    none of the legs before it is trained, and its input is that LLC."""
    root, base = smoke_llc
    shutil.copytree(base.path, tmp_path / "pretrained" / "llc-older")
    monkeypatch.setitem(
        train_llc.LEGS, "smoke", [{"ppo.total_timesteps": 384}, {"init": base.id, "ppo.total_timesteps": 512}]
    )
    art = train_llc.run(opts(tmp_path, force=False))
    assert art.manifest["inputs"]["init"]["id"] == base.id and art.metrics["env_steps"] == 512
    assert [d.name for d in (tmp_path / "llc").iterdir() if not d.name.startswith(".")] == [art.id]


def test_the_local_profiles_last_leg_is_shipped_or_continues_a_shipped_llc(tmp_path):
    """`make all` on a fresh clone finds the local LLC by id: either a shipped LLC is the local
    profile's last leg (every leg's settings, booleans and lists included, resolve), or that leg
    continues an LLC that is shipped."""
    _, stages, inits = train_llc.profile_legs(StageOptions(profile="local", artifacts_dir=tmp_path))
    last = stages[-1].config
    assert last.ppo.overlap and last.env.commands.arm_uniform_prob == 0.75
    assert tuple(last.ppo.estimator) == (128, 64) and last.env.commands.moving_prob == 0.5
    shipped = {}
    for m in (REPO / "artifacts" / "pretrained").glob("*/manifest.json"):
        head = json.loads(m.read_text())
        shipped[head["id"]] = head
    if stages[-1].id not in shipped:
        source = inits[-1] or stages[-2].id
        assert source in shipped and stages[-1].id != source


def test_init_from_continues_a_finished_llc(smoke_llc, tmp_path):
    """--init-from trains a finished LLC further: the step counter, curriculum level and learning
    curve carry over, the budget counts the carried steps, and the source is a recorded input."""
    root, base = smoke_llc
    art = train_llc.run(opts(tmp_path, "ppo.total_timesteps=512"), init_from=str(base.path))
    assert art.metrics["env_steps"] == 512
    assert art.manifest["inputs"]["init"]["id"] == base.id and art.id != base.id
    assert art.metrics["curriculum_level"] >= base.metrics["curriculum_level"]
    steps = [int(r.split(",")[0]) for r in (art.path / "learning_curve.csv").read_text().splitlines()[1:]]
    base_steps = [int(r.split(",")[0]) for r in (base.path / "learning_curve.csv").read_text().splitlines()[1:]]
    assert steps[: len(base_steps)] == base_steps and steps[-1] == 512
    assert f"--init-from {base.id}" in (art.path / "log.txt").read_text()
    with pytest.raises(PakeError, match="--init-from .* leaves nothing to train"):
        train_llc.run(opts(tmp_path), init_from=str(base.path))
    with pytest.raises(PakeError, match="no-such-llc"):
        train_llc.run(opts(tmp_path, "ppo.total_timesteps=512"), init_from="no-such-llc")


def test_an_llc_continued_with_a_state_estimator_fits_it_and_keeps_it(smoke_llc, tmp_path):
    """--init-from with ppo.estimator: the finished LLC (no estimator) is widened onto one, the
    estimator is fitted on the rollouts (its Adam has stepped), and the saved policy carries it:
    for inference, and for a stage that trains the policy further without naming it."""
    from safetensors.torch import load_file

    from pake.rl.frozen import FrozenPolicy
    from pake.rl.policy import state_estimator

    _, base = smoke_llc
    art = train_llc.run(opts(tmp_path, "ppo.total_timesteps=512", "ppo.estimator=[16]"), init_from=str(base.path))
    net = json.loads((art.path / "policy.json").read_text())["net"]
    env = LLCEnv(SPEC, LLCEnvConfig())
    assert net["estimator"]["hidden"] == [16]
    assert tuple(net["estimator"]["target"]) == env.critic_slice("base_lin_vel")
    env.close()
    steps = [
        v
        for k, v in load_file(str(art.path / "training.safetensors")).items()
        if k.startswith("estimator_optimizer.") and k.endswith(".step")
    ]
    assert steps and all(float(v) > 0 for v in steps)
    found = state_estimator(FrozenPolicy.load(art.path).policy)
    assert found is not None and found[0].out_dim == 3
    again = train_llc.run(opts(tmp_path, "ppo.total_timesteps=640"), init_from=str(art.path))
    assert json.loads((again.path / "policy.json").read_text())["net"]["estimator"] == net["estimator"]


def test_eval_llc_can_sample_arm_targets_over_the_whole_arm_range(smoke_llc, tmp_path):
    """--arm-uniform-prob 1 draws arm targets far from home; out-of-range shares are refused."""

    root, art = smoke_llc
    store, quiet = ArtifactStore(root), Console(file=io.StringIO())
    res = eval_llc(art, store, quiet, episodes=4, out_dir=tmp_path / "e", arm_uniform_prob=1.0)
    assert res["arm_uniform_prob"] == 1.0
    with pytest.raises(PakeError, match="--arm-uniform-prob"):
        eval_llc(art, store, quiet, episodes=4, out_dir=tmp_path / "f", arm_uniform_prob=1.5)


def test_eval_llc_with_moving_references_keeps_the_commands_and_moves_the_reference(smoke_llc, tmp_path):
    """--moving-prob 1: the same seeded commands as with held references, each episode with a
    moving reference of its own seed (none at 0); refused outside [0, 1]."""
    from stages.eval_llc import episode_motion

    root, art = smoke_llc
    store, quiet = ArtifactStore(root), Console(file=io.StringIO())
    held = eval_llc(art, store, quiet, episodes=2, out_dir=tmp_path / "held")
    moving = eval_llc(art, store, quiet, episodes=2, out_dir=tmp_path / "moving", moving_prob=1.0)
    assert moving["moving_prob"] == 1.0 and held["moving_prob"] == 0.0
    rows = [list(csv.DictReader(open(tmp_path / d / "episodes.csv"))) for d in ("held", "moving")]
    for a, b in zip(*rows):
        assert [a[k] for k in ("vx", "vy", "wz", "h", "roll_cmd", "pitch_cmd")] == [
            b[k] for k in ("vx", "vy", "wz", "h", "roll_cmd", "pitch_cmd")
        ]
    sampler = CommandSampler(SPEC, CommandRanges(moving_prob=1.0))
    cmd = sampler.sample(np.random.default_rng(0), 1.0)
    a, b = (episode_motion(sampler, 5, 1.0, cmd, 200, 0.01) for _ in range(2))
    assert a is not None and b is not None and np.ptp(a.refs, axis=0).max() > 0.0
    np.testing.assert_array_equal(a.refs, b.refs)  # one seed, one motion
    np.testing.assert_array_equal(a.refs[0], cmd.reference)  # it starts from the episode's reference
    assert episode_motion(CommandSampler(SPEC, CommandRanges()), 5, 1.0, cmd, 200, 0.01) is None
    with pytest.raises(PakeError, match="--moving-prob"):
        eval_llc(art, store, quiet, episodes=2, out_dir=tmp_path / "bad", moving_prob=-0.1)


def test_init_from_carries_an_llc_over_to_a_corrected_robot(smoke_llc, tmp_path):
    """An LLC trained on another version of the robot (here: a lighter trunk) continues on this
    one when the layouts match, with one line saying so; its evaluation on this robot works too."""
    from stages.eval_llc import LLCEvalConfig, evaluate_llc

    robot = tmp_path / "robot"
    shutil.copytree(REPO / "robot_description", robot)
    urdf = robot / "aliengo_z1.urdf"
    urdf.write_text(urdf.read_text().replace('<mass value="11.644"/>', '<mass value="9.041"/>', 1))
    old = train_llc.run(opts(tmp_path / "old", f"robot={robot / 'aliengo_z1.toml'}"))
    assert old.manifest["robot"]["hash"] != SPEC.hash
    o = opts(tmp_path, "ppo.total_timesteps=512")
    art = train_llc.run(o, init_from=str(old.path))
    assert art.metrics["env_steps"] == 512 and art.manifest["robot"]["hash"] == SPEC.hash
    assert "trained on another version of the robot" in o.console.file.getvalue()
    out = Console(file=io.StringIO(), width=200)
    res = evaluate_llc(
        str(old.path),
        ArtifactStore(tmp_path),
        str(SPEC.path),
        LLCEvalConfig(episodes=2, workers=1, out_dir=tmp_path / "e"),
        out,
    )
    assert res["episodes"] == 2 and "another version of the robot" in out.file.getvalue()


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGINT])
def test_a_killed_train_llc_process_continues_on_the_plain_rerun(tmp_path, sig):
    """A real `pake train-llc` process group killed (SIGKILL, or Ctrl-C's SIGINT) after its first
    checkpoint: the same command, without --resume, keeps that progress and finishes, verified."""
    import os
    import subprocess
    import sys
    import time

    sets = [*SMOKE, "ppo.total_timesteps=1024", "ppo.checkpoint_every=1"]
    args = [sys.executable, "-m", "pake_cli.main", "train-llc", "--profile", "smoke", "--artifacts-dir", str(tmp_path)]
    args += [a for s in sets for a in ("--set", s)]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        args,
        cwd=REPO,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
        preexec_fn=default_sigint,
    )
    state, deadline = None, time.time() + 120
    try:
        while time.time() < deadline and proc.poll() is None and state is None:
            found = list((tmp_path / "llc").glob(".partial-*/checkpoint/state.json"))
            state = json.loads(found[0].read_text()) if found else None
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, sig)
        proc.wait(timeout=60)
    assert state is not None and 0 < state["num_timesteps"] < 1024, state
    done = subprocess.run(args, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    (art,) = [d for d in (tmp_path / "llc").iterdir() if not d.name.startswith(".")]
    log = (art / "log.txt").read_text()
    assert "resuming from step" in log and "starting from scratch" not in log.split("resuming from step")[-1]
    assert ArtifactStore(tmp_path).load(art.name, "llc").metrics["env_steps"] == 1024


def test_a_crafted_shipped_llc_with_pickle_payloads_runs_nothing(smoke_llc, tmp_path):
    """A shipped artifact with the right id whose policy is a pickle payload, with every hash in
    its manifest matching: it may install (its hashes are right), but nothing ever unpickles it;
    using it is a one-line refusal and the marker file is never created."""
    import pickle

    from pake.artifacts.identity import MANIFEST_HASH, manifest_hash
    from pake.artifacts.store import file_sha256
    from stages.eval_llc import LLCEvalConfig, evaluate_llc

    root, art = smoke_llc
    marker = tmp_path / "pwned"
    crafted = tmp_path / "pretrained" / "llc-crafted"
    shutil.copytree(art.path, crafted)
    for name in ("policy.json", "policy.safetensors", "training.safetensors"):
        (crafted / name).unlink()
    for name in ("policy.zip", "vecnormalize.pkl"):
        (crafted / name).write_bytes(pickle.dumps(Payload(marker)))
    m = json.loads((crafted / "manifest.json").read_text())
    m["files"] = {
        k: v for k, v in m["files"].items() if k not in ("policy.json", "policy.safetensors", "training.safetensors")
    }
    for name in ("policy.zip", "vecnormalize.pkl"):
        m["files"][name] = {"sha256": file_sha256(crafted / name), "size": (crafted / name).stat().st_size}
    m[MANIFEST_HASH] = manifest_hash(m)
    (crafted / "manifest.json").write_text(json.dumps(m))
    got = train_llc.run(opts(tmp_path))  # installed by id: its files are what its manifest says
    assert got.id == art.id and not marker.exists()
    with pytest.raises(PakeError, match="old pickle-based format"):
        evaluate_llc(
            got.id,
            ArtifactStore(tmp_path),
            str(SPEC.path),
            LLCEvalConfig(episodes=2, workers=1, out_dir=tmp_path / "e"),
            Console(file=io.StringIO()),
        )
    assert not marker.exists()


def test_a_knf_pt_payload_is_refused_unopened(tmp_path):
    """A bare ``knf.pt`` (the old torch.save format) carrying a payload is refused in one line."""
    import pickle

    from pake.knf.decode import Knf

    marker = tmp_path / "pwned"
    bad = tmp_path / "knf.pt"
    bad.write_bytes(pickle.dumps(Payload(marker)))
    with pytest.raises(PakeError, match="old torch.save format"):
        Knf.load(bad, tmp_path)
    assert not marker.exists()
