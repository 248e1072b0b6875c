"""Q-learning runs on a tiny pipe: the files, the Q/counts invariant, and resume after
an interruption equal to an uninterrupted run."""

import json
import os
import shutil

import jax
import numpy as np
import pytest

from mjx_standup.learn import loop, pipe
from mjx_standup.learn import run as R
from mjx_standup.learn.qlearn import Q_INIT
from mjx_standup.sim import robots as rb


def new_run(tmp_path, states, name):
    d = tmp_path / name
    d.mkdir()
    shutil.copy(states, d / "states.npz")
    return str(d)


def metrics(run):
    with open(os.path.join(run, "metrics.jsonl")) as f:
        lines = [json.loads(x) for x in f]
    for ln in lines:
        ln.pop("episodes_per_s")  # wall-clock
    return lines


def test_run_files_and_the_q_counts_invariant(learned_run, learn_cfg, sim_env):
    q = np.load(os.path.join(learned_run, "q.npy"), allow_pickle=False)
    with np.load(os.path.join(learned_run, "counts.npz"), allow_pickle=False) as z:
        s, a, s2, n = z["s"], z["a"], z["s_next"], z["n"]
        assert float(z["overflow"]) == 0
    lines = metrics(learned_run)
    assert [ln["batch"] for ln in lines] == [0, 1, 2]
    assert all(sum(ln["outcomes"].values()) == learn_cfg.batch for ln in lines)
    # ε decays per 40 episodes of the run: batches 0-2 (episodes 0-11) use 0.15.
    assert [ln["epsilon"] for ln in lines] == pytest.approx([0.15] * 3)
    assert np.all(n >= 1) and np.all((s < q.shape[0]) & (s2 < q.shape[0]))
    # Q moved away from its initial value only where a transition was counted or
    # the warm start replayed the scripted path (written to Q, not counted); a
    # counted pair whose Q still reads 10 is the fixed point 1 + 0.9·10 = 10 (every
    # successor's max was 10), which is why σ reads "tried" from the counts.
    from mjx_standup.learn import qlearn

    table, grid, _ = pipe.load(os.path.join(learned_run, "states.npz"))
    _, (ws, wa, _, wv) = loop.warm_start(
        sim_env, learn_cfg, qlearn.init(int(table.n)), table, grid,
        jax.random.fold_in(jax.random.PRNGKey(learn_cfg.seed), 1 << 30),
    )  # fmt: skip
    wv = np.asarray(wv)
    warm = set(zip(np.asarray(ws)[wv].tolist(), np.asarray(wa)[wv].tolist()))
    changed = set(zip(*np.nonzero(q != Q_INIT)))
    counted = set(zip(s.tolist(), a.tolist()))
    assert changed <= counted | warm and len(changed - warm) > 0
    for si, ai in counted - changed:
        nxt = s2[(s == si) & (a == ai)]
        assert np.all(q[nxt].max(axis=1) == Q_INIT)
    config = json.load(open(os.path.join(learned_run, "config.json")))
    assert config["learn"]["seed"] == 0 and config["learn"]["batch"] == 4
    assert config["learn_xla_flags"] == os.environ.get("XLA_FLAGS", "")


def test_resume_after_interruption_equals_an_uninterrupted_run(
    sim_env, tiny_states, learn_cfg, learned_run, tmp_path
):
    run = new_run(tmp_path, tiny_states, "interrupted")
    R.learn(run, learn_cfg, env=sim_env, stop_after=1)  # "killed" after one batch
    assert len(metrics(run)) == 1
    with pytest.raises(R.RunError, match="--resume"):
        R.learn(run, learn_cfg, env=sim_env)  # a new run would overwrite it
    with open(os.path.join(run, "metrics.jsonl"), "a") as f:
        f.write('{"batch": 1, "episo')  # a line cut short by the interruption
    R.learn(run, learn_cfg, env=sim_env, resume=True)
    for name in ("q.npy",):
        np.testing.assert_array_equal(
            np.load(os.path.join(run, name)), np.load(os.path.join(learned_run, name))
        )
    with (
        np.load(os.path.join(run, "counts.npz")) as a,
        np.load(os.path.join(learned_run, "counts.npz")) as b,
    ):
        for k in ("s", "a", "s_next", "n"):
            np.testing.assert_array_equal(a[k], b[k])
    assert metrics(run) == metrics(learned_run)


def test_resume_needs_a_checkpoint(sim_env, tiny_states, learn_cfg, tmp_path):
    run = new_run(tmp_path, tiny_states, "fresh")
    with pytest.raises(R.RunError, match="nothing to resume"):
        R.learn(run, learn_cfg, env=sim_env, resume=True)
    with pytest.raises(R.RunError, match="statespace"):
        R.learn(str(tmp_path / "missing"), learn_cfg, env=sim_env)


def test_prefix_start_distribution():
    p = loop.prefix_probabilities(13)
    assert p.sum() == pytest.approx(1.0)
    assert p[0] == pytest.approx(13 / 91) and p[12] == pytest.approx(1 / 91)


def test_repair_reads_a_learning_run(learned_run):
    """`mjx-standup repair RUN`: σ from q.npy, the model from counts.npz."""
    import subprocess
    import sys

    from mjx_standup.verify.dtmc import (
        SpecialStates,
        build_choice_model,
        policy_from_q,
        tried_from_counts,
    )
    from mjx_standup.verify.reach import reach

    out = subprocess.run(
        [sys.executable, "-m", "mjx_standup.cli", "repair", learned_run, "--json"],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert res["after"] <= res["before"] + 1e-12
    assert np.all(np.diff(res["trace"]) <= 1e-12)
    with np.load(res["policy"], allow_pickle=False) as z:
        sums = np.bincount(z["state"], weights=z["probability"])
    assert np.allclose(sums[sums > 0], 1.0)
    # `before` is P(F unsafe) of σ = softmax(Q / 10) on the counted model.
    with np.load(os.path.join(learned_run, "states.npz")) as z:
        f, c, far, g = (int(x) for x in z["special"])
        special = SpecialStates(int(z["init"]), f, c, far, g)
    q = np.load(os.path.join(learned_run, "q.npy"))
    with np.load(os.path.join(learned_run, "counts.npz")) as z:
        counts = (z["s"], z["a"], z["s_next"], z["n"])
    tried = tried_from_counts(counts, q.shape)
    from mjx_standup.learn.run import ACTIONS

    policy = policy_from_q(
        q, 10.0, actions=ACTIONS, terminal=[f, c, far, g], tried=tried
    )
    model, w = build_choice_model(policy, counts, special, actions=ACTIONS)
    dtmc = model.dtmc(w)
    x = reach(dtmc, dtmc.mask(["fallen", "collided", "far"]))[0]
    assert abs(x.at(dtmc.init) - res["before"]) <= x.bound + 1e-9


def test_on_a_cpu_mjx_programs_hold_a_few_dozen_robots_in_either_float():
    """XLA:CPU wedges MJX programs of more robots (robots.CPU_FLOAT64_CHUNK): the
    chunk is bounded in float32 as well as in float64, never above the batch."""
    assert jax.default_backend() == "cpu"
    with jax.enable_x64(False):
        assert rb.chunk_size(4096) == rb.CPU_FLOAT32_CHUNK <= 48
    with jax.enable_x64(True):
        assert rb.chunk_size(4096) == rb.CPU_FLOAT64_CHUNK <= 24
        assert rb.chunk_size(5) == 5


def test_streamed_episodes_equal_the_lockstep_program(
    mjx_env, tiny_states, learn_cfg, monkeypatch
):
    """6 episodes (one with a dead knee, frictions 0.8..1.2) streamed in chunks of 4
    (the second padded) through 2 robots that take the episodes in turn equal the
    same episodes played by the lockstep program chunk by chunk, step by step (on
    a CPU in float64 play chunks; see robots.CPU_FLOAT64_CHUNK). The default, one
    robot an episode, is the same program with as many robots as episodes (the
    sharded learning run of tests/test_shard.py plays it)."""
    import dataclasses
    import math

    import jax
    import jax.numpy as jnp

    from mjx_standup.learn import qlearn
    from mjx_standup.sim.env import EnvParams
    from mjx_standup.sim.faults import parse_fault

    monkeypatch.setattr(rb, "CPU_FLOAT64_CHUNK", learn_cfg.batch)
    assert rb.chunk_size(6) == learn_cfg.batch == 4
    table, grid, _ = pipe.load(tiny_states)
    q = qlearn.init(int(table.n))[None]
    keys = jax.random.split(jax.random.PRNGKey(5), 6)
    faults = ["none", "actuator:left_knee"] + ["none"] * 4
    params = [EnvParams.default(parse_fault(f), math.radians(2)) for f in faults]
    params = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *params)
    params = dataclasses.replace(
        params, friction_scale=jnp.linspace(0.8, 1.2, 6).astype(jnp.float32)
    )
    kw = dict(max_steps=learn_cfg.max_steps, epsilon=0.5, start_mode=1)
    group = jnp.zeros(6, jnp.int32)
    streamed = loop.play(mjx_env, keys, q, group, params, table, grid, slots=2, **kw)
    valid = np.asarray(streamed.valid)
    assert valid.sum(0).min() >= 1 and valid.sum() > 6  # not only one-step episodes
    for idx in ([0, 1, 2, 3], [4, 5, 5, 5]):
        i = jnp.asarray(idx)
        part = loop.play(
            mjx_env,
            keys[i],
            q,
            group[i],
            jax.tree_util.tree_map(lambda x, i=i: x[i], params),
            table,
            grid,
            lockstep=True,
            **kw,
        )
        cols = sorted(set(idx))
        ok = np.asarray(part.valid)[:, : len(cols)]
        np.testing.assert_array_equal(valid[:, cols], ok)
        for name in loop.Episodes._fields:
            want = np.where(ok, np.asarray(getattr(part, name))[:, : len(cols)], 0)
            have = np.where(ok, np.asarray(getattr(streamed, name))[:, cols], 0)
            np.testing.assert_array_equal(have, want, err_msg=name)


def _four_robots(tiny_states, learn_cfg):
    """4 perturbed robots (joint noise 2°, friction 0.8..1.2, one with a dead knee),
    their keys, Q and the play arguments of the C/MJX tests below."""
    import dataclasses
    import math

    import jax
    import jax.numpy as jnp

    from mjx_standup.learn import qlearn
    from mjx_standup.sim.env import EnvParams
    from mjx_standup.sim.faults import parse_fault

    table, grid, _ = pipe.load(tiny_states)
    q = qlearn.init(int(table.n))[None]
    keys = jax.random.split(jax.random.PRNGKey(11), 4)
    faults = ["none", "actuator:left_knee", "none", "none"]
    params = [EnvParams.default(parse_fault(f), math.radians(2)) for f in faults]
    params = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *params)
    params = dataclasses.replace(
        params, friction_scale=jnp.asarray([0.8, 0.95, 1.05, 1.2], jnp.float32)
    )
    # MJX streams the episodes through 2 robots (the program of the test above).
    kw = dict(max_steps=learn_cfg.max_steps, epsilon=0.5, start_mode=1, slots=2)
    return keys, params, q, table, grid, kw


def test_mujoco_c_backend_plays_the_episodes_of_mjx(mjx_env, tiny_states, learn_cfg):
    """The same 4 perturbed robots (joint noise 2°, friction 0.8..1.2, one with a
    dead knee), keys and Q on both backends: the same episodes, robot by robot."""
    import jax.numpy as jnp

    from mjx_standup.sim.cpu_batch import make_env

    keys, params, q, table, grid, kw = _four_robots(tiny_states, learn_cfg)
    group = jnp.zeros(4, jnp.int32)
    rec = [
        loop.play(env, keys, q, group, params, table, grid, **kw)
        for env in (mjx_env, make_env("mujoco"))
    ]
    valid = np.asarray(rec[0][5])
    np.testing.assert_array_equal(valid, np.asarray(rec[1][5]))
    assert valid.sum() >= 4  # every robot played at least one step
    for k in (0, 1, 2, 3, 4, 6):  # s, a, r, s', done, end code where valid
        np.testing.assert_array_equal(
            np.where(valid, np.asarray(rec[0][k]), 0),
            np.where(valid, np.asarray(rec[1][k]), 0),
            err_msg=str(k),
        )


def test_a_hybrid_batch_is_each_backends_episodes_side_by_side(
    mjx_env, sim_env, tiny_states, learn_cfg, monkeypatch
):
    """8 robots, the 4 above twice, on a HybridEnv with share 0.5: the first 4
    play on MJX and the last 4 on MuJoCo C at once, and each half's record is
    exactly what its backend gives alone (every field, padding included), with
    no MJX tail handed to MuJoCo C (`--mjx-tail 0`; the test below hands one)."""
    import jax
    import jax.numpy as jnp

    from mjx_standup.sim.cpu_batch import HybridEnv

    keys, params, q, table, grid, kw = _four_robots(tiny_states, learn_cfg)
    env = HybridEnv(mjx_env, sim_env, share=0.5, tail=0.0)
    assert env.mjx_split(8) == 4 and env.backend == "hybrid"
    assert env.timestep == sim_env.timestep  # the rest is MuJoCo C's
    keys2, params2 = jax.tree_util.tree_map(
        lambda x: jnp.concatenate([x, x]), (keys, params)
    )
    group = jnp.zeros(8, jnp.int32)
    on_c = []  # the C program's robots and value tables, per call
    play_c = loop._play_c
    monkeypatch.setattr(
        loop,
        "_play_c",
        lambda env, keys, values, *a, **kw: (
            on_c.append((len(keys), len(values))) or play_c(env, keys, values, *a, **kw)
        ),
    )
    rec = loop.play(env, keys2, q, group, params2, table, grid, **kw)
    assert on_c == [(4, 1)]
    alone = [
        loop.play(e, keys, q, group[:4], params, table, grid, **kw)
        for e in (mjx_env, sim_env)
    ]
    assert np.asarray(alone[1].valid).sum() >= 4
    for name in loop.Episodes._fields:
        have = np.asarray(getattr(rec, name))
        assert have.shape == (learn_cfg.max_steps, 8), name
        for half, want in zip((slice(0, 4), slice(4, 8)), alone):
            np.testing.assert_array_equal(
                have[:, half], np.asarray(getattr(want, name)), err_msg=name
            )


def test_an_mjx_tail_handed_to_mujoco_c_plays_the_episodes_of_mjx(
    mjx_env, sim_env, tiny_states, learn_cfg
):
    """The 4 robots above, all on MJX (share 1) streamed through 2 robots, with
    the whole tail handed over (tail 1): once the last two episodes have both
    started, each robot still playing stops at the end of its action and MuJoCo
    C plays the rest of its episode from its MJX state. Each episode is, step by
    step, the one MJX plays alone (the two simulators' twin episodes, test
    above), so the hand-over carries the whole state, to the right episode's
    record; the split says how many robots were handed over."""
    import jax.numpy as jnp

    from mjx_standup.sim.cpu_batch import HybridEnv

    keys, params, q, table, grid, kw = _four_robots(tiny_states, learn_cfg)
    group = jnp.zeros(4, jnp.int32)
    env = HybridEnv(mjx_env, sim_env, share=1.0, tail=1.0)
    rec = loop.play(env, keys, q, group, params, table, grid, **kw)
    alone = loop.play(mjx_env, keys, q, group, params, table, grid, **kw)
    valid = np.asarray(alone.valid)
    assert 1 <= env.last_split["tail_robots"] <= kw["slots"]
    assert env.last_split["mujoco_robots"] == 0
    np.testing.assert_array_equal(np.asarray(rec.valid), valid)
    for name in ("s", "a", "r", "s_next", "done", "code", "scripted"):
        np.testing.assert_array_equal(
            np.where(valid, np.asarray(getattr(rec, name)), 0),
            np.where(valid, np.asarray(getattr(alone, name)), 0),
            err_msg=name,
        )


def test_the_host_half_of_a_hybrid_batch_copies_only_its_value_tables():
    """Robots of groups 3, 1, 3 of 5 value tables: tables 1 and 3, indexed 1, 0, 1."""
    values = np.arange(5.0)[:, None, None] * np.ones((5, 2, 730))
    tables, index = loop._tables_of(values, [3, 1, 3])
    np.testing.assert_array_equal(np.asarray(tables)[:, 0, 0], [1.0, 3.0])
    np.testing.assert_array_equal(np.asarray(index), [1, 0, 1])
    picked = np.asarray(tables)[np.asarray(index)]
    np.testing.assert_array_equal(picked, values[[3, 1, 3]])


def test_every_episode_starts_in_the_initial_state(sim_env, tiny_states):
    """Robots reset with ±5° joint noise on the noise-free pipe: mapped, many reset
    poses are far from every stored state (checked), yet every episode's first
    step is taken from the initial state, and its action is not the reset action."""
    import math

    import jax
    import jax.numpy as jnp

    from mjx_standup.learn import qlearn
    from mjx_standup.learn.mapper import INIT_STATE, map_states
    from mjx_standup.sim import constants as C
    from mjx_standup.sim.env import EnvParams

    table, grid, _ = pipe.load(tiny_states)
    b = 8
    keys = jax.random.split(jax.random.PRNGKey(3), b)
    noise, _, _ = loop._c_start(keys, jnp.full(b, math.radians(5), jnp.float32), 0)
    sim = sim_env.batch(b)
    sim.reset(sim_env.initial_qpos(np.asarray(noise)))
    mapped = np.asarray(map_states(table, grid, jnp.asarray(sim.obs())))
    assert (mapped == int(table.far)).sum() >= 2  # the premise: far when mapped
    params = loop.per_robot(EnvParams.default(joint_noise=math.radians(5)), b)
    q = qlearn.init(int(table.n))[None]
    group = jnp.zeros(b, jnp.int32)
    rec = loop.play(sim_env, keys, q, group, params, table, grid, max_steps=2)
    assert np.asarray(rec.valid)[0].all()
    np.testing.assert_array_equal(np.asarray(rec.s)[0], INIT_STATE)
    assert (np.asarray(rec.a)[0] != C.RESET_ACTION).all()


@pytest.mark.parametrize("poison", ["tau", "nan", "inf", "neginf"])
def test_repair_never_calls_a_non_finite_run_safe(learned_run, tmp_path, poison):
    """`repair RUN --tau nan`, or a q.npy with one NaN / +inf / all −inf: one line,
    exit 2, no verdict (a NaN used to drop mass and print 'λ reached')."""
    import shutil
    import subprocess
    import sys

    run = tmp_path / "run"
    shutil.copytree(learned_run, run)
    (run / "policy_repaired.npz").unlink(missing_ok=True)  # another test's output
    args = ["repair", str(run)]
    if poison == "tau":
        args += ["--tau", "nan"]
    else:
        q = np.load(run / "q.npy")
        if poison == "neginf":
            q[:] = -np.inf
        else:
            q[0, 3] = np.nan if poison == "nan" else np.inf
        np.save(run / "q.npy", q)
    out = subprocess.run(
        [sys.executable, "-m", "mjx_standup.cli", *args],
        capture_output=True,
        text=True,
    )
    lines = out.stderr.strip().splitlines()
    assert out.returncode == 2, out.stderr
    assert len(lines) == 1 and "error:" in lines[0], out.stderr
    assert "reached" not in out.stdout + out.stderr
    assert not (run / "policy_repaired.npz").exists()
