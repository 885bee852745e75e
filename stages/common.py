"""What every stage shares: resolving its config and id, the up-to-date check, a log file in
the artifact, rich progress and the closing summary table."""

from __future__ import annotations

import datetime as _dt
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table

from pake.artifacts import Artifact, ArtifactBuilder, ArtifactStore, artifact_id
from pake.artifacts.atomic import swap_dir
from pake.artifacts.store import MANIFEST, partial_ship_name
from pake.config import check_seed, id_dict, resolve, to_dict
from pake.errors import PakeError
from pake.robot import RobotSpec, load_spec
from pake.robot.spec import REPO_ROOT

LOG_FILE = "log.txt"


@dataclass
class StageOptions:
    """The options every stage command takes (see ``pake <stage> --help``)."""

    profile: str = "local"
    artifacts_dir: Path = Path("artifacts")
    seed: int | None = None
    overrides: list[str] = field(default_factory=list)
    force: bool = False
    shipped: bool = True  # use artifacts shipped in pretrained/ (False: --no-shipped, make reproduce)
    console: Console = field(default_factory=lambda: Console(stderr=True))


def resolve_config(cls: type, profiles: dict, opts: StageOptions) -> Any:
    """The stage's config: profile, ``--seed`` and ``--set``, range-checked before any work."""
    overrides = list(opts.overrides)
    if opts.seed is not None:
        check_seed(opts.seed, f"--seed {opts.seed}")
        overrides.insert(0, f"seed={opts.seed}")
    return resolve(cls, profiles, opts.profile, overrides)


# What depends on the robot's kinematics alone (chain, EE, partial reference, arm–body geometry):
# these kinds are identified by the spec's kinematic hash, so a mass or rating change keeps them.
# Everything that simulates the robot is identified by the full hash.
KINEMATIC_KINDS = frozenset({"dataset", "knf"})


def robot_hash(spec: RobotSpec, kind: str) -> str:
    """The robot hash that identifies an artifact of ``kind`` (and that its loaders check)."""
    return spec.kinematic_hash if kind in KINEMATIC_KINDS else spec.hash


def note_other_robot(console: Console, art: Artifact, spec: RobotSpec, what: str) -> None:
    """One line when ``art`` was trained on another version of the robot than ``spec`` (an LLC
    carried over to a corrected robot: its observation and action layouts must still match)."""
    note_robot_version(console, f"{what} {art.id}", art.manifest["robot"].get("hash"), spec, art.kind)


def note_robot_version(console: Console, what: str, theirs: object, spec: RobotSpec, kind: str) -> None:
    """:func:`note_other_robot` for a spec hash ``theirs`` (a manifest's or a partial run's)."""
    ours = robot_hash(spec, kind)
    if str(theirs) != ours:
        console.print(
            f"{what}: trained on another version of the robot (spec hash {str(theirs)[:12]}, now "
            f"{ours[:12]}); used on this one, whose observation and action layouts it must share"
        )


def robot_record(spec: RobotSpec, kind: str) -> dict:
    return {
        "name": spec.name,
        "hash": robot_hash(spec, kind),
        "identity": "kinematic" if kind in KINEMATIC_KINDS else "full",
        "full_hash": spec.hash,
        "spec": str(spec.path.name),
        "urdf": spec.urdf_path.name,
    }


class StageRun:
    """One run of a stage producing ``kind/<id>``: up-to-date check, building, logging."""

    def __init__(
        self,
        kind: str,
        config: Any,
        opts: StageOptions,
        inputs: dict[str, Artifact] | None = None,
        input_ids: dict[str, str] | None = None,
    ):
        """``input_ids`` instead of ``inputs``: the id (and up-to-date check) of a run whose
        inputs are known by id only; such a run cannot be committed."""
        self.kind, self.config, self.opts = kind, config, opts
        self.console = opts.console
        self.inputs = inputs or {}
        self.config_dict = to_dict(config)
        self.spec = load_spec(self.config_dict["robot"])
        self.store = ArtifactStore(opts.artifacts_dir)
        ids = {k: a.id for k, a in self.inputs.items()} if inputs else dict(input_ids or {})
        self.by_id_only = not inputs and bool(input_ids)
        self.robot_hash = robot_hash(self.spec, kind)
        self.id = artifact_id(opts.profile, id_dict(config), ids, self.robot_hash)
        self.builder: ArtifactBuilder | None = None
        self.t0 = time.perf_counter()

    def existing(self) -> Artifact | None:
        """The finished artifact if it is already built and ``--force`` was not given. Checked
        cheaply (its manifest, file list and sizes; pake/artifacts/store.py): one found damaged
        is refused with one line rather than taken as up to date."""
        path = self.store.path(self.kind, self.id)
        if self.opts.force or not (path / MANIFEST).is_file():
            return None
        try:
            return self.store.check(path, self.kind, self.robot_hash, deep=False)
        except PakeError as exc:
            raise PakeError(f"{exc}; --force rebuilds it") from None

    def begin(self, fresh: bool | None = None) -> ArtifactBuilder:
        """Open the partial directory; ``fresh`` (default: ``--force``) discards earlier work."""
        if self.by_id_only:
            raise PakeError(f"{self.kind} {self.id}: its inputs are known by id only; it cannot be built")
        fresh = self.opts.force if fresh is None else fresh
        self.builder = self.store.begin(self.kind, self.id, fresh=fresh)
        self.builder.describe(
            self.config_dict, {k: a.id for k, a in self.inputs.items()}, robot_record(self.spec, self.kind)
        )
        # The log ships with the artifact: the partial directory relative to the artifact root.
        self.log(f"{self.kind} {self.id}: building in {self.builder.dir.relative_to(self.store.root)}")
        return self.builder

    def log(self, message: str, echo: bool = True) -> None:
        if echo:
            self.console.print(message)
        if self.builder is not None:
            stamp = _dt.datetime.now().isoformat(timespec="seconds")
            with open(self.builder.dir / LOG_FILE, "a") as f:
                f.write(f"{stamp} {message}\n")

    def progress(self) -> Progress:
        return Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[rate]}"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=self.console,
            transient=False,
        )

    def commit(self, metrics: dict, known_hashes: dict[str, str] | None = None) -> Artifact:
        assert self.builder is not None
        self.log(f"committing {self.kind} {self.id}")
        art = self.builder.commit(
            config=self.config_dict,
            inputs=self.inputs,
            robot=robot_record(self.spec, self.kind),
            metrics=metrics,
            known_hashes=known_hashes,
        )
        return art

    def shipped(self) -> Artifact | None:
        """A finished artifact of this very id shipped in ``pretrained/`` (any directory name,
        e.g. ``pretrained/llc-local``), installed into the store so that later stages find it by
        id; ``--force`` and ``--no-shipped`` ignore it. Checked in full (hashes) before it is installed."""
        if self.opts.force or not self.opts.shipped:
            return None
        if (found := self.store.shipped(self.kind, self.id)) is None:
            return None
        # Checked where it is (a damaged one names its shipped path), then the copy in full:
        # what is installed is what was verified.
        self.store.check(found, self.kind, self.robot_hash, deep=False)
        dest = self.store.path(self.kind, self.id)
        tmp = dest.parent / f".install-{self.id}"
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.copytree(found, tmp, symlinks=True)
        try:
            self.store.check(tmp, self.kind, self.robot_hash, deep=True)
        except PakeError as exc:
            shutil.rmtree(tmp, ignore_errors=True)
            raise PakeError(f"shipped {self.kind} {found}: {exc}") from None
        swap_dir(tmp, dest)
        self.console.print(f"installed the shipped {self.kind} {self.id} from {found}")
        return self.store.check(dest, self.kind, self.robot_hash, deep=False)

    def shipped_partial(self) -> Path | None:
        """A partial run of this very id shipped with the repository (``pretrained/<kind>-partial-<id>``),
        so a long training continues across machines and interruptions; ``--no-shipped`` ignores it."""
        if not self.opts.shipped:
            return None
        name = partial_ship_name(self.kind, self.id)
        for root in self.store.shipped_dirs():
            if (root / name).is_dir():
                return root / name
        return None

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self.t0


def shown(path: Path, store: ArtifactStore) -> str:
    """``path`` as a log line shows it: relative to the repository or the artifact root, so that
    a shipped log names no directory of the machine it ran on."""
    for root in (REPO_ROOT, store.root):
        try:
            return str(path.resolve().relative_to(Path(root).resolve()))
        except ValueError:
            continue
    return path.name


def summary_table(title: str, rows: dict[str, Any]) -> Table:
    table = Table(title=title, show_header=True, header_style="bold")
    table.add_column("item")
    table.add_column("value", overflow="fold")
    for key, value in rows.items():
        table.add_row(escape(key), escape(value if isinstance(value, str) else format_value(value)))
    return table


def format_value(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:,.4g}" if abs(v) < 1e4 else f"{v:,.0f}"
    if isinstance(v, int):
        return f"{v:,}"
    return str(v)
