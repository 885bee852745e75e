"""The system env's KNF decode in ONNX Runtime (pake/knf/onnx_decoder.py) is Knf.decode: the
same clamped references within 1e-5 rad, row by row whatever the batch, and the env's own
references are those of its decoder."""

from __future__ import annotations

import numpy as np
import torch

from pake.knf.decode import Knf, draw_latent
from pake.knf.onnx_decoder import OnnxDecoder, TorchDecoder

TOL = 1e-5


def _rows(knf: Knf, n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Latents of the HLC's range (tanh, scale 1: some decodes clamp) and reachable EE poses."""
    gen = torch.Generator().manual_seed(seed)
    low, high = knf.low.double(), knf.high.double()
    q = low + (high - low) * torch.rand((n, knf.ref_dim), generator=gen, dtype=torch.float64)
    z = draw_latent("tanh", (n, knf.latent_dim), 1.0, gen)
    return z.numpy(), knf.chain.pose(q).float().numpy()


def test_onnx_decoder_matches_the_torch_decode(smoke_stack):
    knf = Knf.load(smoke_stack.knf.id, smoke_stack.root)
    z, poses = _rows(knf, 1000)
    got, want = OnnxDecoder(knf)(z, poses), TorchDecoder(knf)(z, poses)
    assert got.dtype == np.float64 and got.shape == (1000, knf.ref_dim)
    assert np.max(np.abs(got - want)) < TOL
    assert np.all(got >= knf.low.numpy() - 1e-6) and np.all(got <= knf.high.numpy() + 1e-6)  # clamped
    assert np.any(np.isclose(got, knf.high.numpy())), "some decodes should have reached a limit"


def test_a_row_decodes_alike_alone_and_in_a_batch(smoke_stack):
    knf = Knf.load(smoke_stack.knf.id, smoke_stack.root)
    decoder = OnnxDecoder(knf)
    z, poses = _rows(knf, 64, seed=1)
    batch = decoder(z, poses)
    alone = np.concatenate([decoder(z[i : i + 1], poses[i : i + 1]) for i in range(len(z))])
    assert np.max(np.abs(batch - alone)) < 1e-6


def test_the_system_env_references_are_its_decoders(smoke_stack):
    """A system env decodes its latents and EE targets with its ONNX decoder, at z = 0 at reset,
    and again only where their float32 values changed; and it tells a state estimator where the LLC's critic
    holds the base velocity."""
    from pake.hlc.env import HLCEnvConfig, SystemEnv
    from pake.rl.frozen import FrozenPolicy

    knf = Knf.load(smoke_stack.knf.id, smoke_stack.root)
    llc = FrozenPolicy.load(smoke_stack.llc.path)
    env = SystemEnv(knf.spec, HLCEnvConfig(), knf, llc_policy=llc, learner=None, num_envs=2)
    try:
        for j in range(2):
            env.reset_env(j, seed=j)
        poses = np.stack([env.target_pose(j) for j in range(2)])
        want = TorchDecoder(knf)(np.zeros((2, knf.latent_dim)), poses)
        assert np.max(np.abs(env.references(np.arange(2), poses) - want)) < TOL
        assert env.critic_slice("base_lin_vel") == env.llc.critic_slice("base_lin_vel")
        # A row decodes again only when its latent or EE target changed since its last decode.
        calls: list[int] = []
        plain = TorchDecoder(knf)

        def counting(z, p, clear=False):
            calls.append(len(z))
            return plain(z, p, clear)

        env.decoder = counting
        rows = np.arange(2)
        first = env.references(rows, poses)
        assert calls == [] and np.array_equal(first, env.references(rows, poses))  # unchanged since reset
        # The decode is float32: a fixed target's pose whose float64 Bézier rounding wobbles is
        # still the same input.
        assert np.array_equal(first, env.references(rows, poses * (1 + 1e-13))) and calls == []
        env.z[1] = 0.1
        again = env.references(rows, poses)
        assert calls == [1] and np.array_equal(again[0], first[0]) and not np.array_equal(again[1], first[1])
        assert np.max(np.abs(again[1] - plain(env.z[1:], poses[1:])[0])) == 0.0
    finally:
        env.close()
