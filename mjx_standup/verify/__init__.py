"""verify/: DTMCs from (policy, counts), sound reachability, repair, Storm I/O, PCTL.

- `dtmc`: DTMCs and the learned choice model; `explicit`: Storm/PRISM files;
- `graph`, `host`: graph precomputation and certified solves on the host (no JAX),
  `pctl`: properties, `check`: model files (what `mjx-standup check` runs);
- `reach`: the jitted certified solver, `repair`: greedy repair as one jitted loop
  (both also for many models in one batched program: `reach_many`, `repair_many`);
- `device`: learned models built, precomputed and read on the device, from σ and
  learn/'s counts table where they are (`device_model`, `reach_labels_device`);
- `storm`: the cross-check against stormpy.

Names are imported on first use, so that a one-shot check on the host never
imports JAX.
"""

import importlib

_WHERE = {
    "ActionIds": "dtmc",
    "DeviceModel": "device",
    "device_model": "device",
    "reach_labels_device": "device",
    "ChoiceModel": "dtmc",
    "Dtmc": "dtmc",
    "SpecialStates": "dtmc",
    "build_choice_model": "dtmc",
    "build_dtmc": "dtmc",
    "policy_from_q": "dtmc",
    "ModelFileError": "explicit",
    "load_dtmc": "explicit",
    "read_drn": "explicit",
    "ReachResult": "host",
    "reach": "reach",
    "reach_labels": "reach",
    "reach_labels_many": "reach",
    "reach_many": "reach",
    "RepairResult": "repair",
    "optimal_bound": "repair",
    "repair": "repair",
    "repair_many": "repair",
}

__all__ = sorted(_WHERE)


def __getattr__(name):
    if name in _WHERE:
        module = importlib.import_module(f"mjx_standup.verify.{_WHERE[name]}")
        return getattr(module, name)
    raise AttributeError(f"module 'mjx_standup.verify' has no attribute {name!r}")
