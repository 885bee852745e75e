"""`pake bench sim` measures every layer of the simulator loop and reports the design contract."""

from __future__ import annotations

import pytest

from pake.bench.sim import TARGETS, bench_sim


def test_bench_sim_prints_the_design_contract():
    res = bench_sim(seconds=0.2, n_envs=2, workers=2, ppo_iterations=1)
    assert res["bench"] == "sim" and set(res) >= {"metrics", "ratios", "machine", "targets"}
    m, r = res["metrics"], res["ratios"]
    for key in ("raw", "raw_parallel", "env", "env_single", "vec_env", "ppo", "ppo_serial"):
        assert m[f"{key}_steps_per_s"] > 0, key
    assert r["env_vs_raw"] == pytest.approx(m["env_steps_per_s"] / m["raw_steps_per_s"], rel=0.01)
    assert r["env_single_vs_raw"] == pytest.approx(m["env_single_steps_per_s"] / m["raw_steps_per_s"], rel=0.01)
    assert m["env_batch"] == 1  # 2 envs over 2 workers
    assert r["raw_parallel_scaling"] == pytest.approx(
        m["raw_parallel_steps_per_s"] / (2 * m["raw_steps_per_s"]), rel=0.01
    )
    assert set(res["targets"]) == set(TARGETS)
