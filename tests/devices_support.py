"""The runs of tests/test_devices.py, each in a fresh process: the number of CPU devices (XLA_FLAGS)
and the multi-process runtime must be chosen before JAX is imported.

    python devices_support.py single OUT            # 2 forced host devices, one process
    python devices_support.py multi OUT PORT ID     # one of 2 processes, 1 device each
    python devices_support.py play OUT              # 2 forced host devices
    python devices_support.py league OUT            # 2 forced host devices

`single` trains the same tiny run on 1 and on 2 devices (3 iterations, a checkpoint at 2) and
resumes each checkpoint on the other count; `multi` trains the 2-device run as two processes
under `jax.distributed` on the loopback (gloo collectives); `play` plays one match on 1 and on
2 devices; `league` trains a tiny FSP league on 1 and on 2 devices. Each writes `.npz` files of parameters and carries and a `MODE.json` of facts
about the run into OUT.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
from pathlib import Path

MODE = sys.argv[1]
OUT = Path(sys.argv[2])
os.environ["XLA_FLAGS"] = (
    os.environ.get("XLA_FLAGS", "")
    + f" --xla_force_host_platform_device_count={1 if MODE == 'multi' else 2}"
)

import jax  # noqa: E402
import numpy as np  # noqa: E402

from agilepe.cli_support import enable_compilation_cache  # noqa: E402
from agilepe.rl import devices as D  # noqa: E402
from agilepe.rl.config_train import load_config  # noqa: E402
from agilepe.rl.run import TrainRun  # noqa: E402

TINY = [
    "ppo.num_envs=8",
    "ppo.num_steps=16",
    "ppo.minibatches=2",
    "ppo.epochs=2",
    "net.actor_hidden=[32, 32]",
    "net.critic_hidden=[32, 32]",
    "frames=1536",
    "refine.enabled=false",
    "curriculum.anneal_frames=1024",
    "checkpoint_every=2",
    "tensorboard=false",
    "evader_opponent=scripted:flee",
]
ITERATIONS = 3
"""Iterations of each run; the checkpoint of iteration 2 is the one resumed."""


def config(devices: int):
    """The tiny pursuer run on `devices` devices."""
    return load_config("quick", None, [*TINY, f"devices={devices}"])


def leaves(run: TrainRun, part: str = "train") -> dict[str, np.ndarray]:
    """Host copies of one part of the pursuer's carry (gathered over processes), by path."""
    tree = D.to_host(getattr(run.learners[0].carry, part))
    flat = jax.tree_util.tree_leaves_with_path(tree)
    return {jax.tree_util.keystr(p): np.asarray(x) for p, x in flat}


def save(name: str, arrays: dict[str, np.ndarray]) -> None:
    """OUT/name.npz (process 0 only)."""
    if D.is_primary():
        np.savez(OUT / f"{name}.npz", **arrays)


def run_obs(run: TrainRun):
    """The pursuer's current observations (B, A, D)."""
    return run.learners[0].carry.obs


def devices_of(run: TrainRun) -> int:
    """Devices the run's arenas are on (from the observations' sharding)."""
    return len(run.learners[0].carry.obs.sharding.device_set)


def single() -> dict:
    """1 and 2 devices, the same 8 arenas; each iteration-2 checkpoint resumed on the other."""
    facts: dict = {"devices": {}}
    for name, devices in (("one", 1), ("two", 2)):
        t0 = time.perf_counter()
        run = TrainRun.create(config(devices), OUT / name)
        facts[f"{name}_create_seconds"] = time.perf_counter() - t0
        save(f"{name}_init", leaves(run))
        t0 = time.perf_counter()
        run.train(max_iterations=1)  # the first rollout plays the same initial networks
        save(f"{name}_rollout1", {**leaves(run, "env_state"), "obs": D.to_host(run_obs(run))})
        run.train(max_iterations=ITERATIONS - 1)
        facts[f"{name}_seconds"] = time.perf_counter() - t0
        facts["devices"][name] = devices_of(run)
        save(name, leaves(run))
    t0 = time.perf_counter()
    for name, devices in (("one", 2), ("two", 1), ("two", 2)):
        where = OUT / f"{name}_on{devices}"
        shutil.copytree(OUT / name, where)
        run = TrainRun.resume(where, devices)
        assert run.iteration == 2, run.iteration
        facts["devices"][f"{name}_on{devices}"] = devices_of(run)
        facts[f"{name}_on{devices}_config_devices"] = run.cfg.devices
        save(f"{name}_on{devices}_loaded", {**leaves(run), **leaves(run, "env_state")})
        run.train(max_iterations=1)
        save(f"{name}_on{devices}", leaves(run))
    facts["resume_seconds"] = time.perf_counter() - t0
    return facts


def play_on_both() -> dict:
    """Per-episode in-FOV rates of one scripted match, on one device and split over two."""
    from agilepe.env import EnvConfig, PursuitEvasion
    from agilepe.eval.match import play
    from agilepe.policies.scripted import resolve

    env = PursuitEvasion(EnvConfig(episode_steps=100))
    pair = (env, resolve("scripted:pn"), resolve("scripted:flee"), jax.random.PRNGKey(3), 8)
    one = play(*pair)["in_fov_rate"]
    two = play(*pair, mesh=D.arena_mesh(2))["in_fov_rate"]
    return {"one": one.tolist(), "two": two.tolist()}


LEAGUE = [
    "train.ppo.num_envs=32",
    "train.ppo.num_steps=16",
    "train.ppo.minibatches=2",
    "train.net.actor_hidden=[32, 32]",
    "train.net.critic_hidden=[32, 32]",
    "train.frames=512",
    "train.curriculum.anneal_frames=256",
    "train.refine.enabled=false",
    "round_frames=512",
    "rounds=1",
    "eval_episodes=4",
    "league.scripted_share=0.25",
    "train.tensorboard=false",
]
"""A tiny FSP league: a warm-up iteration per role, one round of two iterations per learner,
each learner's 16 arenas against its pool mixed with the scripted opponent."""


def league() -> dict:
    """The tiny league on 1 and on 2 devices: every pool member of the finished leagues."""
    from agilepe.league.commands import load_league_config
    from agilepe.league.run import LeagueRun, read_rounds

    facts: dict = {}
    for name, devices in (("one", 1), ("two", 2)):
        cfg = load_league_config("quick", "fsp", [*LEAGUE, f"train.devices={devices}"])
        run = LeagueRun.create(cfg, OUT / f"league_{name}")
        run.train()
        assert run.done, run.round
        pools = {}
        for role, pool in run.pools.items():
            flat = jax.tree_util.tree_leaves_with_path(D.to_host(pool.params))
            pools.update({f"{role}{jax.tree_util.keystr(p)}": np.asarray(x) for p, x in flat})
        save(f"league_{name}", pools)
        carry = run.strategy.carry["pursuer"]
        facts[name] = {
            "members": {role: pool.names() for role, pool in run.pools.items()},
            "iteration": run.iteration,
            # the per-arena pool draws live with their arenas
            "draws_on": len(carry.opp_memory["index"].sharding.device_set),
            "rounds": read_rounds(run.run_dir),
        }
    return facts


def multi(port: str, process_id: int) -> dict:
    """The 2-device run as two processes of one device each."""
    env = {
        "AGILEPE_COORDINATOR": f"127.0.0.1:{port}",
        "AGILEPE_NUM_PROCESSES": "2",
        "AGILEPE_PROCESS_ID": str(process_id),
    }
    assert D.initialize_from_env(env)
    assert jax.process_count() == 2 and jax.local_device_count() == 1
    run = TrainRun.create(config(2), OUT / f"process{process_id}")  # a host's own disk
    run.train(max_iterations=ITERATIONS)
    save("multi", leaves(run))
    return {"devices": devices_of(run), "processes": jax.process_count()}


if __name__ == "__main__":
    enable_compilation_cache()
    OUT.mkdir(parents=True, exist_ok=True)
    if MODE == "single":
        facts = single()
    elif MODE == "play":
        facts = play_on_both()
    elif MODE == "league":
        facts = league()
    else:
        facts = multi(sys.argv[3], int(sys.argv[4]))
    if D.is_primary():
        (OUT / f"{MODE}.json").write_text(json.dumps(facts))
