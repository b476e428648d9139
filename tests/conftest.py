"""Shared test fixtures."""

import atexit
import importlib
import os
import shutil
import tempfile
from pathlib import Path

import pytest

# The suite shares one persistent compilation cache, new for each session: every test that
# builds the same tiny programs (most of them) loads them instead of compiling again. The
# user's own cache is never touched (a test that measures the cache sets its own folder).
if "AGILEPE_COMPILE_CACHE" not in os.environ:
    _cache = tempfile.mkdtemp(prefix="agilepe-test-jax-")
    atexit.register(shutil.rmtree, _cache, ignore_errors=True)
    os.environ["AGILEPE_COMPILE_CACHE"] = _cache

# The suite compiles thousands of small programs and runs each briefly: LLVM's optimization
# of them cost more than it saved (the suite took 12 % longer with it). A user's own level,
# if set, wins.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    _flags = os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0"
    os.environ["XLA_FLAGS"] = _flags.strip()

from agilepe.cli_support import enable_compilation_cache  # noqa: E402
from agilepe.sim.config import ActuatorConfig, RandomizationConfig, SimConfig  # noqa: E402

enable_compilation_cache()


@pytest.fixture
def nominal_cfg() -> SimConfig:
    """Simulator with the actuator and randomization off: applied = commanded."""
    return SimConfig(
        actuator=ActuatorConfig(enabled=False), randomization=RandomizationConfig(enabled=False)
    )


@pytest.fixture
def benchmark(monkeypatch):
    """`benchmark("exits")`: benchmarks/exits.py as a module, its siblings importable too."""
    monkeypatch.syspath_prepend(str(Path(__file__).parent.parent / "benchmarks"))
    return importlib.import_module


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
