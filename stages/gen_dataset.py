"""``pake gen-dataset``: the partial kinematic dataset (paper Sec. III-B.1).

Uniform partial references q ∈ R^9 within the spec's ranges and their EE poses in the heading
frame, by batched FK, written shard by shard into a zarr v3 store. References whose arm passes
through the body (the spec's [self_collision] pairs, legs at nominal) are rejected and replaced
by further draws of the same chunk, so the data holds only possible postures. Shards are seeded
on their own, produced by a pool of worker processes (or one part of a cluster split with
``--shard i/n``), and marked complete one by one, so an interrupted run resumes where it stopped.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from pake.artifacts import Artifact
from pake.dataset import store as ds
from pake.dataset.sampling import sample_accepted
from pake.errors import PakeError
from pake.kinematics import PartialChain
from pake.kinematics.self_collision import ArmBodyCollision
from pake.robot import DEFAULT_SPEC, load_spec
from pake.workers import context, worker_init
from stages.common import StageOptions, StageRun, resolve_config, summary_table

KIND = "dataset"


@dataclass
class DatasetConfig:
    robot: str = DEFAULT_SPEC
    n_pairs: int = 25_000_000  # local profile; the paper uses 170 M (Sec. III-B.1)
    shard_size: int = 1_000_000  # rows per shard = per zarr chunk; the unit of work and resume
    fk_batch: int = 16_384  # rows per FK call: small enough to stay in cache; part of the seeding
    seed: int = 0
    reject_self_collision: bool = True  # drop references whose arm intersects the body

    def validate(self) -> None:
        if self.n_pairs <= 0:
            raise PakeError(f"n_pairs={self.n_pairs}: expected a positive number of pairs")
        if self.shard_size <= 0:
            raise PakeError(f"shard_size={self.shard_size}: expected a positive number of rows")
        if self.fk_batch <= 0:
            raise PakeError(f"fk_batch={self.fk_batch}: expected a positive number of rows")


PROFILES = {
    "smoke": {"n_pairs": 200_000, "shard_size": 50_000},
    "local": {},
    "paper": {"n_pairs": 170_000_000},
}


def parse_shard(text: str | None) -> tuple[int, int] | None:
    """``--shard i/n`` → (i, n), 0 ≤ i < n: this run makes the shards s with s % n == i."""
    if text is None:
        return None
    try:
        i, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise PakeError(f"--shard {text!r}: expected i/n with integers, e.g. 0/8") from None
    if n <= 0 or not 0 <= i < n:
        raise PakeError(f"--shard {text!r}: expected 0 <= i < n")
    return i, n


# ---- worker side --------------------------------------------------------------------------
_CHAIN: dict[str, tuple[PartialChain, torch.Tensor, torch.Tensor]] = {}
_CHECK: dict[str, ArmBodyCollision] = {}


def _pool_worker_init() -> None:
    """A pool worker: ignores Ctrl-C (the parent reports it in one line) and dies with its parent."""
    worker_init()
    _worker_init()


def _worker_init() -> None:
    torch.set_num_threads(1)  # one process per core; intra-op threads would only contend


def _chain(robot: str) -> tuple[PartialChain, torch.Tensor, torch.Tensor]:
    if robot not in _CHAIN:
        spec = load_spec(robot)
        low = torch.tensor(spec.ref_low, dtype=torch.float32)
        high = torch.tensor(spec.ref_high, dtype=torch.float32)
        _CHAIN[robot] = (PartialChain.from_spec(spec), low, high)
    return _CHAIN[robot]


def _check(robot: str) -> ArmBodyCollision:
    """The arm–body check of a robot, built once per process (and inherited by forked workers)."""
    if robot not in _CHECK:
        _CHECK[robot] = ArmBodyCollision.from_spec(load_spec(robot))
    return _CHECK[robot]


def _no_rejection(q: torch.Tensor) -> torch.Tensor:
    return torch.zeros(len(q), dtype=torch.bool)


def generate_shard(cfg: DatasetConfig, shard: int, rows: int) -> tuple[np.ndarray, np.ndarray, dict]:
    """The (q, pose) arrays of one shard — a pure function of (config, shard index) — and their
    column statistics, with the counts of the self-collision rejection."""
    chain, low, high = _chain(cfg.robot)
    reject = _check(cfg.robot).check_reference if cfg.reject_self_collision else _no_rejection
    q = np.empty((rows, len(low)), dtype=np.float32)
    pose = np.empty((rows, 7), dtype=np.float32)
    q_stats, pose_stats = ds.ColumnStats(q.shape[1]), ds.ColumnStats(pose.shape[1])
    checked = rejected = 0
    with torch.inference_mode():
        for c, start in enumerate(range(0, rows, cfg.fk_batch)):
            n = min(cfg.fk_batch, rows - start)
            qc, n_checked, n_rejected = sample_accepted(low, high, n, cfg.seed, shard, c, reject)
            checked, rejected = checked + n_checked, rejected + n_rejected
            pc = chain.pose(qc)
            q_stats.update(qc)
            pose_stats.update(pc)
            q[start : start + n] = qc.numpy()
            pose[start : start + n] = pc.numpy()
    stats = {"q": q_stats.to_dict(), "pose": pose_stats.to_dict()}
    if cfg.reject_self_collision:
        stats[ds.REJECTION_KEY] = {"checked": checked, "rejected": rejected}
    return q, pose, stats


def _make_shard(job: tuple[Path, DatasetConfig, int]) -> tuple[int, dict]:
    root, cfg, shard = job
    start, stop = ds.ShardPlan(cfg.n_pairs, cfg.shard_size).rows(shard)
    q, pose, stats = generate_shard(cfg, shard, stop - start)
    return shard, ds.write_shard(root, shard, start, q, pose, stats)


# ---- orchestration ------------------------------------------------------------------------


def store_attrs(cfg: DatasetConfig, spec) -> dict:
    return {
        "description": "PAKE partial kinematic dataset: partial references and EE poses in the heading frame",
        "q_columns": list(spec.ref_names),
        "q_units": list(spec.ref_units),
        "q_low": spec.ref_low.tolist(),
        "q_high": spec.ref_high.tolist(),
        "pose_columns": list(ds.POSE_COLUMNS),
        "pose_units": list(ds.POSE_UNITS),
        "frame": "heading frame H: origin = base projected on the ground, x = base heading, z up",
        "base_orientation": "R_y(pitch) * R_x(roll) relative to H",
        "quaternion": "(w, x, y, z), unit, w >= 0",
        "robot": spec.name,
        "ee_link": spec.ee_link,
        "seed": cfg.seed,
        "shard_size": cfg.shard_size,
        ds.REJECTION_KEY: rejection_attrs(cfg, spec),
    }


def rejection_attrs(cfg: DatasetConfig, spec) -> dict:
    """What the arm–body rejection removed: the pairs checked, how, and (once done) how many."""
    if not cfg.reject_self_collision:
        return {"enabled": False}
    check = _check(cfg.robot)
    return {
        "enabled": True,
        "pairs": "every (arm link, body link) pair of the robot spec's [self_collision] lists",
        "arm_links": list(spec.self_collision_arm),
        "body_links": list(spec.self_collision_body),
        "legs": "at the spec's nominal angles",
        "method": "pake.kinematics.self_collision.ArmBodyCollision",
        "tolerance_m": check.tolerance,
    }


def run(opts: StageOptions, workers: int = 1, shard: str | None = None) -> Artifact | None:
    """Build (or resume, or find up to date) the dataset artifact; returns it when complete."""
    cfg: DatasetConfig = resolve_config(DatasetConfig, PROFILES, opts)
    part = parse_shard(shard)
    if workers < 1:
        raise PakeError(f"--workers {workers}: expected at least 1")
    stage = StageRun(KIND, cfg, opts)
    plan = ds.ShardPlan(cfg.n_pairs, cfg.shard_size)
    if part and part[1] > plan.n_shards:
        raise PakeError(
            f"--shard {shard}: the dataset has only {plan.n_shards} shards, so n must be <= {plan.n_shards}"
        )
    if (done := stage.existing()) is not None:
        stage.console.print(f"[green]dataset {stage.id} is up to date[/] ({done.path}); --force rebuilds it")
        return done
    if cfg.reject_self_collision:
        _check(cfg.robot)  # a spec without usable [self_collision] shapes fails here, before any work

    # --force with --shard redoes only this part's shards: other parts may be running elsewhere.
    builder = stage.begin(fresh=opts.force and part is None)
    root = builder.dir
    ds.ensure_store(root, plan, store_attrs(cfg, stage.spec))
    wanted = [s for s in range(plan.n_shards) if part is None or s % part[1] == part[0]]
    redo = opts.force and part is not None
    markers = {s: m for s in wanted if not redo and (m := ds.read_marker(root, s, check_hashes=True)) is not None}
    todo = [s for s in wanted if s not in markers]
    if markers:
        stage.log(f"resuming: {len(markers)} of {len(wanted)} shards already complete")
    stage.log(
        f"generating {sum(np.diff(plan.rows(s))[0] for s in todo):,} pairs in {len(todo)} shards "
        f"with {workers} worker(s)" + (f", part {part[0]}/{part[1]}" if part else "")
    )

    t0 = time.perf_counter()
    jobs = [(root, cfg, s) for s in todo]
    done_rows = 0
    with stage.progress() as progress:
        task = progress.add_task("gen-dataset", total=len(todo), rate="")
        threads = torch.get_num_threads()
        if workers == 1 or len(todo) <= 1:
            _worker_init()
            results = map(_make_shard, jobs)
            pool = None
        else:
            # fork (pake.workers.context): workers start with torch imported (a spawned one spends
            # ~1.3 s importing); they run torch single-threaded and zarr resets its IO loop after a fork.
            pool = context().Pool(min(workers, len(todo)), initializer=_pool_worker_init)
            results = pool.imap_unordered(_make_shard, jobs)
        try:
            for s, marker in results:
                markers[s] = marker
                done_rows += marker["rows"]
                rate = done_rows / max(time.perf_counter() - t0, 1e-9)
                progress.update(task, advance=1, rate=f"{rate / 1e6:.2f} M pairs/s")
        finally:
            torch.set_num_threads(threads)
            if pool is not None:
                pool.terminate()
                pool.join()
    gen_s = time.perf_counter() - t0

    if part is not None:
        missing = plan.n_shards - sum(ds.marker_path(root, s).exists() for s in range(plan.n_shards))
        stage.log(
            f"part {part[0]}/{part[1]} done ({len(wanted)} shards); {missing} shards of the dataset still missing. "
            "Run gen-dataset without --shard (same config) to finish and commit."
        )
        return None

    all_markers = [markers[s] for s in range(plan.n_shards)]
    known = {rel: h for m in all_markers for rel, h in m["files"].items()}
    if stray := ds.remove_stray_files(root, set(known)):
        stage.log(f"removed {len(stray)} unfinished write(s) left by an interrupted run: {', '.join(stray)}")
    stats = ds.aggregate_stats(all_markers)
    rejection = stats.get(ds.REJECTION_KEY, {})
    share = rejection.get("rejected_share")
    ds.update_attrs(root, {ds.REJECTION_KEY: {**rejection_attrs(cfg, stage.spec), **rejection}})
    metrics = {
        "n_pairs": cfg.n_pairs,
        "n_shards": plan.n_shards,
        "generate_s": round(gen_s, 3),
        "pairs_per_s": round(done_rows / gen_s, 1) if done_rows else None,
        "workers": workers,
        "ee_min": stats["pose"]["min"][:3],
        "ee_max": stats["pose"]["max"][:3],
        "self_collision_rejected_share": share,
        "stats": stats,
    }
    art = stage.commit(metrics, known_hashes=known)
    size = sum((art.path / r).stat().st_size for r in art.manifest["files"])
    stage.console.print(
        summary_table(
            f"gen-dataset {art.id}",
            {
                "artifact": str(art.path),
                "pairs": cfg.n_pairs,
                "shards": plan.n_shards,
                "workers": workers,
                "generate wall time [s]": gen_s,
                "total wall time [s]": stage.elapsed,
                "throughput [pairs/s]": metrics["pairs_per_s"] or 0.0,
                "size on disk [MB]": size / 1e6,
                "rejected: arm in the body [%]": "off"
                if share is None
                else f"{100 * share:.2f} ({rejection['rejected']:,} of {rejection['checked']:,} draws)",
                "EE x range [m]": f"{stats['pose']['min'][0]:.3f} … {stats['pose']['max'][0]:.3f}",
                "EE y range [m]": f"{stats['pose']['min'][1]:.3f} … {stats['pose']['max'][1]:.3f}",
                "EE z range [m]": f"{stats['pose']['min'][2]:.3f} … {stats['pose']['max'][2]:.3f}",
            },
        )
    )
    return art
