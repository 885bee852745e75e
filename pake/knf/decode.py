"""The trained KNF at run time: ``decode(z, pose)``, ``sample(pose, n)`` and refinement.

This is what the high-level controller calls inside its control loop (z = 0.7·tanh(a), paper
Eq. 1, applied by the caller), so :meth:`Knf.decode` does no validation beyond shapes and runs
without autograd; :func:`~pake.knf.normalize.check_poses` is for inputs from outside.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import torch

from pake.errors import PakeError
from pake.kinematics import PartialChain
from pake.kinematics.rotations import quat_to_matrix
from pake.kinematics.self_collision import ArmBodyCollision
from pake.knf.clearance import ClearanceConfig, clear_of_body
from pake.knf.flow import KnfFlow
from pake.knf.normalize import POSE_DIM, Normalizer
from pake.knf.refine import refine as dls_refine
from pake.robot import RobotSpec, load_spec
from pake.safe_io import load_bundle, save_bundle

MODEL_FILE = "knf.safetensors"  # weights + a JSON header (pake.safe_io): loading runs no code
OLD_MODEL_FILE = "knf.pt"  # the torch.save format of earlier releases, refused
MODEL_FORMAT = 1
Latent = Literal["zero", "gaussian", "tanh", "uniform"]
# Default latent scales: 0.75 is IKFlow's evaluation scale (docs/knf.md#latent-scales); 0.7 is the
# paper's λ_latent_scale (Sec. III-D.1, Eq. 1).
DEFAULT_SCALE = {"zero": 0.0, "gaussian": 0.75, "tanh": 0.7, "uniform": 0.7}
# Rows per flow pass: 4096 × hidden activations stay in cache. On the 2-core machine this took
# pake bench knf's decode_per_s_b65536 from 11.8 k/s (one pass) to 26.3 k/s.
DECODE_CHUNK = 4096


def draw_latent(mode: Latent, shape: tuple[int, ...], scale: float | None, gen: torch.Generator | None) -> torch.Tensor:
    """Latent vectors: zero, scale·N(0, I), scale·tanh(N(0, I)) (Eq. 1 with a ~ N(0, I)), or U(−scale, scale)."""
    if mode not in DEFAULT_SCALE:
        raise PakeError(f"latent {mode!r}: expected one of {list(DEFAULT_SCALE)}")
    s = DEFAULT_SCALE[mode] if scale is None else scale
    if mode == "zero":
        return torch.zeros(shape)
    if mode == "gaussian":
        return s * torch.randn(shape, generator=gen)
    if mode == "tanh":
        return s * torch.tanh(torch.randn(shape, generator=gen))
    return s * (2.0 * torch.rand(shape, generator=gen) - 1.0)


class Knf:
    """A trained KNF: flow, normaliser and the robot's FK and limits."""

    def __init__(self, flow: KnfFlow, normalizer: Normalizer, spec: RobotSpec, meta: dict | None = None):
        self.flow = flow
        self.norm, self.spec, self.meta = normalizer, spec, meta or {}
        self.chain = PartialChain.from_spec(spec)
        self.ref_dim = spec.ref_dim
        self.latent_dim = flow.dim
        self.low = torch.tensor(normalizer.q_low, dtype=torch.float32)
        self.high = torch.tensor(normalizer.q_high, dtype=torch.float32)
        self._arm_body: ArmBodyCollision | None = None  # built on the first clear=True decode

    # ---- persistence ----------------------------------------------------------------------
    def state(self, **extra) -> dict:
        return {
            "format": MODEL_FORMAT,
            "flow": flow_hparams(self.flow),
            "state_dict": self.flow.state_dict(),
            "normalizer": self.norm.to_dict(),
            "ref_names": list(self.spec.ref_names),
            "robot_hash": self.spec.kinematic_hash,
            **extra,
        }

    def save(self, path: Path, **extra) -> None:
        """Write the model as one safetensors file: the flow's weights and a JSON header."""
        state = self.state(**extra)
        weights = state.pop("state_dict")
        save_bundle(path, weights, state)

    @staticmethod
    def read_state(path: Path, where: str) -> dict:
        """A saved model's state (as :meth:`state` returns it) from its safetensors file."""
        if path.suffix == ".pt" or (not path.exists() and path.with_name(OLD_MODEL_FILE).exists()):
            raise PakeError(
                f"{where}: {path.name if path.suffix == '.pt' else OLD_MODEL_FILE} is the old torch.save format, which "
                "pake no longer loads because unpickling runs code; retrain the KNF or convert it with the release "
                "that wrote it"
            )
        weights, meta = load_bundle(path, where)
        return {**meta, "state_dict": weights}

    @classmethod
    def from_state(cls, state: dict, spec: RobotSpec | None = None, where: str = "knf") -> Knf:
        if not isinstance(state, dict) or state.get("format") != MODEL_FORMAT:
            raise PakeError(f"{where}: not a KNF model file (format {MODEL_FORMAT} expected)")
        spec = spec or load_spec()
        if state["robot_hash"] != spec.kinematic_hash:
            raise PakeError(f"{where}: trained for another robot kinematics (hash {state['robot_hash'][:12]})")
        flow = KnfFlow(**state["flow"])
        flow.load_state_dict(state["state_dict"])
        flow.requires_grad_(False)
        return cls(flow, Normalizer.from_dict(state["normalizer"]), spec, {k: state.get(k) for k in ("step",)})

    @classmethod
    def load(cls, ref: str | Path, artifacts_dir: str | Path = "artifacts", spec: RobotSpec | None = None) -> Knf:
        """A knf artifact (id, kind/id or path; verified) or a bare ``knf.safetensors`` file."""
        from pake.artifacts import ArtifactStore

        path = Path(ref)
        if path.is_file():
            spec = spec or load_spec()
            ArtifactStore(artifacts_dir).file_artifact(path, "knf", robot_hash=spec.kinematic_hash)
            where = str(path)
        else:
            spec = spec or load_spec()
            art = ArtifactStore(artifacts_dir).load(str(ref), "knf", robot_hash=spec.kinematic_hash)
            path, where = art.path / MODEL_FILE, f"knf {art.id}"
        return cls.from_state(cls.read_state(path, where), spec, where)

    # ---- decoding -------------------------------------------------------------------------
    def condition(self, pose: torch.Tensor) -> torch.Tensor:
        c = self.norm.condition(pose.float())
        return torch.cat((c, c.new_zeros((c.shape[0], 1))), dim=-1)  # SoftFlow level 0 at inference

    @torch.no_grad()
    def decode(
        self,
        z: torch.Tensor,
        pose: torch.Tensor,
        clamp: bool = True,
        refine: int = 0,
        damping: float = 1e-3,
        clear: bool = False,
    ) -> torch.Tensor:
        """Latents (N, 12) and EE poses (N, 7) in H → partial references (N, 9) (docs/design.md order).

        ``clamp`` clips to the spec's limits; ``refine=k`` runs k DLS steps (always within limits);
        ``clear`` moves references whose arm is in the body out of it where the pose allows
        (:mod:`pake.knf.clearance`); like ``refine`` it implies ``clamp``.
        """
        if z.ndim != 2 or z.shape[1] != self.latent_dim or pose.shape != (z.shape[0], POSE_DIM):
            raise PakeError(
                f"decode: expected z (N, {self.latent_dim}) and pose (N, {POSE_DIM}), "
                f"got {tuple(z.shape)} and {tuple(pose.shape)}"
            )
        rows = zip(z.float().split(DECODE_CHUNK), pose.split(DECODE_CHUNK))
        q = torch.cat([self.decode_rows(zc, pc, clamp=bool(clamp or refine or clear)) for zc, pc in rows])
        if refine:
            q = self.refine(q, pose, refine, damping)
        if clear:
            q = self.clear(q, pose)
        return q

    def decode_rows(self, z: torch.Tensor, pose: torch.Tensor, clamp: bool = True) -> torch.Tensor:
        """The decode itself, of one chunk and without checks: what :meth:`decode` runs per chunk
        and what the deployment export traces into its KNF-decoder graph (pake/deploy/export.py)."""
        x = self.flow.inverse(z, self.condition(pose))
        q = self.norm.q_from_x(x[:, : self.ref_dim])
        return q.clamp(self.low, self.high) if clamp else q

    def refine(self, q: torch.Tensor, pose: torch.Tensor, steps: int, damping: float = 1e-3) -> torch.Tensor:
        """k DLS steps towards ``pose`` within limits (see :mod:`pake.knf.refine`)."""
        return dls_refine(self.chain, q, *self._targets(q, pose), steps, damping).detach()

    def clear(self, q: torch.Tensor, pose: torch.Tensor, cfg: ClearanceConfig = ClearanceConfig()) -> torch.Tensor:
        """References moved clear of the body along the pose's null space (:mod:`pake.knf.clearance`)."""
        if self._arm_body is None:
            self._arm_body = ArmBodyCollision.from_spec(self.spec)
        with torch.no_grad():
            return clear_of_body(self.chain, self._arm_body, q, *self._targets(q, pose), cfg)

    def _targets(
        self, q: torch.Tensor, pose: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Target positions and rotations of (N, 7) poses, and the limits, in ``q``'s dtype."""
        with torch.no_grad():
            p_t, r_t = pose[:, :3].to(q.dtype), quat_to_matrix(pose[:, 3:].to(q.dtype))
        return p_t, r_t, self.low.to(q.dtype), self.high.to(q.dtype)

    def sample(
        self,
        pose: torch.Tensor,
        n: int,
        latent: Latent = "tanh",
        scale: float | None = None,
        clamp: bool = True,
        refine: int = 0,
        generator: torch.Generator | None = None,
    ) -> torch.Tensor:
        """n references per pose: (M, 7) → (M, n, 9), latents drawn by :func:`draw_latent`."""
        m = pose.shape[0]
        z = draw_latent(latent, (m * n, self.latent_dim), scale, generator)
        rep = pose.float().repeat_interleave(n, dim=0)
        return self.decode(z, rep, clamp=clamp, refine=refine).reshape(m, n, self.ref_dim)


def flow_hparams(flow: KnfFlow) -> dict:
    block = flow.coupling(0)
    linears = [m for m in block.net1 if isinstance(m, torch.nn.Linear)]
    return {
        "dim": flow.dim,
        "cond_dim": flow.cond_dim,
        "n_layers": len(flow.couplings),
        "hidden": linears[0].out_features,
        "n_hidden": len(linears) - 1,
        "clamp": block.clamp,
    }
