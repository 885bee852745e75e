"""A minimal URDF reader: the joint tree and limits, enough to build kinematic chains.

PyBullet and pytorch-kinematics each parse URDFs too, but we need the raw joint origins and
axes for our own batched FK, and a parse error must name the file.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pake.errors import PakeError


@dataclass(frozen=True)
class UrdfJoint:
    name: str
    type: str  # revolute | continuous | prismatic | fixed | ...
    parent: str
    child: str
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    lower: float = -math.inf
    upper: float = math.inf
    effort: float = math.inf
    velocity: float = math.inf

    @property
    def movable(self) -> bool:
        return self.type in ("revolute", "continuous", "prismatic")


@dataclass
class Urdf:
    path: Path
    name: str
    joints: dict[str, UrdfJoint]
    link_masses: dict[str, float] = field(default_factory=dict)
    collision_xml: dict[str, str] = field(default_factory=dict)  # link -> its <collision> elements, as text

    @property
    def movable_joints(self) -> list[str]:
        return [j.name for j in self.joints.values() if j.movable]

    def path_between(self, base_link: str, tip_link: str) -> list[UrdfJoint]:
        """Joints from ``base_link`` down to ``tip_link`` (tip must be a descendant of base)."""
        by_child = {j.child: j for j in self.joints.values()}
        if base_link not in self.link_masses:
            raise PakeError(f"{self.path}: no link named {base_link!r}")
        if tip_link not in self.link_masses:
            raise PakeError(f"{self.path}: no link named {tip_link!r}")
        chain: list[UrdfJoint] = []
        link = tip_link
        while link != base_link:
            if link not in by_child:
                raise PakeError(f"{self.path}: link {tip_link!r} is not a descendant of {base_link!r}")
            joint = by_child[link]
            chain.append(joint)
            link = joint.parent
        return chain[::-1]


def _floats(text: str | None, default: tuple[float, ...], what: str, path: Path) -> tuple[float, ...]:
    if text is None:
        return default
    try:
        values = tuple(float(v) for v in text.split())
    except ValueError as exc:
        raise PakeError(f"{path}: malformed {what} {text!r}") from exc
    if len(values) != len(default):
        raise PakeError(f"{path}: {what} {text!r} must have {len(default)} numbers")
    return values


def _vec3(text: str | None, default: tuple[float, float, float], what: str, path: Path) -> tuple[float, float, float]:
    """:func:`_floats` of three numbers, typed as such."""
    x, y, z = _floats(text, default, what, path)
    return x, y, z


def parse_urdf_xml(path: Path) -> ET.Element:
    """The URDF's root element; a missing or malformed file is one error naming it."""
    try:
        return ET.parse(path).getroot()
    except FileNotFoundError as exc:
        raise PakeError(f"{path}: URDF file not found") from exc
    except ET.ParseError as exc:
        raise PakeError(f"{path}: URDF does not parse ({exc})") from exc


def load_urdf(path: str | Path) -> Urdf:
    """Parse a URDF file; raise :class:`PakeError` naming the file on any malformation."""
    path = Path(path)
    root = parse_urdf_xml(path)
    if root.tag != "robot":
        raise PakeError(f"{path}: URDF root element is <{root.tag}>, expected <robot>")

    masses: dict[str, float] = {}
    for link in root.findall("link"):
        mass = link.find("inertial/mass")
        text = mass.get("value", "0") if mass is not None else "0"
        masses[link.get("name", "")] = _floats(text, (0.0,), f"mass of link {link.get('name')!r}", path)[0]

    collision_xml = {
        link.get("name", ""): "".join(ET.tostring(c, encoding="unicode").strip() for c in link.findall("collision"))
        for link in root.findall("link")
    }
    joints: dict[str, UrdfJoint] = {}
    for j in root.findall("joint"):
        name, jtype = j.get("name"), j.get("type")
        parent, child = j.find("parent"), j.find("child")
        if not name or not jtype or parent is None or child is None:
            raise PakeError(f"{path}: joint {name!r} lacks a name, type, parent or child")
        origin = j.find("origin")
        axis = j.find("axis")
        limit = j.find("limit")
        kw: dict = {}
        if limit is not None:
            for key in ("lower", "upper", "effort", "velocity"):
                if limit.get(key) is not None:
                    kw[key] = _floats(limit.get(key), (0.0,), f"limit {key} of {name}", path)[0]
        if jtype == "continuous":
            kw.pop("lower", None)
            kw.pop("upper", None)
        ax = _vec3(axis.get("xyz") if axis is not None else None, (1.0, 0.0, 0.0), f"axis of {name}", path)
        norm = float(np.linalg.norm(ax))
        if jtype != "fixed" and norm < 1e-9:
            raise PakeError(f"{path}: joint {name!r} has a zero axis")
        joints[name] = UrdfJoint(
            name=name,
            type=jtype,
            parent=parent.get("link", ""),
            child=child.get("link", ""),
            xyz=_vec3(origin.get("xyz") if origin is not None else None, (0.0, 0.0, 0.0), f"origin of {name}", path),
            rpy=_vec3(origin.get("rpy") if origin is not None else None, (0.0, 0.0, 0.0), f"rpy of {name}", path),
            axis=(ax[0] / norm, ax[1] / norm, ax[2] / norm) if norm > 0 else ax,
            **kw,
        )
        for end in (parent.get("link", ""), child.get("link", "")):
            if end not in masses:
                raise PakeError(f"{path}: joint {name!r} refers to undefined link {end!r}")
    return Urdf(path=path, name=root.get("name", ""), joints=joints, link_masses=masses, collision_xml=collision_xml)
