"""``pake export``: the ONNX graphs of the deployed stack compute what the torch path computes
(within 1e-5 on 1000 random observations, each graph and the whole control step), deploy.json
describes the stack it came from, and ``pake bench deploy --json`` reports its latencies.

The stack is one of freshly initialised networks of the trained sizes (normaliser statistics
drawn at random), saved as the stages save them and committed as real knf and hlc artifacts."""

from __future__ import annotations

import hashlib
import io
import json
import shutil

import numpy as np
import pytest
from fakes import fake, fake_pipeline
from helpers import error_line, run_main
from rich.console import Console

from pake.bench.deploy import step_functions, untrained_stack
from pake.bench.report import emit
from pake.deploy.export import DEPLOY_JSON, GRAPHS, export, load_stack, random_inputs, verify, verify_search_graphs
from pake.deploy.search_graph import SEARCH_GRAPHS
from pake.knf.decode import MODEL_FILE
from pake.onnx_graph import session
from pake.rl.policy_io import POLICY_FILES, read_meta

TOL = 1e-5


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """An hlc artifact (with its knf) of untrained networks, and its export."""
    src, root = tmp_path_factory.mktemp("src"), tmp_path_factory.mktemp("artifacts")
    untrained_stack(src, knf_profile="smoke")
    dataset = fake(root, "dataset")
    knf = fake(root, "knf", inputs={"dataset": dataset}, files={MODEL_FILE: (src / MODEL_FILE).read_bytes()})
    llc = fake(root, "llc")
    policies = {f"{d}/{f}": (src / d / f).read_bytes() for d in ("hlc", "llc") for f in POLICY_FILES}
    hlc = fake(root, "hlc", inputs={"knf": knf, "llc": llc}, files=policies)
    stack = load_stack(hlc.id, root)
    out = tmp_path_factory.mktemp("onnx")
    return {"root": root, "hlc": hlc, "knf": knf, "llc": llc, "stack": stack, "out": out, "desc": export(stack, out)}


def test_each_graph_matches_the_torch_path_on_1000_observations(exported):
    diff = verify(exported["stack"], exported["out"], rows=1000, seed=1)
    assert set(diff) == {"hlc.action", "hlc.latent", "knf_decoder.reference", "llc.action", "llc.leg_targets"}
    assert max(diff.values()) < TOL, diff
    assert all(v < TOL for v in exported["desc"]["check"]["max_abs_diff"].values())  # the export's own check


def test_whole_control_step_matches_the_torch_path(exported):
    """HLC → latent → KNF decode → reference written into the observation → LLC leg targets, one
    observation at a time as on the robot (100 steps; the 1000-row check is per graph, above):
    ONNX Runtime and the exported modules in torch give pake's torch objects' leg targets."""
    stack = exported["stack"]
    fns = step_functions(stack, exported["out"])
    x = random_inputs(stack, 100, np.random.default_rng(2))
    want = np.stack([fns["pake"](o, c, p) for o, c, p in zip(x["observation"], x["critic"], x["ee_target"])])
    for form in ("torch_graph", "onnxruntime"):
        got = np.stack([fns[form](o, c, p) for o, c, p in zip(x["observation"], x["critic"], x["ee_target"])])
        assert np.max(np.abs(got - want)) < TOL, form


def test_batched_rows_match_single_rows(exported):
    """The batch dimension is dynamic: 1000 rows at once give the row-by-row results."""
    from pake.onnx_graph import session

    stack = exported["stack"]
    x = random_inputs(stack, 1000, np.random.default_rng(3))["observation"]
    llc = session(exported["out"] / "llc.onnx")
    batch = llc.run(["action"], {"observation": x})[0]
    rows = np.concatenate([llc.run(["action"], {"observation": x[i : i + 1]})[0] for i in range(0, 1000, 97)])
    np.testing.assert_allclose(rows, batch[::97], atol=TOL, rtol=0)


def test_deploy_json_describes_the_stack(exported):
    desc, stack, out = exported["desc"], exported["stack"], exported["out"]
    assert json.loads((out / DEPLOY_JSON).read_text()) == desc
    assert set(desc["graphs"]) == set(GRAPHS)
    for g in desc["graphs"].values():
        assert hashlib.sha256((out / g["file"]).read_bytes()).hexdigest() == g["sha256"]
    obs = desc["observation"]
    n_obs = read_meta(exported["hlc"].path / "llc")["observation"]["actor"]
    assert obs["size"] == sum(b["size"] for b in obs["blocks"]) == n_obs
    assert desc["graphs"]["llc"]["inputs"]["observation"] == ["batch", n_obs]
    assert all(b["offset"] == sum(p["size"] for p in obs["blocks"][:i]) for i, b in enumerate(obs["blocks"]))
    assert all(b["frames"] * b["frame_size"] == b["size"] and b["contents"] for b in obs["blocks"])
    assert [b["name"] for b in obs["blocks"]] == [name for name, _ in stack.layout()]
    ref = next(b for b in obs["blocks"] if b["name"] == "partial_reference")
    assert ref["offset"] == stack.block("partial_reference").start and ref["size"] == len(desc["reference"]["names"])
    spec = stack.spec
    assert desc["joints"]["legs"] == list(spec.legs) and desc["joints"]["arm"] == list(spec.arm)
    assert desc["actions"]["llc"]["offset"] == pytest.approx(list(spec.nominal_legs))
    assert desc["rates"]["llc_hz"] == 100.0 and desc["rates"]["hlc_hz"] == 50.0
    arts = desc["artifacts"]
    for name in ("hlc", "knf"):
        assert (arts[name]["id"], arts[name]["content_hash"]) == (exported[name].id, exported[name].content_hash)
    assert arts["knf"]["files"][MODEL_FILE] == exported["knf"].manifest["files"][MODEL_FILE]["sha256"]
    assert arts["llc_pretrained"]["id"] == exported["llc"].id
    assert desc["robot"]["hash"] == spec.hash


def test_cli_export_and_bench(exported, tmp_path, monkeypatch, capsys):
    root, hlc = exported["root"], exported["hlc"]
    code, out, err = run_main(
        monkeypatch, capsys, "export", "--hlc", hlc.id, "--out", tmp_path / "x", "--artifacts-dir", root, "--json"
    )
    assert code == 0, err
    assert json.loads(out) == json.loads((tmp_path / "x" / DEPLOY_JSON).read_text())
    code, out, err = run_main(
        monkeypatch, capsys, "bench", "deploy", "--json", "--hlc", hlc.id, "--artifacts-dir", root, "--steps", "20"
    )
    assert code == 0, err
    res = json.loads(out)
    assert res["bench"] == "deploy" and res["limits"] == {"onnxruntime_p99_ms": 2.0}
    for form in ("pake", "torch_graph", "onnxruntime"):
        assert 0 < res["metrics"][f"{form}_p50_ms"] <= res["metrics"][f"{form}_p99_ms"]
        assert 0 < res["metrics"][f"{form}_cpu_p50_ms"] <= res["metrics"][f"{form}_cpu_p99_ms"]
    assert all(res["metrics"][f"onnxruntime_{g}_p50_ms"] > 0 for g in GRAPHS)
    table = io.StringIO()
    emit(res, False, Console(file=table, width=200), Console(file=io.StringIO()))
    assert "onnxruntime_p99_ms" in table.getvalue() and "≤ 2.0" in table.getvalue()  # a ceiling, not a floor


def test_cli_refuses_bad_input(exported, tmp_path, monkeypatch, capsys):
    root, hlc = exported["root"], exported["hlc"]
    code, _, err = run_main(monkeypatch, capsys, "export", "--hlc", "smoke-0123456789", "--out", tmp_path / "a",
                            "--artifacts-dir", root)  # fmt: skip
    assert code == 1 and error_line(err, "smoke-0123456789", "not found")
    (tmp_path / "file").write_text("")
    code, _, err = run_main(
        monkeypatch, capsys, "export", "--hlc", hlc.id, "--out", tmp_path / "file", "--artifacts-dir", root
    )
    assert code == 1 and error_line(err, "--out", "not a directory")
    other = tmp_path / "other"
    knf_file = {MODEL_FILE: (exported["knf"].path / MODEL_FILE).read_bytes()}
    placeholders = fake_pipeline(other, knf_files=knf_file)["hlc"]  # an hlc artifact without policies
    code, _, err = run_main(monkeypatch, capsys, "export", "--hlc", placeholders.id, "--out", tmp_path / "b",
                            "--artifacts-dir", other)  # fmt: skip
    assert code == 1 and error_line(err, "policy", "missing policy.")
    assert not (tmp_path / "a").exists() and not (tmp_path / "b" / DEPLOY_JSON).exists()


@pytest.mark.parametrize(
    ("setting", "says"),
    [
        ("env.knf_clearance=true", "no clearance"),  # the exported KNF decoder has no clearance step
    ],
)
def test_an_hlc_the_exported_graphs_cannot_carry_is_refused(exported, tmp_path, monkeypatch, capsys, setting, says):
    """Such a stack would not deploy as the trained one."""
    root, knf, llc = exported["root"], exported["knf"], exported["llc"]
    policies = {f"{d}/{f}": (exported["hlc"].path / d / f).read_bytes() for d in ("hlc", "llc") for f in POLICY_FILES}
    art = fake(root, "hlc", setting, inputs={"knf": knf, "llc": llc}, files=policies)
    code, _, err = run_main(
        monkeypatch, capsys, "export", "--hlc", art.id, "--out", tmp_path / "c", "--artifacts-dir", root
    )
    assert code == 1 and error_line(err, setting.split("=")[0], says)
    assert not (tmp_path / "c").exists()


def test_an_hlc_on_the_latent_search_exports_the_search_that_picks_as_pakes_does(exported, tmp_path):
    """Its two search graphs pick the latent pake's LatentSearch picks (full search and refine),
    on targets where the search picks other than z = 0, batched as row by row; deploy.json says
    how the loop calls them."""
    root, knf, llc = exported["root"], exported["knf"], exported["llc"]
    policies = {f"{d}/{f}": (exported["hlc"].path / d / f).read_bytes() for d in ("hlc", "llc") for f in POLICY_FILES}
    art = fake(root, "hlc", "env.hlc_prior=search", inputs={"knf": knf, "llc": llc}, files=policies)
    stack = load_stack(art.id, root)
    desc = export(stack, tmp_path / "out", check_rows=32)
    assert set(desc["graphs"]) == {*GRAPHS, *SEARCH_GRAPHS}
    check = desc["check"]["search"]
    assert check["latent_search.same_choice"] == check["latent_refine.same_choice"] == 1.0, check
    assert check["latent_search.not_zero"] > 0.2, check  # the search moves most targets off z = 0
    more = verify_search_graphs(stack, tmp_path / "out", rows=64, seed=3)
    assert more["latent_search.same_choice"] == more["latent_refine.same_choice"] == 1.0, more
    graph = session(tmp_path / "out" / "latent_search.onnx")
    poses = random_inputs(stack, 8, np.random.default_rng(4))["ee_target"]
    rows = np.concatenate([graph.run(None, {"ee_target": p[None]})[0] for p in poses])
    assert np.array_equal(rows, graph.run(None, {"ee_target": poses})[0])
    assert desc["latent_search"]["gain"] == pytest.approx(0.1)  # 20 ms HLC step, τ = 0.2 s
    assert desc["actions"]["hlc"]["prior"] == "search" and any("latent_refine" in line for line in desc["loop"])


@pytest.mark.parametrize(
    ("setting", "refine_inputs"),
    [
        ("env.latent_search.refine_candidates=0", None),  # a moved target gets a full search: no refine graph
        ("env.latent_search.glide_points=0", {"ee_target", "previous"}),  # no glide checked: no start
        ("env.latent_search.glide_checks=600", {"ee_target", "previous", "start"}),  # more than the candidates
    ],
)
def test_the_search_exports_under_each_setting_that_shapes_its_graphs(exported, tmp_path, setting, refine_inputs):
    root, knf, llc = exported["root"], exported["knf"], exported["llc"]
    policies = {f"{d}/{f}": (exported["hlc"].path / d / f).read_bytes() for d in ("hlc", "llc") for f in POLICY_FILES}
    art = fake(root, "hlc", "env.hlc_prior=search", setting, inputs={"knf": knf, "llc": llc}, files=policies)
    desc = export(load_stack(art.id, root), tmp_path / "out", check_rows=8)
    check = desc["check"]["search"]
    assert all(v == 1.0 for k, v in check.items() if k.endswith("same_choice")), check
    if refine_inputs is None:
        assert set(desc["graphs"]) == {*GRAPHS, "latent_search"}
        assert not any("latent_refine" in line for line in desc["loop"])
    else:
        assert set(desc["graphs"]["latent_refine"]["inputs"]) == refine_inputs


def test_a_shipped_hlc_and_its_knf_are_found_in_pretrained(exported, tmp_path):
    """An hlc artifact shipped in ``pretrained/`` (any directory name), with its KNF shipped beside
    it, exports by id from a store that holds neither."""
    for name in ("hlc", "knf"):
        shutil.copytree(exported[name].path, tmp_path / "pretrained" / f"{name}-shipped")
    stack = load_stack(exported["hlc"].id, tmp_path)
    assert stack.sources["knf"]["id"] == exported["knf"].id
    assert stack.sources["hlc"]["content_hash"] == exported["hlc"].content_hash
