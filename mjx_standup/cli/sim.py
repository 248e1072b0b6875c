"""`mjx-standup scripted`: play the scripted stand-up (or any action list) on one
robot and print each step; `--render` draws a filmstrip (sim.playback)."""

from __future__ import annotations

import argparse
import json
import math
import os
import time

from mjx_standup.cli.args import UserError, nonnegative, positive, seed


def _outcome_name(code: int) -> str:
    from mjx_standup.sim import task

    return "incomplete" if code == task.RUNNING else task.OUTCOMES[code]


def parse_actions(text: str | None) -> list[int]:
    from mjx_standup.sim.scripted import SCRIPTED

    if text is None:
        return list(SCRIPTED)
    try:
        ids = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise UserError(
            f"--actions takes comma-separated ids 0..729: {text!r}"
        ) from None
    bad = [a for a in ids if not 0 <= a <= 729]
    if bad or not ids:
        raise UserError(f"--actions: ids are 0..729, got {bad or repr(text)}")
    return ids


def scripted_steps(backend, actions, fault, noise_deg, friction, seed_):
    """(steps, frames, model) of one robot playing `actions` (sim.playback)."""
    from mjx_standup.sim import playback
    from mjx_standup.sim.faults import parse_fault

    play = playback.play_mjx if backend == "mjx" else playback.play_mujoco
    return play(actions, parse_fault(fault), math.radians(noise_deg), friction, seed_)


def print_steps(steps, backend, fault, seconds) -> None:
    from mjx_standup.sim.actions import describe
    from mjx_standup.sim.cpu_batch import timestep_setting

    step = timestep_setting()
    physics = "" if step is None else f", physics step {step * 1e3:g} ms"
    print(f"scripted stand-up on {backend} (fault: {fault}{physics})")
    for k, s in enumerate(steps):
        print(
            f"  {k + 1:2d}  action {s['action']:3d} {describe(s['action']):>20}  "
            f"COM {s['com_height']:.3f} m  torso {s['height']:.3f} m  "
            f"{s['periods']:2d} periods  {_outcome_name(s['outcome'])}"
        )
    final = steps[-1]["outcome"] if steps else 0
    print(f"outcome: {_outcome_name(final)} after {len(steps)} steps ({seconds:.1f} s)")


def cmd_scripted(args) -> int:
    if args.render and not os.environ.get("DISPLAY"):
        # The GL platform is chosen when mujoco is first imported.
        os.environ.setdefault("MUJOCO_GL", "osmesa")
    from mjx_standup.sim.cpu_batch import resolve

    actions = parse_actions(args.actions)
    backend = resolve(args.backend)
    if backend == "hybrid":  # one robot: nothing to split; MuJoCo C plays it
        backend = "mujoco"
    t0 = time.perf_counter()
    steps, frames, model = scripted_steps(
        backend, actions, args.fault, args.noise, args.friction, args.seed
    )
    seconds = time.perf_counter() - t0
    final = steps[-1]["outcome"] if steps else 0
    result = {
        "outcome": _outcome_name(final),
        "steps": len(steps),
        "backend": backend,
        "fault": args.fault,
        "actions": [s["action"] for s in steps],
        "com_height": [s["com_height"] for s in steps],
        "height": [s["height"] for s in steps],
        "periods": [s["periods"] for s in steps],
        "seconds": seconds,
    }
    if args.render:
        from mjx_standup.sim.playback import render_filmstrip

        render_filmstrip(model, frames, args.render)
        result["render"] = args.render
    if args.json:
        print(json.dumps(result))
        return 0
    print_steps(steps, backend, args.fault, seconds)
    if args.render:
        print(f"filmstrip written to {args.render}")
    return 0


def add_commands(sub) -> None:
    s = sub.add_parser("scripted", help="play the scripted stand-up sequence")
    s.add_argument(
        "--backend",
        choices=["auto", "mjx", "mujoco", "hybrid"],
        default=argparse.SUPPRESS,
        help="as the global --backend (default: auto)",
    )
    s.add_argument("--actions", help="comma-separated action ids (default: scripted)")
    s.add_argument("--fault", default="none", help="e.g. actuator:left_ankle_swing")
    s.add_argument(
        "--noise",
        type=nonnegative,
        default=0.0,
        help="initial joint noise half-width, degrees (default 0)",
    )
    s.add_argument(
        "--friction", type=positive, default=1.0, help="friction scale (default 1)"
    )
    s.add_argument("--seed", type=seed, default=0)
    s.add_argument("--json", action="store_true")
    s.add_argument("--render", metavar="FILE.png", help="write a filmstrip PNG")
    s.set_defaults(func=cmd_scripted)
