"""`mjx-standup check` against Storm, end to end, on PRISM benchmark models.

Each model is one of stormpy's shipped PRISM files with its constants scaled up,
built by stormpy and written as DRN (mjx_standup.verify.explicit.write_drn). Then,
in one run on one machine, for every label of the model (P=? [F label]):
- Storm: a fresh process parses the DRN (`build_model_from_drn`) and checks every
  property (default engine), timed from the start of parsing to the answers;
- ours in-process: `verify.check.check_file` (parse + certified host solve) in a
  fresh process, its imports done before the clock starts, as Storm's process
  imports stormpy first;
- ours end to end: `mjx-standup check FILE.drn --json` as a new process (wall
  time from the start, imports included), and `import stormpy` likewise.
Each side runs --repeat times (default 3), alternating; times are medians. The
answers are compared within our certified bound plus Storm's precision.

    python -m benchmarks.bench_check --scale small --out check.json
    python -m benchmarks.bench_check --scale huge --out check_huge.json  # ~4M states
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np

FILES = os.path.join(
    os.path.dirname(__import__("stormpy").__file__), "examples", "files", "dtmc"
)

# name: (file, constants to set) at each scale.
MODELS = {
    "small": [
        ("brp-64-3", "brp.pm", {"N": 64, "MAX": 3}),
        ("brp-256-5", "brp.pm", {"N": 256, "MAX": 5}),
        ("crowds-5-5", "crowds5_5.pm", {}),
        ("leader-3-5", "leader3_5.pm", {}),
        ("nand-5-2", "nand-5-2.pm", {}),
    ],
    "large": [
        ("brp-2048-16", "brp.pm", {"N": 2048, "MAX": 16}),
        ("nand-20-3", "nand-5-2.pm", {"N": 20, "K": 3}),
    ],
    # About 4M states (the largest row): minutes to build and write.
    "huge": [("brp-8192-35", "brp.pm", {"N": 8192, "MAX": 35})],
}


def build_drn(name, file, constants, directory) -> tuple[str, int, int]:
    import re

    import stormpy

    from mjx_standup.verify.dtmc import Dtmc
    from mjx_standup.verify.explicit import write_drn

    text = open(os.path.join(FILES, file)).read()
    for k, v in constants.items():
        text, n = re.subn(
            rf"const int {k}\s*(=\s*[^;]*)?;", f"const int {k} = {v};", text
        )
        if n != 1:
            raise SystemExit(f"{file}: no constant {k}")
    pm = os.path.join(directory, f"{name}.pm")
    with open(pm, "w") as f:
        f.write(text)
    model = stormpy.build_model(stormpy.parse_prism_program(pm))
    m = model.transition_matrix
    src, dst, prob = [], [], []
    for r in range(m.nr_rows):
        for e in m.get_row(r):
            src.append(r)
            dst.append(e.column)
            prob.append(float(e.value))
    labels = {
        lab: np.asarray(sorted(model.labeling.get_states(lab)), np.int64)
        for lab in model.labeling.get_labels()
        if lab != "deadlock" and len(model.labeling.get_states(lab))
    }
    init = int(labels["init"][0])
    dtmc = Dtmc.from_coo(model.nr_states, src, dst, prob, labels=labels, init=init)
    path = os.path.join(directory, f"{name}.drn")
    write_drn(path, dtmc)
    return path, model.nr_states, model.nr_transitions


STORM_SNIPPET = r"""
import json, sys, time
t0 = time.perf_counter()
import stormpy
t_import = time.perf_counter() - t0
t1 = time.perf_counter()
model = stormpy.build_model_from_drn(sys.argv[1])
labels = [l for l in model.labeling.get_labels() if l not in ("init", "deadlock")]
out = {}
for lab in sorted(labels):
    prop = stormpy.parse_properties(f'P=? [F "{lab}"]')[0]
    res = stormpy.model_checking(model, prop)
    out[lab] = res.get_value(model.initial_states[0])
t_check = time.perf_counter() - t1
print(json.dumps(dict(values=out, import_s=t_import, parse_check_s=t_check,
                      wall_s=time.perf_counter() - t0)))
"""


def _run_snippet(code: str, path: str, who: str) -> tuple[dict, float]:
    """(the JSON line a timing snippet printed, the process's wall seconds)."""
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-c", code, path], capture_output=True, text=True
    )
    wall = time.perf_counter() - t0
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if proc.returncode != 0 or not lines:
        raise SystemExit(f"{who} failed on {path}: {proc.stderr[-400:]}")
    return json.loads(lines[-1]), wall


def run_storm(path):
    out, wall = _run_snippet(STORM_SNIPPET, path, "storm")
    return dict(out, process_wall_s=wall)


def run_ours_cli(path):
    t0 = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "mjx_standup.cli", "check", path, "--json"],
        capture_output=True,
        text=True,
    )
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"check failed on {path}: {proc.stderr[-400:]}")
    return json.loads(proc.stdout), wall


OURS_SNIPPET = r"""
import json, sys, time
# What check_file imports on its first call, imported before the clock starts
# (Storm's parse+check does not count `import stormpy` either).
import mjx_standup.verify.pctl
from mjx_standup.verify.check import check_file
t1 = time.perf_counter()
check_file(sys.argv[1])
print(json.dumps(dict(parse_check_s=time.perf_counter() - t1)))
"""


def run_ours_inprocess(path) -> float:
    """Seconds of parse + check in a fresh process, imports apart, as Storm's is
    timed (a process that had checked other models first would run this one
    warm)."""
    return _run_snippet(OURS_SNIPPET, path, "check")[0]["parse_check_s"]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scale", choices=sorted(MODELS), nargs="+", default=["small"])
    ap.add_argument("--out")
    ap.add_argument(
        "--repeat", type=int, default=3, help="fresh processes per side (median)"
    )
    args = ap.parse_args(argv)
    import stormpy

    from mjx_standup.verify.check import agrees_with_storm

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for scale in args.scale:
            for name, file, consts in MODELS[scale]:
                path, n, e = build_drn(name, file, consts, tmp)
                # Fresh processes, alternating; medians of --repeat of each.
                storms, ips, walls = [], [], []
                for _ in range(args.repeat):
                    storms.append(run_storm(path))
                    ips.append(run_ours_inprocess(path))
                    ours, w = run_ours_cli(path)
                    walls.append(w)
                storm = dict(storms[0])
                for k in ("parse_check_s", "process_wall_s", "import_s"):
                    storm[k] = statistics.median(x[k] for x in storms)
                ip_s, wall = statistics.median(ips), statistics.median(walls)
                agree = all(
                    agrees_with_storm(ours["reach"][k], v, ours["bounds"][k])
                    for k, v in storm["values"].items()
                )
                row = dict(
                    model=name,
                    states=n,
                    transitions=e,
                    storm_parse_check_s=storm["parse_check_s"],
                    storm_wall_s=storm["process_wall_s"],
                    storm_import_s=storm["import_s"],
                    ours_parse_check_s=ip_s,
                    ours_wall_s=wall,
                    ours_check_s=ours["seconds"],
                    speedup_parse_check=storm["parse_check_s"] / ip_s,
                    speedup_wall=storm["process_wall_s"] / wall,
                    bound=ours["bound"],
                    certified=ours["certified"],
                    agree=agree,
                )
                rows.append(row)
                print(json.dumps(row), flush=True)
    info = dict(
        date=time.strftime("%Y-%m-%d"),
        machine=platform.node(),
        cpus=os.cpu_count(),
        stormpy=stormpy.__version__,
        python=platform.python_version(),
        repeat=args.repeat,
        command="python -m benchmarks.bench_check " + " ".join(argv or sys.argv[1:]),
    )
    print(
        f"\n{'model':<14} {'states':>9} {'Storm parse+check':>18} "
        f"{'ours parse+check':>17} {'Storm wall':>11} {'ours wall':>10} agree"
    )
    for r in rows:
        print(
            f"{r['model']:<14} {r['states']:>9,} {r['storm_parse_check_s']:>16.3f} s "
            f"{r['ours_parse_check_s']:>15.3f} s {r['storm_wall_s']:>9.2f} s "
            f"{r['ours_wall_s']:>8.2f} s {r['agree']}"
        )
    if args.out:
        with open(args.out, "w") as f:
            json.dump(dict(info, rows=rows), f, indent=1)


if __name__ == "__main__":
    main()
