"""Helpers shared by the deployment tests: recorded episodes and random policies."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from agilepe.deploy.mocap import pack
from agilepe.env import PursuitEvasion
from agilepe.policies import normalize as N
from agilepe.policies.networks import init_actor
from agilepe.sim.commands import hover_action

_init_actor = jax.jit(init_actor, static_argnums=(1, 2, 3))


def random_params(key, env, net, head_scale=60.0):
    """Fresh actor weights with a head large enough that actions span and leave [−1, 1]."""
    k_actor, k_mean, k_var, k_ln = jax.random.split(key, 4)
    actor = _init_actor(k_actor, env.obs_dim, 4, net)
    # Orthogonal init scales the head by 0.01, LeCun does not: scale both to the same size.
    head_scale = head_scale * (0.01 if net.init == "lecun" else 1.0)
    actor["Dense_0"]["kernel"] = actor["Dense_0"]["kernel"] * head_scale
    if net.layer_norm:
        for k in range(len(net.actor_hidden)):
            ln = actor["MLP_0"][f"LayerNorm_{k}"]
            ln["scale"] = 1.0 + 0.3 * jax.random.normal(k_ln, ln["scale"].shape)
            ln["bias"] = 0.1 * jax.random.normal(k_ln, ln["bias"].shape)
    d = env.obs_dim
    stats = N.RunningStats(
        mean=jax.random.normal(k_mean, (d,)) * 2.0,
        var=jnp.exp(jax.random.normal(k_var, (d,)) * 2.0),
        count=jnp.float32(1e6),
    )
    return {"actor": actor, "obs_stats": stats}


@functools.partial(jax.jit, static_argnums=(0, 2))
def _rollout(env: PursuitEvasion, key, steps: int, action_scale):
    """One arena, `steps` control steps of smooth random actions (no auto-reset surprises)."""
    obs0, state0 = env.reset(key)

    def body(carry, k):
        state, obs, prev = carry
        k1, k2 = jax.random.split(k)
        a = jnp.clip(prev + 0.3 * jax.random.normal(k1, prev.shape), -1, 1) * action_scale
        # A steady yaw sweeps the FOV cone, so opponents come into view and leave it.
        a = a + hover_action(env.cfg.sim) + jnp.array([0.0, 0.0, 0.0, 0.6])
        nobs, nstate, _, done, _ = env.step(k2, state, a)
        d = state.drones
        rec = {"obs": obs, "pos": d.pos, "quat": d.quat, "vel": d.vel, "action": a, "done": done}
        return (nstate, nobs, a), rec

    init = (state0, obs0, jnp.zeros((env.num_agents, 4)))
    _, rec = jax.lax.scan(body, init, jax.random.split(key, steps))
    return rec, state0.obstacles


def record_episode(env: PursuitEvasion, seed: int = 0, steps: int = 200, action_scale=0.4):
    """A recorded episode: per step the observation and the true state it was built from,
    and the action then taken; cut at the first episode end (the env resets after it)."""
    rec, obstacles = _rollout(env, jax.random.PRNGKey(seed), steps, action_scale)
    rec = {k: np.asarray(v) for k, v in rec.items()}
    done = np.flatnonzero(rec["done"])
    end = int(done[0]) + 1 if done.size else steps
    return {k: v[:end] for k, v in rec.items()}, np.asarray(obstacles)


class FakeClock:
    """A clock the test advances: lockstep flights do not depend on the machine's load."""

    def __init__(self, t: float = 1000.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


class FaultyMocap:
    """Wraps a mocap sender: drops, duplicates, reorders or corrupts poses on request."""

    def __init__(self, sender, seed: int = 0):
        self.sender = sender
        self.rng = np.random.default_rng(seed)
        self.drop = 0.0
        self.duplicate = False
        self.late = 0.0
        self.nan = False
        self._held = None

    def send(self, body, t, pos, quat, tracked=True):
        if self.nan:
            pos = np.full(3, np.nan)
        if self.rng.random() < self.drop:
            self.sender._seq[body] = self.sender._seq.get(body, 0) + 1  # a lost packet
            return
        if self.late and self.rng.random() < self.late:
            # Hold this pose back and deliver it after the next one (out of order).
            self.sender._seq[body] = self.sender._seq.get(body, 0) + 1
            self._held = (body, self.sender._seq[body], t, pos, quat)
            return
        self.sender.send(body, t, pos, quat, tracked)
        if self.duplicate:
            seq = self.sender._seq[body]
            self.sender.sock.sendto(pack(body, seq, t, pos, quat, tracked), self.sender.address)
        if self._held is not None:
            b, seq, t0, p0, q0 = self._held
            self.sender.sock.sendto(pack(b, seq, t0, p0, q0), self.sender.address)
            self._held = None

    def close(self):
        self.sender.close()
