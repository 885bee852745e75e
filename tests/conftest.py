"""The one smoke pipeline the integration tests share (built once per test session).

dataset → KNF and LLC → HLC at the smoke profile, in one artifact root. Tests may add artifacts
to that root (evaluations, ablations, renders) but never change or remove the four built here;
a test that must train one of these stages itself copies what it needs into a root of its own
(``helpers.copy_inputs``)."""

from __future__ import annotations

import io
from pathlib import Path

import pytest
from helpers import SmokeStack
from rich.console import Console

from stages import gen_dataset, train_hlc, train_knf, train_llc
from stages.common import StageOptions


def smoke_opts(root: Path, *sets: str) -> StageOptions:
    return StageOptions(profile="smoke", artifacts_dir=root, overrides=list(sets), console=Console(file=io.StringIO()))


@pytest.fixture(scope="session")
def smoke_stack(tmp_path_factory) -> SmokeStack:
    root = tmp_path_factory.mktemp("smoke-stack")
    ds = gen_dataset.run(smoke_opts(root), workers=1)
    knf = train_knf.run(smoke_opts(root), ds.id)
    llc = train_llc.run(smoke_opts(root, "ppo.n_workers=0"))
    hlc = train_hlc.run(smoke_opts(root), knf.id, llc.id)
    return SmokeStack(root, ds, knf, llc, hlc)
