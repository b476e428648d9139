"""Calibrate the simulator's actuator model (delay, time constant, gain) from flight logs."""
