"""Learning again on a faulty robot (the paper's future-work outer loop): the pipe
and learning take a fault (`PipeConfig.fault`, `LearnConfig.fault`), its effect
is the fault's own (a stuck encoder reads 0 in every stored state, a colliding
action ends in collided), and the command line checks it in one line."""

import dataclasses
import json

import jax
import numpy as np
import pytest
from conftest import cli_here

from mjx_standup.learn import loop, pipe, qlearn
from mjx_standup.learn.pipe import PipeConfig
from mjx_standup.sim.faults import parse_joints
from mjx_standup.sim.scripted import SCRIPTED

CFG = PipeConfig(prefixes=2, actions=(475, 579), repetitions=2, seed=3)
JOINTS = 7  # observation: COM xyz, torso quaternion, then the 18 joint readings


def test_a_pipe_under_a_stuck_encoder_reads_zero_there_and_only_there(sim_env):
    healthy = pipe.generate(CFG, sim_env)
    stuck = pipe.generate(
        dataclasses.replace(CFG, fault="encoder:both_elbows"), sim_env
    )
    elbows = JOINTS + np.asarray(parse_joints("both_elbows"))
    others = np.setdiff1d(np.arange(JOINTS, JOINTS + 18), elbows)
    assert np.all(stuck.raw[:, elbows] == 0.0)
    assert np.any(healthy.raw[:, elbows] != 0.0)
    # The encoder changes what the robot reads, not its physics.
    np.testing.assert_array_equal(stuck.raw[:, others], healthy.raw[:, others])
    np.testing.assert_array_equal(stuck.raw[:, :JOINTS], healthy.raw[:, :JOINTS])


def test_a_pipe_under_a_dead_actuator_is_another_robots(sim_env):
    healthy = pipe.generate(CFG, sim_env)
    dead = pipe.generate(dataclasses.replace(CFG, fault="actuator:both_knees"), sim_env)
    assert dead.raw.shape[1] == healthy.raw.shape[1]
    np.testing.assert_array_equal(dead.raw[0], healthy.raw[0])  # the supine start
    assert not np.allclose(dead.raw[1:], healthy.raw[1:])


def test_learning_under_a_colliding_action_ends_there(sim_env, tiny_states, learn_cfg):
    """The warm start plays the scripted stand-up (start mode 2): with its first
    action faulty every robot ends collided at step 1, without it none does."""
    table, grid, _ = pipe.load(str(tiny_states))
    q = qlearn.init(int(table.n))
    key = jax.random.PRNGKey(0)
    codes = {}
    for fault in ("none", f"action:{SCRIPTED[0]}"):
        cfg = dataclasses.replace(learn_cfg, fault=fault)
        rec = loop.play_batch(sim_env, cfg, key, q, 0.0, table, grid, start_mode=2)
        codes[fault] = np.asarray(rec.code)[0]
    assert np.all(codes[f"action:{SCRIPTED[0]}"] == loop.COLLIDED)
    assert not np.any(codes["none"] == loop.COLLIDED)


def test_a_bad_fault_is_refused_by_the_configs():
    with pytest.raises(ValueError, match="unknown fault kind 'bogus'"):
        dataclasses.replace(CFG, fault="bogus:1").validate()
    with pytest.raises(ValueError, match="unknown joint"):
        loop.LearnConfig(fault="actuator:left_tail").validate()


def test_the_commands_take_a_fault_and_write_it_to_the_run(monkeypatch, tmp_path):
    run = tmp_path / "run"
    args = ["--prefixes", "2", "--actions", "475,579", "--out", str(run)]
    fault = ["--fault", "encoder:both_elbows"]
    assert cli_here(monkeypatch, "statespace", *args, *fault).returncode == 0
    config = json.loads((run / "config.json").read_text())
    assert config["pipe"]["fault"] == "encoder:both_elbows"
    learn = ["--episodes", "4", "--batch", "4", "--max-steps", "3", "--out", str(run)]
    assert cli_here(monkeypatch, "learn", *learn, *fault).returncode == 0
    config = json.loads((run / "config.json").read_text())
    assert config["learn"]["fault"] == "encoder:both_elbows"


def test_a_bad_fault_on_the_command_line_is_one_line(monkeypatch, tmp_path):
    run = tmp_path / "run"
    for command in ("statespace", "learn"):
        r = cli_here(monkeypatch, command, "--out", str(run), "--fault", "actuator:x")
        assert r.returncode == 2
        err = r.stderr.strip().splitlines()
        assert len(err) == 1 and "argument --fault: unknown joint 'x'" in err[0]
    assert not run.exists()


def test_the_demo_learns_again_for_the_first_case_failed_for_want_of_knowledge():
    from mjx_standup.monitor.catalogue import relearn_case

    def case(fault, verdict, scripted):
        return dict(fault=fault, verdict=verdict, scripted=dict(outcome=scripted))

    cases = [
        case("none", "unaffected", "goal"),
        case("action:top1", "catastrophic", "collided"),  # the script fails too
        case("actuator:left_ankle_swing", "catastrophic", "running"),
        case("actuator:left_elbow", "partly", "goal"),  # some goal: repair works
        case("encoder:both_elbows", "catastrophic", "goal"),
        case("encoder:both_shoulder_laterals", "catastrophic", "goal"),
    ]
    assert relearn_case(cases)["fault"] == "encoder:both_elbows"
    assert relearn_case(cases[:4]) is None
    assert relearn_case([dict(fault="x", verdict="catastrophic")]) is None
