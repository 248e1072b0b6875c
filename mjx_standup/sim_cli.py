"""`mjx-standup scripted`: play the scripted stand-up on either backend.

Prints each step (action id and vector, torso height, control periods used,
outcome so far) and the final outcome; `--json` prints one object instead;
`--render FILE.png` writes a filmstrip of the step end states (MuJoCo's offscreen
renderer: OSMesa on a machine without a display, `apt-get install libosmesa6`,
or EGL on a GPU machine with MUJOCO_GL=egl).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time


def _outcome_name(code: int) -> str:
    from mjx_standup.sim import task

    return "incomplete" if code == task.RUNNING else task.OUTCOMES[code]


def _parse_actions(text: str | None):
    from mjx_standup.cli import UserError
    from mjx_standup.sim.scripted import SCRIPTED

    if not text:
        return list(SCRIPTED)
    try:
        ids = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise UserError(
            f"--actions takes comma-separated ids 0..729: {text!r}"
        ) from None
    bad = [a for a in ids if not 0 <= a <= 729]
    if bad or not ids:
        raise UserError(f"action ids are 0..729, got {bad or text!r}")
    return ids


def _fault(text):
    from mjx_standup.cli import UserError
    from mjx_standup.sim.faults import FaultError, parse_fault

    try:
        return parse_fault(text)
    except FaultError as e:
        raise UserError(str(e)) from None


def run_mujoco(actions, fault, noise, friction, seed):
    from mjx_standup.sim.cpu import CpuStandup

    env = CpuStandup(fault=fault, joint_noise=noise, friction=friction, seed=seed)
    steps, frames = [], [env.data.qpos.copy()]
    for a in actions:
        out = env.step(a)
        steps.append(
            dict(
                action=a,
                height=float(env.data.qpos[2]),
                com_height=float(env.data.subtree_com[env.spec.torso_body][2]),
                periods=env.periods,
                outcome=out,
            )
        )
        frames.append(env.data.qpos.copy())
        if out != 0:
            break
    return steps, frames, env.model


def run_mjx(actions, fault, noise, friction, seed):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from mjx_standup.sim.env import EnvParams, StandupEnv

    env = StandupEnv()
    params = EnvParams.default(fault, joint_noise=noise, friction=friction)
    step = jax.jit(env.step)
    state = jax.jit(env.reset)(jax.random.PRNGKey(seed), params)
    steps, frames = [], [np.asarray(state.data.qpos)]
    for a in actions:
        state = step(state, jnp.int32(a), params)
        out = int(state.outcome)
        steps.append(
            dict(
                action=a,
                height=float(state.data.qpos[2]),
                com_height=float(state.data.subtree_com[env.spec.torso_body][2]),
                periods=int(state.periods),
                outcome=out,
            )
        )
        frames.append(np.asarray(state.data.qpos))
        if out != 0:
            break
    return steps, frames, env.mj_model


_GL_LIBRARIES = {"osmesa": "OSMesa", "egl": "EGL", "glfw": "glfw"}


def offscreen_gl_missing() -> str | None:
    """Why MuJoCo's renderer cannot start here (None if its GL library exists).

    Probed before the renderer is made: a renderer that fails half-way leaves an
    object whose cleanup prints a traceback."""
    import ctypes.util

    backend = os.environ.get(
        "MUJOCO_GL", "osmesa" if not os.environ.get("DISPLAY") else "glfw"
    )
    lib = _GL_LIBRARIES.get(backend.lower())
    if lib is None:
        return f"MUJOCO_GL={backend} is not one of {', '.join(_GL_LIBRARIES)}"
    if ctypes.util.find_library(lib) is None:
        return f"no lib{lib} for MUJOCO_GL={backend}"
    return None


def render_filmstrip(model, frames, path, width=240, height=200):
    """One PNG: the start and the end state of every step, left to right."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import mujoco
    import numpy as np

    from mjx_standup.cli import UserError

    data = mujoco.MjData(model)
    missing = offscreen_gl_missing()
    if missing:
        raise UserError(
            f"cannot render ({missing}); install libosmesa6 or set MUJOCO_GL=egl"
        )
    try:
        renderer = mujoco.Renderer(model, height, width)
    except Exception as e:  # no GL platform
        raise UserError(
            f"cannot render ({e.__class__.__name__}: {str(e).splitlines()[0]}); "
            "install libosmesa6 or set MUJOCO_GL=egl"
        ) from None
    images = []
    for qpos in frames:
        data.qpos[:] = qpos
        mujoco.mj_forward(model, data)
        renderer.update_scene(data, camera="side")
        images.append(renderer.render().copy())
    strip = np.concatenate(images, axis=1)
    tmp = f"{path}.tmp{os.getpid()}.png"
    plt.imsave(tmp, strip)
    os.replace(tmp, path)


def cmd_scripted(args) -> int:
    if args.render and not os.environ.get("DISPLAY"):
        # The GL platform is chosen when mujoco is first imported.
        os.environ.setdefault("MUJOCO_GL", "osmesa")
    from mjx_standup.cli import UserError
    from mjx_standup.sim.actions import describe

    actions = _parse_actions(args.actions)
    fault = _fault(args.fault)
    t0 = time.perf_counter()
    from mjx_standup.sim.cpu_batch import resolve

    args.backend = resolve(args.backend)
    run = run_mjx if args.backend == "mjx" else run_mujoco
    if not args.noise >= 0 or not args.friction > 0:
        raise UserError(
            f"--noise must be ≥ 0 and --friction > 0, got {args.noise}, {args.friction}"
        )
    noise = math.radians(args.noise)
    steps, frames, model = run(actions, fault, noise, args.friction, args.seed)
    seconds = time.perf_counter() - t0
    final = steps[-1]["outcome"] if steps else 0
    result = {
        "outcome": _outcome_name(final),
        "steps": len(steps),
        "backend": args.backend,
        "fault": args.fault,
        "actions": [s["action"] for s in steps],
        "com_height": [s["com_height"] for s in steps],
        "height": [s["height"] for s in steps],
        "periods": [s["periods"] for s in steps],
        "seconds": seconds,
    }
    if args.render:
        render_filmstrip(model, frames, args.render)
        result["render"] = args.render
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"scripted stand-up on {args.backend} (fault: {args.fault})")
    for k, s in enumerate(steps):
        print(
            f"  {k + 1:2d}  action {s['action']:3d} {describe(s['action']):>20}  "
            f"COM {s['com_height']:.3f} m  torso {s['height']:.3f} m  "
            f"{s['periods']:2d} periods  {_outcome_name(s['outcome'])}"
        )
    print(f"outcome: {result['outcome']} after {len(steps)} steps ({seconds:.1f} s)")
    if args.render:
        print(f"filmstrip written to {args.render}")
    return 0


def add_commands(sub) -> None:
    s = sub.add_parser("scripted", help="play the scripted stand-up sequence")
    s.add_argument(
        "--backend",
        choices=["auto", "mjx", "mujoco"],
        default=argparse.SUPPRESS,
        help="as the global --backend (default: auto)",
    )
    s.add_argument("--actions", help="comma-separated action ids (default: scripted)")
    s.add_argument("--fault", default="none", help="e.g. actuator:left_ankle_swing")
    s.add_argument(
        "--noise",
        type=float,
        default=0.0,
        help="initial joint noise half-width, degrees (default 0)",
    )
    s.add_argument("--friction", type=float, default=1.0, help="friction scale")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--json", action="store_true")
    s.add_argument("--render", metavar="FILE.png", help="write a filmstrip PNG")
    s.set_defaults(func=cmd_scripted)
