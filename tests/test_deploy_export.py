"""ONNX export: parity with the JAX policy path, metadata, and the `agilepe export` command."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import onnx
import pytest
from deploy_support import random_params, record_episode

from agilepe.cli import main
from agilepe.deploy.export import config_hash, export_policy, max_abs
from agilepe.deploy.policy import OnnxPolicy
from agilepe.env import EnvConfig, PursuitEvasion
from agilepe.policies.learned import LearnedPolicy, action_offset
from agilepe.policies.networks import NetworkConfig
from agilepe.rl.config import PPOConfig
from agilepe.sim.commands import action_to_ctbr, clip_action

TOL = 1e-5


def observations(env, n, seed=0):
    """Observations from the environment, noisy ones, and extremes that saturate the clips."""
    rec, _ = record_episode(env, seed, steps=64)
    real = rec["obs"].reshape(-1, env.obs_dim)
    rng = np.random.default_rng(seed)
    d = env.obs_dim
    noisy = real[rng.integers(0, len(real), n)] + rng.normal(0, 1, (n, d)) * 3
    extreme = rng.choice([-1e6, -1e3, -50.0, 0.0, 50.0, 1e3, 1e6], (n // 4, d))
    inf = np.where(rng.random((64, d)) < 0.2, np.inf, 0.0) * rng.choice([-1, 1], (64, d))
    return np.concatenate([real, noisy, extreme, inf]).astype(np.float32)


def jax_path(policy, params, env, obs):
    a = policy.forward(params, jnp.asarray(obs), jax.random.PRNGKey(0)) + action_offset(env)
    action = clip_action(a)
    thrust, rates = action_to_ctbr(a, env.cfg.sim)
    return np.asarray(action), np.concatenate([np.asarray(thrust)[:, None], rates], -1)


def ctbr_error(got, want, sim_cfg):
    """Largest error in command units: thrust over its half-range, rates over ω_max.

    The CTBR is an affine image of the action (×12.3 m/s² for thrust), so float32 rounding
    of the action shows up scaled; in these units the bound is the action's own."""
    scale = np.array([(sim_cfg.thrust_max - sim_cfg.thrust_min) / 2, *sim_cfg.rate_max])
    return max_abs(got / scale, want / scale)


CASES = [
    ("paper", NetworkConfig(), PPOConfig()),
    (
        "relu-ln",
        NetworkConfig(actor_hidden=(64, 32, 16), activation="relu", layer_norm=True),
        PPOConfig(),
    ),
    (
        "elu-raw",
        NetworkConfig(actor_hidden=(48,), activation="elu"),
        PPOConfig(normalize_observations=False),
    ),
    (
        "silu",
        NetworkConfig(actor_hidden=(32, 32), activation="silu", init="lecun"),
        PPOConfig(obs_clip=3.0),
    ),
]


@pytest.mark.parametrize("name,net,ppo", CASES, ids=[c[0] for c in CASES])
def test_onnx_matches_jax(name, net, ppo):
    env = PursuitEvasion(EnvConfig(num_obstacles=2))
    params = random_params(jax.random.PRNGKey(len(name)), env, net)
    model = export_policy(params, net, ppo, env.cfg, "pursuer", source="test")
    obs = observations(env, 4096 if name == "paper" else 1024)
    policy = LearnedPolicy("pursuer", net, ppo, deterministic=True)
    want_action, want_ctbr = jax_path(policy, params, env, obs)
    got_action, got_ctbr = OnnxPolicy(model)(obs)
    assert got_action.dtype == np.float32 and got_ctbr.shape == (len(obs), 4)
    assert max_abs(got_action, want_action) <= TOL
    assert ctbr_error(got_ctbr, want_ctbr, env.cfg.sim) <= TOL
    # The test means something: actions reach both clips and the interior.
    assert np.any(want_action == 1.0) and np.any(want_action == -1.0)
    assert np.mean(np.abs(want_action) < 0.99) > 0.05
    s = env.cfg.sim
    assert np.all((got_ctbr[:, 0] >= s.thrust_min) & (got_ctbr[:, 0] <= s.thrust_max))
    assert np.all(np.abs(got_ctbr[:, 1:]) <= np.asarray(s.rate_max, np.float32))


def test_untrained_policy_hovers():
    env = PursuitEvasion(EnvConfig())
    net = NetworkConfig(actor_hidden=(16,))
    params = random_params(jax.random.PRNGKey(1), env, net, head_scale=0.0)
    _, ctbr = OnnxPolicy(export_policy(params, net, PPOConfig(), env.cfg, "evader"))(
        np.zeros((3, env.obs_dim), np.float32)
    )
    assert np.allclose(ctbr[:, 0], env.cfg.sim.gravity, atol=1e-5)
    assert np.allclose(ctbr[:, 1:], 0.0)


def test_metadata_round_trips():
    cfg = EnvConfig(num_pursuers=2, num_evaders=1, history=4)
    env = PursuitEvasion(cfg)
    net = NetworkConfig(actor_hidden=(8,))
    model = export_policy(
        random_params(jax.random.PRNGKey(2), env, net), net, PPOConfig(), cfg, "evader", "runs/x"
    )
    info = OnnxPolicy(onnx.load_from_string(model.SerializeToString())).info
    assert info.role == "evader" and info.agent_index == 2
    assert info.env_config == cfg
    assert info.obs_dim == env.obs_dim
    assert info.control_dt == cfg.sim.control_dt
    assert info.obs_layout == [tuple(x) for x in env.describe_observation()]
    assert info.config_hash == config_hash(cfg) and info.source_run == "runs/x"


def write_run(run_dir, role="pursuer", seed=0):
    """A run directory whose checkpoint holds fresh (random) policy weights for `role`.

    Laid out as `TrainRun.save` lays it out (checked against a real run by the slow test
    below), without compiling a trainer."""
    from agilepe.config import to_dict
    from agilepe.rl import checkpoint as C
    from agilepe.rl.config_train import load_config
    from agilepe.rl.run import FORMAT

    cfg = load_config("quick", None, ["net.actor_hidden=[16, 16]", f"role={role}"])
    params = random_params(jax.random.PRNGKey(seed), PursuitEvasion(cfg.env), cfg.net)
    stats = params["obs_stats"]
    train = {
        "actor_params": params["actor"],
        "obs_stats": {"mean": stats.mean, "var": stats.var, "count": stats.count},
    }
    meta = {"format": FORMAT, "iteration": 0, "config": to_dict(cfg), "learners": {}}
    C.save(run_dir, "final", {role: {"train": train}}, meta)
    return run_dir


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    return write_run(tmp_path_factory.mktemp("run") / "r")


def check_export(run_dir, out):
    """Export `run_dir`'s pursuer through the CLI and compare it with the JAX policy."""
    from agilepe.rl.run import load_learned

    assert main(["export", str(run_dir), "--role", "pursuer", "--out", str(out)]) == 0
    policy = OnnxPolicy(out)
    assert policy.info.source_run == str(run_dir) and len(policy.info.config_hash) == 64
    jpolicy, params, cfg = load_learned(run_dir, "pursuer")
    env = PursuitEvasion(cfg.env)
    obs = observations(env, 256)
    want_action, want_ctbr = jax_path(jpolicy, params, env, obs)
    got_action, got_ctbr = policy(obs)
    assert max_abs(got_action, want_action) <= TOL
    assert ctbr_error(got_ctbr, want_ctbr, cfg.env.sim) <= TOL


@pytest.mark.slow
def test_export_of_a_trained_run(tmp_path):
    """Two iterations of real training, exported: the checkpoint layout write_run assumes."""
    from agilepe.rl.config_train import load_config
    from agilepe.rl.run import TrainRun

    sets = [
        "ppo.num_envs=8",
        "ppo.num_steps=8",
        "ppo.minibatches=2",
        "ppo.epochs=1",
        "net.actor_hidden=[16, 16]",
        "net.critic_hidden=[16]",
        "checkpoint_every=1",
        "tensorboard=false",
        "evader_opponent=scripted:hover",
    ]
    TrainRun.create(load_config("quick", None, sets), tmp_path / "r").train(max_iterations=2)
    check_export(tmp_path / "r", tmp_path / "p.onnx")


def test_export_command(tiny_run, tmp_path, capsys):
    out = tmp_path / "pursuer.onnx"
    check_export(tiny_run, out)
    # Refuses to overwrite, with a message and no traceback.
    capsys.readouterr()
    assert main(["export", str(tiny_run), "--role", "pursuer", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "exists" in err and "--force" in err and "Traceback" not in err
    assert main(["export", str(tiny_run), "--role", "pursuer", "--out", str(out), "--force"]) == 0


@pytest.mark.parametrize(
    "args,needle",
    [
        (["export", "/nonexistent/run", "--out", "{tmp}/x.onnx"], "no such directory"),
        (["export", "{run}", "--role", "evader", "--out", "{tmp}/e.onnx"], "no evader"),
        (["export", "{run}", "--out", "/nonexistent/dir/p.onnx"], "not a directory"),
    ],
)
def test_export_errors(tiny_run, tmp_path, capsys, args, needle):
    args = [a.format(run=tiny_run, tmp=tmp_path) for a in args]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


def test_export_prints_summary(tiny_run, tmp_path, capsys):
    out = tmp_path / "p.onnx"
    assert main(["export", str(tiny_run), "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["path"] == str(out) and summary["obs_dim"] > 0
