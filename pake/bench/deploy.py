"""``pake bench deploy``: the latency of one control step of the deployed stack (HLC → KNF decoder
→ LLC) at batch 1 on one CPU thread, p50 and p99, in three forms side by side:

pake         — the torch objects ``pake evaluate`` runs: FrozenPolicy (its NumPy normaliser, SB3's
               ``predict``) and Knf.decode;
torch_graph  — the modules that pake/deploy/export.py exports, in eager torch without autograd;
onnxruntime  — the exported ONNX graphs in ONNX Runtime.

The step timed is one where the HLC acts (every ``decimation``-th LLC step), the longest kind:
all three networks, plus writing the reference into the LLC's observation. The three forms
take turns in rounds, so load from other processes spreads over all of them alike.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from pake.bench.report import result
from pake.deploy.export import HLC_DIR, LLC_DIR, Stack, export, load_stack, random_inputs
from pake.deploy.search_graph import RefineGraph, search_graphs
from pake.hlc.env import latent_from_action
from pake.llc.env import leg_targets
from pake.onnx_graph import session

# target (docs/design.md#benchmarks): a 100 Hz loop's inference well under its 10 ms
LIMITS = {"onnxruntime_p99_ms": 2.0}
FORMS = ("pake", "torch_graph", "onnxruntime")


def _untrained_policy(env, ppo, directory: Path, rng: np.random.Generator) -> Path:
    """A freshly initialised PPO policy on ``env``'s spaces, saved as a trained one is; its
    normaliser statistics are drawn at random so that the normalisation is not the identity."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from pake.rl.policy_io import save_policy
    from pake.rl.training import build_model

    ppo = dataclasses.replace(ppo, n_envs=1, n_steps=64, batch_size=64)  # no rollout is collected
    venv = VecNormalize(DummyVecEnv([lambda: env]), norm_obs=True, clip_obs=ppo.clip_obs, gamma=ppo.gamma)
    model = build_model(ppo, 0, venv, None)
    for rms in venv.obs_rms.values():
        rms.mean = rng.normal(0.0, 1.0, rms.mean.shape)
        rms.var = rng.uniform(0.25, 4.0, rms.var.shape)
    save_policy(model, venv, directory, training=False)
    return directory


def untrained_stack(directory: Path, knf_profile: str = "local", seed: int = 0) -> Stack:
    """A stack of freshly initialised networks of the trained ones' sizes (HLC-large, the LLC, the
    ``knf_profile``'s flow), written under ``directory`` (hlc/, llc/, knf.safetensors) as the stages
    write them and loaded back: speed does not depend on the weights."""
    from pake.bench.knf import untrained_knf
    from pake.hlc.env import HLCEnvConfig, SystemEnv
    from pake.knf.decode import MODEL_FILE, Knf
    from pake.llc.env import LLCEnv
    from pake.rl.frozen import FrozenPolicy
    from pake.robot import load_spec
    from stages.train_hlc import SIZES, HLCTrainConfig
    from stages.train_llc import LLCTrainConfig

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    spec, env = load_spec(), HLCEnvConfig()
    knf_path = directory / MODEL_FILE
    untrained_knf(spec, knf_profile).save(knf_path)
    knf = Knf.from_state(Knf.read_state(knf_path, str(knf_path)), spec, str(knf_path))
    llc_env = LLCEnv(spec, env.llc)
    llc = FrozenPolicy.load(_untrained_policy(llc_env, LLCTrainConfig().ppo, directory / LLC_DIR, rng))
    llc_env.close()
    hlc_ppo = HLCTrainConfig().hlc_ppo
    hlc_ppo.pi, hlc_ppo.vf = SIZES["large"]
    system = SystemEnv(spec, env, knf, llc_policy=llc, learner="hlc")
    hlc = FrozenPolicy.load(_untrained_policy(system, hlc_ppo, directory / HLC_DIR, rng))
    system.close()
    return Stack(spec, env, hlc, llc, knf, {"untrained": f"HLC-large, LLC, {knf_profile}-profile KNF"})


def step_functions(stack: Stack, graph_dir: Path) -> dict:
    """One HLC-turn control step of each form: (actor obs (D,), critic obs, EE target (7,)) → leg targets (12,)."""
    ref_at = stack.block("partial_reference")
    env, nominal = stack.env, stack.spec.nominal_legs
    graphs = {name: g.module.eval() for name, g in stack.graphs().items()}
    ort = {name: session(graph_dir / f"{name}.onnx") for name in graphs}

    def pake(obs, critic, pose):
        z = latent_from_action(stack.hlc({"actor": obs, "critic": critic}), env)
        ref = stack.knf.decode(torch.as_tensor(z[None], dtype=torch.float32), torch.as_tensor(pose[None]))[0]
        obs = obs.copy()
        obs[ref_at] = ref.numpy()
        return leg_targets(stack.llc({"actor": obs, "critic": critic}), nominal, env.llc)

    def torch_graph(obs, critic, pose):
        with torch.inference_mode():
            x = torch.from_numpy(obs[None].copy())
            _, z = graphs["hlc"](x)
            x[0, ref_at] = graphs["knf_decoder"](z, torch.from_numpy(pose[None]))[0]
            return graphs["llc"](x)[1][0].numpy()

    def onnxruntime(obs, critic, pose):
        x = obs[None].copy()
        (z,) = ort["hlc"].run(["latent"], {"observation": x})
        (ref,) = ort["knf_decoder"].run(None, {"latent": z, "ee_target": pose[None]})
        x[0, ref_at] = ref[0]
        return ort["llc"].run(["leg_targets"], {"observation": x})[0][0]

    return {"pake": pake, "torch_graph": torch_graph, "onnxruntime": onnxruntime}


def _lap(fn, n: int, cpu: list[float] | None = None) -> list[float]:
    """Wall times [ms] of ``n`` calls of ``fn(i)``; with ``cpu``, their thread CPU times are
    appended to it (one thread computes all of it: waits for a core are not in them)."""
    out = []
    for i in range(n):
        c0, t0 = time.thread_time_ns(), time.perf_counter_ns()
        fn(i)
        out.append((time.perf_counter_ns() - t0) * 1e-6)
        if cpu is not None:
            cpu.append((time.thread_time_ns() - c0) * 1e-6)
    return out


def _percentiles(name: str, times: list[float]) -> dict[str, float]:
    t = np.asarray(times)
    return {
        f"{name}_p50_ms": round(float(np.percentile(t, 50)), 4),
        f"{name}_p99_ms": round(float(np.percentile(t, 99)), 4),
    }


def _measure(stack: Stack, graph_dir: Path, steps: int, rounds: int) -> dict[str, float]:
    """p50 / p99 of a control step of each form (wall time, and thread CPU time, which a loaded
    machine inflates less), the forms taking turns in ``rounds``; then the p50 of each ONNX graph
    alone (where the step's time goes)."""
    fns = step_functions(stack, graph_dir)
    x = random_inputs(stack, 64, np.random.default_rng(0))
    obs, critic, poses = x["observation"], x["critic"], x["ee_target"]

    def call(name: str):
        fn = fns[name]
        return lambda i: fn(obs[i % 64], critic[i % 64], poses[i % 64])

    for name in FORMS:  # warm-up: first calls allocate and plan
        _lap(call(name), 20)
    wall: dict[str, list[float]] = {name: [] for name in FORMS}
    cpu: dict[str, list[float]] = {name: [] for name in FORMS}
    for _ in range(rounds):
        for name in FORMS:
            wall[name] += _lap(call(name), max(1, steps // rounds), cpu[name])
    metrics: dict[str, float] = {}
    for name in FORMS:
        metrics.update(_percentiles(name, wall[name]))
        metrics.update(_percentiles(f"{name}_cpu", cpu[name]))
    feeds = {
        "hlc": {"observation": obs[:1]},
        "knf_decoder": {"latent": np.zeros((1, stack.knf.latent_dim), np.float32), "ee_target": poses[:1]},
        "llc": {"observation": obs[:1]},
    }
    if stack.search is not None:  # an HLC on the latent search: its two graphs, called per target
        z0 = np.zeros((1, stack.knf.latent_dim), np.float32)
        feeds["latent_search"] = {"ee_target": poses[:1]}
        if "latent_refine" in search_graphs(stack.search):
            refine = {"ee_target": poses[:1], "previous": z0, "start": z0}
            takes = RefineGraph.io(stack.knf, stack.search)[0]  # no start without glide checks
            feeds["latent_refine"] = {k: v for k, v in refine.items() if k in takes}
    for name, feed in feeds.items():
        sess = session(graph_dir / f"{name}.onnx")
        _lap(lambda i, sess=sess, feed=feed: sess.run(None, feed), 20)
        alone = _lap(lambda i, sess=sess, feed=feed: sess.run(None, feed), steps)
        metrics[f"onnxruntime_{name}_p50_ms"] = _percentiles(name, alone)[f"{name}_p50_ms"]
    metrics["steps_per_form"] = len(wall[FORMS[0]])
    return metrics


def bench_deploy(hlc_ref: str | None, artifacts_dir: str, steps: int, rounds: int = 10) -> dict:
    prev = torch.get_num_threads()
    torch.set_num_threads(1)  # and one ONNX Runtime thread (pake.deploy.export.session)
    try:
        with tempfile.TemporaryDirectory(prefix="pake-bench-deploy-") as tmp:
            stack = load_stack(hlc_ref, artifacts_dir) if hlc_ref else untrained_stack(Path(tmp) / "stack")
            export(stack, Path(tmp) / "onnx")
            times = _measure(stack, Path(tmp) / "onnx", steps, rounds)
        p50 = times["onnxruntime_p50_ms"]
        ratios = {
            "pake_vs_onnxruntime_p50": round(times["pake_p50_ms"] / p50, 2),
            "torch_graph_vs_onnxruntime_p50": round(times["torch_graph_p50_ms"] / p50, 2),
        }
        dt = stack.env.llc.world.control_dt
        metrics = {
            **times,
            "batch": 1,
            "threads": 1,
            "hlc_hz": round(1.0 / (dt * stack.env.decimation), 3),
            "llc_hz": round(1.0 / dt, 3),
            "stack": hlc_ref or stack.sources["untrained"] + " (untrained)",
        }
        return result("deploy", metrics, ratios, limits=LIMITS)
    finally:
        torch.set_num_threads(prev)
