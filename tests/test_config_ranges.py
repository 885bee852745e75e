"""Range checks of config values (pake/config.py, pake/ranges.py): every shipped profile passes
them, out-of-range values are refused with one line naming the dotted key, and the kind → config
class registry names the classes the stages build their artifacts from."""

from __future__ import annotations

import importlib
import math

import pytest
from fakes import STAGES
from helpers import stage_opts

from pake import ranges
from pake.config import MAX_SEED, PROFILES, check_seed, resolve
from pake.errors import PakeError
from pake.rl.ppo_config import PPOConfig
from stages import eval_knf, train_llc
from stages.kinds import CONFIG_CLASSES, config_class


@pytest.mark.parametrize("kind", list(STAGES))
@pytest.mark.parametrize("profile", PROFILES)
def test_every_profile_passes_the_range_checks(tmp_path, kind, profile):
    cls, profiles = STAGES[kind]
    resolve(cls, profiles, profile, [])


def test_every_llc_leg_and_eval_knf_profile_passes(tmp_path):
    for profile in PROFILES:
        train_llc.profile_legs(stage_opts(tmp_path, profile=profile))
        resolve(eval_knf.EvalKnfConfig, eval_knf.PROFILES, profile, [])


@pytest.mark.parametrize(
    "item, needle",
    [
        ("ppo.learning_rate=1e9", "ppo.learning_rate=1000000000.0: expected a finite number in (0, 0.01]"),
        ("ppo.learning_rate=-1", "ppo.learning_rate=-1.0"),
        ("ppo.gamma=5", "ppo.gamma=5.0: expected a finite number in (0, 1]"),
        ("ppo.n_epochs=0", "ppo.n_epochs=0: expected an integer >= 1"),
        ("ppo.n_workers=-1", "ppo.n_workers=-1: expected an integer >= 0"),
        ("ppo.pi=[]", "ppo.pi=[]: expected a non-empty list"),
        ("ppo.log_std_init=inf", "ppo.log_std_init=inf: expected a finite number"),
        ("env.episode_s=-1", "env.episode_s=-1.0"),
        ("env.episode_s=nan", "env.episode_s=nan"),
        ("env.settle_s=10", "env.settle_s=10.0: expected a finite number in [0, 10)"),
        ("env.commands.standing_prob=2", "env.commands.standing_prob=2.0"),
        ("seed=-1", "seed=-1: expected a seed"),
        (f"seed={MAX_SEED + 1}", f"seed={MAX_SEED + 1}"),
    ],
)
def test_out_of_range_values_are_refused_naming_the_key(item, needle):
    with pytest.raises(PakeError) as exc:
        resolve(train_llc.LLCTrainConfig, train_llc.PROFILES, "local", [item])
    assert needle in str(exc.value) and "\n" not in str(exc.value)


def test_nested_configs_check_themselves_at_their_place():
    """The same PPOConfig is named by where it sits: ppo, hlc_ppo, llc_ppo."""
    cls, profiles = STAGES["hlc"]
    for key in ("hlc_ppo", "llc_ppo"):
        with pytest.raises(PakeError, match=rf"^{key}\.gamma=5.0"):
            resolve(cls, profiles, "smoke", [f"{key}.gamma=5"])
    with pytest.raises(PakeError, match=r"^env\.llc\.episode_s=-1.0"):
        resolve(cls, profiles, "smoke", ["env.llc.episode_s=-1"])
    PPOConfig().validate("ppo")


def test_range_helpers_refuse_nan_inf_and_bools():
    for check in (ranges.positive, ranges.non_negative, ranges.share, ranges.finite):
        for bad in (math.nan, math.inf, True):
            with pytest.raises(PakeError, match=r"^k="):
                check("k", bad)
    with pytest.raises(PakeError):
        ranges.at_least("k", True, 0)
    for bad in (-1, MAX_SEED + 1, 1.5, True):
        with pytest.raises(PakeError, match="expected a seed"):
            check_seed(bad, f"--seed {bad}")
    check_seed(0, "--seed 0")
    check_seed(MAX_SEED, "--seed max")


def test_the_kind_registry_names_each_stages_config_class():
    assert set(CONFIG_CLASSES) == set(STAGES)
    for kind, (cls, _) in STAGES.items():
        assert config_class(kind) is cls
        assert importlib.import_module(cls.__module__).KIND == kind
    assert config_class("demo") is None
