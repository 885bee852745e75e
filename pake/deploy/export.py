"""``pake export``: the deployed stack (HLC actor, KNF decoder, LLC actor) as ONNX graphs, and
``deploy.json``, which says how the robot wires them.

Three graphs, not one combined graph, because they run at different rates and the robot holds
the state between them. The HLC picks a latent every ``decimation`` LLC steps (50 Hz). The KNF
decodes that latent at the LLC's 100 Hz against the moving EE target. The decoded reference is
then written into the LLC's observation, and its arm joints become the arm's PD targets, before
the LLC acts (:class:`pake.hlc.env.SystemEnv`). A combined graph would have to rerun the HLC at
100 Hz or take its latent as an input anyway, and the observation histories stay on the robot
either way. With one graph per network, each graph matches one object of the torch path
(:class:`~pake.rl.frozen.FrozenPolicy` and :meth:`~pake.knf.decode.Knf.decode`), and
tests/test_export.py compares each pair. The KNF decoder graph is also what the system env runs
in training and evaluation (pake/knf/onnx_decoder.py), traced there in memory. An HLC on the
latent search (``env.hlc_prior="search"``) acts around the latent the search picks per EE target,
so its export adds the search's two graphs (pake/deploy/search_graph.py).

The policy graphs take the raw observation: the saved normaliser is inside them, computed in
float64 exactly as :class:`~pake.rl.policy_io.ObsNormalizer` computes it, followed by the clip
to the action space that SB3's ``predict`` applies. The graphs are written by
:func:`pake.onnx_graph.export_graph`. An ONNX file holds operators and weights, so loading one
runs no Python code.
"""

from __future__ import annotations

import functools
import hashlib
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from pake.artifacts import Artifact, ArtifactStore
from pake.artifacts.atomic import write_atomic
from pake.config import from_dict
from pake.deploy.search_graph import RefineGraph, SearchGraph, search_graphs, verify_search
from pake.errors import PakeError
from pake.hlc.env import HLCEnvConfig, env_latent_search, latent_from_action
from pake.hlc.latent_search import LatentSearch, follow_gain
from pake.knf.decode import MODEL_FILE, Knf
from pake.knf.onnx_decoder import KnfDecoderGraph, OnnxDecoder
from pake.llc.env import leg_targets
from pake.mdp.observations import Block, ObservationBuilder
from pake.onnx_graph import OPSET, export_graph, session
from pake.output_paths import check_writable_dir
from pake.rl.frozen import FrozenPolicy
from pake.rl.policy_io import POLICY_FILES, ObsNormalizer
from pake.robot import DEFAULT_SPEC, RobotSpec, load_spec

FORMAT = 1
DEPLOY_JSON = "deploy.json"
OBS_KEY = "actor"  # what both actors see (pake/rl/policy.py)
HLC_DIR, LLC_DIR = "hlc", "llc"  # the policies inside an hlc artifact (stages/train_hlc.py)
GRAPHS = ("hlc", "knf_decoder", "llc")  # one ONNX file each, <name>.onnx


# ---- the graphs -------------------------------------------------------------------------------
class PolicyGraph(nn.Module):
    """A frozen policy on the raw actor observation: the saved normalisation, the actor MLP, the
    clip to the action space (the deterministic action ``FrozenPolicy`` returns), and ``head``,
    which maps that action to what it drives (the latent, the leg PD targets)."""

    mean: torch.Tensor  # buffers (float64: the normaliser's own precision)
    std: torch.Tensor
    low: torch.Tensor
    high: torch.Tensor

    def __init__(self, frozen: FrozenPolicy, head: Callable[[torch.Tensor], torch.Tensor]):
        super().__init__()
        norm: ObsNormalizer = frozen.normalizer
        mean = torch.as_tensor(np.asarray(norm.mean[OBS_KEY], dtype=np.float64))
        std = torch.sqrt(torch.as_tensor(np.asarray(norm.var[OBS_KEY], dtype=np.float64)) + norm.epsilon)
        self.register_buffer("mean", mean)
        self.register_buffer("std", std)
        self.clip_obs = float(norm.clip_obs)
        policy = frozen.policy
        # The actor's trunk (with its state estimator, where it has one) and its action layer.
        self.trunk, self.action_net = policy.mlp_extractor, policy.action_net
        self.register_buffer("low", torch.as_tensor(policy.action_space.low))
        self.register_buffer("high", torch.as_tensor(policy.action_space.high))
        self.head = head

    def forward(self, observation: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        z = ((observation.double() - self.mean) / self.std).clamp(-self.clip_obs, self.clip_obs).float()
        action = torch.maximum(torch.minimum(self.action_net(self.trunk.forward_actor(z)), self.high), self.low)
        return action, self.head(action)


@dataclass(frozen=True)
class Graph:
    """One exported network: its module, its named inputs and outputs (name → size of a row)."""

    module: nn.Module
    inputs: dict[str, int]
    outputs: dict[str, int]
    what: str


# ---- the stack --------------------------------------------------------------------------------
@dataclass
class Stack:
    """What runs on the robot, as the torch path has it: both policies, the KNF, the env settings
    that join them, and a record of the artifacts they came from."""

    spec: RobotSpec
    env: HLCEnvConfig
    hlc: FrozenPolicy
    llc: FrozenPolicy
    knf: Knf
    sources: dict = field(default_factory=dict)
    # The latent search the HLC acts around (env.hlc_prior="search"), exported as two more graphs.
    search: LatentSearch | None = None

    def blocks(self) -> list[Block]:
        """The actor observation's blocks, in order (pake/mdp/observations.py)."""
        s = self.spec
        builder = ObservationBuilder(self.env.llc.obs, len(s.legs), len(s.arm), len(s.legs), len(s.feet))
        return builder.blocks_of("actor")

    def layout(self) -> list[tuple[str, int]]:
        """(name, size) of the actor observation's blocks, in order."""
        return [(b.name, b.size) for b in self.blocks()]

    def obs_size(self) -> int:
        return sum(n for _, n in self.layout())

    def block(self, name: str) -> slice:
        """Where block ``name`` sits in the actor observation."""
        start = 0
        for block, size in self.layout():
            if block == name:
                return slice(start, start + size)
            start += size
        raise KeyError(name)

    def graphs(self) -> dict[str, Graph]:
        """The network graphs (GRAPHS), and the search's (:func:`search_graphs`) where the HLC acts around it."""
        nominal = torch.as_tensor(self.spec.nominal_legs, dtype=torch.float32)
        n_obs, n_z, n_legs = self.obs_size(), self.knf.latent_dim, len(self.spec.legs)
        graphs = {
            "hlc": Graph(
                PolicyGraph(self.hlc, functools.partial(latent_from_action, cfg=self.env)),
                {"observation": n_obs},
                {"action": n_z, "latent": n_z},
                "HLC actor: latent = latent_scale · tanh(clip(action)) (paper Eq. 1)",
            ),
            "knf_decoder": Graph(
                KnfDecoderGraph(self.knf),
                *KnfDecoderGraph.io(self.knf),
                "KNF decode of (latent, EE target in H) into the partial reference, clamped to its limits",
            ),
            "llc": Graph(
                PolicyGraph(self.llc, functools.partial(leg_targets, nominal_legs=nominal, cfg=self.env.llc)),
                {"observation": n_obs},
                {"action": n_legs, "leg_targets": n_legs},
                "LLC actor: leg PD targets = offset + scale · clip(action)",
            ),
        }
        if self.search is not None:
            graphs["latent_search"] = Graph(
                SearchGraph(self.search, self.knf),
                *SearchGraph.io(self.knf),
                "latent search of an episode's first EE target: the fixed draws' least torso cost, glide from z = 0",
            )
        if self.search is not None and "latent_refine" in search_graphs(self.search):
            graphs["latent_refine"] = Graph(
                RefineGraph(self.search, self.knf),
                *RefineGraph.io(self.knf, self.search),
                "latent search again for a moved EE target: z = 0, previous and the offsets around it, glide from start",
            )
        return graphs


def load_stack(ref: str, artifacts_dir: str | Path) -> Stack:
    """The stack of an hlc artifact (id, ``kind/id`` or path; also one shipped in pretrained/):
    its HLC and fine-tuned LLC, and the KNF it was trained with (found by the id and content
    hash its manifest records), each checked in full before it is read."""
    store = ArtifactStore(artifacts_dir)
    hlc = store.load(ref, "hlc")
    spec = load_spec(hlc.config.get("robot", DEFAULT_SPEC))
    if hlc.manifest["robot"].get("hash") != spec.hash:
        raise PakeError(
            f"--hlc {ref}: built for another version of the robot spec {spec.path.name} "
            f"(spec hash {str(hlc.manifest['robot'].get('hash'))[:12]}, now {spec.hash[:12]})"
        )
    knf_art = _knf_of(store, hlc, spec)
    env = from_dict(HLCEnvConfig, hlc.config["env"], source=f"hlc {hlc.path} config:")
    if env.knf_clearance:
        raise PakeError(
            f"--hlc {ref}: trained with env.knf_clearance=true; the exported KNF decoder has no clearance "
            "step (pake/knf/clearance.py), so the deployed stack would not be the trained one"
        )
    where = f"knf {knf_art.id}"
    knf = Knf.from_state(Knf.read_state(knf_art.path / MODEL_FILE, where), spec, where)
    files = [f"{d}/{f}" for d in (HLC_DIR, LLC_DIR) for f in POLICY_FILES]
    sources = {
        "hlc": _record(hlc, files),
        "knf": _record(knf_art, [MODEL_FILE]),
        "llc_pretrained": hlc.manifest["inputs"].get("llc"),  # what the fine-tuned LLC started from
    }
    search = env_latent_search(spec, env, knf) if env.hlc_prior == "search" else None
    hlc_policy, llc_policy = FrozenPolicy.load(hlc.path / HLC_DIR), FrozenPolicy.load(hlc.path / LLC_DIR)
    return Stack(spec, env, hlc_policy, llc_policy, knf, sources, search)


def _knf_of(store: ArtifactStore, hlc: Artifact, spec: RobotSpec) -> Artifact:
    """The KNF ``hlc`` was trained with, by the id and content hash its manifest records: in the
    store, as ``pake evaluate`` finds it, or else shipped in pretrained/ with that content."""
    return store.load_input(hlc, "knf", "knf", robot_hash=spec.kinematic_hash)


def _record(art: Artifact, files: list[str]) -> dict:
    recorded = art.manifest["files"]
    return {
        "kind": art.kind,
        "id": art.id,
        "content_hash": art.content_hash,
        "files": {f: recorded[f]["sha256"] for f in files if f in recorded},
    }


# ---- export -----------------------------------------------------------------------------------
def export(stack: Stack, out: Path, check_rows: int = 256) -> dict:
    """Write one ONNX graph per network into ``out``, run each in ONNX Runtime against the torch
    path on ``check_rows`` random inputs (:func:`verify`), and write ``deploy.json`` last (its
    presence means a complete export); returns the description written."""
    out = Path(out)
    import onnx

    check_writable_dir(out, "--out")
    out.mkdir(parents=True, exist_ok=True)
    graphs = stack.graphs()
    hashes = {}
    for name, g in graphs.items():
        path = out / f"{name}.onnx"
        export_graph(g.module, g.inputs, list(g.outputs), path)
        onnx.checker.check_model(str(path), full_check=True)  # well-formed, and its shapes infer
        hashes[name] = hashlib.sha256(path.read_bytes()).hexdigest()
    check: dict = {"rows": check_rows, "max_abs_diff": verify(stack, out, check_rows)}
    if stack.search is not None:
        check["search"] = {
            **verify_search_graphs(stack, out, check_rows),
            "against": "the system env's LatentSearch (choose, refine) on its ONNX decoder",
        }
    description = describe(stack, graphs, hashes, check)
    write_atomic(out / DEPLOY_JSON, json.dumps(description, indent=1) + "\n")
    return description


def random_inputs(stack: Stack, n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Actor observations around the HLC's normaliser mean (one row in 50 twenty times as far, past
    the normaliser's clip), zero critic observations (the torch path normalises them too, the
    actors never read them) and reachable EE targets (FK of uniform references), float32."""
    norm = stack.hlc.normalizer
    mean, std = norm.mean[OBS_KEY], np.sqrt(norm.var[OBS_KEY])
    far = np.where(rng.uniform(size=(n, 1)) < 0.02, 20.0, 1.0)
    obs = mean + std * far * rng.normal(0.0, 1.0, (n, mean.size))
    low, high = stack.spec.ref_low, stack.spec.ref_high
    with torch.no_grad():
        poses = stack.knf.chain.pose(torch.as_tensor(low + (high - low) * rng.uniform(size=(n, low.size))))
    return {
        "observation": obs.astype(np.float32),
        "critic": np.zeros((n, norm.mean["critic"].size), np.float32),
        "ee_target": poses.float().numpy(),
    }


def torch_path(stack: Stack, obs: np.ndarray, critic: np.ndarray, ee_target: np.ndarray) -> dict[str, np.ndarray]:
    """Every graph output as the objects ``pake evaluate`` runs compute it (FrozenPolicy, the
    system env's latent, Knf.decode, the LLC env's leg targets), on the same observation for both
    policies: ``<graph>.<output>`` → (N, size)."""
    hlc_action = stack.hlc({"actor": obs, "critic": critic})
    latent = latent_from_action(hlc_action, stack.env)
    with torch.no_grad():
        ref = stack.knf.decode(torch.as_tensor(latent, dtype=torch.float32), torch.as_tensor(ee_target)).numpy()
    llc_action = stack.llc({"actor": obs, "critic": critic})
    return {
        "hlc.action": hlc_action,
        "hlc.latent": latent,
        "knf_decoder.reference": ref,
        "llc.action": llc_action,
        "llc.leg_targets": leg_targets(llc_action.astype(np.float64), stack.spec.nominal_legs, stack.env.llc),
    }


def onnx_path(sessions: dict, obs: np.ndarray, ee_target: np.ndarray, latent: np.ndarray) -> dict[str, np.ndarray]:
    """Every graph output from ONNX Runtime ``sessions`` (graph name → session); the KNF decoder
    decodes ``latent`` (the torch path's), so that each graph is compared on its own."""
    out = {}
    for name, feeds in (
        ("hlc", {"observation": obs}),
        ("knf_decoder", {"latent": latent.astype(np.float32), "ee_target": ee_target}),
        ("llc", {"observation": obs}),
    ):
        names = [o.name for o in sessions[name].get_outputs()]
        out.update({f"{name}.{k}": v for k, v in zip(names, sessions[name].run(names, feeds))})
    return out


def verify(stack: Stack, graph_dir: Path, rows: int, seed: int = 0) -> dict[str, float]:
    """Max |ONNX Runtime − torch path| of every graph output over ``rows`` random inputs."""
    x = random_inputs(stack, rows, np.random.default_rng(seed))
    want = torch_path(stack, x["observation"], x["critic"], x["ee_target"])
    sessions = {name: session(Path(graph_dir) / f"{name}.onnx") for name in GRAPHS}
    got = onnx_path(sessions, x["observation"], x["ee_target"], want["hlc.latent"])
    return {k: float(np.max(np.abs(got[k] - want[k]))) for k in want}


def verify_search_graphs(stack: Stack, graph_dir: Path, rows: int, seed: int = 0) -> dict[str, float]:
    """The search graphs against the system env's latent search (on its ONNX decoder), on
    ``rows`` reachable EE targets: the share of the same choices and the largest |Δz|."""
    assert stack.search is not None
    rng = np.random.default_rng(seed)
    targets = random_inputs(stack, rows, rng)["ee_target"]
    sessions = {name: session(Path(graph_dir) / f"{name}.onnx") for name in search_graphs(stack.search)}
    return verify_search(stack.search, OnnxDecoder(stack.knf), sessions, targets, rng)


def describe(stack: Stack, graphs: dict[str, Graph], hashes: dict[str, str], check: dict) -> dict:
    """``deploy.json``: the graphs, the observation layout, rates, action maps, joints, provenance."""
    spec, env = stack.spec, stack.env
    dt = env.llc.world.control_dt
    return {
        "format": FORMAT,
        "robot": {
            "name": spec.name,
            "spec": spec.path.name,
            "urdf": spec.urdf_path.name,
            "hash": spec.hash,
            "kinematic_hash": spec.kinematic_hash,
        },
        "artifacts": stack.sources,
        "onnx": {"opset": OPSET, "dtype": "float32", "batch": "first dimension of every input and output, any size"},
        "graphs": {
            name: {
                "file": f"{name}.onnx",
                "sha256": hashes[name],
                "what": g.what,
                "inputs": {k: ["batch", n] for k, n in g.inputs.items()},
                "outputs": {k: ["batch", n] for k, n in g.outputs.items()},
            }
            for name, g in graphs.items()
        },
        "check": {**check, "against": "the torch path of pake evaluate (FrozenPolicy, Knf.decode)"},
        "rates": {
            "llc_hz": round(1.0 / dt, 6),
            "knf_decoder_hz": round(1.0 / dt, 6),
            "hlc_hz": round(1.0 / (dt * env.decimation), 6),
            "hlc_decimation": env.decimation,
            "control_dt_s": dt,
            "physics_dt_s": env.llc.world.physics_dt,
            "pd_substeps": env.llc.world.substeps,
        },
        "observation": _observation(stack),
        "joints": {"legs": list(spec.legs), "arm": list(spec.arm), "actuated": list(spec.actuated)},
        "actions": _actions(stack),
        "reference": {
            "names": list(spec.ref_names),
            "units": list(spec.ref_units),
            "low": [float(v) for v in spec.ref_low],
            "high": [float(v) for v in spec.ref_high],
        },
        "ee_target": {
            "layout": ["x", "y", "z", "qw", "qx", "qy", "qz"],
            "frame": "H, the heading frame (docs/design.md): position [m], unit quaternion",
        },
        "pd": {
            "legs_kp": spec.legs_kp,
            "legs_kd": spec.legs_kd,
            "arm_kp": [float(v) for v in spec.arm_kp],
            "arm_kd": [float(v) for v in spec.arm_kd],
            "arm_gravity_compensation": spec.arm_gravity_compensation,
        },
        "loop": LOOP if stack.search is None else _search_loop(stack.search) + LOOP[1:],
        **({"latent_search": _latent_search(stack)} if stack.search is not None else {}),
    }


LOOP = [
    "every hlc_decimation-th LLC step, from the observation the last step left: latent = hlc(observation).latent",
    "every LLC step: reference = knf_decoder(latent, ee_target), with the current EE target in H",
    "write reference into the observation's partial_reference block, and the target's (x, y, z, rot6d) into the "
    "newest ee_target_history frame",
    "leg PD targets = llc(observation).leg_targets; arm PD targets = reference[3:]",
    "after the control step: push the new frames into the histories, and llc(observation).action into action_history",
]


def _search_loop(search: LatentSearch) -> list[str]:
    """The HLC's turn with env.hlc_prior="search" (the system env's _choose_latents and _searched,
    pake/hlc/env.py), in words."""
    again = "latent_refine(ee_target, previous=z_search, start=z_prior)"
    if not search.cfg.glide_points:  # no glide checked: the refine graph takes no start
        again = "latent_refine(ee_target, previous=z_search)"
    if "latent_refine" not in search_graphs(search):
        again = "latent_search(ee_target)"
    return [
        "at an episode's start: z_prior = 0, and no EE target searched yet",
        "every hlc_decimation-th LLC step, the search first: with no target searched this episode, z_search = "
        "latent_search(ee_target); else, if the EE target moved more than latent_search.research_distance_m or "
        f"turned more than latent_search.research_angle_rad from the last one searched, z_search = {again}; "
        "remember the target searched",
        "then z_prior = z_prior + latent_search.gain * (z_search - z_prior), and latent = clip(z_prior + "
        "hlc(observation).latent, -latent_scale, latent_scale), from the observation the last step left",
    ]


def _latent_search(stack: Stack) -> dict:
    """How the search graphs are called: when, and the low-pass z follows them through."""
    assert stack.search is not None
    cfg, env = stack.search.cfg, stack.env
    hlc_dt = env.decimation * env.llc.world.control_dt
    return {
        "graphs": list(search_graphs(stack.search)),
        "research_distance_m": cfg.research_distance,
        "research_angle_rad": cfg.research_angle,
        "time_constant_s": cfg.time_constant,
        "gain": follow_gain(hlc_dt, cfg.time_constant),  # of the low-pass, per HLC step
        "candidates": cfg.candidates,
        "refine_candidates": cfg.refine_candidates,
        "what": "not the paper's: the HLC's latent is a residual on the searched one (docs/hlc.md)",
    }


def _observation(stack: Stack) -> dict:
    blocks, start = [], 0
    for b in stack.blocks():
        blocks.append(
            {"name": b.name, "offset": start, "size": b.size, "frames": b.frames, "frame_size": b.size // b.frames,
             "contents": b.what}
        )  # fmt: skip
        start += b.size
    return {
        "size": start,
        "dtype": "float32",
        "history_order": "newest frame first",
        "normalisation": "inside the hlc and llc graphs: feed the raw observation",
        "noise": "none added: training added noise to the legs, arm and torso frames; a robot's sensors bring their own",
        "blocks": blocks,
    }


def _actions(stack: Stack) -> dict:
    spec, env = stack.spec, stack.env
    return {
        "hlc": {
            "clip": env.action_clip,
            "latent_scale": env.latent_scale,
            "latent": "latent_scale * tanh(clip(action, -clip, clip)), in the graph",
            "prior": env.hlc_prior,  # "search": the latent is a residual on the search's (loop)
        },
        "llc": {
            "joints": list(spec.legs),
            "clip": env.llc.action_clip,
            "scale": env.llc.action_scale,
            "offset": [float(v) for v in spec.nominal_legs],
            "leg_targets": "offset + scale * clip(action, -clip, clip) [rad], in the graph",
        },
        "arm": {"joints": list(spec.arm), "targets": "reference[3:] [rad], the KNF decoder's output"},
    }
