"""``pake eval-knf``: a KNF's accuracy, diversity and speed by the IKFlow protocol (docs/knf.md#evaluation-protocol).

Held-out poses are FK images of fresh uniform references (a seed stream no dataset uses), not
training data. For each latent mode — z = 0 (the paper's (−)HLC ablation), Gaussian × 0.75
(IKFlow's evaluation scale) and 0.7·tanh(N(0, I)) (paper Eq. 1 with a Gaussian action) — it
reports FK position / rotation errors, the share of solutions outside the limits before
clamping, the share whose arm intersects the body (the check gen-dataset rejects by), diversity
per block and the time per 1000 solutions, each without and with refinement. Writes
``eval_knf.json`` and PNGs; not an artifact (like ``dataset inspect``).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from pake.artifacts import ArtifactStore
from pake.dataset.sampling import chunk_seed, sample_uniform
from pake.errors import PakeError
from pake.kinematics.self_collision import ArmBodyCollision
from pake.knf import metrics as M
from pake.knf import plots
from pake.knf.decode import Knf, draw_latent
from pake.robot import DEFAULT_SPEC, load_spec
from stages.common import StageOptions, resolve_config

RESULT_FILE = "eval_knf.json"
EVAL_STREAM = 7_777_777  # spawn key of the held-out poses: disjoint from every dataset shard index
DEG = 57.29577951308232
# (name, latent mode, scale): docs/knf.md#evaluation-protocol.
MODES = (("z0", "zero", 0.0), ("gauss0.75", "gaussian", 0.75), ("tanh0.7", "tanh", 0.7))


@dataclass
class EvalKnfConfig:
    robot: str = DEFAULT_SPEC
    seed: int = 0
    n_poses: int = 500  # IKFlow protocol: 500 poses × 50 solutions
    n_samples: int = 50
    refine: int = 3  # DLS steps of the refined variant
    damping: float = 1e-3
    timing_poses: int = 20  # timing: timing_poses × n_samples solutions per call, best of timing_repeats
    timing_repeats: int = 5
    plot_samples: int = 40  # solutions drawn in the redundancy figure
    threads: int = 2

    def validate(self) -> None:
        for key in ("n_poses", "n_samples", "timing_poses", "timing_repeats", "plot_samples", "threads"):
            if getattr(self, key) <= 0:
                raise PakeError(f"{key}={getattr(self, key)}: expected a positive integer")
        if self.n_samples < 2:
            raise PakeError(f"n_samples={self.n_samples}: diversity needs at least 2 samples per pose")
        if self.refine < 0:
            raise PakeError(f"refine={self.refine}: expected >= 0")


PROFILES = {"smoke": {"n_poses": 40, "n_samples": 8, "timing_poses": 10, "timing_repeats": 2, "plot_samples": 16},
            "local": {}, "paper": {"n_poses": 1000, "n_samples": 250}}  # fmt: skip


def heldout_references(knf: Knf, n: int, seed: int) -> torch.Tensor:
    """Fresh uniform references (n, ref_dim), float64: a seed stream no dataset uses."""
    low, high = knf.low.double(), knf.high.double()
    return sample_uniform(low, high, n, chunk_seed(seed, EVAL_STREAM, 0))


def _self_collision(hit: torch.Tensor, clear: torch.Tensor) -> dict:
    """Shares [%] of (poses, samples) solutions in the body: over all poses, over the clear ones."""
    hit = hit.double()
    return {
        "self_collision_pct": 100 * float(hit.mean()),
        "self_collision_pct_clear_poses": 100 * float(hit[clear].mean()) if clear.any() else float("nan"),
    }


def _time_per_1000(fn, n_solutions: int, repeats: int) -> float:
    fn()  # warm-up
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best / n_solutions * 1000 * 1000  # ms per 1000 solutions


def _errors(knf: Knf, q: torch.Tensor, poses: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    pos, rot = M.pose_errors(knf.chain, q.reshape(-1, knf.ref_dim), poses)
    return pos * 1e3, rot * DEG


def z0_stability(knf: Knf, poses: torch.Tensor, gen: torch.Generator) -> dict:
    """How z = 0 (the (−)HLC ablation) behaves: the same pose decodes to the same reference, and
    a nearby pose (1 mm, 0.5° away) to a nearby one. Change in normalised units (max |Δx|)."""
    z = torch.zeros((len(poses), knf.latent_dim))
    p = poses.float()
    a, b = knf.decode(z, p), knf.decode(z, p)
    axis = torch.nn.functional.normalize(torch.randn((len(p), 3), generator=gen), dim=-1)
    half = 0.5 * torch.deg2rad(torch.tensor(0.5))
    dq = torch.cat((torch.cos(half).expand(len(p), 1), torch.sin(half) * axis), dim=-1)
    w1, v1, w2, v2 = p[:, 3:4], p[:, 4:], dq[:, :1], dq[:, 1:]
    quat = torch.cat((w1 * w2 - (v1 * v2).sum(-1, keepdim=True), w1 * v2 + w2 * v1 + torch.cross(v1, v2, dim=-1)), -1)
    shift = 1e-3 * torch.nn.functional.normalize(torch.randn((len(p), 3), generator=gen), dim=-1)
    near = knf.decode(z, torch.cat((p[:, :3] + shift, quat), dim=-1))
    delta = (knf.norm.x_from_q(near) - knf.norm.x_from_q(a)).abs().amax(dim=-1)
    return {
        "deterministic": bool(torch.equal(a, b)),
        "outside_limits_before_clamp_pct": 100 * M.outside_limits(knf.decode(z, p, clamp=False), knf.low, knf.high),
        "change_for_1mm_0.5deg": M.stats(delta),
    }


def evaluate_knf(knf: Knf, cfg: EvalKnfConfig, out_dir: Path, name: str) -> dict:
    """Run the protocol on ``knf``; writes the JSON and PNGs into ``out_dir``; returns the result."""
    torch.set_num_threads(cfg.threads)
    out_dir.mkdir(parents=True, exist_ok=True)
    sources = heldout_references(knf, cfg.n_poses, cfg.seed)
    poses = knf.chain.pose(sources)
    rep = poses.repeat_interleave(cfg.n_samples, dim=0)
    blocks = {"torso": slice(0, 3), "arm": slice(3, knf.ref_dim)}
    low, high = knf.low, knf.high
    collides = ArmBodyCollision.from_spec(knf.spec).check_reference
    # Poses that only an arm-in-body reference reaches are outside the dataset gen-dataset writes
    # (it rejects those references): the share is also given over the poses of clear ones.
    clear = ~collides(sources)
    result: dict = {
        "knf": name,
        "protocol": {
            "poses": cfg.n_poses,
            "samples_per_pose": cfg.n_samples,
            "refine_steps": cfg.refine,
            "poses_from": "FK of fresh uniform references (not training data)",
            "seed": cfg.seed,
            "errors": "position ‖p − p*‖ [mm], geodesic rotation angle [deg], FK in float64",
            "diversity": "mean pairwise distance of a pose's solutions, in normalised units ([-1, 1] per coordinate)",
            "self_collision": "share of solutions whose arm intersects the body (spec [self_collision] pairs, legs "
            "at nominal), by the check gen-dataset rejects with; _clear_poses: over the poses whose source "
            "reference is clear of the body (the dataset's distribution)",
            "clear_poses": int(clear.sum()),
            "timing": f"best of {cfg.timing_repeats} calls of {cfg.timing_poses} poses × {cfg.n_samples} solutions, "
            f"{cfg.threads} thread(s), float32",
        },
        "modes": {},
    }
    hist: dict[str, dict] = {}
    gen = torch.Generator().manual_seed(chunk_seed(cfg.seed, EVAL_STREAM, 1))
    t_poses = rep[: cfg.timing_poses * cfg.n_samples].float()
    n_t = len(t_poses)
    for mode_name, mode, scale in MODES:
        z = draw_latent(mode, (len(rep), knf.latent_dim), scale, gen)
        raw = knf.decode(z, rep.float(), clamp=False)
        clamped = raw.clamp(low, high)
        refined = knf.refine(clamped, rep.float(), cfg.refine, cfg.damping) if cfg.refine else clamped  # as decode()
        cleared = knf.clear(refined, rep.float())  # as decode(..., clear=True)
        z_t = z[:n_t]
        entry = {"latent": mode, "scale": scale}
        variants = (("plain", clamped, 0, False), (f"refine{cfg.refine}", refined, cfg.refine, False),
                    (f"refine{cfg.refine}+clear", cleared, cfg.refine, True))  # fmt: skip
        for variant, q, k, cl in variants:
            pos, rot = _errors(knf, q, rep)
            qn = knf.norm.x_from_q(q).reshape(cfg.n_poses, cfg.n_samples, knf.ref_dim)
            entry[variant] = {
                "pos_mm": M.stats(pos),
                "rot_deg": M.stats(rot),
                "outside_limits_pct": 100 * M.outside_limits(raw if variant == "plain" else q, low, high),
                **_self_collision(collides(q).reshape(cfg.n_poses, cfg.n_samples), clear),
                "diversity": M.diversity(qn, blocks),
                "ms_per_1000": _time_per_1000(
                    lambda k=k, cl=cl, z_t=z_t: knf.decode(z_t, t_poses, refine=k, clear=cl), n_t, cfg.timing_repeats
                ),
            }
            if not cl:
                hist.setdefault(mode_name, {})["pos_mm" + ("_refined" if k else "")] = pos.numpy()
                hist[mode_name]["rot_deg" + ("_refined" if k else "")] = rot.numpy()
        entry["plain"]["outside_limits_note"] = "before clamping"
        result["modes"][mode_name] = entry

    result["modes"]["z0"]["stability"] = z0_stability(knf, poses, gen)
    files = [plots.error_histograms(hist, out_dir / "errors.png")]
    one = poses[:1].repeat(cfg.plot_samples, 1)
    z = draw_latent("tanh", (cfg.plot_samples, knf.latent_dim), 0.7, gen)
    q_one = knf.decode(z, one.float(), refine=cfg.refine)
    files.append(
        plots.redundancy(
            knf.chain,
            q_one.numpy(),
            poses[0, :3].numpy(),
            knf.spec.ref_names,
            out_dir / "redundancy.png",
            f"{cfg.plot_samples} KNF solutions for one held-out pose (0.7·tanh latent, refine {cfg.refine})",
        )
    )
    result["files"] = [f.name for f in files]
    (out_dir / RESULT_FILE).write_text(json.dumps(result, indent=2) + "\n")
    return result


def run(opts: StageOptions, knf_ref: str, out_dir: Path | None = None) -> tuple[dict, Path]:
    """Evaluate a knf artifact (id or path) or a ``knf.pt`` file; returns (result, output dir)."""
    cfg: EvalKnfConfig = resolve_config(EvalKnfConfig, PROFILES, opts)
    spec = load_spec(cfg.robot)
    store = ArtifactStore(opts.artifacts_dir)
    knf = Knf.load(knf_ref, opts.artifacts_dir, spec)
    path = Path(knf_ref)
    name = path.stem if path.is_file() else store.load(knf_ref, "knf", deep=False).id  # also a shipped one
    out_dir = out_dir or store.root / "reports" / name / "eval-knf"
    return evaluate_knf(knf, cfg, out_dir, name), out_dir
