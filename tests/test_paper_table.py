"""benchmarks.paper_table: issue 12's rows from a GPU run directory's files, each
against its target, computed by hand here from the same synthetic files."""

from __future__ import annotations

import json
import os

import pytest

from benchmarks import paper_table as T


def _write(path, obj, lines=False):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        if lines:
            f.write("\n".join(json.dumps(o) for o in obj) + "\n")
        else:
            json.dump(obj, f)


@pytest.fixture
def run(tmp_path):
    r = str(tmp_path / "gpu")
    _write(f"{r}/bench_sim_float32.json", dict(device="cuda:0", rows=[
        dict(batch=8192, mjx_physics_steps_s=5e5, mjx_computed_steps_s=6e5,
             c_physics_steps_s=6e5),
    ]))  # fmt: skip
    _write(f"{r}/learn/config.json", dict(
        preset="paper", backend="mujoco", learn_backend="mjx", learn_device="cuda:0",
        result=dict(seconds=90.0, states=54268, samples=101920),
        learn=dict(lockstep=False),
    ))  # fmt: skip
    out = dict(goal=1, fallen=1, collided=1, far=1, cap=0, reset=0)
    _write(f"{r}/learn/metrics.jsonl", [
        dict(outcomes={k: v * 1024 for k, v in out.items()}, episodes_per_s=40.0),
        dict(outcomes={k: v * 512 for k, v in out.items()}, episodes_per_s=80.0),
    ], lines=True)  # fmt: skip
    # the learning peer on MuJoCo C: the same pipe's config copied, its own metrics
    peer = json.load(open(f"{r}/learn/config.json")) | dict(learn_backend="mujoco")
    _write(f"{r}/learn_c/config.json", peer)
    _write(f"{r}/learn_c/metrics.jsonl", [
        dict(outcomes={k: v * 1024 for k, v in out.items()}, episodes_per_s=160.0),
    ], lines=True)  # fmt: skip
    # as `mjx-standup sweep --out runs/gpu/sweep` writes it: RUN/monitor/<slug>/;
    # every scenario of an iteration carries the iteration's check seconds
    mon = f"{r}/sweep/monitor"
    _write(f"{mon}/config.json", dict(monitor=dict(iterations=10, episodes=50)))
    _write(f"{mon}/a/iterations.jsonl", [
        dict(iteration=0, seconds=30.0, check_seconds=6.0, checked=2),
        dict(iteration=1, seconds=20.0, stop="bound", check_seconds=3.0, checked=2),
    ], lines=True)  # fmt: skip
    _write(f"{mon}/b/iterations.jsonl", [
        dict(iteration=0, seconds=31.0, check_seconds=6.0, checked=2),
        dict(iteration=1, seconds=21.0, check_seconds=3.0, checked=2),
    ], lines=True)  # fmt: skip
    # a run at another physics step, and bench_timestep's JSON
    _write(f"{r}/learn5/config.json", dict(
        preset="paper", backend="mujoco", timestep=0.005, learn_backend="mujoco",
        learn_timestep=0.005, result=dict(seconds=45.0, states=24249),
    ))  # fmt: skip
    _write(f"{r}/timestep.json", dict(preset="paper", rows=[
        dict(timestep=0.005, pipe=dict(seconds=47.6, states=24249),
             learn=dict(episodes=8192, batch_episodes_per_s=[100.0, 400.0])),
    ]))  # fmt: skip
    _write(f"{r}/sweep_verify_9.json", dict(
        states=54268, scenarios=9, per_scenario_batched_first_s=4.0,
        per_scenario_batched_warm_s=None, same_results=None,
    ))  # fmt: skip
    return r


def test_each_row_against_its_target(run):
    rows = {r["row"]: r for r in T.table(run)}
    phys = rows["MJX physics steps/s, scripted stand-up, batch 8192, float32"]
    # target max(3M, 10 × 600K) = 6M against 500K: 12× short
    assert phys["target"] == 6e6 and not phys["met"] and phys["gap"] == 12.0
    assert [k for k in rows if k.startswith("statespace")] == [
        "statespace --preset paper (mujoco)",  # once, though two runs hold it
        "statespace --preset paper (mujoco, 5 ms)",
        "statespace --preset paper at 5 ms (mujoco, bench_timestep)",
    ]
    assert rows["statespace --preset paper (mujoco, 5 ms)"]["met"]
    # two equal batches at 100 and 400 episodes/s: 2 / (1/100 + 1/400) = 160
    bench = rows["learn --preset paper at 5 ms (mujoco, bench_timestep, per batch)"]
    assert bench["today"] == pytest.approx(160.0) and bench["episodes"] == 8192
    assert rows["statespace --preset paper at 5 ms (mujoco, bench_timestep)"][
        "today"
    ] == pytest.approx(47.6)
    assert rows["learn --preset paper (mujoco)"]["today"] == 160.0
    pipe = rows["statespace --preset paper (mujoco)"]
    assert pipe["today"] == 90.0 and pipe["gap"] == 1.5 and not pipe["met"]
    learn = rows["learn --preset paper (mjx)"]
    # 4,096 + 2,048 episodes in 4096/40 + 2048/80 = 128 s
    assert learn["episodes"] == 6144 and learn["today"] == pytest.approx(48.0)
    assert learn["projected_100k_s"] == pytest.approx(100_000 / 48.0)
    sweep = rows["sweep, 2 scenarios × 10 iterations × 50 episodes (projected)"]
    # the slower scenario's seconds per iteration: 31 + 21, then 8 more at 26 s
    assert sweep["measured_s"] == 52.0 and sweep["today"] == pytest.approx(260.0)
    assert sweep["met"] and sweep["scenarios_stopped"] == 1
    # (6 + 3) s over 2 + 2 scenario-iterations checked
    check = rows["check + repair per scenario-iteration, in the sweep (4 "
                 "scenario-iterations, first included)"]  # fmt: skip
    assert check["today"] == pytest.approx(2.25) and check["gap"] == 2.25
    verify = rows["check + repair per scenario-iteration, 54268 states, 9 scenarios "
                  "batched"]  # fmt: skip
    assert verify["today"] == 4.0 and not verify["warm"] and verify["gap"] == 4.0
    # the markdown names each row's run directory: the run and its peer apart
    md = T.markdown(T.table(run)).splitlines()
    assert md[0].endswith("| gap | from |")
    assert "| learn --preset paper (mujoco) | 160 episodes/s |" in "\n".join(md)
    assert [ln.rsplit("|", 2)[1].strip() for ln in md if "(mjx)" in ln] == ["learn"]
    assert any(ln.startswith("| learn --preset paper (mujoco) ") and
               ln.endswith("| learn_c |") for ln in md)  # fmt: skip


def test_missing_files_read_not_measured_and_the_cli_writes_json(run, tmp_path):
    os.remove(f"{run}/sweep_verify_9.json")
    _write(f"{run}/sweep_verify_27.json", dict(states=54268, scenarios=27))
    out = str(tmp_path / "table.json")
    assert T.main([run, "--out", out]) == 0
    rows = json.load(open(out))["rows"]
    v = [r for r in rows if r["row"].endswith("scenarios batched")]
    assert len(v) == 1 and v[0]["today"] is None and v[0]["note"] == "not measured"
    assert "not measured" in T.markdown(rows)


def test_a_missing_directory_is_one_line_and_exit_2(tmp_path, capsys):
    assert T.main([str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is not a directory" in err[0]


def test_paper_results_copies_the_small_files_and_says_how_far_the_run_got(
    run, tmp_path, capsys
):
    from benchmarks import paper_results as R

    mon = f"{run}/sweep/monitor"
    _write(f"{mon}/config.json", dict(
        monitor=dict(iterations=10, episodes=50), device="MuJoCo C, 16 threads",
        backend="mujoco", versions=dict(jax="0.11.2"),
        scenarios=[dict(iterations=None), dict(iterations=20)],
    ))  # fmt: skip
    with open(f"{mon}/summary.md", "w") as f:
        f.write("| case | verdict |\n|---|---|\n| none | **unaffected** |\n")
    out = str(tmp_path / "paper")
    assert R.main([run, "--out", out, "--command", "bash x", "--date", "D"]) == 0
    text = open(f"{out}/README.md").read()
    # a: 2 rows, stopped; b: 2 of 20 rows: 4 of 30 planned scenario-iterations
    assert "(partial)" in text and "4 of at most 30 scenario-iterations" in text
    assert "1 scenarios stopped" in text and "| none | **unaffected** |" in text
    # learning: 6,144 episodes in 4096/40 + 2048/80 = 128 s; last batch 512 goal
    # of 2,048
    assert "6,144 episodes in 2 batches, 48.0 episodes/s on mjx (cuda:0)" in text
    assert "goal rate of the last batch 0.250" in text
    assert "Pipe: 54,268 states from 101,920 rollouts in 90.0 s" in text
    assert "Physics step" not in text and "provenance" not in text  # 2 ms, no note
    # a run at 5 ms says so, and a --note is its own paragraph
    cfg = json.load(open(f"{run}/learn/config.json")) | dict(learn_timestep=0.005)
    _write(f"{run}/learn/config.json", cfg)
    assert R.main([run, "--out", out, "--command", "c", "--date", "D",
                   "--note", "Learned elsewhere (provenance)."]) == 0  # fmt: skip
    text = open(f"{out}/README.md").read()
    assert "Physics step 5 ms (`--timestep`" in text
    assert "\n\nLearned elsewhere (provenance).\n\n" in text
    assert sorted(os.listdir(f"{out}/scenarios")) == ["a", "b"]
    assert os.listdir(f"{out}/scenarios/a") == ["iterations.jsonl"]
    assert os.path.exists(f"{out}/learn/metrics.jsonl")
    # a run without a sweep: one line, exit 2, nothing written
    os.remove(f"{mon}/summary.md")
    assert R.main([run, "--out", str(tmp_path / "p2"), "--command", "c",
                   "--date", "D"]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "summary.md is missing" in err[0]
    assert not os.path.exists(tmp_path / "p2")
