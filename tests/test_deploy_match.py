"""End to end: two vehicles, two runtimes, a match; logs; the deploy commands on the CLI."""

import json

import jax
import numpy as np
import pytest

from agilepe.cli import main
from agilepe.deploy.demo import TOLERANCE, demo
from agilepe.deploy.flightlog import read_log, summarize
from agilepe.deploy.safety import Safety, SafetyConfig


@pytest.fixture(scope="module")
def lockstep_demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    # A learned-style (ONNX) pursuer against a cone-limited scripted evader through its runtime.
    return demo(None, "scripted:flee", duration=6.0, out=out, lockstep=True, seed=0), out


def test_lockstep_match_agrees_with_simulation(lockstep_demo):
    r, _ = lockstep_demo
    assert r["compared_ticks"] > 100
    assert r["difference"] <= TOLERANCE["lockstep"]
    assert 0.0 < r["sim_in_fov"] < 1.0  # the rate moves: the comparison is not trivial
    assert r["policies"]["evader"] == "scripted:flee"


def test_flight_logs_hold_every_tick(lockstep_demo):
    r, _ = lockstep_demo
    ticks, events, meta = read_log(r["logs"][0])
    assert meta["role"] == "pursuer"
    policy = [t for t in ticks if t["sent"] == "rates"]
    assert len(policy) == r["deployed_ticks"]
    t = policy[0]
    for key in ("obs", "action", "ctbr", "thrust_px4", "rates_frd", "pos", "vel", "quat"):
        assert key in t
    assert len(t["obs"]) == 109 and len(t["ctbr"]) == 4  # obs_dim of the default 1v1 env
    # Timestamps increase by one control period in lockstep.
    dt = np.diff([x["t"] for x in policy])
    assert np.allclose(dt, 0.016, atol=1e-6)
    assert [e["event"] for e in events] == r["events"]
    s = summarize(ticks, events)
    assert s["phases"][0] == "preflight" and s["policy_ticks"] == len(policy)


def test_flightlog_command(lockstep_demo, tmp_path, capsys):
    r, _ = lockstep_demo
    png = tmp_path / "f.png"
    assert main(["flightlog", r["logs"][0], "--out", str(png), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["policy_ticks"] == r["deployed_ticks"] and png.stat().st_size > 10_000
    assert main(["flightlog", str(tmp_path / "missing.mcap")]) == 2
    (tmp_path / "junk.mcap").write_bytes(b"not mcap")
    assert main(["flightlog", str(tmp_path / "junk.mcap")]) == 2
    err = capsys.readouterr().err
    assert "no such flight log" in err and "not a readable" in err and "Traceback" not in err


def test_deploy_command_errors(tmp_path, capsys):
    assert main(["deploy", "--policy", str(tmp_path / "none.onnx")]) == 2
    (tmp_path / "bad.yaml").write_text("duration: -3\n")
    (tmp_path / "p.onnx").write_bytes(b"junk")
    assert main(["deploy", "--policy", str(tmp_path / "p.onnx")]) == 2
    err = capsys.readouterr().err
    assert "no such policy file" in err and "not an ONNX model" in err and "Traceback" not in err


def test_safety_layer_units():
    s = Safety(SafetyConfig(max_overruns=3), (6.0, 6.0, 3.0))
    assert s.check_obs(0.0, np.zeros(5)) and not s.check_obs(0.0, np.array([0.0, np.nan]))
    assert s.response.name == "HOLD"
    s = Safety(SafetyConfig(), (6.0, 6.0, 3.0))
    assert not s.check_cmd(0.0, np.array([np.inf, 0, 0, 0]), (0.0, 24.5), (3.2, 3.2, 3.2))
    s = Safety(SafetyConfig(), (6.0, 6.0, 3.0))
    assert not s.check_cmd(0.0, np.array([30.0, 0, 0, 0]), (0.0, 24.5), (3.2, 3.2, 3.2))
    assert s.events[-1].fault == "cmd_limits"
    s = Safety(SafetyConfig(max_overruns=3), (6.0, 6.0, 3.0))
    for k in range(3):
        s.begin_tick()
        s.check_timing(k, 0.02, 0.016)  # three ticks 20 ms late in a 16 ms loop
    assert s.response.name == "HOLD" and s.events[-1].fault == "loop_overrun"
    s = Safety(SafetyConfig(), (6.0, 6.0, 3.0))
    s.check_timing(0, 0.002, 0.016)  # on time enough: nothing
    assert s.events == [] and s.response.name == "NONE"
    # A moving vehicle is fenced by where it would stop, a resting one by where it is.
    assert not s.outside(s.stopping_point(np.array([2.0, 0, 1.5]), np.zeros(3)))
    assert s.outside(s.stopping_point(np.array([2.0, 0, 1.5]), np.array([4.0, 0, 0])))


@pytest.mark.slow
def test_realtime_match(tmp_path):
    """The real commands in four processes, 20 s of real time (about 90 s in all).

    The loops run under SCHED_FIFO (as on a flight computer): other jobs on this shared 2-core
    machine otherwise deschedule a vehicle for hundreds of milliseconds (a stale-mocap land)."""
    r = demo(None, None, duration=20.0, out=tmp_path, lockstep=False, seed=0, priority=10)
    assert r["compared_ticks"] > 100
    assert r["difference"] <= TOLERANCE["realtime"], r
    ticks, events, _ = read_log(r["logs"][0])
    assert summarize(ticks, events)["phases"][-1] in ("landing", "policy")


def test_scripted_policy_interface():
    from agilepe.deploy.scripted import load_policy

    evader = load_policy("scripted:flee")
    assert evader.info.role == "evader" and evader.info.agent_index == 1
    with pytest.raises(Exception, match="omniscient"):
        load_policy("scripted:flee:omniscient")


def test_a_runtime_script_keeps_its_heading_where_the_policies_leave_it_out():
    """The runtime has no simulator state to read a script's yaw from, so a script flown with
    `observe_heading: false` observes its heading itself, and acts."""
    from agilepe.deploy.scripted import ScriptedRuntimePolicy
    from agilepe.env import EnvConfig, PursuitEvasion

    evader = ScriptedRuntimePolicy("scripted:flee", EnvConfig(observe_heading=False))
    assert evader.info.env_config.observe_heading
    env = PursuitEvasion(evader.info.env_config)
    obs = np.asarray(env.reset(jax.random.PRNGKey(0))[0])[evader.agent]
    action, ctbr = evader(obs)
    assert action.shape == (4,) and np.all(np.isfinite(ctbr))
