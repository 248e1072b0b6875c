"""The command line as users meet it: real output, and one clear line with exit
status 2 (no traceback) for bad input."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import TINY_PIPE

from mjx_standup.sim.scripted import SCRIPTED

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXAMPLES = os.path.join(ROOT, "examples")


def cli(*args, env=None):
    return subprocess.run(
        [sys.executable, "-m", "mjx_standup.cli", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, **(env or {})},
        timeout=600,
    )


def assert_one_line_error(proc, *words):
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mjx-standup: error:"), lines
    assert "Traceback" not in proc.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])


def test_check_json_matches_storm():
    stormpy = pytest.importorskip("stormpy")
    tra, lab = (os.path.join(EXAMPLES, f"pipe300.{e}") for e in ("tra", "lab"))
    proc = cli("check", tra, lab, "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["init"] == 0 and out["bound"] <= 1e-6
    model = stormpy.build_model_from_explicit(tra, lab)
    for label in ("fallen", "collided", "far", "goal"):
        prop = stormpy.parse_properties(f'P=? [F "{label}"]')[0]
        theirs = stormpy.model_checking(model, prop).get_value(model.initial_states[0])
        assert abs(out["reach"][label] - theirs) <= out["bound"] + 1e-6, label
    prop = stormpy.parse_properties('P=? [F ("fallen" | "collided" | "far")]')[0]
    theirs = stormpy.model_checking(model, prop).get_value(model.initial_states[0])
    assert abs(out["total"] - theirs) <= out["bound"] + 1e-6


def test_check_refuses_an_mdp_file_with_one_line(tmp_path):
    bad = tmp_path / "m.tra"
    bad.write_text("mdp\n0 0 1 1.0\n1 0 1 1.0\n")
    lab = os.path.join(EXAMPLES, "pipe300.lab")
    assert_one_line_error(cli("check", str(bad), lab), "m.tra:1", "not a DTMC")


def test_check_names_a_missing_file():
    assert_one_line_error(cli("check", "no/such.tra", "no/such.lab"), "no/such.tra")


@pytest.mark.parametrize("good", [True, False], ids=["answer", "missing-file"])
def test_a_one_shot_check_never_imports_jax(good):
    """`check` runs on the host: neither its answer nor its one-line error loads
    JAX or the simulator (the error classes are only compared where loaded)."""
    tra, lab = (os.path.join(EXAMPLES, f"pipe300.{e}") for e in ("tra", "lab"))
    files = [tra, lab] if good else ["no/such.tra", "no/such.lab"]
    code = (
        "import sys; from mjx_standup.cli.app import main; "
        f"rc = main(['check', *{files!r}]); "
        "print(rc, sorted(m for m in ('jax', 'mujoco') if m in sys.modules))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT
    )
    assert proc.stdout.strip().splitlines()[-1] == ("0 []" if good else "2 []")
    assert good or "no/such.tra" in proc.stderr


def test_user_errors_are_named_by_the_modules_that_define_them():
    """The one-line rule finds an error class only where its module is loaded,
    so each must be listed under the module that defines it (a re-export's
    module may be absent while the error's own is loaded)."""
    import importlib

    from mjx_standup.cli.app import USER_ERRORS

    for module, name in USER_ERRORS:
        cls = getattr(importlib.import_module(module), name)
        assert cls.__module__ == module and issubclass(cls, Exception), name


def test_deterministic_adds_xlas_flag_once_and_keeps_the_others():
    from mjx_standup.cli.app import DETERMINISTIC_FLAG, build_parser, deterministic_xla

    env = {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    deterministic_xla(env)
    deterministic_xla(env)
    assert env["XLA_FLAGS"].split() == [
        "--xla_force_host_platform_device_count=2",
        DETERMINISTIC_FLAG,
    ]
    empty: dict = {}
    deterministic_xla(empty)
    assert empty == {"XLA_FLAGS": DETERMINISTIC_FLAG}
    import jax

    jax.devices()  # this process's backends have started: too late for the flag
    before = os.environ.get("XLA_FLAGS")
    with pytest.raises(RuntimeError, match="before JAX starts"):
        deterministic_xla()
    assert os.environ.get("XLA_FLAGS") == before
    args = build_parser().parse_args(["--deterministic", "check", "m.drn"])
    assert (
        args.deterministic
        and not build_parser().parse_args(["check", "m.drn"]).deterministic
    )
    # The flag is one this XLA knows (an unknown one aborts the process), and
    # the flags already set still hold: two host devices.
    code = (
        "from mjx_standup.cli.app import deterministic_xla; deterministic_xla(); "
        "import os, jax; print(jax.device_count(), os.environ['XLA_FLAGS'])"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2"},
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split() == [
        "2",
        "--xla_force_host_platform_device_count=2",
        DETERMINISTIC_FLAG,
    ]


def test_scripted_stands_up_alone_in_mjx_in_float32():
    """One robot on MJX in float32 (the suite's other MJX runs are float64)."""
    proc = cli("--dtype", "float32", "scripted", "--backend", "mjx", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["outcome"] == "goal" and out["steps"] == len(SCRIPTED)


def test_scripted_json_on_mujoco_reaches_the_goal():
    proc = cli("scripted", "--backend", "mujoco", "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["outcome"] == "goal" and out["steps"] == len(SCRIPTED)
    assert out["actions"] == list(SCRIPTED)
    assert len(out["com_height"]) == len(SCRIPTED)
    # Standing: the centre of mass ends well above where it started, supine.
    assert out["com_height"][-1] > 0.15 > out["com_height"][0]


def test_scripted_render_writes_a_filmstrip(tmp_path):
    from mjx_standup.sim.playback import offscreen_gl_missing

    missing = offscreen_gl_missing()
    if missing and os.environ.get("CI") != "true":  # CI installs libosmesa6
        pytest.skip(f"no offscreen GL here ({missing})")
    png = tmp_path / "strip.png"
    proc = cli(
        "scripted", "--backend", "mujoco", "--actions", "475,475", "--render", str(png)
    )
    assert proc.returncode == 0, proc.stderr
    import matplotlib.image as mpimg

    img = mpimg.imread(png)
    # Start state plus one frame per step, side by side, 240 x 200 each.
    assert img.shape[:2] == (200, 3 * 240)
    frames = np.split(img[..., :3], 3, axis=1)
    # The robot moved: consecutive frames differ, and none is a blank image.
    assert all(f.std() > 0.01 for f in frames)
    assert np.abs(frames[0] - frames[2]).mean() > 1e-3


@pytest.mark.parametrize(
    "args, words",
    [
        (["--fault", "actuator:left_elbw"], ["left_elbw"]),
        (["--fault", "sideways:left_knee"], ["sideways"]),
        (["--actions", "475,800"], ["800"]),
        (["--actions", "abc"], ["abc"]),
        (["--noise", "-1"], ["--noise"]),
    ],
)
def test_scripted_bad_input_is_one_line(args, words):
    proc = cli("scripted", "--backend", "mujoco", *args)
    assert_one_line_error(proc, *words)


def test_statespace_writes_a_run_and_never_overwrites_it(tmp_path):
    # The session pipe's shape (conftest.TINY_PIPE): its compiled programs are in
    # the session's JAX cache, whichever process compiled them first.
    run = tmp_path / "run"
    acts = ",".join(str(a) for a in TINY_PIPE["actions"])
    proc = cli(
        "statespace",
        "--out",
        str(run),
        "--prefixes",
        str(TINY_PIPE["prefixes"]),
        "--actions",
        acts,
        "--repetitions",
        "1",
        "--json",
    )
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    config = json.loads((run / "config.json").read_text())
    assert config["pipe"]["repetitions"] == 1 and config["pipe"]["seed"] == 0
    assert config["pipe"]["prefixes"] == TINY_PIPE["prefixes"]
    assert tuple(config["pipe"]["actions"]) == TINY_PIPE["actions"]
    assert out["samples"] == TINY_PIPE["prefixes"] * len(TINY_PIPE["actions"])
    assert config["result"] == out
    with np.load(run / "states.npz", allow_pickle=False) as z:
        assert z["vectors"].shape == (out["states"], 25)
        assert z["special"].tolist() == list(range(out["states"] - 4, out["states"]))
    before = (run / "states.npz").read_bytes()
    again = cli("statespace", "--out", str(run))
    assert_one_line_error(again, "exists", "--force")
    assert (run / "states.npz").read_bytes() == before


@pytest.mark.parametrize(
    "args,words",
    [
        (["--actions", "475,x"], ["--actions", "475,x"]),
        (["--actions", "475,999"], ["0..728"]),
        (["--prefixes", "0"], ["prefixes", f"1..{len(SCRIPTED)}"]),
    ],
)
def test_statespace_bad_options_are_one_line(tmp_path, args, words):
    proc = cli("statespace", "--out", str(tmp_path / "r"), *args)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "error:" in lines[0] and "Traceback" not in lines[0]
    assert all(w in lines[0] for w in words), lines[0]
    assert not (tmp_path / "r").exists()


def test_repair_writes_a_policy_csv_that_reads_back(tmp_path):
    mdp, lab = (os.path.join(EXAMPLES, f) for f in ("pipe300_mdp.tra", "pipe300.lab"))
    policy = os.path.join(EXAMPLES, "pipe300_policy.csv")
    out = tmp_path / "repaired.csv"
    first = cli("repair", mdp, lab, "--policy", policy, "--out", str(out), "--json")
    assert first.returncode == 0, first.stderr
    res = json.loads(first.stdout)
    assert res["after"] < res["before"] and res["policy"] == str(out)
    rows = out.read_text().splitlines()
    assert rows[0] == "state,choice,probability"
    probs = np.array([float(r.split(",")[2]) for r in rows[1:]])
    assert np.all((probs >= 0) & (probs <= 1))
    # Starting from the repaired policy, x(init) starts where the repair ended.
    again = cli("repair", mdp, lab, "--policy", str(out), "--json")
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout)["before"] == pytest.approx(res["after"], abs=1e-8)


def test_repair_optimal_says_how_far_above_the_optimum_delta_stopped():
    """The δ schedule on pipe300 stops at 0.0014285; some policy reaches 0 (total
    repair gets to 2.5e-6): the line says by how much, and why."""
    mdp, lab = (os.path.join(EXAMPLES, f) for f in ("pipe300_mdp.tra", "pipe300.lab"))
    policy = os.path.join(EXAMPLES, "pipe300_policy.csv")
    proc = cli("repair", mdp, lab, "--policy", policy, "--optimal")
    assert proc.returncode == 0, proc.stderr
    lines = proc.stdout.splitlines()
    assert "0.362477 -> 0.0014285 after 161 sweeps" in lines[0]
    assert lines[1] == (
        "best any policy can do on this model: P(fail) = 0; "
        "the repaired σ is 0.00143 above it"
    )
    assert "--mode total moves the rest too" in lines[2]


def test_compile_cache_goes_to_the_user_cache_unless_told(monkeypatch, tmp_path):
    import jax

    from mjx_standup.cli import app as C

    before = jax.config.jax_compilation_cache_dir
    try:
        monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
        monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
        monkeypatch.setenv("MJX_STANDUP_COMPILE_CACHE", "off")
        C._compile_cache()
        assert jax.config.jax_compilation_cache_dir == before
        monkeypatch.delenv("MJX_STANDUP_COMPILE_CACHE")
        C._compile_cache()
        assert jax.config.jax_compilation_cache_dir == str(
            tmp_path / "mjx-standup" / "jax"
        )
    finally:
        jax.config.update("jax_compilation_cache_dir", before)


def test_the_learning_progress_line_names_a_hybrid_batchs_halves(capsys):
    from mjx_standup.cli.learn import learn_progress

    line = dict(
        outcomes=dict(goal=3, fallen=1, cap=0), episodes=8, mean_return=12.34,
        episodes_per_s=5.0,
    )  # fmt: skip
    learn_progress(1, 2, line)
    alone = capsys.readouterr().err
    assert "goal 3 fallen 1  return 12.3  5.0 ep/s" in alone and "MJX" not in alone
    split = dict(mjx_robots=4, mujoco_robots=4, mjx_s=7.46, mujoco_s=6.72)
    learn_progress(2, 2, dict(line, split=split))
    both = capsys.readouterr().err
    assert both.endswith("5.0 ep/s  MJX 7.5 s | C 6.7 s   \n")
    tail = dict(split, tail_robots=12, tail_s=0.41)  # --mjx-tail: the MJX half's
    learn_progress(2, 2, dict(line, split=tail))  # last robots on C, after it
    assert capsys.readouterr().err.endswith(
        "5.0 ep/s  MJX 7.5 s + 12 on C 0.4 s | C 6.7 s   \n"
    )
    one_side = dict(split, mujoco_robots=0)  # share 1: no halves to compare
    learn_progress(2, 2, dict(line, split=one_side))
    assert "MJX" not in capsys.readouterr().err
    learn_progress(2, 2, dict(line, longest=30))  # the batch's longest episode
    assert "return 12.3  longest 30  5.0 ep/s" in capsys.readouterr().err
