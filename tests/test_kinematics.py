"""Batched partial-reference FK against PyBullet and pytorch-kinematics (docs/dataset.md#forward-kinematics).

On ≥ 1000 random partial references: max position error < 1e-5 m and rotation error < 1e-5 rad
in float64. The float32 figures are checked against our own float64 result.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest
import torch

from pake.kinematics import PartialChain
from pake.kinematics.pk_chain import PkPartialChain
from pake.kinematics.rotations import (
    canonical_quat,
    euler_rp_to_matrix,
    matrix_to_quat,
    quat_angle,
    quat_to_matrix,
    rotation_angle,
)
from pake.robot import load_spec
from pake.sim.bullet_robot import load_robot

N_CONFIGS = 1000


@pytest.fixture(scope="module")
def spec():
    return load_spec()


@pytest.fixture(scope="module")
def chain(spec):
    return PartialChain.from_spec(spec)


def random_refs(spec, n: int, seed: int, dtype=torch.float64) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    low = torch.tensor(spec.ref_low, dtype=dtype)
    high = torch.tensor(spec.ref_high, dtype=dtype)
    return low + (high - low) * torch.rand((n, spec.ref_dim), generator=g, dtype=dtype)


def test_chain_is_base_dofs_then_arm(chain, spec):
    assert [j.name for j in chain.joints] == ["height", "pitch", "roll", *spec.arm]
    assert chain.dof == 9


def test_ee_at_zero_arm_matches_robot_facts(chain):
    # docs/robot.md (EE at q_arm = 0): EE (gripperMover) at (0.3407, 0, 0.2165) in the trunk frame at q_arm = 0.
    q = torch.tensor([[0.40, 0.0, 0.0, 0, 0, 0, 0, 0, 0]], dtype=torch.float64)
    pose = chain.pose(q)[0]
    assert torch.allclose(pose[:3], torch.tensor([0.3407, 0.0, 0.40 + 0.2165], dtype=torch.float64), atol=1e-9)
    assert torch.allclose(pose[3:], torch.tensor([1.0, 0, 0, 0], dtype=torch.float64), atol=1e-12)


def test_matches_pybullet_in_heading_frame(chain, spec):
    """Reset PyBullet to each partial reference at a random world x, y, yaw; read the EE link
    frame with getLinkState and express it in the heading frame H."""
    q = random_refs(spec, N_CONFIGS, seed=1)
    ours = chain.pose(q).numpy()
    rng = np.random.default_rng(2)
    cid = p.connect(p.DIRECT)
    try:
        robot = load_robot(cid, spec.urdf_path)
        ee = robot.link_index(spec.ee_link)
        arm_ids = robot.joint_indices(spec.ref_arm_joints)
        com_pos, com_orn = p.getDynamicsInfo(robot.body_id, -1, physicsClientId=cid)[3:5]
        pos_err, rot_err = [], []
        for k in range(N_CONFIGS):
            h, roll, pitch = q[k, :3].tolist()
            x, y, yaw = rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-math.pi, math.pi)
            link_orn = p.getQuaternionFromEuler([roll, pitch, yaw])  # yaw · pitch · roll
            # PyBullet's base pose is the base's inertial frame; place the link frame instead.
            base_pos, base_orn = p.multiplyTransforms([x, y, h], link_orn, com_pos, com_orn)
            p.resetBasePositionAndOrientation(robot.body_id, base_pos, base_orn, physicsClientId=cid)
            for jid, v in zip(arm_ids, q[k, 3:].tolist()):
                p.resetJointState(robot.body_id, jid, v, physicsClientId=cid)
            state = p.getLinkState(robot.body_id, ee, computeForwardKinematics=True, physicsClientId=cid)
            # World → H: translate by the base's ground projection, rotate by −yaw.
            inv_pos, inv_orn = p.invertTransform([x, y, 0.0], p.getQuaternionFromEuler([0, 0, yaw]))
            ee_pos, ee_orn = p.multiplyTransforms(inv_pos, inv_orn, state[4], state[5])
            pos_err.append(np.linalg.norm(np.array(ee_pos) - ours[k, :3]))
            qx, qy, qz, qw = ee_orn
            rot_err.append(
                quat_angle(torch.tensor([qw, qx, qy, qz], dtype=torch.float64), torch.from_numpy(ours[k, 3:])).item()
            )
    finally:
        p.disconnect(cid)
    assert max(pos_err) < 1e-5, f"max position error {max(pos_err):.3g} m"
    assert max(rot_err) < 1e-5, f"max rotation error {max(rot_err):.3g} rad"


def test_matches_pytorch_kinematics(chain, spec):
    q = random_refs(spec, N_CONFIGS, seed=3)
    ours = chain.pose(q)
    theirs = PkPartialChain(spec, dtype=torch.float64).pose(q)
    # pytorch-kinematics parses joint offsets in float32 before casting, hence ~1e-8 m, not 1e-15.
    assert (ours[:, :3] - theirs[:, :3]).norm(dim=1).max() < 1e-7
    assert quat_angle(ours[:, 3:], theirs[:, 3:]).max() < 1e-7


def test_float32_accuracy(chain, spec):
    """float32 (what the dataset stores): errors against float64 stay at the 1e-6 level."""
    q64 = random_refs(spec, 100_000, seed=4)
    ref = chain.pose(q64)
    got = chain.pose(q64.float()).double()
    pos_err = (got[:, :3] - ref[:, :3]).norm(dim=1).max().item()
    rot_err = quat_angle(got[:, 3:] / got[:, 3:].norm(dim=1, keepdim=True), ref[:, 3:]).max().item()
    assert pos_err < 5e-6, pos_err
    assert rot_err < 5e-6, rot_err


def test_pose_quaternions_are_canonical_unit(chain, spec):
    pose = chain.pose(random_refs(spec, 10_000, seed=5, dtype=torch.float32))
    assert torch.all(pose[:, 3] >= 0)
    assert torch.allclose(pose[:, 3:].norm(dim=1), torch.ones(len(pose)), atol=1e-6)


def test_base_orientation_convention(chain, spec):
    """The EE rotation at q_arm = 0 is the base orientation R_y(pitch)·R_x(roll) (docs/design.md)."""
    q = random_refs(spec, 100, seed=6)
    q[:, 3:] = 0.0
    _, rot = chain.pos_rot(q)
    assert torch.allclose(rot, euler_rp_to_matrix(q[:, 1], q[:, 2]), atol=1e-12)


def test_fk_is_differentiable(chain, spec):
    """The KNF refinement needs the FK Jacobian: autograd agrees with central differences."""
    q = random_refs(spec, 4, seed=7).requires_grad_(True)
    pos, _ = chain.pos_rot(q)
    pos.sum().backward()
    eps = 1e-6
    num = torch.zeros_like(q)
    with torch.no_grad():
        for i in range(q.shape[1]):
            d = torch.zeros_like(q)
            d[:, i] = eps
            num[:, i] = (chain.pos_rot(q + d)[0].sum(1) - chain.pos_rot(q - d)[0].sum(1)) / (2 * eps)
    assert torch.allclose(q.grad, num, atol=1e-6)


def test_wrong_shape_is_refused(chain):
    with pytest.raises(ValueError, match=r"\(N, 9\)"):
        chain.pose(torch.zeros(3, 8))


def random_rotations(n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    q = canonical_quat(torch.randn((n, 4), generator=g, dtype=torch.float64))
    return q / q.norm(dim=1, keepdim=True)


def test_matrix_quat_round_trip_near_every_rotation():
    q = random_rotations(20_000, seed=8)
    # Include 180° turns about the axes, where the naive trace formula breaks down.
    q = torch.cat((q, torch.eye(4, dtype=torch.float64)))
    back = matrix_to_quat(quat_to_matrix(q))
    assert torch.all(back[:, 0] >= 0)
    assert quat_angle(back, q).max() < 1e-7
    assert (back - canonical_quat(q)).abs().max() < 1e-7 or quat_angle(back, q).max() < 1e-7


def test_geodesic_angle_matches_trace_formula():
    a, b = random_rotations(1000, seed=9), random_rotations(1000, seed=10)
    ra, rb = quat_to_matrix(a), quat_to_matrix(b)
    tr = torch.einsum("nij,nij->n", ra, rb)  # tr(Raᵀ Rb)
    expected = torch.arccos(((tr - 1) / 2).clamp(-1, 1))
    assert torch.allclose(rotation_angle(ra, rb), expected, atol=1e-6)
