"""Robot dynamics models: the protocol (:mod:`.model`) and the shipped arms."""

from .model import DynamicsModel
from .twolink import SlotineLi2Link, SlotineLiParams

__all__ = ["DynamicsModel", "SlotineLi2Link", "SlotineLiParams"]
