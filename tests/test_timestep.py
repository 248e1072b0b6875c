"""The physics step option (`--timestep`): the model takes it, both backends step
whole 50 ms control periods with it, the scripted stand-up still holds at 5 ms,
a run remembers the step its states were made with and commands on it keep it."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import TINY_PIPE

from mjx_standup.learn import pipe
from mjx_standup.learn import run as R
from mjx_standup.sim import task
from mjx_standup.sim.base import ModelError, load_model
from mjx_standup.sim.cpu_batch import CpuBatch, CpuEnv, make_env
from mjx_standup.sim.scripted import SCRIPTED


def test_the_model_takes_a_step_that_divides_the_control_period():
    assert load_model().opt.timestep == 0.002
    assert load_model(timestep=0.005).opt.timestep == 0.005
    assert CpuBatch(1, timestep=0.005).substeps == 10
    assert CpuBatch(1).substeps == 25
    for bad in (0.004, 0.03, 0.0, -0.002):
        with pytest.raises(ValueError, match="divide the 50 ms control period"):
            load_model(timestep=bad)


def test_a_model_file_whose_step_does_not_divide_the_period_is_refused(tmp_path):
    from mjx_standup.sim.constants import MODEL_XML

    text = open(MODEL_XML).read()
    assert 'timestep="0.002"' in text
    bad = tmp_path / "robot.xml"
    bad.write_text(text.replace('timestep="0.002"', 'timestep="0.003"'))
    with pytest.raises(ModelError, match="0.003"):
        load_model(bad)
    assert load_model(bad, timestep=0.0025).opt.timestep == 0.0025


def test_the_scripted_stand_up_holds_at_5_ms_on_perturbed_robots():
    """The lever's premise (BENCHMARKS.md: 256 of 256 at ±2°, both steps)."""
    n = 8
    b = CpuBatch(n, joint_noise=np.radians(2.0), seeds=range(n), timestep=0.005)
    b.reset()
    for a in SCRIPTED:
        out = b.step(np.full(n, a))
    assert (out == task.GOAL).all(), out


def test_make_env_reads_the_command_lines_step(monkeypatch):
    monkeypatch.setenv("MJX_STANDUP_TIMESTEP", "0.005")
    assert make_env("mujoco").timestep == 0.005
    monkeypatch.setenv("MJX_STANDUP_TIMESTEP", "0.004")
    with pytest.raises(ValueError, match="divide"):
        make_env("mujoco")
    monkeypatch.delenv("MJX_STANDUP_TIMESTEP")
    assert make_env("mujoco").timestep == 0.002


def test_a_run_keeps_its_step(tmp_path, learn_cfg, monkeypatch):
    from mjx_standup import pipeline

    monkeypatch.delenv("MJX_STANDUP_TIMESTEP", raising=False)
    run = str(tmp_path / "run")
    fast = CpuEnv(timestep=0.005)
    pipeline.statespace(run, pipe.PipeConfig(**TINY_PIPE), env=fast)
    assert R.run_timestep(run) == 0.005
    # A simulator with another step is refused before anything is written.
    with pytest.raises(R.RunError, match="0.005 s physics step"):
        R.learn(run, learn_cfg, env=CpuEnv())
    assert not os.path.exists(os.path.join(run, "checkpoint.npz"))
    # Without a simulator, learning takes the run's step.
    R.learn(run, learn_cfg)
    meta = json.load(open(os.path.join(run, "config.json")))
    assert meta["timestep"] == meta["learn_timestep"] == 0.005
    # A run made before the step was recorded is at the model's.
    old = tmp_path / "old"
    old.mkdir()
    assert R.run_timestep(str(old)) == 0.002


def test_the_command_line_refuses_a_bad_step_in_one_line():
    r = subprocess.run(
        [sys.executable, "-m", "mjx_standup.cli", "--timestep", "0.004", "scripted"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "divide the 50 ms control period" in lines[0]


def test_scripted_says_its_step_and_stands_up_at_5_ms():
    r = subprocess.run(
        [sys.executable, "-m", "mjx_standup.cli", "--timestep", "0.005",
         "scripted", "--backend", "mujoco"],
        capture_output=True,
        text=True,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    assert lines[0] == "scripted stand-up on mujoco (fault: none, physics step 5 ms)"
    assert lines[-1].startswith("outcome: goal after 13 steps")


def test_timestep_agreement_of_a_step_with_itself_is_total(tmp_path):
    """The benchmark's comparison on one prefix (728 branches): the same step
    twice agrees everywhere (MuJoCo C is deterministic)."""
    from benchmarks import timestep_agreement

    out = tmp_path / "a.json"
    timestep_agreement.main(
        ["--timesteps", "0.005,0.005", "--prefixes", "1", "--out", str(out)]
    )
    rows = json.load(open(out))["rows"]
    assert rows[0]["reference"] and rows[1]["branches"] == 728
    assert rows[1]["same_end"] == rows[1]["same_cell"] == 1.0
    assert rows[1]["within_far_radius"] == 1.0 and rows[1]["different_ends"] == 0


@pytest.mark.parametrize(
    "argv",
    [["--timesteps", "0.002"], ["--prefixes", "14"], ["--timesteps", "x,y"]],
)
def test_timestep_agreement_refuses_bad_options(argv):
    from benchmarks import timestep_agreement

    with pytest.raises(SystemExit, match="timestep_agreement:"):
        timestep_agreement.main(argv)


def test_bench_timestep_refuses_bad_options():
    from benchmarks import bench_timestep

    for argv, word in (
        (["--preset", "huge"], "no preset"),
        (["--timesteps", "0"], "positive"),
        (["--batches", "0"], "≥ 1"),
    ):
        with pytest.raises(SystemExit, match=word):
            bench_timestep.main(argv)
