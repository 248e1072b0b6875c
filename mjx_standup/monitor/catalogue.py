"""The fault catalogue (the paper's §V cases plus a baseline) and fault-name resolution.

A fault name is a catalogue name, `action:top<k>` (the k actions the learned policy
executes most often, which is how the paper chose its faulty actions), or anything
the grammar of `mjx_standup.sim.faults` accepts (`partial:left_knee:0.5`,
`random:both_elbows:10`, combinations with `+`). Each catalogue case carries the
paper's reported outcome for the summary table.
"""

from __future__ import annotations

import dataclasses
import re

import numpy as np

from mjx_standup.sim.faults import FaultError, FaultParams, parse_fault

VERDICTS = ("unaffected", "recovered", "partly", "catastrophic")


@dataclasses.dataclass(frozen=True)
class Case:
    name: str
    paper_first: str  # the paper's first iteration
    paper_after: str  # the paper's outcome after monitoring
    paper_verdict: str  # one of VERDICTS, our reading of the paper's row


CATALOGUE: dict[str, Case] = {
    c.name: c
    for c in (
        Case("none", "(no fault; not a case of the paper)", "", ""),
        Case(
            "action:579",
            "all episodes collided",
            "from iteration 4: 45 goal / 15 collided, no further gain",
            "partly",
        ),
        Case(
            "action:579,337",
            "all collided",
            "oscillates collided/far, never goal",
            "catastrophic",
        ),
        Case(
            "actuator:left_ankle_swing",
            "never goal, ends far",
            "never goal",
            "catastrophic",
        ),
        Case(
            "actuator:left_elbow",
            "22 goal, rest far",
            "iteration 2 on: all goal",
            "recovered",
        ),
        Case(
            "actuator:right_elbow",
            "(the paper's list names the right elbow, its text the left)",
            "",
            "",
        ),
        Case("actuator:both_elbows", "goal already", "stays goal", "unaffected"),
        Case(
            "actuator:both_shoulder_laterals",
            "27/30 far",
            "never goal",
            "catastrophic",
        ),
        Case("encoder:both_elbows", "57/60 goal, 3 far", "unchanged", "unaffected"),
        Case(
            "encoder:both_shoulder_laterals",
            "all far",
            "never goal",
            "catastrophic",
        ),
        # The paper's 579 and 337 were its policy's most frequent actions; on our
        # sequence neither is scripted, so these two carry the paper's rows.
        Case(
            "action:top1",
            "all episodes collided (paper: action 579)",
            "from iteration 4: 45 goal / 15 collided, no further gain",
            "partly",
        ),
        Case(
            "action:top2",
            "all collided (paper: actions 579 + 337)",
            "oscillates collided/far, never goal",
            "catastrophic",
        ),
    )
}

# The paper's eight cases and the baseline: what `sweep --preset paper` runs. Its
# faulty actions are chosen as the paper chose them, the learned policy's most
# frequent (docs/PROTOCOL.md, row 2); action:579 and action:579,337 stay in the
# catalogue under their ids.
PAPER_FAULTS = (
    "none",
    "action:top1",
    "action:top2",
    "actuator:left_ankle_swing",
    "actuator:left_elbow",
    "actuator:both_elbows",
    "actuator:both_shoulder_laterals",
    "encoder:both_elbows",
    "encoder:both_shoulder_laterals",
)

_TOP = re.compile(r"^action:top(\d+)$")
MAX_TOP = 10  # action:top<k> takes k in 1..MAX_TOP


def catalogue_help() -> str:
    return ", ".join(CATALOGUE)


def top_actions(policy: np.ndarray, visits: np.ndarray, k: int) -> list[int]:
    """The k increment actions the policy executes most often: the largest
    Σ_s visits(s) · σ(s, a), with visits the learned observations of each state."""
    from mjx_standup.sim import constants as C

    mass = np.asarray(visits, np.float64) @ np.asarray(policy, np.float64)
    mass[[C.NULL_ACTION, C.RESET_ACTION]] = -1.0
    order = np.argsort(-mass, kind="stable")
    return [int(a) for a in order[:k]]


def resolve(name: str, top: list[int] | None = None) -> tuple[str, FaultParams]:
    """(the concrete specification, its FaultParams) for a fault name.

    `top` lists the learned policy's most frequent actions (for `action:top<k>`).
    A name that does not parse raises FaultError naming the problem and the
    catalogue.
    """
    name = name.strip()
    m = _TOP.match(name)
    if m:
        k = int(m.group(1))
        if top is None:
            raise FaultError(f"{name!r} needs a learned policy to choose the actions")
        if not 1 <= k <= len(top):
            raise FaultError(f"{name!r}: k must be in 1..{len(top)}")
        spec = "action:" + ",".join(str(a) for a in top[:k])
    else:
        spec = name
    try:
        return spec, parse_fault(spec)
    except FaultError as e:
        raise FaultError(f"{e}; the catalogue: {catalogue_help()}") from None


def verdict(first_goal: float, last_goal: float, good: float = 0.75) -> str:
    """Our reading of a case from goal rates: `unaffected` (≥ good from the first
    iteration), `recovered` (reaches ≥ good), `partly` (some goal), `catastrophic`
    (no goal at the end)."""
    if last_goal <= 0:
        return "catastrophic"
    if last_goal >= good:
        return "unaffected" if first_goal >= good else "recovered"
    return "partly"


def relearn_case(cases: list[dict]) -> dict | None:
    """The first case of a monitoring summary (report's summary.json rows) that
    failed for want of knowledge: catastrophic, while the scripted stand-up under
    its fault reaches the goal, so the faulty robot can stand and what it lacks
    is a table of its own states (learning again on it: the paper's future-work
    outer loop). None where no case is such."""
    for case in cases:
        scripted = case.get("scripted") or {}
        if case.get("verdict") == "catastrophic" and scripted.get("outcome") == "goal":
            return case
    return None


# What `scripted_outcomes` reports per fault: the task's end codes by name.
_SCRIPTED_ENDS = ("running", "goal", "fallen", "collided", "unstable")


def scripted_outcomes(
    faults: dict[str, FaultParams], model_path=None, motion_cfg=None, timestep=None
) -> dict[str, dict]:
    """What the robot does under each fault when it just plays the scripted
    stand-up: one robot per fault, no initial noise, nominal friction, on MuJoCo C
    (`CpuBatch`, all faults in one batch). The physical reference of a monitoring
    summary: a case whose robot stands up here but not under the learned policy
    failed for want of knowledge (states the model lacks), not of physics.

    Returns {spec: {"outcome": name, "step": k}}: the end at the k-th scripted
    action (goal, fallen, collided, unstable), or "running" with k = 13 when the
    sequence ended without any of them (the robot did not stand)."""
    import jax

    from mjx_standup.sim import task
    from mjx_standup.sim.cpu_batch import CpuBatch
    from mjx_standup.sim.scripted import SCRIPTED

    specs = list(faults)
    if not specs:
        return {}
    stacked = jax.tree_util.tree_map(
        lambda *x: np.stack([np.asarray(v) for v in x]), *faults.values()
    )
    batch = CpuBatch(
        len(specs),
        model_path,
        fault=stacked,
        motion_cfg=motion_cfg,
        threads=1,
        timestep=timestep,
    )
    batch.reset()
    end = np.full(len(specs), task.RUNNING)
    step = np.full(len(specs), len(SCRIPTED))
    for k, a in enumerate(SCRIPTED, start=1):
        out = batch.step(np.full(len(specs), a))
        new = (end == task.RUNNING) & (out != task.RUNNING)
        end[new], step[new] = out[new], k
    return {
        s: dict(outcome=_SCRIPTED_ENDS[int(end[i])], step=int(step[i]))
        for i, s in enumerate(specs)
    }
