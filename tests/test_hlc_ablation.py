"""train-hlc's (−)HLC ablation (paper Sec. IV-B): stage 3 without an HLC, at smoke size."""

from __future__ import annotations

import io
import json
from pathlib import Path

from rich.console import Console

from stages import gen_dataset, train_hlc, train_knf, train_llc
from stages.common import StageOptions


def opts(root: Path, *sets: str) -> StageOptions:
    return StageOptions(profile="smoke", artifacts_dir=root, overrides=list(sets), console=Console(file=io.StringIO()))


def test_ablation_finetunes_only_the_llc_for_pakes_llc_budget(tmp_path):
    ds = gen_dataset.run(opts(tmp_path), workers=1)
    knf = train_knf.run(opts(tmp_path), ds.id)
    llc = train_llc.run(opts(tmp_path, "ppo.n_workers=0"))
    art = train_hlc.run(opts(tmp_path, "ablation=true", "phases=2"), knf.id, llc.id)
    assert not (art.path / "hlc").exists()  # no HLC was trained
    assert {f.name for f in (art.path / "llc").iterdir()} == {
        "policy.safetensors",
        "policy.json",
        "training.safetensors",
    }
    state = json.loads((art.path / train_hlc.STATE_FILE).read_text())
    assert state["done"] == ["0:llc", "1:llc"]
    cfg = train_hlc.resolve_config(train_hlc.HLCTrainConfig, train_hlc.PROFILES, opts(tmp_path, "phases=2"))
    assert art.manifest["metrics"]["env_steps"] == 2 * cfg.llc_steps  # PAKE's LLC budget, no HLC steps
    assert art.config["ablation"] is True and not art.verify()
    # The ablation is its own artifact: PAKE's run of the same inputs has another id.
    pake_run = train_hlc.run(opts(tmp_path, "phases=2"), knf.id, llc.id)
    assert pake_run.id != art.id and (pake_run.path / "hlc").is_dir()


def test_paper_profile_spends_the_papers_stage_3_budget():
    cfg = train_hlc.HLCTrainConfig(**{"phases": 20, "hlc_steps": 17_500_000, "llc_steps": 15_000_000})
    assert train_hlc.PROFILES["paper"] == {"phases": 20, "hlc_steps": 17_500_000, "llc_steps": 15_000_000}
    assert train_hlc.simulation_steps(cfg) == 1_000_000_000  # ≈ 1 B (Sec. IV-A)
