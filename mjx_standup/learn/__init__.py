"""learn/: observation counts, tabular Q-learning and the nearest-state mapper.

Built so far (the learn issue): `counts` (M in bounded memory, with overflow
accounting), `qlearn` (pure Q init/update with averaged duplicates, ε-greedy,
the reference schedule), `mapper` (grid discretizer and exact nearest-state
mapping). Pipe generation, the learning loop and run directories come next.
"""

from mjx_standup.learn.counts import Counts, add, merge, rescale
from mjx_standup.learn.mapper import Grid, StateTable, default_cells, map_states
from mjx_standup.learn.qlearn import QParams, epsilon_greedy, init, update

__all__ = [
    "Counts",
    "Grid",
    "QParams",
    "StateTable",
    "add",
    "default_cells",
    "epsilon_greedy",
    "init",
    "map_states",
    "merge",
    "rescale",
    "update",
]
