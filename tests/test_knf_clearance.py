"""Decode-time clearance (pake/knf/clearance.py): references whose arm is in the body move out
of it along the EE pose's null space, or stay exactly as they were."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pake.kinematics import PartialChain
from pake.kinematics.rotations import quat_to_matrix
from pake.kinematics.self_collision import ArmBodyCollision
from pake.knf.clearance import ClearanceConfig, clear_of_body
from pake.robot import load_spec


@pytest.fixture(scope="module")
def case():
    """400 uniform references (float64) with their own EE poses as the targets: any in-body one
    that clearance moves has a clear posture reaching exactly its pose."""
    spec = load_spec()
    low, high = (torch.tensor(v, dtype=torch.float64) for v in (spec.ref_low, spec.ref_high))
    q = low + (high - low) * torch.tensor(np.random.default_rng(3).random((400, spec.ref_dim)))
    chain, check = PartialChain.from_spec(spec), ArmBodyCollision.from_spec(spec)
    pose = chain.pose(q)
    return spec, chain, check, q, pose[:, :3], quat_to_matrix(pose[:, 3:]), low, high


def test_moved_references_are_clear_within_limits_and_keep_their_pose(case):
    spec, chain, check, q, p_t, r_t, low, high = case
    cfg = ClearanceConfig()
    out = clear_of_body(chain, check, q, p_t, r_t, low, high, cfg)
    hit_before = check.check_reference(q)
    moved = (out != q).any(-1)
    assert 10 <= int(hit_before.sum()) <= 80  # the case has in-body references to work on
    assert not moved[~hit_before].any()  # a clear reference is never touched
    assert int(moved.sum()) >= 0.5 * int(hit_before.sum())  # most of them find a clear posture
    assert not check.check_reference(out[moved]).any()
    assert ((out >= low) & (out <= high)).all()
    p, r = chain.pos_rot(out[moved])
    assert float((p - p_t[moved]).norm(dim=-1).max()) <= cfg.slack_m
    angle = torch.linalg.matrix_norm(r - r_t[moved]) / np.sqrt(2)  # ≈ rotation angle for small ones
    assert float(angle.max()) <= 2 * cfg.slack_rad


def test_an_unmoved_reference_is_the_decode_bit_for_bit_and_zero_steps_change_nothing(case):
    spec, chain, check, q, p_t, r_t, low, high = case
    out = clear_of_body(chain, check, q, p_t, r_t, low, high)
    kept = ~(out != q).any(-1)
    assert torch.equal(out[kept], q[kept])
    assert torch.equal(clear_of_body(chain, check, q, p_t, r_t, low, high, ClearanceConfig(steps=0)), q)


def test_the_system_env_decodes_with_clearance_when_configured(case, smoke_stack):
    """HLCEnvConfig.knf_clearance reaches the system env's decode (the smoke KNF, on the poses of
    the case's references, with latents wide enough that some decodes put the arm into the body):
    with it the decodes differ only where the plain one was in the body, and no moved one is."""
    from pake.knf.decode import Knf
    from pake.knf.onnx_decoder import OnnxDecoder

    spec, chain, check, q, p_t, r_t, low, high = case
    knf = Knf.load(smoke_stack.knf.id, smoke_stack.root, spec)
    poses = chain.pose(q).numpy()
    z = 1.5 * np.random.default_rng(0).standard_normal((len(q), knf.latent_dim))
    decoder = OnnxDecoder(knf)
    plain, cleared = decoder(z, poses), decoder(z, poses, clear=True)
    differs = np.any(plain != cleared, axis=1)
    assert differs.any()
    assert check.check_reference(torch.tensor(plain[differs])).all()
    assert not check.check_reference(torch.tensor(cleared[differs])).any()
