"""The training carry in AgilePE's checkpoint format and in orbax-checkpoint: time and guarantees.

    python benchmarks/checkpoint_formats.py [--preset quick] [--json]

It builds a fresh run's carry (every array a resumed run needs), then for each format: saves
it (best of 3), restores it (best of 3), checks the restore is bit-identical, flips one byte
in the middle of the largest data file and restores again. Orbax is first given the carry as
it is; zero-size leaves (no obstacles: (B, 0, 4)) are dropped for the rest when it refuses them.
This is the measurement behind keeping the hand-written format (README, *Several devices and
hosts*).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import jax
import numpy as np
import orbax.checkpoint as ocp

from agilepe.rl import checkpoint as C
from agilepe.rl.config_train import load_config
from agilepe.rl.run import TrainRun


def best_of(f, n: int = 3) -> float:
    """Shortest wall time of `n` calls of `f`, seconds."""
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return min(times)


def same(a, b) -> bool:
    """Every leaf equal, bit for bit."""
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(
        np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb, strict=True)
    )


def flip_middle_byte(path: Path) -> None:
    """Invert one byte halfway through `path`."""
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))


def agilepe_format(tree, root: Path) -> dict:
    """Save, restore, corrupt, restore with `rl.checkpoint`."""
    count = [0]

    def save() -> None:
        count[0] += 1
        C.save(root, f"iter_{count[0]:08d}", tree, {"format": 1}, keep=2)

    out = {"saved": True, "save_ms": 1e3 * best_of(save)}
    out["restore_ms"] = 1e3 * best_of(lambda: C.load(root, like=tree))
    out["bit_identical"] = same(C.load(root, like=tree)[0], tree)
    path = C.latest(root)
    out["files"], out["bytes"] = 1, path.stat().st_size
    flip_middle_byte(path)
    try:
        C.load(root, like=tree)
        out["one_flipped_byte"] = "restored without an error"
    except C.CheckpointError as e:
        out["one_flipped_byte"] = f"CheckpointError: {e}"
    return out


def orbax_format(tree, root: Path) -> dict:
    """Save, restore, corrupt, restore with orbax's StandardCheckpointer."""
    ck = ocp.StandardCheckpointer()
    out: dict = {}
    try:
        ck.save(root / "as_is", tree)
        ck.wait_until_finished()
        out["saved"] = True
    except ValueError as e:
        out["saved"] = False
        out["refused"] = str(e).split(":")[0]
        tree = jax.tree.map(lambda x: x if np.size(x) else None, tree)
    count = [0]

    def save() -> None:
        count[0] += 1
        ck.save(root / str(count[0]), tree)
        ck.wait_until_finished()

    out["save_ms"] = 1e3 * best_of(save)
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, tree)
    first = root / "1"
    out["restore_ms"] = 1e3 * best_of(lambda: ck.restore(first, abstract))
    out["bit_identical"] = same(ck.restore(first, abstract), tree)
    files = [Path(r) / f for r, _, fs in os.walk(first) for f in fs]
    out["files"], out["bytes"] = len(files), sum(f.stat().st_size for f in files)
    flip_middle_byte(max(files, key=lambda f: f.stat().st_size))
    try:
        back = ck.restore(first, abstract)
        changed = sum(
            int(np.sum(np.asarray(x) != np.asarray(y)))
            for x, y in zip(jax.tree.leaves(tree), jax.tree.leaves(back), strict=True)
        )
        out["one_flipped_byte"] = f"restored without an error, {changed} values changed"
    except Exception as e:  # whatever orbax raises is the answer being measured
        out["one_flipped_byte"] = f"{type(e).__name__}: {str(e)[:200]}"
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--preset", default="quick")
    p.add_argument("--json", action="store_true", help="print JSON")
    args = p.parse_args()
    work = Path(tempfile.mkdtemp(prefix="agilepe-ckpt-"))
    try:
        cfg = load_config(args.preset, None, ["tensorboard=false", "devices=1"])
        run = TrainRun.create(cfg, work / "run")
        tree = {ln.role: ln.carry for ln in run.learners}
        leaves = jax.tree.leaves(tree)
        out = {
            "preset": args.preset,
            "orbax_version": ocp.__version__,
            "arrays": len(leaves),
            "carry_mb": sum(np.asarray(x).nbytes for x in leaves) / 1e6,
            "agilepe": agilepe_format(tree, work / "run"),
            "orbax": orbax_format(tree, work / "orbax"),
        }
    finally:
        shutil.rmtree(work, ignore_errors=True)
    if args.json:
        print(json.dumps(out))
        return
    print(f"{args.preset} carry: {out['carry_mb']:.2f} MB in {out['arrays']} arrays")
    for name in ("agilepe", "orbax"):
        r = out[name]
        print(
            f"{name:<8} save {r['save_ms']:6.0f} ms  restore {r['restore_ms']:6.0f} ms  "
            f"{r['files']} file(s), {r['bytes']} bytes  bit-identical: {r['bit_identical']}"
        )
        if not r["saved"]:
            print(f"         the carry as it is: refused ({r['refused']})")
        print(f"         one flipped byte: {r['one_flipped_byte']}")


if __name__ == "__main__":
    main()
