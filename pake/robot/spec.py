"""The robot spec: the single source of robot facts for every stage (docs/design.md).

A spec is a TOML file next to a URDF. Stages read joint order, nominal pose, gains, limits,
the EE link and the partial-reference definition from here, never from constants in code.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pake.errors import PakeError
from pake.robot.urdf import Urdf, UrdfJoint, load_urdf

SPEC_SCHEMA = 1
REPO_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_SPEC = "robot_description/aliengo_z1.toml"
# The torso part of the partial reference (paper Sec. III-B.1): base DoFs relative to H.
TORSO_REF_NAMES = ("height", "roll", "pitch")


@dataclass(frozen=True)
class RobotSpec:
    path: Path
    name: str
    urdf: Urdf
    base_link: str
    ee_link: str
    legs: tuple[str, ...]
    arm: tuple[str, ...]
    feet: tuple[str, ...]
    fall_contact: tuple[str, ...]  # links whose ground contact is a fall
    self_collision_arm: tuple[str, ...]  # arm links that collide with ...
    self_collision_body: tuple[str, ...]  # ... these body links
    nominal_legs: np.ndarray
    nominal_arm: np.ndarray
    nominal_base_height: float
    legs_kp: float
    legs_kd: float
    arm_kp: np.ndarray
    arm_kd: np.ndarray
    arm_gravity_compensation: bool
    legs_effort: np.ndarray  # effort ratings [N·m], the URDF's
    arm_effort: np.ndarray
    legs_velocity: np.ndarray  # velocity ratings [rad/s], the URDF's
    arm_velocity: np.ndarray
    ref_names: tuple[str, ...]
    ref_units: tuple[str, ...]
    ref_low: np.ndarray
    ref_high: np.ndarray
    hash: str  # everything: what simulates the robot is identified by it
    kinematic_hash: str  # the chain, the EE, the reference and the arm–body geometry only

    @property
    def urdf_path(self) -> Path:
        return self.urdf.path

    @property
    def actuated(self) -> tuple[str, ...]:
        """All actuated joints in actuator order: legs then arm."""
        return self.legs + self.arm

    @property
    def ref_arm_joints(self) -> tuple[str, ...]:
        return self.ref_names[len(TORSO_REF_NAMES) :]

    @property
    def arm_chain(self) -> list[UrdfJoint]:
        """URDF joints from the base link to the EE link (fixed ones included)."""
        return self.urdf.path_between(self.base_link, self.ee_link)

    @property
    def ref_dim(self) -> int:
        return len(self.ref_names)


def resolve_path(path: str | Path) -> Path:
    """A relative path is looked up in the working directory first, then in the repository."""
    p = Path(path)
    if p.is_absolute() or p.exists():
        return p
    return REPO_ROOT / p


def _get(table: dict, key: str, where: str, path: Path):
    if key not in table:
        raise PakeError(f"{path}: missing key {where}{key!r}")
    return table[key]


def _vec(value, n: int, what: str, path: Path) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise PakeError(f"{path}: {what} must be {n} finite numbers, got {value!r}")
    return arr


def _rating(urdf: Urdf, names: tuple[str, ...], key: str, path: Path) -> np.ndarray:
    """The URDF's ``<limit effort|velocity>`` of each joint, which must be positive and finite."""
    values = np.array([getattr(urdf.joints[n], key) for n in names], dtype=np.float64)
    bad = [n for n, v in zip(names, values) if not (math.isfinite(v) and v > 0)]
    if bad:
        raise PakeError(f"{path}: joints {bad} need a positive finite <limit {key}=...>")
    return values


def kinematic_hash(
    urdf: Urdf, base: str, ee: str, collision_links: tuple[str, ...], pref: dict, legs: tuple[str, ...], nominal: dict
) -> str:
    """A hash of what the dataset and the KNF depend on: the joints from the base to the EE and
    to the arm–body collision links (origins, axes, ranges), those links' collision geometry,
    the nominal angles of the leg joints on those paths, and the partial-reference definition.
    Masses, inertias, ratings and gains are left out, so they keep the dataset and KNF ids."""
    joints: dict[str, UrdfJoint] = {}
    for tip in (ee, *collision_links):
        joints.update((j.name, j) for j in urdf.path_between(base, tip))
    nominal_legs = dict(zip(legs, nominal.get("legs", ())))
    record = {
        "base": base,
        "ee": ee,
        "joints": [
            [j.name, j.type, j.parent, j.child, j.xyz, j.rpy, j.axis, j.lower, j.upper, nominal_legs.get(j.name)]
            for j in joints.values()
        ],
        "collision": {link: urdf.collision_xml.get(link, "") for link in collision_links},
        "partial_reference": pref,
    }
    return hashlib.sha256(json.dumps(record, sort_keys=True, default=str).encode()).hexdigest()


def _read_spec(path: Path) -> tuple[bytes, dict]:
    """The spec file's bytes (what its hash is of) and its TOML table, of this schema."""
    try:
        raw_bytes = path.read_bytes()
    except FileNotFoundError as exc:
        raise PakeError(f"{path}: robot spec not found") from exc
    try:
        raw = tomllib.loads(raw_bytes.decode())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise PakeError(f"{path}: robot spec is not valid TOML ({exc})") from exc
    if raw.get("schema") != SPEC_SCHEMA:
        raise PakeError(f"{path}: spec schema {raw.get('schema')!r}, expected {SPEC_SCHEMA}")
    return raw_bytes, raw


def _check_names(path: Path, urdf: Urdf, joints: tuple[str, ...], links: tuple[str, ...]) -> None:
    """Every joint the spec names is a movable joint of the URDF, every link a link of it."""
    for name in joints:
        if name not in urdf.joints:
            raise PakeError(f"{path}: spec names joint {name!r}, which {urdf.path.name} lacks")
        if not urdf.joints[name].movable:
            raise PakeError(f"{path}: spec joint {name!r} is {urdf.joints[name].type} in {urdf.path.name}")
    for link in links:
        if link not in urdf.link_masses:
            raise PakeError(f"{path}: spec names link {link!r}, which {urdf.path.name} lacks")


def _partial_reference(
    path: Path, urdf: Urdf, pref: dict, base_link: str, ee_link: str
) -> tuple[tuple[str, ...], list[float], list[float], tuple[str, ...]]:
    """The partial reference's names, ranges (low, high) and units (paper Sec. III-B.1): the torso
    DoFs, then exactly the movable joints between the base and the EE."""
    chain_joints = {j.name for j in urdf.path_between(base_link, ee_link) if j.movable}
    names = tuple(_get(pref, "names", "partial_reference.", path))
    if names[: len(TORSO_REF_NAMES)] != TORSO_REF_NAMES:
        raise PakeError(f"{path}: partial_reference.names must start with {list(TORSO_REF_NAMES)}")
    ref_arm = names[len(TORSO_REF_NAMES) :]
    if set(ref_arm) != chain_joints:
        raise PakeError(
            f"{path}: partial_reference arm joints {list(ref_arm)} differ from the movable joints "
            f"between {base_link!r} and {ee_link!r} ({sorted(chain_joints)})"
        )
    ranges = _get(pref, "ranges", "partial_reference.", path)
    low, high = [], []
    for name in names:
        if name in TORSO_REF_NAMES:
            lo, hi = _vec(_get(ranges, name, "partial_reference.ranges.", path), 2, f"range of {name}", path)
        else:
            j = urdf.joints[name]
            lo, hi = ranges.get(name, (j.lower, j.upper))
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise PakeError(f"{path}: partial reference {name!r} needs a finite range lo < hi, got ({lo}, {hi})")
        low.append(lo)
        high.append(hi)
    units = tuple(pref.get("units", ["m", "rad", "rad"] + ["rad"] * len(ref_arm)))
    return names, low, high, units


def load_spec(path: str | Path = DEFAULT_SPEC) -> RobotSpec:
    """Load and validate a robot spec against its URDF; errors name the file and the key."""
    path = resolve_path(path)
    raw_bytes, raw = _read_spec(path)

    urdf_path = path.parent / _get(raw, "urdf", "", path)
    urdf = load_urdf(urdf_path)
    joints, nominal, pd, pref = (_get(raw, k, "", path) for k in ("joints", "nominal", "pd", "partial_reference"))
    legs = tuple(_get(joints, "legs", "joints.", path))
    arm = tuple(_get(joints, "arm", "joints.", path))
    feet = tuple(joints.get("feet", ()))
    fall_contact = tuple(joints.get("fall_contact", ()))
    collide = raw.get("self_collision", {})
    collide_arm, collide_body = tuple(collide.get("arm", ())), tuple(collide.get("body", ()))
    links = feet + fall_contact + collide_arm + collide_body + (raw.get("base_link", ""), raw.get("ee_link", ""))
    _check_names(path, urdf, legs + arm, links)

    base_link, ee_link = raw["base_link"], raw["ee_link"]
    names, low, high, units = _partial_reference(path, urdf, pref, base_link, ee_link)

    digest = hashlib.sha256(raw_bytes + b"\0" + urdf_path.read_bytes()).hexdigest()
    nl, na = len(legs), len(arm)
    for name in legs + arm:
        j = urdf.joints[name]
        if not (math.isfinite(j.lower) and math.isfinite(j.upper)):
            raise PakeError(f"{urdf_path}: joint {name!r} needs a finite range <limit lower upper>")
    return RobotSpec(
        path=path,
        name=_get(raw, "name", "", path),
        urdf=urdf,
        base_link=base_link,
        ee_link=ee_link,
        legs=legs,
        arm=arm,
        feet=feet,
        fall_contact=fall_contact,
        self_collision_arm=collide_arm,
        self_collision_body=collide_body,
        nominal_legs=_vec(_get(nominal, "legs", "nominal.", path), nl, "nominal.legs", path),
        nominal_arm=_vec(_get(nominal, "arm", "nominal.", path), na, "nominal.arm", path),
        nominal_base_height=float(_get(nominal, "base_height", "nominal.", path)),
        legs_kp=float(_get(pd, "legs_kp", "pd.", path)),
        legs_kd=float(_get(pd, "legs_kd", "pd.", path)),
        arm_kp=_vec(_get(pd, "arm_kp", "pd.", path), na, "pd.arm_kp", path),
        arm_kd=_vec(_get(pd, "arm_kd", "pd.", path), na, "pd.arm_kd", path),
        arm_gravity_compensation=bool(pd.get("arm_gravity_compensation", False)),
        legs_effort=_rating(urdf, legs, "effort", urdf_path),
        arm_effort=_rating(urdf, arm, "effort", urdf_path),
        legs_velocity=_rating(urdf, legs, "velocity", urdf_path),
        arm_velocity=_rating(urdf, arm, "velocity", urdf_path),
        ref_names=names,
        ref_units=units,
        ref_low=np.asarray(low, dtype=np.float64),
        ref_high=np.asarray(high, dtype=np.float64),
        hash=digest,
        kinematic_hash=kinematic_hash(urdf, base_link, ee_link, collide_arm + collide_body, pref, legs, nominal),
    )
