"""AgilePE: agile quadrotor pursuit-evasion by self-play RL, in JAX."""

from agilepe.runtime import configure_xla

configure_xla()

__version__ = "0.1.0"
