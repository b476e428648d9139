"""Open-loop CTBR flights of the MuJoCo plant: the command → response log a calibration fits.

`fly_ctbr` holds each command of a sequence for one control period and flies it through the
plant's PX4-style rate loop and motors, the path a policy's command takes in the sim-to-sim
benchmark (`agilepe.transfer.flight`): the setpoint reaches PX4 `command_latency` after it is
sent and is picked up at the next physics step, as `PlantVehicle` does. Nothing closes a
position or attitude loop around it: the excitation's doublets return the attitude to about
where it began, and the plant has no ground or walls, so drift is harmless (drag acts at the
centre of mass and never on the body rates).

`fly_calibration` flies the calibration manoeuvre the way a user flies it on a field: through
the deployment runtime (`agilepe deploy --policy calibration`), with mocap, the hold loop and
an MCAP log, which `agilepe calibrate` then reads.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from agilepe.transfer.params import PlantConfig


def fly_ctbr(
    commands: np.ndarray,
    control_dt: float,
    seed: int = 0,
    cfg: PlantConfig | None = None,
    gravity: float = 9.81,
    latency: bool = True,
    hover_thrust: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fly CTBR commands on the MuJoCo plant: (t (N,), rates (N, 3), thrust (N,)).

    commands (K, 4) [T m/s², ωx, ωy, ωz rad/s, FLU], command k sent at k·control_dt and held
    for control_dt; the plant starts hovering at rest. One sample per physics step
    (`cfg.physics_dt`, 2 ms), taken at the step's end, t in s from the first command:
    the true body rates (rad/s, FLU; an ideal gyro) and the mass-normalized collective rotor
    thrust (m/s², along body +z: an ideal accelerometer's specific force without the
    airframe's drag, which the simulator models apart from the actuator). `latency=False`
    leaves out the MAVLink link's `command_latency`; `seed` seeds the gyro noise the rate
    loop sees. `hover_thrust` is the one the sender believes (T → PX4's normalized thrust as
    T / g · hover_thrust, as `agilepe deploy` sends it); None: the plant's exact one.
    """
    from agilepe.transfer.mujoco_plant import MujocoPlant  # MuJoCo only when a flight is flown

    commands = np.asarray(commands, np.float64)
    if commands.ndim != 2 or commands.shape[1] != 4 or len(commands) == 0:
        raise ValueError(f"commands must be (K, 4) [T, ωx, ωy, ωz], got {commands.shape}")
    if not np.all(np.isfinite(commands)):
        raise ValueError("commands hold NaN or inf")
    plant = MujocoPlant(cfg, n=1, gravity=gravity, seed=seed)
    dt = plant.cfg.physics_dt
    per = round(control_dt / dt)
    if per < 1 or abs(per * dt - control_dt) > 1e-9:
        raise ValueError(f"physics_dt = {dt} must divide control_dt = {control_dt}")
    plant.reset(np.array([[0.0, 0.0, 100.0]]))  # high up: position is irrelevant here
    lag = plant.cfg.command_latency if latency else 0.0
    n = len(commands) * per
    rates, thrust = np.zeros((n, 3)), np.zeros(n)
    arrive = np.arange(len(commands)) * control_dt + lag
    active = -1
    for i in range(n):
        # The setpoints that have arrived by this step's start; the latest one flies.
        k = int(np.searchsorted(arrive, i * dt + 1e-9, side="right")) - 1
        if k != active and k >= 0:
            active = k
            if hover_thrust is None:
                plant.command(0, commands[k, 0], commands[k, 1:])
            else:
                plant.command_px4(0, commands[k, 0] / gravity * hover_thrust, commands[k, 1:])
        plant.step(1)
        rates[i] = plant.omega[0]
        thrust[i] = plant.thrust[0]
    return np.arange(1, n + 1) * dt, rates, thrust


def fly_calibration(
    log: str | Path,
    seconds: float,
    spec: str = "calibration",
    cfg: PlantConfig | None = None,
    seed: int = 0,
    hover_thrust: float | None = None,
    start: tuple[float, float, float] = (0.0, 0.0, 1.5),
) -> dict:
    """The calibration manoeuvre (`agilepe deploy --policy SPEC`) flown on the plant through
    the deployment runtime, logged to `log` (MCAP) as on a field: mocap poses at the plant's
    rate, noise and latency, the runtime's hold and excitation, PX4's side behind the link's
    latency. `hover_thrust`: the runtime's (PX4-normalized; the plant's exact one by default).
    Returns the runtime's phase when the manoeuvre ended (`landing` once it has flown all of
    `seconds`) and its safety events."""
    from agilepe.deploy.calibration_flight import CalibrationPolicy
    from agilepe.deploy.flightlog import FlightLog
    from agilepe.deploy.runtime import FlightConfig, MocapConfig, Runtime
    from agilepe.transfer.flight import T0, Clock, advance, physics_steps_per_tick
    from agilepe.transfer.mujoco_plant import MujocoPlant
    from agilepe.transfer.vehicle import Mocap, PlantVehicle

    policy = CalibrationPolicy(spec)
    sim_cfg = policy.info.env_config.sim
    cfg = cfg or PlantConfig()
    plant = MujocoPlant(cfg, n=1, gravity=sim_cfg.gravity, seed=seed)
    plant.reset(np.array([start]))  # level, facing +x (yaw 0)
    clock = Clock()
    mocap = Mocap(plant, cfg.mocap, [1], clock, seed=seed + 1)
    vehicle = PlantVehicle(plant, 0, clock, sim_cfg)
    hover = plant.airframe.hover_thrust(sim_cfg.gravity) if hover_thrust is None else hover_thrust
    flight = FlightConfig(
        hover_thrust=hover,
        start=tuple(start),
        start_yaw=0.0,
        duration=seconds,
        settle=0.5,
        preflight_stream=0.1,
        mocap=MocapConfig(bodies=(1,)),
    )
    out = FlightLog(log, {"role": policy.info.role, "policy": spec})
    runtime = Runtime(policy, flight, mocap.feed(), vehicle, log=out, clock=clock)
    period = sim_cfg.control_dt
    per_tick = physics_steps_per_tick(cfg, period)
    flown = False
    try:
        for tick in range(round((seconds + 30.0) / period)):
            clock.t = T0 + tick * period
            runtime.tick(clock.t)
            flown |= runtime.phase == "policy"
            if runtime.phase == "done" or (flown and runtime.phase != "policy"):
                break
            advance(plant, per_tick, clock, mocap, [vehicle])
    finally:
        out.close()
    return {
        "phase": runtime.phase,
        "events": [f"{e.fault}: {e.detail}" for e in runtime.safety.events],
    }
