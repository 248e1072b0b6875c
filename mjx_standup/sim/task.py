"""The stand-up task: observation and terminal rules, written once for NumPy and JAX.

Every function takes the array namespace `xp` (numpy or jax.numpy) so the MuJoCo C
backend and the MJX backend apply the very same rules.

Terminal rules (each tested on constructed poses in tests/test_sim_task.py):
- unstable: a non-finite qpos/qvel, or any |qvel| > 100 (rad/s or m/s): numerical
  blow-up is its own outcome, never a silent success.
- collided: a penetrating contact (dist < 0) between two robot geoms. Only the
  explicit self-collision <pair>s of the MJCF can produce such contacts.
- fallen: the head touches the floor after the torso has risen to half its
  standing height (the supine robot's head rests on the floor whenever it rocks
  back onto its shoulders, which is lying, not falling); or the torso lies on its
  side (|z-component of the body y axis| > sin 60°); or it lies face down (body x
  axis pointing more than 30° below the horizon); or it collapsed after rising
  (peak torso height above 70 % of standing, now below 35 %). The supine start
  (body x up, torso height ≈ 0.07 m) is none of these.
- goal: torso upright within 15°, torso origin at ≥ 90 % of its standing height,
  and every joint within 20° of the zero pose (standing with outstretched arms, as
  the paper's goal state).
"""

from __future__ import annotations

import math

UPRIGHT_COS = math.cos(math.radians(15.0))
SIDE_SIN = math.sin(math.radians(60.0))
PRONE_LIMIT = -0.5
GOAL_HEIGHT = 0.9
GOAL_JOINT_TOL = math.radians(20.0)
COLLAPSE_PEAK, COLLAPSE_NOW = 0.7, 0.35
HEAD_RISEN = 0.5  # share of standing height risen after which the head may not touch
MAX_QVEL = 100.0

# Outcome codes.
RUNNING, GOAL, FALLEN, COLLIDED, UNSTABLE, RESET = 0, 1, 2, 3, 4, 5
OUTCOMES = ("running", "goal", "fallen", "collided", "unstable", "reset")


def observation(xp, com, quat, joints, encoder_ok):
    """The paper's 25-vector: COM xyz, torso quaternion with q0 ≥ 0, 18 angles.

    Joints whose encoder is stuck read 0 (`encoder_ok` = 0).
    """
    quat = xp.where(quat[0] < 0, -quat, quat)
    return xp.concatenate([com, quat, joints * encoder_ok])


def flags(xp, spec, xmat, height, peak, joints, qpos, qvel, dist, geom1, geom2):
    """(goal, fallen, collided, unstable) booleans for one robot."""
    self_touch, head_floor = contact_hits(xp, spec, dist, geom1, geom2)
    return posture_flags(
        xp, spec, xmat, height, peak, joints, qpos, qvel,
        xp.any(self_touch), xp.any(head_floor),
    )  # fmt: skip


def contact_hits(xp, spec, dist, geom1, geom2):
    """Per contact [K]: (a penetrating robot-robot contact, a penetrating
    head-floor contact)."""
    touching = dist < 0
    robot1 = xp.asarray(spec.robot_geoms)[geom1]
    robot2 = xp.asarray(spec.robot_geoms)[geom2]
    head = spec.head_geom
    floor = spec.floor_geom
    head_floor = ((geom1 == head) & (geom2 == floor)) | (
        (geom1 == floor) & (geom2 == head)
    )
    return touching & robot1 & robot2, touching & head_floor


def posture_flags(
    xp, spec, xmat, height, peak, joints, qpos, qvel, collided, head_down
):
    """(goal, fallen, collided, unstable) from the robot's posture and its contact
    hits reduced to booleans (`contact_hits`); every argument may carry leading
    batch axes (xmat [..., 3, 3], joints/qpos/qvel [..., n])."""
    h_stand = spec.standing_height
    fallen = (
        (head_down & (peak > HEAD_RISEN * h_stand))
        | (xp.abs(xmat[..., 2, 1]) > SIDE_SIN)
        | (xmat[..., 2, 0] < PRONE_LIMIT)
        | ((peak > COLLAPSE_PEAK * h_stand) & (height < COLLAPSE_NOW * h_stand))
    )
    goal = (
        (xmat[..., 2, 2] > UPRIGHT_COS)
        & (height > GOAL_HEIGHT * h_stand)
        & (xp.max(xp.abs(joints), axis=-1) < GOAL_JOINT_TOL)
    )
    finite = xp.all(xp.isfinite(qpos), axis=-1) & xp.all(xp.isfinite(qvel), axis=-1)
    unstable = ~finite | (
        xp.max(xp.abs(xp.where(xp.isfinite(qvel), qvel, 0.0)), axis=-1) > MAX_QVEL
    )
    return goal & ~fallen & ~collided, fallen, collided, unstable


def outcome(xp, goal, fallen, collided, unstable):
    """One code per robot; precedence unstable > fallen > collided > goal."""
    return xp.where(
        unstable,
        UNSTABLE,
        xp.where(
            fallen, FALLEN, xp.where(collided, COLLIDED, xp.where(goal, GOAL, RUNNING))
        ),
    )
