"""benchmarks.gpu_resume: a GPU call's run state into one small tar and back, on a
learning run written by the library's own checkpoint code."""

from __future__ import annotations

import json
import os
import tarfile

import numpy as np
import pytest

from benchmarks import gpu_resume as R
from mjx_standup import files
from mjx_standup.learn import counts as M
from mjx_standup.learn import run as learn_run


@pytest.fixture
def runs(tmp_path):
    root = tmp_path / "gpu"
    learn = root / "learn"
    learn.mkdir(parents=True)
    np.savez(learn / "states.npz", vectors=np.arange(40.0).reshape(8, 5))
    (learn / "config.json").write_text(json.dumps(dict(learn=dict(episodes=8))))
    (learn / "metrics.jsonl").write_text('{"batch": 0}\n')
    # Q mostly its initial value, as learning leaves it; a few counted rows.
    q = np.full((300, 730), 0.5, np.float32)
    q[3, 7], q[10, 200] = 2.0, -1.0
    counts = M.add(M.Counts.start(1 << 10), np.array([1, 1, 4]), np.array([7, 7, 2]),
                   np.array([2, 3, 5]), np.ones(3, np.float32))  # fmt: skip
    learn_run._save_checkpoint(str(learn), 1, q, counts, 12)
    mon = root / "sweep" / "monitor"
    (mon / "a").mkdir(parents=True)
    (mon / "config.json").write_text("{}")
    (mon / "a" / "iterations.csv").write_text("iteration\n0\n")
    np.savez(mon / "checkpoint.npz", policies=np.zeros((2, 300, 730), np.float32))
    (root / "jax_cache").mkdir()
    (root / "jax_cache" / "x.npz").write_bytes(b"cache")
    return root, q


def test_pack_and_unpack_restore_what_a_resumed_call_reads(runs, tmp_path):
    root, q = runs
    tar = str(tmp_path / "resume.tar")
    packed, left = R.pack(str(root), tar)
    assert left == [] and packed == [
        "learn/states.npz", "learn/config.json", "learn/checkpoint.npz",
        "learn/metrics.jsonl", "sweep/monitor/checkpoint.npz",
        "sweep/monitor/config.json", "sweep/monitor/a/iterations.csv",
    ]  # fmt: skip
    ckpt = tarfile.open(tar).getmember("learn/checkpoint.npz")
    assert ckpt.size < os.path.getsize(root / "learn" / "checkpoint.npz") / 20
    fresh = tmp_path / "fresh"
    restored, rebuilt = R.unpack(tar, str(fresh))
    assert sorted(restored) == sorted(packed) and rebuilt == ["learn"]
    for name in ("learn/checkpoint.npz", "sweep/monitor/checkpoint.npz"):
        a, b = files.load_npz(root / name), files.load_npz(fresh / name)
        assert a.keys() == b.keys()
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])
    # q.npy and counts.npz as learning wrote them at its checkpoint
    np.testing.assert_array_equal(np.load(fresh / "learn" / "q.npy"), q)
    a = files.load_npz(root / "learn" / "counts.npz")
    b = files.load_npz(fresh / "learn" / "counts.npz")
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert (fresh / "sweep/monitor/a/iterations.csv").read_text() == "iteration\n0\n"


def test_unpack_never_overwrites_and_the_limit_drops_the_least_needed(
    runs, tmp_path, capsys
):
    root, _ = runs
    tar = str(tmp_path / "resume.tar")
    R.pack(str(root), tar)
    warm = tmp_path / "warm"
    (warm / "learn").mkdir(parents=True)
    (warm / "learn" / "metrics.jsonl").write_text("newer\n")
    (warm / "learn" / "q.npy").write_bytes(b"newer")
    restored, rebuilt = R.unpack(tar, str(warm))
    assert "learn/metrics.jsonl" not in restored and rebuilt == []
    assert (warm / "learn" / "metrics.jsonl").read_text() == "newer\n"
    assert (warm / "learn" / "q.npy").read_bytes() == b"newer"
    # room for the pipe only: learning and the sweep are listed as left out
    small = os.path.getsize(root / "learn" / "states.npz") + 4096
    assert R.main(["pack", str(root), tar, "--limit", str(small)]) == 0
    err = capsys.readouterr().err
    assert "left out" in err and "learn/checkpoint.npz" in err
    assert tarfile.open(tar).getnames() == ["learn/states.npz", "learn/config.json"]
    # bad input: one line, exit 2
    assert R.main(["unpack", str(tmp_path / "nope.tar"), str(warm)]) == 2
    assert R.main(["pack", str(tmp_path / "nope"), tar]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 2 and all("gpu_resume: error:" in ln for ln in lines)


def test_unpack_pipe_only_restores_the_pipes_and_nothing_of_learning(runs, tmp_path):
    root, _ = runs
    tar = str(tmp_path / "resume.tar")
    R.pack(str(root), tar)
    fresh = tmp_path / "fresh"
    assert R.main(["unpack", tar, str(fresh), "--pipe-only"]) == 0
    restored = sorted(
        str(p.relative_to(fresh)) for p in fresh.rglob("*") if p.is_file()
    )
    assert restored == ["learn/config.json", "learn/states.npz"]
    a = files.load_npz(root / "learn" / "states.npz")
    np.testing.assert_array_equal(
        a["vectors"], files.load_npz(fresh / "learn" / "states.npz")["vectors"]
    )


def test_no_group_is_started_after_the_time_budget(runs, tmp_path):
    root, _ = runs
    tar = str(tmp_path / "resume.tar")
    packed, left = R.pack(str(root), tar, seconds=0.0)
    # the first group starts at once; none after it
    assert packed == ["learn/states.npz", "learn/config.json"]
    assert "learn/checkpoint.npz" in left and "sweep/monitor/checkpoint.npz" in left
