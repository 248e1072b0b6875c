"""The MJX environment: one compiled batch of robots with different faults, checked
against the MuJoCo C twin and against what each fault must change."""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjx_standup.sim import constants as C
from mjx_standup.sim import task
from mjx_standup.sim.actions import encode
from mjx_standup.sim.cpu import CpuStandup
from mjx_standup.sim.env import EnvParams, StandupEnv, batch_rollout, initial_noise
from mjx_standup.sim.faults import parse_fault
from mjx_standup.sim.scripted import SCRIPTED

SIT = encode((0, 1, 0, 1, 0, 0))
KNEE = encode((0, 0, 0, 0, 1, 0))
ANKLE = encode((0, 0, 0, 0, 0, 1))
FAULTS = [
    "none",
    "actuator:left_ankle_swing",
    "partial:both_knees:0.5",
    "none",
    "action:394",
]
SHORT = [
    [SIT, SIT, KNEE, ANKLE, ANKLE],
    [SIT, SIT, KNEE, ANKLE, ANKLE],
    [SIT, SIT, KNEE, ANKLE, ANKLE],
    [SIT, C.RESET_ACTION, KNEE, ANKLE, ANKLE],
    [SIT, SIT, KNEE, ANKLE, ANKLE],
]
T = len(SCRIPTED)
# One compiled batch serves every test: the fault robots play SHORT and then stand
# still (null actions); the next robot plays the scripted stand-up, unperturbed,
# and the last two play it perturbed (±2° joint noise, friction × 0.8 and 1.2).
ACTIONS = [row + [C.NULL_ACTION] * (T - len(row)) for row in SHORT]
ACTIONS += [list(SCRIPTED)] * 3
STANDUP = len(SHORT)  # row of the stand-up
PERTURBED = {STANDUP + 1: 0.8, STANDUP + 2: 1.2}  # row: friction


@pytest.fixture(scope="module")
def batch():
    env = StandupEnv()
    params = [EnvParams.default(parse_fault(f)) for f in FAULTS]
    params += [EnvParams.default()]
    params += [
        EnvParams.default(joint_noise=math.radians(2), friction=f)
        for f in PERTURBED.values()
    ]
    stacked = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *params)
    keys = jax.random.split(jax.random.PRNGKey(0), len(ACTIONS))
    final, (obs, outcome, height, periods) = batch_rollout(
        env, keys, jnp.asarray(ACTIONS, jnp.int32), stacked, batched_params=True
    )
    noise, _ = jax.jit(jax.vmap(initial_noise))(keys, stacked.joint_noise)
    start = np.tile(env.mj_model.qpos0, (len(ACTIONS), 1))
    start[:, env.spec.qpos_adr] += np.asarray(noise)
    return env, np.asarray(obs), np.asarray(outcome), np.asarray(height), final, start


def joint(obs, name):
    return obs[..., 7 + C.JOINTS.index(name)]


def test_mjx_matches_mujoco_c_step_by_step(batch):
    env, obs, outcome, height, *_ = batch
    cpu = CpuStandup()
    for t, a in enumerate(SHORT[0]):
        cpu.step(a)
        # Same rules, same settling; the engines differ only in contact details.
        assert height[0, t] == pytest.approx(cpu.data.qpos[2], abs=4e-3), t
        np.testing.assert_allclose(obs[0, t, 7:], cpu.obs()[7:], atol=math.radians(3))
    assert (outcome[0, : len(SHORT[0])] == task.RUNNING).all()


def test_observation_is_25_wide_with_positive_q0(batch):
    _, obs, *_ = batch
    assert obs.shape == (len(ACTIONS), T, 25) and (obs[..., 3] >= 0).all()


def test_disabled_left_ankle_stays_at_zero(batch):
    _, obs, *_ = batch
    assert abs(joint(obs[1, -1], "left_ankle_swing_joint")) < math.radians(3)
    assert joint(obs[1, -1], "right_ankle_swing_joint") > math.radians(50)
    assert joint(obs[0, -1], "left_ankle_swing_joint") > math.radians(50)


def test_partial_knees_reach_half_the_step(batch):
    _, obs, *_ = batch
    full = joint(obs[0, 2], "right_knee_joint")
    half = joint(obs[2, 2], "right_knee_joint")
    assert full == pytest.approx(math.radians(30), abs=math.radians(4))
    assert half == pytest.approx(math.radians(15), abs=math.radians(4))


def test_reset_action_ends_and_freezes_the_episode(batch):
    _, obs, outcome, height, final, _ = batch
    assert outcome[3].tolist() == [task.RUNNING] + [task.RESET] * (T - 1)
    np.testing.assert_array_equal(obs[3, 1], obs[3, -1])
    assert int(final.steps[3]) == 1


def test_faulty_action_collides(batch):
    _, obs, outcome, *_ = batch
    assert outcome[4].tolist() == [task.COLLIDED] * T


def test_scripted_standup_reaches_the_goal_in_mjx(batch):
    env, obs, outcome, height, final, _ = batch
    assert outcome[STANDUP, -1] == task.GOAL, outcome[STANDUP].tolist()
    # Nothing terminal happened on the way.
    assert (outcome[STANDUP, :-1] == task.RUNNING).all(), outcome[STANDUP].tolist()
    stand = height[STANDUP, -1]
    assert stand > task.GOAL_HEIGHT * env.spec.standing_height


def test_scripted_standup_tracks_mujoco_c(batch):
    """Same sequence in plain MuJoCo C: goal too, and heights agree step by step."""
    _, _, _, height, *_ = batch
    cpu = CpuStandup()
    for t, a in enumerate(SCRIPTED):
        out = cpu.step(a)
        assert height[STANDUP, t] == pytest.approx(cpu.data.qpos[2], abs=0.02), t
    assert out == task.GOAL


def test_perturbed_robots_stand_up_in_mjx_and_in_mujoco_c_alike(batch):
    """Pinned perturbed robots: same start in both backends, same outcome."""
    _, _, outcome, height, _, start = batch
    for row, friction in PERTURBED.items():
        assert outcome[row, -1] == task.GOAL, (row, outcome[row].tolist())
        cpu = CpuStandup(friction=friction)
        cpu.data.qpos[:] = start[row]
        mujoco.mj_forward(cpu.model, cpu.data)
        for t, a in enumerate(SCRIPTED):
            out = cpu.step(a)
            assert height[row, t] == pytest.approx(cpu.data.qpos[2], abs=0.02), t
        assert out == task.GOAL


def test_per_robot_repeats_every_leaf_in_one_broadcast():
    """per_robot gives the arrays `jnp.stack([x] * n)` gives, as one broadcast a
    leaf: no concatenation of n operands (which took XLA minutes to compile at
    16,384 robots)."""
    from mjx_standup.sim.env import per_robot

    one = EnvParams.default(parse_fault("partial:both_knees:0.5"), 0.03, 1.1)
    got = per_robot(one, 3)
    want = jax.tree_util.tree_map(lambda x: jnp.stack([x] * 3), one)
    for g, w in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
        assert g.shape == w.shape and g.dtype == w.dtype
        np.testing.assert_array_equal(np.asarray(g), np.asarray(w))
    jaxpr = jax.make_jaxpr(lambda p: per_robot(p, 16384))(one)
    prims = {e.primitive.name for e in jaxpr.jaxpr.eqns}
    assert prims == {"broadcast_in_dim"}
    assert len(jaxpr.jaxpr.eqns) == len(jax.tree_util.tree_leaves(one))
