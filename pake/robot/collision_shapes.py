"""The collision primitives of a URDF's links, for our own arm–body check.

:mod:`pake.robot.urdf` reads the joint tree and masses; only the self-collision check needs
shapes, so they are read here, on demand, from the same file. PyBullet has them too, but only
inside a physics client, and the check must run batched in torch without one.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from pake.errors import PakeError
from pake.robot.urdf import _floats, _vec3, parse_urdf_xml

PRIMITIVES = ("box", "cylinder", "sphere")
Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class CollisionShape:
    """One ``<collision>`` element: a primitive at an origin in its link's frame.

    ``kind`` is ``box`` (dims = full sizes x, y, z), ``cylinder`` (dims = radius, length; the axis
    is the local z, as in URDF) or ``sphere`` (dims = radius,). Any other geometry (a mesh, ...)
    is kept with its tag as ``kind`` and no dims, so a check that needs it can say which link has it.
    """

    link: str
    kind: str
    dims: tuple[float, ...]
    xyz: Vec3 = (0.0, 0.0, 0.0)
    rpy: Vec3 = (0.0, 0.0, 0.0)

    @property
    def primitive(self) -> bool:
        return self.kind in PRIMITIVES


def _shape(link: str, collision: ET.Element, path: Path) -> CollisionShape:
    where = f"collision of link {link!r}"
    geometry = collision.find("geometry")
    if geometry is None or len(geometry) != 1:
        raise PakeError(f"{path}: {where} needs exactly one <geometry> child")
    geom = geometry[0]
    if geom.tag == "box":
        dims = _floats(geom.get("size"), (0.0, 0.0, 0.0), f"box size of {where}", path)
    elif geom.tag == "cylinder":
        dims = tuple(_floats(geom.get(k), (0.0,), f"cylinder {k} of {where}", path)[0] for k in ("radius", "length"))
    elif geom.tag == "sphere":
        dims = _floats(geom.get("radius"), (0.0,), f"sphere radius of {where}", path)
    else:
        dims = ()
    if geom.tag in PRIMITIVES and not all(math.isfinite(d) and d > 0 for d in dims):
        raise PakeError(f"{path}: {geom.tag} of {where} needs positive finite dimensions, got {dims}")
    origin = collision.find("origin")
    xyz = _vec3(origin.get("xyz") if origin is not None else None, (0.0, 0.0, 0.0), f"origin of {where}", path)
    rpy = _vec3(origin.get("rpy") if origin is not None else None, (0.0, 0.0, 0.0), f"rpy of {where}", path)
    return CollisionShape(link, geom.tag, dims, xyz, rpy)


def load_collision_shapes(path: str | Path) -> dict[str, tuple[CollisionShape, ...]]:
    """Every link's ``<collision>`` shapes (an empty tuple for a link without any)."""
    path = Path(path)
    root = parse_urdf_xml(path)
    return {
        link.get("name", ""): tuple(_shape(link.get("name", ""), c, path) for c in link.findall("collision"))
        for link in root.findall("link")
    }
