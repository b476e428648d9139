"""Hardware-aligned kinematic CTBR simulator: RK4 dynamics, actuator response, randomization."""

from agilepe.sim.actuator import ActuatorState
from agilepe.sim.commands import action_to_ctbr, ctbr_to_action, hover_action
from agilepe.sim.config import ActuatorConfig, RandomizationConfig, SimConfig
from agilepe.sim.drone import DroneState, applied_response, reset, step, step_ctbr
from agilepe.sim.kinematics import KinematicState, integrate
from agilepe.sim.randomization import DroneParams

__all__ = [
    "ActuatorConfig",
    "ActuatorState",
    "DroneParams",
    "DroneState",
    "KinematicState",
    "RandomizationConfig",
    "SimConfig",
    "action_to_ctbr",
    "applied_response",
    "ctbr_to_action",
    "hover_action",
    "integrate",
    "reset",
    "step",
    "step_ctbr",
]
