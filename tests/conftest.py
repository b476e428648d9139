"""Shared test fixtures."""

import os

import pytest

# Tests compile from scratch: `agilepe` commands run in-process leave the user's persistent
# compilation cache alone (a test that measures the cache sets its own folder).
os.environ.setdefault("AGILEPE_COMPILE_CACHE", "0")

from agilepe.sim.config import ActuatorConfig, RandomizationConfig, SimConfig


@pytest.fixture
def nominal_cfg() -> SimConfig:
    """Simulator with the actuator and randomization off: applied = commanded."""
    return SimConfig(
        actuator=ActuatorConfig(enabled=False), randomization=RandomizationConfig(enabled=False)
    )


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
    """Drop JAX's compiled programs after each test module.

    The suite compiles thousands of XLA programs in one process; kept alive, their memory
    mappings approach the kernel's vm.max_map_count (65530) and a late compile crashes.
    """
    yield
    import gc

    import jax

    jax.clear_caches()
    gc.collect()
