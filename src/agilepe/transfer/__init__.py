"""Independent plants for sim-to-sim transfer: a rotor-level quadrotor in MuJoCo behind a
PX4-style rate controller, flown through the deployment runtime (needs `agilepe[transfer]`)."""
