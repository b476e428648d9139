"""A deployed match end to end: two simulated vehicles, two runtimes, mocap over UDP.

`run_match` flies it either in real time (four processes: two `SimVehicle`s, two `Runtime`s,
talking MAVLink and mocap over loopback UDP, as on a real field) or in lockstep (one process,
a shared fake clock, the same sockets), and `sim_match` plays the same match in the pure
simulator: the environment's own step from the same start poses, with the same ONNX policies.
The in-FOV rate of both is the pursuer's share of policy ticks with the evader in its nominal
cone (the environment's `visible`).
"""

from __future__ import annotations

import math
import socket
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agilepe.cli_support import check_writable

START_P = (0.0, -1.5, 1.5)
START_E = (0.0, 1.5, 1.5)
YAW = math.pi / 2  # both face +y: the pursuer looks at the evader's back


@dataclass(frozen=True)
class MatchResult:
    """What a match measured."""

    seen: list[bool]
    """Per policy tick (or simulator step): the evader in the pursuer's nominal cone."""
    events: list[str]
    logs: list[str]

    @property
    def policy_ticks(self) -> int:
        """Ticks the policy flew."""
        return len(self.seen)

    def rate(self, n: int | None = None) -> float:
        """In-FOV rate over the first `n` ticks (all by default)."""
        x = self.seen[:n] if n is not None else self.seen
        return float(np.mean(x)) if len(x) else 0.0


def free_ports(n: int) -> list[int]:
    """n distinct free UDP ports on the loopback."""
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def _in_fov(env, own_pos, own_quat, opp_pos, obstacles) -> np.ndarray:
    from agilepe.env.visibility import visible

    v = visible(
        np.asarray(own_pos, np.float32),
        np.asarray(own_quat, np.float32),
        np.asarray(opp_pos, np.float32),
        np.asarray(obstacles, np.float32).reshape(-1, 4),
        env.nominal_half_angle,
        env.cfg.detection_range,
    )
    return np.asarray(v)


def sim_match(pursuer, evader, duration: float, obstacles=()) -> MatchResult:
    """The same match in the pure simulator (nominal dynamics, actuator on), same start poses."""
    import jax
    import jax.numpy as jnp

    from agilepe import sim
    from agilepe.env import PursuitEvasion
    from agilepe.sim import quaternion as Q

    env = PursuitEvasion(pursuer.info.env_config)
    params = env.default_params().replace(randomization=jnp.float32(0.0))
    _, state = jax.jit(env.reset)(jax.random.PRNGKey(0), params)  # compiled: op by op is slow
    pos = jnp.asarray([START_P, START_E], jnp.float32)
    yaw = jnp.full((2,), YAW, jnp.float32)
    quat = Q.from_euler(jnp.zeros(2), jnp.zeros(2), yaw)
    cyl = jnp.asarray(np.asarray(obstacles, np.float32).reshape(-1, 4))
    nominal = state.drones.params
    drones = sim.reset(jax.random.PRNGKey(0), env.cfg.sim, pos, quat, params=nominal)
    from agilepe.deploy.observe import ObservationBuilder

    # The first observation as the runtime builds it at the handover: same code, same start.
    builder = ObservationBuilder(env.cfg, np.asarray(cyl))
    state = state.replace(
        drones=drones,
        obstacles=cyl,
        history=builder.history,
        opp_attitude=builder.attitude,
        since_seen=builder.since,
    )
    _, vis, _ = env.sight(drones.pos, drones.quat, cyl, env.nominal_half_angle)
    h, att, s = env.perceive(
        drones.pos,
        drones.vel,
        drones.quat,
        vis,
        state.history,
        state.opp_attitude,
        state.since_seen,
    )
    state = state.replace(history=h, opp_attitude=att, since_seen=s)
    step = jax.jit(env.advance)
    observe = jax.jit(env.observe)
    seen, n = [], round(duration / env.cfg.sim.control_dt)
    for _ in range(n):
        obs = np.asarray(observe(state))
        a_p, _ = pursuer(obs[0])
        a_e, _ = evader(obs[1])
        d = state.drones
        seen.append(bool(_in_fov(env, d.pos[0], d.quat[0], d.pos[1], cyl)))
        state, _, done, _ = step(state, jnp.asarray(np.stack([a_p, a_e])))
        if bool(done):
            break
    return MatchResult(seen, [], [])


def _flight_cfg(
    role: str,
    mav_port: int,
    mocap_port: int,
    duration: float,
    handover_at: float,
    log: str,
    priority: int = 0,
):
    from agilepe.deploy.runtime import FlightConfig, MocapConfig
    from agilepe.deploy.safety import SafetyConfig

    return FlightConfig(
        mavlink=f"udpin:127.0.0.1:{mav_port}",
        target_system=1 if role == "pursuer" else 2,
        hover_thrust=0.45,
        start=START_P if role == "pursuer" else START_E,
        start_yaw=YAW,
        duration=duration,
        handover_at=handover_at,
        log=log,
        mocap=MocapConfig(port=mocap_port, bodies=(1, 2)),
        # Four real-time processes share two loaded cores with other work here: a vehicle
        # process is sometimes descheduled for 100-200 ms, which on a flight computer would be a
        # fault. The demo allows 300 ms; the default (100 ms) is for real flights.
        safety=SafetyConfig(stale_after=0.3),
        # The vehicles' processes start after the runtimes and compile first.
        mocap_timeout=STARTUP,
        realtime_priority=priority,
    )


def _vehicle_cfg(role: str):
    from agilepe.deploy.vehicle import VehicleConfig

    start = START_P if role == "pursuer" else START_E
    return VehicleConfig(
        system_id=1 if role == "pursuer" else 2, start=(start[0], start[1], 0.0), start_yaw=YAW
    )


def _runtime(policy_path, cfg, clock=None, env_cfg=None):
    from agilepe.deploy.flightlog import FlightLog
    from agilepe.deploy.mavlink import Px4Link
    from agilepe.deploy.mocap import UdpMocap
    from agilepe.deploy.runtime import Runtime
    from agilepe.deploy.scripted import load_policy

    policy = load_policy(policy_path, env_cfg)
    mocap = UdpMocap(port=cfg.mocap.port, clock=clock)
    link = Px4Link(cfg.mavlink, target_system=cfg.target_system, clock=clock)
    info = policy.info
    meta = {"role": info.role, "source_run": info.source_run, "config_hash": info.config_hash}
    log = FlightLog(cfg.log, meta) if cfg.log else None
    return Runtime(policy, cfg, mocap, link, log=log, clock=clock)


def match_from_logs(pursuer_log: str, env_cfg, obstacles=()) -> tuple[list[bool], list[str]]:
    """(in-FOV per policy tick, events) from the pursuer runtime's flight log."""
    from agilepe.deploy.flightlog import read_log
    from agilepe.env import PursuitEvasion

    env = PursuitEvasion(env_cfg)
    ticks, events, _ = read_log(pursuer_log)
    policy = [r for r in ticks if r.get("sent") == "rates"]
    seen = [bool(_in_fov(env, r["pos"], r["quat"], r["opponents"][0], obstacles)) for r in policy]
    return seen, [e["event"] for e in events]


def run_match(
    pursuer_path: str,
    evader_path: str,
    duration: float,
    out_dir: str | Path,
    lockstep: bool = False,
    settle_time: float = 7.0,
    priority: int = 0,
) -> MatchResult:
    """Fly the match with two vehicles and two runtimes; logs go to `out_dir`."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    logs = [str(out_dir / "pursuer.mcap"), str(out_dir / "evader.mcap")]
    mav_p, mav_e, moc_p, moc_e = free_ports(4)
    from agilepe.deploy.scripted import load_policy

    env_cfg = load_policy(pursuer_path).info.env_config
    if lockstep:
        _lockstep(
            pursuer_path, evader_path, duration, logs, (mav_p, mav_e, moc_p, moc_e), settle_time
        )
    else:
        ports = (mav_p, mav_e, moc_p, moc_e)
        _realtime(pursuer_path, evader_path, duration, logs, ports, out_dir, priority)
    seen, events = match_from_logs(logs[0], env_cfg)
    return MatchResult(seen, events, logs)


STARTUP = 40.0
"""Seconds from launch to the synchronized handover in real time: four processes import JAX,
compile, take off and settle (about 25 s on the loaded 2-core development machine)."""


def _realtime(
    pursuer_path, evader_path, duration, logs, ports, out_dir: Path, priority: int = 0
) -> None:
    """Four processes of the real commands: `agilepe vehicle` × 2 and `agilepe deploy` × 2."""
    import subprocess
    import sys

    from agilepe.config import dump_yaml

    mav_p, mav_e, moc_p, moc_e = ports
    handover = time.monotonic() + STARTUP
    run = [sys.executable, "-m", "agilepe"]
    runtimes, vehicles = [], []
    for role, path, mav, moc, log in (
        ("pursuer", pursuer_path, mav_p, moc_p, logs[0]),
        ("evader", evader_path, mav_e, moc_e, logs[1]),
    ):
        yaml_path = out_dir / f"flight-{role}.yaml"
        dump_yaml(_flight_cfg(role, mav, moc, duration, handover, log, priority), yaml_path)
        out = open(out_dir / f"runtime-{role}.txt", "w")
        cmd = [*run, "deploy", "--policy", str(path), "--config", str(yaml_path)]
        if str(path).startswith("scripted:"):
            env_yaml = out_dir / "env.yaml"
            from agilepe.deploy.scripted import load_policy

            dump_yaml(load_policy(pursuer_path).info.env_config, env_yaml)
            cmd += ["--env-config", str(env_yaml)]
        runtimes.append(subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT))
    time.sleep(1.0)  # the runtimes' sockets are bound before the vehicles send to them
    for role, mav in (("pursuer", mav_p), ("evader", mav_e)):
        v = _vehicle_cfg(role)
        out = open(out_dir / f"vehicle-{role}.txt", "w")
        cmd = [*run, "vehicle", "--udp", f"127.0.0.1:{mav}", "--system-id", str(v.system_id),
               "--start", str(v.start[0]), str(v.start[1]), "--yaw", str(v.start_yaw),
               "--mocap", f"127.0.0.1:{moc_p}", "--mocap", f"127.0.0.1:{moc_e}",
               "--duration", str(STARTUP + duration + 30.0), "--priority", str(priority)]  # fmt: skip
        vehicles.append(subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT))
    try:
        for p in runtimes:
            p.wait(timeout=STARTUP + duration + 60.0)
    finally:
        for p in runtimes + vehicles:
            if p.poll() is None:
                p.terminate()
        for p in runtimes + vehicles:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()


def _lockstep(pursuer_path, evader_path, duration, logs, ports, settle_time) -> None:
    """Both vehicles and runtimes in one process on a shared fake clock (deterministic)."""
    from agilepe.deploy.vehicle import SimVehicle

    class Clock:
        t = 1000.0

        def __call__(self):
            return self.t

    clock = Clock()
    mav_p, mav_e, moc_p, moc_e = ports
    handover = clock.t + settle_time
    p_rt = _runtime(
        pursuer_path, _flight_cfg("pursuer", mav_p, moc_p, duration, handover, logs[0]), clock
    )
    e_cfg = _flight_cfg("evader", mav_e, moc_e, duration, handover, logs[1])
    rts = [p_rt, _runtime(evader_path, e_cfg, clock, env_cfg=p_rt.policy.info.env_config)]
    mocap = [("127.0.0.1", moc_p), ("127.0.0.1", moc_e)]
    vehicles = [
        SimVehicle(_vehicle_cfg("pursuer"), f"udpout:127.0.0.1:{mav_p}", mocap, clock),
        SimVehicle(_vehicle_cfg("evader"), f"udpout:127.0.0.1:{mav_e}", mocap, clock),
    ]
    k = 0
    while any(rt.phase != "done" for rt in rts) and k < 200_000:
        clock.t += 0.008
        for v in vehicles:
            v.step()
        if k % 2 == 1:
            for rt in rts:
                if rt.phase != "done":
                    rt.tick()
        k += 1
    for rt in rts:
        rt.log.close()
        rt.link.close()
        rt.mocap.close()
    for v in vehicles:
        v.close()


TOLERANCE = {"lockstep": 0.05, "realtime": 0.15}
"""Largest |deployed − simulated| in-FOV rate accepted. Lockstep differs from the pure
simulator only by estimation (velocity fitted to 5 poses lags ~17 ms), the vehicle's 8 ms
steps and the hovering (not resting) handover state; real time adds unsynchronized loops (up
to one 16 ms tick between the two runtimes), scheduling jitter and mocap latency. The policies
close the loop on what they see, so small differences can grow over 20 s."""


RANDOM_GAIN = 1.0
"""Head gain of the demo's fresh random policies: they drift and turn, and stay in the air."""


def resolve_policy(spec: str | None, role: str, out_dir: Path, seed: int) -> str:
    """An ONNX path for `spec`: an .onnx file as is, a run directory exported, or (None) a fresh
    random policy of the project's network, its head scaled up so that it moves."""
    from agilepe.deploy.export import export_run

    target = out_dir / f"{role}.onnx"
    if spec is not None and (spec.endswith(".onnx") or spec.startswith("scripted:")):
        return spec
    if spec is not None:
        export_run(spec, role, target, force=True)
        return str(target)
    import jax
    import onnx

    from agilepe.deploy.export import export_policy
    from agilepe.env import EnvConfig, PursuitEvasion
    from agilepe.policies import normalize as N
    from agilepe.policies.networks import NetworkConfig, init_actor
    from agilepe.rl.config import PPOConfig

    env = PursuitEvasion(EnvConfig())
    net = NetworkConfig(actor_hidden=(64, 64))
    key = jax.random.fold_in(jax.random.PRNGKey(seed), 0 if role == "pursuer" else 1)
    actor = init_actor(key, env.obs_dim, 4, net)
    # The 0.01 init head makes a fresh policy hover in place; ×GAIN gives it a path of its own.
    actor["Dense_0"]["kernel"] = actor["Dense_0"]["kernel"] * RANDOM_GAIN
    params = {"actor": actor, "obs_stats": N.init((env.obs_dim,))}
    onnx.save(export_policy(params, net, PPOConfig(), env.cfg, role, source="random"), target)
    return str(target)


def check_spec(spec: str | None, role: str) -> None:
    """Refuse a policy name that cannot be loaded, with the message of `agilepe eval`."""
    from agilepe.config import ConfigError
    from agilepe.rl.run import load_spec

    if spec is None:
        return
    if spec.endswith(".onnx"):
        if not Path(spec).is_file():
            raise ConfigError(f"--{role} {spec}: no such ONNX file")
        return
    load_spec(spec, role)


def demo(
    pursuer, evader, duration: float, out, lockstep: bool = False, seed: int = 0, priority: int = 0
) -> dict:
    """`agilepe deploy-demo`: the deployed match and the same match in pure simulation."""

    out = Path(out)
    for spec, role in ((pursuer, "pursuer"), (evader, "evader")):
        check_spec(spec, role)  # before anything is written
    check_writable(out, "--out")
    out.mkdir(parents=True, exist_ok=True)
    p_path = resolve_policy(pursuer, "pursuer", out, seed)
    e_path = resolve_policy(evader, "evader", out, seed)
    from agilepe.deploy.scripted import load_policy

    pursuer_policy = load_policy(p_path)
    env_cfg = pursuer_policy.info.env_config
    sim = sim_match(pursuer_policy, load_policy(e_path, env_cfg), duration)
    deployed = run_match(p_path, e_path, duration, out, lockstep=lockstep, priority=priority)
    mode = "lockstep" if lockstep else "realtime"
    # Compared over the ticks both flew: a failsafe ends the deployed match, a crash the sim.
    n = min(deployed.policy_ticks, sim.policy_ticks)
    diff = abs(deployed.rate(n) - sim.rate(n))
    return {
        "policies": {"pursuer": p_path, "evader": e_path},
        "mode": mode,
        "deployed_in_fov": deployed.rate(n),
        "deployed_ticks": deployed.policy_ticks,
        "sim_in_fov": sim.rate(n),
        "sim_ticks": sim.policy_ticks,
        "compared_ticks": n,
        "difference": diff,
        "tolerance": TOLERANCE[mode],
        "within_tolerance": diff <= TOLERANCE[mode],
        "events": deployed.events,
        "logs": deployed.logs,
    }
