"""How often each evader presses a league's pursuer against a wall, beside its exits.

    python benchmarks/pressed.py RUN [--member refined] [--episodes 64] [--json]

The chosen pursuer (default: `refined`) plays every scripted evader (the training-only
`scripted:press` too, in both perceptions), the outside evaders of generalization.py and
the league's own evader members (`iter0`, the last round, its
exploiter, `refined`: those the pool holds) for `--episodes` episodes at nominal dynamics.
For each it prints the share of the pursuer's live steps with the evader within `--near`
metres, the share with the evader that close while the pursuer is within `--wall` metres of
a side wall, and how many episodes the pursuer left the arena in.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from generalization import EXTERNAL_EVADERS  # its sibling in benchmarks/

from agilepe.env import PursuitEvasion
from agilepe.env.pursuit_evasion import select_arenas
from agilepe.league.run import load_pools
from agilepe.policies import names, resolve
from agilepe.policies.pool import newest_main
from agilepe.policies.scripted import TRAINING


def counts(env, pursuer, p_params, evader, e_params, episodes, seed, near, wall) -> dict:
    """Live, near and near-at-a-wall pursuer steps and pursuer exits over `episodes` arenas."""
    params = env.default_params().replace(randomization=np.float32(0.0))
    half = jnp.array(env.cfg.arena[:2]) / 2

    @jax.jit
    def run(key):
        k_reset, k_p, k_e, k_run = jax.random.split(key, 4)
        resets = jax.random.split(k_reset, episodes)
        obs, state = jax.vmap(lambda k: env.reset(k, params))(resets)
        mem = (pursuer.init(k_p, env, episodes), evader.init(k_e, env, episodes))

        def step(carry, k):
            obs, state, (mem_p, mem_e), fin = carry
            kp, ke = jax.random.split(k)
            a_p, mem_p = pursuer.act(p_params, env, kp, obs, state, mem_p)
            a_e, mem_e = evader.act(e_params, env, ke, obs, state, mem_e)
            stepped, _, done, info = jax.vmap(env.advance)(state, jnp.concatenate([a_p, a_e], 1))
            p, e = state.drones.pos[:, 0], state.drones.pos[:, env.num_pursuers]
            close = (jnp.linalg.norm(p - e, axis=-1) < near) & ~fin
            at_wall = jnp.min(half - jnp.abs(p[:, :2]), axis=-1) < wall
            row = {
                "live": jnp.sum(~fin),
                "near": jnp.sum(close),
                "near_wall": jnp.sum(close & at_wall),
                "exits": jnp.sum(info["left"][:, 0] & ~fin),
            }
            state = select_arenas(fin, state, stepped)
            return (jax.vmap(env.observe)(state), state, (mem_p, mem_e), fin | done), row

        carry = (obs, state, mem, jnp.zeros(episodes, bool))
        _, rows = jax.lax.scan(step, carry, jax.random.split(k_run, env.cfg.episode_steps))
        return jax.tree.map(jnp.sum, rows)

    return {k: int(v) for k, v in run(jax.random.PRNGKey(seed)).items()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("run", help="league run directory")
    ap.add_argument("--member", help="the pursuer's pool member (default: the final one)")
    ap.add_argument("--episodes", type=int, default=64, help="episodes per evader")
    ap.add_argument("--near", type=float, default=1.0, help="distance (m) that counts as close")
    ap.add_argument("--wall", type=float, default=0.4, help="distance (m) that counts as at a wall")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.episodes < 1:
        ap.error("--episodes must be at least 1")
    if not Path(args.run, "league.yaml").exists():
        ap.error(f"{args.run}: not a league run (no league.yaml)")
    cfg, pools = load_pools(args.run)
    env = PursuitEvasion(cfg.train.env)
    pursuer, p_pool = pools["pursuer"]
    have = p_pool.names()
    member = args.member or newest_main(have)
    if member not in have:
        ap.error(f"{args.run} has no member {member!r} (members: {', '.join(have)})")
    p_params = p_pool.member_params(have.index(member))
    evaders = [(resolve(s), None, s) for s in names("evader")]
    for k in TRAINING:  # made to produce this state: a check that it does
        evaders += [
            (resolve(f"scripted:{k}{p}"), None, f"scripted:{k}{p}") for p in ("", ":omniscient")
        ]
    evaders += [(e, None, e.label) for e in EXTERNAL_EVADERS]
    e_policy, e_pool = pools["evader"]
    e_have = e_pool.names()
    last = max((n for n in e_have if n.startswith("iter")), key=lambda n: int(n[4:]))
    for m in dict.fromkeys(("iter0", last, f"exploit{last[4:]}", "refined")):
        if m in e_have:
            evaders.append((e_policy, e_pool.member_params(e_have.index(m)), f"league:{m}"))
    rows = []
    for policy, params, label in evaders:
        c = counts(
            env, pursuer, p_params, policy, params, args.episodes, args.seed, args.near, args.wall
        )
        rows.append({"evader": label, **c, "episodes": args.episodes})
        if not args.json:
            print(
                f"{label:28s} within {args.near:g} m {100 * c['near'] / c['live']:5.1f} %"
                f"  and at a wall {100 * c['near_wall'] / c['live']:5.2f} %"
                f"  exits {c['exits']}/{args.episodes}",
                flush=True,
            )
    if args.json:
        print(json.dumps({"run": args.run, "pursuer": member, "rows": rows}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
