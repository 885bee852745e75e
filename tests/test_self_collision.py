"""The arm–body collision check (pake.kinematics.self_collision) against PyBullet's exact GJK on
the same URDF and link pairs, its building blocks (collision shapes, link frames, sphere covers)
and the rejection sampling that gen-dataset builds on it."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pybullet as p
import pytest
import torch
from helpers import SPEC, URDF, make_dataset

from pake.dataset.sampling import chunk_seed, sample_accepted, sample_uniform
from pake.errors import PakeError
from pake.kinematics.link_frames import LinkFrames
from pake.kinematics.self_collision import ArmBodyCollision
from pake.kinematics.sphere_cover import cover
from pake.robot import load_spec
from pake.robot.collision_shapes import load_collision_shapes
from pake.sim.bullet_robot import LOAD_FLAGS

N_POSTURES = 300  # uniform arm postures compared with PyBullet (20 000 agree to 99.8 %)
MIN_AGREEMENT = 0.99
FOLDED = (0.0, 1.4, -0.1, 0.3, 0.0, 0.0)  # upper arm up, forearm and gripper down into the trunk's front


@pytest.fixture(scope="module")
def spec():
    return load_spec()


@pytest.fixture(scope="module")
def checker(spec) -> ArmBodyCollision:
    return ArmBodyCollision.from_spec(spec)


class Bullet:
    """The robot in PyBullet (fixed base, legs at nominal) with self-collision on, to query."""

    def __init__(self, spec):
        self.spec = spec
        self.cid = p.connect(p.DIRECT)
        flags = LOAD_FLAGS | p.URDF_USE_SELF_COLLISION
        self.body = p.loadURDF(str(spec.urdf_path), useFixedBase=True, flags=flags, physicsClientId=self.cid)
        self.joints, self.links = {}, {p.getBodyInfo(self.body, physicsClientId=self.cid)[0].decode(): -1}
        for i in range(p.getNumJoints(self.body, physicsClientId=self.cid)):
            info = p.getJointInfo(self.body, i, physicsClientId=self.cid)
            self.joints[info[1].decode()], self.links[info[12].decode()] = i, i
        self.set(spec.legs, spec.nominal_legs)
        self.pairs = [(self.links[a], self.links[b]) for a in spec.self_collision_arm for b in spec.self_collision_body]

    def set(self, names, values) -> None:
        for name, v in zip(names, values):
            p.resetJointState(self.body, self.joints[name], float(v), physicsClientId=self.cid)

    def collides(self, q_arm: np.ndarray) -> np.ndarray:
        out = np.zeros(len(q_arm), dtype=bool)
        for k, q in enumerate(q_arm):
            self.set(self.spec.ref_arm_joints, q)
            out[k] = any(
                pt[8] < 0
                for a, b in self.pairs
                for pt in p.getClosestPoints(
                    self.body, self.body, 0.0, linkIndexA=a, linkIndexB=b, physicsClientId=self.cid
                )
            )
        return out

    def close(self) -> None:
        p.disconnect(self.cid)


@pytest.fixture(scope="module")
def bullet(spec):
    sim = Bullet(spec)
    yield sim
    sim.close()


def uniform_arm(spec, n: int, seed: int) -> np.ndarray:
    low, high = spec.ref_low[3:], spec.ref_high[3:]
    return low + (high - low) * np.random.default_rng(seed).random((n, len(low)))


# ---- against PyBullet ------------------------------------------------------------------------
def test_agrees_with_pybullet_on_uniform_postures(spec, checker, bullet):
    q = uniform_arm(spec, N_POSTURES, seed=3)
    ours, theirs = checker.check(q), bullet.collides(q)
    assert ours.dtype == bool and ours.shape == (N_POSTURES,)
    assert theirs.any() and not theirs.all()  # a few percent of uniform postures collide
    assert np.mean(ours == theirs) >= MIN_AGREEMENT, f"{np.sum(ours != theirs)} of {N_POSTURES} disagree"


def test_nominal_arm_is_clear_and_a_folded_arm_collides(spec, checker, bullet):
    q = np.array([spec.nominal_arm, FOLDED])
    assert bullet.collides(q).tolist() == [False, True]
    hit, depth = checker.check(q, depth=True)
    assert hit.tolist() == [False, True]
    assert depth[0] == 0.0 and 0.03 < depth[1] < 0.1  # PyBullet: 58 mm deep (gripperMover in the trunk)


def test_link_frames_match_pybullet(spec, bullet):
    links = list(spec.self_collision_arm)
    frames = LinkFrames(spec.urdf, spec.base_link, links, spec.ref_arm_joints, "the arm joints")
    q = uniform_arm(spec, 5, seed=4)
    fk = frames.forward(torch.tensor(q))
    for k in range(len(q)):
        bullet.set(spec.ref_arm_joints, q[k])
        for link in links:
            state = p.getLinkState(
                bullet.body, bullet.links[link], computeForwardKinematics=True, physicsClientId=bullet.cid
            )
            rot, pos = fk[frames.frame[link]]
            t = np.eye(4)
            t[:3, :3] = [[float(e[k]) if torch.is_tensor(e) else e for e in row] for row in rot]
            t[:3, 3] = [float(e[k]) if torch.is_tensor(e) else e for e in pos]
            t = t @ frames.offset[link]
            expected = np.array(p.getMatrixFromQuaternion(state[5], physicsClientId=bullet.cid)).reshape(3, 3)
            assert np.allclose(t[:3, 3], state[4], atol=1e-7) and np.allclose(t[:3, :3], expected, atol=1e-7)


# ---- the checker's interface -------------------------------------------------------------------
def test_torch_and_numpy_in_and_the_torso_plays_no_part(spec, checker):
    q = uniform_arm(spec, 200, seed=5)
    as_numpy = checker.check(q)
    as_torch = checker.check(torch.tensor(q, dtype=torch.float32))
    assert isinstance(as_torch, torch.Tensor) and np.array_equal(as_torch.numpy(), as_numpy)
    torso = np.random.default_rng(6).uniform(spec.ref_low[:3], spec.ref_high[:3], (200, 3))
    assert np.array_equal(checker.check_reference(np.hstack([torso, q])), as_numpy)
    assert not checker.check(q[:0]).any()


def test_depth_is_positive_exactly_where_it_collides(spec, checker):
    q = uniform_arm(spec, 2000, seed=7)
    hit, depth = checker.check(q, depth=True)
    assert np.array_equal(hit, depth > 0) and hit.any()
    assert np.array_equal(checker.check(q), hit)  # the shortcut of sure hits decides the same


def test_bad_shape_is_a_one_line_error(checker):
    with pytest.raises(PakeError, match=r"arm postures must be \(N, 6\), got \(4, 5\)"):
        checker.check(np.zeros((4, 5)))


def test_a_mesh_on_a_checked_link_is_refused(tmp_path):
    urdf = URDF.read_text()
    start = urdf.index("<collision>", urdf.index('<link name="gripperMover">'))
    end = urdf.index("</collision>", start)
    (tmp_path / URDF.name).write_text(
        urdf[:start] + '<collision><geometry><mesh filename="g.stl"/></geometry>' + urdf[end:]
    )
    shutil.copy(SPEC, tmp_path / SPEC.name)
    with pytest.raises(PakeError, match="link 'gripperMover' has a 'mesh' collision"):
        ArmBodyCollision.from_spec(load_spec(tmp_path / SPEC.name))


def test_a_spec_without_self_collision_lists_is_refused_by_gen_dataset(tmp_path):
    toml = SPEC.read_text()
    start = toml.index("[self_collision]")
    (tmp_path / SPEC.name).write_text(toml[:start] + toml[toml.index("\n[", start + 1) + 1 :])
    shutil.copy(URDF, tmp_path / URDF.name)
    with pytest.raises(PakeError, match=r"needs collision shapes on both \[self_collision\] lists"):
        make_dataset(tmp_path / "store", f"robot={tmp_path / SPEC.name}")
    assert make_dataset(tmp_path / "store", f"robot={tmp_path / SPEC.name}", "reject_self_collision=false")


# ---- building blocks ---------------------------------------------------------------------------
def test_collision_shapes_read_the_urdf_primitives():
    shapes = load_collision_shapes(URDF)
    (trunk,) = shapes["trunk"]
    assert trunk.kind == "box" and len(trunk.dims) == 3 and trunk.primitive
    assert all(s.kind == "cylinder" and len(s.dims) == 2 for s in shapes["link02"])
    assert shapes["link01"] == ()


def test_collision_shape_errors_name_file_and_link(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text(
        '<robot name="r"><link name="a"><collision><geometry><box size="1 2"/></geometry></collision></link></robot>'
    )
    with pytest.raises(PakeError, match=f"{bad}: box size of collision of link 'a'"):
        load_collision_shapes(bad)
    bad.write_text(
        '<robot name="r"><link name="a"><collision><geometry><sphere radius="-1"/></geometry></collision></link></robot>'
    )
    with pytest.raises(PakeError, match="positive finite dimensions"):
        load_collision_shapes(bad)


@pytest.mark.parametrize(
    ("kind", "dims"), [("box", (0.1, 0.082, 0.065)), ("cylinder", (0.0325, 0.051)), ("cylinder", (0.0225, 0.235))]
)
def test_sphere_cover_is_within_its_tolerance(kind, dims):
    c = cover(kind, dims, 0.02, 0.015)
    rng = np.random.default_rng(8)
    pts = rng.uniform(-0.15, 0.15, (20_000, 3))
    if kind == "box":
        outside = np.linalg.norm(np.maximum(np.abs(pts) - 0.5 * np.asarray(dims), 0.0), axis=1)
        inside_depth = np.min(0.5 * np.asarray(dims) - np.abs(pts), axis=1)
    else:
        radial, axial = np.hypot(pts[:, 0], pts[:, 1]) - dims[0], np.abs(pts[:, 2]) - 0.5 * dims[1]
        outside = np.hypot(np.maximum(radial, 0), np.maximum(axial, 0))
        inside_depth = np.minimum(-radial, -axial)
    covered = (np.linalg.norm(pts[:, None] - c.centres[None], axis=-1) < c.radii).any(axis=1)
    assert not covered[outside > c.tolerance + 1e-9].any()  # nothing beyond the shape's tolerance
    assert covered[inside_depth > c.tolerance + 1e-9].all()  # everything deeper than it inside
    assert 0 < c.tolerance < 0.01


# ---- rejection sampling ------------------------------------------------------------------------
def test_rejection_sampling_refills_deterministically():
    low, high = torch.zeros(2), torch.ones(2)

    def reject(q: torch.Tensor) -> torch.Tensor:
        return q[:, 0] < 0.3

    q, checked, rejected = sample_accepted(low, high, 1000, 0, 2, 1, reject)
    again, *_ = sample_accepted(low, high, 1000, 0, 2, 1, reject)
    assert q.shape == (1000, 2) and torch.equal(q, again) and not reject(q).any()
    first = sample_uniform(low, high, 1000, chunk_seed(0, 2, 1))
    assert torch.equal(q[: 1000 - int(reject(first).sum())], first[~reject(first)])  # the kept draws come first
    assert checked > 1000 and math.isclose(rejected / checked, 0.3, abs_tol=0.05)
    none, checked, rejected = sample_accepted(low, high, 1000, 0, 2, 1, lambda q: torch.zeros(len(q), dtype=torch.bool))
    assert torch.equal(none, first) and (checked, rejected) == (1000, 0)


def test_rejecting_everything_is_an_error():
    with pytest.raises(PakeError, match="shard 0 chunk 3 still lacks 10 of 10 rows"):
        sample_accepted(torch.zeros(1), torch.ones(1), 10, 0, 0, 3, lambda q: torch.ones(len(q), dtype=torch.bool))
