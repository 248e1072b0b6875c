"""The paper's (or, where it is silent, the reference's) protocol, pinned on small
known cases, each next to the option that gives our variant (docs/PROTOCOL.md)."""

import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_standup import presets
from mjx_standup.learn import counts as M
from mjx_standup.learn import loop, mapper, qlearn
from mjx_standup.sim import task
from mjx_standup.verify.dtmc import ActionIds, SpecialStates, build_choice_model
from mjx_standup.verify.repair import repair

# --------------------------------------------------------- learning schedule


def reference_schedule(episodes: int, per_batch: int = 40):
    """The reference's loop: after every batch of 40 episodes α and ε ×0.999
    while > 0.1 (float64, as Python does it); the values each episode used."""
    alpha, eps, out_a, out_e = 0.5, 0.15, [], []
    for _ in range(-(-episodes // per_batch)):
        out_a += [alpha] * per_batch
        out_e += [eps] * per_batch
        alpha = alpha * 0.999 if alpha > 0.1 else alpha
        eps = eps * 0.999 if eps > 0.1 else eps
    return np.array(out_a[:episodes]), np.array(out_e[:episodes])


def test_schedule_is_a_function_of_episodes_not_the_batch_size():
    episodes = 4096 * 25
    want_a, want_e = reference_schedule(episodes)
    for batch in (40, 4096):
        cfg = loop.LearnConfig(episodes=episodes, batch=batch)
        got = [cfg.schedule(i) for i in range(cfg.n_batches)]
        a = np.concatenate([g[0] for g in got])[:episodes]
        e = np.concatenate([g[1] for g in got])[:episodes]
        np.testing.assert_allclose(a, want_a, rtol=1e-6)
        np.testing.assert_allclose(e, want_e, rtol=1e-6)
    # 100K episodes: α reaches its floor (0.5 → 0.1 takes 1,609 decays = 64,360
    # episodes); decayed once per batch of 4,096 it is still 0.488 at the end.
    per_batch = loop.LearnConfig(decay_every=None)  # once per batch of 4,096
    assert want_a[-1] < 0.1 < 0.48 < float(per_batch.schedule(24)[0][0])


def test_closed_form_decay_matches_the_loop_exactly():
    k = np.arange(4000)
    for start in (0.5, 0.15, 0.1, 0.05):
        x, want = start, []
        for _ in k:
            want.append(x)
            x = x * 0.999 if x > 0.1 else x
        np.testing.assert_array_equal(
            qlearn.decayed(start, 0.999, 0.1, k), np.array(want, np.float32)
        )


def test_action_decay_of_epsilon_counts_actions_before():
    cfg = loop.LearnConfig(batch=4, epsilon_action_decay=0.999)
    _, eps0 = cfg.schedule(0, actions_before=0)
    _, eps = cfg.schedule(0, actions_before=1000)
    np.testing.assert_allclose(eps, eps0 * 0.999**1000, rtol=1e-6)


def test_update_with_one_alpha_per_transition_matches_a_numpy_loop():
    """Duplicates averaged: Q ← Q + mean_i α_i (target_i − Q), from the Q before."""
    rng = np.random.default_rng(3)
    q = rng.normal(10, 1, (6, 5)).astype(np.float32)
    s = np.array([0, 0, 1, 2, 0])
    a = np.array([1, 1, 2, 3, 1])
    r = rng.normal(size=5).astype(np.float32)
    s2 = np.array([1, 2, 3, 4, 5])
    done = np.array([False, False, True, False, False])
    alpha = np.array([0.5, 0.3, 0.4, 0.2, 0.1], np.float32)
    want = q.astype(np.float64).copy()
    groups: dict = {}
    for i in range(5):
        t = r[i] + 0.9 * (0.0 if done[i] else q[s2[i]].max())
        groups.setdefault((s[i], a[i]), []).append(alpha[i] * (t - q[s[i], a[i]]))
    for (si, ai), d in groups.items():
        want[si, ai] += np.mean(d)
    got = qlearn.update(
        jnp.asarray(q), jnp.asarray(s), jnp.asarray(a), jnp.asarray(r),
        jnp.asarray(s2), jnp.asarray(done), jnp.asarray(alpha), 0.9,
    )  # fmt: skip
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-6)


# ------------------------------------------- prefix steps and the warm start


def test_prefix_steps_are_played_but_not_recorded(sim_env, tiny_states):
    from mjx_standup.learn import pipe

    table, grid, _ = pipe.load(tiny_states)
    cfg = loop.LearnConfig(episodes=8, batch=8, max_steps=6, counts_capacity=4096)
    q = qlearn.init(int(table.n))
    for record in (False, True):
        c = dataclasses.replace(cfg, record_prefix=record)
        q2, counts, _, chosen, _ = loop.learn_batch(
            sim_env, c, jax.random.PRNGKey(5), q, M.Counts.empty(4096), table,
            grid, 0,
        )  # fmt: skip
        rec = loop.play_batch(sim_env, c, jax.random.PRNGKey(5), q, 0.15, table, grid)
        scripted = np.asarray(rec.scripted & rec.valid)
        assert scripted.any()  # some robots started after a prefix
        want = np.asarray(rec.valid if record else rec.valid & ~rec.scripted).sum()
        assert float(np.asarray(counts.n).sum()) == want
        assert chosen == np.asarray(rec.valid & ~rec.scripted).sum()


def test_warm_start_writes_q_only_unless_asked(sim_env, tiny_states, tmp_path):
    from mjx_standup.learn import run as R

    for warm in (False, True):
        d = tmp_path / f"w{warm}"
        d.mkdir()
        (d / "states.npz").write_bytes(tiny_states.read_bytes())
        cfg = loop.LearnConfig(
            episodes=4, batch=4, max_steps=4, counts_capacity=4096, warm_counts=warm
        )
        R.learn(str(d), cfg, env=sim_env, stop_after=0)
        with np.load(d / "counts.npz") as z:
            assert (z["n"].sum() > 0) == warm
        q = np.load(d / "q.npy")
        assert np.any(q != qlearn.Q_INIT)  # the scripted path was written to Q


def test_the_warm_start_replays_warm_episodes_trajectories(sim_env, tiny_states):
    """The paper preset replays 50 scripted trajectories, as the reference's 50
    recordings; `warm_episodes` robots play the scripted sequence from the
    initial state (0: one batch); under hybrid a set count plays on MuJoCo C
    alone, the same transitions as the C backend's."""
    from mjx_standup.learn import pipe
    from mjx_standup.sim.cpu_batch import HybridEnv
    from mjx_standup.sim.env import StandupEnv
    from mjx_standup.sim.scripted import SCRIPTED

    assert presets.get("paper").learn.warm_episodes == 50
    assert presets.get("demo").learn.warm_episodes == 0
    table, grid, _ = pipe.load(tiny_states)
    cfg = loop.LearnConfig(episodes=4, batch=4, max_steps=5, counts_capacity=4096)
    key = jax.random.PRNGKey(3)
    q0 = qlearn.init(int(table.n))
    for warm, robots in ((0, 4), (3, 3), (6, 6)):
        c = dataclasses.replace(cfg, warm_episodes=warm)
        _, (s, a, s2, valid) = loop.warm_start(sim_env, c, q0, table, grid, key)
        a = np.asarray(a).reshape(cfg.max_steps, robots)
        valid = np.asarray(valid).reshape(cfg.max_steps, robots)
        assert valid[0].all()  # every robot starts at the first scripted step
        np.testing.assert_array_equal(
            np.where(valid, a, -1)[:, 0][valid[:, 0]], SCRIPTED[: valid[:, 0].sum()]
        )
    c = dataclasses.replace(cfg, warm_episodes=3)
    hybrid = HybridEnv(StandupEnv(), sim_env, share=0.5)
    q_h, got = loop.warm_start(hybrid, c, q0, table, grid, key)
    q_c, want = loop.warm_start(sim_env, c, q0, table, grid, key)
    np.testing.assert_array_equal(np.asarray(q_h), np.asarray(q_c))
    for g, w in zip(got, want):
        np.testing.assert_array_equal(np.asarray(g), np.asarray(w))
    with pytest.raises(ValueError, match="warm_episodes"):
        dataclasses.replace(cfg, warm_episodes=-1).validate()


# --------------------------------------------------------- mapping precedence


def test_far_overrides_goal_in_the_reference_rule():
    d = 2
    grid = mapper.Grid(jnp.full(d, -4.0), jnp.full(d, 4.0), jnp.full(d, 80.0))
    # One ordinary state at (-3, -3), the four special rows after it; the goal
    # vector at (3, 3), no ordinary state near it.
    vec = np.array([[-3, -3], [0, 0], [0, 0], [0, 0], [3, 3]], np.float32)
    raw = jnp.asarray([[3.1, 3.1]], jnp.float32)  # near the goal, far from states
    for far_first, want in ((True, "far"), (False, "goal")):
        t = mapper.StateTable.build(vec, (1, 2, 3, 4), vec[4], far_first=far_first)
        sid = int(mapper.map_states(t, grid, raw, jnp.asarray([task.RUNNING]))[0])
        assert sid == int(getattr(t, want))
    # A broken simulation is far under either rule.
    for far_first in (True, False):
        t = mapper.StateTable.build(vec, (1, 2, 3, 4), vec[4], far_first=far_first)
        sid = mapper.map_states(t, grid, raw, jnp.asarray([task.UNSTABLE]))
        assert int(sid[0]) == int(t.far)


def test_the_pipe_stores_its_precedence(tmp_path, tiny_states):
    from mjx_standup.learn import pipe

    table, _, _ = pipe.load(tiny_states)
    assert bool(table.far_first)  # PipeConfig's default: the reference's rule


# ---------------------------------------------------------------- δ shift

ACTS = ActionIds(n=730, reset=729, never=(364,))
SPECIAL = SpecialStates(init=0, fallen=1, collided=2, far=3, goal=4)


def tied_model():
    """init: action 10 and 11 both 1 % fall (tied), action 20 10 % fall;
    σ = (0.4, 0.4, 0.2)."""
    counts = (
        np.array([0, 0, 0, 0, 0, 0]),
        np.array([10, 10, 11, 11, 20, 20]),
        np.array([4, 1, 4, 1, 4, 1]),
        np.array([990, 10, 990, 10, 900, 100]),
    )
    pol = np.zeros((5, 730))
    pol[0, 10], pol[0, 11], pol[0, 20] = 0.4, 0.4, 0.2
    return build_choice_model(pol, counts, SPECIAL, actions=ACTS)


def test_delta_shift_moves_mass_from_ties_too():
    model, w = tied_model()
    sel = np.isin(model.choice_action, [10, 11, 20]) & (model.choice_state == 0)
    # One sweep at δ = 0.1: a_safe is action 10 (first of the tie).
    paper = repair(model, w, deltas=(0.1,), max_sweeps=1, bound=0.0)
    ours = repair(model, w, deltas=(0.1,), max_sweeps=1, bound=0.0, ties=False)
    assert paper.weights[sel] == pytest.approx([0.6, 0.3, 0.1])  # 11 gave δ too
    assert ours.weights[sel] == pytest.approx([0.5, 0.4, 0.1])  # only 20 gave


# ------------------------------------------------------------ monitoring


def test_rescaling_once_at_load_or_every_iteration(learned_run, sim_env, tmp_path):
    from mjx_standup.monitor import MonitorConfig, Scenario, monitor
    from mjx_standup.monitor.store import load_checkpoint

    base = MonitorConfig(
        iterations=1, episodes=3, max_steps=4, rescale_k=2.0, early_stop=False
    )
    totals = {}
    for mode in ("load", "iteration"):
        out = tmp_path / mode
        cfg = dataclasses.replace(base, rescale=mode)
        monitor(learned_run, str(out), [Scenario("none")], cfg, env=sim_env)
        q = np.load(os.path.join(learned_run, "q.npy"))
        _, _, counts, _ = load_checkpoint(str(out / "checkpoint.npz"), 1, q.shape)
        s, a, _, n = counts[0].arrays()
        per_pair = np.bincount(s * 730 + a, weights=n)
        totals[mode] = per_pair[per_pair > 0]
    # Every (s, a) total is ≤ K after the iteration's rescale; with "load" only
    # the learned counts were capped, so new evidence can lift a pair above K.
    assert np.all(totals["iteration"] <= 2.0 + 1e-5)
    assert np.all(totals["load"] <= 2.0 + 3 * 4 + 1e-5)


def test_scenarios_run_their_own_number_of_iterations(learned_run, sim_env, tmp_path):
    from mjx_standup.monitor import MonitorConfig, Scenario, monitor

    cfg = MonitorConfig(iterations=3, episodes=2, max_steps=4, early_stop=False)
    scs = [Scenario("none", iterations=1), Scenario("none", seed=1, iterations=2)]
    res = monitor(learned_run, str(tmp_path / "m"), scs, cfg, env=sim_env)
    assert [len(res[s.slug]["rows"]) for s in scs] == [1, 2]
    assert all(res[s.slug]["reason"] == "iterations" for s in scs)


def test_the_paper_preset_is_the_papers_protocol():
    p = presets.get("paper")
    assert p.schedules == ("paper",)  # the δ schedule 0.2, 0.1, 0.05, 0.01
    sizes = {s.fault: (s.iterations, s.episodes) for s in p.scenarios()}
    assert sizes["action:top1"] == (10, 50)  # the paper's action 579 run
    assert sizes["action:top2"] == (20, 60)  # 579 and 337
    assert sizes["encoder:both_elbows"] == (10, 60)
    assert sizes["actuator:both_shoulder_laterals"] == (10, 30)
    lc, mc = p.learn, p.monitor
    assert (lc.decay_every, lc.record_prefix, lc.warm_counts) == (40, False, False)
    assert (mc.rescale, mc.repair_ties, mc.early_stop) == ("load", True, True)
    assert p.pipe.far_first and p.learn.rewards.step == 1.0


def test_cli_options_restore_our_variants(tiny_states, tmp_path, monkeypatch):
    import json

    from mjx_standup.cli import main

    run = tmp_path / "r"
    run.mkdir()
    (run / "states.npz").write_bytes(tiny_states.read_bytes())
    monkeypatch.setenv("MJX_STANDUP_BACKEND", "mujoco")
    argv = [
        "--backend",
        "mujoco",
        "learn",
        "--out",
        str(run),
        "--episodes",
        "4",
        "--batch",
        "4",
        "--max-steps",
        "2",
        "--decay-every",
        "0",
        "--record-prefix",
        "--warm-counts",
        "--epsilon-action-decay",
        "0.999",
    ]
    assert main(argv) == 0  # fmt: skip
    learn = json.loads((run / "config.json").read_text())["learn"]
    assert learn["decay_every"] is None and learn["record_prefix"]
    assert learn["warm_counts"] and learn["epsilon_action_decay"] == 0.999
