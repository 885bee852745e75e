"""Stage configuration (docs/design.md): profiles over defaults, typed ``--set key=value`` overrides,
and one-line errors that name the flag for unknown keys, bad values and unknown profiles."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

import pytest

from pake.config import PROFILES, flat_keys, resolve, set_key, to_dict
from pake.errors import PakeError
from stages.gen_dataset import PROFILES as DATASET_PROFILES
from stages.gen_dataset import DatasetConfig


def dataset(profile: str = "local", *sets: str) -> DatasetConfig:
    return resolve(DatasetConfig, DATASET_PROFILES, profile, list(sets))


def error(profile: str = "local", *sets: str) -> str:
    with pytest.raises(PakeError) as exc:
        dataset(profile, *sets)
    msg = str(exc.value)
    assert "\n" not in msg
    return msg


# ---- profiles -------------------------------------------------------------------------------
def test_profiles_override_the_local_defaults():
    local = dataset("local")
    assert local == DatasetConfig() and local.n_pairs == 25_000_000
    smoke = dataset("smoke")
    assert (smoke.n_pairs, smoke.shard_size) == (200_000, 50_000)
    assert smoke.fk_batch == local.fk_batch and smoke.robot == local.robot  # untouched keys keep defaults
    assert dataset("paper").n_pairs == 170_000_000
    assert PROFILES == ("smoke", "local", "paper")


def test_set_overrides_the_profile_and_is_typed():
    cfg = dataset("smoke", "n_pairs=1000")
    assert cfg.n_pairs == 1000 and cfg.shard_size == 50_000  # the other profile value stays
    assert type(cfg.n_pairs) is int
    assert dataset("local", "n_pairs=1000000").n_pairs == 1_000_000
    assert dataset("local", "n_pairs=1_000_000").n_pairs == 1_000_000  # TOML integer literal
    one_e6 = dataset("local", "n_pairs=1e6").n_pairs  # an integral float is accepted as an int
    assert one_e6 == 1_000_000 and type(one_e6) is int
    assert dataset("local", " seed = 7 ").seed == 7  # whitespace around key and value
    assert dataset("local", "seed=1", "seed=2").seed == 2  # the last --set wins
    assert dataset("local", "robot=some/dir/spec.toml").robot == "some/dir/spec.toml"  # bare string
    assert dataset("local", 'robot="with = sign.toml"').robot == "with = sign.toml"  # quoted TOML string


@pytest.mark.parametrize("value", ["abc", "1.5", "true", "[1, 2]", '"12"'])
def test_set_rejects_a_value_of_the_wrong_type(value):
    msg = error("local", f"n_pairs={value}")
    assert msg.startswith("--set n_pairs=") and "expected int" in msg


def test_set_rejects_an_unknown_key_listing_the_valid_ones():
    msg = error("local", "n_pair=10")
    assert msg.startswith("--set n_pair: unknown key")
    for key in ("robot", "n_pairs", "shard_size", "fk_batch", "seed"):
        assert key in msg
    assert "unknown key" in error("local", "n_pairs.x=1")  # a scalar has no sub-keys


@pytest.mark.parametrize("item", ["n_pairs", "", "n_pairs:5"])
def test_set_without_equals_sign(item):
    assert error("local", item) == f"--set {item!r}: expected key=value"


def test_unknown_profile():
    msg = error("huge")
    assert msg.startswith("--profile 'huge'") and all(p in msg for p in PROFILES)


@pytest.mark.parametrize(
    "item, key",
    [("n_pairs=0", "n_pairs"), ("n_pairs=-5", "n_pairs"), ("shard_size=0", "shard_size"), ("fk_batch=-1", "fk_batch")],
)
def test_validation_after_overrides(item, key):
    assert key in error("local", item)


# ---- the generic machinery, on a config with every supported field type -------------------
@dataclass
class Optim:
    lr: float = 3e-4
    betas: tuple[float, float] = (0.9, 0.999)
    schedule: Literal["cosine", "constant"] = "cosine"


@dataclass
class Demo:
    name: str = "demo"
    steps: int = 10
    amp: bool = False
    layers: list[int] = field(default_factory=lambda: [64, 64])
    optim: Optim = field(default_factory=Optim)

    def validate(self) -> None:
        if self.steps > 1000:
            raise PakeError(f"steps={self.steps}: at most 1000")


DEMO_PROFILES = {"smoke": {"steps": 2, "optim.lr": 1e-2}, "paper": {"layers": [1024] * 12}}


def demo(profile: str = "local", *sets: str) -> Demo:
    return resolve(Demo, DEMO_PROFILES, profile, list(sets))


def test_nested_keys_profiles_and_types():
    assert flat_keys(Demo()) == ["name", "steps", "amp", "layers", "optim.lr", "optim.betas", "optim.schedule"]
    smoke = demo("smoke")
    assert smoke.steps == 2 and smoke.optim.lr == 1e-2 and smoke.optim.betas == (0.9, 0.999)
    assert demo("paper").layers == [1024] * 12
    cfg = demo(
        "smoke",
        "optim.lr=1",
        "optim.betas=[0.5, 0.6]",
        "optim.schedule=constant",
        "amp=true",
        "layers=[8, 16.0]",
        "name=42",
    )
    assert cfg.optim.lr == 1.0 and type(cfg.optim.lr) is float
    assert cfg.optim.betas == (0.5, 0.6) and cfg.optim.schedule == "constant" and cfg.amp is True
    assert cfg.layers == [8, 16] and all(type(v) is int for v in cfg.layers)
    assert cfg.name == "42"
    assert to_dict(cfg) == dataclasses.asdict(cfg)
    assert to_dict(cfg)["optim"]["betas"] == (0.5, 0.6)
    assert demo() == Demo()  # resolving does not mutate the defaults
    assert Demo().optim.lr == 3e-4


@pytest.mark.parametrize(
    "item, needle",
    [
        ("optim.schedule=linear", "expected one of ['cosine', 'constant']"),
        ("optim.betas=[0.5]", "expected"),
        ("optim.betas=0.5", "expected"),
        ("amp=1", "expected bool"),
        ("amp=yes", "expected bool"),
        ("optim.lr=fast", "expected float"),
        ("layers=[1, 2.5]", "expected int"),
        ("optim=1", "unknown key"),  # a whole sub-config cannot be set
        ("optim.nope=1", "unknown key"),
        ("nope.lr=1", "unknown key"),
        ("steps=5000", "steps=5000: at most 1000"),  # validate() runs after all overrides
    ],
)
def test_generic_errors_name_the_key(item, needle):
    with pytest.raises(PakeError) as exc:
        demo("local", item)
    msg = str(exc.value)
    assert needle in msg and "\n" not in msg
    if "unknown key" in needle:
        assert "optim.lr" in msg  # the valid keys are listed, dotted


def test_profile_values_are_checked_like_overrides():
    with pytest.raises(PakeError, match="profile smoke: steps"):
        resolve(Demo, {"smoke": {"steps": "many"}}, "smoke", [])
    cfg = Demo()
    set_key(cfg, "optim.lr", 1, source="test")
    assert cfg.optim.lr == 1.0


def test_optional_fields_are_typed():
    """``int | None`` fields: a number is coerced and checked, "none" selects None."""
    import dataclasses

    from pake.config import resolve

    @dataclasses.dataclass
    class Cfg:
        limit: int | None = None

    assert resolve(Cfg, {}, "local", ["limit=5"]).limit == 5
    assert resolve(Cfg, {}, "local", ["limit=none"]).limit is None
    with pytest.raises(PakeError, match="--set limit"):
        resolve(Cfg, {}, "local", ["limit=abc"])


def test_an_added_field_at_its_default_leaves_the_artifact_id_unchanged():
    from pake.artifacts import artifact_id
    from pake.config import added_field, id_dict

    @dataclass
    class Old:
        a: int = 1

    @dataclass
    class New:
        a: int = 1
        flag: bool = added_field(False)

    @dataclass
    class Stage:
        inner: New = field(default_factory=New)

    old = {"inner": to_dict(Old())}
    assert id_dict(Stage()) == old  # artifacts built before the field keep their ids
    assert to_dict(Stage())["inner"]["flag"] is False  # ...while manifests record it
    changed = Stage(New(flag=True))
    assert id_dict(changed) == to_dict(changed)
    assert artifact_id("local", id_dict(changed), {}, "h") != artifact_id("local", old, {}, "h")


def test_a_removed_field_of_an_older_artifact_is_ignored_on_load():
    """LLCs trained before the fall-contact links moved into the robot spec still load."""
    from pake.config import from_dict, to_dict
    from pake.llc.env import LLCEnvConfig

    data = to_dict(LLCEnvConfig())
    data["terminations"]["fall_contact_links"] = ["trunk", "FR_upper"]
    assert from_dict(LLCEnvConfig, data) == LLCEnvConfig()
    data["terminations"]["no_such_field"] = 1
    with pytest.raises(PakeError, match="unknown key"):
        from_dict(LLCEnvConfig, data)
