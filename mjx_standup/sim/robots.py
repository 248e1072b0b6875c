"""Per-robot helpers for batched MJX programs: gather, select and precision.

A batched program carries pytrees (EnvState, EnvParams, ...) whose leaves have a
leading robot axis; these helpers gather robots by index and select per robot
between two such trees, and run a function at full float32 matmul precision.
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
