"""The policy interface: a new kind written only against `Policy` plays, trains and mixes in;
the role vocabulary; the package import graph has no cycle (function-local imports included)."""

import ast
from dataclasses import dataclass
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from agilepe.env import ROLES, EnvConfig, PursuitEvasion, batch_reset, other
from agilepe.eval.match import play
from agilepe.policies import (
    LearnedPolicy,
    MixedOpponent,
    Policy,
    PoolOpponent,
    PopulationPolicy,
    action_offset,
    resolve,
)
from agilepe.policies.networks import NetworkConfig
from agilepe.rl.config import PPOConfig
from agilepe.rl.learner import IterationValues
from agilepe.rl.train import Trainer

CLIMB = (1.0, 0.0, 0.0, 0.0)  # full thrust, no rates: straight up through the ceiling
NET = NetworkConfig(actor_hidden=(8,), critic_hidden=(8,))
PPO = PPOConfig(num_envs=8, num_steps=64, minibatches=2, epochs=1)


@dataclass(frozen=True)
class ConstantPolicy(Policy):
    """Written against the declared interface only: one fixed action for every agent."""

    role: str
    action: tuple[float, float, float, float]

    @property
    def label(self) -> str:
        return f"constant:{self.role}"

    def init(self, key, env, num_envs):
        return jnp.zeros((num_envs,))

    def act(self, params, env, key, obs, state, memory, speed_scale=1.0):
        k = len(env.team(self.role))
        a = jnp.broadcast_to(jnp.asarray(self.action, jnp.float32), (obs.shape[0], k, 4))
        return a, memory


@pytest.fixture(scope="module")
def env():
    return PursuitEvasion(EnvConfig(episode_steps=150))


def values(env):
    f = np.float32
    return IterationValues(f(np.pi), f(0.0), f(1.0), f(env.cfg.reward.smooth), f(1.0))


@dataclass(frozen=True)
class AlternatingPolicy(ConstantPolicy):
    """Flips its yaw-rate command between ±0.5 every step: ‖Δa‖ = 1 per step."""

    def act(self, params, env, key, obs, state, memory, speed_scale=1.0):
        a, _ = super().act(params, env, key, obs, state, memory)
        sign = jnp.where(memory % 2 == 0, 1.0, -1.0)[:, None]
        return a.at[..., 3].set(0.5 * sign), memory + 1


def test_a_new_policy_kind_plays_a_match_and_its_command_change_is_measured(env):
    hover = tuple(float(x) for x in np.asarray(action_offset(env)))
    r = play(
        env,
        AlternatingPolicy("pursuer", CLIMB),
        ConstantPolicy("evader", hover),
        jax.random.PRNGKey(0),
        4,
        env_params=env.default_params().replace(randomization=np.float32(0.0)),
    )
    # Full thrust climbs out through the ceiling; the hovering evader stays.
    assert r["pursuer_oob"].all() and not r["evader_oob"].any()
    assert (r["length"] < env.cfg.episode_steps).all()
    np.testing.assert_allclose(r["pursuer_du"], 1.0, rtol=1e-6)  # ±0.5 yaw every step
    np.testing.assert_array_equal(r["evader_du"], 0.0)


def test_a_new_policy_kind_is_a_training_opponent(env):
    trainer = Trainer(env, "evader", ConstantPolicy("pursuer", CLIMB), NET, PPO, 2)
    carry = trainer.init(jax.random.PRNGKey(1))
    carry, m = trainer.iteration(carry, values(env))
    assert "episodes_detail" not in m  # no pool members: nothing for win rates
    assert np.isfinite(float(m["policy_loss"])) and np.isfinite(float(m["value_loss"]))
    # The climbing pursuer left the arena: every finished episode ended out of bounds.
    assert float(m["episodes"]) > 0 and float(m["episode/out_of_bounds"]) == 1.0


def test_a_new_policy_kind_is_the_leagues_scripted_share(env):
    from agilepe.league.pool import Pool
    from agilepe.policies import policy_params
    from agilepe.rl import ppo

    ts = ppo.init_train_state(
        jax.random.PRNGKey(2), env.obs_dim, env.global_state_dim, 4, NET, PPO, 1
    )
    pool = Pool.create(policy_params(ts), 2)
    pool.add(policy_params(ts), {"name": "iter0"})
    const = ConstantPolicy("pursuer", CLIMB)
    mixed = MixedOpponent(PoolOpponent(LearnedPolicy("pursuer", NET, PPO, False)), const)
    trainer = Trainer(env, "evader", mixed, NET, PPO, 2)
    carry = trainer.init(jax.random.PRNGKey(3))
    for share, want in ((1.0, -1), (0.0, 0)):
        params = {"pool": pool.params, "probs": jnp.array([1.0, 0.0]), "share": share}
        fresh = trainer.init(jax.random.PRNGKey(3))
        _, m = trainer.iteration(fresh, values(env), params)
        opp = np.asarray(m["episodes_detail"]["opponent"])
        assert np.all(opp == want), (share, np.unique(opp))
    obs, state = carry.obs, carry.env_state
    mem = mixed.init(jax.random.PRNGKey(4), env, PPO.num_envs)
    params = {"pool": pool.params, "probs": jnp.array([1.0, 0.0]), "share": 1.0}
    a, mem = mixed.act(params, env, jax.random.PRNGKey(5), obs, state, mem)
    np.testing.assert_array_equal(a, np.broadcast_to(CLIMB, a.shape))
    assert np.all(np.asarray(mixed.member_index(mem)) == -1)


def test_role_vocabulary():
    assert ROLES == ("pursuer", "evader")
    assert [other(r) for r in ROLES] == ["evader", "pursuer"]
    with pytest.raises(ValueError, match="must be 'pursuer' or 'evader'"):
        other("both")
    with pytest.raises(TypeError):
        Policy()  # the interface itself is abstract


SRC = Path(__file__).resolve().parents[1] / "src" / "agilepe"


def _package_graph() -> dict[str, set[str]]:
    """Package → packages it imports anywhere in its files (function-local imports too)."""
    graph: dict[str, set[str]] = {}
    for path in SRC.rglob("*.py"):
        rel = path.relative_to(SRC).parts
        pkg = rel[0].removesuffix(".py")
        deps = graph.setdefault(pkg, set())
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            for n in names:
                parts = n.split(".")
                if parts[0] == "agilepe" and len(parts) > 1 and parts[1] != pkg:
                    deps.add(parts[1])
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(n: str) -> list[str] | None:
        state[n] = 1
        stack.append(n)
        for m in sorted(graph.get(n, ())):
            if state.get(m) == 1:
                return [*stack[stack.index(m) :], m]
            if m not in state and (c := visit(m)):
                return c
        stack.pop()
        state[n] = 2
        return None

    for n in sorted(graph):
        if n not in state and (c := visit(n)):
            return c
    return None


def test_cycle_finder_finds_a_hand_made_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None


def test_package_import_graph_is_layered():
    graph = _package_graph()
    assert _cycle(graph) is None, f"import cycle between packages: {' → '.join(_cycle(graph))}"
    # The declared layering of DESIGN.md: policies sit below the RL core, league and eval.
    for low in ("sim", "env", "control", "policies"):
        assert not graph[low] & {"rl", "league", "eval", "viz"}, (low, graph[low])
    assert "league" not in graph["eval"] and "league" not in graph["rl"]
    # Independent plants fly policies through the deployment runtime, never the RL internals.
    assert not graph["transfer"] & {"rl", "league", "eval", "viz"}, graph["transfer"]


def test_population_draws_a_member_per_arena_and_holds_it_for_the_episode(env):
    up, down = ConstantPolicy("evader", CLIMB), ConstantPolicy("evader", (-1.0, 0.0, 0.0, 0.0))
    pop = PopulationPolicy((up, down))
    b = 1024
    obs, state = batch_reset(env, jax.random.PRNGKey(0), b)
    act = jax.jit(lambda k, m: pop.act(None, env, k, obs, state, m))
    a, mem = act(jax.random.PRNGKey(1), pop.init(jax.random.PRNGKey(2), env, b))
    which = np.asarray(mem["which"])
    assert abs(which.mean() - 0.5) < 4 * np.sqrt(0.25 / b)
    np.testing.assert_array_equal(np.asarray(a)[:, 0, 0], np.where(which == 0, 1.0, -1.0))
    _, held = act(jax.random.PRNGKey(3), mem)
    np.testing.assert_array_equal(held["which"], which)
    done = jnp.arange(b) < b // 2
    _, again = act(jax.random.PRNGKey(4), pop.reset_done(jax.random.PRNGKey(5), env, done, held))
    again = np.asarray(again["which"])
    np.testing.assert_array_equal(again[b // 2 :], which[b // 2 :])
    assert 0.4 < np.mean(again[: b // 2] != which[: b // 2]) < 0.6  # redrawn: half change
    assert pop.label == "constant:evader+constant:evader" and pop.member_index(mem) is None


def test_resolve_joins_scripts_into_a_population():
    pop = resolve("scripted:flee+scripted:waypoints:omniscient")
    assert isinstance(pop, PopulationPolicy) and pop.role == "evader"
    assert pop.label == "scripted:flee+scripted:waypoints:omniscient"
    with pytest.raises(Exception, match="mixes pursuers and evaders"):
        resolve("scripted:flee+scripted:pn")
    with pytest.raises(Exception, match="unknown scripted policy"):
        resolve("scripted:flee+scripted:nope")


def test_named_populations_hold_every_script_of_their_role():
    """scripted:evaders / scripted:pursuers: every registered script of the role, named so."""
    from agilepe.policies.scripted import POPULATIONS, names

    for name, role in (("scripted:evaders", "evader"), ("scripted:pursuers", "pursuer")):
        pop = resolve(name)
        assert isinstance(pop, PopulationPolicy) and pop.role == role and pop.label == name
        labels = {m.label for m in pop.members}
        assert set(names(role)) <= labels  # every registered script, limited
        assert len(labels) == len(pop.members)  # no member twice
        assert labels == set(POPULATIONS[name].split("+"))
    assert "scripted:hover:omniscient" not in {m.label for m in resolve("scripted:evaders").members}
    with pytest.raises(Exception, match="scripted:evaders"):
        resolve("scripted:everyone")
