"""``pake bench fk``: our partial-chain FK vs pytorch-kinematics, the cost of the arm–body
collision check beside the FK, and gen-dataset end to end with and without that rejection."""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

import torch
from rich.console import Console

from pake.kinematics import PartialChain
from pake.kinematics.pk_chain import PkPartialChain
from pake.kinematics.self_collision import ArmBodyCollision
from pake.robot import load_spec

TARGETS = {"fk_vs_pk": 10.0, "e2e_pairs_per_s": 2_000_000}  # targets on a 2-core machine (docs/design.md#benchmarks)


def _rate(fn, batch: int, seconds: float) -> float:
    """Pairs per second of ``fn()`` on ``batch`` rows, best of repeated windows."""
    fn()  # warm-up
    best = 0.0
    for _ in range(3):
        n, t0 = 0, time.perf_counter()
        while (dt := time.perf_counter() - t0) < seconds / 3:
            fn()
            n += 1
        best = max(best, n * batch / dt)
    return best


def _gen_dataset(e2e_pairs: int, workers: int, reject: bool, tmp_root: Path | None) -> tuple[float, int]:
    """Wall time [s] and bytes of one local-profile gen-dataset run of ``e2e_pairs`` pairs."""
    from stages import gen_dataset
    from stages.common import StageOptions

    tmp = Path(tempfile.mkdtemp(prefix=".bench-fk-", dir=tmp_root or Path.cwd()))
    try:
        opts = StageOptions(
            profile="local",
            artifacts_dir=tmp,
            overrides=[f"n_pairs={e2e_pairs}", f"reject_self_collision={str(reject).lower()}"],
            force=True,
            console=Console(stderr=True, quiet=True),
        )
        t0 = time.perf_counter()
        art = gen_dataset.run(opts, workers=workers)
        assert art is not None  # the whole dataset (None is for a run of one shard)
        return time.perf_counter() - t0, sum(f["size"] for f in art.manifest["files"].values())
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def bench_fk(batch: int, e2e_pairs: int, workers: int, seconds: float, tmp_root: Path | None = None) -> dict:
    from pake.bench.report import result

    spec = load_spec()
    ours, theirs = PartialChain.from_spec(spec), PkPartialChain(spec)
    check = ArmBodyCollision.from_spec(spec)
    low = torch.tensor(spec.ref_low, dtype=torch.float32)
    high = torch.tensor(spec.ref_high, dtype=torch.float32)
    q = low + (high - low) * torch.rand((batch, len(low)), generator=torch.Generator().manual_seed(0))

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # per-core comparison: gen-dataset runs one single-threaded FK per core
    try:
        with torch.inference_mode():
            max_err = (ours.pose(q)[:, :3] - theirs.pose(q)[:, :3]).abs().max().item()
            fk = _rate(lambda: ours.pose(q), batch, seconds)
            pk_rate = _rate(lambda: theirs.pose(q), batch, seconds)
            check_rate = _rate(lambda: check.check_reference(q), batch, seconds)
            both = _rate(lambda: (ours.pose(q), check.check_reference(q)), batch, seconds)
            colliding = float(check.check_reference(q).double().mean())
    finally:
        torch.set_num_threads(threads)

    e2e_s, size = _gen_dataset(e2e_pairs, workers, True, tmp_root)
    plain_s, _ = _gen_dataset(e2e_pairs, workers, False, tmp_root)

    metrics = {
        "fk_pairs_per_s": round(fk),
        "pk_pairs_per_s": round(pk_rate),
        "check_pairs_per_s": round(check_rate),
        "fk_check_pairs_per_s": round(both),
        "colliding_share_uniform": round(colliding, 4),
        "e2e_pairs_per_s": round(e2e_pairs / e2e_s),
        "e2e_wall_s": round(e2e_s, 3),
        "e2e_no_rejection_pairs_per_s": round(e2e_pairs / plain_s),
        "e2e_no_rejection_wall_s": round(plain_s, 3),
        "e2e_pairs": e2e_pairs,
        "e2e_bytes": size,
        "batch": batch,
        "workers": workers,
        "fk_threads": 1,
        "fk_vs_pk_max_pos_diff_m": max_err,
        "paper_170M_est_s": round(170e6 * e2e_s / e2e_pairs, 1),
    }
    ratios = {
        "fk_vs_pk": round(fk / pk_rate, 2),
        "fk_check_vs_fk": round(both / fk, 3),  # throughput kept when the check runs beside the FK
        "e2e_rejection_vs_none": round(plain_s / e2e_s, 3),  # the same for gen-dataset end to end
    }
    return result("fk", metrics, ratios, TARGETS)
