"""What a well-formed manifest looks like, checked before anything in it is used.

Every value a consumer takes from a manifest has a type here: ids are ids (never paths), file
keys are relative paths inside the artifact (no ``..``, no absolute path), and kinds and input
names are plain directory names. A manifest of another schema version is refused as such (its
layout may differ), so the rest of the checks are those of this version.
"""

from __future__ import annotations

import re
from pathlib import PurePosixPath
from typing import Any

from pake.artifacts.identity import MANIFEST, MANIFEST_HASH, check_id
from pake.errors import PakeError

SCHEMA_VERSION = 1
REQUIRED = ("schema", "kind", "id", "files", "config", "inputs", "robot")
_SHA256 = re.compile(r"[0-9a-f]{64}")
_HEX = re.compile(r"[0-9a-f]+")
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")


def is_plain_name(value: Any) -> bool:
    """A single path component that cannot climb out of its directory."""
    return isinstance(value, str) and _NAME.fullmatch(value) is not None and value not in (".", "..")


def is_inner_path(value: Any) -> bool:
    """A relative POSIX path below the artifact directory: no ``..``, ``.``, empty or absolute parts."""
    if not isinstance(value, str) or not value or "\0" in value or value.startswith("/"):
        return False
    parts = value.split("/")
    return all(p not in ("", ".", "..") for p in parts) and str(PurePosixPath(value)) == value


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def check_structure(manifest: Any, where: str) -> dict:
    """``manifest`` if it is a well-formed manifest of this schema, else a one-line PakeError."""
    if not isinstance(manifest, dict):
        raise PakeError(f"{where}: corrupted {MANIFEST} (not a JSON object)")
    missing = set(REQUIRED) - set(manifest)
    if missing:
        raise PakeError(f"{where}: {MANIFEST} lacks {sorted(missing)}")
    if not _is_int(manifest["schema"]) or manifest["schema"] != SCHEMA_VERSION:
        raise PakeError(f"{where}: schema {manifest['schema']}, expected {SCHEMA_VERSION}")
    bad = _first_problem(manifest)
    if bad:
        raise PakeError(f"{where}: malformed {MANIFEST} ({bad})")
    return manifest


def _first_problem(m: dict) -> str | None:
    """The first thing wrong with a manifest that has the required keys, or None: the header,
    then the file records, then the input records."""
    return _header_problem(m) or _files_problem(m["files"]) or _inputs_problem(m["inputs"])


def _id_problem(value: Any, what: str) -> str | None:
    try:
        check_id(value, what)
    except PakeError as exc:
        return str(exc)
    return None


def _header_problem(m: dict) -> str | None:
    if not is_plain_name(m["kind"]):
        return f"kind {m['kind']!r} is not a plain name"
    bad_id = _id_problem(m["id"], "id")
    if bad_id:
        return bad_id
    for key in ("files", "config", "inputs", "robot"):
        if not isinstance(m[key], dict):
            return f"{key} is not an object"
    if "metrics" in m and not isinstance(m["metrics"], dict):
        return "metrics is not an object"
    for key in ("created", "code_version"):
        if key in m and not isinstance(m[key], str):
            return f"{key} is not a string"
    if MANIFEST_HASH in m and not (isinstance(m[MANIFEST_HASH], str) and _SHA256.fullmatch(m[MANIFEST_HASH])):
        return f"{MANIFEST_HASH} is not a sha256"
    return None


def _files_problem(files: dict) -> str | None:
    for rel, rec in files.items():
        if not is_inner_path(rel) or rel == MANIFEST:
            return f"files: {rel!r} is not a relative path inside the artifact"
        if not isinstance(rec, dict) or not isinstance(rec.get("sha256"), str) or not _SHA256.fullmatch(rec["sha256"]):
            return f"files: {rel} has no sha256"
        if not _is_int(rec.get("size")) or rec["size"] < 0:
            return f"files: {rel} has no size"
    return None


def _inputs_problem(inputs: dict) -> str | None:
    for name, rec in inputs.items():
        if not is_plain_name(name) or not isinstance(rec, dict):
            return f"inputs: {name!r} is not an input record"
        if not is_plain_name(rec.get("kind")):
            return f"inputs.{name}.kind {rec.get('kind')!r} is not a plain name"
        bad_id = _id_problem(rec.get("id"), f"inputs.{name}.id")
        if bad_id:
            return bad_id
        if not isinstance(rec.get("content_hash"), str) or not _HEX.fullmatch(rec["content_hash"]):
            return f"inputs.{name}.content_hash is not a hash"
    return None
