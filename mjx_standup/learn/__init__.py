"""learn/: the pipe state space, tabular Q-learning, observation counts, runs.

- `pipe`: the state-action pipe around the scripted stand-up (states.npz);
- `mapper`: grid discretizer, exact nearest-state mapping, the growth hook;
- `qlearn`: pure Q init/update (duplicates averaged), ε-greedy, the schedule;
- `counts`: M(s, a, s') in bounded memory, with overflow accounting;
- `loop`: batched lockstep episodes; `run`: run directories, checkpoints, resume.
"""

from mjx_standup.learn.counts import Counts, add, merge, rescale
from mjx_standup.learn.mapper import (
    Grid,
    StateTable,
    add_states,
    default_cells,
    map_states,
)
from mjx_standup.learn.qlearn import QParams, epsilon_greedy, grow, init, update

__all__ = [
    "Counts",
    "Grid",
    "QParams",
    "StateTable",
    "add",
    "add_states",
    "default_cells",
    "epsilon_greedy",
    "grow",
    "init",
    "map_states",
    "merge",
    "rescale",
    "update",
]
