"""Shared test fixtures."""

import pytest

from agilepe.sim.config import ActuatorConfig, RandomizationConfig, SimConfig


@pytest.fixture
def nominal_cfg() -> SimConfig:
    """Simulator with the actuator and randomization off: applied = commanded."""
    return SimConfig(
        actuator=ActuatorConfig(enabled=False), randomization=RandomizationConfig(enabled=False)
    )
