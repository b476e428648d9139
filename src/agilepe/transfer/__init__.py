"""Independent plants for sim-to-sim transfer: a rotor-level quadrotor in MuJoCo behind a
PX4-style rate controller, flown through the deployment runtime (needs `agilepe[transfer]`).

`fly_ctbr` (from `agilepe.transfer.ctbr`) flies open-loop CTBR commands on the plant, the log
`agilepe.calibrate` fits; MuJoCo is imported only when a flight is flown.
"""

from agilepe.transfer.ctbr import fly_ctbr

__all__ = ["fly_ctbr"]
