"""Action execution (sim/motion.py): the setpoint profile against its closed form,
the servo model against the AX-12A datasheet, and the option checks."""

import math

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_standup.sim import constants as C
from mjx_standup.sim import motion
from mjx_standup.sim.motion import MotionConfig, setpoint_step

DT = 0.002
STEP = math.radians(30)


def profile(xp, distance, cfg, seconds=1.0):
    p = xp.zeros(1)
    v = xp.zeros(1)
    goal = xp.full(1, distance)
    ps, vs = [], []
    for _ in range(int(seconds / DT)):
        p, v = setpoint_step(xp, p, v, goal, cfg.speed, cfg.accel, DT)
        ps.append(float(p[0]))
        vs.append(float(v[0]))
    return np.array(ps), np.array(vs)


def arrival(p, goal):
    return (np.flatnonzero(p == goal)[0] + 1) * DT


def test_setpoint_moves_are_the_trapezoids_and_triangles_of_their_closed_form():
    cfg = MotionConfig()
    # 90°: ramps of `ramp` seconds around a cruise at `speed`: T = d / speed + ramp.
    p, v = profile(np, 3 * STEP, cfg)
    assert arrival(p, 3 * STEP) == pytest.approx(
        3 * STEP / cfg.speed + cfg.ramp, abs=2 * DT
    )
    assert v.max() == pytest.approx(cfg.speed, rel=1e-9)
    # Speed changes by at most accel·dt a step, except the landing step (≤ 2x).
    dv = np.abs(np.diff(v)) / (cfg.accel * DT)
    assert dv.max() <= 2 + 1e-9 and (dv > 1 + 1e-9).sum() <= 1
    assert np.all(p <= 3 * STEP) and v[-1] == 0.0
    # 30° is too short to reach 3.09 rad/s: a triangle, T = 2 sqrt(d / accel),
    # peak speed sqrt(accel d).
    p, v = profile(np, STEP, cfg)
    assert arrival(p, STEP) == pytest.approx(
        2 * math.sqrt(STEP / cfg.accel), abs=2 * DT
    )
    assert v.max() == pytest.approx(math.sqrt(cfg.accel * STEP), rel=0.01)
    assert np.all(p <= STEP)


def test_numpy_and_jax_setpoints_are_the_same_numbers():
    cfg = MotionConfig()
    for d in (STEP, -2 * STEP, 0.01):
        np.testing.assert_allclose(
            profile(np, d, cfg)[0], profile(jnp, d, cfg)[0], rtol=0, atol=1e-12
        )


def test_a_goal_moved_on_in_the_same_direction_keeps_the_speed():
    """No stop at the old goal: the motion engine's 'non-zero finish'."""
    cfg = MotionConfig()
    p, v, goal = np.zeros(1), np.zeros(1), np.full(1, STEP)
    for _ in range(int(0.15 / DT)):  # still speeding up at 0.15 s
        p, v = setpoint_step(np, p, v, goal, cfg.speed, cfg.accel, DT)
    at_switch = v[0]
    goal = goal + 2 * STEP
    vs = []
    for _ in range(int(0.2 / DT)):
        p, v = setpoint_step(np, p, v, goal, cfg.speed, cfg.accel, DT)
        vs.append(v[0])
    assert np.all(np.diff(vs) >= 0) and min(vs) > at_switch
    assert max(vs) == pytest.approx(cfg.speed)


def elbow_model():
    """The robot's MJCF with the torso fixed in the air and no gravity: the right
    elbow servo drives its own forearm and nothing else."""
    spec = mujoco.MjSpec.from_file(str(C.MODEL_XML))
    spec.delete(spec.joint("root"))
    spec.body("torso").pos = [0, 0, 1.0]
    spec.option.gravity = [0, 0, 0]
    m = spec.compile()
    return m, m.joint("right_elbow_joint").qposadr[0], m.actuator("right_elbow").id


def drive(setpoints):
    m, qadr, act = elbow_model()
    d = mujoco.MjData(m)
    qs, vs = [], []
    for sp in setpoints:
        d.ctrl[act] = sp
        mujoco.mj_step(m, d)
        qs.append(d.qpos[qadr])
        vs.append(d.qvel[m.joint("right_elbow_joint").dofadr[0]])
    return np.array(qs), np.array(vs)


def test_servo_never_outruns_the_no_load_speed_of_the_datasheet():
    # A 30° target jump at full torque: the servo model's damping (stall torque /
    # no-load speed) must cap the joint near 59 rpm = 6.18 rad/s, and it gets
    # there in about the datasheet's time (30° at 6.18 rad/s = 85 ms).
    q, v = drive([STEP] * 500)
    assert np.abs(v).max() <= motion.MAX_SPEED * 1.05
    reach = np.flatnonzero(q > STEP - math.radians(2))[0] * DT
    assert 0.085 <= reach <= 0.25


def test_servo_follows_the_default_profile_and_settles():
    cfg = MotionConfig()
    sp, sv = profile(np, STEP, cfg, 1.0)
    q, v = drive(sp)
    # Unloaded, the joint moves at the setpoint's speed ...
    assert np.abs(v).max() == pytest.approx(sv.max(), rel=0.15)
    # ... and is within 1° of the goal by 0.1 s after the setpoint arrived.
    done = arrival(sp, STEP) + 0.1
    assert np.abs(q[int(done / DT) :] - STEP).max() < math.radians(1)


def test_motion_settings_are_checked_with_a_clear_message():
    with pytest.raises(ValueError, match="no-load"):
        MotionConfig(speed=7.0)
    with pytest.raises(ValueError, match="periods"):
        MotionConfig(periods=21)
    with pytest.raises(ValueError, match="increments"):
        MotionConfig(increments="target")
    with pytest.raises(ValueError, match="step_deg"):
        MotionConfig(step_deg=float("nan"))
    with pytest.raises(ValueError, match="unknown motion settings: speeed"):
        MotionConfig.from_dict({"speeed": 1.0})
    cfg = MotionConfig(step_deg=15, periods=4)
    assert MotionConfig.from_dict(cfg.to_dict()) == cfg
    assert cfg.step_rad == pytest.approx(math.radians(15)) and not cfg.settle
