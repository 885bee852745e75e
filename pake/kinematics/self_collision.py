"""Does the arm pass through the body? A batched check over arm postures, for whole datasets.

Everything is in the base-link frame. The body links (``spec.self_collision_body``: trunk,
hips, thighs) stand still there, with the legs at the spec's nominal angles; the arm links
(``spec.self_collision_arm``) move with the arm joints only, so the torso part of a partial
reference plays no part. Every (arm link, body link) pair of the two lists is checked, and only
those. Shapes are the URDF's collision primitives (box, cylinder, sphere).

An (arm primitive, body primitive) pair is decided exactly where a sphere around the arm
primitive misses the body primitive or the largest sphere inside it touches it; the rest by the
arm primitive's sphere cover, within ± ``tolerance`` of the primitive
(:mod:`pake.kinematics.sphere_cover`). A sphere meets a body box, cylinder or sphere exactly
when the primitive's distance to the sphere's centre is below its radius. The levels, each run
only on what the one before left open:

1. each arm primitive's bounding sphere vs the box around the whole body (all N rows; 11 % of
   uniform Aliengo + Z1 arm postures pass it, 5 % collide),
2. that bounding sphere vs each body primitive, and the primitive's inscribed sphere (a hit
   there is a sure collision, and its row is done),
3. the arm primitive's spheres vs the body primitive.
"""

from __future__ import annotations

import numpy as np
import torch

from pake.errors import PakeError
from pake.kinematics.fk import Entry
from pake.kinematics.link_frames import Frame, LinkFrames, link_pose, transform
from pake.kinematics.sphere_cover import cover
from pake.robot.collision_shapes import CollisionShape, load_collision_shapes
from pake.robot.spec import TORSO_REF_NAMES, RobotSpec

# Sphere covers of the arm primitives: radius ≤ 20 mm, centres ≤ 15 mm apart (275 spheres on
# the Z1), within ± 5.1 mm of its cylinders and ± 7.3 mm at the gripper boxes' corners (less on
# faces). On 20 000 uniform arm postures the check agrees with PyBullet's exact GJK on 99.78 %
# (tests/test_self_collision.py checks ≥ 99 % on 300).
MAX_SPHERE_RADIUS = 0.020  # [m]
SPHERE_SPACING = 0.015  # [m]
BOX, CYLINDER, SPHERE = "box", "cylinder", "sphere"
KINDS = (BOX, CYLINDER, SPHERE)
Vec = list[torch.Tensor]
Mat = list[list[torch.Tensor]]


def _shapes(table: dict[str, tuple[CollisionShape, ...]], links: tuple[str, ...], spec: RobotSpec):
    shapes = [s for link in links for s in table.get(link, ())]
    for s in shapes:
        if not s.primitive:
            raise PakeError(
                f"{spec.urdf_path}: link {s.link!r} has a {s.kind!r} collision; the arm–body check needs "
                "box, cylinder or sphere primitives"
            )
    return shapes


def _half(shape: CollisionShape) -> np.ndarray:
    """What :func:`_outside` subtracts: a box's half extents, a cylinder's (radius, half length)
    and a sphere's radius, padded to three."""
    d = shape.dims
    if shape.kind == BOX:
        return 0.5 * np.asarray(d, dtype=np.float64)
    if shape.kind == CYLINDER:
        return np.array([d[0], 0.5 * d[1], 0.0])
    return np.array([d[0], 0.0, 0.0])


def _inscribed(shape: CollisionShape) -> float:
    """Radius of the largest sphere about the primitive's origin that lies inside it."""
    d = shape.dims
    if shape.kind == BOX:
        return 0.5 * min(d)
    if shape.kind == CYLINDER:
        return min(d[0], 0.5 * d[1])
    return d[0]


def _extent(rot: np.ndarray, shape: CollisionShape) -> np.ndarray:
    """Half extents, in the base frame, of the axis-aligned box around a placed primitive."""
    d = shape.dims
    if shape.kind == BOX:
        return np.abs(rot) @ (0.5 * np.asarray(d))
    if shape.kind == CYLINDER:
        axis = rot[:, 2]
        return np.abs(axis) * 0.5 * d[1] + d[0] * np.sqrt(np.clip(1.0 - axis**2, 0.0, 1.0))
    return np.full(3, d[0])


def _columns(values: np.ndarray) -> list[torch.Tensor]:
    """(n, k) numbers → k float32 tensors of n: the per-primitive tables, one per coordinate."""
    return [torch.tensor(values[:, i], dtype=torch.float32) for i in range(values.shape[1])]


class ArmBodyCollision:
    """``check(q_arm)`` → (N,) bool: at these arm joint angles the arm intersects the body."""

    def __init__(self, spec: RobotSpec, max_sphere_radius: float = MAX_SPHERE_RADIUS, spacing: float = SPHERE_SPACING):
        self.spec = spec
        self.arm_joints = spec.ref_arm_joints
        table = load_collision_shapes(spec.urdf_path)
        arm, body = _shapes(table, spec.self_collision_arm, spec), _shapes(table, spec.self_collision_body, spec)
        if not arm or not body:
            raise PakeError(
                f"{spec.path}: the arm–body check needs collision shapes on both [self_collision] lists "
                f"(arm links: {len(arm)} shapes, body links: {len(body)} shapes)"
            )
        self._build_body(body)
        self._build_arm(arm, max_sphere_radius, spacing)

    @classmethod
    def from_spec(cls, spec: RobotSpec) -> ArmBodyCollision:
        return cls(spec)

    # ---- construction ------------------------------------------------------------------------
    def _build_body(self, shapes: list[CollisionShape]) -> None:
        spec = self.spec
        shapes = sorted(shapes, key=lambda s: KINDS.index(s.kind))  # one slice per kind: no per-point branching
        nominal = dict(zip(spec.legs, map(float, spec.nominal_legs)))
        poses = [
            link_pose(spec.urdf, spec.base_link, s.link, nominal, "the spec's leg joints") @ transform(s.rpy, s.xyz)
            for s in shapes
        ]
        rot = np.stack([t[:3, :3] for t in poses])  # (P, 3, 3) primitive → base
        pos = np.stack([t[:3, 3] for t in poses])
        extent = np.stack([_extent(t[:3, :3], s) for t, s in zip(poses, shapes)])
        kinds = [s.kind for s in shapes]
        self.body_links = tuple(s.link for s in shapes)
        self._body_rot = [_columns(rot[:, i, :]) for i in range(3)]  # [i][j]: (P,) entries R_ij
        self._body_pos = _columns(pos)
        self._body_half = _columns(np.stack([_half(s) for s in shapes]))
        self._body_kind = torch.tensor([KINDS.index(k) for k in kinds])
        self._kind_slices = [
            (k, slice(kinds.index(kind), len(kinds) - kinds[::-1].index(kind)))
            for k, kind in enumerate(KINDS)
            if kind in kinds
        ]
        self._lo = torch.tensor((pos - extent).min(axis=0), dtype=torch.float32)[:, None, None]
        self._hi = torch.tensor((pos + extent).max(axis=0), dtype=torch.float32)[:, None, None]

    def _build_arm(self, shapes: list[CollisionShape], max_radius: float, spacing: float) -> None:
        spec = self.spec
        what = f"the partial reference's arm joints {list(self.arm_joints)}"
        self.frames = LinkFrames(spec.urdf, spec.base_link, [s.link for s in shapes], self.arm_joints, what)
        covers = [cover(s.kind, s.dims, max_radius, spacing) for s in shapes]
        k = max(len(c) for c in covers)
        n = len(shapes)
        pos, bound = np.zeros((n, 3)), np.zeros(n)
        sphere_c, sphere_r = np.zeros((n, k, 3)), np.zeros((n, k))
        for i, (s, c) in enumerate(zip(shapes, covers)):
            t = self.frames.offset[s.link] @ transform(s.rpy, s.xyz)  # primitive → its link's frame
            pos[i] = t[:3, 3]
            bound[i] = np.max(np.linalg.norm(c.centres, axis=1) + c.radii)
            pad = np.arange(k) % len(c)  # padded with repeats: harmless duplicates
            sphere_c[i], sphere_r[i] = c.centres[pad] @ t[:3, :3].T + t[:3, 3], c.radii[pad]
        self.arm_links = tuple(s.link for s in shapes)
        self.tolerance = max(c.tolerance for c in covers)
        self.n_spheres = sum(len(c) for c in covers)
        frame_of = [self.frames.frame[s.link] for s in shapes]
        self._frames_used = sorted(set(frame_of))
        self._frame_slot = torch.tensor([self._frames_used.index(f) for f in frame_of])
        self._arm_frame = frame_of
        self._arm_pos = pos.tolist()  # primitive origin (= bounding-sphere centre) in its frame
        self._arm_bound = bound.tolist()
        self._bound_sq = torch.tensor(bound**2, dtype=torch.float32)
        self._inner_sq = torch.tensor([_inscribed(s) ** 2 for s in shapes], dtype=torch.float32)
        self._sphere_c = [torch.tensor(sphere_c[..., j], dtype=torch.float32) for j in range(3)]  # (S, K) each
        self._sphere_r = torch.tensor(sphere_r, dtype=torch.float32)
        self._sphere_r_sq = self._sphere_r.square()

    # ---- the check ----------------------------------------------------------------------------
    def check(self, q_arm, depth: bool = False):
        """(N, n_arm) arm joint angles (torch or NumPy, ``spec.ref_arm_joints`` order) → (N,) bool;
        with ``depth`` also how deep [m] the deepest sphere reaches into a body primitive (0 where
        clear): the penetration depth, within the cover's tolerance where a shell sphere is deepest."""
        as_numpy = isinstance(q_arm, np.ndarray)
        q = torch.as_tensor(q_arm)
        if q.ndim != 2 or q.shape[1] != len(self.arm_joints):
            raise PakeError(f"arm postures must be (N, {len(self.arm_joints)}), got {tuple(q.shape)}")
        with torch.no_grad():
            hit, pen = self._check(q.to(torch.float32), depth)
        if as_numpy:
            hit_np, pen_np = hit.numpy(), pen.numpy()
            return (hit_np, pen_np) if depth else hit_np
        return (hit, pen) if depth else hit

    def check_reference(self, q_ref, depth: bool = False):
        """The same for (N, ref_dim) partial references; their torso columns play no part."""
        return self.check(q_ref[:, len(TORSO_REF_NAMES) :], depth)

    def _check(self, q: torch.Tensor, depth: bool) -> tuple[torch.Tensor, torch.Tensor]:
        n = q.shape[0]
        hit, pen = torch.zeros(n, dtype=torch.bool), torch.zeros(n)
        frames = self.frames.forward(q)
        row, shape, centre = self._near_body(frames, q)
        if len(row) == 0:
            return hit, pen
        # Level 2: the bounding sphere vs each body primitive (M candidates × P primitives), in
        # the primitive's frame; the inscribed sphere touching it is a sure hit.
        c = [ci[:, None] - p for ci, p in zip(centre, self._body_pos)]
        r = self._body_rot
        local = [c[0] * r[0][k] + c[1] * r[1][k] + c[2] * r[2][k] for k in range(3)]
        dist_sq = torch.cat(
            [
                _outside_sq(_outside([x[:, sl] for x in local], kind, [h[sl] for h in self._body_half]))
                for kind, sl in self._kind_slices
            ],
            dim=1,
        )
        near = dist_sq < self._bound_sq[shape][:, None]
        if not depth:
            sure = dist_sq.amin(dim=1) < self._inner_sq[shape]
            hit.index_fill_(0, row[sure], True)
            near &= ~hit[row][:, None]
        pair, prim = torch.nonzero(near, as_tuple=True)
        if len(pair) == 0:
            return hit, pen
        row, shape = row[pair], shape[pair]
        # Level 3: the arm primitive's spheres vs the body primitive, in the body primitive's frame:
        # x ↦ A·x + a maps the arm frame there, with A = R_body^T R_arm and a = R_body^T (p_arm − p_body).
        a_rot, a_off = self._to_body(frames, row, shape, prim, n)
        kind_of = self._body_kind[prim]
        for kind, _ in self._kind_slices:  # one pass per kind of body primitive: no branching per point
            (sel,) = torch.nonzero(kind_of == kind, as_tuple=True)
            t_row, t_shape, t_prim = row[sel], shape[sel], prim[sel]
            rot, off = [[e[sel] for e in line] for line in a_rot], [e[sel] for e in a_off]
            x = _apply(rot, off, [c.index_select(0, t_shape) for c in self._sphere_c])
            d = _outside(x, kind, [h[t_prim][:, None] for h in self._body_half])
            gap = (_outside_sq(d) - self._sphere_r_sq.index_select(0, t_shape)).amin(dim=1)
            hit.index_fill_(0, t_row[gap < 0], True)
            if depth:
                deepest = (self._sphere_r.index_select(0, t_shape) - _signed(d)).amax(dim=1).clamp_(min=0.0)
                pen.scatter_reduce_(0, t_row, deepest, reduce="amax")
        return hit, pen

    def _near_body(self, frames: list[Frame], q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, Vec]:
        """Level 1: (row, arm primitive, its centre in the base frame) wherever the primitive's
        bounding sphere reaches into the box around the whole body."""
        n = q.shape[0]
        centre = torch.empty((3, len(self._arm_frame), n))
        gap_sq = torch.empty((len(self._arm_frame), n))
        for s, (f, b) in enumerate(zip(self._arm_frame, self._arm_pos)):
            rot, pos = frames[f]
            for i in range(3):  # centre = p + R·b, written in place
                c = centre[i, s]
                _assign(c, pos[i])
                for j in range(3):
                    if b[j] != 0.0:
                        _accumulate(c, rot[i][j], b[j])
        gap = (centre - centre.clamp(self._lo, self._hi)).square_()
        torch.sum(gap, dim=0, out=gap_sq)
        shape, row = torch.nonzero(gap_sq < self._bound_sq[:, None], as_tuple=True)
        flat = shape * n + row
        return row, shape, [centre[i].view(-1)[flat] for i in range(3)]

    def _to_body(
        self, frames: list[Frame], row: torch.Tensor, shape: torch.Tensor, prim: torch.Tensor, n: int
    ) -> tuple[Mat, Vec]:
        """A = R_body^T R_arm and a = R_body^T (p_arm − p_body), (T,) entries, for each triple
        (row, arm primitive, body primitive): the map from the arm frame to the body primitive's."""
        slot = self._frame_slot[shape][None]
        used = [frames[f] for f in self._frames_used]

        def pick(entries: list[Entry]) -> torch.Tensor:
            """Each triple's entry from the frame of its arm primitive."""
            at_rows = [e[row] if isinstance(e, torch.Tensor) else torch.full(row.shape, e) for e in entries]
            return torch.stack(at_rows).gather(0, slot)[0]

        rot = [[pick([fr[0][i][j] for fr in used]) for j in range(3)] for i in range(3)]
        off = [pick([fr[1][i] for fr in used]) - p[prim] for i, p in enumerate(self._body_pos)]
        br = [[e[prim] for e in line] for line in self._body_rot]
        a_rot = [
            [br[0][i] * rot[0][j] + br[1][i] * rot[1][j] + br[2][i] * rot[2][j] for j in range(3)] for i in range(3)
        ]
        a_off = [br[0][i] * off[0] + br[1][i] * off[1] + br[2][i] * off[2] for i in range(3)]
        return a_rot, a_off


def _outside(x: Vec, kind: int, half: Vec) -> Vec:
    """Outside distances of points ``x`` (in a body primitive's frame) from the primitive, one per
    direction that bounds it: the squared sum of their positive parts is the squared distance,
    their largest the signed distance inside. A box: |x_i| − half_i; a cylinder along z:
    √(x² + y²) − r and |z| − h; a sphere: ‖x‖ − r."""
    if kind == KINDS.index(BOX):
        return [x[i].abs().sub_(half[i]) for i in range(3)]
    if kind == KINDS.index(CYLINDER):
        return [(x[0] * x[0]).addcmul_(x[1], x[1]).sqrt_().sub_(half[0]), x[2].abs().sub_(half[1])]
    return [(x[0] * x[0]).addcmul_(x[1], x[1]).addcmul_(x[2], x[2]).sqrt_().sub_(half[0])]


def _outside_sq(d: Vec) -> torch.Tensor:
    """Squared distance from the outside distances (0 inside)."""
    out = d[0].clamp(min=0.0).square_()
    for e in d[1:]:
        out.add_(e.clamp(min=0.0).square_())
    return out


def _signed(d: Vec) -> torch.Tensor:
    inside = d[0]
    for e in d[1:]:
        inside = torch.maximum(inside, e)
    return _outside_sq(d).sqrt_().add_(inside.clamp(max=0.0))


def _apply(a_rot: Mat, a_off: Vec, c: Vec) -> Vec:
    """A·c + a for (T,) entries of A, a and (T, K) coordinates c."""
    out = []
    for k in range(3):
        x = torch.addcmul(a_off[k][:, None], a_rot[k][0][:, None], c[0])
        out.append(x.addcmul_(a_rot[k][1][:, None], c[1]).addcmul_(a_rot[k][2][:, None], c[2]))
    return out


def _assign(out: torch.Tensor, e: Entry) -> None:
    if isinstance(e, torch.Tensor):
        out.copy_(e)
    else:
        out.fill_(e)


def _accumulate(out: torch.Tensor, e: Entry, scale: float) -> None:
    """out += e·scale for a frame entry (a folded 0 adds nothing)."""
    if isinstance(e, torch.Tensor):
        out.add_(e, alpha=scale)
    elif e != 0.0:
        out.add_(e * scale)
