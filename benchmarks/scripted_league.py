"""The scripted league table: every scripted pursuer against every scripted evader.

    python benchmarks/scripted_league.py [--episodes 256] [--randomize] [--json]

Prints the Markdown matrix of mean in-FOV rates (95 % CI), capture and out-of-bounds rates:
the baseline learned policies must beat. Same as `agilepe eval --table`.
"""

from __future__ import annotations

import argparse
import json
import time

from agilepe.env import EnvConfig, PursuitEvasion
from agilepe.eval.table import markdown, scripted_table


def main() -> None:
    """Run the table and print it."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=256)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--randomize", action="store_true", help="full domain randomization")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    t0 = time.perf_counter()
    rows = scripted_table(
        PursuitEvasion(EnvConfig()),
        args.episodes,
        args.seed,
        randomization=1.0 if args.randomize else 0.0,
    )
    wall = time.perf_counter() - t0
    if args.json:
        print(json.dumps({"rows": rows, "wall_s": wall, "randomize": args.randomize}))
    else:
        print(markdown(rows))
        print(
            f"\n{args.episodes} episodes per pair, "
            f"{'randomized' if args.randomize else 'nominal'} dynamics, {wall:.0f} s"
        )


if __name__ == "__main__":
    main()
