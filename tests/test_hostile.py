"""Careless and hostile input, table-driven: corrupted run files and bad option
values each end in exit status 2 with one line `mjx-standup: error: ...` naming the
problem, no traceback, no verdict, every existing file unchanged and no temporary
file left behind."""

import hashlib
import json
import os
import shutil

import numpy as np
import pytest
from conftest import cli_here


@pytest.fixture(scope="module")
def base(learned_run, sim_env, tmp_path_factory):
    """A learning run and a one-iteration monitoring run beside it (MuJoCo C)."""
    from mjx_standup.monitor import MonitorConfig, Scenario, monitor

    root = tmp_path_factory.mktemp("hostile")
    run = root / "run"
    shutil.copytree(learned_run, run)
    monitor(
        str(run),
        str(root / "mon"),
        [Scenario("none")],
        MonitorConfig(iterations=1, episodes=2, max_steps=4),
        env=sim_env,
    )
    (root / "binary.csv").write_bytes(bytes(range(256)))
    (root / "afile").write_text("not a directory\n")
    return root


def _digest(root) -> dict:
    out = {}
    for d, _, names in os.walk(root):
        for n in names:
            p = os.path.join(d, n)
            if os.path.islink(p):
                out[p] = "link:" + os.readlink(p)
            else:
                with open(p, "rb") as f:
                    out[p] = hashlib.md5(f.read()).hexdigest()
    return out


# -- corruptions of a copied tree (root has run/, mon/)


def _npz_edit(path, **changes):
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    for k, v in changes.items():
        if v is None:
            arrays.pop(k)
        else:
            arrays[k] = v(arrays[k]) if callable(v) else v
    np.savez(path, **arrays)


def truncate(name):
    def f(root):
        p = root / name
        p.write_bytes(p.read_bytes()[: os.path.getsize(p) // 2])

    return f


def empty(name):
    return lambda root: (root / name).write_bytes(b"")


def pickled_q(root):
    np.save(root / "run/q.npy", np.array([{"x": 1}], dtype=object), allow_pickle=True)


def q_rows(root):
    q = np.load(root / "run/q.npy")
    np.save(root / "run/q.npy", q[:10])


def q_nan(root):
    q = np.load(root / "run/q.npy")
    q[0, 3] = np.nan
    np.save(root / "run/q.npy", q)


def counts(**changes):
    return lambda root: _npz_edit(root / "run/counts.npz", **changes)


def states(**changes):
    return lambda root: _npz_edit(root / "run/states.npz", **changes)


def checkpoint(**changes):
    return lambda root: _npz_edit(root / "run/checkpoint.npz", **changes)


def neg(x):
    x = x.copy()
    x[0] = -3
    return x


def nan_first(x):
    x = x.astype(np.float64).copy()
    x[0] = np.nan
    return x


def dup_state(v):
    v = v.copy()
    v[1] = v[2]
    return v


def remove(name):
    return lambda root: os.remove(root / name)


def write(name, text):
    return lambda root: (root / name).write_text(text)


def mon_slug(slug):
    def f(root):
        p = root / "mon/config.json"
        meta = json.loads(p.read_text())
        meta["scenarios"][0]["slug"] = slug
        p.write_text(json.dumps(meta))

    return f


def mon_csv(edit):
    def f(root):
        p = root / "mon/none__total__seed0/iterations.csv"
        p.write_text(edit(p.read_text()))

    return f


def dangling(root):
    d = root / "mon2/none__total__seed0"
    d.mkdir(parents=True)
    os.symlink(root / "nowhere.csv", d / "iterations.csv")


def nothing(root):
    pass


def pipe_parts(data: bytes | None = None):
    """RUN/pipe_parts.npz of an interrupted statespace call: `data`, or parts of
    a pipe with other settings."""

    def f(root):
        (root / "pipe").mkdir()
        p = root / "pipe/pipe_parts.npz"
        if data is not None:
            p.write_bytes(data)
        else:
            np.savez(p, key=np.array('{"pipe": "other"}'), seconds=np.array(1.0))

    return f


RUN, MON = "{root}/run", "{root}/mon"
REPAIR = ["repair", RUN]
RESUME = ["learn", "--out", RUN, "--resume"]
PIPE_RESUME = ["statespace", "--out", "{root}/pipe", "--resume", "--prefixes", "2"]
CASES = [
    # (id, corruption, argv, words expected in the one line)
    ("q-truncated", truncate("run/q.npy"), REPAIR, ["q.npy"]),
    ("q-empty", empty("run/q.npy"), REPAIR, ["q.npy"]),
    ("q-pickled", pickled_q, REPAIR, ["q.npy"]),
    ("q-10-rows", q_rows, REPAIR, ["q.npy", "shape"]),
    ("q-nan", q_nan, REPAIR, ["non-finite"]),
    ("counts-truncated", truncate("run/counts.npz"), REPAIR, ["counts.npz"]),
    ("counts-no-n", counts(n=None), REPAIR, ["counts.npz", "lacks"]),
    ("counts-negative-id", counts(s=neg), REPAIR, ["counts.npz", "ids"]),
    ("counts-nan", counts(n=nan_first), REPAIR, ["counts.npz", "finite"]),
    ("states-missing", remove("run/states.npz"), REPAIR, ["states.npz"]),
    ("states-cut", states(vectors=lambda v: v[:-3]), REPAIR, ["states.npz"]),
    ("states-nan-bound", states(lo=nan_first), REPAIR, ["states.npz", "finite"]),
    ("states-duplicate", states(vectors=dup_state), REPAIR, ["same vector"]),
    ("ckpt-negative-batch", checkpoint(batch=np.int64(-5)), RESUME, ["batch"]),
    ("ckpt-batch-past-end", checkpoint(batch=np.int64(99)), RESUME, ["batch"]),
    ("ckpt-truncated", truncate("run/checkpoint.npz"), RESUME, ["checkpoint.npz"]),
    ("ckpt-rows-cut", checkpoint(key_sa=lambda a: a[:-1]), RESUME, ["key_sa", "rows"]),
    ("ckpt-capacity", checkpoint(capacity=np.int64(1 << 40)), RESUME, ["capacity"]),
    ("config-garbage", write("run/config.json", "{oops"), RESUME, ["config.json"]),
    ("pipe-parts-foreign", pipe_parts(), PIPE_RESUME, ["another pipe", "--resume"]),
    ("pipe-parts-garbled", pipe_parts(b"PK\x03oops"), PIPE_RESUME, ["pipe_parts.npz"]),
    ("resume-changed", nothing, RESUME + ["--episodes", "999"], ["episodes"]),
    (
        "learn-over-results",
        remove("run/checkpoint.npz"),
        ["learn", "--out", RUN],
        ["earlier run", "--force"],
    ),
    (
        "monitor-over-results",
        remove("mon/checkpoint.npz"),
        ["monitor", "--run", RUN, "--fault", "none", "--out", MON],
        ["exists", "--force"],
    ),
    ("plot-escaping-slug", mon_slug("../.."), ["plot", MON], ["not a name"]),
    ("plot-absolute-slug", mon_slug("/tmp"), ["plot", MON], ["not a name"]),
    (
        "plot-garbage-csv",
        mon_csv(lambda t: t + "1,x,y\n"),
        ["plot", MON],
        ["iterations.csv"],
    ),
    (
        "plot-missing-columns",
        mon_csv(lambda t: "iteration,goal\n0,1\n"),
        ["plot", MON],
        ["lacks the columns"],
    ),
    (
        "plot-nan",
        mon_csv(lambda t: t.replace(t.splitlines()[1].split(",")[5], "nan", 1)),
        ["plot", MON],
        ["finite"],
    ),
    ("plot-learning-run", nothing, ["plot", RUN], ["not a monitoring run"]),
    (
        "monitor-dangling-link",
        dangling,
        ["monitor", "--run", RUN, "--fault", "none", "--out", "{root}/mon2"],
        ["symbolic link"],
    ),
    ("seed-1e23", nothing, ["learn", "--out", RUN, "--seed", "1e23"], ["--seed"]),
    (
        "episodes-1e12",
        nothing,
        ["learn", "--out", RUN, "--episodes", "1000000000000"],
        ["--episodes"],
    ),
    (
        "noise-inf",
        nothing,
        ["monitor", "--run", RUN, "--fault", "none", "--noise", "inf"],
        ["--noise", "finite"],
    ),
    (
        "noise-nan",
        nothing,
        ["monitor", "--run", RUN, "--fault", "none", "--noise", "nan"],
        ["--noise"],
    ),
    ("friction-inf", nothing, ["scripted", "--friction", "inf"], ["--friction"]),
    ("threads-zero", nothing, ["--threads", "0", "scripted"], ["--threads"]),
    ("tau-negative", nothing, REPAIR + ["--tau", "-5"], ["--tau"]),
    ("tau-nan", nothing, REPAIR + ["--tau", "nan"], ["--tau"]),
    ("seeds-zero", nothing, ["sweep", "--out", RUN, "--seeds", "0"], ["--seeds"]),
    (
        "verify-batch-bogus",
        nothing,
        ["sweep", "--out", RUN, "--verify-batch", "maybe"],
        ["--verify-batch"],
    ),
    ("actions-empty", nothing, ["scripted", "--actions", ""], ["--actions"]),
    (
        "binary-policy",
        nothing,
        [
            "repair",
            "examples/pipe300_mdp.tra",
            "examples/pipe300.lab",
            "--policy",
            "{root}/binary.csv",
        ],
        ["binary.csv"],
    ),
    ("out-is-a-file", nothing, ["statespace", "--out", "{root}/afile"], ["afile"]),
    ("repair-out-is-a-dir", nothing, REPAIR + ["--out", "{root}/run"], ["run"]),
    (
        "monitor-resume-garbage-config",
        write("mon/config.json", "{oops"),
        ["monitor", "--run", RUN, "--fault", "none", "--out", MON, "--resume"],
        ["config.json"],
    ),
    (
        "sweep-vary-unknown",
        nothing,
        ["sweep", "--out", "{root}/sw", "--run", RUN, "--vary", "episodes=2,3"],
        ["--vary"],
    ),
    (
        "unwritable-out",
        nothing,
        ["statespace", "--out", "/proc/mjx-standup-test"],
        ["cannot write"],
    ),
]


@pytest.mark.parametrize(
    "corrupt,argv,words", [c[1:] for c in CASES], ids=[c[0] for c in CASES]
)
def test_bad_input_is_one_line_and_changes_nothing(
    base, tmp_path, monkeypatch, corrupt, argv, words
):
    root = tmp_path / "t"
    shutil.copytree(base, root, symlinks=True)
    corrupt(root)
    before = _digest(root)
    monkeypatch.chdir(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    monkeypatch.setenv("MJX_STANDUP_BACKEND", "mujoco")
    argv = [a.format(root=root) for a in argv]
    r = cli_here(monkeypatch, "--backend", "mujoco", *argv)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2, (r.returncode, lines)
    assert len(lines) == 1 and lines[0].startswith("mjx-standup: error:"), lines
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert "reached" not in r.stdout
    assert _digest(root) == before
    leftovers = [p for p in before if ".tmp" in os.path.basename(p)]
    assert not leftovers
    assert not [n for d, _, ns in os.walk(root) for n in ns if ".tmp" in n], (
        "temporary files left behind"
    )
