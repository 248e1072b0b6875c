"""Shared fixtures: Storm's example files, one MJX environment, a tiny learned run.

The suite runs in float64, the command line's default (mjx_standup.set_dtype).
"""

import os
import tempfile

import pytest

# JAX's persistent compilation cache for this session and its subprocesses (set
# before JAX starts): a program compiled twice, in two processes or by two
# environments, is compiled once. MJX compiles slowly on a CPU.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", tempfile.mkdtemp(prefix="jaxc-"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0")

from mjx_standup import set_dtype  # noqa: E402

set_dtype(os.environ.get("MJX_STANDUP_DTYPE", "float64"))


# The slowest files first (seconds on the 2-core VM, `--durations=0`,
# 2026-12-22; most of it MJX compiling), so that xdist's workers, which take the
# files in this order as they finish (pyproject: --no-loadscope-reorder), do not
# start one of them last: longest-processing-time-first scheduling. Files not
# named keep their order after these.
SLOWEST = {
    "test_shard.py": 229,
    "test_learn_loop.py": 167,
    "test_cli.py": 102,
    "test_sim_env.py": 96,
    "test_learn_core.py": 68,
    "test_monitor.py": 57,
    "test_verify_reach.py": 53,
    "test_verify_device.py": 43,
}


def pytest_collection_modifyitems(config, items):
    items.sort(key=lambda item: -SLOWEST.get(item.path.name, 0))  # stable


@pytest.fixture(scope="session")
def storm_files():
    stormpy = pytest.importorskip("stormpy")
    return os.path.join(os.path.dirname(stormpy.__file__), "examples", "files")


# One MJX environment and one tiny learned run for the whole session: MJX compiles
# slowly on a CPU, and jitted programs are cached per environment. The shared pipe,
# learning run and monitoring use the MuJoCo C backend (sim_env), as the command
# line does on a CPU; the MJX tests compare MJX against it robot by robot.
@pytest.fixture(scope="session")
def mjx_env():
    from mjx_standup.sim.env import StandupEnv

    return StandupEnv()


@pytest.fixture(scope="session")
def sim_env():
    from mjx_standup.sim.cpu_batch import make_env

    return make_env("mujoco")


@pytest.fixture(scope="session")
def learn_cfg():
    from mjx_standup.learn import loop

    return loop.LearnConfig(
        episodes=12, batch=4, max_steps=6, counts_capacity=4096, checkpoint_every=1
    )


# The session's pipe: 3 prefixes x 4 actions, one repetition (tests/shard_worker.py
# builds it again, sharded).
TINY_PIPE = dict(prefixes=3, actions=(475, 579, 12, 364), repetitions=1)


@pytest.fixture(scope="session")
def tiny_states(sim_env, tmp_path_factory):
    """states.npz of the TINY_PIPE pipe (MuJoCo C)."""
    from mjx_standup.learn import pipe

    cfg = pipe.PipeConfig(**TINY_PIPE)
    path = tmp_path_factory.mktemp("pipe") / "states.npz"
    pipe.save(pipe.generate(cfg, sim_env), path)
    return path


@pytest.fixture(scope="session")
def learned_run(sim_env, tiny_states, learn_cfg, tmp_path_factory):
    """A finished learning run on `tiny_states`, MuJoCo C (never modified)."""
    import shutil

    from mjx_standup.learn import run as R

    d = tmp_path_factory.mktemp("full") / "run"
    d.mkdir()
    shutil.copy(tiny_states, d / "states.npz")
    R.learn(str(d), learn_cfg, env=sim_env)
    return str(d)


def cli_here(monkeypatch, *argv):
    """The command line run in this process, the environment variables it sets
    restored afterwards: its exit status and what it printed, without a new
    interpreter importing JAX each time (the one-line errors of a new process:
    tests/test_cli.py)."""
    import io
    import types
    from contextlib import redirect_stderr, redirect_stdout

    from mjx_standup.cli import main

    settings = ("BACKEND", "TIMESTEP", "MJX_SHARE", "MJX_TAIL", "THREADS",
                "MJX_CONTACTS")  # fmt: skip
    for key in {"XLA_FLAGS", *(f"MJX_STANDUP_{k}" for k in settings)}:
        was = os.environ.get(key)
        monkeypatch.setenv(key, was or "")  # either way restored at teardown
        if was is None:
            monkeypatch.delenv(key)
    err, out = io.StringIO(), io.StringIO()
    with redirect_stderr(err), redirect_stdout(out):
        try:
            status = main(list(argv))
        except SystemExit as e:  # argparse
            status = e.code
    return types.SimpleNamespace(
        returncode=status, stdout=out.getvalue(), stderr=err.getvalue()
    )
