"""Control: a geometric controller from desired acceleration to CTBR (scripted policies build on it)."""

from agilepe.control.geometric import ControllerConfig, acceleration_to_ctbr, track

__all__ = ["ControllerConfig", "acceleration_to_ctbr", "track"]
