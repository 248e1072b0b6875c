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

ROBOT_UNSAFE = ("fallen", "collided", "far")


@dataclasses.dataclass
class FileCheck:
    """The answers of `check_file` (plain data, see `as_dict`)."""

    dtmc: Dtmc
    names: list[str]  # what was checked: labels (P(F label)), "total", properties
    props: list  # the pctl.Property of each name
    results: list  # ReachResult per name
    unsafe: list[str]
    seconds: float
    warnings: list[str]

    @property
    def inits(self) -> list[int]:
        return [int(s) for s in self.dtmc.inits]

    def as_dict(self) -> dict:
        d, res, inits = self.dtmc, self.results, self.inits
        out = {
            "init": d.init,
            "reach": {k: r.at(d.init) for k, r in zip(self.names, res)},
            "total": res[self.names.index("total")].at(d.init)
            if "total" in self.names
            else None,
            "unsafe": self.unsafe,
            "bound": max((r.bound for r in res), default=0.0),
            "bounds": {k: r.bound for k, r in zip(self.names, res)},
            "certified": all(r.certified for r in res),
            "iterations": int(sum(r.iterations for r in res)),
            "methods": sorted({r.method for r in res}),
            "seconds": self.seconds,
            "states": d.n_states,
            "transitions": d.n_transitions,
            "properties": {k: p.text for k, p in zip(self.names, self.props)},
        }
        if len(inits) > 1:
            out["inits"] = inits
            out["per_init"] = {
                k: [r.at(s) for s in inits] for k, r in zip(self.names, res)
            }
        return out


def read_model(
    model: str,
    labels: str | None = None,
    normalize: bool = False,
    rewards: str | None = None,
):
    """A DTMC from MODEL.drn, or MODEL.tra with its .lab (and state rewards from a
    `state reward` file); (dtmc, warnings)."""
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
    if rewards is not None:
        dtmc = dataclasses.replace(dtmc, rewards=read_rewards(rewards, dtmc.n_states))
    return dtmc, [str(w.message) for w in caught]


def read_rewards(path: str, n_states: int) -> np.ndarray:
    """State rewards from lines `state reward` (Storm's .rew; `#` comments)."""
    out = np.zeros(n_states)
    try:
        with open(path) as f:
            for lineno, line in enumerate(f, 1):
                text = line.split("#", 1)[0].strip()
                if not text:
                    continue
                parts = text.split()
                try:
                    s, r = int(parts[0]), float(parts[1])
                except (ValueError, IndexError):
                    raise ModelFileError(
                        path, lineno, "expected 'state reward'"
                    ) from None
                if not 0 <= s < n_states or not np.isfinite(r):
                    raise ModelFileError(path, lineno, f"bad state {s} or reward {r}")
                out[s] = r
    except FileNotFoundError:
        raise ModelFileError(path, None, "no such file") from None
    except UnicodeDecodeError:
        raise ModelFileError(path, None, "not a text file") from None
    return out


def check_file(
    model: str,
    labels: str | None = None,
    *,
    unsafe=None,
    properties=(),
    precision: float = 1e-6,
    method: str = "auto",
    normalize: bool = False,
    rewards: str | None = None,
) -> FileCheck:
    """Check a model file: every `properties` formula (PCTL, verify.pctl), or
    without them P(F label) for every label, and `total` for the union of `unsafe`
    (default: the robot's fallen, collided, far where the model has all three).

    `method` "auto" or "host" solves on the host (verify.host: no JAX); "krylov",
    "direct" or "interval" use the jitted solver of verify.reach for P(F label)."""
    from mjx_standup.verify import host, pctl

    dtmc, warned = read_model(model, labels, normalize, rewards)
    if unsafe is None:
        unsafe = [u for u in ROBOT_UNSAFE if u in dtmc.labels]
        if len(unsafe) < len(ROBOT_UNSAFE):
            unsafe = []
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
    try:
        if properties:
            props = [pctl.parse(t) for t in properties]
            names = list(properties)
        else:
            names = [k for k in dtmc.labels if k not in ("init", "deadlock")]
            props = [pctl.parse(f'P=? [F "{k}"]') for k in names]
            if unsafe:
                names.append("total")
                union = " | ".join(f'"{u}"' for u in unsafe)
                props.append(pctl.parse(f"P=? [F ({union})]"))
    except pctl.PropertyError as e:
        raise ModelFileError(model, None, str(e)) from None
    t0 = time.perf_counter()
    try:
        if method in ("auto", "host"):
            inits = dtmc.inits
            # The matrix, its graph and the live states, shared by the properties.
            m = dtmc.matrix()
            graph = host.Graph(m)
            live = host.live_states(graph, inits)
            results = [
                pctl.check(
                    dtmc,
                    p,
                    inits=inits,
                    epsilon=precision,
                    rewards=dtmc.rewards,
                    matrix=m,
                    live=live,
                    graph=graph,
                )
                for p in props
            ]
        else:
            results = _jax_reach(dtmc, props, precision, method)
    except pctl.PropertyError as e:
        raise ModelFileError(model, None, str(e)) from None
    return FileCheck(
        dtmc, names, props, results, unsafe, time.perf_counter() - t0, warned
    )


def _jax_reach(dtmc, props, precision, method):
    """P(F φ) by the jitted solver of verify.reach (other properties refused)."""
    from mjx_standup.verify import pctl
    from mjx_standup.verify.reach import reach as jax_reach

    masks = []
    for p in props:
        if p.kind != "P" or p.op != "F" or p.steps is not None:
            raise pctl.PropertyError(
                f"{p.text!r}: --method {method} checks P=? [F φ] only (use auto)"
            )
        masks.append(pctl.states(p.right, dtmc.labels, dtmc.n_states))
    return jax_reach(dtmc, np.stack(masks), epsilon=precision, method=method)


def agrees_with_storm(ours, theirs, bound):
    """Within our certified bound plus Storm's default precision (relative 2e-6:
    its value iteration is not exact); both infinite also agrees."""
    ours, theirs = np.asarray(ours, np.float64), np.asarray(theirs, np.float64)
    tol = bound + 2e-6 * np.maximum(np.abs(theirs), 1e-300) + 1e-12
    both_inf = np.isinf(theirs) & np.isinf(ours)
    return bool(np.all(both_inf | (np.abs(theirs - ours) <= tol)))


def storm_agreement(fc: FileCheck) -> dict:
    """Storm's answer for every checked property at each initial state and whether
    it lies within our certified bound (raises verify.storm.StormUnavailable
    without stormpy)."""
    from mjx_standup.verify.storm import storm_check

    out = {}
    for name, p, r in zip(fc.names, fc.props, fc.results):
        theirs = storm_check(fc.dtmc, p.text)
        ours = np.array([r.at(s) for s in fc.inits])
        vals = np.array([theirs[s] for s in fc.inits])
        out[name] = {
            "value": float(vals[0]),
            "agrees": agrees_with_storm(ours, vals, r.bound),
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
