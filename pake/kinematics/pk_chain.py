"""The partial chain as a pytorch-kinematics ``SerialChain``: our FK's cross-check and baseline.

The partial reference's torso DoFs become real joints (prismatic z, revolute y, revolute x) in
front of the base link, so pytorch-kinematics walks the very same chain as :class:`PartialChain`.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import torch

from pake.kinematics.rotations import matrix_to_quat
from pake.robot.spec import RobotSpec

# Composition order of the virtual base joints: T = Trans_z(h) · R_y(pitch) · R_x(roll).
_VIRTUAL = (("height", "prismatic", "0 0 1"), ("pitch", "revolute", "0 1 0"), ("roll", "revolute", "1 0 0"))


def partial_chain_urdf(spec: RobotSpec) -> bytes:
    """The spec's URDF with a heading-frame root link ``H`` and the three virtual torso joints."""
    root = ET.parse(spec.urdf_path).getroot()
    parent = "H"
    ET.SubElement(root, "link", name=parent)
    for i, (name, jtype, axis) in enumerate(_VIRTUAL):
        child = spec.base_link if i == len(_VIRTUAL) - 1 else f"_virtual_{name}"
        if child != spec.base_link:
            ET.SubElement(root, "link", name=child)
        j = ET.SubElement(root, "joint", name=name, type=jtype)
        ET.SubElement(j, "parent", link=parent)
        ET.SubElement(j, "child", link=child)
        ET.SubElement(j, "axis", xyz=axis)
        ET.SubElement(j, "limit", lower="-10", upper="10", effort="1", velocity="1")
        parent = child
    return ET.tostring(root)


class PkPartialChain:
    """Partial reference (N, 9) → EE pose (N, 7) in H, computed by pytorch-kinematics."""

    def __init__(self, spec: RobotSpec, dtype: torch.dtype = torch.float32):
        import pytorch_kinematics as pk

        self.chain = pk.build_serial_chain_from_urdf(partial_chain_urdf(spec), spec.ee_link, "H").to(dtype=dtype)
        names = self.chain.get_joint_parameter_names()
        self.order = torch.tensor([spec.ref_names.index(n) for n in names])

    def pose(self, q: torch.Tensor) -> torch.Tensor:
        m = self.chain.forward_kinematics(q[:, self.order]).get_matrix()
        return torch.cat((m[:, :3, 3], matrix_to_quat(m[:, :3, :3])), dim=-1)
