"""verify/: DTMCs from (policy, counts), sound reachability, repair, Storm I/O."""

from mjx_standup.verify.dtmc import (
    ActionIds,
    ChoiceModel,
    Dtmc,
    SpecialStates,
    build_choice_model,
    build_dtmc,
    policy_from_q,
)
from mjx_standup.verify.explicit import ModelFileError, load_dtmc, read_drn
from mjx_standup.verify.reach import ReachResult, reach, reach_labels
from mjx_standup.verify.repair import RepairResult, optimal_bound, repair

__all__ = [
    "ActionIds",
    "ChoiceModel",
    "Dtmc",
    "ModelFileError",
    "ReachResult",
    "RepairResult",
    "SpecialStates",
    "build_choice_model",
    "build_dtmc",
    "load_dtmc",
    "optimal_bound",
    "policy_from_q",
    "reach",
    "reach_labels",
    "read_drn",
    "repair",
]
