"""Robot description: URDF reading and the robot spec."""

from pake.robot.spec import DEFAULT_SPEC, RobotSpec, load_spec

__all__ = ["DEFAULT_SPEC", "RobotSpec", "load_spec"]
