"""The 730-action vocabulary: id <-> 6-vector in {-1, 0, 1}, and the reset action.

id = Σ_i (a_i + 1)·3^i over the groups (shoulder_swing, shoulder_lateral, elbow,
hip_swing, knee, ankle_swing), little-endian base 3, so ids mean what they mean in
the paper (579 = (-1, 0, 0, -1, 0, 1), null = 364). Id 729 is reset. Works on NumPy
and JAX arrays alike (elementwise integer arithmetic only).
"""

from __future__ import annotations

import numpy as np

from mjx_standup.sim.constants import N_ACTIONS, RESET_ACTION

_POW3 = np.array([1, 3, 9, 27, 81, 243])


def encode(vec) -> int | np.ndarray:
    """Action id(s) of 6-vector(s) with entries in {-1, 0, 1} (last axis = 6)."""
    v = np.asarray(vec)
    if v.shape[-1:] != (6,):
        raise ValueError(f"an action vector has 6 entries, got shape {v.shape}")
    if not np.isin(v, (-1, 0, 1)).all():
        raise ValueError(f"action entries must be -1, 0 or 1, got {v.tolist()}")
    ids = ((v.astype(np.int64) + 1) * _POW3).sum(axis=-1)
    return int(ids) if ids.ndim == 0 else ids


def decode(action_id):
    """6-vector(s) of increment action id(s) 0..728 (NumPy or JAX)."""
    if isinstance(action_id, (int, np.integer)):
        if not 0 <= int(action_id) < RESET_ACTION:
            raise ValueError(
                f"increment action ids are 0..728 (729 is reset), got {action_id}"
            )
        return (int(action_id) // _POW3) % 3 - 1
    a = action_id[..., None]
    return (a // _POW3) % 3 - 1


def describe(action_id: int) -> str:
    if action_id == RESET_ACTION:
        return "reset"
    if not 0 <= action_id < N_ACTIONS:
        raise ValueError(f"action ids are 0..729, got {action_id}")
    return "(" + ",".join(f"{int(x):+d}" for x in decode(action_id)) + ")"
