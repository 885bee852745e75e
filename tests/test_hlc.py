"""HLC system env, train-hlc and evaluate on smoke artifacts (paper Sec. III-D, IV-B)."""

from __future__ import annotations

import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from rich.console import Console

from pake.artifacts import ArtifactStore
from pake.artifacts.identity import MANIFEST_HASH, manifest_hash
from pake.errors import PakeError
from pake.hlc.env import LATENT_SCALE, HLCEnvConfig, SystemEnv
from pake.robot import load_spec
from stages import evaluate, train_hlc
from stages.common import StageOptions

SPEC = load_spec()


def opts(root: Path, *sets: str, profile: str = "smoke") -> StageOptions:
    return StageOptions(profile=profile, artifacts_dir=root, overrides=list(sets), console=Console(file=io.StringIO()))


@pytest.fixture(scope="module")
def pipeline(smoke_stack):
    """dataset → knf, llc → hlc at the smoke profile, in one artifact root (tests/conftest.py)."""
    return smoke_stack.root, smoke_stack.knf, smoke_stack.llc, smoke_stack.hlc


def test_action_to_latent_is_scaled_tanh(pipeline):
    from pake.knf.decode import Knf

    root, knf_art, _, hlc = pipeline
    knf = Knf.load(knf_art.id, root, SPEC)
    from pake.rl.frozen import FrozenPolicy

    env = SystemEnv(SPEC, HLCEnvConfig(), knf, llc_policy=FrozenPolicy.load(hlc.path / "llc"), learner="hlc")
    a = np.array([0.0, 1.0, -1.0, 10.0] + [0.5] * 8)
    z = env.latent(a)
    assert z[:3] == pytest.approx([0.0, LATENT_SCALE * np.tanh(1.0), -LATENT_SCALE * np.tanh(1.0)])
    assert abs(z[3]) < LATENT_SCALE  # bounded by the latent scale
    assert np.array_equal(env.latent(None), np.zeros(12))  # (−)HLC: z = 0
    obs, _ = env.reset(seed=0)
    obs2, r, term, trunc, info = env.step(np.zeros(12, np.float32))
    assert obs2["actor"].shape == obs["actor"].shape and np.isfinite(r)
    # The decoded reference became the LLC's torso command and arm targets.
    ref = env.ref_applied[0]
    assert np.allclose(env.llc.cmd.base[0], ref[:3]) and np.allclose(env.llc.q_target[0, 12:], ref[3:])
    env.close()


def test_the_latent_penalty_scales_the_hlc_reward_by_its_term(pipeline):
    """env.latent_penalty w multiplies a learning HLC's reward by exp(−0.1·w·‖z‖²) (a penalty
    in r_neg); at w = 0 (the paper's reward) nothing changes."""
    from pake.knf.decode import Knf
    from pake.rl.frozen import FrozenPolicy

    root, knf_art, _, hlc = pipeline
    knf = Knf.load(knf_art.id, root, SPEC)
    llc = FrozenPolicy.load(hlc.path / "llc")
    a = np.full(12, 0.4, np.float32)
    rewards = {}
    for w in (0.0, 3.0):
        env = SystemEnv(SPEC, HLCEnvConfig(latent_penalty=w), knf, llc_policy=llc, learner="hlc")
        env.reset(seed=5)
        rewards[w] = env.step(a)[1]
        z2 = float(np.sum(np.square(env.z[0])))
        env.close()
    assert z2 > 0.1 and rewards[3.0] == pytest.approx(rewards[0.0] * np.exp(-0.1 * 3.0 * z2), rel=1e-6)


def test_an_hlc_only_run_skips_the_llc_half_phases():
    cfg = train_hlc.HLCTrainConfig(llc_steps=0)
    cfg.validate()
    assert cfg.parts() == ("hlc",) and train_hlc.simulation_steps(cfg) == cfg.phases * cfg.hlc_steps * 2
    with pytest.raises(PakeError, match="ablation=true"):
        train_hlc.HLCTrainConfig(llc_steps=0, ablation=True).validate()


@pytest.mark.parametrize("learner", ["hlc", "llc", None])
def test_batch_env_matches_stepping_each_env(pipeline, learner):
    """A system env of 3 envs (a worker's batch) gives each env what its own one-env system env
    gives, through episode ends (the smoke episodes are 0.5 s = 50 LLC steps)."""
    from pake.knf.decode import Knf
    from pake.rl.frozen import FrozenPolicy

    root, knf_art, _, hlc = pipeline
    knf = Knf.load(knf_art.id, root, SPEC)
    llc = FrozenPolicy.load(hlc.path / "llc")
    frozen_hlc = FrozenPolicy.load(hlc.path / "hlc") if learner is None else None
    cfg = train_hlc.resolve_config(train_hlc.HLCTrainConfig, train_hlc.PROFILES, opts(root)).env
    one = [SystemEnv(SPEC, cfg, knf, llc_policy=llc, hlc_policy=frozen_hlc, learner=learner) for _ in range(3)]
    many = SystemEnv(SPEC, cfg, knf, llc_policy=llc, hlc_policy=frozen_hlc, learner=learner, num_envs=3)
    for i, e in enumerate(one):
        e.reset(seed=i)
        many.reset_env(i, seed=i)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(60):
        actions = rng.normal(0, 1, (3, 12)) if learner else None
        a = [e.step(None if actions is None else x) for e, x in zip(one, actions if learner else [None] * 3)]
        obs, r, term, trunc, infos = many.step_batch(actions)
        for j, ((oa, ra, ta, tra, info_a), ea) in enumerate(zip(a, one)):
            assert (ta, tra) == (term[j], trunc[j])
            # Batched float32 decodes and policy inference differ from single ones in the last
            # bits, which the physics then amplifies a little: equal up to that, not bit for bit.
            assert ra == pytest.approx(r[j], rel=1e-3, abs=1e-5)
            assert np.allclose(oa["actor"], obs["actor"][j], rtol=1e-3, atol=1e-3)
            if ta or tra:
                assert "hlc_episode" in infos[j]
                for k in ("ee_pos", "ee_ori"):
                    assert infos[j]["hlc_episode"]["errors"][k] == pytest.approx(
                        info_a["hlc_episode"]["errors"][k], rel=1e-2, abs=1e-4
                    )
                ends += 1
                ea.reset(seed=ends)
                many.reset_env(j, seed=ends)
    assert ends >= 3


def test_train_hlc_artifact_holds_hlc_and_finetuned_llc(pipeline):
    _, knf, llc, hlc = pipeline
    for sub in ("hlc", "llc"):
        assert {f.name for f in (hlc.path / sub).iterdir()} == {
            "policy.safetensors",
            "policy.json",
            "training.safetensors",
        }
    assert hlc.manifest["inputs"]["knf"]["id"] == knf.id and hlc.manifest["inputs"]["llc"]["id"] == llc.id
    assert not hlc.verify()


def test_episode_specs_are_one_per_seed_and_shared_by_methods():
    cfg, env = evaluate.EvaluateConfig(episodes=5, seed=3), HLCEnvConfig()
    a, b = evaluate.episode_specs(cfg, SPEC, env), evaluate.episode_specs(cfg, SPEC, env)
    assert all(
        np.array_equal(x["target"], y["target"]) and np.array_equal(x["velocity"], y["velocity"]) for x, y in zip(a, b)
    )
    other = evaluate.episode_specs(evaluate.EvaluateConfig(episodes=5, seed=4), SPEC, env)
    assert not np.array_equal(a[0]["target"], other[0]["target"])
    # A shorter report's episodes are the first of a longer one's, for both kinds of target.
    for targets in ("fixed", "bezier"):
        short = evaluate.episode_specs(evaluate.EvaluateConfig(episodes=5, seed=3, targets=targets), SPEC, env)
        long = evaluate.episode_specs(evaluate.EvaluateConfig(episodes=8, seed=3, targets=targets), SPEC, env)
        for x, y in zip(short, long):
            assert np.array_equal(x["target"], y["target"]) and np.array_equal(x["velocity"], y["velocity"])
            assert np.allclose(x["trajectory"].pose(3.0), y["trajectory"].pose(3.0))
    # The target is fixed over the episode.
    traj = a[0]["trajectory"]
    assert np.allclose(traj.pose(0.0), traj.pose(cfg.episode_s / 2)) and np.allclose(traj.pose(0.0), a[0]["target"])


def test_evaluate_writes_table_i_and_report(pipeline):
    root, _, _, hlc = pipeline
    art = evaluate.run(opts(root), hlc.id)
    for name in ("table_i.md", "table_i.csv", "table_i.json", "episodes.csv", "violin.png", "errors_3d.png"):
        assert (art.path / name).is_file(), name
    table = art.metrics["table"]
    assert list(table) == ["PAKE", "(-)HLC on PAKE's LLC"]  # --hlc: both from the one artifact
    assert set(table["PAKE"]["errors"]) == {"ee_pos", "ee_ori", "vel_xy", "yaw_rate"}
    for row in table.values():  # every episode enters every number, falls before settling too
        assert all(s["n"] == 4 for s in row["errors"].values()) and 0.0 <= row["success_rate"] <= 1.0
    assert set(table["(-)HLC on PAKE's LLC"]["paired"]) == {
        "reference",
        "ee_pos",
        "ee_ori",
        "vel_xy",
        "yaw_rate",
        "success",
    }
    report = (art.path / "report.md").read_text()
    assert "![violin plot](violin.png)" in report and (art.path / "table_i.md").read_text() in report
    assert "(-)HLC on PAKE's LLC − PAKE |" in report and "![errors over the workspace](errors_3d.png)" in report
    # The same two methods as --method flags are the same report.
    flags = [f"PAKE={hlc.id}", f"(-)HLC on PAKE's LLC={hlc.id}"]
    assert evaluate.run(opts(root), method_flags=flags).id == art.id


def test_evaluate_compares_pake_with_the_trained_ablation(pipeline):
    """Three methods from two artifacts on identical episodes: PAKE, the (−)HLC ablation (stage 3
    trained without an HLC) and z = 0 on PAKE's LLC."""
    import csv

    root, knf, llc, hlc = pipeline
    ablation = train_hlc.run(opts(root, "ablation=true"), knf.id, llc.id)
    flags = [f"PAKE={hlc.id}", f"(-)HLC={ablation.id}", f"(-)HLC on PAKE's LLC={hlc.id}"]
    art = evaluate.run(opts(root, "workers=1"), method_flags=flags)
    assert {k: v["id"] for k, v in art.manifest["inputs"].items()} == {
        "hlc": hlc.id,
        "hlc2": ablation.id,
        "knf": knf.id,
    }
    assert art.config["methods"] == ["PAKE", "(-)HLC", "(-)HLC on PAKE's LLC"]
    assert art.config["artifacts"] == ["hlc", "hlc2", "hlc"]
    with open(art.path / "episodes.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    by = {m: [(r["episode"], r["x"], r["y"], r["z"]) for r in rows if r["method"] == m] for m in art.config["methods"]}
    assert by["PAKE"] == by["(-)HLC"] == by["(-)HLC on PAKE's LLC"] and len(by["PAKE"]) == 4
    table = art.metrics["table"]
    assert "paired" not in table["PAKE"] and table["(-)HLC"]["paired"]["reference"] == "PAKE"
    with pytest.raises(PakeError, match="--method PAKE="):
        evaluate.run(opts(root), method_flags=[f"PAKE={ablation.id}"])  # an ablation run has no HLC


def test_evaluate_runs_a_pretrained_llc_at_zero_latent_on_moving_targets(pipeline):
    """The system before stage 3 (the pretrained LLC at z = 0, its KNF from --knf) beside PAKE, on
    moving Bézier targets: the same episodes for both, no Table II without one target each."""
    import csv

    root, knf, llc, hlc = pipeline
    flags = [f"PAKE={hlc.id}", f"LLC at z=0={llc.id}"]
    art = evaluate.run(opts(root, "workers=1", "targets=bezier"), method_flags=flags, knf_ref=knf.id)
    assert {k: v["id"] for k, v in art.manifest["inputs"].items()} == {"hlc": hlc.id, "llc": llc.id, "knf": knf.id}
    with open(art.path / "episodes.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    by = {m: [(r["episode"], r["x"]) for r in rows if r["method"] == m] for m in art.config["methods"]}
    assert by["PAKE"] == by["LLC at z=0"] and len(by["PAKE"]) == 4
    report = (art.path / "report.md").read_text()
    assert "moving EE targets" in report and "## Table II" not in report and "left out" in report
    assert not (art.path / "errors_3d.png").exists()
    with pytest.raises(PakeError, match="--method LLC at z=0=.*--knf"):
        evaluate.run(opts(root), method_flags=[f"LLC at z=0={llc.id}"])
    with pytest.raises(PakeError, match="--knf .*no evaluated method"):
        evaluate.run(opts(root), method_flags=[f"PAKE={hlc.id}"], knf_ref=knf.id)
    with pytest.raises(PakeError, match="targets='moving'"):
        evaluate.run(opts(root, "targets=moving"), hlc.id)


def test_moving_targets_keep_the_velocity_commands_of_fixed_ones():
    env = HLCEnvConfig()
    fixed = evaluate.episode_specs(evaluate.EvaluateConfig(episodes=3, seed=3), SPEC, env)
    moving = evaluate.episode_specs(evaluate.EvaluateConfig(episodes=3, seed=3, targets="bezier"), SPEC, env)
    assert all(np.array_equal(a["velocity"], b["velocity"]) for a, b in zip(fixed, moving))
    traj = moving[0]["trajectory"]
    assert not np.allclose(traj.pose(0.0), traj.pose(3.0))  # the target moves


def test_evaluate_lockstep_groups_change_no_episode(pipeline):
    """Episodes stepped together (batched inference) give the errors they give one at a time."""
    import csv

    root, _, _, hlc = pipeline
    rows = {}
    for lockstep in (1, 3):
        art = evaluate.run(opts(root, f"lockstep={lockstep}", "workers=1"), hlc.id)
        with open(art.path / "episodes.csv", newline="") as f:
            rows[lockstep] = list(csv.DictReader(f))
    assert [(r["method"], r["episode"]) for r in rows[1]] == [(r["method"], r["episode"]) for r in rows[3]]
    for a, b in zip(rows[1], rows[3]):
        assert a["fell"] == b["fell"]
        for k in ("ee_pos", "ee_ori", "vel_xy", "yaw_rate"):
            assert float(a[k]) == pytest.approx(float(b[k]), rel=1e-2, abs=1e-4), k


def test_evaluate_refuses_bad_inputs(pipeline, tmp_path):
    root, _, _, hlc = pipeline
    with pytest.raises(PakeError, match="not found"):
        evaluate.run(opts(root), "no-such-hlc")
    with pytest.raises(PakeError, match="unknown"):
        evaluate.run(opts(root, "methods=['PAKE', 'NoSuch']"), hlc.id)
    # An HLC env whose LLC interface differs from the pretrained LLC's is refused.
    _, knf, llc, _ = pipeline
    with pytest.raises(PakeError, match="env.action_scale"):
        train_hlc.run(opts(root, "env.llc.action_scale=0.5"), knf.id, llc.id)
    # A robot spec that differs (here: one changed gain) makes every artifact "built for another robot".
    spec_dir = tmp_path / "robot"
    shutil.copytree(SPEC.path.parent, spec_dir)
    toml = spec_dir / SPEC.path.name
    toml.write_text(toml.read_text().replace("legs_kp = 100.0", "legs_kp = 101.0"))
    with pytest.raises(PakeError, match="built for robot"):
        evaluate.run(opts(root, f"robot={toml}"), hlc.id)


def test_render_hlc_draws_the_whole_system(pipeline, tmp_path):
    from stages.render import render_hlc

    root, _, _, hlc = pipeline
    gif = render_hlc(hlc.id, ArtifactStore(root), str(SPEC.path), tmp_path / "h.gif", 0.2, 10, 0)
    assert gif.is_file() and gif.stat().st_size > 1000
    assert Image.open(gif).n_frames == 2  # 0.2 s at 10 frames/s: plays in real time
    with pytest.raises(PakeError, match="--out"):
        render_hlc(hlc.id, ArtifactStore(root), str(SPEC.path), tmp_path / "h.avi", 0.2, 10, 0)


def test_ablation_finetunes_only_the_llc_for_pakes_llc_budget(pipeline):
    """The (−)HLC ablation (paper Sec. IV-B): stage 3 without an HLC, its LLC fine-tuned for the
    LLC budget PAKE's LLC gets, an artifact of its own."""
    root, knf, llc, hlc = pipeline
    art = train_hlc.run(opts(root, "ablation=true", "phases=2"), knf.id, llc.id)
    assert not (art.path / "hlc").exists()  # no HLC was trained
    assert {f.name for f in (art.path / "llc").iterdir()} == {
        "policy.safetensors",
        "policy.json",
        "training.safetensors",
    }
    assert json.loads((art.path / train_hlc.STATE_FILE).read_text())["done"] == ["0:llc", "1:llc"]
    cfg = train_hlc.resolve_config(train_hlc.HLCTrainConfig, train_hlc.PROFILES, opts(root, "phases=2"))
    assert art.manifest["metrics"]["env_steps"] == 2 * cfg.llc_steps  # PAKE's LLC budget, no HLC steps
    assert art.config["ablation"] is True and not art.verify() and art.id != hlc.id


def test_an_hlc_after_the_ablation_trains_only_the_hlc_on_its_frozen_llc(pipeline, tmp_path):
    """``--ablation``: PAKE's stage 3 is the (−)HLC run followed by the HLC, so PAKE and (−)HLC
    share one fine-tuned LLC (the ablation's, byte for byte) and differ only by the HLC."""
    root, knf, llc, hlc = pipeline
    ablation = train_hlc.run(opts(root, "ablation=true"), knf.id, llc.id)
    art = train_hlc.run(opts(root), knf.id, llc.id, ablation_ref=ablation.id)
    assert json.loads((art.path / train_hlc.STATE_FILE).read_text())["done"] == ["0:hlc"]
    assert art.manifest["inputs"]["ablation"]["id"] == ablation.id and art.id not in (hlc.id, ablation.id)
    for name in ("policy.safetensors", "policy.json"):
        assert (art.path / "llc" / name).read_bytes() == (ablation.path / "llc" / name).read_bytes()
    assert (art.path / "hlc" / "policy.safetensors").is_file() and not art.verify()
    with pytest.raises(PakeError, match=r"--ablation .*other phases settings"):
        train_hlc.run(opts(root, "phases=2"), knf.id, llc.id, ablation_ref=ablation.id)
    # An added env field at its default is absent from the (−)HLC's manifest, and still compared.
    with pytest.raises(PakeError, match=r"--ablation .*other env\.knf_clearance settings"):
        train_hlc.run(opts(root, "env.knf_clearance=true"), knf.id, llc.id, ablation_ref=ablation.id)
    # An (−)HLC trained before fields were added to llc_ppo records none of them: read at their
    # defaults, it is the same LLC budget (a shipped ablation of older code stays usable).
    older = tmp_path / "older"
    shutil.copytree(ablation.path, older / "hlc" / ablation.id)
    manifest = json.loads((older / "hlc" / ablation.id / "manifest.json").read_text())
    for added in ("use_sde", "sde_sample_freq", "estimator", "estimator_lr", "estimator_epochs"):
        del manifest["config"]["llc_ppo"][added]
    manifest[MANIFEST_HASH] = manifest_hash(manifest)  # as that code sealed it
    (older / "hlc" / ablation.id / "manifest.json").write_text(json.dumps(manifest))
    older_ablation = ArtifactStore(older).load(ablation.id, "hlc")
    assert "use_sde" not in older_ablation.config["llc_ppo"]
    train_hlc.check_ablation(
        train_hlc.resolve_config(train_hlc.HLCTrainConfig, train_hlc.PROFILES, opts(root)), older_ablation,
        {"knf": knf, "llc": llc},
    )  # fmt: skip
    # The HLC's own reward terms may differ.
    train_hlc.check_ablation(
        train_hlc.resolve_config(train_hlc.HLCTrainConfig, train_hlc.PROFILES, opts(root, "env.latent_penalty=1")),
        ablation, {"knf": knf, "llc": llc},
    )  # fmt: skip
    with pytest.raises(PakeError, match=r"--ablation .*not a \(−\)HLC run"):
        train_hlc.run(opts(root), knf.id, llc.id, ablation_ref=hlc.id)
    with pytest.raises(PakeError, match=r"a \(−\)HLC run fine-tunes its own LLC"):
        train_hlc.run(opts(root, "ablation=true"), knf.id, llc.id, ablation_ref=ablation.id)


def test_selection_prefers_more_successes_then_a_lower_position_error():
    from pake.hlc.selection import better

    a = {"success_rate": 0.8, "ee_pos": 0.07}
    assert better(a, {**a, "success_rate": 0.7}) and not better({**a, "success_rate": 0.7}, a)
    assert better(a, {**a, "ee_pos": 0.08}) and not better(a, a)  # a tie keeps the earlier candidate
    with pytest.raises(PakeError, match="no HLC to select"):
        train_hlc.HLCTrainConfig(ablation=True, validation_episodes=4).validate()


def test_a_log_names_the_start_by_what_it_runs():
    """The start keeps its key in the artifact's selection whatever it runs; a log names it."""
    from pake.hlc.selection import START, label

    assert label(START, HLCEnvConfig()) == "z = 0"
    assert label(START, HLCEnvConfig(hlc_prior="search")) == "the latent search (the HLC's prior)"
    assert label("phase 2", HLCEnvConfig(hlc_prior="search")) == "the HLC after phase 2"


def test_a_protocols_timing_replaces_a_methods_own_and_leaves_it_unchanged():
    """Validation and `pake evaluate` run a method in its own env with the protocol's clock."""
    from pake.eval.episodes import with_timing
    from pake.hlc.selection import ValidationEpisodes

    own = HLCEnvConfig()
    own.llc.episode_s, own.llc.settle_s = 20.0, 0.5
    timed = with_timing(own, ValidationEpisodes(episodes=4, seed=7))
    assert (timed.llc.episode_s, timed.llc.settle_s) == (6.0, 2.0)
    assert (own.llc.episode_s, own.llc.settle_s) == (20.0, 0.5) and timed.llc.commands == own.llc.commands


def _forced_validation(monkeypatch, root: Path, winner: str) -> list[tuple[str, bool, dict]]:
    """Run the real validation, then force its outcome so that ``winner`` scores best; each call
    is recorded with a hash of the LLC it validated and whether it ran z = 0."""
    import hashlib
    import inspect

    from pake.hlc import selection

    real, seen = selection.validate, []

    def forced(*args, **kwargs):
        bound = inspect.signature(real).bind(*args, **kwargs).arguments
        got = real(*args, **kwargs)
        llc_hash = hashlib.sha256((bound["root"] / "llc" / "policy.safetensors").read_bytes()).hexdigest()
        seen.append((llc_hash, bound["at_zero"], got))
        n = len(seen) - 1  # the candidates in order: z=0, phase 1, phase 2, ...
        return {**got, "success_rate": float(n == winner)}

    monkeypatch.setattr(selection, "validate", forced)
    return seen


@pytest.mark.parametrize("winner", ["z=0", "phase 1"])
def test_validation_keeps_the_best_candidate(pipeline, monkeypatch, winner):
    """``validation_episodes``: z = 0 and the HLC each phase leaves are run on held-out episodes
    (the real episode runner) and the artifact keeps the best. The outcome is forced here to take
    each branch: when z = 0 wins, the kept HLC acts 0 in every state, on the LLC it was validated
    on; otherwise the trained HLC is kept."""
    from pake.rl.frozen import FrozenPolicy
    from pake.rl.policy_io import read_meta

    root, knf, llc, _ = pipeline
    ablation = train_hlc.run(opts(root, "ablation=true"), knf.id, llc.id)
    seen = _forced_validation(monkeypatch, root, 0 if winner == "z=0" else 1)
    sets = ("validation_episodes=2", f"validation_seed={11 if winner == 'z=0' else 12}")
    art = train_hlc.run(opts(root, *sets), knf.id, llc.id, ablation_ref=ablation.id)
    sel = art.manifest["metrics"]["selection"]
    assert list(sel["scores"]) == ["z=0", "phase 1"] and sel["kept"] == winner and sel["applied"]
    assert [z for _, z, _ in seen] == [True, False] and all(0 <= g["fall_rate"] <= 1 for *_, g in seen)
    assert not (art.path / train_hlc.CANDIDATES_DIR).exists() and not art.verify()
    assert (art.path / "llc/policy.safetensors").read_bytes() == (ablation.path / "llc/policy.safetensors").read_bytes()
    meta = read_meta(art.path / "hlc")
    obs = {k: np.random.default_rng(0).normal(size=(5, n)).astype(np.float32) for k, n in meta["observation"].items()}
    action = FrozenPolicy.load(art.path / "hlc")(obs)
    assert np.all(action == 0) == (winner == "z=0")
    with pytest.raises(PakeError, match="nothing is validated"):
        train_hlc.HLCTrainConfig(validation_seed=3).validate()


def test_validation_keeps_a_candidates_own_llc_in_the_alternating_schedule(pipeline, monkeypatch):
    """Without ``--ablation`` the LLC changes every phase: the kept HLC comes with the LLC it was
    validated with, not the last one."""
    import hashlib

    root, knf, llc, _ = pipeline
    seen = _forced_validation(monkeypatch, root, 1)
    art = train_hlc.run(opts(root, "phases=2", "validation_episodes=1"), knf.id, llc.id)
    assert list(art.manifest["metrics"]["selection"]["scores"]) == ["z=0", "phase 1", "phase 2"]
    hashes = [h for h, _, _ in seen]
    assert hashes[1] != hashes[2]  # phase 2 fine-tuned the LLC further
    assert hashlib.sha256((art.path / "llc/policy.safetensors").read_bytes()).hexdigest() == hashes[1]


def test_stage_3_fine_tunes_and_runs_an_llc_with_a_state_estimator(pipeline):
    """An LLC trained with ``ppo.estimator`` (its actor reads a learned base-velocity estimate)
    keeps its estimator through the (−)HLC's fine-tuning, the HLC after it, and evaluation."""
    from pake.rl.policy_io import read_meta
    from stages import train_llc

    root, knf, _, _ = pipeline
    llc = train_llc.run(opts(root, "ppo.n_workers=0", "ppo.estimator=[8]"))
    assert read_meta(llc.path)["net"]["estimator"]["hidden"] == [8]
    ablation = train_hlc.run(opts(root, "ablation=true"), knf.id, llc.id)
    assert read_meta(ablation.path / "llc")["net"]["estimator"] == read_meta(llc.path)["net"]["estimator"]
    art = train_hlc.run(opts(root), knf.id, llc.id, ablation_ref=ablation.id)
    report = evaluate.run(
        opts(root), method_flags=[f"PAKE={art.id}", f"(-)HLC={ablation.id}", f"LLC at z=0={llc.id}"], knf_ref=knf.id
    )
    assert set(report.manifest["metrics"]["table"]) == {"PAKE", "(-)HLC", "LLC at z=0"}


def test_paper_profile_spends_the_papers_stage_3_budget():
    cfg = train_hlc.HLCTrainConfig(phases=20, hlc_steps=17_500_000, llc_steps=15_000_000)
    assert train_hlc.PROFILES["paper"] == {"phases": 20, "hlc_steps": 17_500_000, "llc_steps": 15_000_000}
    assert train_hlc.simulation_steps(cfg) == 1_000_000_000  # ≈ 1 B (Sec. IV-A)


def test_a_half_phase_killed_midway_continues_from_its_checkpoint(pipeline, tmp_path, monkeypatch):
    """A half-phase interrupted after some PPO iterations goes on from its last checkpoint (not
    from its start), the checkpoint names its half-phase, and the curve keeps no row past it."""
    from pake.rl import callbacks

    root, knf, llc, _ = pipeline
    for art in (knf, llc):
        shutil.copytree(art.path, tmp_path / art.kind / art.id)
    ds_id = knf.manifest["inputs"]["dataset"]["id"]
    shutil.copytree(root / "dataset" / ds_id, tmp_path / "dataset" / ds_id)
    sets = ("hlc_steps=384", "hlc_ppo.checkpoint_every=1")  # three HLC iterations of 128 steps
    orig, calls = callbacks.TrainingCallback._on_rollout_end, {"n": 0}

    def interrupt_third_hlc_iteration(self):
        orig(self)
        if self.runner.out.checkpoint_tag == {"half_phase": "0:hlc"}:
            calls["n"] += 1
            if calls["n"] == 3:
                raise KeyboardInterrupt

    monkeypatch.setattr(callbacks.TrainingCallback, "_on_rollout_end", interrupt_third_hlc_iteration)
    with pytest.raises(KeyboardInterrupt):
        train_hlc.run(opts(tmp_path, *sets), knf.id, llc.id)
    partial = next((tmp_path / "hlc").glob(".partial-*"))
    saved = json.loads((partial / "checkpoint" / "state.json").read_text())
    assert saved["half_phase"] == "0:hlc" and saved["num_timesteps"] == 256
    monkeypatch.undo()
    art = train_hlc.run(opts(tmp_path, *sets), knf.id, llc.id)
    assert "training the HLC for 384 steps, continuing from its checkpoint at 256" in (art.path / "log.txt").read_text()
    steps = [int(line.split(",")[0]) for line in (art.path / "learning_curve_hlc.csv").read_text().splitlines()[1:]]
    assert steps == sorted(set(steps)) and steps[-1] == 384  # no row of the killed iteration twice
    assert not art.verify()


def test_a_plain_rerun_continues_after_the_last_finished_half_phase(pipeline, tmp_path, monkeypatch):
    """Interrupted in its second half-phase, train-hlc keeps the first: the same command (no
    --resume) trains only what is left, and no curve keeps rows of the killed half-phase."""
    root, knf, llc, _ = pipeline
    for art in (knf, llc):
        shutil.copytree(art.path, tmp_path / art.kind / art.id)
    ds_id = knf.manifest["inputs"]["dataset"]["id"]
    shutil.copytree(root / "dataset" / ds_id, tmp_path / "dataset" / ds_id)
    calls = {"n": 0}
    orig = train_hlc.PPORunner.learn

    def interrupt_second(*args, **kwargs):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return orig(*args, **kwargs)

    monkeypatch.setattr(train_hlc.PPORunner, "learn", interrupt_second)
    with pytest.raises(KeyboardInterrupt):
        train_hlc.run(opts(tmp_path), knf.id, llc.id)
    partial = next((tmp_path / "hlc").glob(".partial-*"))
    assert len(json.loads((partial / train_hlc.STATE_FILE).read_text())["done"]) == 1
    monkeypatch.setattr(train_hlc.PPORunner, "learn", orig)
    calls["n"] = 0
    llc_curve = partial / "learning_curve_llc.csv"
    rows = llc_curve.read_text().splitlines()
    llc_curve.write_text("\n".join([*rows, rows[-1]]) + "\n")  # as a killed LLC half-phase would leave
    hlc_curve = partial / "learning_curve_hlc.csv"
    hlc_curve.write_text(rows[0] + "\n" + rows[-1] + "\n")  # a row of the half-phase that was killed
    art = train_hlc.run(opts(tmp_path), knf.id, llc.id)
    assert not art.verify()
    assert (art.path / "learning_curve_llc.csv").read_text().splitlines() == rows  # the finished half-phase's rows only
    log = (art.path / "log.txt").read_text()
    assert log.count("phase 1/") == 3  # the finished half-phase is not trained again


def test_a_shipped_hlc_is_installed_instead_of_trained(pipeline, tmp_path):
    """An hlc artifact shipped inference-only (``pake artifacts ship``) under pretrained/ with the
    id train-hlc would build is installed, not retrained: what ``make all`` relies on."""
    from pake.artifacts.store import ship

    root, knf, llc, hlc = pipeline
    for art in (knf, llc):
        shutil.copytree(art.path, tmp_path / art.kind / art.id)
    ship(hlc, tmp_path / "pretrained" / "hlc-smoke")
    art = train_hlc.run(opts(tmp_path), knf.id, llc.id)
    assert art.id == hlc.id and art.path == tmp_path / "hlc" / hlc.id and not art.verify()
    assert not (art.path / "hlc" / "training.safetensors").exists() and not list((tmp_path / "hlc").glob(".partial-*"))
