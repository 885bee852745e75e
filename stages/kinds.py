"""Which config class each artifact kind records, so that a loader can recompute an artifact's id
from its manifest (pake/artifacts/identity.py) without running the stage.

Named as ``module:class`` and imported on first use: the stage modules import torch, and most
manifests reproduce their id without their class (those with no added field at its default)."""

from __future__ import annotations

import importlib

CONFIG_CLASSES = {
    "dataset": "stages.gen_dataset:DatasetConfig",
    "knf": "stages.train_knf:KnfConfig",
    "llc": "stages.train_llc:LLCTrainConfig",
    "hlc": "stages.train_hlc:HLCTrainConfig",
    "report": "stages.evaluate:EvaluateConfig",
    "umi": "stages.train_umi:UmiTrainConfig",
    "case-study": "stages.case_study:CaseStudyConfig",
}


def config_class(kind: str) -> type | None:
    """The config dataclass of ``kind``'s stage, or None for a kind no stage makes."""
    name = CONFIG_CLASSES.get(kind)
    if name is None:
        return None
    module, cls = name.split(":")
    return getattr(importlib.import_module(module), cls)
