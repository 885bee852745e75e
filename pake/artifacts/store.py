"""Versioned, content-addressed stage artifacts (DESIGN.md §2).

An artifact is ``<root>/<kind>/<id>/`` with a ``manifest.json``. It is built in a hidden sibling
directory and renamed into place only when complete, so a directory with a valid manifest is a
complete artifact and nothing else is. Inputs are refused with a one-line :class:`PakeError`.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import os
import shutil
import subprocess
from collections.abc import Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pake.errors import PakeError

SCHEMA_VERSION = 1
MANIFEST = "manifest.json"
PARTIAL_PREFIX = ".partial-"
_HASH_BLOCK = 1 << 22


def canonical_json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


def short_hash(obj: Any, n: int = 10) -> str:
    return hashlib.sha256(canonical_json(obj).encode()).hexdigest()[:n]


def artifact_id(profile: str, config: dict, input_ids: dict[str, str], robot_hash: str) -> str:
    """Deterministic id: ``<profile>-<hash of (resolved config, input ids, robot spec hash)>``."""
    return f"{profile}-{short_hash({'config': config, 'inputs': input_ids, 'robot': robot_hash})}"


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(_HASH_BLOCK):
            h.update(block)
    return h.hexdigest()


def hash_files(root: Path, rels: Iterable[str], threads: int | None = None) -> dict[str, str]:
    """sha256 of many files in parallel threads (hashlib releases the GIL on large blocks)."""
    rels = sorted(rels)
    with ThreadPoolExecutor(max_workers=threads or os.cpu_count() or 1) as pool:
        return dict(zip(rels, pool.map(lambda r: file_sha256(root / r), rels)))


def code_version() -> str:
    """``git describe --always --dirty`` of the source tree, or 'unknown' outside a checkout."""
    src = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty"], cwd=src, capture_output=True, text=True, timeout=10
        )
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _list_files(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file() and p.name != MANIFEST)


@dataclass(frozen=True)
class Artifact:
    """A complete artifact on disk and its manifest."""

    path: Path
    manifest: dict

    @property
    def kind(self) -> str:
        return self.manifest["kind"]

    @property
    def id(self) -> str:
        return self.manifest["id"]

    @property
    def content_hash(self) -> str:
        """Hash of the artifact's file hashes: what downstream manifests record for an input."""
        return short_hash(self.manifest["files"], 16)

    @property
    def config(self) -> dict:
        return self.manifest["config"]

    @property
    def metrics(self) -> dict:
        return self.manifest.get("metrics", {})

    def verify(self, deep: bool = True) -> list[str]:
        """Problems found: missing / resized files, and with ``deep`` any hash mismatch."""
        problems = []
        files: dict[str, dict] = self.manifest["files"]
        existing = [r for r in files if (self.path / r).is_file()]
        problems += [f"{r}: missing" for r in files if r not in existing]
        for r in existing:
            if (self.path / r).stat().st_size != files[r]["size"]:
                problems.append(f"{r}: size {(self.path / r).stat().st_size} != {files[r]['size']}")
        if deep and not problems:
            actual = hash_files(self.path, existing)
            problems += [f"{r}: hash mismatch" for r in existing if actual[r] != files[r]["sha256"]]
        return problems


def read_manifest(path: Path) -> dict:
    """The manifest of an artifact directory, or a PakeError saying why it is not one."""
    mpath = path / MANIFEST
    if not path.is_dir():
        raise PakeError(f"artifact {path}: not found")
    if not mpath.is_file():
        raise PakeError(f"artifact {path}: incomplete (no {MANIFEST})")
    try:
        manifest = json.loads(mpath.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise PakeError(f"artifact {path}: corrupted {MANIFEST} ({exc})") from exc
    if not isinstance(manifest, dict):
        raise PakeError(f"artifact {path}: corrupted {MANIFEST} (not a JSON object)")
    missing = {"schema", "kind", "id", "files", "config", "inputs", "robot"} - set(manifest)
    if missing:
        raise PakeError(f"artifact {path}: {MANIFEST} lacks {sorted(missing)}")
    return manifest


class ArtifactStore:
    """The artifacts directory: lookup, validation of inputs, and atomic building."""

    def __init__(self, root: str | Path):
        self.root = Path(root)

    def path(self, kind: str, art_id: str) -> Path:
        return self.root / kind / art_id

    def find(self, kind: str, art_id: str) -> Artifact | None:
        """The complete artifact ``kind/art_id`` if there is one (no hashing)."""
        path = self.path(kind, art_id)
        try:
            return Artifact(path, read_manifest(path))
        except PakeError:
            return None

    def resolve(self, ref: str, kind: str | None = None) -> Path:
        """An artifact reference is a path, ``kind/id`` or a bare id (searched in every kind)."""
        p = Path(ref)
        if (p / MANIFEST).exists() or p.is_dir():
            return p
        if kind and self.path(kind, ref).exists():
            return self.path(kind, ref)
        if (self.root / ref).is_dir():
            return self.root / ref
        hits = [d for d in self.root.glob(f"*/{ref}") if d.is_dir()] if self.root.is_dir() else []
        # Directories that merely share the id (reports/<id>, leftovers) must not shadow an artifact.
        with_manifest = [h for h in hits if (h / MANIFEST).is_file()]
        hits = with_manifest or hits
        if kind:
            # A lone artifact of another kind is returned anyway, so that load() names the mismatch.
            hits = [h for h in hits if h.parent.name == kind] or (with_manifest if len(with_manifest) == 1 else [])
        if len(hits) == 1:
            return hits[0]
        if len(hits) > 1:
            raise PakeError(f"artifact {ref!r}: ambiguous, matches {[str(h) for h in hits]}")
        raise PakeError(f"artifact {ref!r}: not found under {self.root}" + (f"/{kind}" if kind else ""))

    def load(self, ref: str, kind: str, robot_hash: str | None = None, deep: bool = True) -> Artifact:
        """Load an input artifact, refusing it (one-line PakeError) if it is missing, incomplete,
        corrupted, of another schema or kind, or built for another robot."""
        path = self.resolve(ref, kind)
        manifest = read_manifest(path)
        art = Artifact(path, manifest)
        if manifest["schema"] != SCHEMA_VERSION:
            raise PakeError(f"artifact {path}: schema {manifest['schema']}, expected {SCHEMA_VERSION}")
        if manifest["kind"] != kind:
            raise PakeError(f"artifact {path}: is a {manifest['kind']!r} artifact, expected {kind!r}")
        if robot_hash is not None and manifest["robot"].get("hash") != robot_hash:
            raise PakeError(
                f"artifact {path}: built for robot {manifest['robot'].get('name')!r} "
                f"(spec hash {str(manifest['robot'].get('hash'))[:12]}), not the current robot spec"
            )
        problems = art.verify(deep=deep)
        if problems:
            raise PakeError(f"artifact {path}: corrupted ({'; '.join(problems[:3])})")
        return art

    def list(self) -> list[Artifact]:
        arts = []
        if self.root.is_dir():
            for d in sorted(self.root.glob("*/*")):
                if d.is_dir() and not d.name.startswith("."):
                    try:
                        arts.append(Artifact(d, read_manifest(d)))
                    except PakeError:
                        continue
        return arts

    def unreadable(self) -> list[str]:
        """Why each directory whose ``manifest.json`` exists but is rejected is not an artifact.

        :meth:`list` skips them (they are not artifacts), but one that was committed and then
        damaged must not let ``pake artifacts verify`` pass."""
        problems = []
        if self.root.is_dir():
            for m in sorted(self.root.glob(f"*/*/{MANIFEST}")):
                if not m.parent.name.startswith("."):
                    try:
                        read_manifest(m.parent)
                    except PakeError as exc:
                        problems.append(str(exc))
        return problems

    def partial_dir(self, kind: str, art_id: str) -> Path:
        return self.root / kind / f"{PARTIAL_PREFIX}{art_id}"

    def begin(self, kind: str, art_id: str, fresh: bool = False) -> ArtifactBuilder:
        """Start (or, unless ``fresh``, resume) building ``kind/art_id`` in its partial directory."""
        tmp = self.partial_dir(kind, art_id)
        if fresh and tmp.exists():
            shutil.rmtree(tmp)
        try:
            tmp.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise PakeError(f"--artifacts-dir {self.root}: cannot create {tmp} ({exc.strerror})") from exc
        if not os.access(tmp, os.W_OK):
            raise PakeError(f"--artifacts-dir {self.root}: {tmp} is not writable")
        return ArtifactBuilder(self, kind, art_id, tmp)


class ArtifactBuilder:
    """Files of an artifact under construction; :meth:`commit` makes it a complete artifact."""

    def __init__(self, store: ArtifactStore, kind: str, art_id: str, tmp: Path):
        self.store, self.kind, self.id, self.dir = store, kind, art_id, tmp

    def commit(
        self,
        *,
        config: dict,
        inputs: dict[str, Artifact],
        robot: dict,
        metrics: dict | None = None,
        known_hashes: dict[str, str] | None = None,
    ) -> Artifact:
        """Hash every file (reusing ``known_hashes``), write the manifest, rename into place."""
        rels = _list_files(self.dir)
        known = {r: h for r, h in (known_hashes or {}).items() if r in rels}
        hashes = {**hash_files(self.dir, [r for r in rels if r not in known]), **known}
        manifest = {
            "schema": SCHEMA_VERSION,
            "kind": self.kind,
            "id": self.id,
            "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "code_version": code_version(),
            "config": config,
            "inputs": {k: {"kind": a.kind, "id": a.id, "content_hash": a.content_hash} for k, a in inputs.items()},
            "robot": robot,
            "files": {r: {"sha256": hashes[r], "size": (self.dir / r).stat().st_size} for r in rels},
            "metrics": metrics or {},
        }
        tmp_manifest = self.dir / (MANIFEST + ".tmp")
        tmp_manifest.write_text(json.dumps(manifest, indent=2, default=str) + "\n")
        tmp_manifest.rename(self.dir / MANIFEST)
        final = self.store.path(self.kind, self.id)
        if final.exists():  # --force rebuild: move the old one aside first, then drop it
            trash = final.with_name(f".old-{self.id}-{os.getpid()}")
            final.rename(trash)
            self.dir.rename(final)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            self.dir.rename(final)
        return Artifact(final, manifest)

    def abort(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)
