"""``pake evaluate``: the paper's evaluation protocol (Sec. IV-B), one ``report`` artifact.

M episodes, each with a fixed EE target (FK of a uniform random partial reference) and a fixed
velocity command (uniform over the maximum ranges); the same targets and commands for every
method under one seed. Errors per docs/design.md (episode means after the settling time). Outputs
Table I (Markdown, CSV, JSON), per-episode records, the feasible workspace, a violin plot of the
four error distributions per method (Fig. 4) and ``report.md`` embedding them.
"""

from __future__ import annotations

import csv
import json
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from pake import ranges
from pake.artifacts import Artifact, ArtifactStore
from pake.config import from_dict
from pake.errors import PakeError
from pake.eval.methods import METHODS, MethodInputs
from pake.eval.metrics import feasible_workspace, summarize
from pake.hlc.bezier import RationalBezier, uniform_references
from pake.hlc.env import HLCEnvConfig, sample_velocity
from pake.kinematics import PartialChain
from pake.robot import DEFAULT_SPEC, load_spec
from pake.workers import worker_pool
from stages.common import StageOptions, StageRun, resolve_config, summary_table

KIND = "report"
METRICS = {
    "ee_pos": ("position error", "m"),
    "ee_ori": ("orientation error", "rad"),
    "vel_xy": ("planar velocity error", "m/s"),
    "yaw_rate": ("angular velocity error", "rad/s"),
}


@dataclass
class EvaluateConfig:
    robot: str = DEFAULT_SPEC
    seed: int = 0
    episodes: int = 500  # paper: 4000 (Sec. IV-B)
    episode_s: float = 6.0
    settle_s: float = 2.0  # Sec. IV-C
    workers: int = 2
    lockstep: int = 16  # episodes a worker steps together (batched KNF decodes and inference)
    methods: tuple[str, ...] = ("PAKE", "(-)HLC")

    def validate(self) -> None:
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown:
            raise PakeError(f"methods={list(self.methods)}: unknown {unknown}; known: {list(METHODS)}")
        if self.episodes <= 0:
            raise PakeError(f"episodes={self.episodes}: expected a positive number")
        ranges.positive("episode_s", self.episode_s)
        ranges.between("settle_s", self.settle_s, 0.0, self.episode_s, high_open=True)
        ranges.at_least("workers", self.workers, 1)
        ranges.at_least("lockstep", self.lockstep, 1)


PROFILES = {"smoke": {"episodes": 4, "episode_s": 1.0, "settle_s": 0.3}, "local": {}, "paper": {"episodes": 4000}}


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
        out.append(
            {
                "index": i,
                "seed": cfg.seed * 1_000_003 + i,
                "target": poses[i],
                "velocity": sample_velocity(rng, env.llc),
                "trajectory": RationalBezier(np.tile(p, (4, 1)), np.ones(4), q, q, cfg.episode_s),
            }
        )
    return out


def _record(name: str, ep: dict, summary: dict) -> dict:
    return {
        "method": name,
        "episode": ep["index"],
        **{k: summary["errors"][k] for k in METRICS},
        "fell": summary["fell"],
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


def run(opts: StageOptions, hlc_ref: str) -> Artifact:
    cfg: EvaluateConfig = resolve_config(EvaluateConfig, PROFILES, opts)
    spec = load_spec(cfg.robot)
    store = ArtifactStore(opts.artifacts_dir)
    hlc = store.load(hlc_ref, "hlc", robot_hash=spec.hash)
    knf = store.load_input(hlc, "knf", "knf", robot_hash=spec.kinematic_hash)  # the very KNF it was trained on
    # The system is evaluated with the env it was trained in; only the episode timing is ours.
    env = from_dict(HLCEnvConfig, hlc.config["env"], source=f"hlc {hlc.path} config:")
    env.llc.episode_s, env.llc.settle_s = cfg.episode_s, cfg.settle_s
    stage = StageRun(KIND, cfg, opts, inputs={"hlc": hlc, "knf": knf})
    if (done := stage.existing()) is not None:
        stage.console.print(f"[green]report {stage.id} is up to date[/] ({done.path})")
        return done
    root = stage.begin(fresh=True).dir
    inputs = MethodInputs(spec, env, str(knf.path), str(store.root), hlc.path)
    episodes = episode_specs(cfg, spec, env)
    records: list[dict] = []
    for name in cfg.methods:
        stage.log(f"{name}: {cfg.episodes} episodes of {cfg.episode_s:.0f} s on {cfg.workers} worker(s)")
        shares = [episodes[w :: cfg.workers] for w in range(cfg.workers)]
        jobs = [(name, inputs, share, cfg.lockstep) for share in shares if share]
        if len(jobs) == 1:
            done = _run(jobs[0])
        else:
            with worker_pool(len(jobs)) as pool:  # Ctrl-C: one line from the parent, the workers end with it
                done = [r for group in pool.map(_run, jobs) for r in group]
        records += sorted(done, key=lambda r: r["episode"])
    table = build_table(records, cfg.methods, spec)
    write_outputs(root, records, table, cfg)
    art = stage.commit({"table": table})
    stage.console.print(
        summary_table(
            f"evaluate {art.id}",
            {
                f"{m} {k}": (v["mean"] if v["mean"] is not None else float("nan"))
                for m, row in table.items()
                for k, v in row["errors"].items()
            },
        )
    )
    return art


def build_table(records: list[dict], methods, spec) -> dict:
    center = np.array([0.0, 0.0, spec.nominal_base_height])
    size = torso_box(spec)
    table = {}
    for m in methods:
        rows = [r for r in records if r["method"] == m]
        errs = {k: summarize([r[k] for r in rows]) for k in METRICS}
        pts = np.array([[r["x"], r["y"], r["z"]] for r in rows])
        # An episode that fell does not count as feasible, whatever its pre-fall errors.
        fell = np.array([r["fell"] for r in rows], bool)
        pos = np.where(fell, np.inf, np.array([r["ee_pos"] for r in rows], float))
        ori = np.where(fell, np.inf, np.array([r["ee_ori"] for r in rows], float))
        table[m] = {
            "errors": errs,
            "fall_rate": float(np.mean([r["fell"] for r in rows])),
            "arm_contact_rate": float(np.mean([r["arm_contact"] for r in rows])),
            "workspace_m3": feasible_workspace(
                pts, np.nan_to_num(pos, nan=np.inf), np.nan_to_num(ori, nan=np.inf), center, size
            ),
        }
    return table


def markdown_table(table: dict) -> str:
    head = "| method | " + " | ".join(f"{n} [{u}]" for n, u in METRICS.values()) + " | fall rate | arm touches body |"
    lines = [head, "|" + " --- |" * (len(METRICS) + 3)]
    for m, row in table.items():
        cells = []
        for k in METRICS:
            s = row["errors"][k]
            cells.append(
                "n/a"
                if s["mean"] is None
                else f"{s['mean']:.3f} ± {s['std']:.3f} (med {s['median']:.3f}, p90 {s['p90']:.3f})"
            )
        lines.append(f"| {m} | " + " | ".join(cells) + f" | {row['fall_rate']:.1%} | {row['arm_contact_rate']:.1%} |")
    return "\n".join(lines)


def write_outputs(root: Path, records: list[dict], table: dict, cfg: EvaluateConfig) -> None:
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
    ws = "\n".join(
        f"| {m} | " + " | ".join(f"{v:.3f}" for v in row["workspace_m3"].values()) + " |" for m, row in table.items()
    )
    names = list(next(iter(table.values()))["workspace_m3"])
    (root / "report.md").write_text(
        f"# Evaluation report\n\n{cfg.episodes} episodes per method, seed {cfg.seed}, {cfg.episode_s:.0f} s each, errors "
        f"averaged after {cfg.settle_s:.0f} s of settling (heading frame). An episode that falls keeps its "
        f"pre-fall errors in Table I and does not count towards the feasible workspace.\n\n## Table I\n\n{markdown_table(table)}\n\n"
        "## Error distributions\n\n![violin plot](violin.png)\n\n## Feasible workspace [m³]\n\n"
        f"| method | {' | '.join(names)} |\n|{' --- |' * (len(names) + 1)}\n{ws}\n"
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
