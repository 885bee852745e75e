"""Stage configuration as data: one dataclass tree per stage, profiles, ``--set`` overrides.

A stage's config class holds the ``local`` defaults; each profile is a dict of dotted-key
overrides on top of them. The resolved config (profile + ``--set``) is what an artifact records
and what its id hashes (docs/design.md). A field added after artifacts were built is declared
with :func:`added_field`: at its default it is left out of the id, so those artifacts (hours of
training, shipped) keep their ids, while any other value makes a new one. A field that left the
config (say, a robot fact that moved into the robot spec) is named in its class's
``REMOVED_FIELDS``: older artifacts that still carry it load, and the value is ignored.

Values are checked by range before any work starts: a nested config class checks itself in
``validate(key)`` (``key``: its dotted place, e.g. ``ppo`` or ``env.llc``), a stage's config in
``validate()``, and every config's ``seed`` is a seed (:func:`check_seed`).
"""

from __future__ import annotations

import copy
import dataclasses
import tomllib
import types
import typing
from typing import Any, TypeVar

from pake.errors import PakeError

PROFILES = ("smoke", "local", "paper")
# Seeds are non-negative (numpy and torch refuse others) and stay below 2^32, so that the seeds
# derived from them (seed · 10^6 + episode and the like) stay within 64 bits.
MAX_SEED = 2**32 - 1
ConfigT = TypeVar("ConfigT")


def _fields(obj: Any) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(obj)}


def flat_keys(obj: Any, prefix: str = "") -> list[str]:
    keys = []
    for name in _fields(obj):
        value = getattr(obj, name)
        if dataclasses.is_dataclass(value):
            keys += flat_keys(value, f"{prefix}{name}.")
        else:
            keys.append(f"{prefix}{name}")
    return keys


def _parse_literal(text: str) -> Any:
    """A ``--set`` value: a TOML literal (1e6, true, [1, 2], "x") or else a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _coerce(value: Any, hint: Any, key: str, source: str) -> Any:
    """``value`` (a TOML literal, a profile's or a manifest's value) as the field type ``hint``,
    else a one-line PakeError naming ``source``, ``key`` and the expected type."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return _coerce_union(value, hint, key, source)
    try:
        return _coerce_value(value, hint, key, source)
    except (TypeError, ValueError):
        name = getattr(hint, "__name__", str(hint))
        raise PakeError(f"{source} {key}={value!r}: expected {name}") from None


def _coerce_union(value: Any, hint: Any, key: str, source: str) -> Any:
    """E.g. ``int | None``: "none" (or null) selects None, else the first member type that takes
    the value; the last member's error if none does."""
    args = typing.get_args(hint)
    if type(None) in args and (value is None or (isinstance(value, str) and value.lower() in ("none", "null"))):
        return None
    errors = []
    for arg in (a for a in args if a is not type(None)):
        try:
            return _coerce(value, arg, key, source)
        except PakeError as exc:
            errors.append(exc)
    raise errors[-1]


def _coerce_value(value: Any, hint: Any, key: str, source: str) -> Any:
    """:func:`_coerce` of a non-union hint; TypeError or ValueError for a value of the wrong type.
    No bool passes for a number (TOML ``true`` is not 1), and a float only for an int when whole."""
    origin = typing.get_origin(hint)
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise TypeError
    if hint is int:
        return _as_int(value)
    if hint is float:
        if isinstance(value, bool):
            raise TypeError
        return float(value)
    if hint is str:
        return str(value)
    if origin in (tuple, list):
        return _coerce_sequence(value, hint, key, source)
    if origin is typing.Literal and value not in typing.get_args(hint):
        raise PakeError(f"{source} {key}={value!r}: expected one of {list(typing.get_args(hint))}")
    return value


def _as_int(value: Any) -> int:
    if isinstance(value, bool):
        raise TypeError
    if isinstance(value, float) and value.is_integer():
        return int(value)
    if isinstance(value, int):
        return value
    raise TypeError


def _coerce_sequence(value: Any, hint: Any, key: str, source: str) -> list | tuple:
    """A list, a ``tuple[X, ...]`` or a fixed-length tuple, element by element."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if not isinstance(value, (list, tuple)):
        raise TypeError
    if origin is tuple and args and args[-1] is not Ellipsis:
        if len(args) != len(value):
            raise TypeError
        return tuple(_coerce(v, a, key, source) for v, a in zip(value, args))
    inner = args[0] if args else Any
    out = [_coerce(v, inner, key, source) for v in value]
    return tuple(out) if origin is tuple else out


def set_key(cfg: Any, key: str, value: Any, source: str = "--set") -> None:
    """Set dotted ``key`` on a (nested) dataclass, coercing to the field's type."""
    parts = key.split(".")
    obj = cfg
    for part in parts[:-1]:
        if not dataclasses.is_dataclass(obj) or part not in _fields(obj):
            raise PakeError(f"{source} {key}: unknown key (valid: {', '.join(flat_keys(cfg))})")
        obj = getattr(obj, part)
    leaf = parts[-1]
    if not dataclasses.is_dataclass(obj) or leaf not in _fields(obj) or dataclasses.is_dataclass(getattr(obj, leaf)):
        raise PakeError(f"{source} {key}: unknown key (valid: {', '.join(flat_keys(cfg))})")
    hint = typing.get_type_hints(type(obj))[leaf]
    setattr(obj, leaf, _coerce(value, hint, key, source))


def resolve(cls: type[ConfigT], profiles: dict[str, dict[str, Any]], profile: str, overrides: list[str]) -> ConfigT:
    """Defaults → profile overrides → ``--set key=value`` overrides, validated and typed."""
    if profile not in PROFILES:
        raise PakeError(f"--profile {profile!r}: expected one of {list(PROFILES)}")
    cfg = cls()
    for key, value in profiles.get(profile, {}).items():
        set_key(cfg, key, value, source=f"profile {profile}:")
    for item in overrides:
        if "=" not in item:
            raise PakeError(f"--set {item!r}: expected key=value")
        key, text = item.split("=", 1)
        set_key(cfg, key.strip(), _parse_literal(text.strip()))
    validate_tree(cfg)
    return cfg


def check_seed(value: Any, what: str) -> None:
    """A seed is an integer in [0, MAX_SEED]; ``what`` names it as given (``--seed -1``)."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= MAX_SEED:
        raise PakeError(f"{what}: expected a seed, an integer in [0, {MAX_SEED}]")


def validate_tree(cfg: Any) -> None:
    """Range checks of a resolved config: its ``seed``, each nested class's ``validate(key)``
    (innermost first), then the class's own ``validate()``."""
    if "seed" in _fields(cfg):
        check_seed(cfg.seed, f"seed={cfg.seed}")
    _validate_nested(cfg, "")
    validate = getattr(cfg, "validate", None)
    if callable(validate):
        validate()


def _validate_nested(obj: Any, prefix: str) -> None:
    for name in _fields(obj):
        value = getattr(obj, name)
        if dataclasses.is_dataclass(value):
            _validate_nested(value, f"{prefix}{name}.")
            validate = getattr(value, "validate", None)
            if callable(validate):
                validate(f"{prefix}{name}")


ADDED = "pake_added"  # field metadata key set by added_field


def added_field(default: Any) -> Any:
    """A config field added after artifacts were built; its default is the old behaviour. A
    nested config's default is copied into each instance."""
    if dataclasses.is_dataclass(default) and not isinstance(default, type):
        return dataclasses.field(default_factory=lambda: copy.deepcopy(default), metadata={ADDED: True})
    return dataclasses.field(default=default, metadata={ADDED: True})


def field_default(f: dataclasses.Field) -> Any:
    """A field's default value, made by its factory where it has one."""
    if f.default is dataclasses.MISSING and f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return f.default


def to_dict(cfg: Any) -> dict:
    return dataclasses.asdict(cfg)


def id_dict(cfg: Any) -> dict:
    """:func:`to_dict` without the :func:`added_field` fields that are at their default: what
    an artifact id hashes."""
    full, out = to_dict(cfg), {}
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if f.metadata.get(ADDED) and value == field_default(f):
            continue
        out[f.name] = id_dict(value) if dataclasses.is_dataclass(value) else full[f.name]
    return out


def from_dict(cls: type[ConfigT], data: dict, source: str = "config") -> ConfigT:
    """Rebuild a (nested) config dataclass from its :func:`to_dict` form, e.g. from a manifest."""
    cfg = cls()
    for key, value in _flatten(data):
        if not _removed(cfg, key):
            set_key(cfg, key, value, source=source)
    return cfg


def _removed(cfg: Any, key: str) -> bool:
    """Whether dotted ``key`` names a field its class declares in ``REMOVED_FIELDS``."""
    *parents, leaf = key.split(".")
    obj = cfg
    for part in parents:
        if not dataclasses.is_dataclass(obj) or part not in _fields(obj):
            return False
        obj = getattr(obj, part)
    return leaf in getattr(type(obj), "REMOVED_FIELDS", ())


def _flatten(data: dict, prefix: str = "") -> list[tuple[str, Any]]:
    out = []
    for k, v in data.items():
        if isinstance(v, dict):
            out += _flatten(v, f"{prefix}{k}.")
        else:
            out.append((f"{prefix}{k}", v))
    return out
