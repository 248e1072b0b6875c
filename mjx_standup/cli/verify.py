"""`mjx-standup check` and `mjx-standup repair`: verify/ on model files and runs.

Parsing and printing only: the work is `verify.check` (model files) and
`pipeline.repair` (learning runs).
"""

from __future__ import annotations

import json
import os
import sys

from mjx_standup.cli.args import UserError, deltas, nonnegative, probability, unit

UNSAFE = "fallen,collided,far"


def _unsafe(text: str) -> list[str]:
    return [u for u in text.split(",") if u]


def _one_shot_memory() -> None:
    """Memory settings for one-shot commands on large models, whose reading and
    solving allocate many arrays of 10-100 MB: glibc keeps freed memory for reuse
    instead of returning it to the system, and NumPy does not ask for huge pages
    (on the 2-core VM the kernel's compaction for them made each first touch of a
    fresh array about 4x slower). Both no-ops where not available."""
    import ctypes
    import ctypes.util

    import numpy as np

    core = getattr(np, "_core", None) or getattr(np, "core", None)  # NumPy 2 or 1
    hugepage = getattr(getattr(core, "multiarray", None), "_set_madvise_hugepage", None)
    if hugepage is not None:  # what NUMPY_MADVISE_HUGEPAGE=0 sets at import
        hugepage(False)
    try:
        mallopt = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").mallopt
    except (OSError, AttributeError):
        return
    m_trim_threshold, m_mmap_max = -1, -4  # glibc's <malloc.h>
    mallopt(m_mmap_max, 0)
    mallopt(m_trim_threshold, 2**31 - 1)


def cmd_check(args) -> int:
    from mjx_standup.verify.check import check_file, storm_agreement

    _one_shot_memory()
    fc = check_file(
        args.model,
        args.labels,
        unsafe=None if args.unsafe is None else _unsafe(args.unsafe),
        properties=args.property or (),
        precision=args.precision,
        method=args.method,
        normalize=args.normalize,
        rewards=args.rewards,
    )
    for w in fc.warnings:
        print(f"mjx-standup: warning: {w}", file=sys.stderr)
    out = fc.as_dict()
    status = 0
    if args.cross_check:
        from mjx_standup.verify.storm import StormUnavailable

        try:
            out["storm"] = storm_agreement(fc)
        except StormUnavailable as e:
            raise UserError(str(e)) from None
        if not all(s["agrees"] for s in out["storm"].values()):
            status = 1
    if args.json:
        print(json.dumps(out))
        return status
    d = fc.dtmc
    inits = fc.inits
    where = f"init {d.init}" if len(inits) == 1 else f"inits {inits}"
    print(f"{args.model}: {d.n_states} states, {d.n_transitions} transitions, {where}")
    for k, v in out["reach"].items():
        if args.property:
            line = f"  {k} = {v:.9g}"
        elif k == "total":
            line = f"  P(F {'|'.join(fc.unsafe)}) = {v:.9g}  (total)"
        else:
            line = f"  P(F {k:<10}) = {v:.9g}"
        if len(inits) > 1:
            line += "   per init: " + ", ".join(f"{x:.9g}" for x in out["per_init"][k])
        if args.cross_check:
            line += f"   storm {out['storm'][k]['value']:.9g}"
        print(line)
    cert = "certified" if out["certified"] else "NOT certified"
    print(
        f"  error ≤ {out['bound']:.2g} ({cert}; {', '.join(out['methods'])}), "
        f"{out['seconds']:.3f} s"
    )
    if status:
        print("mjx-standup: Storm disagrees beyond the bounds", file=sys.stderr)
    return status


def cmd_repair(args) -> int:
    if os.path.isdir(args.model):
        return _repair_run(args)
    from mjx_standup.verify.check import (
        mdp_model,
        read_policy_csv,
        uniform_policy,
        write_policy_csv,
    )

    if not args.labels:
        raise UserError(f"{args.model}: an MDP .tra needs its .lab file too")
    mdp, model = mdp_model(args.model, args.labels, normalize=args.normalize)
    unsafe = _unsafe(args.unsafe)
    missing = [u for u in unsafe if u not in model.labels]
    if missing:
        raise UserError(f"unsafe label(s) {', '.join(missing)} not in {args.labels}")
    w = read_policy_csv(args.policy, mdp) if args.policy else uniform_policy(mdp)
    res = _repair(model, w, unsafe, args)
    if args.out:
        write_policy_csv(args.out, mdp, res.weights)
    optimal = args.optimal and "goal" in model.labels
    return _report(args, model, res, unsafe, {}, None, args.out, optimal)


def _repair(model, w, unsafe, args):
    from mjx_standup.verify.repair import repair

    return repair(
        model,
        w,
        bound=args.bound,
        deltas=args.deltas,
        mode=args.mode,
        improve_eps=args.epsilon,
        unsafe=unsafe,
        ties=not args.strict,
    )


def _repair_run(args) -> int:
    from mjx_standup import pipeline

    unsafe = _unsafe(args.unsafe)
    lm, res, path = pipeline.repair(
        args.model,
        tau=args.tau,
        bound=args.bound,
        deltas=args.deltas,
        mode=args.mode,
        improve_eps=args.epsilon,
        unsafe=unsafe,
        out=args.out,
        ties=not args.strict,
    )
    model = lm.model
    extra = {"run": args.model, "states": model.n_states, "choices": model.n_choices}
    header = (
        f"{args.model}: {model.n_states} states, {model.n_choices} state-action "
        f"choices (σ from Q, τ = {args.tau:g})"
    )
    return _report(args, model, res, unsafe, extra, header, path, args.optimal)


def optimal_line(failure: float, after=None, bound: float = 0.0, tol=1e-6) -> str:
    """The line of the least failure probability any policy over the model's tried
    actions reaches (`verify.repair.optimal_bound`, its evaluation error `bound`),
    and, given the repaired σ's P(F unsafe) `after`, where that stands against it
    (so a repair that moves nothing is told apart from one that stopped early)."""
    line = f"best any policy can do on this model: P(fail) = {failure:.6g}"
    if after is None:
        return line
    if not above_optimum(failure, after, bound, tol):
        return f"{line}; the repaired σ is at it (within {tol:g})"
    return f"{line}; the repaired σ is {after - failure:.3g} above it"


def above_optimum(failure: float, after: float, bound: float = 0.0, tol=1e-6) -> bool:
    """Whether the repaired σ's P(F unsafe) `after` lies above the least failure
    probability `failure` by more than its evaluation error `bound` and `tol`."""
    return after - failure > bound + tol


def _report(args, model, res, unsafe, extra, header, written, optimal) -> int:
    from mjx_standup.verify.repair import optimal_bound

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
    best = optimal_bound(model, unsafe=unsafe) if optimal else None
    if best is not None:
        out["optimal_failure"] = best.failure
        out["optimal_error"] = best.bound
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
    if best is not None:
        print(optimal_line(best.failure, res.after, best.bound))
        if args.mode == "delta" and above_optimum(best.failure, res.after, best.bound):
            print(
                "(the δ shift moves mass only from actions with σ > δ; "
                "--mode total moves the rest too)"
            )
    if written:
        print(f"repaired policy written to {written}")
    return 0


def add_commands(sub) -> None:
    c = sub.add_parser("check", help="P(F label) of a DTMC in Storm's explicit format")
    c.add_argument("model", help="MODEL.tra (with MODEL.lab) or MODEL.drn")
    c.add_argument("labels", nargs="?", help="MODEL.lab")
    c.add_argument(
        "--unsafe",
        help="labels whose union is 'total' (default: fallen,collided,far where "
        "the model has all three, else none; '' for none)",
    )
    c.add_argument(
        "--property",
        action="append",
        metavar="PCTL",
        help="a property to check instead of every label, in Storm's syntax: "
        '\'P=? [F "a"]\', \'P=? [!"a" U "b"]\', \'P=? [F<=10 "a"]\', '
        "'P=? [G \"a\"]', 'R=? [F \"a\"]' (repeatable)",
    )
    c.add_argument(
        "--rewards", metavar="FILE", help="state rewards 'state reward' (.tra models)"
    )
    c.add_argument(
        "--precision",
        type=probability,
        default=1e-6,
        help="certified absolute error bound (default: %(default)s)",
    )
    c.add_argument(
        "--method",
        default="auto",
        choices=["auto", "host", "krylov", "direct", "interval"],
        help="auto/host: a certified sparse direct solve on the host (no JAX); "
        "krylov, direct, interval: the jitted solver of repair",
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
        "--tau",
        type=nonnegative,
        default=10.0,
        help="softmax temperature of σ from Q (RUN; default 10, 0: argmax)",
    )
    r.add_argument("--policy", help="CSV state,choice,probability (default: uniform)")
    r.add_argument("--unsafe", default=UNSAFE)
    r.add_argument("--bound", type=unit, default=1e-3, help="λ (default: %(default)s)")
    r.add_argument(
        "--deltas",
        type=deltas,
        help="δ schedule (default: 0.2,0.1,0.05,0.01 with --mode delta, 1e-6 with "
        "--mode total)",
    )
    r.add_argument(
        "--epsilon",
        type=probability,
        default=1e-6,
        help="ε, the least improvement (default: %(default)s)",
    )
    r.add_argument("--mode", choices=["delta", "total"], default="delta")
    r.add_argument(
        "--strict",
        action="store_true",
        help="move mass only from actions strictly worse than a_safe (the paper: "
        "from ties too)",
    )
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
