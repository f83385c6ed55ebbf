"""Robot models. Each is a module with one frozen dataclass implementing
:class:`mrmjax.robots.Robot`; :func:`get` looks one up by its scenario name.

Any serial arm with revolute joints: :func:`from_dh` (a DH table) and
:func:`from_urdf` (a URDF chain), :func:`from_mjcf` (an MJCF chain, a subset) build a :class:`SerialArm` (spec section 9),
with the description's other joints locked at given values (``locked=``);
:func:`robot_data_file` finds example-robot-data's descriptions (the UR arms, the Panda, ...);
a :class:`MixedTeam` mixes models of one task dimension in one team;
:class:`Placed` sees a model at a known base rotation (the team's world frame).
"""

from mrmjax.robots._base import Robot
from mrmjax.robots.planar2 import PlanarTwoLink
from mrmjax.robots.serial import ModelError, SerialArm, base_parameters, from_dh
from mrmjax.robots.urdf import from_urdf
from mrmjax.robots.mjcf import from_mjcf
from mrmjax.robots._robot_data import robot_data_file
from mrmjax.robots.team import MixedTeam
from mrmjax.robots._placed import Placed, PoseError, check_rotation, rpy_matrix, yaw_matrix

MODELS = {"planar2": PlanarTwoLink}


def get(name: str, **options) -> Robot:
    """The robot model registered under ``name`` (scenario key ``robot.model``)."""
    if name not in MODELS:
        raise ValueError(f"robot.model = {name!r} is unknown; choose one of {sorted(MODELS)}")
    return MODELS[name](**options)


__all__ = ["Robot", "PlanarTwoLink", "SerialArm", "MixedTeam", "ModelError", "MODELS", "Placed", "PoseError",
           "base_parameters", "check_rotation", "from_dh", "from_mjcf", "from_urdf", "get", "robot_data_file",
           "rpy_matrix", "yaw_matrix"]
