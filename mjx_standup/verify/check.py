"""Model checking and repair on model files: what `mjx-standup check` and `repair`
do with a `.tra`/`.lab` pair, a DRN file or an MDP with a policy CSV.

- `check_file`: P(F label) at the initial state for every label, and `total` for
  the union of the unsafe labels, with certified bounds; `storm_agreement`
  compares each answer with Storm's.
- `mdp_choice_model`, `read_policy_csv`, `write_policy_csv`: an explicit MDP as
  a `ChoiceModel` whose choices are the MDP's local choice indices, and policies
  as CSV rows `state,choice,probability`.
"""

from __future__ import annotations

import csv
import dataclasses
import time
import warnings

import numpy as np

from mjx_standup.files import atomic
from mjx_standup.verify.dtmc import ChoiceModel, Dtmc
from mjx_standup.verify.explicit import (
    ExplicitMdp,
    ModelFileError,
    load_dtmc,
    read_drn,
    read_lab,
    read_mdp_tra,
)
from mjx_standup.verify.reach import reach


@dataclasses.dataclass
class FileCheck:
    """The answers of `check_file` (plain data, see `as_dict`)."""

    dtmc: Dtmc
    names: list[str]  # labels checked one by one
    masks: list[np.ndarray]  # their target masks, then the unsafe union's
    results: list  # ReachResult per mask
    unsafe: list[str]
    seconds: float
    warnings: list[str]

    def as_dict(self) -> dict:
        d, res = self.dtmc, self.results
        return {
            "init": d.init,
            "reach": {k: r.at(d.init) for k, r in zip(self.names, res)},
            "total": res[-1].at(d.init) if self.unsafe else None,
            "unsafe": self.unsafe,
            "bound": max(r.bound for r in res),
            "certified": all(r.certified for r in res),
            "iterations": int(sum(r.iterations for r in res)),
            "methods": sorted({r.method for r in res}),
            "seconds": self.seconds,
            "states": d.n_states,
            "transitions": d.n_transitions,
        }


def read_model(model: str, labels: str | None = None, normalize: bool = False):
    """A DTMC from MODEL.drn, or MODEL.tra with its .lab; (dtmc, warnings)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if model.endswith(".drn"):
            dtmc = read_drn(model, normalize=normalize)
        else:
            if labels is None:
                raise ModelFileError(
                    model, None, "a .tra model needs its .lab file: MODEL.tra MODEL.lab"
                )
            dtmc = load_dtmc(model, labels, normalize=normalize)
    return dtmc, [str(w.message) for w in caught]


def check_file(
    model: str,
    labels: str | None = None,
    *,
    unsafe=("fallen", "collided", "far"),
    precision: float = 1e-6,
    method: str = "auto",
    normalize: bool = False,
) -> FileCheck:
    """Check every label of a model file, and the union of `unsafe`."""
    dtmc, warned = read_model(model, labels, normalize)
    names = [k for k in dtmc.labels if k not in ("init", "deadlock")]
    unsafe = [u for u in unsafe if u]
    missing = [u for u in unsafe if u not in dtmc.labels]
    if missing:
        known = ", ".join(sorted(dtmc.labels))
        raise ModelFileError(
            model,
            None,
            f"unsafe label(s) {', '.join(missing)} not in the model ({known}); "
            "name others with --unsafe, or --unsafe '' for none",
        )
    masks = [dtmc.mask(k) for k in names]
    if unsafe:
        masks.append(dtmc.mask(unsafe))
    t0 = time.perf_counter()
    results = reach(dtmc, np.stack(masks), epsilon=precision, method=method)
    return FileCheck(
        dtmc, names, masks, results, unsafe, time.perf_counter() - t0, warned
    )


def storm_agreement(fc: FileCheck) -> dict:
    """Storm's answer for every checked target and whether it lies within our
    certified bound (raises verify.storm.StormUnavailable without stormpy)."""
    from mjx_standup.verify.storm import storm_reach

    d = fc.dtmc
    names = fc.names + (["total"] if fc.unsafe else [])
    out = {}
    for k, m, r in zip(names, fc.masks, fc.results):
        v = float(storm_reach(d, m)[d.init])
        out[k] = {
            "value": v,
            "agrees": abs(v - r.at(d.init)) <= r.bound + 2e-6 * max(v, 1e-300) + 1e-12,
        }
    return out


def mdp_model(tra: str, lab: str, normalize: bool = False):
    """(ExplicitMdp, ChoiceModel) of an MDP .tra and its .lab (one init state)."""
    mdp = read_mdp_tra(tra, normalize=normalize)
    labels = read_lab(lab, mdp.n_states)
    init = labels.get("init")
    if init is None or init.size != 1:
        raise ModelFileError(lab, None, "need exactly one 'init' state")
    return mdp, mdp_choice_model(mdp, labels, int(init[0]))


def mdp_choice_model(mdp: ExplicitMdp, labels: dict, init: int) -> ChoiceModel:
    """An explicit MDP as a ChoiceModel (choice actions: local choice indices)."""
    return ChoiceModel(
        n_states=mdp.n_states,
        choice_state=mdp.choice_state,
        choice_action=mdp.choice_local,
        entry_choice=mdp.entry_choice,
        entry_next=mdp.entry_next,
        entry_prob=mdp.entry_prob,
        labels=labels,
        init=init,
    )


def uniform_policy(mdp: ExplicitMdp) -> np.ndarray:
    """Equal weight on each state's choices."""
    per = np.bincount(mdp.choice_state, minlength=mdp.n_states)
    return 1.0 / per[mdp.choice_state]


def read_policy_csv(path: str, mdp: ExplicitMdp) -> np.ndarray:
    """Per-choice weights from a CSV `state,choice,probability` file."""
    key = {
        (int(s), int(c)): i
        for i, (s, c) in enumerate(zip(mdp.choice_state, mdp.choice_local))
    }
    w = np.zeros(mdp.choice_state.size)
    try:
        with open(path, newline="") as f:
            for lineno, rec in enumerate(csv.reader(f), 1):
                if not rec or rec[0].strip().startswith("#") or rec[0] == "state":
                    continue
                try:
                    s, c, p = int(rec[0]), int(rec[1]), float(rec[2])
                except (ValueError, IndexError):
                    raise ModelFileError(
                        path, lineno, "expected 'state,choice,probability'"
                    ) from None
                if (s, c) not in key:
                    raise ModelFileError(path, lineno, f"state {s} has no choice {c}")
                if not 0 <= p <= 1:
                    raise ModelFileError(path, lineno, f"probability {p} not in [0, 1]")
                w[key[(s, c)]] = p
    except FileNotFoundError:
        raise ModelFileError(path, None, "no such file") from None
    except UnicodeDecodeError:
        raise ModelFileError(path, None, "not a text file") from None
    sums = np.bincount(mdp.choice_state, weights=w, minlength=mdp.n_states)
    bad = np.flatnonzero(np.abs(sums - 1) > 1e-6)
    if bad.size:
        raise ModelFileError(
            path, None, f"the policy of state {bad[0]} sums to {sums[bad[0]]:.6g}"
        )
    return w


def write_policy_csv(path: str, mdp: ExplicitMdp, weights) -> None:
    """σ as CSV rows `state,choice,probability`, atomically."""
    with atomic(path, "w") as f:
        f.write("state,choice,probability\n")
        for s, c, p in zip(mdp.choice_state, mdp.choice_local, weights):
            f.write(f"{s},{c},{float(p)!r}\n")
