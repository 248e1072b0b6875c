"""`mjx-standup monitor`, `sweep`, `demo` and `plot`: runtime monitoring for users.

`monitor` runs one fault scenario on a learned run; `sweep` runs faults × repair
schedules × seeds × episodes-per-iteration as one batch (learning first, from a
preset, unless --run names a learned run); `demo` is the main job on its embedded
default, from nothing to a summary table; `plot` redraws a run's figures and
summary from its files. See monitor/loop.py for the files a run writes.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time

# Sweep presets: the monitoring settings, and how to learn when --run is not given.
SWEEP_PRESETS = {
    # A few minutes on the 2-core CPU (the demo's monitoring).
    "tiny": dict(
        monitor=dict(iterations=3, episodes=8, max_steps=16, joint_noise_deg=0.0),
        faults=("none", "action:top1", "actuator:left_elbow"),
        seeds=1,
        statespace="tiny",
        learn="tiny",
    ),
    # The demo's default (MuJoCo C on a CPU): the tiny preset's faults, with more
    # iterations and episodes, on the demo pipe and learning run.
    "demo": dict(
        monitor=dict(iterations=5, episodes=30, max_steps=20, joint_noise_deg=0.0),
        faults=("none", "action:top1", "actuator:left_elbow"),
        seeds=1,
        statespace="demo",
        learn="demo",
    ),
    # The paper's experiments at full scale (for a GPU).
    "paper": dict(
        monitor=dict(iterations=10, episodes=50, max_steps=30, joint_noise_deg=2.0),
        faults=None,  # monitor.catalogue.PAPER_FAULTS
        seeds=3,
        statespace="paper",
        learn="paper",
    ),
}


class _Status:
    """One status line on stderr, rewritten in place, and the per-row lines."""

    def __init__(self, iterations: int):
        self.iterations = iterations
        self.start = time.perf_counter()
        self.width = 0

    def status(self, text: str) -> None:
        line = f"  [{time.perf_counter() - self.start:6.1f} s] {text}"
        pad = max(self.width - len(line), 0)
        print("\r" + line + " " * pad, end="", file=sys.stderr, flush=True)
        self.width = len(line)

    def row(self, it, sc, row, reason) -> None:
        print("\r" + " " * self.width + "\r", end="", file=sys.stderr)
        self.width = 0
        mix = " ".join(
            f"{k} {row[k]}"
            for k in ("goal", "fallen", "collided", "far", "cap", "reset")
            if row[k]
        )
        stop = f"  -> stop: {reason}" if reason else ""
        name = f"{sc.fault} [{sc.schedule}, seed {sc.seed}]"
        print(
            f"  iteration {it + 1}/{self.iterations}  {name:<44} {mix:<28} "
            f"total {row['total']:.3g} -> af {row['total_af']:.3g}{stop}",
            file=sys.stderr,
            flush=True,
        )


def _config(preset: str | None, args) -> dict:
    from mjx_standup.monitor import MonitorConfig

    values = dict(SWEEP_PRESETS[preset]["monitor"]) if preset else {}
    for name in ("iterations", "max_steps"):
        v = getattr(args, name, None)
        if v is not None:
            values[name] = v
    if getattr(args, "noise", None) is not None:
        values["joint_noise_deg"] = args.noise
    if getattr(args, "bound", None) is not None:
        values["bound"] = args.bound
    if getattr(args, "epsilon", None) is not None:
        values["improve_eps"] = args.epsilon
    if getattr(args, "no_early_stop", False):
        values["early_stop"] = False
    return MonitorConfig(**values)


def _run_monitor(run, out, scenarios, cfg, resume) -> dict:
    from mjx_standup.cli import UserError
    from mjx_standup.monitor import MonitorError, monitor

    ui = _Status(cfg.iterations)
    try:
        result = monitor(
            run, out, scenarios, cfg, resume=resume, progress=ui.row, status=ui.status
        )
    except MonitorError as e:
        raise UserError(str(e)) from None
    ui.status("figures and summary")
    from mjx_standup.monitor.report import plot_run

    plot_run(out)
    print("\r" + " " * ui.width + "\r", end="", file=sys.stderr)
    return result


def cmd_monitor(args) -> int:
    from mjx_standup.cli import UserError
    from mjx_standup.monitor import MonitorError, Scenario, parse_schedule

    try:
        parse_schedule(args.schedule)
        cfg = _config(None, args)
        if args.episodes is not None:
            cfg = dataclasses.replace(cfg, episodes=args.episodes)
        cfg.validate()
    except MonitorError as e:
        raise UserError(str(e)) from None
    if not os.path.isdir(args.run):
        raise UserError(f"--run {args.run}: no such run directory")
    sc = Scenario(args.fault, args.schedule, args.seed)
    _check_fault(sc.fault)
    out = args.out or os.path.join(args.run, "monitor", sc.slug)
    result = _run_monitor(args.run, out, [sc], cfg, args.resume)
    r = result[sc.slug]
    print(
        f"{sc.fault} ({r['spec']}): {len(r['rows'])} iterations, stop: {r['reason']}\n"
        f"written: {r['dir']}/iterations.csv, iterations.jsonl, outcomes.png, "
        f"probabilities.png; {out}/summary.md"
    )
    return 0


def _check_fault(name: str) -> None:
    """A fault name must parse before anything is learned or written."""
    from mjx_standup.cli import UserError
    from mjx_standup.monitor import catalogue
    from mjx_standup.monitor.catalogue import resolve
    from mjx_standup.sim.faults import FaultError

    try:
        # top<k> is resolved later, on the learned policy: any MAX_TOP ids do here.
        resolve(name, top=list(range(catalogue.MAX_TOP)))
    except FaultError as e:
        raise UserError(str(e)) from None


def _scenarios(faults, schedules, seeds, episodes):
    from mjx_standup.monitor import Scenario

    return [
        Scenario(f, s, seed, e)
        for f in faults
        for s in schedules
        for seed in range(seeds)
        for e in episodes
    ]


def _learn_stage(directory: str, statespace: str, learn: str) -> None:
    """statespace + learn in `directory`, continuing whatever is already there."""
    from mjx_standup.cli import build_parser

    def call(argv):
        args = build_parser().parse_args(argv)
        args.func(args)

    if not os.path.exists(os.path.join(directory, "states.npz")):
        call(["statespace", "--out", directory, "--preset", statespace])
    argv = ["learn", "--out", directory, "--preset", learn]
    if os.path.exists(os.path.join(directory, "checkpoint.npz")):
        argv.append("--resume")  # continues, or returns at once when finished
    call(argv)


def cmd_sweep(args) -> int:
    from mjx_standup.cli import UserError
    from mjx_standup.monitor import PAPER_FAULTS, MonitorError, parse_schedule

    preset = SWEEP_PRESETS[args.preset]
    faults = args.faults or preset["faults"] or PAPER_FAULTS
    try:
        for s in args.deltas:
            parse_schedule(s)
        cfg = _config(args.preset, args)
        cfg.validate()
    except MonitorError as e:
        raise UserError(str(e)) from None
    for f in faults:
        _check_fault(f)
    seeds = args.seeds or preset["seeds"]
    if seeds < 1:
        raise UserError(f"--seeds must be ≥ 1, got {seeds}")
    episodes = args.episodes or [cfg.episodes]
    if any(e < 1 for e in episodes):
        raise UserError("--episodes must be ≥ 1")
    run = args.run
    if run is None:
        run = os.path.join(args.out, "learn")
        print(f"learning first ({args.preset} preset) in {run}", file=sys.stderr)
        _learn_stage(run, preset["statespace"], preset["learn"])
    elif not os.path.isdir(run):
        raise UserError(f"--run {run}: no such run directory")
    scenarios = _scenarios(faults, args.deltas, seeds, episodes)
    out = os.path.join(args.out, "monitor")
    print(
        f"sweep: {len(scenarios)} scenarios ({len(faults)} faults x "
        f"{len(args.deltas)} schedules x {seeds} seeds x {len(episodes)} episode "
        f"counts), {cfg.iterations} iterations",
        file=sys.stderr,
    )
    t0 = time.perf_counter()
    _run_monitor(run, out, scenarios, cfg, args.resume)
    with open(os.path.join(out, "summary.md")) as f:
        print(f.read())
    print(f"sweep done in {time.perf_counter() - t0:.0f} s; results in {out}")
    return 0


def cmd_demo(args) -> int:
    """The main job on its embedded default, from nothing (see the README)."""
    from mjx_standup.cli import main as cli_main

    out = args.out
    os.makedirs(out, exist_ok=True)
    t0 = time.perf_counter()
    preset = SWEEP_PRESETS[args.preset]
    print("== 1/4 the scripted stand-up (MuJoCo C)", file=sys.stderr)
    if cli_main(["scripted", "--backend", "mujoco"]) not in (0, 1):
        return 2
    print(
        f"\n== 2/4 pipe state space and Q-learning ({args.preset} presets)",
        file=sys.stderr,
    )
    run = os.path.join(out, "learn")
    _learn_stage(run, preset["statespace"], preset["learn"])
    print("\n== 3/4 check and repair of the learned policy", file=sys.stderr)
    cli_main(["repair", run, "--mode", "total"])
    print("\n== 4/4 runtime monitoring under faults", file=sys.stderr)
    from mjx_standup.monitor import MonitorConfig

    cfg = MonitorConfig(**preset["monitor"])
    scenarios = _scenarios(preset["faults"], ["total"], preset["seeds"], [cfg.episodes])
    mon = os.path.join(out, "monitor")
    resume = os.path.exists(os.path.join(mon, "checkpoint.npz"))
    _run_monitor(run, mon, scenarios, cfg, resume)
    with open(os.path.join(mon, "summary.md")) as f:
        print(f.read())
    print(
        f"demo done in {time.perf_counter() - t0:.0f} s. Results in {mon}: "
        "summary.md, and per scenario iterations.csv, outcomes.png, "
        "probabilities.png"
    )
    return 0


def cmd_plot(args) -> int:
    from mjx_standup.cli import UserError
    from mjx_standup.monitor import MonitorError
    from mjx_standup.monitor.report import plot_run

    d = args.dir
    if os.path.isdir(os.path.join(d, "monitor")) and not os.path.exists(
        os.path.join(d, "config.json")
    ):
        d = os.path.join(d, "monitor")
    try:
        written = plot_run(d)
    except MonitorError as e:
        raise UserError(str(e)) from None
    print("written:\n  " + "\n  ".join(written))
    return 0


def add_commands(sub) -> None:
    from mjx_standup.cli import _probability, _unit

    m = sub.add_parser(
        "monitor", help="runtime monitoring of a learned run under a fault"
    )
    m.add_argument("--run", required=True, help="learned run (statespace + learn)")
    m.add_argument("--fault", required=True, help="e.g. action:579 (see README)")
    m.add_argument("--iterations", type=int, default=10)
    m.add_argument("--episodes", type=int, default=50, help="per iteration")
    m.add_argument("--max-steps", type=int, dest="max_steps")
    m.add_argument(
        "--schedule",
        default="total",
        help="repair: total (default), total:<δ>, paper, or δs like 0.2,0.1",
    )
    m.add_argument("--seed", type=int, default=0)
    m.add_argument("--bound", type=_unit, help="λ (default 0.001)")
    m.add_argument("--epsilon", type=_probability, help="ε (default 1e-6)")
    m.add_argument("--noise", type=float, help="initial joint noise, degrees (2)")
    m.add_argument("--no-early-stop", action="store_true", dest="no_early_stop")
    m.add_argument("--out", help="default RUN/monitor/<scenario>")
    m.add_argument("--resume", action="store_true")
    m.set_defaults(func=cmd_monitor)

    s = sub.add_parser("sweep", help="faults x repair schedules x seeds, one batch")
    s.add_argument("--preset", choices=sorted(SWEEP_PRESETS), default="tiny")
    s.add_argument("--out", required=True, metavar="DIR")
    s.add_argument("--run", help="a learned run (default: learn in DIR/learn)")
    s.add_argument("--faults", nargs="+", help="fault names (default: the preset's)")
    s.add_argument("--deltas", nargs="+", default=["total"], help="repair schedules")
    s.add_argument("--seeds", type=int)
    s.add_argument("--episodes", type=int, nargs="+", help="per iteration")
    s.add_argument("--iterations", type=int)
    s.add_argument("--max-steps", type=int, dest="max_steps")
    s.add_argument("--noise", type=float, help="initial joint noise, degrees")
    s.add_argument("--bound", type=_unit)
    s.add_argument("--epsilon", type=_probability)
    s.add_argument("--no-early-stop", action="store_true", dest="no_early_stop")
    s.add_argument("--resume", action="store_true")
    s.set_defaults(func=cmd_sweep)

    d = sub.add_parser("demo", help="the whole pipeline, from nothing")
    d.add_argument("--out", default=os.path.join("runs", "demo"), metavar="DIR")
    d.add_argument(
        "--preset",
        choices=("tiny", "demo"),
        default="demo",
        help="demo (default: minutes on a 2-core CPU) or tiny (under a minute)",
    )
    d.set_defaults(func=cmd_demo)

    p = sub.add_parser("plot", help="redraw the figures and summary of a run")
    p.add_argument("dir", metavar="DIR")
    p.set_defaults(func=cmd_plot)
