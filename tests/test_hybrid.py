"""`--backend hybrid`: the share option and its errors, the pipe on MuJoCo C, a run
that records its share and each batch's split; the batch split itself is checked
robot by robot in tests/test_learn_loop.py, the monitor in tests/test_monitor.py."""

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
from conftest import TINY_PIPE

from mjx_standup.learn import pipe
from mjx_standup.learn import run as R
from mjx_standup.sim import constants as C
from mjx_standup.sim.cpu_batch import HybridEnv, make_env


def test_make_env_hybrid_reads_the_share(monkeypatch):
    monkeypatch.delenv("MJX_STANDUP_MJX_SHARE", raising=False)
    env = make_env("hybrid")
    assert isinstance(env, HybridEnv) and env.share == 0.65
    assert env.mjx.backend == "mjx" and env.cpu.backend == "mujoco"
    assert [env.mjx_split(b) for b in (1, 4, 7, 4096)] == [1, 3, 5, 2662]
    monkeypatch.setenv("MJX_STANDUP_MJX_SHARE", "0.25")
    assert make_env("hybrid").mjx_split(4096) == 1024
    for bad in ("1.5", "-0.1", "half", "nan"):
        monkeypatch.setenv("MJX_STANDUP_MJX_SHARE", bad)
        with pytest.raises(ValueError, match="MJX share must be"):
            make_env("hybrid")
    make_env("mujoco")  # the share is read only for the hybrid backend


def test_make_env_hybrid_reads_the_mjx_tail(monkeypatch):
    """--mjx-tail (MJX_STANDUP_MJX_TAIL): a fraction in [0, 1], 1/16 by default
    (0: off); `tail_capacity` is that fraction of each device's MJX robots
    (rounded up)."""
    from mjx_standup.learn.loop import tail_capacity

    monkeypatch.delenv("MJX_STANDUP_MJX_TAIL", raising=False)
    env = make_env("hybrid")
    assert env.tail == 0.0625 == HybridEnv(None, None).tail
    monkeypatch.setenv("MJX_STANDUP_MJX_TAIL", "0")
    env = make_env("hybrid")
    assert env.tail == 0.0 and tail_capacity(env, 2048) == 0
    monkeypatch.setenv("MJX_STANDUP_MJX_TAIL", "0.0625")
    env = make_env("hybrid")
    # One device here; on a CPU the MJX half plays in chunks (robots.chunk_size).
    from mjx_standup.sim import robots as rb

    chunk = rb.chunk_size(2048)
    chunks = -(-2048 // chunk)
    assert tail_capacity(env, 2048) == chunks * -(-chunk // 16)
    assert tail_capacity(env, 2048, slots=4) == chunks * 1
    assert make_env("hybrid", tail=0.5).tail == 0.5  # the argument first
    for bad in ("1.5", "-0.1", "few"):
        monkeypatch.setenv("MJX_STANDUP_MJX_TAIL", bad)
        with pytest.raises(ValueError, match="MJX tail must be"):
            make_env("hybrid")
    make_env("mujoco")  # read only for the hybrid backend


def test_make_env_reads_the_threads_and_results_do_not_depend_on_them(monkeypatch):
    """--threads (MJX_STANDUP_THREADS): MuJoCo C's thread count, named in the
    run files' device; 4 perturbed robots playing 3 scripted actions on 1 thread
    and on 3 end bit for bit alike (each robot has its own MjData)."""
    from mjx_standup.sim.cpu_batch import describe
    from mjx_standup.sim.scripted import SCRIPTED

    monkeypatch.delenv("MJX_STANDUP_THREADS", raising=False)
    assert make_env("mujoco").threads is None
    assert describe(make_env("mujoco")) == f"MuJoCo C, {os.cpu_count()} threads"
    monkeypatch.setenv("MJX_STANDUP_THREADS", "3")
    env = make_env("mujoco")
    assert env.threads == 3 and describe(env) == "MuJoCo C, 3 threads"
    assert make_env("hybrid").cpu.threads == 3
    assert make_env("mujoco", threads=1).threads == 1  # the argument first
    for bad in ("0", "-2", "two", "1.5"):
        monkeypatch.setenv("MJX_STANDUP_THREADS", bad)
        with pytest.raises(ValueError, match="threads must be a whole number"):
            make_env("mujoco")
    monkeypatch.delenv("MJX_STANDUP_THREADS")
    runs = []
    for threads in (1, 3):
        b = make_env("mujoco", threads=threads).batch(4, friction=[0.8, 1, 1.1, 1.2])
        qpos = b.qpos.copy()
        qpos[:, b.spec.qpos_adr] += np.random.default_rng(7).uniform(
            -0.03, 0.03, (4, 18)
        )
        b.reset(qpos)
        outcomes = [b.step(np.full(4, a)) for a in SCRIPTED[:3]]
        runs.append(
            (b.qpos.copy(), b.qvel.copy(), np.array(outcomes), b.periods.copy())
        )
    for one, three in zip(*runs):
        np.testing.assert_array_equal(one, three)


def test_a_hybrid_pipe_is_the_mujoco_c_pipe(tmp_path, tiny_states):
    from mjx_standup import pipeline

    run = str(tmp_path / "run")
    pipeline.statespace(run, pipe.PipeConfig(**TINY_PIPE), env=make_env("hybrid"))
    meta = json.load(open(os.path.join(run, "config.json")))
    assert meta["backend"] == "mujoco" and meta["device"].startswith("MuJoCo C")
    have, want = np.load(f"{run}/states.npz"), np.load(tiny_states)
    assert sorted(have.files) == sorted(want.files)
    for name in want.files:
        np.testing.assert_array_equal(have[name], want[name], err_msg=name)


def test_a_hybrid_run_with_share_0_is_the_mujoco_c_run(
    tmp_path, tiny_states, learn_cfg, learned_run, sim_env
):
    """All of every batch on MuJoCo C: the C run's Q and counts exactly, with
    the share in config.json and each batch's split in metrics.jsonl."""
    from mjx_standup.sim.env import StandupEnv

    run = tmp_path / "run"
    run.mkdir()
    shutil.copy(tiny_states, run / "states.npz")
    R.learn(str(run), learn_cfg, env=HybridEnv(StandupEnv(), sim_env, share=0.0))
    meta = json.load(open(run / "config.json"))
    assert meta["learn_backend"] == "hybrid" and meta["learn_mjx_share"] == 0.0
    assert meta["learn_mjx_contacts"] == C.MJX_MAX_CONTACTS
    assert meta["learn_mjx_tail"] == 0.0625  # the default (no MJX half here)
    assert "contact slots, 0% of each batch) + MuJoCo C" in meta["learn_device"]
    lines = [json.loads(x) for x in open(run / "metrics.jsonl")]
    assert len(lines) == learn_cfg.episodes // learn_cfg.batch
    for ln in lines:
        split = ln["split"]
        assert (split["mjx_robots"], split["mujoco_robots"]) == (0, learn_cfg.batch)
        assert split["mjx_s"] == 0.0 and split["mujoco_s"] > 0
    np.testing.assert_array_equal(
        np.load(run / "q.npy"), np.load(os.path.join(learned_run, "q.npy"))
    )
    have, want = np.load(run / "counts.npz"), np.load(f"{learned_run}/counts.npz")
    for name in want.files:
        np.testing.assert_array_equal(have[name], want[name], err_msg=name)


def cli(*argv):
    return subprocess.run(
        [sys.executable, "-m", "mjx_standup.cli", *argv],
        capture_output=True,
        text=True,
    )


@pytest.mark.parametrize("option", ["--mjx-share", "--mjx-tail", "--mjx-contacts"])
@pytest.mark.parametrize("value", ["1.5", "half"])
def test_the_command_line_refuses_a_bad_share_in_one_line(option, value):
    r = cli("--backend", "hybrid", option, value, "scripted")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and option in lines[0], r.stderr


def test_scripted_under_hybrid_plays_one_robot_on_mujoco_c():
    r = cli("--backend", "hybrid", "--timestep", "0.005", "scripted", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["backend"] == "mujoco" and out["outcome"] == "goal"
