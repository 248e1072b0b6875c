"""Tabular ε-greedy Q-learning on a dense Q [S, 730], as pure init/update functions.

Rules of the reference (docs/PROTOCOL.md, "Q-learning"): Q starts at a constant
(10); α = 0.5 decays ×0.999 per decay step while above 0.1; ε = 0.15 likewise;
γ = 0.9 (`decayed`: the value after k decay steps, in closed form).
Everything one may sweep lives in `QParams` (a pytree), nothing in globals.

A batch of B transitions (s, a, r, s', done) updates Q in one step. Duplicate
(s, a) pairs inside one batch are **averaged**: every occurrence computes its target
r + γ·(1 − done)·max_a' Q(s', a') from the Q of before the batch, and

    Q(s, a) ← Q(s, a) + mean over the occurrences of α_i·(target_i − Q(s, a)),

which with one α for all is (1 − α)·Q(s, a) + α·mean(targets); α may differ per
transition (the learning rate of the episode it belongs to).

So the result does not depend on the order of the robots in a batch (sequential
semantics would), and a batch of distinct pairs is exactly B sequential updates.
Padding rows (valid = False) change nothing.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

Q_INIT = 10.0


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class QParams:
    """Learning-rate and exploration schedule (all sweepable)."""

    alpha: jax.Array  # [] float32, learning rate
    gamma: jax.Array  # [] float32, discount
    epsilon: jax.Array  # [] float32, exploration rate
    alpha_decay: jax.Array  # [] float32, ×per batch while alpha > alpha_min
    alpha_min: jax.Array  # [] float32
    epsilon_decay: jax.Array  # [] float32
    epsilon_min: jax.Array  # [] float32

    @classmethod
    def reference(cls, **overrides) -> QParams:
        values = dict(
            alpha=0.5,
            gamma=0.9,
            epsilon=0.15,
            alpha_decay=0.999,
            alpha_min=0.1,
            epsilon_decay=0.999,
            epsilon_min=0.1,
        )
        unknown = set(overrides) - set(values)
        if unknown:
            raise ValueError(f"unknown Q-learning parameter(s): {sorted(unknown)}")
        values.update(overrides)
        return cls(**{k: jnp.float32(v) for k, v in values.items()})

    def decayed(self) -> QParams:
        """The schedule after one batch (the reference's "×0.999 while > 0.1")."""
        return dataclasses.replace(
            self,
            alpha=jnp.where(
                self.alpha > self.alpha_min, self.alpha * self.alpha_decay, self.alpha
            ),
            epsilon=jnp.where(
                self.epsilon > self.epsilon_min,
                self.epsilon * self.epsilon_decay,
                self.epsilon,
            ),
        )


def decayed(start: float, factor: float, floor: float, k) -> np.ndarray:
    """The value after k decay steps (k an int or an array) of the reference's
    "×factor while > floor": it decays until it first drops to or below the
    floor, then stays; start·factor^min(k, K) in float64, returned as float32."""
    k = np.asarray(k, np.float64)
    if start <= floor or factor >= 1:
        return np.full(k.shape, start, np.float32)
    # The k-th decay happens while the value before it is > floor.
    K = math.floor(math.log(floor / start) / math.log(factor)) + 1
    while K > 0 and start * factor ** (K - 1) <= floor:  # guard rounding
        K -= 1
    while start * factor**K > floor:
        K += 1
    return (start * factor ** np.minimum(k, K)).astype(np.float32)


def init(n_states: int, n_actions: int = 730, value: float = Q_INIT) -> jax.Array:
    """Q [S, A] float32, constant."""
    return jnp.full((n_states, n_actions), value, jnp.float32)


@jax.jit
def update(q, s, a, r, s_next, done, alpha, gamma, valid=None):
    """Q after one batch of transitions ([B] each), duplicates averaged; α is one
    number or one per transition."""
    n_states, n_actions = q.shape
    valid = jnp.ones(s.shape, bool) if valid is None else valid
    alpha = jnp.broadcast_to(jnp.asarray(alpha, q.dtype), s.shape)
    target = r + gamma * jnp.where(done, 0.0, jnp.max(q[s_next], axis=1))
    flat = jnp.where(valid, s * n_actions + a, n_states * n_actions)  # OOB: dropped
    size = n_states * n_actions
    hits = jnp.zeros(size, q.dtype).at[flat].add(1.0, mode="drop")
    a_sum = jnp.zeros(size, q.dtype).at[flat].add(alpha, mode="drop")
    at_sum = jnp.zeros(size, q.dtype).at[flat].add(alpha * target, mode="drop")
    qf = q.reshape(-1)
    qf = jnp.where(hits > 0, qf + (at_sum - a_sum * qf) / jnp.maximum(hits, 1.0), qf)
    return qf.reshape(q.shape)


def epsilon_greedy(key, q_rows, epsilon, allowed=None):
    """Actions [B] for Q rows [B, A]: uniform among allowed actions with probability
    ε, else the greedy one (ties broken uniformly)."""
    b, n_actions = q_rows.shape
    allowed = jnp.ones_like(q_rows, bool) if allowed is None else allowed
    k_explore, k_random, k_tie = jax.random.split(key, 3)
    masked = jnp.where(allowed, q_rows, -jnp.inf)
    best = masked == jnp.max(masked, axis=1, keepdims=True)
    noise = jax.random.uniform(k_tie, q_rows.shape)
    greedy = jnp.argmax(jnp.where(best, noise, -1.0), axis=1)
    logits = jnp.where(allowed, 0.0, -jnp.inf)
    random = jax.random.categorical(k_random, logits, axis=1)
    explore = jax.random.uniform(k_explore, (b,)) < epsilon
    return jnp.where(explore, random, greedy).astype(jnp.int32)


def grow(q: jax.Array, n_states: int, value: float = Q_INIT) -> jax.Array:
    """Q with rows added (constant `value`) up to n_states; existing rows kept."""
    extra = n_states - q.shape[0]
    if extra < 0:
        raise ValueError(f"cannot shrink Q from {q.shape[0]} to {n_states} states")
    return jnp.concatenate([q, jnp.full((extra, q.shape[1]), value, q.dtype)])
