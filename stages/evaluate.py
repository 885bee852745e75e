"""``pake evaluate``: the paper's evaluation protocol (Sec. IV-B), one ``report`` artifact.

M episodes, each with a fixed EE target (FK of a uniform random partial reference; or, with
``--set targets=bezier``, a moving target on a random rational Bézier curve as in HLC training)
and a fixed velocity command (uniform over the maximum ranges); the same targets and commands for
every method under one seed. The methods (``--method NAME=ARTIFACT``, registry in pake/eval/methods.py)
are compared on these identical episodes: the first is the reference of the paired differences.
Errors per docs/design.md (episode means after the settling time; every episode counts, see
docs/evaluate.md). Outputs Table I (Markdown, CSV, JSON) with fall and success rates and the
paired differences, per-episode records, Table II (the feasible workspace), a violin plot of the
four error distributions per method (Fig. 4), the errors over the workspace (Fig. 5) and
``report.md`` embedding them.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from pake import ranges
from pake.artifacts import Artifact, ArtifactStore
from pake.config import added_field, from_dict, to_dict
from pake.errors import PakeError
from pake.eval.methods import METHODS, MethodInputs
from pake.eval.metrics import (
    BOOTSTRAP_RESAMPLES,
    CI_LEVEL,
    SUCCESS_THRESHOLD,
    WORKSPACE_THRESHOLDS,
    feasible_workspace,
    hull_volume_outside_box,
    paired_bootstrap,
    succeeded,
    summarize,
)
from pake.hlc.bezier import RationalBezier, sample_trajectory, uniform_references
from pake.hlc.env import HLCEnvConfig, sample_velocity
from pake.kinematics import PartialChain
from pake.kinematics.link_frames import link_pose
from pake.llc.env import LLCEnvConfig
from pake.robot import DEFAULT_SPEC, RobotSpec, load_spec
from pake.workers import worker_pool
from stages.common import StageOptions, StageRun, resolve_config, summary_table

KIND = "report"
METRICS = {
    "ee_pos": ("position error", "m"),
    "ee_ori": ("orientation error", "rad"),
    "vel_xy": ("planar velocity error", "m/s"),
    "yaw_rate": ("angular velocity error", "rad/s"),
}
PAIRED = (*METRICS, "success")  # the per-episode values compared between methods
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
TARGETS = ("fixed", "bezier")  # Table I's fixed EE targets (Sec. IV-B), or training's moving ones (Sec. III-D)
TARGET_WORDS = {"fixed": "fixed EE targets", "bezier": "moving EE targets (random rational Bézier curves)"}
MOVING_NOTE = (
    "\nTable II and Fig. 5 place each episode's error at its one target: with moving targets there is none, "
    "so they are left out (evaluate with the default targets=fixed for them).\n"
)
COLOUR_PERCENTILE = 95  # Fig. 5's colour scale ends here (of all methods' errors), larger ones saturate


@dataclass
class EvaluateConfig:
    robot: str = DEFAULT_SPEC
    seed: int = 0
    episodes: int = 500  # paper: 4000 (Sec. IV-B)
    episode_s: float = 6.0
    settle_s: float = 2.0  # Sec. IV-C
    workers: int = 2
    lockstep: int = 16  # episodes a worker steps together (batched KNF decodes and inference)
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
    env.llc.episode_s, env.llc.settle_s = cfg.episode_s, cfg.settle_s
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


# ---- episodes -------------------------------------------------------------------------------------
def episode_specs(cfg: EvaluateConfig, spec, env: HLCEnvConfig) -> list[dict]:
    """The targets and commands of every episode: a pure function of the seed (shared by methods)."""
    rng = np.random.default_rng(cfg.seed)
    chain = PartialChain.from_spec(spec)
    refs = uniform_references(spec, rng, cfg.episodes)
    with torch.no_grad():
        poses = chain.pose(torch.as_tensor(refs)).numpy()
    out = []
    for i in range(cfg.episodes):
        p, q = poses[i, :3], poses[i, 3:]
        traj, target = RationalBezier(np.tile(p, (4, 1)), np.ones(4), q, q, cfg.episode_s), poses[i]
        if cfg.targets == "bezier":  # its own stream: the velocity commands stay those of fixed targets
            curve_rng = np.random.default_rng((cfg.seed, i))
            traj = sample_trajectory(chain, spec, curve_rng, cfg.episode_s, env.bezier_weights)
            target = traj.pose(cfg.settle_s)  # where the moving target is when scoring starts
        out.append(
            {
                "index": i,
                "seed": cfg.seed * 1_000_003 + i,
                "target": target,
                "velocity": sample_velocity(rng, env.llc),
                "trajectory": traj,
            }
        )
    return out


def _record(name: str, ep: dict, summary: dict) -> dict:
    """One episode of one method. Its errors are those after settling; an episode that ended
    (fell) before the settling time did is scored by its errors over all its steps instead."""
    settled_errs, whole = summary["errors"], summary.get("errors_all", {})
    # Settled: the EE errors after settling exist (a method without a velocity command, Umi-on-Legs,
    # has NaN velocity errors throughout).
    settled = all(np.isfinite(settled_errs[k]) for k in ("ee_pos", "ee_ori"))
    errs = {k: float(settled_errs[k] if settled else whole.get(k, np.nan)) for k in METRICS}
    return {
        "method": name,
        "episode": ep["index"],
        **errs,
        "fell": summary["fell"],
        "settled": settled,
        "success": bool(succeeded(np.array([summary["fell"]]), errs["ee_pos"], errs["ee_ori"])[0]),
        "arm_contact": summary["arm_contact"],
        "x": ep["target"][0],
        "y": ep["target"][1],
        "z": ep["target"][2],
    }


def _run(job) -> list[dict]:
    """One worker's episodes of one method, ``lockstep`` at a time in one batched system env (its
    KNF decodes, policy inference and LLC terms run once per step for all of them). Each episode
    is seeded on its own, so the grouping changes no targets or commands; once the queue is
    empty, slots without an episode step on idle (their results unused)."""
    name, inputs, items, lockstep = job
    torch.set_num_threads(1)
    env = METHODS[name].build(inputs, num_envs=max(1, min(lockstep, len(items))))
    queue, active, records = list(items), {}, []

    def start(j: int) -> None:
        ep = queue.pop(0)
        env.reset_env(j, seed=ep["seed"], options={"trajectory": ep["trajectory"], "velocity": ep["velocity"]})
        active[j] = ep

    for j in range(env.num_envs):
        start(j)
    while active:
        _, _, terminated, truncated, infos = env.step_batch(None)
        for j in np.flatnonzero(terminated | truncated):
            if j in active:
                records.append(_record(name, active.pop(j), infos[j]["hlc_episode"]))
                if queue:
                    start(j)
    env.close()
    return records


def torso_box(spec) -> np.ndarray:
    """Size of the base link's collision box (the torso), from the URDF."""
    root = ET.parse(spec.urdf_path).getroot()
    for link in root.findall("link"):
        if link.get("name") == spec.base_link:
            box = link.find("collision/geometry/box")
            if box is not None:
                return np.array([float(v) for v in box.get("size").split()])
    raise PakeError(f"{spec.urdf_path}: base link {spec.base_link!r} has no collision box (needed for the workspace)")


def torso_center(spec) -> np.ndarray:
    """The torso box's centre in H at the nominal stance: above the origin at the nominal height."""
    return np.array([0.0, 0.0, spec.nominal_base_height])


def nominal_feet(spec) -> np.ndarray:
    """(feet, 2): the feet's x, y in H at the nominal leg angles (the robot's footprint)."""
    angles = dict(zip(spec.legs, map(float, spec.nominal_legs)))
    return np.array(
        [link_pose(spec.urdf, spec.base_link, f, angles, "the spec's leg joints")[:2, 3] for f in spec.feet]
    )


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
        shares = [episodes[w :: cfg.workers] for w in range(cfg.workers)]
        jobs = [(e.name, inp, share, cfg.lockstep) for share in shares if share]
        if len(jobs) == 1:
            done_records = _run(jobs[0])
        else:
            with worker_pool(len(jobs)) as pool:  # Ctrl-C: one line from the parent, the workers end with it
                done_records = [r for group in pool.map(_run, jobs) for r in group]
        records += sorted(done_records, key=lambda r: r["episode"])
    table = build_table(records, cfg.methods, spec, cfg.seed)
    write_outputs(root, records, table, cfg, spec, opts.profile)
    art = stage.commit({"table": table})
    rows: dict[str, float] = {}
    for m, row in table.items():
        rows.update(
            {f"{m} {k}": v["mean"] if v["mean"] is not None else float("nan") for k, v in row["errors"].items()}
        )
        rows.update({f"{m} fall rate": row["fall_rate"], f"{m} success rate": row["success_rate"]})
    stage.console.print(summary_table(f"evaluate {art.id}", rows))
    return art


# ---- tables ---------------------------------------------------------------------------------------
def _rows(records: list[dict], method: str) -> list[dict]:
    return sorted((r for r in records if r["method"] == method), key=lambda r: r["episode"])


def _column(rows: list[dict], key: str) -> np.ndarray:
    return np.array([r[key] for r in rows], dtype=float)


def _method_row(rows: list[dict], spec, all_m3: float) -> dict:
    fell = np.array([r["fell"] for r in rows], bool)
    # A fall meets no threshold, whatever its errors before it.
    pos = np.where(fell, np.inf, _column(rows, "ee_pos"))
    ori = np.where(fell, np.inf, _column(rows, "ee_ori"))
    ws = feasible_workspace(_targets(rows), pos, ori, torso_center(spec), torso_box(spec))
    return {
        "errors": {k: summarize(_column(rows, k)) for k in METRICS},
        "episodes": len(rows),
        "fall_rate": float(fell.mean()),
        "success_rate": float(_column(rows, "success").mean()),
        "fell_before_settling": int(sum(not r["settled"] for r in rows)),
        "arm_contact_rate": float(np.mean([r["arm_contact"] for r in rows])),
        "workspace_m3": ws,
        "workspace_share": {k: (v / all_m3 if all_m3 > 0 else None) for k, v in ws.items()},
        "workspace_all_targets_m3": all_m3,
    }


def _targets(rows: list[dict]) -> np.ndarray:
    return np.array([[r["x"], r["y"], r["z"]] for r in rows], dtype=float).reshape(-1, 3)


def build_table(records: list[dict], methods, spec, seed: int = 0) -> dict:
    """Per method: Table I's error statistics, fall and success rates, Table II's workspace and,
    for every method but the first, its paired differences from the first on the same episodes
    (``paired``: other − reference, mean and bootstrap interval, resamples seeded by ``seed``)."""
    methods = list(methods)
    by = {m: _rows(records, m) for m in methods}
    ref = methods[0]
    for m in methods[1:]:
        if [r["episode"] for r in by[m]] != [r["episode"] for r in by[ref]]:
            raise ValueError(f"build_table: {m} and {ref} did not run the same episodes")
    all_m3 = hull_volume_outside_box(_targets(by[ref]), torso_center(spec), torso_box(spec))
    table = {m: _method_row(by[m], spec, all_m3) for m in methods}
    others = methods[1:]
    if others:
        diffs = np.column_stack([_column(by[m], k) - _column(by[ref], k) for m in others for k in PAIRED])
        stats = iter(paired_bootstrap(diffs, seed))
        for m in others:
            table[m]["paired"] = {"reference": ref, **{k: next(stats) for k in PAIRED}}
    return table


def _stat_cell(s: dict) -> str:
    if s["mean"] is None:
        return "n/a"
    return f"{s['mean']:.3f} ± {s['std']:.3f} (med {s['median']:.3f}, p90 {s['p90']:.3f})"


def markdown_table(table: dict) -> str:
    """Table I: the four error columns, fall and success rates."""
    head = "| method | " + " | ".join(f"{n} [{u}]" for n, u in METRICS.values())
    lines = [head + " | fall rate | success rate | arm touches body |", "|" + " --- |" * (len(METRICS) + 4)]
    for m, row in table.items():
        cells = [_stat_cell(row["errors"][k]) for k in METRICS]
        rates = f"{row['fall_rate']:.1%} | {row['success_rate']:.1%} | {row['arm_contact_rate']:.1%}"
        lines.append(f"| {m} | " + " | ".join(cells) + f" | {rates} |")
    return "\n".join(lines)


def _diff_cell(s: dict, percent: bool) -> str:
    if s["mean"] is None:
        return "n/a"
    scale, unit = (100.0, " pp") if percent else (1.0, "")
    mean, lo, hi = (scale * s[k] for k in ("mean", "lo", "hi"))
    digits = 1 if percent else 3
    mark = " ≠ 0" if s["excludes_zero"] else ""
    return f"{mean:+.{digits}f}{unit} [{lo:+.{digits}f}, {hi:+.{digits}f}]{mark}"


def paired_table(table: dict) -> str:
    """Each other method minus the reference on the same episodes: mean [95 % CI]."""
    others = [(m, row["paired"]) for m, row in table.items() if "paired" in row]
    if not others:
        return "(one method: nothing to compare)"
    head = "| difference | " + " | ".join(f"{n} [{u}]" for n, u in METRICS.values()) + " | success rate |"
    lines = [head, "|" + " --- |" * (len(PAIRED) + 1)]
    for m, p in others:
        cells = [_diff_cell(p[k], percent=k == "success") for k in PAIRED]
        lines.append(f"| {m} − {p['reference']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def workspace_table(table: dict) -> str:
    """Table II: each threshold's volume and its share of the hull of all targets."""
    names = list(WORKSPACE_THRESHOLDS)
    lines = [f"| method | {' | '.join(names)} |", "|" + " --- |" * (len(names) + 1)]
    for m, row in table.items():
        cells = []
        for k in names:
            share = row["workspace_share"][k]
            cells.append(f"{row['workspace_m3'][k]:.3f} ({share:.0%})" if share is not None else "0.000")
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


# ---- outputs --------------------------------------------------------------------------------------
def write_outputs(
    root: Path, records: list[dict], table: dict, cfg: EvaluateConfig, spec, profile: str = "local"
) -> None:
    (root / "table_i.json").write_text(json.dumps(table, indent=2) + "\n")
    (root / "table_i.md").write_text(markdown_table(table) + "\n")
    with open(root / "table_i.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["method", "metric", "mean", "std", "median", "p90", "n"])
        for m, row in table.items():
            for k, s in row["errors"].items():
                w.writerow([m, k, s["mean"], s["std"], s["median"], s["p90"], s["n"]])
    with open(root / "episodes.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(records[0]))
        w.writeheader()
        w.writerows(records)
    violin(records, list(table), root / "violin.png")
    if cfg.targets == "fixed":
        errors_3d(records, list(table), spec, root / "errors_3d.png")
    (root / "report.md").write_text(report_text(table, cfg, profile))


def report_text(table: dict, cfg: EvaluateConfig, profile: str) -> str:
    early = ", ".join(f"{m} {row['fell_before_settling']}" for m, row in table.items())
    pmax, omax = WORKSPACE_THRESHOLDS[SUCCESS_THRESHOLD]
    paper_n = PROFILES["paper"].get("episodes", cfg.episodes)
    return (
        f"# Evaluation report\n\n{cfg.episodes} episodes per method (profile {profile}; the paper profile evaluates "
        f"{paper_n}), seed {cfg.seed}, {cfg.episode_s:g} s each, the same {TARGET_WORDS[cfg.targets]} and velocity "
        f"commands for every method. Errors are averaged after {cfg.settle_s:g} s of settling (heading frame).\n\n"
        "Every episode enters every number. An episode that falls keeps its errors up to the fall; one that "
        f"falls before the settling time ends ({early}) is scored by its errors averaged over all its steps from "
        f"the start. A fall counts as a failure in the success rate (no fall, position < {pmax:g} m and "
        f"orientation < {omax:g} rad) and meets no workspace threshold.\n\n"
        f"## Table I\n\n{markdown_table(table)}\n\n"
        f"## Paired differences\n\nOn the same episodes, each method's per-episode value minus the reference's "
        f"({next(iter(table))}): mean [{CI_LEVEL:.0%} percentile-bootstrap interval over episodes, "
        f"{BOOTSTRAP_RESAMPLES:,} resamples, seed {cfg.seed}]; ≠ 0 marks an interval that excludes 0. "
        "Errors in their units, the success rate in percentage points (pp).\n\n"
        f"{paired_table(table)}\n\n"
        "## Error distributions\n\n![violin plot](violin.png)\n"
        + (_workspace_text(table) if cfg.targets == "fixed" else MOVING_NOTE)
    )


def _workspace_text(table: dict) -> str:
    first = next(iter(table.values()))
    return (
        "\n## Table II: feasible workspace [m³]\n\n"
        "The volume of the convex hull of the targets whose episodes meet each threshold, less the part of that "
        "hull inside the torso box (at the nominal stance), and in parentheses its share of the hull of all "
        f"{first['episodes']} targets, {first['workspace_all_targets_m3']:.3f} m³ (torso subtracted alike). A hull's "
        "volume grows with the number of targets, so only the shares compare across profiles.\n\n"
        f"{workspace_table(table)}\n\n"
        "## Errors over the workspace (Fig. 5)\n\n![errors over the workspace](errors_3d.png)\n"
    )


def violin(records: list[dict], methods: list[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(METRICS), figsize=(4 * len(METRICS), 4))
    for ax, (k, (name, unit)) in zip(axes, METRICS.items()):
        data = [[r[k] for r in records if r["method"] == m and not np.isnan(r[k])] or [np.nan] for m in methods]
        ax.violinplot(data, showmedians=True)
        ax.set_xticks(range(1, len(methods) + 1), methods)
        ax.set_title(f"{name} [{unit}]")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def _extent(spec) -> np.ndarray:
    """Corners of what :func:`_footprint` draws: the torso box and the feet on the ground."""
    half = torso_box(spec) / 2.0
    feet = np.column_stack([nominal_feet(spec), np.zeros(len(spec.feet))])
    return np.vstack([torso_center(spec) - half, torso_center(spec) + half, feet])


def _footprint(ax, spec) -> None:
    """The torso box outline and the nominal feet rectangle (on the ground), for scale."""
    lo, hi = torso_center(spec) - torso_box(spec) / 2.0, torso_center(spec) + torso_box(spec) / 2.0
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    for a in range(8):
        for b in range(a + 1, 8):
            if np.sum(corners[a] != corners[b]) == 1:  # the 12 edges
                ax.plot(*corners[[a, b]].T, color="0.3", lw=1.0)
    feet = nominal_feet(spec)
    order = np.argsort(np.arctan2(*(feet - feet.mean(axis=0)).T[::-1]))
    ring = feet[np.r_[order, order[:1]]]
    ax.plot(ring[:, 0], ring[:, 1], np.zeros(len(ring)), color="0.3", lw=1.0, ls="--")


def errors_3d(records: list[dict], methods: list[str], spec, path: Path) -> None:
    """Fig. 5: per method (columns), the targets in H coloured by position error (top row) and by
    orientation error (bottom row), one colour scale per row; falls drawn as crosses."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import Normalize

    n = len(methods)
    fig = plt.figure(figsize=(4.2 * n + 1.0, 8.0))
    for i, (key, (name, unit)) in enumerate(list(METRICS.items())[:2]):
        values = np.array([r[key] for r in records if r["method"] in methods], float)
        finite = values[np.isfinite(values)]
        norm = Normalize(0.0, float(np.percentile(finite, COLOUR_PERCENTILE)) if len(finite) else 1.0)
        axes = []
        for j, m in enumerate(methods):
            rows = _rows(records, m)
            ax = fig.add_subplot(2, n, i * n + j + 1, projection="3d")
            pts, fell = _targets(rows), np.array([r["fell"] for r in rows], bool)
            sc = ax.scatter(*pts[~fell].T, c=_column(rows, key)[~fell], cmap="viridis", norm=norm, s=6)
            ax.scatter(*pts[fell].T, c=_column(rows, key)[fell], cmap="viridis", norm=norm, s=18, marker="x")
            _footprint(ax, spec)
            ax.set_box_aspect(np.ptp(np.vstack([pts, _extent(spec)]), axis=0))  # true scale: metres alike
            ax.set_title(f"{m}: {name}", fontsize=9)
            ax.set_xlabel("x [m]")
            ax.set_ylabel("y [m]")
            ax.set_zlabel("z [m]")
            axes.append(ax)
        fig.colorbar(sc, ax=axes, shrink=0.7, label=f"{name} [{unit}]", extend="max")
    fig.savefig(path, dpi=90)
    plt.close(fig)
