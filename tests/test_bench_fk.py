"""`pake bench fk` reports the arm–body check's cost beside the FK, and gen-dataset with and without it."""

from __future__ import annotations

import io

from rich.console import Console

from pake.bench.fk import bench_fk
from pake.bench.report import emit


def test_bench_fk_reports_the_rejection_cost(tmp_path):
    res = bench_fk(batch=1024, e2e_pairs=20_000, workers=1, seconds=0.05, tmp_root=tmp_path)
    m, r = res["metrics"], res["ratios"]
    assert set(r) == {"fk_vs_pk", "fk_check_vs_fk", "e2e_rejection_vs_none"}
    assert 0 < r["fk_check_vs_fk"] < 1 and r["e2e_rejection_vs_none"] > 0
    assert m["fk_check_pairs_per_s"] < m["fk_pairs_per_s"] and m["check_pairs_per_s"] > 0
    assert 0.01 < m["colliding_share_uniform"] < 0.15  # ~5 % of uniform arm postures
    assert m["e2e_pairs_per_s"] > 0 and m["e2e_no_rejection_pairs_per_s"] > 0
    assert list(tmp_path.iterdir()) == []  # both temporary stores removed
    out = io.StringIO()
    emit(res, False, Console(file=out, width=200), Console(file=io.StringIO()))
    assert "fk_check_vs_fk" in out.getvalue() and "e2e_rejection_vs_none" in out.getvalue()
