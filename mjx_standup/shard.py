"""Sharding the robot axis over devices: one mesh, batch placement, host fetches.

Every rollout of the engine (pipe branches, learning batches, monitoring
episodes, and with them a sweep's scenarios, which are robots of one batch) is a
jitted program over a leading robot axis. Here that axis is laid over a 1-D
`jax.sharding.Mesh` named "batch": per-robot inputs get `NamedSharding(mesh,
P("batch"))`, tables shared by all robots are replicated, and XLA's SPMD
partitioner compiles one program per device count. Each robot's physics runs on
its own device; what couples robots (the `while_loop`'s "anyone still running",
the Q-table scatter and the counts merge of a batch) becomes collectives inside
the compiled programs. Nothing is gathered to the host per step.

`set_devices(n)` (the CLI's `--devices N`, or $MJX_STANDUP_DEVICES) limits the
mesh to the first n devices; with one device nothing is sharded and the code
paths are the plain ones. Across hosts, `initialize_distributed()` calls
`jax.distributed.initialize` (one process per host, same program): then
`jax.devices()` lists every host's devices, inputs are built from each process's
identical host copy (`jax.make_array_from_callback`), and `to_host` gathers a
result with `multihost_utils.process_allgather`.
"""

from __future__ import annotations

import functools
import os

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

AXIS = "batch"
_limit: int | None = None


def set_devices(n: int | None) -> None:
    """Use the first `n` devices (None: all; the default reads
    $MJX_STANDUP_DEVICES). Raises ValueError for n < 1 or more than exist."""
    global _limit
    if n is not None:
        have = len(jax.devices())
        if not 1 <= n <= have:
            raise ValueError(f"--devices must be in 1..{have} here, got {n}")
    _limit = n


def _env_limit() -> int | None:
    raw = os.environ.get("MJX_STANDUP_DEVICES", "")
    if not raw:
        return None
    have = len(jax.devices())
    try:
        n = int(raw)
    except ValueError:
        n = 0
    if not 1 <= n <= have:
        raise ValueError(f"MJX_STANDUP_DEVICES must be in 1..{have} here, got {raw!r}")
    return n


def devices() -> list:
    """The devices robots are spread over (global devices under jax.distributed)."""
    n = _limit if _limit is not None else _env_limit()
    every = jax.devices()
    return every[: n or len(every)]


def count() -> int:
    return len(devices())


@functools.lru_cache(maxsize=4)
def _mesh(ids: tuple[int, ...]) -> Mesh:
    by_id = {d.id: d for d in jax.devices()}
    return Mesh(np.array([by_id[i] for i in ids]), (AXIS,))


def mesh() -> Mesh | None:
    """The 1-D robot mesh, or None with one device (nothing to shard)."""
    ds = devices()
    if len(ds) == 1:
        return None
    return _mesh(tuple(d.id for d in ds))


def padded(batch: int) -> int:
    """`batch` rounded up to a multiple of the device count."""
    n = count()
    return -(-batch // n) * n


def _put(x, sharding):
    if jax.process_count() == 1:
        return jax.device_put(x, sharding)  # device to device where x lives
    # Several processes: each fills its own devices' shards from its host copy.
    x = np.asarray(x)
    return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])


def put_batch(tree, axis: int = 0):
    """Every leaf sharded over the mesh along `axis` (its robot axis); with one
    device the tree is returned as it is. The axis must divide by the device
    count (see `padded`)."""
    m = mesh()
    if m is None:
        return tree

    def one(x):
        spec = P(*([None] * axis), AXIS)
        if np.ndim(x) <= axis:
            return _put(x, NamedSharding(m, P()))
        if np.shape(x)[axis] % m.size:
            raise ValueError(
                f"robot axis of {np.shape(x)} does not divide over {m.size} devices"
            )
        return _put(x, NamedSharding(m, spec))

    return jax.tree_util.tree_map(one, tree)


def put_replicated(tree):
    """Every leaf replicated on every device of the mesh (or as it is)."""
    m = mesh()
    if m is None:
        return tree
    rep = NamedSharding(m, P())
    return jax.tree_util.tree_map(lambda x: _put(x, rep), tree)


def program(fn, mesh_: Mesh | None, in_specs, out_specs):
    """`jit(fn)`, or with a mesh `jit(shard_map(fn))` with these specs: each device
    runs `fn` on its own shards, with no collective unless `fn` asks for one."""
    if mesh_ is None:
        return jax.jit(fn)
    # check_vma=False: MJX's solver has lax.cond branches that mix per-device and
    # shared values, which the varying-axis check rejects.
    return jax.jit(
        jax.shard_map(
            fn, mesh=mesh_, in_specs=in_specs, out_specs=out_specs, check_vma=False
        )
    )


@functools.lru_cache(maxsize=16)
def _robot_program(fn, mesh_: Mesh | None):
    return program(fn, mesh_, P(AXIS), P(AXIS))


def robot_program(fn):
    """`jit(fn)` for a function whose every argument and result has a leading
    robot axis (e.g. `vmap(env.step)`), as a `shard_map` over the mesh when
    there are several devices: each device runs its own robots, with no
    collective in between."""
    return _robot_program(fn, mesh())


def to_host(x) -> np.ndarray:
    """A NumPy copy of `x`, gathered from other processes' devices if needed."""
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)


def initialize_distributed(
    coordinator: str | None = None,
    processes: int | None = None,
    process_id: int | None = None,
) -> None:
    """`jax.distributed.initialize` (all None: JAX's cluster auto-detection,
    e.g. SLURM). Call it first, before anything touches a device. CPU devices
    of several processes talk through Gloo."""
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(
        coordinator_address=coordinator,
        num_processes=processes,
        process_id=process_id,
    )
