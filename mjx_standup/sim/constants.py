"""Names and fixed numbers of the Bioloid model and the 730-action interface.

No logic lives here: joint, body and geom names, the six coupled
joint groups in action order, the action-id encoding constants, control timing.
"""

from __future__ import annotations

from pathlib import Path

MODEL_XML = Path(__file__).parent / "assets" / "bioloid.xml"

SIDES = ("right", "left")
JOINTS_PER_SIDE = (
    "shoulder_swing",
    "shoulder_lateral",
    "elbow",
    "hip_twist",
    "hip_lateral",
    "hip_swing",
    "knee",
    "ankle_swing",
    "ankle_lateral",
)
# The paper's 18 joint angles, in this order (right side first, then left).
JOINTS = tuple(f"{side}_{j}_joint" for side in SIDES for j in JOINTS_PER_SIDE)
# The 6 commanded groups, in action order (the paper's; docs/ROBOT.md).
GROUPS = (
    "shoulder_swing",
    "shoulder_lateral",
    "elbow",
    "hip_swing",
    "knee",
    "ankle_swing",
)
# Joints that are never commanded: they hold 0.
HELD = ("hip_twist", "hip_lateral", "ankle_lateral")

N_INCREMENT_ACTIONS = 729
NULL_ACTION = 364  # all zeros: the paper's "skip"
RESET_ACTION = 729  # ends the episode
N_ACTIONS = 730

CONTROL_PERIOD_S = 0.05  # one control period; the reference allowed 20 per action
MAX_PERIODS = 20
STATIONARY_TOL = 0.01  # max |Δ observation| between control periods

# MJX keeps a contact slot for every contact the geoms could make (71 for this
# robot, four pyramid constraint rows each), touching or not; with MJX's
# `max_contact_points` it keeps the N deepest. MuJoCo C, which lists only the
# contacts that touch, never saw more than 14 at once in perturbed stand-ups and
# random-action episodes (benchmarks/contact_counts.py; tested), so 16 slots
# drop none that touch, and MJX's step computes a quarter of the constraint rows
# (1.9x the physics steps/s on an H100). 0: every slot, MJX's own default.
MJX_MAX_CONTACTS = 16


def check_contacts(n) -> int:
    """`n` if it is a whole number of MJX contact slots >= 0 (0: every slot);
    ValueError naming it otherwise."""
    try:
        value = int(str(n).strip())
    except ValueError:
        value = -1
    if value < 0:
        raise ValueError(
            f"MJX's contacts must be a whole number >= 0 (0: every slot), got {n!r}"
        )
    return value


def check_timestep(timestep: float) -> float:
    """`timestep` if it is a positive physics step dividing the control period
    into whole substeps (ValueError naming both otherwise)."""
    n = CONTROL_PERIOD_S / timestep if timestep > 0 else 0.0
    if not (timestep > 0 and n >= 1 and abs(n - round(n)) < 1e-6):
        raise ValueError(
            f"the physics timestep must divide the {CONTROL_PERIOD_S * 1e3:g} ms "
            f"control period into whole substeps, got {timestep:g} s"
        )
    return float(timestep)


# Servo sign of each joint relative to our mirrored convention, for a real robot's
# raw units: raw = neutral + SERVO_SIGN * q / 0.005119 (docs/ROBOT.md).
SERVO_SIGN = {
    "right_shoulder_swing_joint": 1,
    "left_shoulder_swing_joint": -1,
    "right_shoulder_lateral_joint": 1,
    "left_shoulder_lateral_joint": -1,
    "right_elbow_joint": 1,
    "left_elbow_joint": -1,
    "right_hip_twist_joint": -1,
    "left_hip_twist_joint": 1,
    "right_hip_lateral_joint": 1,
    "left_hip_lateral_joint": -1,
    "right_hip_swing_joint": -1,
    "left_hip_swing_joint": 1,
    "right_knee_joint": -1,
    "left_knee_joint": 1,
    "right_ankle_swing_joint": 1,
    "left_ankle_swing_joint": -1,
    "right_ankle_lateral_joint": -1,
    "left_ankle_lateral_joint": 1,
}

FLOOR_GEOM = "floor"
HEAD_GEOM = "head"
TORSO_BODY = "torso"
FOOT_GEOMS = ("right_foot", "left_foot")
