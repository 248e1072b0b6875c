"""Runtime monitoring end to end on the tiny learned run: the CSV columns and the
consistency of its numbers, Storm's reading of iteration 0, the counts the episodes
add, resume after an interruption, the fault catalogue and the figures/summary."""

import csv
import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import cli_here
from scipy.stats import binomtest

from mjx_standup.learn import counts as M
from mjx_standup.learn.run import ACTIONS, load_learned
from mjx_standup.monitor import (
    COLUMNS,
    Mode,
    MonitorConfig,
    MonitorError,
    Scenario,
    Schedule,
    catalogue,
    monitor,
    parse_schedule,
    report,
)
from mjx_standup.monitor.store import load_checkpoint
from mjx_standup.sim import constants as C
from mjx_standup.sim.faults import FaultError
from mjx_standup.sim.scripted import SCRIPTED

CFG = MonitorConfig(iterations=2, episodes=4, max_steps=6, early_stop=False)
SCENARIOS = [Scenario("none"), Scenario("action:top1", episodes=3)]


@pytest.fixture(scope="module")
def monitored(sim_env, learned_run, tmp_path_factory):
    out = str(tmp_path_factory.mktemp("mon") / "m")
    result = monitor(learned_run, out, SCENARIOS, CFG, env=sim_env)
    return out, result


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_rows_have_the_columns_and_consistent_numbers(monitored):
    out, result = monitored
    for sc in SCENARIOS:
        path = os.path.join(out, sc.slug, "iterations.csv")
        with open(path) as f:
            assert f.readline().strip().split(",") == list(COLUMNS)
        rows = result[sc.slug]["rows"]
        assert [r["iteration"] for r in rows] == [0, 1]
        n = sc.episodes or CFG.episodes
        for r in rows:
            ends = ("goal", "fallen", "collided", "far", "cap", "reset")
            assert sum(r[k] for k in ends) == n
            for k in ("p_goal", "p_fallen", "p_collided", "p_far", "total"):
                assert -1e-9 <= r[k] <= 1 + 1e-9
            # total is the union: at least each part, at most their sum.
            parts = [r["p_fallen"], r["p_collided"], r["p_far"]]
            assert max(parts) - 1e-6 <= r["total"] <= sum(parts) + 1e-6
            parts_af = [r["p_fallen_af"], r["p_collided_af"], r["p_far_af"]]
            assert max(parts_af) - 1e-6 <= r["total_af"] <= sum(parts_af) + 1e-6
            # Repair never makes things worse.
            assert r["total_af"] <= r["total"] + 2e-6
            assert r["bound_reached"] == int(r["total_af"] <= CFG.bound)


def test_iteration_zero_matches_storm_on_the_learned_model(monitored, learned_run):
    """total of iteration 0 is P(F unsafe) of σ = softmax(Q/10) over the tried
    actions, on the learned counts: Storm reads the same DTMC."""
    from mjx_standup.verify.dtmc import build_dtmc
    from mjx_standup.verify.storm import storm_reach

    out, result = monitored
    learned = load_learned(learned_run)
    sigma = learned.policy(10.0)
    dtmc = build_dtmc(sigma, learned.counts, learned.special, ACTIONS)
    row = result[SCENARIOS[0].slug]["rows"][0]
    for label, key in (("goal", "p_goal"), ("far", "p_far")):
        storm = storm_reach(dtmc, dtmc.mask(label))[dtmc.init]
        assert abs(storm - row[key]) <= 2e-6
    storm = storm_reach(dtmc, dtmc.mask(["fallen", "collided", "far"]))[dtmc.init]
    assert abs(storm - row["total"]) <= 2e-6


def test_a_garbled_checkpoint_is_one_named_error(monitored, learned_run, tmp_path):
    """A monitoring checkpoint that lacks a field, or whose counts table does not
    add up, is a RunFileError naming the file (the CLI's one line), not a
    KeyError from deep inside."""
    from mjx_standup.files import RunFileError

    out, _ = monitored
    shape = load_learned(learned_run).q.shape
    with np.load(os.path.join(out, "checkpoint.npz")) as z:
        arrays = {k: z[k] for k in z.files}
    for change, words in (
        (dict(g0_n=None), "lacks 'g0_n'"),
        (dict(g1_size=np.int64(10**9)), "does not hold a checkpoint"),
    ):
        edited = {k: v for k, v in arrays.items() if k not in change}
        edited.update({k: v for k, v in change.items() if v is not None})
        path = tmp_path / "checkpoint.npz"
        np.savez(path, **edited)
        with pytest.raises(RunFileError, match=words) as e:
            load_checkpoint(str(path), len(SCENARIOS), shape)
        assert str(path) in str(e.value)


def test_episodes_add_their_transitions_to_the_counts(monitored, learned_run):
    """After two iterations each scenario's counts hold the learned observations
    plus one per recorded step (no (s, a) reached K, so nothing was rescaled)."""
    out, result = monitored
    learned = load_learned(learned_run)
    shape = learned.q.shape
    _, _, counts, _ = load_checkpoint(
        os.path.join(out, "checkpoint.npz"), len(SCENARIOS), shape
    )
    base = float(np.sum(learned.counts[3]))
    for g, sc in enumerate(SCENARIOS):
        lines = [
            json.loads(x) for x in open(os.path.join(out, sc.slug, "iterations.jsonl"))
        ]
        assert [ln["iteration"] for ln in lines] == [0, 1]
        total = float(np.sum(counts[g].arrays()[3]))
        assert total > base
        assert float(counts[g].overflow) == 0
    # Each table is a valid sorted Counts: re-adding nothing keeps it.
    again = M.add(counts[0], np.zeros(1), np.zeros(1), np.zeros(1), np.zeros(1))
    np.testing.assert_array_equal(np.asarray(again.n), np.asarray(counts[0].n))


def test_resume_after_interruption_equals_an_uninterrupted_run(
    monitored, sim_env, learned_run, tmp_path
):
    out_full, _ = monitored
    out = str(tmp_path / "m")
    monitor(learned_run, out, SCENARIOS, CFG, env=sim_env, stop_after=1)
    with pytest.raises(MonitorError, match="--resume"):
        monitor(learned_run, out, SCENARIOS, CFG, env=sim_env)
    with pytest.raises(MonitorError, match="other settings"):
        monitor(learned_run, out, SCENARIOS[:1], CFG, env=sim_env, resume=True)
    path = os.path.join(out, SCENARIOS[0].slug, "iterations.csv")
    with open(path, "a") as f:
        f.write("1,3,0")  # a row cut short by the interruption
    monitor(learned_run, out, SCENARIOS, CFG, env=sim_env, resume=True)
    for sc in SCENARIOS:
        a = read_csv(os.path.join(out, sc.slug, "iterations.csv"))
        b = read_csv(os.path.join(out_full, sc.slug, "iterations.csv"))
        for r in a + b:
            r.pop("seconds")
        assert a == b
    with (
        np.load(os.path.join(out, "checkpoint.npz")) as x,
        np.load(os.path.join(out_full, "checkpoint.npz")) as y,
    ):
        assert sorted(x.files) == sorted(y.files)
        for k in x.files:
            np.testing.assert_array_equal(x[k], y[k])


def test_stop_reasons(sim_env, learned_run, tmp_path):
    """With λ = 1 the first policy already meets the bound: stop after one row.
    (The same scenarios as above: the compiled episode program is reused.)"""
    cfg = MonitorConfig(iterations=3, episodes=4, max_steps=6, bound=1.0)
    res = monitor(learned_run, str(tmp_path / "b"), SCENARIOS, cfg, env=sim_env)
    for r in res.values():
        assert r["reason"] == "bound" and len(r["rows"]) == 1


def test_fault_names_resolve_and_typos_list_the_catalogue():
    for name in catalogue.CATALOGUE:
        spec, params = catalogue.resolve(name, top=[579, 337])
        assert spec
    spec, params = catalogue.resolve("action:top2", top=[579, 337])
    assert spec == "action:579,337"
    assert np.flatnonzero(np.asarray(params.action_collides)).tolist() == [337, 579]
    spec, params = catalogue.resolve("actuator:left_ankle_swing")
    assert np.asarray(params.enabled).sum() == 17
    with pytest.raises(FaultError, match="catalogue: none, action:579"):
        catalogue.resolve("actuator:left_elbo")
    with pytest.raises(FaultError, match="unknown fault kind"):
        catalogue.resolve("acutator:left_elbow")
    with pytest.raises(FaultError, match="needs a learned policy"):
        catalogue.resolve("action:top1")
    assert set(catalogue.PAPER_FAULTS) <= set(catalogue.CATALOGUE)
    assert len(catalogue.PAPER_FAULTS) == 9
    # The paper's faulty actions were its policy's most frequent; so are ours, and
    # those cases carry the paper's rows for 579 and 579 + 337.
    assert catalogue.PAPER_FAULTS[1:3] == ("action:top1", "action:top2")
    for top, paper in (
        ("action:top1", "action:579"),
        ("action:top2", "action:579,337"),
    ):
        assert (
            catalogue.CATALOGUE[top].paper_after
            == catalogue.CATALOGUE[paper].paper_after
        )


def test_top_actions_weighs_the_policy_by_visits():
    policy = np.zeros((3, 730))
    policy[0, [5, 7]] = [0.5, 0.5]
    policy[1, 7] = 1.0
    policy[2, 729] = 1.0  # reset is never a fault candidate
    visits = np.array([10.0, 1.0, 100.0])
    assert catalogue.top_actions(policy, visits, 2) == [7, 5]


def test_schedules_parse_and_bad_ones_name_the_problem():
    assert parse_schedule("total") == Schedule(Mode.TOTAL, (1e-6,))
    assert parse_schedule("total:0.001") == Schedule(Mode.TOTAL, (0.001,))
    assert parse_schedule("paper") == Schedule(Mode.DELTA, (0.2, 0.1, 0.05, 0.01))
    assert parse_schedule("0.2,0.05") == Schedule(Mode.DELTA, (0.2, 0.05))
    for bad in ("0", "1.5", "x", "total:0.1,0.2"):
        with pytest.raises(MonitorError, match="schedule"):
            parse_schedule(bad)


def test_verdicts_and_the_wilson_interval_match_scipy():
    assert catalogue.verdict(0.9, 0.95) == "unaffected"
    assert catalogue.verdict(0.1, 0.8) == "recovered"
    assert catalogue.verdict(0.0, 0.3) == "partly"
    assert catalogue.verdict(0.9, 0.0) == "catastrophic"
    for k, n in ((0, 10), (7, 20), (45, 60), (60, 60)):
        ci = binomtest(k, n).proportion_ci(method="wilson")
        np.testing.assert_allclose(report.wilson(k, n), (ci.low, ci.high), atol=1e-12)


def test_figures_and_summary_from_the_files(monitored):
    out, _ = monitored
    written = report.plot_run(out)
    for sc in SCENARIOS:
        for name in ("outcomes.png", "probabilities.png"):
            path = os.path.join(out, sc.slug, name)
            assert path in written
            with open(path, "rb") as f:
                assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    text = open(os.path.join(out, "summary.md")).read()
    lines = [ln for ln in text.splitlines() if ln.startswith("| ")]
    # Two tables, each a header and one line per case.
    assert len(lines) == 2 * (1 + len(SCENARIOS))
    summary = json.load(open(os.path.join(out, "summary.json")))
    assert [s["fault"] for s in summary] == ["none", "action:top1"]
    assert all(s["verdict"] in catalogue.VERDICTS for s in summary)
    meta = json.load(open(os.path.join(out, "config.json")))
    assert meta["xla_flags"] == os.environ.get("XLA_FLAGS", "")
    for s, sc in zip(summary, SCENARIOS, strict=True):
        # The physical reference: the scripted stand-up reaches the goal unless
        # a faulty action is scripted, where it collides at its first use.
        faulty = (
            {int(a) for a in s["spec"].split(":")[1].split(",")}
            if (s["spec"].startswith("action:"))
            else set()
        )
        first = next((k for k, a in enumerate(SCRIPTED, 1) if a in faulty), None)
        want = (
            dict(outcome="collided", step=first)
            if first
            else dict(outcome="goal", step=len(SCRIPTED))
        )
        assert s["scripted"] == want == meta["scripted"][s["spec"]]
        # The ends of the last iteration account for its episodes, most common
        # first, each a real end of that row.
        row = result_rows(out, sc)[-1]
        ends = s["ends_last"]
        assert sum(e["episodes"] for e in ends) <= (sc.episodes or CFG.episodes)
        assert all(row[e["end"]] >= e["episodes"] > 0 for e in ends)
        assert [e["episodes"] for e in ends] == sorted(
            (e["episodes"] for e in ends), reverse=True
        )
        assert f"| {s['fault']} | total | {s['scripted']['outcome']} at step" in text
    # One sentence compares the verdicts with the paper's (action:top1: partly).
    top1 = summary[1]
    agree = int(top1["verdict"] == "partly")
    assert f"The paper's verdict holds here in {agree} of 1 cases" in text
    if not agree:
        assert f"action:top1 ({top1['verdict']} here, partly in the paper)" in text


def result_rows(out, sc):
    with open(os.path.join(out, sc.slug, "iterations.jsonl")) as f:
        return [json.loads(x) for x in f if x.strip()]


def test_episode_ends_equal_a_loop_over_the_episodes():
    from mjx_standup.learn import loop as L

    rng = np.random.default_rng(3)
    T, B = 7, 40
    code = rng.choice([L.CAP, L.GOAL, L.FALLEN, L.FAR, L.RESET], (T, B), p=[
        0.7, 0.1, 0.1, 0.05, 0.05])  # fmt: skip
    done = code != L.CAP
    first = np.where(done.any(0), np.argmax(done, 0), T - 1)
    valid = np.arange(T)[:, None] <= first[None, :]
    valid[:, :3] = np.arange(T)[:, None] < 4  # three capped after 4 steps
    done[:, :3] = False
    code[:, :3] = L.CAP
    s = rng.integers(0, 3, (T, B))
    a = rng.integers(0, 2, (T, B))
    z = np.zeros((T, B))
    rec = L.Episodes(s, a, z, s, done, valid, code, z.astype(bool))
    want = {}
    for b in range(B):
        t = max(k for k in range(T) if valid[k, b])
        for k in range(T):
            if valid[k, b] and done[k, b]:
                t = k
                break
        key = (L.END_NAMES[code[t, b]], t + 1, int(s[t, b]), int(a[t, b]))
        want[key] = want.get(key, 0) + 1
    got = L.episode_ends(rec, top=len(want))
    assert {(e["end"], e["step"], e["state"], e["action"]): e["episodes"]
            for e in got} == want  # fmt: skip
    counts = [e["episodes"] for e in got]
    assert counts == sorted(counts, reverse=True)
    assert L.episode_ends(rec, top=2) == got[:2]
    # The batch summary: outcomes as the loop above, the longest episode's steps.
    summary = L.episode_summary(rec)
    ends = {}
    for (end, *_), n in want.items():
        ends[end] = ends.get(end, 0) + n
    assert {k: v for k, v in summary["outcomes"].items() if v} == ends
    assert summary["longest"] == max(valid[:, b].sum() for b in range(B))


def test_scripted_outcomes_are_the_single_robot_physics():
    from mjx_standup.sim.playback import play_mujoco

    names = ["none", "action:360", "encoder:both_elbows", "actuator:left_elbow"]
    faults = dict(catalogue.resolve(n) for n in names)
    got = catalogue.scripted_outcomes(faults)
    assert got["none"] == dict(outcome="goal", step=len(SCRIPTED))
    # 360 is the 7th scripted action; a stuck encoder changes readings only.
    assert got["action:360"] == dict(outcome="collided", step=7)
    assert got["encoder:both_elbows"] == got["none"]
    # The batch equals the one-robot twin, fault by fault.
    ends = catalogue._SCRIPTED_ENDS
    for spec, fault in faults.items():
        steps, _, _ = play_mujoco(list(SCRIPTED), fault, 0.0, 1.0, 0)
        assert got[spec] == dict(outcome=ends[steps[-1]["outcome"]], step=len(steps))


def cli(*argv):
    return subprocess.run(
        [sys.executable, "-m", "mjx_standup.cli", *argv],
        capture_output=True,
        text=True,
    )


def test_cli_errors_are_one_line(learned_run, tmp_path, monitored, monkeypatch):
    """In this process (the one-line errors of a new process: tests/test_cli.py)."""
    r = cli_here(
        monkeypatch, "monitor", "--run", learned_run, "--fault", "actuator:left_elbo"
    )
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert "unknown joint 'left_elbo'" in r.stderr and "catalogue" in r.stderr
    r = cli_here(monkeypatch, "monitor", "--run", str(tmp_path / "nope"), "--fault",
                 "none")  # fmt: skip
    assert r.returncode == 2 and "no such run directory" in r.stderr
    r = cli_here(monkeypatch, "monitor", "--run", learned_run, "--fault", "none",
                 "--noise", "nan")  # fmt: skip
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "finite" in r.stderr and "catastrophic" not in r.stdout
    r = cli_here(monkeypatch, "sweep", "--out", str(tmp_path / "s"), "--deltas", "1.5")
    assert r.returncode == 2 and "schedule" in r.stderr
    assert not os.path.exists(tmp_path / "s")  # nothing learned or written
    r = cli_here(monkeypatch, "plot", str(tmp_path))
    assert r.returncode == 2 and "not a monitoring run" in r.stderr
    out, _ = monitored
    r = cli_here(monkeypatch, "plot", out)
    assert r.returncode == 0 and "summary.md" in r.stdout
    assert "Traceback" not in r.stderr


def test_a_sweep_over_settings_is_one_batch_with_the_same_rows(
    learned_run, sim_env, tmp_path
):
    """Scenarios that vary τ and the joint noise (values, not shapes) run in one
    batch and give the rows that separate runs with those settings give."""
    import dataclasses

    cfg = MonitorConfig(iterations=1, episodes=3, max_steps=4, early_stop=False)
    varied = [
        Scenario("none", params=(("tau", 0.0),)),
        Scenario("none", params=(("joint_noise_deg", 0.0),)),
    ]
    together = monitor(learned_run, str(tmp_path / "both"), varied, cfg, env=sim_env)
    for sc in varied:
        alone_cfg = dataclasses.replace(cfg, **dict(sc.params))
        alone = monitor(
            learned_run, str(tmp_path / sc.slug), [Scenario("none")], alone_cfg,
            env=sim_env,
        )  # fmt: skip
        a = together[sc.slug]["rows"][0]
        b = alone[Scenario("none").slug]["rows"][0]
        drop = ("seconds",)
        assert {k: v for k, v in a.items() if k not in drop} == {
            k: v for k, v in b.items() if k not in drop
        }
    with pytest.raises(MonitorError, match="not a value"):
        Scenario("none", params=(("episodes", 3),)).config(cfg)


def test_batched_repair_gives_the_rows_of_one_by_one(
    monitored, sim_env, learned_run, tmp_path
):
    """All scenarios of an iteration repaired in one batched program
    (`verify_batch=True`, the default on a GPU) give the rows, policies and
    counts of the one-by-one repairs (the default on a CPU, `monitored`)."""
    out_full, _ = monitored
    out = str(tmp_path / "batched")
    monitor(learned_run, out, SCENARIOS, CFG, env=sim_env, verify_batch=True)
    for sc in SCENARIOS:
        a = read_csv(os.path.join(out, sc.slug, "iterations.csv"))
        b = read_csv(os.path.join(out_full, sc.slug, "iterations.csv"))
        assert len(a) == len(b) == CFG.iterations
        for ra, rb in zip(a, b):
            ra.pop("seconds"), rb.pop("seconds")
            assert ra.keys() == rb.keys()
            for k in ra:
                try:
                    x, y = float(ra[k]), float(rb[k])
                except ValueError:
                    assert ra[k] == rb[k], k
                else:
                    assert x == pytest.approx(y, rel=1e-9, abs=1e-12), k
    with (
        np.load(os.path.join(out, "checkpoint.npz")) as x,
        np.load(os.path.join(out_full, "checkpoint.npz")) as y,
    ):
        for k in x.files:
            np.testing.assert_allclose(x[k], y[k], rtol=1e-9, atol=1e-12)


def test_a_hybrid_monitor_with_share_0_is_the_mujoco_c_monitor(
    monitored, learned_run, sim_env, tmp_path
):
    """The scenarios above on `--backend hybrid` with MJX's share 0: every row of
    their iterations.csv equal to the C monitor's (but its wall-clock seconds),
    and the share in config.json."""
    import glob

    from mjx_standup.sim.cpu_batch import HybridEnv
    from mjx_standup.sim.env import StandupEnv

    out_c, _ = monitored
    out = str(tmp_path / "hybrid")
    monitor(learned_run, out, SCENARIOS, CFG, env=HybridEnv(StandupEnv(), sim_env, 0.0))
    meta = json.load(open(os.path.join(out, "config.json")))
    assert meta["backend"] == "hybrid" and meta["mjx_share"] == 0.0
    assert meta["mjx_contacts"] == C.MJX_MAX_CONTACTS
    assert meta["mjx_tail"] == 0.0625  # the default, recorded
    files = sorted(glob.glob(os.path.join(out_c, "*", "iterations.csv")))
    assert len(files) == len(SCENARIOS)
    for f in files:
        rows = [
            [{k: v for k, v in r.items() if k != "seconds"} for r in read_csv(g)]
            for g in (f, f.replace(out_c, out))
        ]
        assert len(rows[0]) == CFG.iterations
        assert rows[1] == rows[0], os.path.relpath(f, out_c)
