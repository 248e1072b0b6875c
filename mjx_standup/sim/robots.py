"""Per-robot helpers for batched MJX programs: gather, select, precision and how
many robots one program may hold.

A batched program carries pytrees (EnvState, EnvParams, ...) whose leaves have a
leading robot axis; these helpers gather robots by index and select per robot
between two such trees, run a function at full float32 matmul precision, and cap
the robots of one call where XLA:CPU cannot run more (`chunk_size`).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp


def take(tree, idx):
    """The robots `idx` of every leaf (a gather along the leading axis)."""
    return jax.tree_util.tree_map(lambda x: x[idx], tree)


def where(mask, new, old):
    """Per robot (mask [K]): the leaves of `new` where mask, else those of `old`."""

    def pick(x, y):
        return jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - 1)), x, y)

    return jax.tree_util.tree_map(pick, new, old)


def full_precision(fn):
    """`fn` with every matmul at full float32 precision. On GPUs, JAX's default
    (TF32 on Ampere and Hopper) made the MJX stand-up diverge from MuJoCo C at the
    flip (steps 9-10) and fall back, while it reached the goal on the CPU."""

    @functools.wraps(fn)
    def wrapped(*args, **kwargs):
        with jax.default_matmul_precision("highest"):
            return fn(*args, **kwargs)

    return wrapped


# XLA:CPU (jaxlib 0.10.2) wedges running MJX programs on more than a few dozen
# robots: every thread parks on a futex at 0 % CPU. In float64 episode batches of
# 48 and 96 hung on the 2-core VM, 24 ran, and the pipe's branch program hung with
# 208 robots; in float32 48 ran, 64 and 128 robots playing the stand-up hung
# (2026-12-17). On a CPU a program therefore holds at most CPU_FLOAT64_CHUNK
# robots in float64 and CPU_FLOAT32_CHUNK in float32.
CPU_FLOAT64_CHUNK = 24
CPU_FLOAT32_CHUNK = 32


def chunk_size(batch: int) -> int:
    """Robots per call of a batched MJX program (see CPU_FLOAT64_CHUNK)."""
    if jax.default_backend() == "cpu":
        if jax.config.read("jax_enable_x64"):
            return min(batch, CPU_FLOAT64_CHUNK)
        return min(batch, CPU_FLOAT32_CHUNK)
    return batch
