"""Sharding the robot axis over devices (mjx_standup/shard.py).

The 4-device runs happen in a subprocess (XLA's forced host device count must be
set before JAX starts): tests/shard_worker.py repeats the session's pipe and
learning run sharded over 4 CPU devices; here they are compared with the
one-device fixtures. Two local processes under jax.distributed check the
multi-host path of the helpers.
"""

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from mjx_standup import shard

HERE = os.path.dirname(__file__)


def _env(devices: int) -> dict:
    """The worker's environment: `devices` forced host devices, and LLVM's
    optimisation off (the sharded MJX programs compile about 10 % faster on the
    2-core VM; sharding is what is tested here, not the compiler's output)."""
    env = dict(os.environ)
    env["XLA_FLAGS"] = (
        f"--xla_force_host_platform_device_count={devices} "
        "--xla_backend_optimization_level=0"
    )
    env["MJX_STANDUP_DTYPE"] = "float64"
    env.pop("MJX_STANDUP_DEVICES", None)
    return env


@pytest.fixture(scope="module")
def sharded(learned_run, tmp_path_factory):
    out = tmp_path_factory.mktemp("sharded")
    proc = subprocess.run(
        [sys.executable, os.path.join(HERE, "shard_worker.py"), learned_run, out],
        env=_env(4),
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    with open(out / "report.json") as f:
        return out, json.load(f)


def test_sharded_pipe_equals_one_device(sharded, tiny_states):
    """The pipe on MJX over 4 devices and the session's pipe (one device, MuJoCo
    C): same states; the float values agree to well under a grid cell, not to the
    bit: the two backends differ in contact details, and MJX on XLA:CPU is not
    batch-size invariant in the last bits either (one action of the stand-up on a
    batch of 4 and on a batch of 1 differed by 3e-15); an action's ten control
    periods of contact amplify that (up to 6e-3 seen here)."""
    out, report = sharded
    assert report["devices"] == 4
    with np.load(tiny_states) as one, np.load(out / "states.npz") as four:
        assert sorted(one.files) == sorted(four.files)
        for k in ("special", "special_names", "init", "cells"):
            np.testing.assert_array_equal(one[k], four[k], err_msg=k)
        for k in ("vectors", "lo", "hi", "goal_vector"):
            assert one[k].shape == four[k].shape, k
            np.testing.assert_allclose(one[k], four[k], atol=0.02, err_msg=k)


def test_sharded_learning_gives_the_same_q_and_counts(sharded, learned_run):
    out, _ = sharded
    run4 = out / "run"
    q1 = np.load(os.path.join(learned_run, "q.npy"))
    q4 = np.load(run4 / "q.npy")
    # The session's run is on MuJoCo C, this one on MJX over 4 devices: the same
    # episodes bit for bit (same key streams, same choices, same mapped states);
    # Q's scatter-adds of a batch are summed per device and then across devices,
    # so Q may differ in the last bits of float32.
    np.testing.assert_allclose(q4, q1, rtol=1e-6, atol=1e-4)
    with np.load(os.path.join(learned_run, "counts.npz")) as c1:
        with np.load(run4 / "counts.npz") as c4:
            for k in c1.files:
                np.testing.assert_array_equal(c1[k], c4[k], err_msg=k)
    lines = [
        [json.loads(x)["outcomes"] for x in open(p)]
        for p in (os.path.join(learned_run, "metrics.jsonl"), run4 / "metrics.jsonl")
    ]
    assert lines[0] == lines[1] and len(lines[0]) > 1


def test_sharded_programs_have_no_collectives(sharded):
    """Each device streams its episodes (and its pipe branches) through its own
    robots to the end alone: no all-gather (nor any other collective) per step in
    the compiled programs."""
    _, report = sharded
    assert report["batch"] % 4 == 0
    assert report["entries"] == [1, 1]  # both programs' compiled text was read
    assert report["collectives"] == {
        "all-gather": 0,
        "all-reduce": 0,
        "all-to-all": 0,
        "collective-permute": 0,
    }


def test_device_limit_is_checked():
    with pytest.raises(ValueError, match="devices must be in 1..1"):
        shard.set_devices(2)
    with pytest.raises(ValueError, match="1..1"):
        shard.set_devices(0)
    shard.set_devices(1)
    assert shard.count() == 1 and shard.mesh() is None and shard.padded(5) == 5
    tree = {"a": np.zeros(3)}
    assert shard.put_batch(tree) is tree and shard.put_replicated(tree) is tree
    shard.set_devices(None)


def test_device_limit_from_the_environment(monkeypatch):
    monkeypatch.setenv("MJX_STANDUP_DEVICES", "two")
    with pytest.raises(ValueError, match="MJX_STANDUP_DEVICES must be in 1..1"):
        shard.devices()
    monkeypatch.setenv("MJX_STANDUP_DEVICES", "3")
    with pytest.raises(ValueError, match="MJX_STANDUP_DEVICES must be in 1..1"):
        shard.count()
    monkeypatch.setenv("MJX_STANDUP_DEVICES", "1")
    assert shard.count() == 1


def test_cli_devices_option_is_one_line():
    proc = subprocess.run(
        [sys.executable, "-m", "mjx_standup.cli", "--devices", "3", "scripted"],
        capture_output=True,
        text=True,
        env=_env(2),
    )
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0, proc.stderr
    assert "--devices must be in 1..2" in proc.stderr


# Two processes of one "cluster" on this machine, one CPU device each: robots are
# put from each process's host copy, played by a robot program, reduced inside a
# jitted Q update and counts merge, and gathered back to every host.
_TWO_HOSTS = textwrap.dedent(
    """
    import sys
    import jax
    from mjx_standup import shard
    shard.initialize_distributed(sys.argv[1], 2, int(sys.argv[2]))
    import jax.numpy as jnp
    import numpy as np
    from mjx_standup.learn import counts as M, qlearn
    rng = np.random.default_rng(0)
    s, a = rng.integers(0, 5, 8), rng.integers(0, 3, 8)
    s2 = rng.integers(0, 5, 8)
    x = shard.put_batch(jnp.asarray(np.stack([s, a, s2], 1), jnp.int32))
    y = shard.robot_program(jax.vmap(lambda r: r + 0))(x)
    q = qlearn.update(jnp.zeros((5, 3)), y[:, 0], y[:, 1], jnp.ones(8), y[:, 2],
                      jnp.zeros(8, bool), 0.5, 0.9)
    c = M.add(M.Counts.empty(64, 3), y[:, 0], y[:, 1], y[:, 2])
    out = dict(devices=shard.count(), rows=shard.to_host(y).tolist(),
               q=shard.to_host(q).tolist(), counts=[v.tolist() for v in c.arrays()])
    if int(sys.argv[2]) == 0:
        print(__import__("json").dumps(out))
    """
)


def test_two_processes_under_jax_distributed_match_one(tmp_path):
    import socket

    import jax.numpy as jnp

    from mjx_standup.learn import counts as M
    from mjx_standup.learn import qlearn

    with socket.socket() as sk:
        sk.bind(("localhost", 0))
        port = sk.getsockname()[1]
    script = tmp_path / "two.py"
    script.write_text(_TWO_HOSTS)
    addr = f"localhost:{port}"
    procs = [
        subprocess.Popen(
            [sys.executable, str(script), addr, str(i)],
            env=_env(1),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for i in range(2)
    ]
    outs = [p.communicate(timeout=300) for p in procs]
    for p, (_, err) in zip(procs, outs):
        assert p.returncode == 0, err[-2000:]
    got = json.loads(outs[0][0].strip().splitlines()[-1])  # Gloo logs first
    rng = np.random.default_rng(0)
    s, a = rng.integers(0, 5, 8), rng.integers(0, 3, 8)
    s2 = rng.integers(0, 5, 8)
    assert got["devices"] == 2
    assert got["rows"] == np.stack([s, a, s2], 1).tolist()
    q = qlearn.update(
        jnp.zeros((5, 3)), s, a, jnp.ones(8), s2, jnp.zeros(8, bool), 0.5, 0.9
    )
    np.testing.assert_allclose(got["q"], np.asarray(q), rtol=1e-6)
    c = M.add(M.Counts.empty(64, 3), s, a, s2)
    for g, w in zip(got["counts"], c.arrays()):
        np.testing.assert_array_equal(np.asarray(g), w)


@pytest.mark.parametrize(
    "args,words",
    [
        (["--processes", "2"], ["go together"]),
        (
            ["--coordinator", "localhost:1", "--processes", "2", "--process-id", "5"],
            ["--process-id must be in 0..1"],
        ),
        (["--distributed"], ["jax.distributed"]),
    ],
)
def test_cli_distributed_options_are_one_line(args, words):
    proc = subprocess.run(
        [sys.executable, "-m", "mjx_standup.cli", *args, "scripted"],
        capture_output=True,
        text=True,
        env=_env(1),
        timeout=120,
    )
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert all(w in lines[0] for w in words), lines[0]
