"""`mjx-standup monitor`, `sweep`, `demo` and `plot`: runtime monitoring for users.

`monitor` runs one fault scenario on a learned run; `sweep` runs faults × repair
schedules × seeds × episodes-per-iteration as one batch (learning first, from a
preset, unless --run names a learned run); `demo` is the whole pipeline on its
preset, from nothing to a summary table; `plot` redraws a run's figures and
summary from its files. The work is `pipeline.*`; monitor/store.py lists the files.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time

from mjx_standup.cli.args import (
    PRESET_NAMES,
    UserError,
    count,
    nonnegative,
    probability,
    seed,
    unit,
)
from mjx_standup.cli.learn import learn_progress, pipe_progress
from mjx_standup.cli.verify import optimal_line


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

    def clear(self) -> None:
        print("\r" + " " * self.width + "\r", end="", file=sys.stderr)
        self.width = 0

    def row(self, it, sc, row, reason) -> None:
        self.clear()
        mix = " ".join(
            f"{k} {getattr(row, k)}"
            for k in ("goal", "fallen", "collided", "far", "cap", "reset")
            if getattr(row, k)
        )
        stop = f"  -> stop: {reason}" if reason else ""
        name = f"{sc.fault} [{sc.schedule}, seed {sc.seed}]"
        print(
            f"  iteration {it + 1}/{self.iterations}  {name:<44} {mix:<28} "
            f"total {row.total:.3g} -> af {row.total_af:.3g}{stop}",
            file=sys.stderr,
            flush=True,
        )


def _config(base, args):
    """`base` (a MonitorConfig) with the options given on the command line."""
    values = {}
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
    if getattr(args, "rescale", None) is not None:
        values["rescale"] = args.rescale
    if getattr(args, "strict_repair", False):
        values["repair_ties"] = False
    cfg = dataclasses.replace(base, **values)
    cfg.validate()
    return cfg


def _check_fault(name: str) -> None:
    """A fault name must parse before anything is learned or written."""
    from mjx_standup.monitor import catalogue

    # top<k> is resolved later, on the learned policy: any MAX_TOP ids do here.
    catalogue.resolve(name, top=list(range(catalogue.MAX_TOP)))


def _monitor(run, out, scenarios, cfg, resume, force=False, verify_batch=None):
    from mjx_standup import pipeline

    ui = _Status(cfg.iterations)
    result = pipeline.monitor(
        run, out, scenarios, cfg, resume=resume, progress=ui.row, status=ui.status,
        force=force, verify_batch=verify_batch,
    )  # fmt: skip
    ui.clear()
    return result


def _learned(run: str, preset) -> None:
    from mjx_standup import pipeline

    made, summary = pipeline.learned_run(
        run,
        preset,
        progress=pipe_progress(preset.pipe.prefixes),
        learn_progress=learn_progress,
        announce=lambda text: print(text, file=sys.stderr),
    )
    if made is not None:
        print(
            f"pipe: {made['samples']} rollouts -> {made['states']} states "
            f"({made['seconds']:.1f} s)"
        )
    n = max(summary["episodes"], 1)
    mix = ", ".join(
        f"{k} {100 * v / n:.1f} %" for k, v in summary["outcomes"].items() if v
    )
    print(f"learning: {summary['episodes']} episodes ({mix})")


def _varied(todo, vary: list[str], cfg) -> list:
    """Every scenario once per combination of the `--vary NAME=V1,V2` values."""
    import dataclasses as dc
    import itertools

    from mjx_standup.monitor.config import MonitorParams

    if not vary:
        return todo
    types = {f.name: f.type for f in dc.fields(MonitorParams)}
    axes = []
    for item in vary:
        name, _, values = item.partition("=")
        if name not in types or not values:
            raise UserError(
                f"--vary {item!r}: use NAME=V1,V2 with NAME one of "
                f"{', '.join(sorted(types))}"
            )
        default = getattr(cfg, name)
        try:
            if isinstance(default, bool):
                parsed = [{"true": True, "false": False}[v.lower()] for v in
                          values.split(",")]  # fmt: skip
            elif isinstance(default, str):
                parsed = values.split(",")
            else:
                parsed = [float(v) for v in values.split(",")]
        except (KeyError, ValueError):
            raise UserError(f"--vary {item!r}: bad value for {name}") from None
        axes.append([(name, v) for v in parsed])
    out = [
        dc.replace(sc, params=tuple(combo))
        for sc in todo
        for combo in itertools.product(*axes)
    ]
    for sc in out:
        sc.config(cfg)  # every combination must be a valid setting
    return out


def cmd_monitor(args) -> int:
    from mjx_standup.monitor import MonitorConfig, Scenario, parse_schedule

    parse_schedule(args.schedule)
    cfg = _config(MonitorConfig(episodes=args.episodes), args)
    if not os.path.isdir(args.run):
        raise UserError(f"--run {args.run}: no such run directory")
    sc = Scenario(args.fault, args.schedule, args.seed)
    _check_fault(sc.fault)
    out = args.out or os.path.join(args.run, "monitor", sc.slug)
    result = _monitor(args.run, out, [sc], cfg, args.resume, args.force)
    r = result[sc.slug]
    print(
        f"{sc.fault} ({r['spec']}): {len(r['rows'])} iterations, stop: {r['reason']}\n"
        f"written: {r['dir']}/iterations.csv, iterations.jsonl, outcomes.png, "
        f"probabilities.png; {out}/summary.md"
    )
    return 0


def cmd_sweep(args) -> int:
    from mjx_standup import presets
    from mjx_standup.monitor import parse_schedule, scenarios

    preset = presets.get(args.preset)
    faults = args.faults or preset.faults
    schedules = args.deltas or list(preset.schedules)
    for s in schedules:
        parse_schedule(s)
    cfg = _config(preset.monitor, args)
    for f in faults:
        _check_fault(f)
    seeds = args.seeds or preset.seeds
    if args.episodes or args.iterations:  # the sizes asked for, for every case
        episodes = args.episodes or [None]
        todo = scenarios(faults, schedules, seeds, episodes)
    else:  # each case at the preset's size for it
        episodes = [None]
        todo = preset.scenarios(faults, schedules, seeds)
    todo = _varied(todo, args.vary or [], cfg)  # all checked before learning
    run = args.run
    if run is None:
        run = os.path.join(args.out, "learn")
        print(f"learning first ({args.preset} preset) in {run}", file=sys.stderr)
        _learned(run, preset)
    elif not os.path.isdir(run):
        raise UserError(f"--run {run}: no such run directory")
    out = os.path.join(args.out, "monitor")
    print(
        f"sweep: {len(todo)} scenarios ({len(faults)} faults x "
        f"{len(schedules)} schedules x {seeds} seeds x {len(episodes)} episode "
        f"counts), up to {max(s.iterations or cfg.iterations for s in todo)} "
        "iterations",
        file=sys.stderr,
    )
    t0 = time.perf_counter()
    batch = {"auto": None, "on": True, "off": False}[args.verify_batch]
    _monitor(run, out, todo, cfg, args.resume, args.force, batch)
    with open(os.path.join(out, "summary.md")) as f:
        print(f.read())
    print(f"sweep done in {time.perf_counter() - t0:.0f} s; results in {out}")
    return 0


def cmd_demo(args) -> int:
    """The whole pipeline on a preset, from nothing (see the README)."""
    from mjx_standup import pipeline, presets
    from mjx_standup.cli.sim import print_steps, scripted_steps

    preset = presets.get(args.preset)
    out = args.out
    if os.path.exists(out) and not os.path.isdir(out):
        raise UserError(f"--out {out} is not a directory")
    os.makedirs(out, exist_ok=True)
    t0 = time.perf_counter()
    print("== 1/5 the scripted stand-up (MuJoCo C)", file=sys.stderr)
    from mjx_standup.sim.scripted import SCRIPTED

    ts = time.perf_counter()
    steps, _, _ = scripted_steps("mujoco", list(SCRIPTED), "none", 0.0, 1.0, 0)
    print_steps(steps, "mujoco", "none", time.perf_counter() - ts)
    print(
        f"\n== 2/5 pipe state space and Q-learning ({args.preset} presets)",
        file=sys.stderr,
    )
    run = os.path.join(out, "learn")
    _learned(run, preset)
    print("\n== 3/5 check and repair of the learned policy", file=sys.stderr)
    lm, res, path = pipeline.repair(run, mode="total")
    unsafe = "fallen|collided|far"
    print(
        f"{run}: {lm.model.n_states} states, {lm.model.n_choices} state-action "
        f"choices (σ from Q, τ = {lm.tau:g})\n"
        f"P(F {unsafe}) from init: {res.before:.6g} -> {res.after:.6g} "
        f"after {res.sweeps} sweeps ({res.reason}; λ = 0.001 "
        f"{'reached' if res.bound_reached else 'not reached'}), {res.seconds:.3f} s\n"
        f"repaired policy written to {path}"
    )
    from mjx_standup.verify.repair import optimal_bound

    best = optimal_bound(lm.model, unsafe=unsafe.split("|"))
    print(optimal_line(best.failure, res.after, best.bound))
    print("\n== 4/5 runtime monitoring under faults", file=sys.stderr)
    cfg = preset.monitor
    todo = preset.scenarios()
    mon = os.path.join(out, "monitor")
    _monitor_on(run, mon, todo, cfg)
    with open(os.path.join(mon, "summary.md")) as f:
        print(f.read())
    print(
        "\n== 5/5 learning again on a faulty robot (beyond the paper: its "
        "future-work outer loop)",
        file=sys.stderr,
    )
    again = _relearn(out, preset, mon)
    print(
        f"demo done in {time.perf_counter() - t0:.0f} s. Results in {mon}: "
        "summary.md, and per scenario iterations.csv, outcomes.png, "
        f"probabilities.png{f'; {again}' if again else ''}"
    )
    return 0


def _monitor_on(run: str, mon: str, scenarios, cfg) -> None:
    """The demo's monitoring of `run` into `mon`, going on from a checkpoint an
    interrupted demo left there."""
    resume = os.path.exists(os.path.join(mon, "checkpoint.npz"))
    _monitor(run, mon, scenarios, cfg, resume)


def _relearn(out: str, preset, mon: str) -> str | None:
    """The demo's last step: the first case that failed for want of knowledge
    (catalogue.relearn_case) gets a pipe and learning of its own on the faulty
    robot (OUT/relearn), then the same monitoring there; prints both outcomes.
    Returns the monitoring directory, or None where no case needs it."""
    import json

    from mjx_standup.monitor import catalogue

    with open(os.path.join(mon, "summary.json")) as f:
        case = catalogue.relearn_case(json.load(f))
    if case is None:
        print("no case failed for want of knowledge: nothing to learn again")
        return None
    spec = case["spec"]
    name = case["fault"] if case["fault"] == spec else f"{case['fault']} ({spec})"
    print(
        f"{name} ended {case['verdict']} although the scripted stand-up stands "
        "under it: its own pipe and learning on the faulty robot"
    )
    faulty = dataclasses.replace(
        preset,
        pipe=dataclasses.replace(preset.pipe, fault=spec),
        learn=dataclasses.replace(preset.learn, fault=spec),
    )
    run = os.path.join(out, "relearn")
    _learned(run, faulty)
    again = os.path.join(run, "monitor")
    _monitor_on(run, again, faulty.scenarios(faults=[spec]), preset.monitor)
    with open(os.path.join(again, "summary.json")) as f:
        (row,) = json.load(f)
    print(
        f"{spec}: on the healthy robot's run {case['first']} first, {case['last']} "
        f"last ({case['verdict']}); on the faulty robot's own run {row['first']} "
        f"first, {row['last']} last ({row['verdict']}), P(F fallen|collided|far) "
        f"{row['total_first']:.3g} -> {row['total_af_last']:.3g}"
    )
    return again


def cmd_plot(args) -> int:
    from mjx_standup.monitor.report import plot_run

    d = args.dir
    if os.path.isdir(os.path.join(d, "monitor")) and not os.path.exists(
        os.path.join(d, "config.json")
    ):
        d = os.path.join(d, "monitor")
    written = plot_run(d)
    print("written:\n  " + "\n  ".join(written))
    return 0


def _protocol_options(p) -> None:
    p.add_argument(
        "--rescale",
        choices=["load", "iteration"],
        help="rescale (s, a) counts above K once as they are loaded (default, the "
        "reference) or after every iteration",
    )
    p.add_argument(
        "--strict-repair",
        action="store_true",
        dest="strict_repair",
        help="repair moves mass only from actions strictly worse than a_safe "
        "(the paper: from ties too)",
    )


def add_commands(sub) -> None:
    m = sub.add_parser(
        "monitor", help="runtime monitoring of a learned run under a fault"
    )
    m.add_argument("--run", required=True, help="learned run (statespace + learn)")
    m.add_argument("--fault", required=True, help="e.g. action:579 (see README)")
    m.add_argument("--iterations", type=count(10_000), default=10)
    m.add_argument("--episodes", type=count(), default=50, help="per iteration")
    m.add_argument("--max-steps", type=count(1000), dest="max_steps")
    m.add_argument(
        "--schedule",
        default="total",
        help="repair: total (default), total:<δ>, paper, or δs like 0.2,0.1",
    )
    m.add_argument("--seed", type=seed, default=0)
    m.add_argument("--bound", type=unit, help="λ (default 0.001)")
    m.add_argument("--epsilon", type=probability, help="ε (default 1e-6)")
    m.add_argument("--noise", type=nonnegative, help="initial joint noise, ° (2)")
    m.add_argument("--no-early-stop", action="store_true", dest="no_early_stop")
    _protocol_options(m)
    m.add_argument("--out", help="default RUN/monitor/<scenario>")
    m.add_argument("--resume", action="store_true")
    m.add_argument("--force", action="store_true", help="replace earlier results")
    m.set_defaults(func=cmd_monitor)

    s = sub.add_parser("sweep", help="faults x repair schedules x seeds, one batch")
    s.add_argument("--preset", choices=PRESET_NAMES, default="tiny")
    s.add_argument("--out", required=True, metavar="DIR")
    s.add_argument("--run", help="a learned run (default: learn in DIR/learn)")
    s.add_argument("--faults", nargs="+", help="fault names (default: the preset's)")
    s.add_argument(
        "--deltas", nargs="+", help="repair schedules (default: the preset's)"
    )
    s.add_argument("--seeds", type=count(1000))
    s.add_argument("--episodes", type=count(), nargs="+", help="per iteration")
    s.add_argument("--iterations", type=count(10_000))
    s.add_argument("--max-steps", type=count(1000), dest="max_steps")
    s.add_argument("--noise", type=nonnegative, help="initial joint noise, degrees")
    s.add_argument("--bound", type=unit)
    s.add_argument("--epsilon", type=probability)
    s.add_argument("--no-early-stop", action="store_true", dest="no_early_stop")
    s.add_argument(
        "--vary",
        action="append",
        metavar="NAME=V1,V2",
        help="run every scenario for each value of a monitoring setting, in the "
        "same batch (bound, improve_eps, tau, joint_noise_deg, rescale_k, "
        "precision, rescale, early_stop, repair_ties; repeatable: all "
        "combinations)",
    )
    _protocol_options(s)
    s.add_argument(
        "--verify-batch",
        choices=["auto", "on", "off"],
        default="auto",
        dest="verify_batch",
        help="check and repair every scenario of an iteration in batched device "
        "programs (same results; auto: on a GPU, not on a CPU)",
    )
    s.add_argument("--resume", action="store_true")
    s.add_argument("--force", action="store_true", help="replace earlier results")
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
