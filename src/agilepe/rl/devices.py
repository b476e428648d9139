"""Data parallelism over the arenas: one device mesh, the carry's layout, the multi-host runtime.

    mesh = arena_mesh(devices)                       # 1-D mesh "arenas" over the first n devices
    check_arenas(num_envs, mesh, "train.ppo.num_envs")   # a ConfigError naming the field
    carry = place(carry, layout)                     # arenas split, learning state replicated
    host = to_host(tree)                             # numpy copies, gathered from every process

The arena (batch) axis of everything the rollout carries (env state, observations, opponent
memory) is split over the mesh; parameters, optimizer state, normalizer statistics and PRNG
keys are replicated. The trainers are plain `jax.jit` programs (GSPMD): the same code runs on
1..k devices, XLA partitions the vmapped env step along the arenas and turns every mean over
the batch (the PPO losses, hence the gradients, and the running statistics) into an all-reduce.
So k devices compute the update of one device with the same total arenas, up to the order of
the floating-point additions inside those reductions.

Several hosts (processes) join one mesh through `jax.distributed`: `initialize_from_env()`
reads the variables of `ENV_VARS` (or lets JAX detect SLURM / Open MPI / Kubernetes) before
the first JAX computation; each process then steps the arenas on its own devices.
"""

from __future__ import annotations

import os
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from agilepe.config import ConfigError

AXIS = "arenas"
"""Name of the mesh axis the arenas are split along."""

ENV_VARS = {
    "coordinator": "AGILEPE_COORDINATOR",
    "processes": "AGILEPE_NUM_PROCESSES",
    "process_id": "AGILEPE_PROCESS_ID",
}
"""The variables `initialize_from_env` reads: `host:port` of process 0, the process count,
and this process's index (0 on the coordinator)."""

CLUSTER_SIZE_VARS = ("SLURM_NTASKS", "OMPI_COMM_WORLD_SIZE")
"""Process counts set by cluster launchers (SLURM `srun`, Open MPI `mpirun`): above 1, JAX's
own cluster detection (`jax.distributed.initialize()` without arguments) takes over."""


def available() -> int:
    """Devices JAX sees, over every process."""
    return jax.device_count()


def resolve_count(requested: int, field: str = "train.devices") -> int:
    """The device count to use: `requested`, or every device when it is 0."""
    have = available()
    if requested == 0:
        return have
    if requested > have:
        kind = jax.devices()[0].platform
        raise ConfigError(
            f"{field} = {requested}: JAX sees only {have} {kind} device(s); choose at most "
            f"{have} (--devices; 0 uses every one, and a resumed run may change it)"
        )
    return requested


def arena_mesh(devices: int = 0, field: str = "train.devices") -> Mesh:
    """A 1-D mesh named `AXIS` over the first `devices` devices (0: all of them)."""
    n = resolve_count(devices, field)
    return Mesh(np.asarray(jax.devices()[:n]), (AXIS,))


def check_arenas(num_envs: int, mesh: Mesh, field: str = "train.ppo.num_envs") -> None:
    """ConfigError naming `field` unless `num_envs` arenas split evenly over the mesh."""
    k = mesh.size
    if num_envs % k:
        raise ConfigError(
            f"{field} = {num_envs} does not split over {k} devices: the arenas are divided "
            f"evenly among them, so choose a multiple of {k} (or set train.devices)"
        )


def arenas(mesh: Mesh, size: int = 1) -> NamedSharding:
    """Leading (arena) axis split over the mesh, the other axes whole, for an array of `size`
    elements.

    On one device, and for empty arrays (an arena without obstacles holds (B, 0, 4)), that is
    the replicated sharding: the one XLA gives such outputs back, so the carry an iteration
    returns has the layout it was given and the next call does not compile again.
    """
    return NamedSharding(mesh, P(AXIS) if mesh.size > 1 and size > 0 else P())


def replicated(mesh: Mesh) -> NamedSharding:
    """A full copy on every device of the mesh."""
    return NamedSharding(mesh, P())


def rollout_layout(mesh: Mesh, tree: Any) -> Any:
    """`tree`'s shape of shardings: every leaf split along its leading (arena) axis."""
    return jax.tree.map(lambda x: arenas(mesh, int(np.prod(np.shape(x)))), tree)


def replicated_layout(mesh: Mesh, tree: Any) -> Any:
    """`tree`'s shape of shardings: every leaf replicated."""
    s = replicated(mesh)
    return jax.tree.map(lambda _: s, tree)


def strong(tree: Any) -> Any:
    """`tree` with weakly typed arrays made ordinary arrays of the same dtype (same values).

    A checkpoint restores every array strongly typed; a carry whose leaves were weak (a
    Python scalar folded into a float32 array) would make the next call compile again.
    """

    def one(x: Any) -> Any:
        return jnp.asarray(x, dtype=x.dtype) if getattr(x, "weak_type", False) else x

    return jax.tree.map(one, tree)


def constrain(tree: Any, layout: Any) -> Any:
    """Inside jit: `tree` strongly typed, in the layout GSPMD must give it (unchanged when
    `layout` is None)."""
    if layout is None:
        return tree
    return jax.lax.with_sharding_constraint(strong(tree), layout)


def place(tree: Any, layout: Any) -> Any:
    """`tree` moved onto the devices of `layout` (a matching tree of shardings).

    One process: `jax.device_put`, bits unchanged. Several: every process holds the same full
    value (same seed, same checkpoint), and each keeps the shards of its own devices.
    """
    tree = strong(tree)
    if jax.process_count() == 1:
        return jax.device_put(tree, layout)

    def one(x: Any, sharding: NamedSharding) -> jax.Array:
        host = np.asarray(x)
        return jax.make_array_from_callback(host.shape, sharding, lambda idx: host[idx])

    return jax.tree.map(one, tree, layout)


def to_host(tree: Any) -> Any:
    """Numpy copies of every leaf; arrays split over several processes are gathered first."""
    if jax.process_count() == 1:
        return jax.device_get(tree)
    from jax.experimental import multihost_utils

    def one(x: Any) -> Any:
        if isinstance(x, jax.Array) and not x.is_fully_addressable:
            return np.asarray(multihost_utils.process_allgather(x, tiled=True))
        return jax.device_get(x)

    return jax.tree.map(one, tree)


def for_checkpoint(tree: Any) -> Any:
    """What `rl.checkpoint.save` can serialize: `tree` itself on one process (its arrays are
    fetched whole), host copies gathered from every process on several (a collective: every
    process calls it)."""
    return tree if jax.process_count() == 1 else to_host(tree)


def is_primary() -> bool:
    """True in process 0 (the only one on a single host): the one whose run directory is the
    run's, and the one that writes shared outputs."""
    return jax.process_index() == 0


def process_dir(path: str | os.PathLike) -> str:
    """Where this process keeps its copy of a run: `path` in process 0, `path.process-I` in
    process I > 0. Every process writes the same files (gathered state, same metrics), so
    hosts need no shared disk, and a shared one sees no two writers of one file."""
    i = jax.process_index()
    return os.fspath(path) if i == 0 else f"{os.fspath(path)}.process-{i}"


def check_same_everywhere(value: int, what: str) -> None:
    """ConfigError unless every process holds the same `value` (e.g. a resumed iteration)."""
    if jax.process_count() == 1:
        return
    from jax.experimental import multihost_utils

    values = np.asarray(multihost_utils.process_allgather(np.int64(value)))
    if np.any(values != values[0]):
        raise ConfigError(
            f"the processes resumed different {what}s ({', '.join(map(str, values))}): every "
            "host's copy of the run must hold the same latest checkpoint"
        )


def initialize_from_env(environ: os._Environ | dict | None = None) -> bool:
    """Join a multi-process JAX runtime if the environment asks for one; True if it did.

    `AGILEPE_COORDINATOR=host:port` with `AGILEPE_NUM_PROCESSES` and `AGILEPE_PROCESS_ID`
    name the runtime explicitly; without them, a SLURM or Open MPI launch of several tasks
    (or JAX's own `JAX_COORDINATOR_ADDRESS`) lets `jax.distributed.initialize()` find
    everything itself; `AGILEPE_DISTRIBUTED=0` opts out. Call it before the first JAX
    computation of the process.
    """
    env = os.environ if environ is None else environ
    coordinator = env.get(ENV_VARS["coordinator"])
    if coordinator:
        missing = [v for k, v in ENV_VARS.items() if k != "coordinator" and not env.get(v)]
        if missing:
            raise ConfigError(
                f"{ENV_VARS['coordinator']} is set, but {', '.join(missing)} is not: a "
                "multi-process run needs the coordinator, the process count and this process's id"
            )
        try:
            count = int(env[ENV_VARS["processes"]])
            index = int(env[ENV_VARS["process_id"]])
        except ValueError:
            raise ConfigError(
                f"{ENV_VARS['processes']} and {ENV_VARS['process_id']} must be integers"
            ) from None
        if not (count >= 1 and 0 <= index < count):
            raise ConfigError(
                f"{ENV_VARS['process_id']} = {index} must be in [0, {ENV_VARS['processes']} = "
                f"{count})"
            )
        _cpu_collectives()
        jax.distributed.initialize(coordinator, num_processes=count, process_id=index)
        return True
    if env.get("AGILEPE_DISTRIBUTED") == "0":
        return False  # a launcher's variables are set, but this process runs on its own
    launched = any(_count(env.get(v)) > 1 for v in CLUSTER_SIZE_VARS)
    if launched or env.get("JAX_COORDINATOR_ADDRESS"):
        _cpu_collectives()
        jax.distributed.initialize()
        return True
    return False


def _count(text: str | None) -> int:
    try:
        return int(text) if text else 0
    except ValueError:
        return 0


def _cpu_collectives() -> None:
    # CPU devices of different processes talk through gloo (TCP); GPUs use NCCL regardless.
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
