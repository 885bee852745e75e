"""Tiny artifacts of every kind, committed through :class:`stages.common.StageRun` with
placeholder files: real manifests (config, ids, inputs, robot, hashes) in milliseconds, for the
tests of what loaders and stages refuse before they read a model."""

from __future__ import annotations

from pathlib import Path

from helpers import stage_opts

from pake.artifacts import Artifact
from stages import case_study, evaluate, gen_dataset, train_hlc, train_knf, train_llc, train_umi
from stages.common import StageRun, resolve_config

STAGES = {
    "dataset": (gen_dataset.DatasetConfig, gen_dataset.PROFILES),
    "knf": (train_knf.KnfConfig, train_knf.PROFILES),
    "llc": (train_llc.LLCTrainConfig, train_llc.PROFILES),
    "hlc": (train_hlc.HLCTrainConfig, train_hlc.PROFILES),
    "report": (evaluate.EvaluateConfig, evaluate.PROFILES),
    "umi": (train_umi.UmiTrainConfig, train_umi.PROFILES),
    "case-study": (case_study.CaseStudyConfig, case_study.PROFILES),
}


def fake(
    root: Path,
    kind: str,
    *sets: str,
    inputs: dict[str, Artifact] | None = None,
    files: dict[str, bytes] | None = None,
    metrics: dict | None = None,
    profile: str = "smoke",
) -> Artifact:
    """A committed ``kind`` artifact of the ``profile``'s config (+ ``sets``) holding ``files``."""
    cls, profiles = STAGES[kind]
    opts = stage_opts(root, *sets, profile=profile, force=True)
    stage = StageRun(kind, resolve_config(cls, profiles, opts), opts, inputs=inputs)
    builder = stage.begin()
    for rel, data in (files or {"placeholder.bin": kind.encode()}).items():
        (builder.dir / rel).parent.mkdir(parents=True, exist_ok=True)
        (builder.dir / rel).write_bytes(data)
    return stage.commit(metrics or {})


def fake_pipeline(root: Path, knf_files: dict[str, bytes] | None = None) -> dict[str, Artifact]:
    """dataset → knf, llc → hlc → report, as the smoke profile's stages would name them; the
    report's ``table_i.md`` and metric are what ``pake evaluate`` prints of an up-to-date one."""
    arts = {"dataset": fake(root, "dataset")}
    arts["knf"] = fake(root, "knf", inputs={"dataset": arts["dataset"]}, files=knf_files)
    arts["llc"] = fake(root, "llc")
    arts["hlc"] = fake(root, "hlc", inputs={"knf": arts["knf"], "llc": arts["llc"]})
    table = {"PAKE": {"errors": {"ee_pos": {"mean": 0.436}}}}
    arts["report"] = fake(
        root,
        "report",
        inputs={"hlc": arts["hlc"], "knf": arts["knf"]},
        files={"table_i.md": b"| method | position error [m] |\n| PAKE | 0.436 |\n"},
        metrics={"table": table},
    )
    return arts
