"""``pake evaluate``: the paper's evaluation protocol (Sec. IV-B), one ``report`` artifact.

M episodes, each with a fixed EE target (FK of a uniform random partial reference; or, with
``--set targets=bezier``, a moving target on a random rational Bézier curve as in HLC training)
and a fixed velocity command (uniform over the maximum ranges); the same targets and commands for
every method under one seed (the episodes and their runner: pake/eval/episodes.py). The methods (``--method NAME=ARTIFACT``, registry in pake/eval/methods.py)
are compared on these identical episodes: the first is the reference of the paired differences.
Errors per docs/design.md (episode means after the settling time; every episode counts, see
docs/evaluate.md). The report built from the per-episode records (Table I with fall and success
rates and the paired differences, Table II, Figs. 4 and 5, ``report.md``) is pake/eval/report.py.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

from pake import ranges
from pake.artifacts import Artifact, ArtifactStore
from pake.config import added_field, from_dict, to_dict
from pake.errors import PakeError
from pake.eval.episodes import EPISODE_S, LOCKSTEP, SETTLE_S, TARGETS, episode_specs, run_episodes, with_timing
from pake.eval.methods import METHODS, MethodInputs
from pake.eval.report import build_table, write_outputs
from pake.hlc.env import HLCEnvConfig
from pake.llc.env import LLCEnvConfig
from pake.robot import DEFAULT_SPEC, RobotSpec, load_spec
from stages.common import StageOptions, StageRun, resolve_config, summary_table

KIND = "report"
SHORTHAND = ("PAKE", "(-)HLC on PAKE's LLC")  # what --hlc ID evaluates, both from that artifact
HLC_INPUT = "hlc"  # the report input every method runs under --hlc (config ``artifacts`` empty)
# Env settings that define an episode (physics, what a fall is, randomisation, the velocity
# command ranges): every method must share them with the reference method, or its episodes
# would not be the same ones. The rest (observations, actions, rewards) is each method's own.
EPISODE_SETTINGS = (
    "llc.world",
    "llc.terminations",
    "llc.randomization",
    "llc.init_joint_noise",
    "llc.commands.vx",
    "llc.commands.vy",
    "llc.commands.wz",
    "llc.commands.standing_speed",
)


@dataclass
class EvaluateConfig:
    robot: str = DEFAULT_SPEC
    seed: int = 0
    # 200 keeps make all's report within minutes on 2 cores (docs/benchmarks.md); the intervals of
    # docs/evaluate.md use 500 (--set episodes=500, make all EPISODES=500). Paper: 4000 (Sec. IV-B).
    episodes: int = 200
    episode_s: float = EPISODE_S
    settle_s: float = SETTLE_S
    workers: int = 2
    lockstep: int = LOCKSTEP
    # One of TARGETS; "bezier" has no Table II or Fig. 5 (no one target per episode).
    targets: str = added_field("fixed")
    # Decode-time clearance for every method that decodes the KNF (env.knf_clearance; docs/knf.md).
    knf_clearance: bool = added_field(False)
    methods: tuple[str, ...] = SHORTHAND  # registry names; the first is the paired differences' reference
    # The report input each method runs, by position ("hlc", "hlc2", "llc", ...; set by --method):
    # empty means that every method runs the "hlc" input (--hlc).
    artifacts: tuple[str, ...] = ()

    def validate(self) -> None:
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown:
            raise PakeError(f"methods={list(self.methods)}: unknown {unknown}; known: {list(METHODS)}")
        if not self.methods or len(set(self.methods)) != len(self.methods):
            raise PakeError(f"methods={list(self.methods)}: expected at least one method, each once")
        if self.artifacts and len(self.artifacts) != len(self.methods):
            raise PakeError(f"artifacts={list(self.artifacts)}: expected one per method {list(self.methods)}")
        if self.episodes <= 0:
            raise PakeError(f"episodes={self.episodes}: expected a positive number")
        ranges.positive("episode_s", self.episode_s)
        ranges.between("settle_s", self.settle_s, 0.0, self.episode_s, high_open=True)
        ranges.at_least("workers", self.workers, 1)
        ranges.at_least("lockstep", self.lockstep, 1)
        if self.targets not in TARGETS:
            raise PakeError(f"targets={self.targets!r}: expected one of {list(TARGETS)}")


PROFILES = {"smoke": {"episodes": 4, "episode_s": 1.0, "settle_s": 0.3}, "local": {}, "paper": {"episodes": 4000}}


# ---- the methods and their artifacts --------------------------------------------------------------
@dataclass
class Entry:
    """One evaluated method: its registry name, the flag that named it, its artifacts and env."""

    name: str
    flag: str  # "--method NAME=REF" or "--hlc REF": what error messages name
    art: Artifact
    knf: Artifact | None
    env: HLCEnvConfig


def parse_methods(flags: Sequence[str]) -> list[tuple[str, str]]:
    """``NAME=ARTIFACT`` flags → (name, artifact ref), refused (one line) unless each names a
    registered method once."""
    pairs: list[tuple[str, str]] = []
    for flag in flags:
        name, eq, ref = _split_method(flag)
        if not eq or not name or not ref:
            raise PakeError(f"--method {flag}: expected NAME=ARTIFACT, e.g. --method PAKE=local-0123456789")
        if name not in METHODS:
            raise PakeError(f"--method {flag}: unknown method {name!r}; known: {list(METHODS)}")
        if name in (n for n, _ in pairs):
            raise PakeError(f"--method {flag}: method {name!r} given twice (each method is one row)")
        pairs.append((name, ref))
    return pairs


def _split_method(flag: str) -> tuple[str, str, str]:
    """NAME, "=", ARTIFACT at the first "=" that leaves a registered name on the left (a name may
    hold one itself: ``LLC at z=0``); else at the first "=", for the error message."""
    for i, c in enumerate(flag):
        if c == "=" and flag[:i] in METHODS:
            return flag[:i], "=", flag[i + 1 :]
    return flag.partition("=")


def _prefixed(flag: str, fn, *args):
    """``fn(*args)``, its PakeError prefixed with the flag that named the artifact."""
    try:
        return fn(*args)
    except PakeError as exc:
        raise PakeError(f"{flag}: {exc}") from None


def _method_env(art: Artifact, reference: HLCEnvConfig | None, cfg: EvaluateConfig) -> HLCEnvConfig:
    """The env a method runs in: its own artifact's (the interface its policies were trained
    with), an LLC artifact's inside the reference's system settings; the timing is ours."""
    source = f"{art.kind} {art.path} config:"
    if art.kind == "hlc":
        env = from_dict(HLCEnvConfig, art.config["env"], source=source)
    elif art.kind == "umi":
        from pake.umi.eval import artifact_env, episode_env

        env = episode_env(artifact_env(art.path), reference)
    else:
        llc = from_dict(LLCEnvConfig, art.config["env"], source=source)
        env = dataclasses.replace(reference, llc=llc) if reference is not None else HLCEnvConfig(llc=llc)
    env = with_timing(env, cfg)
    env.knf_clearance = env.knf_clearance or cfg.knf_clearance
    return env


def _setting(env: HLCEnvConfig, key: str):
    value = to_dict(env)
    for part in key.split("."):
        value = value[part]
    return value


def check_same_episodes(entries: list[Entry]) -> None:
    """Refuse a method whose env differs from the reference's in what defines the episodes."""
    first = entries[0]
    for e in entries[1:]:
        bad = [k for k in EPISODE_SETTINGS if _setting(e.env, k) != _setting(first.env, k)]
        if bad:
            raise PakeError(
                f"{e.flag}: trained with env.{bad[0]} = {_setting(e.env, bad[0])!r}, the reference {first.flag} "
                f"with {_setting(first.env, bad[0])!r}: the episodes would not be the same ones"
            )


def _method_knf(store: ArtifactStore, spec: RobotSpec, method, art: Artifact, flag: str, knf_ref: str | None):
    """The KNF a method decodes with: its artifact's own input, the --knf artifact, or none."""
    if method.knf == "input":
        return _prefixed(flag, store.load_input, art, "knf", "knf", spec.kinematic_hash)
    if method.knf == "none":
        return None
    if knf_ref is None:
        raise PakeError(
            f"{flag}: {method.name} runs an {art.kind} artifact, which records no KNF; give one with --knf ID"
        )
    return _prefixed(f"--knf {knf_ref}", store.load, knf_ref, "knf", spec.kinematic_hash)


def load_entries(
    store: ArtifactStore, spec: RobotSpec, cfg: EvaluateConfig, pairs, flags, knf_ref: str | None = None
) -> list[Entry]:
    """Each method's artifact (of the kind it runs, one it accepts), its KNF and its env."""
    if knf_ref is not None and not any(METHODS[name].knf == "flag" for name, _ in pairs):
        uses = [m.name for m in METHODS.values() if m.knf == "flag"]
        raise PakeError(f"--knf {knf_ref}: no evaluated method takes a KNF from --knf (only {uses} do)")
    entries: list[Entry] = []
    for (name, ref), flag in zip(pairs, flags):
        method = METHODS[name]
        if flag.startswith("--hlc") and method.kind != "hlc":
            raise PakeError(f"{flag}: method {name} runs an {method.kind} artifact; give it as --method {name}=ID")
        art = _prefixed(flag, store.load, ref, method.kind, spec.hash)
        if (why := method.check(art.config)) is not None:
            raise PakeError(f"{flag}: artifact {art.path} {why}; {name} cannot run it")
        knf = _method_knf(store, spec, method, art, flag, knf_ref)
        env = _method_env(art, entries[0].env if entries else None, cfg)
        entries.append(Entry(name, flag, art, knf, env))
    check_same_episodes(entries)
    return entries


def input_names(entries: list[Entry]) -> tuple[dict[str, Artifact], tuple[str, ...]]:
    """The report's inputs (each distinct artifact once, named by kind: hlc, hlc2, …, knf, …) and
    the input each method runs; () when all run "hlc", as under --hlc, so that --hlc ID and
    the same methods given by --method have one id."""
    inputs: dict[str, Artifact] = {}

    def name_of(art: Artifact) -> str:
        for key, have in inputs.items():
            if have.path.resolve() == art.path.resolve():
                return key
        n = sum(a.kind == art.kind for a in inputs.values())
        key = art.kind if n == 0 else f"{art.kind}{n + 1}"
        inputs[key] = art
        return key

    used = tuple(name_of(e.art) for e in entries)
    for e in entries:
        if e.knf is not None:
            name_of(e.knf)
    return inputs, (() if set(used) == {HLC_INPUT} else used)


def _resolve_methods(opts: StageOptions, cfg: EvaluateConfig, hlc_ref: str | None, method_flags) -> tuple:
    """(name, ref) pairs and the flag naming each: --hlc REF for the config's methods, or --method."""
    if (hlc_ref is None) == (not method_flags):
        raise PakeError("--hlc / --method: give either --hlc ID or one --method NAME=ARTIFACT per method")
    set_keys = {item.partition("=")[0].strip() for item in opts.overrides}
    if "artifacts" in set_keys:
        raise PakeError("--set artifacts: not a setting (the --method flags name each method's artifact)")
    if hlc_ref is not None:
        return [(m, hlc_ref) for m in cfg.methods], [f"--hlc {hlc_ref}"] * len(cfg.methods)
    if "methods" in set_keys:
        raise PakeError("--set methods: not with --method (the --method flags name the methods)")
    pairs = parse_methods(method_flags)
    cfg.methods = tuple(n for n, _ in pairs)
    return pairs, [f"--method {n}={r}" for n, r in pairs]


# ---- the stage ------------------------------------------------------------------------------------
def run(
    opts: StageOptions,
    hlc_ref: str | None = None,
    method_flags: Sequence[str] | None = None,
    knf_ref: str | None = None,
) -> Artifact:
    """Evaluate the methods of ``--method NAME=ARTIFACT`` flags (``method_flags``), or those of
    the config (default: PAKE and (−)HLC on PAKE's LLC) on the one artifact ``hlc_ref``;
    ``knf_ref`` is the KNF of a method whose artifact records none (LLC at z=0)."""
    cfg: EvaluateConfig = resolve_config(EvaluateConfig, PROFILES, opts)
    pairs, flags = _resolve_methods(opts, cfg, hlc_ref, method_flags)
    spec = load_spec(cfg.robot)
    store = ArtifactStore(opts.artifacts_dir)
    entries = load_entries(store, spec, cfg, pairs, flags, knf_ref)
    inputs, cfg.artifacts = input_names(entries)
    cfg.validate()
    stage = StageRun(KIND, cfg, opts, inputs=inputs)
    if (done := stage.existing()) is not None:
        stage.console.print(f"[green]report {stage.id} is up to date[/] ({done.path})")
        return done
    root = stage.begin(fresh=True).dir
    episodes = episode_specs(cfg, spec, entries[0].env)
    records: list[dict] = []
    for e in entries:
        stage.log(f"{e.name} ({e.art.kind} {e.art.id}): {cfg.episodes} episodes of {cfg.episode_s:g} s")
        inp = MethodInputs(spec, e.env, e.art.path, str(e.knf.path) if e.knf else None, str(store.root))
        records += run_episodes(e.name, inp, episodes, cfg.workers, cfg.lockstep)
    table = build_table(records, cfg.methods, spec, cfg.seed)
    write_outputs(root, records, table, cfg, spec, opts.profile, PROFILES["paper"]["episodes"])
    art = stage.commit({"table": table})
    rows: dict[str, float] = {}
    for m, row in table.items():
        rows.update(
            {f"{m} {k}": v["mean"] if v["mean"] is not None else float("nan") for k, v in row["errors"].items()}
        )
        rows.update({f"{m} fall rate": row["fall_rate"], f"{m} success rate": row["success_rate"]})
    stage.console.print(summary_table(f"evaluate {art.id}", rows))
    return art
