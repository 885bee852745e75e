"""The KNF's building blocks (docs/knf.md): the flow's invertibility and log-determinant, the
condition's effect, the normaliser, pose validation, latent draws and the DLS refinement."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from pake.errors import PakeError
from pake.kinematics import PartialChain
from pake.kinematics.rotations import canonical_quat
from pake.knf import KnfFlow, Normalizer, check_poses, draw_latent
from pake.knf.refine import ROT_LENGTH, pose_jacobian, pose_jacobian_autodiff, refine, rotation_error
from pake.robot import load_spec


def random_flow(hidden: int = 32, n_layers: int = 12, std: float = 0.1, dtype=torch.float32) -> KnfFlow:
    """A paper-shaped flow (width 12, condition 9 + 1) with random, non-identity weights."""
    torch.manual_seed(0)
    flow = KnfFlow(12, 10, n_layers, hidden, 3, 2.5).to(dtype)
    with torch.no_grad():
        for p in flow.parameters():
            p.normal_(0.0, std)
    return flow


@pytest.fixture(scope="module")
def spec():
    return load_spec()


@pytest.fixture(scope="module")
def chain(spec):
    return PartialChain.from_spec(spec)


def uniform_q(spec, n: int, seed: int = 0, dtype=torch.float64) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    lo, hi = torch.tensor(spec.ref_low, dtype=dtype), torch.tensor(spec.ref_high, dtype=dtype)
    return lo + (hi - lo) * torch.rand((n, len(lo)), generator=g, dtype=dtype)


# ---- flow ---------------------------------------------------------------------------------
def test_round_trip_x_to_z_to_x():
    flow = random_flow()
    x = torch.rand(2048, 12) * 2 - 1
    c = torch.randn(2048, 10)
    with torch.no_grad():
        z, _ = flow(x, c)
        back = flow.inverse(z, c)
        assert (z - x).abs().max() > 0.1  # the flow is not the identity
        assert (back - x).abs().max() < 1e-5
        # and the other way round, from base samples
        z = torch.randn(2048, 12)
        assert (flow(flow.inverse(z, c), c)[0] - z).abs().max() < 1e-5


def test_log_det_equals_autograd_jacobian():
    flow = random_flow(hidden=16, n_layers=4, std=0.3, dtype=torch.float64)
    x = torch.rand(6, 12, dtype=torch.float64) * 2 - 1
    c = torch.randn(6, 10, dtype=torch.float64)
    _, logdet = flow(x, c)
    for i in range(len(x)):
        jac = torch.autograd.functional.jacobian(lambda v, i=i: flow(v[None], c[i : i + 1])[0][0], x[i])
        _, logabs = torch.linalg.slogdet(jac)  # the sign is the permutations' parity
        assert abs(float(logabs) - float(logdet[i])) < 1e-9
    assert logdet.abs().max() > 0.1  # a non-trivial volume change was checked


def test_condition_changes_the_output():
    flow = random_flow()
    z = torch.randn(256, 12)
    c = torch.randn(256, 10)
    with torch.no_grad():
        a = flow.inverse(z, c)
        c2 = c.clone()
        c2[:, 9] += 0.5  # only the SoftFlow level
        b = flow.inverse(z, c2)
        c3 = c.clone()
        c3[:, 0] += 0.5  # only the x position
        d = flow.inverse(z, c3)
    assert (a - b).abs().mean() > 1e-3 and (a - d).abs().mean() > 1e-3


def test_new_flow_starts_as_identity_and_soft_clamp_bounds_scales():
    flow = KnfFlow(12, 10, 12, 32, 3, 2.5)
    x, c = torch.randn(64, 12), torch.randn(64, 10)
    z, logdet = flow(x, c)
    assert torch.allclose(logdet, torch.zeros(64))
    assert torch.allclose(torch.sort(z, dim=1).values, torch.sort(x, dim=1).values)  # permutations only
    block = random_flow(std=3.0).couplings[0]
    s, _ = block._st(block.net1, torch.randn(64, 6), torch.randn(64, 10))
    assert s.abs().max() < 2.5


def test_nll_is_the_standard_normal_log_density_for_the_identity():
    flow = KnfFlow(12, 10, 2, 8, 1, 2.5)
    x = torch.randn(16, 12)
    expected = -torch.distributions.Normal(0.0, 1.0).log_prob(x).sum(-1)
    assert torch.allclose(flow.nll(x, torch.zeros(16, 10)), expected, atol=1e-5)


# ---- normaliser and condition -----------------------------------------------------------------
def test_normaliser_maps_limits_to_unit_box(spec):
    norm = Normalizer.from_dataset(spec, {"mean": [0.3, 0.0, 0.8], "std": [0.25, 0.3, 0.3]})
    lo, hi = torch.tensor(spec.ref_low), torch.tensor(spec.ref_high)
    ones = torch.ones(9, dtype=torch.float64)
    assert torch.allclose(norm.x_from_q(lo), -ones, atol=1e-12)
    assert torch.allclose(norm.x_from_q(hi), ones, atol=1e-12)
    q = uniform_q(spec, 100)
    assert torch.allclose(norm.q_from_x(norm.x_from_q(q)), q, atol=1e-12)
    assert Normalizer.from_dict(norm.to_dict()) == norm


def test_condition_is_continuous_and_sign_invariant(spec, chain):
    norm = Normalizer.from_dataset(spec, {"mean": [0.3, 0.0, 0.8], "std": [0.25, 0.3, 0.3]})
    pose = chain.pose(uniform_q(spec, 200))
    flipped = torch.cat((pose[:, :3], -pose[:, 3:]), dim=1)
    assert torch.allclose(norm.condition(pose), norm.condition(flipped), atol=1e-12)
    # Across w = 0, where the canonical quaternion jumps: two rotations 0.002 rad apart.
    axis_angle = torch.tensor([[math.pi - 1e-3, 0.0, 0.0], [math.pi + 1e-3, 0.0, 0.0]], dtype=torch.float64)
    quats = torch.stack([torch.cat((torch.cos(a[:1] / 2), torch.sin(a[:1] / 2), a[1:])) for a in axis_angle])
    canon = canonical_quat(quats)
    assert (canon[0] - canon[1]).norm() > 1.9  # the quaternion encoding is discontinuous here…
    poses = torch.cat((torch.zeros(2, 3, dtype=torch.float64), canon), dim=1)
    cond = norm.condition(poses)
    assert (cond[0] - cond[1]).norm() < 1e-2  # …the condition is not


def test_check_poses_refuses_bad_arrays():
    good = np.array([[0.3, 0.0, 0.8, 1.0, 0.0, 0.0, 0.0]])
    assert check_poses(good).shape == (1, 7)
    with pytest.raises(PakeError, match=r"expected an \(M, 7\) array.*shape \(1, 6\)"):
        check_poses(good[:, :6])
    with pytest.raises(PakeError, match=r"shape \(7,\)"):
        check_poses(good[0])
    with pytest.raises(PakeError, match="row 1 has a non-unit quaternion"):
        check_poses(np.array([good[0], [0.3, 0.0, 0.8, 1.0, 0.5, 0.0, 0.0]]))
    with pytest.raises(PakeError, match="row 0 is not finite"):
        check_poses(np.array([[np.nan, 0.0, 0.8, 1.0, 0.0, 0.0, 0.0]]))


def test_latent_draws():
    g = torch.Generator().manual_seed(0)
    assert torch.equal(draw_latent("zero", (4, 12), None, g), torch.zeros(4, 12))
    t = draw_latent("tanh", (20_000, 12), None, g)
    assert t.abs().max() < 0.7  # 0.7·tanh(a) (paper Eq. 1) never leaves (−0.7, 0.7)
    gauss = draw_latent("gaussian", (20_000, 12), None, g)
    assert abs(float(gauss.std()) - 0.75) < 0.01
    with pytest.raises(PakeError, match="latent 'laplace'"):
        draw_latent("laplace", (1, 12), None, g)


# ---- refinement ---------------------------------------------------------------------------------
def test_pose_jacobian_matches_autodiff_and_finite_differences(spec, chain):
    q = uniform_q(spec, 32)
    p, r, jac = pose_jacobian(chain, q)
    p_ad, r_ad, jac_ad = pose_jacobian_autodiff(chain, q)  # forward-mode AD through our FK
    assert torch.allclose(jac, jac_ad, atol=1e-12) and torch.allclose(p, p_ad) and torch.allclose(r, r_ad)
    eps = 1e-6
    for j in range(9):
        dq = torch.zeros_like(q)
        dq[:, j] = eps
        (p1, r1), (p0, r0) = chain.pos_rot(q + dq), chain.pos_rot(q - dq)
        assert torch.allclose((p1 - p0) / (2 * eps), jac[:, :3, j], atol=1e-7)
        w = ((r1 - r0) / (2 * eps)) @ r.transpose(-1, -2)  # [ω]×
        assert torch.allclose(torch.stack((w[:, 2, 1], w[:, 0, 2], w[:, 1, 0]), -1), jac[:, 3:, j], atol=1e-7)


def test_refinement_converges_within_limits_and_keeps_diversity(spec, chain):
    lo, hi = torch.tensor(spec.ref_low), torch.tensor(spec.ref_high)
    q_true = uniform_q(spec, 400, seed=1)
    p_t, r_t = chain.pos_rot(q_true)
    g = torch.Generator().manual_seed(2)
    start = (q_true + 0.05 * (hi - lo) * torch.randn(q_true.shape, generator=g, dtype=torch.float64)).clamp(lo, hi)
    out = refine(chain, start, p_t, r_t, lo, hi, steps=3)
    assert bool(((out >= lo) & (out <= hi)).all())
    p, r = chain.pos_rot(out)
    pos_err = (p - p_t).norm(dim=-1)
    assert float(pos_err.median()) < 1e-6 and float(torch.quantile(pos_err, 0.9)) < 5e-3
    # A minimum-norm correction: shorter than the way back to the reference the target came from.
    half = 0.5 * (hi - lo)
    moved, back = ((out - start) / half).norm(dim=-1), ((start - q_true) / half).norm(dim=-1)
    assert float((moved < back).double().mean()) > 0.8

    # Diversity: two different starting references for the same pose stay different after refinement.
    a, b = refine(chain, start[:1].repeat(2, 1) + torch.tensor([[0.0] * 9, [0.02, 0.1, -0.1] + [0.0] * 6],
                  dtype=torch.float64), p_t[:1].repeat(2, 1), r_t[:1].repeat(2, 1, 1), lo, hi, steps=3)  # fmt: skip
    assert (a[:3] - b[:3]).norm() > 0.05


def test_refinement_never_makes_a_reference_worse(spec, chain):
    lo, hi = torch.tensor(spec.ref_low), torch.tensor(spec.ref_high)
    p_t, r_t = chain.pos_rot(uniform_q(spec, 500, seed=4))
    start = uniform_q(spec, 500, seed=5)  # unrelated references: errors of tens of cm, far from linear
    out = refine(chain, start, p_t, r_t, lo, hi, steps=3)
    before = (chain.pos_rot(start)[0] - p_t).norm(dim=-1)
    after = (chain.pos_rot(out)[0] - p_t).norm(dim=-1)

    def weighted(q: torch.Tensor) -> torch.Tensor:  # the error refine() minimises
        p, r = chain.pos_rot(q)
        return torch.cat((p_t - p, ROT_LENGTH * rotation_error(r, r_t)), dim=-1).norm(dim=-1)

    assert bool((weighted(out) <= weighted(start) + 1e-12).all())
    assert float(after.median()) < float(before.median())


def test_refinement_pins_joints_at_their_limits(spec, chain):
    lo, hi = torch.tensor(spec.ref_low), torch.tensor(spec.ref_high)
    q_true = uniform_q(spec, 200, seed=3)
    q_true[:, 0] = lo[0]  # targets reached with the torso at its lowest height
    p_t, r_t = chain.pos_rot(q_true)
    start = q_true.clone()
    start[:, 3:] += 0.05
    out = refine(chain, start.clamp(lo, hi), p_t, r_t, lo, hi, steps=5)
    assert bool(((out >= lo) & (out <= hi)).all())
    assert float((chain.pos_rot(out)[0] - p_t).norm(dim=-1).median()) < 1e-4
