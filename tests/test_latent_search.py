"""The latent search (pake/hlc/latent_search.py): a latent per EE target for a more nominal torso."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from conftest import smoke_opts
from helpers import copy_inputs

from pake.artifacts.identity import without_added_defaults
from pake.config import id_dict, to_dict
from pake.errors import PakeError
from pake.hlc.bezier import uniform_references
from pake.hlc.env import LATENT_SCALE, HLCEnvConfig, SystemEnv
from pake.hlc.latent_search import LATENT_MARGIN, LatentSearch, LatentSearchConfig, follow, moved, torso_cost
from pake.kinematics import PartialChain
from pake.knf.decode import Knf
from pake.knf.onnx_decoder import OnnxDecoder
from pake.mdp.commands import N_TORSO
from pake.rl.frozen import FrozenPolicy
from pake.robot import DEFAULT_SPEC, load_spec
from stages import evaluate, train_hlc


@pytest.fixture(scope="module")
def spec():
    return load_spec(DEFAULT_SPEC)


def test_torso_cost_is_zero_at_nominal_and_one_at_a_half_range(spec):
    ref = np.concatenate(([spec.nominal_base_height, 0.0, 0.0], spec.nominal_arm))
    half_roll = (spec.ref_high[1] - spec.ref_low[1]) / 2
    rolled = ref.copy()
    rolled[1] = half_roll
    arm_moved = ref.copy()
    arm_moved[3:] += 1.0  # the arm joints do not enter it
    assert torso_cost(np.stack((ref, rolled, arm_moved)), spec) == pytest.approx([0.0, 1.0, 0.0])


class FixedTarget:
    """An EE target that holds one pose."""

    def __init__(self, pose: np.ndarray):
        self._pose = pose

    def pose(self, t: float) -> np.ndarray:
        return self._pose


def _targets(spec, n: int, seed: int) -> np.ndarray:
    refs = uniform_references(spec, np.random.default_rng(seed), n)
    with torch.no_grad():
        return PartialChain.from_spec(spec).pose(torch.as_tensor(refs)).numpy()


def assert_choice_holds(spec, decoder, cfg: LatentSearchConfig, z, poses, start) -> None:
    """The checks every chosen latent passes: no more torso cost than z = 0, FK within the
    position slack of z = 0's, the arm on z = 0's branch at the latent and along its glide."""
    at_z, at_0 = decoder(z.astype(np.float32), poses), decoder(np.zeros_like(z, np.float32), poses)
    assert np.all(torso_cost(at_z, spec) <= torso_cost(at_0, spec) + 1e-9)
    chain = PartialChain.from_spec(spec)
    with torch.no_grad():
        fk_z, fk_0 = (chain.pose(torch.as_tensor(r, dtype=torch.float64)).numpy() for r in (at_z, at_0))
    pos_z, pos_0 = (np.linalg.norm(fk[:, :3] - poses[:, :3], axis=-1) for fk in (fk_z, fk_0))
    assert np.all(pos_z <= pos_0 + cfg.pos_slack + 1e-6)
    for alpha in (0.25, 0.5, 0.75, 1.0):
        along = decoder((start + alpha * (z - start)).astype(np.float32), poses)
        assert np.all(np.abs(along[:, N_TORSO:] - at_0[:, N_TORSO:]) <= cfg.max_joint_change + 1e-6)


def test_the_choice_never_costs_more_than_z0_and_reaches_the_target_as_well(smoke_stack, spec):
    knf = Knf.load(smoke_stack.knf.path, smoke_stack.root, spec)
    decoder = OnnxDecoder(knf)
    cfg = LatentSearchConfig(candidates=64)
    search = LatentSearch(spec, cfg, knf.latent_dim, LATENT_SCALE)
    assert np.all(search.candidates[0] == 0)
    assert np.abs(search.candidates).max() <= LATENT_MARGIN * LATENT_SCALE + 1e-6
    poses = _targets(spec, 8, 3)
    z = search.choose(decoder, poses)
    assert z.shape == (8, knf.latent_dim) and np.any(z != 0)  # it moves off z = 0 for some
    assert np.array_equal(z, LatentSearch(spec, cfg, knf.latent_dim, LATENT_SCALE).choose(decoder, poses))
    # It reaches the target as z = 0 does, its arm on z = 0's branch along its glide from 0.
    assert_choice_holds(spec, decoder, cfg, z, poses, np.zeros_like(z))
    # With one candidate, z = 0 alone, or with no arm change allowed, the search is the (−)HLC.
    for strict in (LatentSearchConfig(candidates=1), LatentSearchConfig(candidates=64, max_joint_change=1e-9)):
        assert np.all(LatentSearch(spec, strict, knf.latent_dim, LATENT_SCALE).choose(decoder, poses) == 0)


def test_a_re_search_stays_near_its_previous_choice_and_keeps_the_checks(smoke_stack, spec):
    """refine: among z = 0, the previous choice and offsets around it, the least torso cost that
    reaches the moved target as z = 0 does, its arm on z = 0's branch along the glide from where
    z stands; never worse than the previous choice when that still holds."""
    knf = Knf.load(smoke_stack.knf.path, smoke_stack.root, spec)
    decoder = OnnxDecoder(knf)
    cfg = LatentSearchConfig(candidates=64, refine_candidates=16)
    search = LatentSearch(spec, cfg, knf.latent_dim, LATENT_SCALE)
    poses = _targets(spec, 8, 3)
    first = search.choose(decoder, poses)
    moved_poses = poses.copy()
    moved_poses[:, 0] += 0.02
    start = 0.5 * first  # half-way through its glide
    z = search.refine(decoder, moved_poses, first, start)
    assert z.shape == first.shape and np.abs(z).max() <= LATENT_MARGIN * LATENT_SCALE + 1e-6
    # Each choice is z = 0, the previous one, or within the offsets' reach of the previous one.
    reach = np.abs(search.offsets).max() + 1e-6
    assert np.all((np.abs(z - first).max(axis=1) <= reach) | np.all(z == 0, axis=1))
    assert_choice_holds(spec, decoder, cfg, z, moved_poses, start)
    # The target unchanged and z standing at the previous choice, that choice is a candidate whose
    # glide is trivial: the re-search costs no more (or falls back to z = 0, when the 8 cheaper
    # candidates checked all fail their glide).
    again = search.refine(decoder, poses, first, first)
    cost_again, cost_first = (torso_cost(decoder(x.astype(np.float32), poses), spec) for x in (again, first))
    assert np.all((cost_again <= cost_first + 1e-9) | np.all(again == 0, axis=1))
    # With no offsets a re-search is a full one; with no arm change allowed it is z = 0.
    full = LatentSearch(spec, LatentSearchConfig(candidates=64, refine_candidates=0), knf.latent_dim, LATENT_SCALE)
    assert np.array_equal(full.refine(decoder, moved_poses, first, start), full.choose(decoder, moved_poses))
    strict = LatentSearch(spec, LatentSearchConfig(candidates=64, max_joint_change=1e-9), knf.latent_dim, LATENT_SCALE)
    assert np.all(strict.refine(decoder, moved_poses, first, start) == 0)
    # The offsets come after the K draws from the same stream: the full search is unchanged by them.
    assert np.array_equal(search.candidates, full.candidates)


def test_the_system_env_glides_to_the_searched_latent_and_holds_it(smoke_stack, spec):
    """A fixed target: z starts at 0 and follows the searched latent through the low-pass, one
    step per HLC step (every ``decimation`` LLC steps); with no low-pass it is there at once."""
    knf = Knf.load(smoke_stack.knf.path, smoke_stack.root, spec)
    llc = FrozenPolicy.load(smoke_stack.hlc.path / "llc")
    pose = _targets(spec, 1, 5)[0]
    fixed = FixedTarget(pose)
    for tau in (0.2, 0.0):
        cfg = HLCEnvConfig(latent_search=LatentSearchConfig(candidates=32, time_constant=tau))
        search = LatentSearch(spec, cfg.latent_search, knf.latent_dim, cfg.latent_scale)
        env = SystemEnv(spec, cfg, knf, llc_policy=llc, learner=None, num_envs=2, latent_search=search)
        for j in range(2):
            env.reset_env(j, seed=j, options={"trajectory": fixed, "velocity": np.zeros(3)})
        want = search.choose(env.decoder, pose[None])[0]
        assert np.abs(want).max() > 0  # the smoke KNF's search moves z off 0 for this target
        gain = 0.1 if tau else 1.0  # HLC step 0.02 s / 0.2 s
        for k in range(1, 40):
            assert np.allclose(env.z, want * (1 - (1 - gain) ** k))
            for _ in range(cfg.decimation):
                env.step_batch(None)
        # A new episode in the slot, at a target 1 cm away: searched afresh, z back to 0 first.
        near = pose.copy()
        near[0] += 0.01
        env.reset_env(0, seed=9, options={"trajectory": FixedTarget(near), "velocity": np.zeros(3)})
        assert np.allclose(env.z[0], gain * search.choose(env.decoder, near[None])[0])
        env.close()
    with pytest.raises(ValueError, match="latent search"):
        SystemEnv(spec, HLCEnvConfig(), knf, llc_policy=llc, hlc_policy=llc, learner=None, latent_search=search)


class SteppedTarget:
    """An EE target that holds one pose, then from ``at`` [s] on another."""

    def __init__(self, before: np.ndarray, after: np.ndarray, at: float):
        self.before, self.after, self.at = before, after, at

    def pose(self, t: float) -> np.ndarray:
        return self.before if t < self.at else self.after


def test_a_target_that_moved_is_searched_again_near_the_previous_choice(smoke_stack, spec):
    """The system env refines (not re-draws) once the target moved: the new searched latent is
    ``refine`` of the old one, its glide checked from where z stood."""
    knf = Knf.load(smoke_stack.knf.path, smoke_stack.root, spec)
    llc = FrozenPolicy.load(smoke_stack.hlc.path / "llc")
    pose = _targets(spec, 1, 5)[0]
    after = pose.copy()
    after[0] += 0.03  # 3 cm: past the 2 cm at which a target is searched again
    cfg = HLCEnvConfig(latent_search=LatentSearchConfig(candidates=32, refine_candidates=8))
    search = LatentSearch(spec, cfg.latent_search, knf.latent_dim, cfg.latent_scale)
    env = SystemEnv(spec, cfg, knf, llc_policy=llc, learner=None, latent_search=search)
    env.reset_env(0, seed=0, options={"trajectory": SteppedTarget(pose, after, 0.1), "velocity": np.zeros(3)})
    first = search.choose(env.decoder, pose[None])
    dt, tau = cfg.decimation * cfg.llc.world.control_dt, cfg.latent_search.time_constant
    refined_at = []
    for k in range(20):
        before = env.z_prior.copy()
        for _ in range(cfg.decimation):
            env.step_batch(None)
        if not np.allclose(env.z_prior, follow(before, first, dt, tau)):
            want = search.refine(env.decoder, after.astype(np.float32)[None], first, before)
            assert np.allclose(env.z_prior, follow(before, want, dt, tau))
            refined_at.append(k)
            first = want
    assert len(refined_at) <= 1  # searched again once: the target holds after it moved
    env.close()


def test_the_low_pass_reaches_the_searched_latent_smoothly():
    z, target = np.zeros(3), np.ones(3)
    steps = [z := follow(z, target, 0.02, 0.2) for _ in range(50)]
    assert steps[0] == pytest.approx(0.1 * target) and np.all(np.diff(np.stack(steps)[:, 0]) > 0)
    assert steps[-1] == pytest.approx(target, abs=0.01)  # 1 s = 5 time constants
    assert np.array_equal(follow(np.zeros(3), target, 0.02, 0.0), target)  # 0: at once


def test_a_target_is_searched_again_once_it_moved_or_turned_far_enough():
    last = np.array([[0.5, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0]] * 4)
    now = last.copy()
    now[1, 0] += 0.03  # 3 cm
    half = 0.06 / 2  # a 0.06 rad turn about x
    now[2, 3:] = [np.cos(half), np.sin(half), 0.0, 0.0]
    never = np.full((1, 7), np.nan)
    assert moved(last, now, 0.02, 0.05).tolist() == [False, True, True, False]
    assert moved(last, now, 0.05, 0.1).tolist() == [False, False, False, False]
    assert moved(never, now[:1], 0.02, 0.05).tolist() == [True]
    assert moved(last, now, 0.0, 0.0).tolist() == [False, True, True, False]  # 0: any change


def test_the_search_config_keeps_the_ids_of_artifacts_built_before_it():
    assert "latent_search" not in id_dict(HLCEnvConfig())  # the shipped artifacts keep their ids
    assert "latent_search" in id_dict(HLCEnvConfig(latent_search=LatentSearchConfig(std=0.2)))
    assert HLCEnvConfig().latent_search is not HLCEnvConfig().latent_search
    assert "ablation_latent" not in id_dict(train_hlc.HLCTrainConfig())


def test_a_recorded_config_at_the_default_search_verifies_under_the_id_it_had():
    """A manifest records every field, the search's at its default too; its id was hashed without
    them, and the verification strips them again (an artifact built before the field existed)."""
    cfg = train_hlc.HLCTrainConfig()
    recorded = json.loads(json.dumps(to_dict(cfg)))
    assert "latent_search" in recorded["env"] and "ablation_latent" in recorded
    stripped = without_added_defaults(recorded, cfg)
    assert "latent_search" not in stripped["env"] and "ablation_latent" not in stripped
    assert stripped == json.loads(json.dumps(id_dict(cfg)))
    moved_cfg = train_hlc.HLCTrainConfig(env=HLCEnvConfig(latent_search=LatentSearchConfig(std=0.2)))
    kept = without_added_defaults(json.loads(json.dumps(to_dict(moved_cfg))), cfg)
    assert kept["env"]["latent_search"]["std"] == 0.2
    # A record from before some of the search's keys existed: those read at their default.
    older = json.loads(json.dumps(to_dict(cfg)))
    for added in ("max_joint_change", "glide_checks", "glide_points", "refine_candidates", "refine_std"):
        del older["env"]["latent_search"][added]
    assert "latent_search" not in without_added_defaults(older, cfg)["env"]


def test_a_searched_ablation_fine_tunes_its_llc_and_evaluates(smoke_stack, tmp_path):
    """Stage 3 without an HLC, its LLC fine-tuned at the searched latents, then the report's
    "Latent search" row on it; the flags are checked first."""
    root = copy_inputs(smoke_stack, tmp_path, smoke_stack.knf, smoke_stack.llc)
    with pytest.raises(PakeError, match="ablation_latent='search' without ablation=true"):
        train_hlc.run(smoke_opts(root, "ablation_latent=search"), smoke_stack.knf.id, smoke_stack.llc.id)
    with pytest.raises(PakeError, match="env.latent_search.candidates"):
        train_hlc.run(
            smoke_opts(root, "ablation=true", "ablation_latent=search", "env.latent_search.candidates=0"),
            smoke_stack.knf.id,
            smoke_stack.llc.id,
        )
    art = train_hlc.run(
        smoke_opts(root, "ablation=true", "ablation_latent=search", "env.latent_search.candidates=16"),
        smoke_stack.knf.id,
        smoke_stack.llc.id,
    )
    assert art.config["ablation_latent"] == "search" and (art.path / "llc").is_dir()
    with pytest.raises(PakeError, match="fine-tuned at the latent search's z"):  # PAKE trains on the z = 0 LLC
        train_hlc.run(smoke_opts(root), smoke_stack.knf.id, smoke_stack.llc.id, ablation_ref=art.id)
    report = evaluate.run(smoke_opts(root), method_flags=[f"Latent search={art.id}"])
    assert set(report.metrics["table"]) == {"Latent search"}
    with pytest.raises(PakeError, match="run it as 'Latent search'"):  # not the faithful (−)HLC row
        evaluate.run(smoke_opts(root), method_flags=[f"(-)HLC={art.id}"])


def test_an_hlc_on_the_search_prior_is_a_residual_on_the_searched_latent(smoke_stack, spec):
    """``hlc_prior="search"``: z = clip(z_search + λ·tanh(a), ±λ), z_search gliding as without an
    HLC, so actions of 0 are the search; a search is given beside an HLC exactly then."""
    knf = Knf.load(smoke_stack.knf.path, smoke_stack.root, spec)
    llc = FrozenPolicy.load(smoke_stack.hlc.path / "llc")
    pose = _targets(spec, 1, 5)[0]
    cfg = HLCEnvConfig(hlc_prior="search", latent_search=LatentSearchConfig(candidates=32))
    search = LatentSearch(spec, cfg.latent_search, knf.latent_dim, cfg.latent_scale)
    env = SystemEnv(spec, cfg, knf, llc_policy=llc, learner="hlc", num_envs=2, latent_search=search)
    for j in range(2):
        env.reset_env(j, seed=j, options={"trajectory": FixedTarget(pose), "velocity": np.zeros(3)})
    want = search.choose(env.decoder, pose[None])[0]
    assert np.abs(want).max() > 0
    residual = np.zeros((2, knf.latent_dim))
    residual[1] = 0.5  # env 1's HLC pushes every coordinate by λ·tanh(0.5) ≈ 0.32
    for k in range(1, 6):
        env.step_batch(residual)
        prior = want * (1 - 0.9**k)  # the search's 0.2 s low-pass at 50 Hz
        assert np.allclose(env.z_prior, prior)
        assert np.allclose(env.z[0], prior)
        assert np.allclose(env.z[1], np.clip(prior + LATENT_SCALE * np.tanh(0.5), -LATENT_SCALE, LATENT_SCALE))
    env.close()
    with pytest.raises(ValueError, match="hlc_prior"):  # the prior asks for a search
        SystemEnv(spec, cfg, knf, llc_policy=llc, learner="hlc")
    with pytest.raises(ValueError, match="hlc_prior"):  # a search beside a paper HLC is refused
        SystemEnv(spec, HLCEnvConfig(), knf, llc_policy=llc, learner="hlc", latent_search=search)
    assert "hlc_prior" not in id_dict(HLCEnvConfig())  # the shipped artifacts keep their ids


def test_an_hlc_on_the_search_prior_trains_validates_its_start_and_evaluates(smoke_stack, tmp_path):
    """Stage 3 after the (−)HLC run with ``env.hlc_prior=search``: the (−)HLC's z = 0 LLC is
    shared, the start validated is the latent search, and PAKE's row runs the HLC around it."""
    root = copy_inputs(smoke_stack, tmp_path, smoke_stack.knf, smoke_stack.llc)
    knf, llc = smoke_stack.knf.id, smoke_stack.llc.id
    with pytest.raises(PakeError, match="hlc_prior='search' with ablation=true"):  # no HLC to act around it
        train_hlc.run(smoke_opts(root, "ablation=true", "env.hlc_prior=search"), knf, llc)
    ablation = train_hlc.run(smoke_opts(root, "ablation=true"), knf, llc)
    sets = ("env.hlc_prior=search", "env.latent_search.candidates=16", "validation_episodes=2")
    art = train_hlc.run(smoke_opts(root, *sets), knf, llc, ablation_ref=ablation.id)
    assert art.config["env"]["hlc_prior"] == "search" and not art.verify()
    log = (art.path / "log.txt").read_text()
    assert "validating the latent search" in log and "z=0:" not in log  # its start, validated and named so
    selection = json.loads((art.path / train_hlc.STATE_FILE).read_text())["selection"]
    assert set(selection["scores"]) == {"z=0", "phase 1"}
    report = evaluate.run(smoke_opts(root), method_flags=[f"PAKE={art.id}", f"(-)HLC={ablation.id}"])
    assert set(report.metrics["table"]) == {"PAKE", "(-)HLC"}
