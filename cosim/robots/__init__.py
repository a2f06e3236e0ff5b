"""Robot dynamics models: the protocol (:mod:`.model`) and the shipped arms.

- :class:`SlotineLi2Link`: the closed-form two-link arm of Slotine & Li, in a1..a4.
- :class:`SerialArm`: any serial revolute arm from a :class:`RobotDescription` (DH table or
  URDF), with D, the Christoffel C, g and the regressor Y from the C kernels; ``arm.base()`` gives
  it in base (identifiable) parameters.
- :class:`LagrangeReference`: the independent pure-numpy Lagrangian reference.
"""

from .description import Link, RobotDescription, load_description
from .lagrange import LagrangeReference
from .model import DynamicsModel
from .serial import (BaseParameterModel, BaseParameters, SerialArm, base_parameters, load,
                     shipped)
from .twolink import SlotineLi2Link, SlotineLiParams
from .urdf import load_urdf

__all__ = [
    "BaseParameterModel", "BaseParameters", "DynamicsModel", "LagrangeReference", "Link",
    "RobotDescription", "SerialArm", "SlotineLi2Link", "SlotineLiParams", "base_parameters",
    "load", "load_description", "load_urdf", "shipped",
]
