"""Deployment latency: inference, observation building, mocap-to-command latency, loop jitter.

1. Inference: onnxruntime on one observation, the paper's 256×256 actor, N calls.
2. Observation: the runtime's observation builder (the environment's own code, jitted).
3. A real-time flight: `agilepe vehicle` in its own process, the runtime in this one at the
   policy's 62.5 Hz, for `--seconds` of policy flight; from its MCAP log: mocap-to-command
   latency (pose sample time → SET_ATTITUDE_TARGET sent) and the loop period's jitter.

    python benchmarks/deploy_latency.py [--calls 5000] [--seconds 15] [--json]

Targets (issue 15) on the 2-core development machine: inference p99 ≤ 1 ms, jitter p99 ≤ 2 ms.
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

from agilepe.deploy.export import export_policy
from agilepe.deploy.flightlog import FlightLog, read_log, summarize
from agilepe.deploy.mavlink import Px4Link
from agilepe.deploy.mocap import UdpMocap, UdpMocapSender
from agilepe.deploy.observe import ObservationBuilder
from agilepe.deploy.policy import OnnxPolicy
from agilepe.deploy.runtime import FlightConfig, MocapConfig, Runtime
from agilepe.env import EnvConfig, PursuitEvasion
from agilepe.policies import normalize as N
from agilepe.policies.networks import NetworkConfig, init_actor
from agilepe.rl.config import PPOConfig


def pct(x, q) -> float:
    return float(np.percentile(np.asarray(x), q))


def paper_policy(env: PursuitEvasion) -> OnnxPolicy:
    """A fresh (untrained, hovering) policy of the paper's size: what matters here is cost."""
    net = NetworkConfig()
    actor = init_actor(jax.random.PRNGKey(0), env.obs_dim, 4, net)
    # A zero head hovers exactly, so the flight lasts; the arithmetic is the same as trained.
    actor["Dense_0"]["kernel"] = actor["Dense_0"]["kernel"] * 0.0
    params = {"actor": actor, "obs_stats": N.init((env.obs_dim,))}
    return OnnxPolicy(export_policy(params, net, PPOConfig(), env.cfg, "pursuer", "bench"))


def time_calls(fn, calls: int) -> list[float]:
    out = []
    for _ in range(calls):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def flight(policy: OnnxPolicy, seconds: float, log_path: Path, priority: int) -> dict:
    """A real-time flight against `agilepe vehicle` in another process; its log's numbers."""
    mav, moc = free_port(), free_port()
    cfg = FlightConfig(
        mavlink=f"udpin:127.0.0.1:{mav}",
        hover_thrust=0.45,
        duration=seconds,
        mocap=MocapConfig(port=moc, bodies=(1, 2)),
        realtime_priority=priority,
    )
    mocap = UdpMocap(port=moc)
    link = Px4Link(cfg.mavlink)
    log = FlightLog(log_path, {"role": "pursuer"})
    runtime = Runtime(policy, cfg, mocap, link, log=log)
    vehicle = subprocess.Popen(
        [sys.executable, "-m", "agilepe", "vehicle", "--udp", f"127.0.0.1:{mav}",
         "--mocap", f"127.0.0.1:{moc}", "--start", "0", "-1.5", "--duration", str(seconds + 40)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    # A hovering opponent, published from a thread of this process at 120 Hz.
    import threading

    stop = threading.Event()
    opp = UdpMocapSender(("127.0.0.1", moc))

    def publish():
        while not stop.is_set():
            opp.send(2, time.monotonic(), [0.0, 1.0, 1.5], [1.0, 0.0, 0.0, 0.0])
            time.sleep(1 / 120)

    threading.Thread(target=publish, daemon=True).start()
    try:
        runtime.run(max_seconds=seconds + 60, operator=False)
    finally:
        stop.set()
        log.close()
        vehicle.terminate()
        vehicle.wait(10)
        link.close()
        mocap.close()
    ticks, events, _ = read_log(log_path)
    s = summarize(ticks, events)
    policy_ticks = [r for r in ticks if r.get("sent") == "rates"]
    tick_s = [r["tick_s"] for r in policy_ticks if isinstance(r.get("tick_s"), float)]
    s["tick_ms_p50"] = pct(tick_s, 50) * 1e3 if tick_s else None
    s["tick_ms_p99"] = pct(tick_s, 99) * 1e3 if tick_s else None
    return s


def main() -> None:
    """Measure and print."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--calls", type=int, default=5000, help="timed inference calls")
    ap.add_argument("--seconds", type=float, default=15.0, help="policy flight in real time")
    ap.add_argument(
        "--priority", type=int, default=0, help="SCHED_FIFO priority of the loop (0: normal)"
    )
    ap.add_argument("--json", action="store_true", help="print JSON")
    args = ap.parse_args()

    env = PursuitEvasion(EnvConfig())
    policy = paper_policy(env)
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(env.obs_dim,)).astype(np.float32)
    for _ in range(200):
        policy(obs)
    inference = time_calls(lambda: policy(obs), args.calls)

    builder = ObservationBuilder(env.cfg)
    pos, vel = rng.normal(size=(2, 3)), rng.normal(size=(2, 3))
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (2, 1))
    builder.observe(pos, quat, vel)
    observe = time_calls(lambda: builder.observe(pos, quat, vel), min(args.calls, 2000))

    with tempfile.TemporaryDirectory() as tmp:
        fl = flight(policy, args.seconds, Path(tmp) / "bench.mcap", args.priority)
    result = {
        "inference_ms_p50": pct(inference, 50) * 1e3,
        "inference_ms_p99": pct(inference, 99) * 1e3,
        "observation_ms_p50": pct(observe, 50) * 1e3,
        "observation_ms_p99": pct(observe, 99) * 1e3,
        "tick_ms_p50": fl["tick_ms_p50"],
        "tick_ms_p99": fl["tick_ms_p99"],
        "mocap_to_command_ms_p50": fl["latency_ms_p50"],
        "mocap_to_command_ms_p99": fl["latency_ms_p99"],
        "loop_period_ms_p50": fl["period_ms_p50"],
        "loop_jitter_ms_p99": fl["period_jitter_ms_p99"],
        "policy_ticks": fl["policy_ticks"],
        "flight_events": fl["events"],
        "network": "256x256 tanh (paper)",
        "realtime_priority": args.priority,
    }
    if args.json:
        print(json.dumps(result))
        return
    print(f"deployment latency ({result['policy_ticks']} policy ticks of real-time flight)")
    for k, v in result.items():
        if isinstance(v, float):
            print(f"  {k:28s} {v:8.3f}")
    print(f"  flight events: {result['flight_events'] or 'none'}")


if __name__ == "__main__":
    main()
