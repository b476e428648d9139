"""AgilePE: agile quadrotor pursuit-evasion by self-play RL, in JAX."""

__version__ = "0.1.0"
