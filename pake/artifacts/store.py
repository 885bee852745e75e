"""Versioned, content-addressed stage artifacts (docs/design.md).

An artifact is ``<root>/<kind>/<id>/`` with a ``manifest.json``. It is built in a hidden sibling
directory and renamed into place only when complete, so a directory with a valid manifest is a
complete artifact and nothing else is. Inputs are refused with a one-line :class:`PakeError`:
missing, incomplete, corrupted files, and a manifest that is malformed
(pake/artifacts/manifest_schema.py) or edited since it was written (pake/artifacts/identity.py).
"""

from __future__ import annotations

import builtins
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

from pake.artifacts.atomic import swap_dir, write_atomic
from pake.artifacts.identity import (
    MANIFEST,
    MANIFEST_HASH,
    NO_MANIFEST_HASH,
    artifact_id,
    canonical_json,
    check_id,
    hash_problem,
    id_problem,
    manifest_hash,
    short_hash,
)
from pake.artifacts.manifest_schema import SCHEMA_VERSION, check_structure, is_plain_name
from pake.errors import PakeError

__all__ = ["MANIFEST", "SCHEMA_VERSION", "Artifact", "ArtifactBuilder", "ArtifactStore", "artifact_id",
           "canonical_json", "read_manifest", "short_hash"]  # fmt: skip

PARTIAL_PREFIX = ".partial-"
# What a partial directory is building: kind, id, resolved config and input ids, written when the
# build begins so that a running training's checkpoint can be evaluated under its own config
# (``pake eval-llc --llc <partial dir>``). The manifest supersedes it at the commit.
PARTIAL_RUN = "run.json"
# The optional parts of an artifact, which nothing reads to use it, so an artifact shipped without
# them is whole: a policy's training state (critic, optimiser moments; pake/rl/policy_io.py), which
# only continuing its training needs, and the TensorBoard event files (for `tensorboard --logdir`),
# which a shipped copy leaves out where a learning-curve CSV holds the same scalars.
TRAINING_STATE = "training.safetensors"
TENSORBOARD_DIR = "tb"
CURVE_CSV = "learning_curve*.csv"  # the policy stages' curves (pake/rl/callbacks.py); the KNF has only tb/
SHIPPED_DIR = "pretrained"  # shipped artifacts: <store>/pretrained and the repository's artifacts/pretrained
REPO_SHIPPED = Path(__file__).resolve().parents[2] / "artifacts" / SHIPPED_DIR
CONTENT_HASH_LEN = 16  # hex digits of an artifact's content hash (what dependants record)
_HASH_BLOCK = 1 << 22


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
    """Every file below ``root`` but its manifest; a symbolic link is refused (an artifact holds
    its own bytes, or its hashes say nothing about what a consumer reads)."""
    rels = []
    for dirpath, dirnames, filenames in os.walk(root):
        for name in [*dirnames, *filenames]:
            if os.path.islink(os.path.join(dirpath, name)):
                raise PakeError(f"artifact {root}: {os.path.join(dirpath, name)} is a symbolic link, not a file")
        rels += [os.path.relpath(os.path.join(dirpath, f), root) for f in filenames]
    return sorted(r for r in rels if r != MANIFEST)


def _linked(root: Path, rel: str, checked: dict[Path, bool]) -> bool:
    """Whether ``rel`` or a directory on its way below ``root`` is a symbolic link."""
    p = root
    for part in rel.split("/"):
        p = p / part
        if p not in checked:
            checked[p] = p.is_symlink()
        if checked[p]:
            return True
    return False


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
        return short_hash(self.manifest["files"], CONTENT_HASH_LEN)

    @property
    def config(self) -> dict:
        return self.manifest["config"]

    @property
    def metrics(self) -> dict:
        return self.manifest.get("metrics", {})

    def verify(self, deep: bool = True) -> list[str]:
        """Problems found: a manifest edited since it was written (its own hash, or an id its
        config, inputs and robot no longer give), symbolic links, missing or resized files, and
        with ``deep`` any file hash mismatch. Without ``deep`` it reads no file's content."""
        problems = [p for p in (hash_problem(self.manifest), id_problem(self.manifest)) if p]
        files: dict[str, dict] = self.manifest["files"]
        checked: dict[Path, bool] = {}
        linked = [r for r in files if _linked(self.path, r, checked)]
        problems += [f"{r}: a symbolic link, not a file of the artifact" for r in linked]
        existing = [r for r in files if r not in linked and (self.path / r).is_file()]
        missing = [r for r in files if r not in linked and r not in existing and not is_optional(r)]
        problems += [f"{r}: missing" for r in missing]
        for r in existing:
            if (self.path / r).stat().st_size != files[r]["size"]:
                problems.append(f"{r}: size {(self.path / r).stat().st_size} != {files[r]['size']}")
        if deep and not problems:
            actual = hash_files(self.path, existing)
            problems += [f"{r}: hash mismatch" for r in existing if actual[r] != files[r]["sha256"]]
        return problems

    def warnings(self) -> list[str]:
        """What :meth:`verify` cannot check of this artifact (an older manifest has no own hash)."""
        return [] if MANIFEST_HASH in self.manifest else [NO_MANIFEST_HASH]

    def check_file(self, rel: str) -> None:
        """Refuse (one line) the artifact unless its file ``rel`` has the recorded hash: for a
        command that reads that one file anyway, after a shallow :meth:`verify`."""
        rec = self.manifest["files"].get(rel)
        if rec is None:
            raise PakeError(f"artifact {self.path}: {rel} is not one of its files")
        if file_sha256(self.path / rel) != rec["sha256"]:
            raise PakeError(f"artifact {self.path}: corrupted ({rel}: hash mismatch)")


def is_optional(rel: str) -> bool:
    """Whether the artifact file ``rel`` may be left out (training state, TensorBoard logs)."""
    return Path(rel).name == TRAINING_STATE or _is_tensorboard(rel)


def _is_tensorboard(rel: str) -> bool:
    return Path(rel).parts[0] == TENSORBOARD_DIR


def ship(art: Artifact, dest: Path, with_training: bool = False) -> Artifact:
    """A copy of ``art`` in the new directory ``dest`` (``pake artifacts ship``), checked in full
    before and after, without its TensorBoard logs where a learning-curve CSV holds their scalars
    and, unless ``with_training``, without its training state. Built beside ``dest`` and renamed
    into place, so ``dest`` is whole or absent."""
    if dest.exists():
        raise PakeError(f"--to {dest}: already exists; ship into a new directory")
    if problems := art.verify(deep=True):
        raise PakeError(f"artifact {art.path}: corrupted ({'; '.join(problems[:3])})")
    tmp = dest.with_name(f".ship-{dest.name}")
    shutil.rmtree(tmp, ignore_errors=True)
    has_curve = any(Path(rel).match(CURVE_CSV) for rel in art.manifest["files"])
    try:
        for rel in [*art.manifest["files"], MANIFEST]:
            # TensorBoard logs where the curve CSV holds their scalars; the training state unless asked for.
            left_out = has_curve if _is_tensorboard(rel) else is_optional(rel) and not with_training
            if left_out or not (art.path / rel).is_file():
                continue  # left out here, or already by an earlier ship
            (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(art.path / rel, tmp / rel)
        copied = Artifact(tmp, read_manifest(tmp))
        if problems := copied.verify(deep=True):
            raise PakeError(f"--to {dest}: the copy does not verify ({'; '.join(problems[:3])})")
        os.replace(tmp, dest)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return Artifact(dest, copied.manifest)


SHIP_TRIES = 3  # copies of a partial run that a running training may change under the copy


def partial_ship_name(kind: str, art_id: str) -> str:
    """The directory name under which a stage finds a shipped partial run of its id."""
    return f"{kind}-partial-{art_id}"


def ship_partial(src: Path, dest: Path) -> PartialRun:
    """A copy of the partial run ``src`` (a partial directory that :data:`PARTIAL_RUN` describes)
    at ``dest``, which must be named :func:`partial_ship_name`: rerunning the stage's command
    where it is shipped continues the run (``pake artifacts ship``). Its TensorBoard logs and the
    temporaries of a swap are left out. The run may be training: the copy is taken again while a
    file changed under it (a checkpoint swapped mid-copy), up to :data:`SHIP_TRIES` times. An
    earlier ship of the same run at ``dest`` is replaced in one swap."""
    if not (src / PARTIAL_RUN).is_file():
        raise PakeError(f"{src}: neither an artifact nor a partial run (no {PARTIAL_RUN})")
    run = read_partial_run(src, None, str(src))
    if dest.name != (want := partial_ship_name(run.kind, run.id)):
        raise PakeError(f"--to {dest}: a partial {run.kind} run ships as {want}, the name stages look for")
    tmp = dest.with_name(f".ship-{dest.name}")
    try:
        for _ in range(SHIP_TRIES):
            shutil.rmtree(tmp, ignore_errors=True)
            before = _run_files(src)
            for rel in before:
                (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
                try:
                    shutil.copy2(src / rel, tmp / rel)
                except FileNotFoundError:
                    break  # swapped away meanwhile: copy again
            if _run_files(src) == before:
                swap_dir(tmp, dest)
                return PartialRun(dest, run.kind, run.id, run.config, run.robot)
        raise PakeError(f"{src}: its files kept changing while copied ({SHIP_TRIES} tries); ship it again")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _run_files(root: Path) -> dict[str, tuple[int, int]]:
    """A partial run's files to ship (relative path → size, mtime): not its TensorBoard logs, nor
    the directories being written before a swap (``*.tmp``) or set aside by one and the atomic
    writes' temporaries (hidden names)."""
    files = {}
    for f in sorted(root.rglob("*")):
        rel = f.relative_to(root)
        transient = any(part.startswith(".") or part.endswith(".tmp") for part in rel.parts)
        if f.is_file() and rel.parts[0] != TENSORBOARD_DIR and not transient:
            st = f.stat()
            files[rel.as_posix()] = (st.st_size, st.st_mtime_ns)
    return files


def read_manifest(path: Path) -> dict:
    """The manifest of an artifact directory, or a PakeError saying why it is not one: missing,
    not JSON, malformed (pake/artifacts/manifest_schema.py) or of another schema."""
    mpath = path / MANIFEST
    if not path.is_dir():
        raise PakeError(f"artifact {path}: not found")
    if not mpath.is_file():
        raise PakeError(f"artifact {path}: incomplete (no {MANIFEST})")
    if mpath.is_symlink():
        raise PakeError(f"artifact {path}: {MANIFEST} is a symbolic link, not the artifact's own")
    try:
        manifest = json.loads(mpath.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise PakeError(f"artifact {path}: corrupted {MANIFEST} ({exc})") from exc
    return check_structure(manifest, f"artifact {path}")


class ArtifactStore:
    """The artifacts directory: lookup, validation of inputs, and atomic building."""

    def __init__(self, root: str | Path):
        self.root = Path(root)

    def path(self, kind: str, art_id: str) -> Path:
        return self.root / kind / art_id

    def report_dir(self, name: str) -> Path:
        """``<root>/reports/<name>``, for a name that stays one directory below it."""
        if not is_plain_name(name):
            raise PakeError(f"report directory {name!r}: not a plain name (it would leave {self.root / 'reports'})")
        return self.root / "reports" / name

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
        return self.locate(ref, kind)

    def locate(self, ref: str, kind: str | None = None) -> Path:
        """``kind/id`` or a bare id in this store (never a path elsewhere: what a manifest names)."""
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
        """Load an input artifact (a path, ``kind/id``, a bare id, or the id of a shipped one),
        refusing it (one-line PakeError) if it is missing, incomplete, corrupted or edited, of
        another schema or kind, or built for another robot."""
        try:
            path = self.resolve(ref, kind)
        except PakeError:
            if (shipped := self.shipped(kind, ref)) is None:
                raise
            path = shipped
        return self.check(path, kind, robot_hash, deep)

    def shipped_dirs(self) -> builtins.list[Path]:
        """Where shipped artifacts live: this store's ``pretrained/`` and the repository's."""
        dirs = [self.root / SHIPPED_DIR, REPO_SHIPPED]
        return builtins.list(dict.fromkeys(d.resolve() for d in dirs if d.is_dir()))

    def shipped(self, kind: str, art_id: str) -> Path | None:
        """The shipped artifact of this kind and id (under any directory name, e.g.
        ``pretrained/knf-local``), unchecked; None if there is none."""
        for d in self.shipped_dirs():
            for manifest in sorted(d.glob(f"*/{MANIFEST}")):
                try:
                    head = read_manifest(manifest.parent)
                except PakeError:
                    continue
                if head.get("kind") == kind and head.get("id") == art_id:
                    return manifest.parent
        return None

    def load_input(
        self, dependant: Artifact, name: str, kind: str, robot_hash: str | None = None, deep: bool = True
    ) -> Artifact:
        """The input ``name`` that ``dependant``'s manifest records, by its id in this store (else
        shipped), and only if it is the very content the dependant was built from (its recorded
        content hash)."""
        rec = dependant.manifest["inputs"].get(name)
        if rec is None:
            raise PakeError(f"artifact {dependant.path}: records no {name} input")
        if rec["kind"] != kind:
            raise PakeError(f"artifact {dependant.path}: its {name} input is a {rec['kind']!r}, expected {kind!r}")
        try:
            path = self.locate(rec["id"], kind)
        except PakeError:
            if (shipped := self.shipped(kind, rec["id"])) is None:
                raise
            path = shipped
        art = self.check(path, kind, robot_hash, deep)
        if art.content_hash != rec["content_hash"]:
            raise PakeError(
                f"artifact {art.path}: not the {kind} {dependant.kind} {dependant.id} was built from (content hash "
                f"{art.content_hash}, recorded {rec['content_hash']}): replaced under the same id?"
            )
        return art

    def check(self, path: Path, kind: str, robot_hash: str | None = None, deep: bool = True) -> Artifact:
        """The artifact at ``path``, refused (one line) unless it is a sound ``kind`` for the robot."""
        manifest = read_manifest(path)
        art = Artifact(path, manifest)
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

    def file_artifact(self, file: Path, kind: str, robot_hash: str | None = None) -> Artifact | None:
        """The artifact a file given on its own (a bare ``--knf`` model file) belongs to, checked as an
        input is (shallow) and that file by its hash, since the caller reads it anyway; None for
        a file outside any artifact (a user's own checkpoint)."""
        directory = Path(os.path.abspath(file)).parent
        if not (directory / MANIFEST).is_file():
            return None
        art = self.check(directory, kind, robot_hash, deep=False)
        art.check_file(file.name)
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

    def unreadable(self) -> builtins.list[str]:  # ``list`` here is the method above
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
        if not is_plain_name(kind):
            raise PakeError(f"artifact kind {kind!r}: not a plain name")
        check_id(art_id, f"{kind} artifact")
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


@dataclass(frozen=True)
class PartialRun:
    """A build in progress (its partial directory and :data:`PARTIAL_RUN`): what it builds."""

    path: Path
    kind: str
    id: str
    config: dict
    robot: dict | None = None  # the robot it trains on (robot_record); None: a run described before it was recorded


def read_partial_run(path: Path, kind: str | None, flag: str) -> PartialRun:
    """The partial directory ``path``'s description (JSON only: reading it runs nothing), refused
    in one line naming ``flag`` unless it describes a build of ``kind`` (None: of any kind)."""
    try:
        run = json.loads((Path(path) / PARTIAL_RUN).read_text())
        found, art_id, config, robot = run["kind"], run["id"], run["config"], run.get("robot")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise PakeError(f"{flag} {path}: not a readable partial run ({PARTIAL_RUN}: {exc})") from None
    if (kind is not None and found != kind) or not isinstance(config, dict):
        raise PakeError(f"{flag} {path}: a partial {found} run, expected {kind}")
    return PartialRun(Path(path), str(found), str(art_id), config, robot if isinstance(robot, dict) else None)


class ArtifactBuilder:
    """Files of an artifact under construction; :meth:`commit` makes it a complete artifact."""

    def __init__(self, store: ArtifactStore, kind: str, art_id: str, tmp: Path):
        self.store, self.kind, self.id, self.dir = store, kind, art_id, tmp

    def describe(self, config: dict, input_ids: dict[str, str], robot: dict) -> None:
        """Write :data:`PARTIAL_RUN`: what this partial directory builds (and on which robot, as
        its manifest will record it), before any of it is built."""
        run = {"kind": self.kind, "id": self.id, "config": config, "inputs": input_ids, "robot": robot}
        write_atomic(self.dir / PARTIAL_RUN, json.dumps(run, indent=2, default=str) + "\n")

    def commit(
        self,
        *,
        config: dict,
        inputs: dict[str, Artifact],
        robot: dict,
        metrics: dict | None = None,
        known_hashes: dict[str, str] | None = None,
    ) -> Artifact:
        """Hash every file (reusing ``known_hashes``), write the manifest with its own hash, swap
        into place (:func:`~pake.artifacts.atomic.swap_dir`). Refused if the manifest would not
        reproduce the id (a stage bug)."""
        (self.dir / PARTIAL_RUN).unlink(missing_ok=True)  # the manifest says it all now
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
        manifest = json.loads(json.dumps(manifest, default=str))  # as a consumer will read it back
        manifest[MANIFEST_HASH] = manifest_hash(manifest)
        check_structure(manifest, f"{self.kind} {self.id}")
        if (problem := id_problem(manifest)) is not None:
            raise PakeError(f"{self.kind} {self.id}: not committed, {problem}")
        write_atomic(self.dir / MANIFEST, json.dumps(manifest, indent=2) + "\n")
        final = self.store.path(self.kind, self.id)
        swap_dir(self.dir, final)  # a --force rebuild replaces the old one only once this is whole
        return Artifact(final, manifest)

    def abort(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)
