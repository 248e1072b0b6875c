"""A synthetic pipe-shaped learned model of paper size, for verify/ benchmarks.

Layers of states follow the 13 steps of a scripted stand-up; each state has a few
tried actions whose observed successors lie mostly in the next layer, some in its
own layer, a few in the unsafe states; the last layer reaches the goal. Observation
counts are random, so the reference's pseudo-count rule adds unknown mass to `far`.
The result is a `ChoiceModel` + σ weights, like the ones learn/ produces.
"""

from __future__ import annotations

import numpy as np

from mjx_standup.learn.run import ACTIONS
from mjx_standup.verify.dtmc import SpecialStates, build_choice_model


def pipe_counts(
    n_states: int = 17_618,
    layers: int = 13,
    actions: int = 8,
    successors: int = 5,
    seed: int = 0,
    tau: float = 10.0,
    self_loop: int = 0,
):
    """(σ [S, 730], counts (s, a, s_next, n), special): what learn/ gives
    `build_choice_model`.

    `self_loop` adds that many observations of "stayed in the same discretized
    state" to every (s, a): learned pipes have many such steps, and they make the
    chain mix slowly (the reference's anchor chain needed ~10K naive VI sweeps).
    """
    rng = np.random.default_rng(seed)
    n_core = n_states - 4
    special = SpecialStates(
        init=0, fallen=n_core, collided=n_core + 1, far=n_core + 2, goal=n_core + 3
    )
    layer_of = np.sort(rng.integers(0, layers, size=n_core))
    layer_of[0] = 0
    starts = np.searchsorted(layer_of, np.arange(layers + 1))
    s_list, a_list, t_list, c_list = [], [], [], []
    policy_rows, policy_cols, policy_vals = [], [], []
    for s in range(n_core):
        lay = layer_of[s]
        acts = rng.choice(729, size=actions, replace=False)
        q = rng.normal(50, 30, size=actions)
        z = np.exp((q - q.max()) / tau)
        policy_rows += [s] * actions
        policy_cols += acts.tolist()
        policy_vals += (z / z.sum()).tolist()
        for a in acts:
            k = int(rng.integers(1, successors + 1))
            nxt = []
            for _ in range(k):
                r = rng.random()
                if lay == layers - 1 and r < 0.5:
                    nxt.append(special.goal)
                elif r < 0.03:
                    nxt.append(int(rng.choice([special.fallen, special.collided])))
                elif r < 0.25 or lay == layers - 1:
                    nxt.append(int(rng.integers(starts[lay], starts[lay + 1])))
                else:
                    nxt.append(int(rng.integers(starts[lay + 1], starts[lay + 2])))
            nxt = np.unique(nxt)
            c = rng.integers(1, 60, size=nxt.size)
            if self_loop:
                c = np.where(nxt == s, c + self_loop, c)
                if s not in nxt:
                    nxt, c = np.append(nxt, s), np.append(c, self_loop)
            s_list += [s] * nxt.size
            a_list += [int(a)] * nxt.size
            t_list += nxt.tolist()
            c_list += c.tolist()
    policy = np.zeros((n_states, 730))
    policy[policy_rows, policy_cols] = policy_vals
    policy[n_core:, ACTIONS.reset] = 1.0
    counts = tuple(np.asarray(v) for v in (s_list, a_list, t_list, c_list))
    return policy, counts, special


def pipe_model(n_states: int = 17_618, **kw):
    """Returns (model, weights, special) with about 400K DTMC transitions at the
    default size (`pipe_counts`'s arguments)."""
    policy, counts, special = pipe_counts(n_states, **kw)
    model, weights = build_choice_model(policy, counts, special, actions=ACTIONS)
    return model, weights, special
