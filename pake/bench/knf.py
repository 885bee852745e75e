"""``pake bench knf``: KNF training throughput (bf16 autocast vs float32, our choice vs its
baseline) and decoding / refinement throughput at the HLC's batch sizes and at a bulk batch, and the system
env's decode in ONNX Runtime against the same decode in torch."""

from __future__ import annotations

import time

import torch

from pake.bench.report import result
from pake.knf.decode import Knf, draw_latent
from pake.knf.normalize import Normalizer
from pake.knf.onnx_decoder import OnnxDecoder, TorchDecoder
from pake.robot import load_spec

ENV_ROWS = 16  # a vector-env worker's envs, decoded together every LLC step (pake/hlc/env.py)


def _rate(fn, items: int, seconds: float) -> float:
    """Items per second of ``fn()``, best of three windows after a warm-up call."""
    fn()
    best = 0.0
    for _ in range(3):
        n, t0 = 0, time.perf_counter()
        while (dt := time.perf_counter() - t0) < seconds / 3 or n == 0:
            fn()
            n += 1
        best = max(best, n * items / dt)
    return best


def untrained_knf(spec, profile: str = "local") -> Knf:
    """Speed does not depend on the weights: a freshly initialised flow of the ``profile``'s size."""
    from stages.common import StageOptions, resolve_config
    from stages.train_knf import PROFILES, KnfConfig, build_flow

    cfg: KnfConfig = resolve_config(KnfConfig, PROFILES, StageOptions(profile=profile))
    stats = {"mean": [0.3, 0.0, 0.8], "std": [0.25, 0.29, 0.28]}
    knf = Knf(build_flow(cfg, spec.ref_dim), Normalizer.from_dataset(spec, stats), spec)
    for p in knf.flow.parameters():
        torch.nn.init.normal_(p, std=0.02)
    knf.flow.requires_grad_(False)
    return knf


def bench_knf(knf_ref: str | None, artifacts_dir: str, seconds: float, threads: int) -> dict:
    from pake.knf import train as T
    from stages.common import StageOptions, resolve_config
    from stages.train_knf import PROFILES, KnfConfig, build_flow

    spec = load_spec()
    cfg: KnfConfig = resolve_config(KnfConfig, PROFILES, StageOptions(profile="local"))
    if knf_ref:
        knf = Knf.load(knf_ref, artifacts_dir, spec)
        source = knf_ref
    else:
        knf, source = untrained_knf(spec), "untrained local-profile flow"
    gen = torch.Generator().manual_seed(0)
    low, high = knf.low.double(), knf.high.double()
    q = low + (high - low) * torch.rand((65_536, spec.ref_dim), generator=gen, dtype=torch.float64)
    poses = knf.chain.pose(q).float()
    z = draw_latent("tanh", (65_536, knf.latent_dim), 0.7, gen)

    prev = torch.get_num_threads()
    try:
        # The system env's decode (pake/knf/onnx_decoder.py) as a vector-env worker runs it: a
        # batch of 16 envs on one thread.
        torch.set_num_threads(1)
        z16, p16 = z[:ENV_ROWS].numpy(), poses[:ENV_ROWS].numpy()
        onnx, plain = OnnxDecoder(knf), TorchDecoder(knf)
        env_torch = _rate(lambda: plain(z16, p16), ENV_ROWS, seconds)
        env_onnx = _rate(lambda: onnx(z16, p16), ENV_ROWS, seconds)
        torch.set_num_threads(threads)
        decode64 = _rate(lambda: knf.decode(z[:64], poses[:64]), 64, seconds)
        decode_bulk = _rate(lambda: knf.decode(z, poses), 65_536, seconds)
        refine64 = _rate(lambda: knf.decode(z[:64], poses[:64], refine=3), 64, seconds)

        train = build_flow(cfg, spec.ref_dim)
        train.load_state_dict(knf.flow.state_dict())
        train.requires_grad_(True)
        opt = torch.optim.AdamW(train.parameters(), lr=cfg.lr)
        x = torch.randn((cfg.batch, knf.latent_dim), generator=gen) * 0.5
        c = torch.randn((cfg.batch, train.cond_dim), generator=gen)

        def step(bf16: bool) -> None:
            T.train_step(train, opt, x, c, cfg.grad_clip, bf16)
            opt.step()

        train_bf16 = _rate(lambda: step(True), cfg.batch, seconds)
        train_fp32 = _rate(lambda: step(False), cfg.batch, seconds)
    finally:
        torch.set_num_threads(prev)

    metrics = {
        "train_samples_per_s": round(train_bf16 if cfg.bf16 else train_fp32),
        "train_samples_per_s_fp32": round(train_fp32),
        "decode_per_s_b64": round(decode64),
        "decode_ms_b64": round(64 / decode64 * 1e3, 3),
        "decode_per_s_b65536": round(decode_bulk),
        "env_decode_ms_b16_torch": round(ENV_ROWS / env_torch * 1e3, 3),
        "env_decode_ms_b16_onnx": round(ENV_ROWS / env_onnx * 1e3, 3),
        "refine3_per_s_b64": round(refine64),
        "refine3_ms_b64": round(64 / refine64 * 1e3, 3),
        "train_batch": cfg.batch,
        "hidden": cfg.flow.hidden,
        "threads": threads,
    }
    ratios = {
        "train_bf16_vs_fp32": round(train_bf16 / train_fp32, 2),
        "decode_b65536_vs_b64": round(decode_bulk / decode64, 2),
        "env_decode_onnx_vs_torch": round(env_onnx / env_torch, 2),
    }
    res = result("knf", metrics, ratios)
    res["model"] = source
    return res
