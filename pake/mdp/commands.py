"""Command sampling with a curriculum (paper Sec. III-C.2).

c_vel = (vx, vy, wz) and c_base = (h, roll, pitch) are sampled at the start of an episode and
held. Ranges grow with the curriculum's range growth u ∈ [0, 1] from a start box to the paper's full
ranges. The arm's nominal joints are sampled around the home posture (Sec. III-C.1); together
with c_base they form the partial reference, whose FK gives the EE target in H. Optionally (not
the paper's) a share of episodes gets a moving reference instead (``moving_prob``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

import numpy as np
import torch

from pake import ranges
from pake.config import added_field
from pake.errors import PakeError
from pake.kinematics import PartialChain
from pake.kinematics.rotations import quat_to_matrix
from pake.kinematics.self_collision import ArmBodyCollision
from pake.mdp.reference_motion import ReferenceMotion, sample_motion
from pake.robot import RobotSpec
from pake.robot.spec import TORSO_REF_NAMES

Range = tuple[float, float]
MAX_ARM_DRAWS = 1000  # about 5 % of uniform postures hit the body on the Aliengo + Z1 (docs/robot.md)
N_TORSO = len(TORSO_REF_NAMES)  # a partial reference is (h, roll, pitch, the spec's arm joints)


@dataclass
class CommandRanges:
    """Start (u = 0) and full (u = 1) ranges; full ones are the paper's (Sec. III-C.2)."""

    vx: tuple[Range, Range] = ((-0.3, 0.6), (-1.0, 2.0))
    vy: tuple[Range, Range] = ((-0.3, 0.3), (-1.0, 1.0))
    wz: tuple[Range, Range] = ((-0.3, 0.3), (-1.0, 1.0))
    height: tuple[Range, Range] = ((0.42, 0.50), (0.30, 0.50))  # the lower bound decreases
    roll: tuple[Range, Range] = ((-0.05, 0.05), (-0.26, 0.26))
    pitch: tuple[Range, Range] = ((-0.05, 0.05), (-0.26, 0.26))
    arm_std: float = 0.15  # rad: arm nominal ~ N(home, σ²), clipped to the joint limits
    # Share of episodes whose arm targets are uniform over the partial reference's arm ranges
    # (the KNF dataset's) instead of near home. The KNF decodes such arm postures for the LLC; one
    # pretrained near home only falls in 3 of 4 system-env episodes at z = 0 (train-hlc docs).
    arm_uniform_prob: float = added_field(0.0)
    # Uniform arm targets that put an arm link into the body are redrawn, as the KNF dataset's
    # references are (stages/gen_dataset.py): the KNF never decodes them, and a target the arm
    # cannot reach without pushing on the trunk teaches the LLC to fall, not to reach.
    arm_avoid_body: bool = added_field(False)
    standing_prob: float = 0.1  # share of episodes with a zero velocity command
    standing_speed: float = 0.1  # |c_vel| below this counts as standing (reward factor s)
    # Share of episodes whose partial reference moves through waypoints (pake/mdp/reference_motion.py;
    # not the paper's): holds of U(moving_hold_s) s and eased moves of logU(moving_move_s) s in turn.
    moving_prob: float = added_field(0.0)
    moving_move_s: tuple[float, float] = added_field((0.05, 3.0))
    moving_hold_s: tuple[float, float] = added_field((0.0, 2.0))

    def validate(self, key: str) -> None:
        """Range checks before any env starts (``key``: e.g. ``env.commands``)."""
        for name in ("arm_uniform_prob", "standing_prob", "moving_prob"):
            ranges.share(f"{key}.{name}", getattr(self, name))
        ranges.non_negative(f"{key}.arm_std", self.arm_std)
        ranges.non_negative(f"{key}.standing_speed", self.standing_speed)
        low, high = self.moving_move_s
        ranges.positive(f"{key}.moving_move_s[0]", low)
        ranges.between(f"{key}.moving_move_s[1]", high, low)
        low, high = self.moving_hold_s
        ranges.non_negative(f"{key}.moving_hold_s[0]", low)
        ranges.between(f"{key}.moving_hold_s[1]", high, low)


@dataclass
class Commands:
    """One episode's commands, everything in the heading frame H; or a batch of envs' commands
    (a leading env dimension on every field, see :meth:`batch`)."""

    vel: np.ndarray  # (3,) vx, vy [m/s], wz [rad/s]
    base: np.ndarray  # (3,) h [m], roll, pitch [rad]
    arm: np.ndarray  # (n_arm,) arm joint targets [rad]
    ee_pos: np.ndarray = field(default_factory=lambda: np.zeros(3))  # EE target position in H
    ee_rot: np.ndarray = field(default_factory=lambda: np.eye(3))  # EE target rotation in H
    standing: bool | np.ndarray = False

    @property
    def reference(self) -> np.ndarray:
        """The 9-D partial reference (h, roll, pitch, arm joints)."""
        return np.concatenate((self.base, self.arm), axis=-1)

    @classmethod
    def batch(cls, n: int, n_arm: int) -> Commands:
        """Commands of ``n`` envs, to be filled row by row with :meth:`put`."""
        return cls(
            vel=np.zeros((n, 3)),
            base=np.zeros((n, 3)),
            arm=np.zeros((n, n_arm)),
            ee_pos=np.zeros((n, 3)),
            ee_rot=np.tile(np.eye(3), (n, 1, 1)),
            standing=np.zeros(n, dtype=bool),
        )

    def put(self, j: int, cmd: Commands) -> None:
        """Write one env's commands into row ``j`` of this batch."""
        for f in fields(self):
            getattr(self, f.name)[j] = getattr(cmd, f.name)

    def row(self, j: int) -> Commands:
        """Env ``j``'s commands (views into the batch; ``standing`` a bool)."""
        if not isinstance(self.standing, np.ndarray):
            raise TypeError("Commands.row: these are one env's commands, not a batch (see Commands.batch)")
        return Commands(
            vel=self.vel[j], base=self.base[j], arm=self.arm[j], ee_pos=self.ee_pos[j], ee_rot=self.ee_rot[j],
            standing=bool(self.standing[j]),
        )  # fmt: skip


def arm_outside_limits(spec: RobotSpec, arm) -> list[str]:
    """The arm joints (the spec's names) whose targets lie outside their URDF limits."""
    low, high = spec.ref_low[N_TORSO:], spec.ref_high[N_TORSO:]
    return [n for n, a, lo, hi in zip(spec.ref_arm_joints, arm, low, high) if not lo - 1e-9 <= a <= hi + 1e-9]


def lerp_range(r: tuple[Range, Range], u: float) -> Range:
    (a0, b0), (a1, b1) = r
    return a0 + (a1 - a0) * u, b0 + (b1 - b0) * u


class CommandSampler:
    def __init__(self, spec: RobotSpec, ranges: CommandRanges):
        self.spec, self.ranges = spec, ranges
        self.chain = PartialChain.from_spec(spec)
        self.arm_low = spec.ref_low[N_TORSO:]
        self.arm_high = spec.ref_high[N_TORSO:]
        self.body_check = ArmBodyCollision.from_spec(spec) if ranges.arm_avoid_body else None

    def sample(self, rng: np.random.Generator, u: float) -> Commands:
        """One episode's commands with the ranges grown to ``u`` ∈ [0, 1] (start box → full)."""
        r = self.ranges
        u = float(np.clip(u, 0.0, 1.0))
        standing = rng.random() < r.standing_prob
        vel = np.zeros(3) if standing else np.array([rng.uniform(*lerp_range(x, u)) for x in (r.vx, r.vy, r.wz)])
        ref = self.reference(rng, u)
        cmd = Commands(
            vel=vel, base=ref[:N_TORSO], arm=ref[N_TORSO:], standing=bool(np.linalg.norm(vel) < r.standing_speed)
        )
        self.set_ee_target(cmd)
        return cmd

    def reference(self, rng: np.random.Generator, u: float) -> np.ndarray:
        """A partial reference (h, roll, pitch, arm joints) of the ranges grown to ``u``: the
        episode's, or a waypoint of a moving one (pake/mdp/reference_motion.py)."""
        r = self.ranges
        base = np.array([rng.uniform(*lerp_range(x, u)) for x in (r.height, r.roll, r.pitch)])
        arm = np.clip(
            self.spec.nominal_arm + rng.normal(0.0, r.arm_std, len(self.arm_low)), self.arm_low, self.arm_high
        )
        if r.arm_uniform_prob > 0.0 and rng.random() < r.arm_uniform_prob:  # no draw at 0: old runs replay
            arm = self._uniform_arm(rng)
        return np.concatenate((base, arm))

    def motion(
        self, rng: np.random.Generator, u: float, cmd: Commands, steps: int, dt: float
    ) -> ReferenceMotion | None:
        """A moving reference from ``cmd``'s for an episode of ``steps`` control steps, drawn in
        ``moving_prob`` of the episodes; None: the reference is held (no draw at 0: old runs replay)."""
        r = self.ranges
        if r.moving_prob == 0.0 or rng.random() >= r.moving_prob:
            return None
        return sample_motion(
            rng,
            cmd.reference,
            lambda g: self.reference(g, u),
            self.chain,
            steps,
            dt,
            r.moving_move_s,
            r.moving_hold_s,
            in_body=None if self.body_check is None else self.body_check.check,
            n_torso=N_TORSO,
        )

    def _uniform_arm(self, rng: np.random.Generator) -> np.ndarray:
        """Arm targets uniform over the reference's arm ranges; clear of the body with ``arm_avoid_body``."""
        for _ in range(MAX_ARM_DRAWS):
            arm = rng.uniform(self.arm_low, self.arm_high)
            if self.body_check is None or not self.body_check.check(arm[None])[0]:
                return arm
        raise PakeError(
            f"{self.spec.path}: {MAX_ARM_DRAWS} uniform arm postures in a row intersect the body; "
            "check the spec's arm ranges and [self_collision] lists"
        )

    def set_ee_target(self, cmd: Commands) -> None:
        """EE target = FK of the partial reference, in H."""
        with torch.no_grad():
            pose = self.chain.pose(torch.as_tensor(cmd.reference[None], dtype=torch.float64))[0]
        cmd.ee_pos = pose[:3].numpy()
        cmd.ee_rot = quat_to_matrix(pose[3:]).numpy()
