"""benchmarks.same_run: whether two learning run directories are one run, bit for
bit (what a GPU call reports of two runs of one seed)."""

from __future__ import annotations

import json
import shutil

import numpy as np

from benchmarks import same_run


def _run(path, q, n, outcomes):
    path.mkdir()
    np.save(path / "q.npy", q)
    np.savez(path / "counts.npz", s=np.array([0, 1]), n=np.asarray(n, np.float32))
    lines = [
        json.dumps(dict(batch=i, actions=10 + i, outcomes=dict(goal=g)))
        for i, g in enumerate(outcomes)
    ]
    (path / "metrics.jsonl").write_text("\n".join(lines) + "\n")
    return str(path)


def test_a_copy_is_the_same_run_and_a_last_bit_is_not(tmp_path, capsys):
    q = np.linspace(-1, 1, 12, dtype=np.float32).reshape(3, 4)
    a = _run(tmp_path / "a", q, [2, 3], [5, 6, 7])
    b = str(tmp_path / "b")
    shutil.copytree(a, b)
    nudged = q.copy()
    nudged[1, 2] = np.nextafter(nudged[1, 2], np.float32(2))  # one ulp
    c = _run(tmp_path / "c", nudged, [2, 4], [5, 9, 7])
    out = tmp_path / "r.json"
    assert same_run.main([a, b, c, "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    assert json.loads(capsys.readouterr().out) == report
    same, other = report["others"]
    assert same["q_equal"] and same["counts_equal"] and same["q_max_abs_diff"] == 0
    assert same["first_batch_that_differs"] is None and same["batches"] == [3, 3]
    assert not other["q_equal"] and not other["counts_equal"]
    ulp = float(np.spacing(q[1, 2]))
    assert other["q_max_abs_diff"] == ulp
    assert other["first_batch_that_differs"] == 1


def test_a_shorter_run_differs_where_it_ends(tmp_path):
    q = np.zeros((2, 2), np.float32)
    a = _run(tmp_path / "a", q, [1], [5, 6, 7])
    b = _run(tmp_path / "b", q, [1], [5, 6])
    r = same_run.compare(a, b)
    assert r["q_equal"] and r["first_batch_that_differs"] == 2


def test_missing_files_are_one_line(tmp_path, capsys):
    a = _run(tmp_path / "a", np.zeros((2, 2), np.float32), [1], [1])
    (tmp_path / "b").mkdir()
    assert same_run.main([a, str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no q.npy" in err
    assert same_run.main([a]) == 2
