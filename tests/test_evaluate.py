"""``pake evaluate``'s pieces that need no trained model (paper Sec. IV-B): the workspace volume
with the torso region subtracted, the paired bootstrap, how falls enter every number, and how
``--method`` flags are checked against the registry and the artifacts (fake artifacts)."""

from __future__ import annotations

import itertools
import re

import numpy as np
import pytest
from fakes import fake
from helpers import error_line, run_main, stage_opts

from pake.artifacts import ArtifactStore
from pake.errors import PakeError
from pake.eval import report
from pake.eval.episodes import record
from pake.eval.methods import METHODS
from pake.eval.metrics import feasible_workspace, hull_volume_outside_box, paired_bootstrap, succeeded
from pake.robot import load_spec
from stages import evaluate

SPEC = load_spec()
CUBE = np.array(list(itertools.product((0.0, 1.0), repeat=3)))  # the unit cube's corners
FAR = np.array([10.0, 10.0, 10.0])  # a box centre no hull here reaches


# ---- Table II: hull volume less the torso region ------------------------------------------------------
def test_hull_of_a_cube_of_points_is_its_volume():
    grid = np.array(list(itertools.product(np.linspace(0.0, 1.0, 4), repeat=3)))
    assert hull_volume_outside_box(grid, FAR, np.ones(3)) == pytest.approx(1.0)


def test_a_box_over_half_the_cube_subtracts_half():
    # The box covers x ∈ [0.5, 1.5]: the half x > 0.5 of the cube.
    assert hull_volume_outside_box(CUBE, np.array([1.0, 0.5, 0.5]), np.array([1.0, 2.0, 2.0])) == pytest.approx(0.5)
    # A box inside the hull subtracts its own volume.
    assert hull_volume_outside_box(CUBE, np.full(3, 0.5), np.full(3, 0.5)) == pytest.approx(1.0 - 0.125)


def test_a_box_outside_the_hull_leaves_its_volume():
    assert hull_volume_outside_box(CUBE, np.array([2.0, 0.5, 0.5]), np.ones(3)) == pytest.approx(1.0)
    assert hull_volume_outside_box(CUBE, np.array([1.5, 0.5, 0.5]), np.ones(3)) == pytest.approx(1.0)  # touching


def test_degenerate_point_sets_have_no_volume():
    assert hull_volume_outside_box(CUBE[:3], FAR, np.ones(3)) == 0.0
    assert hull_volume_outside_box(CUBE[CUBE[:, 2] == 0.0], FAR, np.ones(3)) == 0.0  # coplanar


def test_the_torso_is_a_region_not_a_filter_on_targets():
    """A target inside the torso box still spans the hull; only the box's share is subtracted."""
    pts = np.vstack([CUBE, [[0.5, 0.5, 0.5]]])
    box_c, box_s = np.array([1.0, 1.0, 1.0]), np.full(3, 0.5)  # the cube's corner region [0.75, 1]³
    err = np.zeros(len(pts))
    ws = feasible_workspace(pts, err, err, box_c, box_s)
    assert set(ws) == {"pos<0.10", "pos<0.05", "ori<0.20", "pos<0.10&ori<0.20"}
    assert ws["pos<0.10"] == pytest.approx(1.0 - 0.25**3)  # dropping the corner target would give 5/6
    # A target that misses a threshold leaves that threshold's hull; a fall (inf) leaves every one.
    corner = np.arange(len(pts)) == 7  # (1, 1, 1)
    ws = feasible_workspace(pts, np.where(corner, 0.2, 0.0), err, box_c, box_s)
    assert ws["pos<0.10"] == pytest.approx(5.0 / 6.0)  # the cube less the corner's tetrahedron (and the box)
    assert ws["ori<0.20"] == pytest.approx(1.0 - 0.25**3)
    ws = feasible_workspace(pts, np.where(corner, np.inf, 0.0), np.where(corner, np.inf, 0.0), box_c, box_s)
    assert ws == pytest.approx(dict.fromkeys(ws, 5.0 / 6.0))


# ---- paired differences ----------------------------------------------------------------------------
def test_paired_bootstrap_recovers_a_known_shift():
    rng = np.random.default_rng(0)
    a = rng.normal(0.1, 0.05, 400)
    b = a + 0.02 + rng.normal(0.0, 0.01, 400)  # the paired noise is much smaller than the spread
    (s,) = paired_bootstrap(b - a, seed=1, resamples=2000)
    assert s["lo"] < 0.02 < s["hi"] and s["mean"] == pytest.approx(0.02, abs=0.003)
    assert s["hi"] - s["lo"] < 0.005 and s["excludes_zero"] and s["n"] == 400
    assert paired_bootstrap(b - a, seed=1, resamples=2000) == [s]  # seeded: reproducible


def test_identical_methods_differ_by_zero():
    a = np.random.default_rng(0).uniform(size=50)
    (s,) = paired_bootstrap(a - a, seed=0)
    assert (s["mean"], s["lo"], s["hi"], s["excludes_zero"]) == (0.0, 0.0, 0.0, False)


def test_paired_bootstrap_columns_and_nans():
    d = np.column_stack([np.zeros(20), np.r_[np.ones(19), np.nan]])
    zero, one = paired_bootstrap(d, seed=0, resamples=200)
    assert zero["lo"] == zero["hi"] == 0.0
    assert one["n"] == 19 and one["lo"] == one["hi"] == 1.0 and one["excludes_zero"]
    assert paired_bootstrap(np.full(3, np.nan), seed=0) == [
        {"mean": None, "lo": None, "hi": None, "n": 0, "excludes_zero": False}
    ]


# ---- every episode enters every number ---------------------------------------------------------------
def summary(fell: bool, settled: dict | None, whole: dict) -> dict:
    nan = float("nan")
    errors = settled or dict.fromkeys(report.METRICS, nan)
    return {"fell": fell, "arm_contact": False, "errors": errors, "errors_all": whole}


def episode(i: int, xyz) -> dict:
    return {"index": i, "target": np.r_[xyz, 1.0, 0.0, 0.0, 0.0]}


def test_an_episode_that_falls_before_settling_is_scored_over_all_its_steps():
    whole = {"ee_pos": 0.3, "ee_ori": 0.4, "vel_xy": 0.5, "yaw_rate": 0.6}
    rec = record("PAKE", episode(0, [0.5, 0, 0.5]), summary(True, None, whole))
    assert {k: rec[k] for k in report.METRICS} == whole and not rec["settled"] and not rec["success"]
    settled = {"ee_pos": 0.05, "ee_ori": 0.1, "vel_xy": 0.2, "yaw_rate": 0.1}
    rec = record("PAKE", episode(1, [0.5, 0, 0.5]), summary(False, settled, whole))
    assert rec["ee_pos"] == 0.05 and rec["settled"] and rec["success"]
    assert not succeeded(np.array([True]), 0.0, 0.0)[0]  # a fall never succeeds
    assert not succeeded(np.array([False]), 0.05, 0.25)[0] and not succeeded(np.array([False]), np.nan, 0.0)[0]


def synthetic_records() -> list[dict]:
    """Two methods on the same 12 targets (a unit cube's corners and 4 points inside): B is A +
    0.01 m in position, and falls in episode 0 before settling; A misses pos < 0.05 at one corner."""
    rng = np.random.default_rng(0)
    targets = np.vstack([CUBE + [0.3, -0.5, 0.0], rng.uniform([0.3, -0.5, 0.0], [1.3, 0.5, 1.0], (4, 3))])
    records = []
    for i, xyz in enumerate(targets):
        base = {"ee_pos": 0.07 if i == 7 else 0.04, "ee_ori": 0.1, "vel_xy": 0.2, "yaw_rate": 0.1}
        shifted = {**base, "ee_pos": base["ee_pos"] + 0.01}
        records.append(record("A", episode(i, xyz), summary(False, base, base)))
        fell = i == 0
        records.append(record("B", episode(i, xyz), summary(fell, None if fell else shifted, shifted)))
    return records


def test_build_table_counts_every_episode_and_compares_pairs():
    table = report.build_table(synthetic_records(), ["A", "B"], SPEC, seed=0)
    a, b = table["A"], table["B"]
    assert a["errors"]["ee_pos"]["n"] == b["errors"]["ee_pos"]["n"] == 12  # the early fall is counted
    assert b["fall_rate"] == pytest.approx(1 / 12) and b["fell_before_settling"] == 1
    assert b["success_rate"] == pytest.approx(a["success_rate"] - 1 / 12)  # the fall fails
    assert "paired" not in a and b["paired"]["reference"] == "A"
    pos = b["paired"]["ee_pos"]
    assert pos["mean"] == pytest.approx(0.01) and pos["lo"] == pytest.approx(0.01) and pos["excludes_zero"]
    assert b["paired"]["success"]["mean"] == pytest.approx(-1 / 12)
    # Table II: the hull of all targets (torso subtracted), each threshold a share of it.
    all_m3 = a["workspace_all_targets_m3"]
    assert 0.0 < all_m3 <= 1.0 and a["workspace_share"]["ori<0.20"] == pytest.approx(1.0)
    assert b["workspace_m3"]["ori<0.20"] < all_m3  # the fallen target left B's hull
    assert a["workspace_m3"]["pos<0.05"] < a["workspace_m3"]["pos<0.10"]


def test_report_files_and_text(tmp_path):
    records = synthetic_records()
    cfg = evaluate.EvaluateConfig(episodes=12, methods=("PAKE", "(-)HLC on PAKE's LLC"))
    renamed = [{**r, "method": {"A": "PAKE", "B": "(-)HLC on PAKE's LLC"}[r["method"]]} for r in records]
    table = report.build_table(renamed, cfg.methods, SPEC, seed=0)
    report.write_outputs(tmp_path, renamed, table, cfg, SPEC, "local", evaluate.PROFILES["paper"]["episodes"])
    for name in ("table_i.md", "table_i.csv", "table_i.json", "episodes.csv", "violin.png", "errors_3d.png"):
        assert (tmp_path / name).stat().st_size > 0, name
    text = (tmp_path / "report.md").read_text()
    assert "![errors over the workspace](errors_3d.png)" in text and "![violin plot](violin.png)" in text
    assert "(-)HLC on PAKE's LLC − PAKE | +0.010 [+0.010, +0.010] ≠ 0" in text
    assert "profile local; the paper profile evaluates 4000" in text
    assert "meets no workspace threshold" in text and "all its steps from the start" in text
    assert evaluate.PROFILES["paper"]["episodes"] == 4000  # paper Sec. IV-B


def test_nominal_footprint_from_the_urdf():
    feet = report.nominal_feet(SPEC)
    assert feet.shape == (4, 2)
    assert (feet[:, 0] > 0).sum() == 2 and (feet[:, 1] > 0).sum() == 2  # two front, two left
    size = report.torso_box(SPEC)
    assert np.all(np.abs(feet[:, 0]) < size[0])  # the feet stand under the torso's length


# ---- --method flags, the registry and the artifacts -------------------------------------------------
def test_registry_declares_artifact_kinds():
    assert {m: METHODS[m].kind for m in ("PAKE", "HLC-small", "(-)HLC", "(-)HLC on PAKE's LLC")} == dict.fromkeys(
        ("PAKE", "HLC-small", "(-)HLC", "(-)HLC on PAKE's LLC"), "hlc"
    )
    assert evaluate.EvaluateConfig().methods == ("PAKE", "(-)HLC on PAKE's LLC")


@pytest.mark.parametrize(
    "flags, needle",
    [
        (["PAKE"], "expected NAME=ARTIFACT"),
        (["=x"], "expected NAME=ARTIFACT"),
        (["NoSuch=x"], "unknown method 'NoSuch'"),
        (["PAKE=a", "PAKE=b"], "given twice"),
    ],
)
def test_parse_methods_refuses(flags, needle):
    with pytest.raises(PakeError, match=re.escape(needle)) as exc:
        evaluate.parse_methods(flags)
    assert f"--method {flags[-1]}" in str(exc.value)


def _opts(root, *sets):
    return stage_opts(root, *sets, profile="smoke")


def test_wrong_artifacts_are_refused_naming_the_flag(tmp_path):
    knf = fake(tmp_path, "knf", inputs={"dataset": fake(tmp_path, "dataset")})
    llc = fake(tmp_path, "llc")
    hlc = fake(tmp_path, "hlc", inputs={"knf": knf, "llc": llc})
    small = fake(tmp_path, "hlc", "size=small", inputs={"knf": knf, "llc": llc})
    ablation = fake(tmp_path, "hlc", "ablation=true", inputs={"knf": knf, "llc": llc})
    other_env = fake(tmp_path, "hlc", "env.llc.terminations.min_height=0.2", inputs={"knf": knf, "llc": llc})
    cases = [
        ([f"PAKE={llc.id}"], "expected 'hlc'"),
        ([f"(-)HLC={hlc.id}"], "not the (−)HLC ablation"),
        ([f"PAKE={ablation.id}"], "it has no HLC"),
        ([f"HLC-small={hlc.id}"], "not 'small'"),
        ([f"PAKE={hlc.id}", f"(-)HLC on PAKE's LLC={other_env.id}"], "env.llc.terminations"),
    ]
    for flags, needle in cases:
        with pytest.raises(PakeError, match=re.escape(needle)) as exc:
            evaluate.run(_opts(tmp_path), method_flags=flags)
        assert f"--method {flags[-1]}" in str(exc.value), exc.value
    with pytest.raises(PakeError, match="give either --hlc ID or one --method"):
        evaluate.run(_opts(tmp_path), hlc.id, [f"PAKE={hlc.id}"])
    with pytest.raises(PakeError, match="--set methods"):
        evaluate.run(_opts(tmp_path, "methods=['PAKE']"), method_flags=[f"PAKE={hlc.id}"])
    # Accepted artifacts: the report's inputs are each artifact once, named by kind.
    pairs = evaluate.parse_methods([f"PAKE={hlc.id}", f"HLC-small={small.id}", f"(-)HLC={ablation.id}"])
    cfg = evaluate.EvaluateConfig(methods=tuple(n for n, _ in pairs))
    flags = [f"--method {n}={r}" for n, r in pairs]
    entries = evaluate.load_entries(ArtifactStore(tmp_path), SPEC, cfg, pairs, flags)
    inputs, used = evaluate.input_names(entries)
    assert used == ("hlc", "hlc2", "hlc3")
    assert {k: a.id for k, a in inputs.items()} == {"hlc": hlc.id, "hlc2": small.id, "hlc3": ablation.id, "knf": knf.id}
    # --hlc ID and the same two methods as --method flags name one report (the same inputs, config).
    two = [(n, hlc.id) for n in evaluate.SHORTHAND]
    one_artifact = evaluate.load_entries(ArtifactStore(tmp_path), SPEC, cfg, two, ["--hlc x"] * 2)
    inputs, used = evaluate.input_names(one_artifact)
    assert used == () and {k: a.id for k, a in inputs.items()} == {"hlc": hlc.id, "knf": knf.id}


def test_cli_names_the_method_flag(monkeypatch, capsys, tmp_path):
    code, _, err = run_main(
        monkeypatch, capsys, "evaluate", "--method", "VBX=local-0123456789", "--artifacts-dir", tmp_path
    )
    assert code == 1
    error_line(err, "--method VBX=local-0123456789", "unknown method")
    code, _, err = run_main(monkeypatch, capsys, "evaluate", "--artifacts-dir", tmp_path)
    assert code == 1
    error_line(err, "--hlc", "--method")


def test_knf_clearance_reaches_every_method_env_and_is_off_by_default(tmp_path):
    """``--set knf_clearance=true`` turns on decode-time clearance in the env of every method,
    over what its artifact was trained with; without it the artifact's setting stands."""
    knf = fake(tmp_path, "knf", inputs={"dataset": fake(tmp_path, "dataset")})
    llc = fake(tmp_path, "llc")
    hlc = fake(tmp_path, "hlc", inputs={"knf": knf, "llc": llc})
    trained_clear = fake(tmp_path, "hlc", "env.knf_clearance=true", inputs={"knf": knf, "llc": llc})
    for clear, art, expected in ((False, hlc, False), (True, hlc, True), (False, trained_clear, True)):
        cfg = evaluate.EvaluateConfig(knf_clearance=clear)
        assert evaluate._method_env(art, None, cfg).knf_clearance is expected
    assert hlc.id != trained_clear.id  # the field is part of the id once set
