"""The `mjx-standup` command line: parses arguments and calls the library.

Every user error (bad file, bad option value, unknown fault or label) ends in one
line on stderr, `mjx-standup: error: ...`, and exit status 2, with no traceback.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
import warnings

import numpy as np


class UserError(Exception):
    """A problem with what the user asked for; printed as one line."""


def _probability(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0 < value < 1:
        raise argparse.ArgumentTypeError(f"must be in (0, 1), got {text}")
    return value


def _unit(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not 0 <= value <= 1:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return value


def _deltas(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a list of numbers: {text!r}") from None
    if not values or any(not 0 < v < 1 for v in values):
        raise argparse.ArgumentTypeError(f"each δ must be in (0, 1): {text!r}")
    return values


# ----------------------------------------------------------------- check


def cmd_check(args) -> int:
    from mjx_standup.verify.explicit import load_dtmc, read_drn
    from mjx_standup.verify.reach import reach

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        if args.model.endswith(".drn"):
            dtmc = read_drn(args.model, normalize=args.normalize)
        else:
            if args.labels is None:
                raise UserError(
                    "a .tra model needs its .lab file: check MODEL.tra MODEL.lab"
                )
            dtmc = load_dtmc(args.model, args.labels, normalize=args.normalize)
    for w in caught:
        print(f"mjx-standup: warning: {w.message}", file=sys.stderr)
    names = [k for k in dtmc.labels if k not in ("init", "deadlock")]
    unsafe = [u for u in args.unsafe.split(",") if u]
    missing = [u for u in unsafe if u not in dtmc.labels]
    if missing:
        known = ", ".join(sorted(dtmc.labels))
        raise UserError(
            f"unsafe label(s) {', '.join(missing)} not in the model ({known})"
        )
    masks = [dtmc.mask(k) for k in names]
    if unsafe:
        masks.append(dtmc.mask(unsafe))
    t0 = time.perf_counter()
    results = reach(dtmc, np.stack(masks), epsilon=args.precision, method=args.method)
    seconds = time.perf_counter() - t0
    reach_out = {k: r.at(dtmc.init) for k, r in zip(names, results)}
    out = {
        "init": dtmc.init,
        "reach": reach_out,
        "total": results[-1].at(dtmc.init) if unsafe else None,
        "unsafe": unsafe,
        "bound": max(r.bound for r in results),
        "certified": all(r.certified for r in results),
        "iterations": int(sum(r.iterations for r in results)),
        "methods": sorted({r.method for r in results}),
        "seconds": seconds,
        "states": dtmc.n_states,
        "transitions": dtmc.n_transitions,
    }
    status = 0
    if args.cross_check:
        from mjx_standup.verify.storm import StormUnavailable, storm_reach

        try:
            storm = {}
            for k, m, r in zip(names + ["total"], masks, results):
                v = float(storm_reach(dtmc, m)[dtmc.init])
                storm[k] = {
                    "value": v,
                    "agrees": abs(v - r.at(dtmc.init))
                    <= r.bound + 2e-6 * max(v, 1e-300) + 1e-12,
                }
        except StormUnavailable as e:
            raise UserError(str(e)) from None
        out["storm"] = storm
        if not all(s["agrees"] for s in storm.values()):
            status = 1
    if args.json:
        print(json.dumps(out))
        return status
    print(
        f"{args.model}: {dtmc.n_states} states, {dtmc.n_transitions} transitions, "
        f"init {dtmc.init}"
    )
    for k, v in reach_out.items():
        line = f"  P(F {k:<10}) = {v:.9g}"
        if args.cross_check:
            line += f"   storm {out['storm'][k]['value']:.9g}"
        print(line)
    if unsafe:
        line = f"  P(F {'|'.join(unsafe)}) = {out['total']:.9g}  (total)"
        if args.cross_check:
            line += f"   storm {out['storm']['total']['value']:.9g}"
        print(line)
    cert = "certified" if out["certified"] else "NOT certified"
    print(
        f"  error ≤ {out['bound']:.2g} ({cert}; {', '.join(out['methods'])}), "
        f"{seconds:.3f} s"
    )
    if status:
        print("mjx-standup: Storm disagrees beyond the bounds", file=sys.stderr)
    return status


# ---------------------------------------------------------------- repair


def _read_policy(path: str, mdp) -> np.ndarray:
    """Per-choice weights from a CSV `state,choice,probability` file."""
    key = {
        (int(s), int(c)): i
        for i, (s, c) in enumerate(zip(mdp.choice_state, mdp.choice_local))
    }
    w = np.zeros(mdp.choice_state.size)
    try:
        with open(path, newline="") as f:
            for lineno, rec in enumerate(csv.reader(f), 1):
                if not rec or rec[0].strip().startswith("#") or rec[0] == "state":
                    continue
                try:
                    s, c, p = int(rec[0]), int(rec[1]), float(rec[2])
                except (ValueError, IndexError):
                    raise UserError(
                        f"{path}:{lineno}: expected 'state,choice,probability'"
                    ) from None
                if (s, c) not in key:
                    raise UserError(f"{path}:{lineno}: state {s} has no choice {c}")
                if not 0 <= p <= 1:
                    raise UserError(f"{path}:{lineno}: probability {p} not in [0, 1]")
                w[key[(s, c)]] = p
    except FileNotFoundError:
        raise UserError(f"{path}: no such file") from None
    sums = np.bincount(mdp.choice_state, weights=w, minlength=mdp.n_states)
    bad = np.flatnonzero(np.abs(sums - 1) > 1e-6)
    if bad.size:
        raise UserError(
            f"{path}: the policy of state {bad[0]} sums to {sums[bad[0]]:.6g}"
        )
    return w


def _run_model(run: str, tau: float):
    """(model, weights, labels, writer) for a learning run directory: σ from q.npy by
    the reference's softmax, the model from counts.npz (verify.build_choice_model);
    the run is read as the monitor reads it (monitor.loop.load_learned)."""
    from mjx_standup.monitor.loop import MonitorError, initial_policy, load_learned
    from mjx_standup.verify.dtmc import build_choice_model

    try:
        learned = load_learned(run)
    except MonitorError as e:
        raise UserError(str(e)) from None
    try:
        policy = initial_policy(learned, tau)
        model, w = build_choice_model(policy, learned.counts, learned.special)
        model.dtmc(w)  # refuses NaNs and rows that do not sum to one
    except ValueError as e:
        raise UserError(f"{run}: {e}") from None

    def write(path, weights):
        tmp = f"{path}.tmp{os.getpid()}.npz"
        np.savez(
            tmp,
            state=model.choice_state,
            action=model.choice_action,
            probability=weights,
        )
        os.replace(tmp, path)

    return model, w, model.labels, write


def cmd_repair(args) -> int:
    from mjx_standup.verify.dtmc import ChoiceModel
    from mjx_standup.verify.explicit import read_lab, read_mdp_tra

    if os.path.isdir(args.model):
        return _repair_run(args)
    if not args.labels:
        raise UserError(f"{args.model}: an MDP .tra needs its .lab file too")
    mdp = read_mdp_tra(args.model, normalize=args.normalize)
    labels = read_lab(args.labels, mdp.n_states)
    init = labels.get("init")
    if init is None or init.size != 1:
        raise UserError(f"{args.labels}: need exactly one 'init' state")
    unsafe = [u for u in args.unsafe.split(",") if u]
    missing = [u for u in unsafe if u not in labels]
    if missing:
        raise UserError(f"unsafe label(s) {', '.join(missing)} not in {args.labels}")
    model = ChoiceModel(
        n_states=mdp.n_states,
        choice_state=mdp.choice_state,
        choice_action=mdp.choice_local,
        entry_choice=mdp.entry_choice,
        entry_next=mdp.entry_next,
        entry_prob=mdp.entry_prob,
        labels=labels,
        init=int(init[0]),
    )
    if args.policy:
        w = _read_policy(args.policy, mdp)
    else:  # uniform over each state's choices
        per = np.bincount(mdp.choice_state, minlength=mdp.n_states)
        w = 1.0 / per[mdp.choice_state]

    def write_csv(weights):
        if not args.out:
            return None
        tmp = f"{args.out}.tmp{os.getpid()}"
        with open(tmp, "w") as f:
            f.write("state,choice,probability\n")
            for s, c, p in zip(mdp.choice_state, mdp.choice_local, weights):
                f.write(f"{s},{c},{float(p)!r}\n")
        os.replace(tmp, args.out)
        return args.out

    optimal = args.optimal and "goal" in labels
    return _repair_and_report(args, model, w, unsafe, {}, None, write_csv, optimal)


def _repair_run(args) -> int:
    model, w, _, write = _run_model(args.model, args.tau)
    unsafe = [u for u in args.unsafe.split(",") if u]
    path = args.out or os.path.join(args.model, "policy_repaired.npz")

    def write_npz(weights):
        write(path, weights)
        return path

    extra = {"run": args.model, "states": model.n_states, "choices": model.n_choices}
    header = (
        f"{args.model}: {model.n_states} states, {model.n_choices} state-action "
        f"choices (σ from Q, τ = {args.tau:g})"
    )
    return _repair_and_report(
        args, model, w, unsafe, extra, header, write_npz, args.optimal
    )


def _repair_and_report(args, model, w, unsafe, extra, header, write, optimal) -> int:
    """Repair, write the policy (`write` returns its path or None), report."""
    from mjx_standup.verify.repair import optimal_bound, repair

    res = repair(
        model,
        w,
        bound=args.bound,
        deltas=args.deltas,
        mode=args.mode,
        improve_eps=args.epsilon,
        unsafe=unsafe,
    )
    out = dict(
        extra,
        before=res.before,
        after=res.after,
        bound=args.bound,
        bound_reached=res.bound_reached,
        reason=res.reason,
        sweeps=res.sweeps,
        trace=res.trace.tolist(),
        seconds=res.seconds,
    )
    if optimal:
        out["optimal_failure"] = optimal_bound(model, unsafe=unsafe).failure
    written = write(res.weights)
    if written:
        out["policy"] = written
    if args.json:
        print(json.dumps(out))
        return 0
    if header:
        print(header)
    print(
        f"P(F {'|'.join(unsafe)}) from init: {res.before:.6g} -> {res.after:.6g} "
        f"after {res.sweeps} sweeps ({res.reason}; λ = {args.bound:g} "
        f"{'reached' if res.bound_reached else 'not reached'}), {res.seconds:.3f} s"
    )
    if "optimal_failure" in out:
        best = out["optimal_failure"]
        print(f"best any policy can do on this model: P(fail) = {best:.6g}")
    if written:
        print(f"repaired policy written to {written}")
    return 0


# ------------------------------------------------------------------ main


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (no usage block): exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="mjx-standup",
        description="Learn, verify and repair a humanoid stand-up (MuJoCo MJX).",
    )
    p.add_argument(
        "--dtype",
        choices=["float64", "float32"],
        default=os.environ.get("MJX_STANDUP_DTYPE", "float64"),
        help="simulator floats (default float64, or $MJX_STANDUP_DTYPE)",
    )
    p.add_argument(
        "--backend",
        choices=["auto", "mjx", "mujoco"],
        default=os.environ.get("MJX_STANDUP_BACKEND", "auto"),
        help="simulator of every command: MJX, MuJoCo C, or auto (MuJoCo C when "
        "JAX runs on a CPU, MJX on an accelerator; default, or $MJX_STANDUP_BACKEND)",
    )
    p.add_argument(
        "--devices",
        type=int,
        metavar="N",
        help="spread robots over the first N devices (default all, or "
        "$MJX_STANDUP_DEVICES)",
    )
    d = p.add_argument_group(
        "several hosts (jax.distributed; run the same command on every host)"
    )
    d.add_argument("--coordinator", metavar="HOST:PORT", help="process 0's address")
    d.add_argument("--processes", type=int, metavar="N", help="processes in all")
    d.add_argument("--process-id", type=int, dest="process_id", metavar="I")
    d.add_argument(
        "--distributed",
        action="store_true",
        help="join with the values JAX finds itself (e.g. under SLURM)",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    c = sub.add_parser("check", help="P(F label) of a DTMC in Storm's explicit format")
    c.add_argument("model", help="MODEL.tra (with MODEL.lab) or MODEL.drn")
    c.add_argument("labels", nargs="?", help="MODEL.lab")
    c.add_argument(
        "--unsafe",
        default="fallen,collided,far",
        help="labels whose union is 'total' (default: %(default)s; '' for none)",
    )
    c.add_argument(
        "--precision",
        type=_probability,
        default=1e-6,
        help="certified absolute error bound (default: %(default)s)",
    )
    c.add_argument(
        "--method", default="auto", choices=["auto", "krylov", "direct", "interval"]
    )
    c.add_argument(
        "--normalize",
        action="store_true",
        help="rescale rows that do not sum to 1 (with a warning)",
    )
    c.add_argument("--cross-check", choices=["storm"], help="compare with Storm")
    c.add_argument("--json", action="store_true", help="print one JSON object")
    c.set_defaults(func=cmd_check)

    r = sub.add_parser(
        "repair", help="greedy repair of a policy: MDP .tra/.lab, or a learning run"
    )
    r.add_argument("model", help="MODEL.tra with the 'mdp' header, or a RUN directory")
    r.add_argument("labels", nargs="?", help="MODEL.lab (not for a RUN)")
    r.add_argument(
        "--tau", type=float, default=10.0, help="softmax temperature of σ from Q (RUN)"
    )
    r.add_argument("--policy", help="CSV state,choice,probability (default: uniform)")
    r.add_argument("--unsafe", default="fallen,collided,far")
    r.add_argument("--bound", type=_unit, default=1e-3, help="λ (default: %(default)s)")
    r.add_argument(
        "--deltas",
        type=_deltas,
        default=(0.2, 0.1, 0.05, 0.01),
        help="δ schedule (default: 0.2,0.1,0.05,0.01)",
    )
    r.add_argument(
        "--epsilon",
        type=_probability,
        default=1e-6,
        help="ε, the least improvement (default: %(default)s)",
    )
    r.add_argument("--mode", choices=["delta", "total"], default="delta")
    r.add_argument(
        "--optimal",
        action="store_true",
        help="also print the best failure probability any policy reaches",
    )
    r.add_argument("--normalize", action="store_true")
    r.add_argument(
        "--out", help="repaired policy: CSV (MDP files) or .npz (RUN; default in RUN)"
    )
    r.add_argument("--json", action="store_true")
    r.set_defaults(func=cmd_repair)

    from mjx_standup import learn_cli, monitor_cli, sim_cli

    sim_cli.add_commands(sub)
    learn_cli.add_commands(sub)
    monitor_cli.add_commands(sub)
    return p


def _devices(args) -> None:
    """jax.distributed first (if asked), then the --devices limit."""
    from mjx_standup import shard

    many = (args.coordinator, args.processes, args.process_id)
    if args.distributed or any(v is not None for v in many):
        if not args.distributed and any(v is None for v in many):
            raise UserError(
                "--coordinator, --processes and --process-id go together "
                "(or --distributed, for JAX's cluster detection)"
            )
        if args.processes is not None and args.process_id is not None:
            if not 0 <= args.process_id < args.processes:
                raise UserError(f"--process-id must be in 0..{args.processes - 1}")
        try:
            shard.initialize_distributed(*many)
        except Exception as e:  # JAX's own message says what failed
            msg = str(e).strip().splitlines()
            raise UserError(f"jax.distributed: {msg[0] if msg else e}") from None
    if args.devices is not None:
        shard.set_devices(args.devices)
    else:
        shard.devices()  # checks $MJX_STANDUP_DEVICES


def _compile_cache() -> None:
    """JAX's persistent compilation cache under the user's cache directory, so a
    second run skips MJX's minutes of compiling: $JAX_COMPILATION_CACHE_DIR if
    set, else $XDG_CACHE_HOME (or ~/.cache)/mjx-standup/jax;
    MJX_STANDUP_COMPILE_CACHE=off turns it off."""
    if os.environ.get("MJX_STANDUP_COMPILE_CACHE", "").lower() in ("off", "0", "no"):
        return
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return  # JAX reads it itself
    import jax

    base = os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache")
    jax.config.update(
        "jax_compilation_cache_dir", os.path.join(base, "mjx-standup", "jax")
    )


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from mjx_standup import set_dtype
    from mjx_standup.verify.explicit import ModelFileError

    _compile_cache()

    try:
        set_dtype(args.dtype)
        _devices(args)
        # Read by mjx_standup.sim.cpu_batch.make_env (no import needed here).
        os.environ["MJX_STANDUP_BACKEND"] = args.backend
    except (ValueError, UserError) as e:
        print(f"mjx-standup: error: {e}", file=sys.stderr)
        return 2

    try:
        return int(args.func(args) or 0)
    except (UserError, ModelFileError) as e:
        print(f"mjx-standup: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mjx-standup: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    # Run the canonical module's main, so that `python -m mjx_standup.cli` and the
    # console script share one UserError class with the subcommand modules.
    from mjx_standup.cli import main as _main

    sys.exit(_main())
