"""Faults as data: `FaultParams` arrays that one compiled step serves for every fault.

Kinds (the paper's §V plus its future-work dynamic faults):
- `actuator:<joints>`: the servo's output stays at the zero position.
- `encoder:<joints>`: the joint's reading in the observation is stuck at 0
  (as the reference implementation did: the observed state only).
- `action:<id>[,<id>...]`: taking one of these action ids ends in `collided`
  (the reference forced the observed outcome).
- `partial:<joints>:<fraction>`: the joint reaches only that fraction of each
  commanded step.
- `random:<joints>:<deg>`: each action's target of the joint is off by a uniform
  random offset in ±deg.
- `none`. Several faults combine with `+`, e.g.
  `actuator:left_elbow+encoder:both_elbows`.

`<joints>` is `left_<joint>`, `right_<joint>` or `both_<joint>s` (also `both_<joint>`),
with <joint> one of the nine names of sim/constants.py, e.g. `both_shoulder_laterals`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from mjx_standup.sim import constants as C


class FaultError(ValueError):
    """A fault specification that cannot be parsed; the message lists valid ones."""


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class FaultParams:
    enabled: jax.Array  # [18] float32, 0 = actuator output held at zero
    encoder_ok: jax.Array  # [18] float32, 0 = reading stuck at 0
    gain: jax.Array  # [18] float32, fraction of each commanded step reached
    noise: jax.Array  # [18] float32, random target offset half-width (rad)
    action_collides: jax.Array  # [730] bool

    @classmethod
    def none(cls) -> FaultParams:
        return cls(
            enabled=jnp.ones(18, jnp.float32),
            encoder_ok=jnp.ones(18, jnp.float32),
            gain=jnp.ones(18, jnp.float32),
            noise=jnp.zeros(18, jnp.float32),
            action_collides=jnp.zeros(C.N_ACTIONS, bool),
        )


KINDS = ("none", "actuator", "encoder", "action", "partial", "random")


def joint_names_help() -> str:
    return ", ".join([f"left_{j}, right_{j}, both_{j}s" for j in C.JOINTS_PER_SIDE])


def parse_joints(text: str) -> list[int]:
    """Joint indices (paper order 0..17) named by `left_x`, `right_x`, `both_xs`."""
    index = {n: k for k, n in enumerate(C.JOINTS)}
    for side in ("left", "right"):
        if text.startswith(side + "_"):
            name = f"{text}_joint"
            if name in index:
                return [index[name]]
    if text.startswith("both_"):
        base = text[5:]
        for cand in (base, base[:-1] if base.endswith("s") else None):
            if cand in C.JOINTS_PER_SIDE:
                return [index[f"{s}_{cand}_joint"] for s in C.SIDES]
    raise FaultError(f"unknown joint {text!r}; valid: {joint_names_help()}")


def _number(text, what, lo, hi, spec):
    try:
        v = float(text)
    except ValueError:
        raise FaultError(f"{spec!r}: {what} must be a number, got {text!r}") from None
    if not lo <= v <= hi:
        raise FaultError(f"{spec!r}: {what} must be in [{lo}, {hi}], got {text}")
    return v


def parse_fault(spec: str) -> FaultParams:
    """FaultParams for a specification such as `actuator:left_ankle_swing`."""
    enabled = np.ones(18, np.float32)
    encoder = np.ones(18, np.float32)
    gain = np.ones(18, np.float32)
    noise = np.zeros(18, np.float32)
    collides = np.zeros(C.N_ACTIONS, bool)
    usage = (
        "valid: none, actuator:<joints>, encoder:<joints>, action:<ids>, "
        "partial:<joints>:<fraction>, random:<joints>:<deg>"
    )
    if not spec or not spec.strip():
        raise FaultError(f"empty fault; {usage}")
    for part in spec.split("+"):
        kind, _, rest = part.strip().partition(":")
        if kind == "none" and not rest:
            continue
        if kind not in KINDS:
            raise FaultError(f"unknown fault kind {kind!r} in {spec!r}; {usage}")
        if not rest:
            raise FaultError(f"{part!r} needs an argument; {usage}")
        if kind == "action":
            for tok in rest.split(","):
                if not tok.strip().isdigit() or not 0 <= int(tok) < C.RESET_ACTION:
                    raise FaultError(f"{part!r}: action ids are 0..728, got {tok!r}")
                collides[int(tok)] = True
            continue
        fields = rest.split(":")
        joints = parse_joints(fields[0])
        if kind in ("actuator", "encoder"):
            if len(fields) != 1:
                raise FaultError(f"{part!r}: expected {kind}:<joints>")
            (enabled if kind == "actuator" else encoder)[joints] = 0.0
        else:
            if len(fields) != 2:
                arg = "fraction" if kind == "partial" else "deg"
                raise FaultError(f"{part!r}: expected {kind}:<joints>:<{arg}>")
            if kind == "partial":
                gain[joints] = _number(fields[1], "the fraction", 0.0, 1.0, part)
            else:
                deg = _number(fields[1], "the offset (deg)", 0.0, 180.0, part)
                noise[joints] = np.radians(deg)
    return FaultParams(
        enabled=jnp.asarray(enabled),
        encoder_ok=jnp.asarray(encoder),
        gain=jnp.asarray(gain),
        noise=jnp.asarray(noise),
        action_collides=jnp.asarray(collides),
    )
