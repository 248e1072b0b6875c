"""Terminal rules on constructed poses, fault parsing and fault effects (MuJoCo C)."""

import math

import mujoco
import numpy as np
import pytest

from mjx_standup.sim import constants as C
from mjx_standup.sim import task
from mjx_standup.sim.actions import encode
from mjx_standup.sim.cpu import CpuStandup
from mjx_standup.sim.faults import FaultError, parse_fault, parse_joints


@pytest.fixture()
def env():
    return CpuStandup()


def pose(env, quat, z, q=None, peak=None):
    m, d, s = env.model, env.data, env.spec
    d.qpos[:] = m.qpos0
    d.qpos[2] = z
    d.qpos[3:7] = quat
    d.qpos[s.qpos_adr] = np.zeros(18) if q is None else q
    d.qvel[:] = 0
    mujoco.mj_forward(m, d)
    env.peak = z if peak is None else peak
    goal, fallen, collided, unstable = env.flags()
    return dict(
        goal=bool(goal),
        fallen=bool(fallen),
        collided=bool(collided),
        unstable=bool(unstable),
    )


def about(axis, deg):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    h = math.radians(deg) / 2
    return [math.cos(h), *(math.sin(h) * a)]


NONE = dict(goal=False, fallen=False, collided=False, unstable=False)


def test_supine_start_is_no_terminal(env):
    env.reset()
    for _ in range(200):
        mujoco.mj_step(env.model, env.data)
    g, f, c, u = env.flags()
    assert not (g or f or c or u)


def test_standing_zero_pose_is_goal(env):
    h = env.spec.standing_height + 1e-3
    assert pose(env, [1, 0, 0, 0], h) == dict(NONE, goal=True)
    # ... but not with the knees bent 30° or the torso tilted 20°.
    q = np.zeros(18)
    q[env.spec.group_joint[4]] = math.radians(30)
    assert not pose(env, [1, 0, 0, 0], h, q)["goal"]
    assert not pose(env, about([0, 1, 0], 20), h)["goal"]


def test_lying_on_the_side_is_fallen(env):
    # Body y axis vertical: rotate the standing robot 90° about x, lying at z 0.06.
    assert pose(env, about([1, 0, 0], 90), 0.06)["fallen"]


def test_lying_face_down_is_fallen(env):
    assert pose(env, about([0, 1, 0], 90), 0.07)["fallen"]
    assert not pose(env, about([0, 1, 0], -90), 0.07)["fallen"]  # supine


def test_head_on_the_floor_is_fallen_once_risen(env):
    # Upside down with the top of the head (0.084 above the origin) at z = -0.001.
    h = env.spec.standing_height
    assert pose(env, about([1, 0, 0], 180), 0.083, peak=h)["fallen"]
    # Still lying (never risen to half the standing height): a head that rests on
    # the floor is no fall.
    assert not pose(env, about([1, 0, 0], 180), 0.083, peak=0.1)["fallen"]


def test_collapse_after_rising_is_fallen(env):
    h = env.spec.standing_height
    # Supine on the floor, after having stood: a fall backwards.
    assert pose(env, about([0, 1, 0], -90), 0.066, peak=h)["fallen"]
    assert not pose(env, about([0, 1, 0], -90), 0.066, peak=0.1)["fallen"]


def test_forearm_through_torso_is_collided(env):
    q = np.zeros(18)
    q[1], q[2] = math.radians(90), math.radians(40)  # right arm back, elbow in
    out = pose(env, [1, 0, 0, 0], 0.5, q)
    assert out["collided"] and not out["fallen"]


def test_non_finite_state_is_unstable(env):
    env.reset()
    env.data.qvel[3] = np.nan
    assert env.flags()[3]
    env.data.qvel[3] = 500.0
    assert env.flags()[3]
    assert task.outcome(np, True, True, True, True) == task.UNSTABLE


def test_observation_is_the_papers_25_vector(env):
    obs = env.reset()
    assert obs.shape == (25,) and obs[3] >= 0
    flipped = task.observation(np, obs[:3], -obs[3:7], obs[7:], np.ones(18))
    np.testing.assert_allclose(flipped, obs)


def test_fault_names_and_errors():
    assert parse_joints("both_shoulder_laterals") == [1, 10]
    assert parse_joints("left_ankle_swing") == [16]
    p = parse_fault("actuator:both_elbows+encoder:right_knee+action:579,337")
    assert np.flatnonzero(np.asarray(p.enabled) == 0).tolist() == [2, 11]
    assert np.flatnonzero(np.asarray(p.encoder_ok) == 0).tolist() == [6]
    assert np.flatnonzero(np.asarray(p.action_collides)).tolist() == [337, 579]
    for bad, msg in [
        ("actuator:left_ankel", "valid: left_shoulder_swing"),
        ("bogus:1", "unknown fault kind"),
        ("action:729", "0..728"),
        ("partial:both_knees:1.5", r"in \[0.0, 1.0\]"),
        ("random:left_elbow", "expected random:<joints>:<deg>"),
        ("action:5x", "0..728"),
    ]:
        with pytest.raises(FaultError, match=msg):
            parse_fault(bad)


def knee_and_ankles_after(fault, actions):
    env = CpuStandup(fault=parse_fault(fault))
    for a in actions:
        env.step(a)
    return env.data.qpos[env.spec.qpos_adr], env


def test_disabled_left_ankle_stays_at_zero():
    up = encode((0, 0, 0, 0, 0, 1))
    q, env = knee_and_ankles_after("actuator:left_ankle_swing", [up, up])
    left, right = (
        C.JOINTS.index("left_ankle_swing_joint"),
        C.JOINTS.index("right_ankle_swing_joint"),
    )
    assert abs(q[left]) < math.radians(3)
    assert q[right] > math.radians(50)


def test_partial_actuator_reaches_a_fraction():
    bend = encode((0, 0, 0, 0, 1, 0))
    full, _ = knee_and_ankles_after("none", [bend])
    half, _ = knee_and_ankles_after("partial:both_knees:0.5", [bend])
    k = C.JOINTS.index("right_knee_joint")
    assert full[k] == pytest.approx(math.radians(30), abs=math.radians(3))
    assert half[k] == pytest.approx(math.radians(15), abs=math.radians(3))


def test_stuck_encoder_reads_zero_only_in_the_observation():
    bend = encode((0, 0, 0, 0, 1, 0))
    q, env = knee_and_ankles_after("encoder:both_knees", [bend])
    obs = env.obs()
    k = C.JOINTS.index("right_knee_joint")
    assert obs[7 + k] == 0.0 and q[k] > math.radians(20)


def test_faulty_action_collides_and_reset_ends_the_episode():
    env = CpuStandup(fault=parse_fault("action:394"))
    assert env.step(394) == task.COLLIDED
    env = CpuStandup()
    assert env.step(C.RESET_ACTION) == task.RESET
    assert env.step(394) == task.RESET and env.steps == 0


def test_a_batch_applies_the_rules_to_all_robots_at_once_as_one_by_one():
    """The poses above, one robot each in a MuJoCo C batch (plus a blown-up one):
    `CpuBatch.flags_of` over all of them equals `flags` robot by robot and each
    pose's expected outcome."""
    from mjx_standup.sim.cpu_batch import CpuBatch

    one = CpuStandup()
    s = one.spec
    h = s.standing_height
    arm = np.zeros(18)
    arm[1], arm[2] = math.radians(90), math.radians(40)
    poses = [  # (quat, z, joints, peak, expected)
        ([1, 0, 0, 0], h + 1e-3, None, None, dict(NONE, goal=True)),
        (about([1, 0, 0], 90), 0.06, None, None, dict(NONE, fallen=True)),
        (about([0, 1, 0], 90), 0.07, None, None, dict(NONE, fallen=True)),
        (about([1, 0, 0], 180), 0.083, None, h, dict(NONE, fallen=True)),
        (about([1, 0, 0], 180), 0.083, None, 0.1, NONE),
        (about([0, 1, 0], -90), 0.066, None, h, dict(NONE, fallen=True)),
        ([1, 0, 0, 0], 0.5, arm, None, dict(NONE, collided=True)),
        (about([0, 1, 0], -90), 0.07, None, None, NONE),
        (about([0, 1, 0], -90), 0.07, None, None, dict(NONE, unstable=True)),
    ]
    b = CpuBatch(len(poses), threads=1)
    for i, (quat, z, q, peak, _) in enumerate(poses):
        b.qpos[i] = one.model.qpos0
        b.qpos[i, 2], b.qpos[i, 3:7] = z, quat
        b.qpos[i, s.qpos_adr] = 0.0 if q is None else q
        b.peak[i] = z if peak is None else peak
    b.qvel[:] = 0.0
    b.sim.forward()
    b.qvel[-1, 3] = np.nan  # after forward: only the rule sees it
    together = b.flags_of(np.arange(len(poses)))
    names = ("goal", "fallen", "collided", "unstable")
    for i, (*_, want) in enumerate(poses):
        alone = b.flags(i)
        got = {n: bool(together[k][i]) for k, n in enumerate(names)}
        assert got == {n: bool(alone[k]) for k, n in enumerate(names)}, i
        assert got == want, i
    # A subset in another order gives the same robots' flags.
    part = b.flags_of(np.array([6, 0, 3]))
    for k in range(4):
        np.testing.assert_array_equal(part[k], together[k][[6, 0, 3]])
