"""Pipe generation on a tiny preset: deterministic for a seed, every kept sample in
the table, special ids last, the files round-trip."""

import dataclasses

import jax.numpy as jnp
import numpy as np
import pytest

from mjx_standup.learn import mapper, pipe

# 2 x 2 branch rows, on MuJoCo C (the MJX pipe: tests/test_shard.py).
CFG = pipe.PipeConfig(prefixes=2, actions=(475, 579), repetitions=2, seed=3)


@pytest.fixture(scope="module")
def env(sim_env):
    return sim_env


@pytest.fixture(scope="module")
def built(env):
    return pipe.generate(CFG, env)


def test_pipe_is_deterministic_for_a_seed(env, built):
    again = pipe.generate(CFG, env)
    np.testing.assert_array_equal(
        np.asarray(again.table.vectors), np.asarray(built.table.vectors)
    )
    np.testing.assert_array_equal(again.raw, built.raw)


def test_pipe_table_layout(built):
    t = built.table
    n = int(t.n)
    # 2 prefixes x 2 actions x 2 repetitions, plus the initial state.
    assert built.samples == 8 and built.raw.shape[0] == built.kept + 1
    assert [int(t.fallen), int(t.collided), int(t.far), int(t.goal)] == list(
        range(n - 4, n)
    )
    ordinary = np.asarray(t.vectors)[: n - 4]
    assert np.unique(ordinary, axis=0).shape[0] == n - 4  # deduplicated
    # The grid's bounds contain every sample with the margin.
    assert np.all(np.asarray(built.grid.lo) < built.raw.min(0))
    assert np.all(np.asarray(built.grid.hi) > built.raw.max(0))


def test_every_kept_sample_maps_to_its_own_state(built):
    t, g = built.table, built.grid
    sid = np.asarray(mapper.map_states(t, g, jnp.asarray(built.raw, jnp.float32)))
    n_ord = int(t.n) - 4
    vec = np.asarray(t.vectors)
    disc = np.asarray(g.discretize(jnp.asarray(built.raw, jnp.float32)))
    for k, s in enumerate(sid):
        if s == int(t.goal):
            continue  # within the goal distance: the goal rule wins
        assert s < n_ord
        np.testing.assert_allclose(vec[s], disc[k], atol=1e-6)
    assert sid[0] == built.init == 0  # the supine start is state 0


def test_states_file_round_trips(built, tmp_path):
    path = tmp_path / "states.npz"
    pipe.save(built, path)
    table, grid, init = pipe.load(path, capacity=int(built.table.n) + 50)
    assert table.vectors.shape[0] == int(built.table.n) + 50  # room to grow
    assert int(table.n) == int(built.table.n) and init == built.init
    n = int(table.n)
    np.testing.assert_array_equal(
        np.asarray(table.vectors)[:n], np.asarray(built.table.vectors)[:n]
    )
    np.testing.assert_array_equal(np.asarray(grid.lo), np.asarray(built.grid.lo))
    assert not np.asarray(table.ordinary)[n - 4 :].any()


def test_bad_config_is_refused():
    with pytest.raises(ValueError, match="prefixes"):
        pipe.PipeConfig(prefixes=0).validate()
    with pytest.raises(ValueError, match="increment"):
        pipe.PipeConfig(actions=(729,)).validate()


def test_cli_knows_every_preset_and_imports_no_simulator():
    import subprocess
    import sys

    from mjx_standup import presets
    from mjx_standup.cli.args import PRESET_NAMES

    assert set(PRESET_NAMES) == set(presets.NAMES)
    code = (
        "import sys; from mjx_standup.cli import build_parser; "
        "build_parser().parse_args(['--timestep', '0.005', 'scripted']); "
        "print('mujoco' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.stdout.strip() == "False", out.stderr


class _Stop(Exception):
    pass


def _interrupted(env, parts, at_prefix=0):
    """A generation of CFG into `parts`, stopped after prefix `at_prefix`."""

    def stop(t, c, n):
        if t == at_prefix:
            raise _Stop

    with pytest.raises(_Stop):
        pipe.generate(CFG, env, stop, parts=pipe.open_parts(CFG, env, parts, False))


def test_an_interrupted_pipe_resumes_to_the_same_states(
    env, built, tmp_path, monkeypatch
):
    from mjx_standup.sim import cpu_batch

    parts = tmp_path / "pipe_parts.npz"
    _interrupted(env, parts)
    with np.load(parts, allow_pickle=False) as z:
        assert sorted(z.files) == ["key", "part0_0", "seconds"]
    steps = []
    real = cpu_batch.CpuBatch.step

    def counted(self, *args, **kwargs):
        steps.append(1)
        return real(self, *args, **kwargs)

    monkeypatch.setattr(cpu_batch.CpuBatch, "step", counted)
    again = pipe.generate(CFG, env, parts=pipe.open_parts(CFG, env, parts, True))
    # the lead robots' one prefix action and prefix 1's branches: prefix 0's
    # branches came from the file (an uninterrupted call steps 3 times)
    assert len(steps) == 2
    np.testing.assert_array_equal(again.raw, built.raw)
    np.testing.assert_array_equal(
        np.asarray(again.table.vectors), np.asarray(built.table.vectors)
    )
    assert again.samples == built.samples and again.kept == built.kept


def test_parts_of_another_pipe_are_refused(env, tmp_path):
    parts = tmp_path / "pipe_parts.npz"
    _interrupted(env, parts)
    other = pipe.PipeConfig(**{**CFG.__dict__, "seed": CFG.seed + 1})
    with pytest.raises(pipe.ResumeError, match="another pipe"):
        pipe.open_parts(other, env, parts, True)


def test_statespace_resumes_and_removes_its_parts(env, built, tmp_path):
    from mjx_standup import pipeline

    run = tmp_path / "run"
    run.mkdir()
    _interrupted(env, run / pipeline.PIPE_PARTS)
    with pytest.raises(pipeline.PipelineError, match="another pipe"):
        pipeline.statespace(str(run), dataclasses.replace(CFG, seed=9), env=env,
                            resume=True)  # fmt: skip
    assert (run / pipeline.PIPE_PARTS).exists()  # a refused resume keeps them
    out = pipeline.statespace(str(run), CFG, env=env, resume=True)
    assert not (run / pipeline.PIPE_PARTS).exists()
    table, _, _ = pipe.load(run / "states.npz")
    assert out["states"] == int(table.n) == int(built.table.n)
    np.testing.assert_array_equal(
        np.asarray(table.vectors), np.asarray(built.table.vectors)
    )
