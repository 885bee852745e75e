"""What makes a manifest trustworthy: ids that are ids, an id that its manifest reproduces, and
a hash of the manifest's own content.

An id is ``<profile>-<10 hex digits>`` (:func:`artifact_id`): it names a directory, so anything
else (a path, ``..``) is refused before it is joined to one. The id hashes the resolved config as
:func:`pake.config.id_dict` gives it — fields declared with :func:`pake.config.added_field` left
out at their default — while the manifest records the full config; :func:`id_configs` undoes
that difference from the recorded config and the config class of the artifact's kind
(``stages/kinds.py``). Keys a class has since removed (``REMOVED_FIELDS``) were hashed when the
artifact was built, so they stay in. The manifest hash covers everything else a consumer reads
from the manifest (metrics, file hashes); manifests written before it existed have none, which
``pake artifacts verify`` reports as a warning.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import re
from collections.abc import Iterator
from typing import Any

from pake.config import ADDED, PROFILES, field_default
from pake.errors import PakeError

MANIFEST = "manifest.json"
ID_HASH_LEN = 10  # hex digits of an id's hash part
ID_PATTERN = re.compile(rf"({'|'.join(PROFILES)})-[0-9a-f]{{{ID_HASH_LEN}}}")
MANIFEST_HASH = "manifest_hash"  # key of the manifest's own hash (manifests since this module)
NO_MANIFEST_HASH = "no manifest hash (written before manifests were hashed; its metrics cannot be checked)"


def is_id(value: Any) -> bool:
    """Whether ``value`` has the form :func:`artifact_id` gives."""
    return isinstance(value, str) and ID_PATTERN.fullmatch(value) is not None


def check_id(value: Any, where: str) -> str:
    """``value`` if it is an artifact id, else a one-line PakeError naming ``where`` it came from."""
    if not is_id(value):
        raise PakeError(f"{where}: {value!r} is not an artifact id (expected <{'|'.join(PROFILES)}>-<10 hex digits>)")
    return value


def canonical_json(obj: Any) -> str:
    """One text per value: keys sorted, no spaces (what every hash here is of)."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


def short_hash(obj: Any, n: int = ID_HASH_LEN) -> str:
    return hashlib.sha256(canonical_json(obj).encode()).hexdigest()[:n]


def artifact_id(profile: str, config: dict, input_ids: dict[str, str], robot_hash: str) -> str:
    """Deterministic id: ``<profile>-<hash of (resolved config, input ids, robot spec hash)>``."""
    return f"{profile}-{short_hash({'config': config, 'inputs': input_ids, 'robot': robot_hash})}"


def manifest_hash(manifest: dict) -> str:
    """sha256 of the manifest's canonical JSON without its own hash (as read back from disk)."""
    body = {k: v for k, v in json.loads(canonical_json(manifest)).items() if k != MANIFEST_HASH}
    return hashlib.sha256(canonical_json(body).encode()).hexdigest()


def without_added_defaults(config: dict, default: Any) -> dict:
    """``config`` (a recorded, JSON-shaped config) without the added fields at their default,
    walking the dataclass ``default`` instance for the nested classes."""
    fields = {f.name: f for f in dataclasses.fields(default)}
    out = {}
    for key, value in config.items():
        f = fields.get(key)
        if f is not None and f.metadata.get(ADDED) and _at_default(field_default(f), value):
            continue
        nested = getattr(default, key, None) if f is not None else None
        is_nested = isinstance(value, dict) and dataclasses.is_dataclass(nested)
        out[key] = without_added_defaults(value, nested) if is_nested else value
    return out


def _at_default(default: Any, value: Any) -> bool:
    """Whether a recorded ``value`` is ``default``. A nested config's record may predate some of
    its keys: they count at their default, as :func:`pake.config.from_dict` reads them."""
    want, got = _json_value(default), _json_value(value)
    if isinstance(want, dict) and isinstance(got, dict):
        got = {**want, **got}
    return want == got


def _json_value(value: Any) -> Any:
    """``value`` as JSON reads it back (a tuple becomes a list), so that a default compares equal
    to its recorded form whether or not the record has been through JSON yet (a nested config
    as its dict)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = dataclasses.asdict(value)
    return json.loads(canonical_json(value))


def id_configs(kind: str, config: dict) -> Iterator[dict]:
    """The configs an artifact of ``kind`` with this recorded config may have hashed: the record
    itself and, when its kind's class declares added fields, the record without those at their
    default (computed only if asked for: it imports the stage). Either resolves (through
    :func:`pake.config.from_dict`) to the same config, so accepting both admits no other behaviour."""
    yield config
    from stages.kinds import config_class

    cls = config_class(kind)
    if cls is not None and (stripped := without_added_defaults(config, cls())) != config:
        yield stripped


def recorded_id(manifest: dict, config: dict) -> str:
    """The id of ``manifest``'s profile, inputs and robot hash with ``config``."""
    profile = manifest["id"].split("-", 1)[0]
    inputs = {name: rec["id"] for name, rec in manifest["inputs"].items()}
    return artifact_id(profile, config, inputs, manifest["robot"].get("hash"))


def id_problem(manifest: dict) -> str | None:
    """Why ``manifest``'s id is not the one its config, inputs and robot hash give, or None."""
    ids = []
    for config in id_configs(manifest["kind"], manifest["config"]):
        ids.append(recorded_id(manifest, config))
        if ids[-1] == manifest["id"]:
            return None
    return f"{MANIFEST}: id {manifest['id']} is not what its config, inputs and robot hash to ({ids[-1]}): edited?"


def hash_problem(manifest: dict) -> str | None:
    """Why the manifest's own hash does not match its content, or None (also when it has none)."""
    recorded = manifest.get(MANIFEST_HASH)
    if recorded is None or recorded == manifest_hash(manifest):
        return None
    return f"{MANIFEST}: content does not match its {MANIFEST_HASH}: edited since it was written"
