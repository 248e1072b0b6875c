"""The Bioloid MJCF and the action vocabulary: names, masses, geometry, encoding."""

import itertools

import mujoco
import numpy as np
import pytest

from mjx_standup.sim import constants as C
from mjx_standup.sim.actions import decode, describe, encode
from mjx_standup.sim.base import ModelError, load_model, robot_spec


@pytest.fixture(scope="module")
def model():
    return load_model()


def test_model_has_the_18_named_joints_and_a_servo_each(model):
    spec = robot_spec(model)
    assert model.nu == 18 and model.nq == 7 + 18
    names = [
        mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j)
        for j in range(1, model.njnt)
    ]
    assert sorted(names) == sorted(C.JOINTS)
    for k, a in enumerate(spec.actuator):
        assert model.actuator_trnid[a, 0] == model.jnt_qposadr.tolist().index(
            spec.qpos_adr[k]
        )
        assert model.actuator_forcerange[a].tolist() == [-1.5, 1.5]  # AX-12A stall


def test_total_mass_and_height_are_within_the_facts_sheet(model):
    spec = robot_spec(model)
    assert 1.4 <= spec.mass <= 1.8  # BIOLOID.md: about 1.6 kg (EST)
    assert spec.standing_height == pytest.approx(0.2937, abs=1e-4)  # sole z
    data = mujoco.MjData(model)
    data.qpos[3:7] = (1, 0, 0, 0)
    mujoco.mj_kinematics(model, data)
    top = max(
        data.geom_xpos[g][2] + model.geom_size[g][2]
        for g in range(model.ngeom)
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
    )
    assert 0.33 <= top - data.qpos[2] + spec.standing_height <= 0.40


def test_left_side_mirrors_the_right(model):
    data = mujoco.MjData(model)
    spec = robot_spec(model)
    rng = np.random.default_rng(0)
    data.qpos[3:7] = (1, 0, 0, 0)
    for g in range(6):
        q = rng.uniform(-0.5, 0.5)
        data.qpos[spec.qpos_adr[spec.group_joint[g]]] = q
    mujoco.mj_kinematics(model, data)
    for part in ("lower_arm", "shin", "foot"):
        r = data.xpos[model.body(f"right_{part}").id]
        left = data.xpos[model.body(f"left_{part}").id]
        np.testing.assert_allclose(left, r * [1, -1, 1], atol=1e-12)


def test_supine_start_rests_on_its_back(model):
    data = mujoco.MjData(model)
    for _ in range(500):
        mujoco.mj_step(model, data)
    spec = robot_spec(model)
    forward_up = data.xmat[spec.torso_body].reshape(3, 3)[2, 0]
    assert forward_up > 0.95  # body x points up: supine
    assert 0.05 < data.qpos[2] < 0.08


def test_bad_model_file_is_a_clear_error(tmp_path):
    with pytest.raises(ModelError, match="no such model file"):
        load_model(tmp_path / "missing.xml")
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbody><body></mujoco>")
    with pytest.raises(ModelError, match="bad.xml"):
        load_model(bad)


def test_action_ids_round_trip_and_match_the_paper():
    assert encode((-1, 0, 0, -1, 0, 1)) == 579
    assert decode(579).tolist() == [-1, 0, 0, -1, 0, 1]
    assert decode(337).tolist() == [0, 0, 0, -1, 0, 0]
    assert encode((0,) * 6) == C.NULL_ACTION == 364
    vecs = np.array(list(itertools.product((-1, 0, 1), repeat=6)))
    ids = encode(vecs)
    assert sorted(ids.tolist()) == list(range(729))
    np.testing.assert_array_equal(decode(ids), vecs)
    assert describe(729) == "reset" and describe(579) == "(-1,+0,+0,-1,+0,+1)"
    with pytest.raises(ValueError, match="729 is reset"):
        decode(729)
    with pytest.raises(ValueError, match="-1, 0 or 1"):
        encode((2, 0, 0, 0, 0, 0))


def test_a_step_needs_only_the_positions_of_a_reset(model):
    """Why `StandupEnv.reset` computes kinematics and centres of mass only: a
    forward changes none of a step's inputs, and steps from a kinematics-only
    start and from a full forward give the same trajectory, bit for bit (here on
    the MuJoCo C twin, whose pipeline MJX mirrors): a noisy start pose dropped
    onto the floor with the servos driven."""
    rng = np.random.default_rng(3)
    full, lean = mujoco.MjData(model), mujoco.MjData(model)
    full.qpos[7:] += rng.uniform(-0.05, 0.05, 18)
    lean.qpos[:] = full.qpos
    inputs = ("qpos", "qvel", "act", "ctrl", "qacc_warmstart", "time")
    before = {k: np.copy(getattr(full, k)) for k in inputs}
    mujoco.mj_forward(model, full)
    for k in inputs:
        np.testing.assert_array_equal(getattr(full, k), before[k], err_msg=k)
    mujoco.mj_kinematics(model, lean)
    mujoco.mj_comPos(model, lean)
    np.testing.assert_array_equal(lean.subtree_com, full.subtree_com)
    np.testing.assert_array_equal(lean.xpos, full.xpos)
    target = full.qpos[7:] + 0.3
    for _ in range(200):
        for d in (full, lean):
            d.ctrl[:] = target
            mujoco.mj_step(model, d)
    assert full.ncon > 0  # on the floor by now: contacts and constraints
    for k in ("qpos", "qvel", "qacc_warmstart"):
        np.testing.assert_array_equal(getattr(lean, k), getattr(full, k), err_msg=k)
