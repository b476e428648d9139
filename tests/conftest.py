"""Shared test fixtures."""

import os

# Tests compare against float32 analytic solutions; keep XLA from reordering reductions differently.
os.environ.setdefault("XLA_FLAGS", "--xla_cpu_enable_fast_math=false")

import pytest  # noqa: E402

from agilepe.sim.config import ActuatorConfig, RandomizationConfig, SimConfig  # noqa: E402


@pytest.fixture
def nominal_cfg() -> SimConfig:
    """Simulator with the actuator and randomization off: applied = commanded."""
    return SimConfig(
        actuator=ActuatorConfig(enabled=False), randomization=RandomizationConfig(enabled=False)
    )
