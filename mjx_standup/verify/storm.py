"""Optional cross-check against Storm through stormpy 2.0 (the `test` extra).

Builds the same DTMC in memory (SparseMatrixBuilder + StateLabeling) and reads
P=? [F label] with Storm's default sound engine, with its bounds where it gives them.
"""

from __future__ import annotations

import numpy as np

from mjx_standup.verify.dtmc import Dtmc


class StormUnavailable(RuntimeError):
    """stormpy is not installed."""


def _stormpy():
    try:
        import stormpy
    except ImportError:
        raise StormUnavailable(
            "the Storm cross-check needs stormpy: pip install 'mjx-standup[test]'"
        ) from None
    return stormpy


def to_storm(dtmc: Dtmc, extra_labels: dict[str, np.ndarray] | None = None):
    """The DTMC as a `stormpy.SparseDtmc` (labels plus `init`)."""
    stormpy = _stormpy()
    n = dtmc.n_states
    builder = stormpy.datastructures.SparseMatrixBuilder[float](
        rows=n, columns=n, entries=dtmc.n_transitions
    )
    for s in range(n):
        lo, hi = int(dtmc.indptr[s]), int(dtmc.indptr[s + 1])
        for d, p in zip(dtmc.indices[lo:hi].tolist(), dtmc.probs[lo:hi].tolist()):
            builder.add_next_value(s, d, p)
    labeling = stormpy.models.StateLabeling(n)
    labels = dtmc.all_labels()
    labels.update(extra_labels or {})
    for name, states in labels.items():
        labeling.add_label(name)
        for s in np.asarray(states).tolist():
            labeling.add_label_to_state(name, int(s))
    components = stormpy.models.SparseModelComponents[float](
        transition_matrix=builder.build(), state_labeling=labeling
    )
    if dtmc.rewards is not None:
        components.reward_models = {
            "": stormpy.models.SparseRewardModel[float](
                optional_state_reward_vector=[float(r) for r in dtmc.rewards]
            )
        }
    return stormpy.models.SparseDtmc[float](components)


def storm_reach(dtmc: Dtmc, target: np.ndarray, model=None) -> np.ndarray:
    """Storm's P(F target) from every state (default sound engine)."""
    stormpy = _stormpy()
    if model is None:
        model = to_storm(dtmc, {"_target": np.flatnonzero(target)})
    prop = stormpy.parse_properties('P=? [F "_target"]')[0]
    result = stormpy.model_checking(model, prop)
    return np.asarray(result.get_value_vector(), np.float64)


def storm_check(dtmc: Dtmc, prop: str, model=None) -> np.ndarray:
    """Storm's value of the PCTL property `prop` from every state (its default
    sound engine; the DTMC's state rewards as the reward model, if any)."""
    stormpy = _stormpy()
    if model is None:
        model = to_storm(dtmc)
    formula = stormpy.parse_properties(prop)[0]
    result = stormpy.model_checking(model, formula)
    return np.asarray(result.get_value_vector(), np.float64)
