"""Deployment: ONNX export, the onboard runtime, PX4 offboard over MAVLink, a simulated vehicle.

Frames, export, estimation, safety, transport and logs each live in their own module; the
observation is built by the environment's own code (`agilepe.env`), never a copy.
"""
