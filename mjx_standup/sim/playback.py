"""Playing action sequences on one robot and drawing them: what `mjx-standup
scripted` shows.

`play_mujoco` and `play_mjx` play a list of action ids on one robot (MuJoCo C, or
MJX jitted) and return per-step records and the joint positions after every step;
`render_filmstrip` draws those as one PNG with MuJoCo's offscreen renderer (OSMesa
on a machine without a display, `apt-get install libosmesa6`, or EGL on a GPU
machine with MUJOCO_GL=egl); `offscreen_gl_missing` says why it cannot start.
"""

from __future__ import annotations

import os

from mjx_standup.files import atomic


class RenderError(RuntimeError):
    """The offscreen renderer cannot start here (one line)."""


def play_mujoco(actions, fault, noise, friction, seed):
    from mjx_standup.sim.cpu import CpuStandup
    from mjx_standup.sim.cpu_batch import timestep_setting

    env = CpuStandup(
        fault=fault,
        joint_noise=noise,
        friction=friction,
        seed=seed,
        timestep=timestep_setting(),
    )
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


def play_mjx(actions, fault, noise, friction, seed):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from mjx_standup.sim.cpu_batch import timestep_setting
    from mjx_standup.sim.env import EnvParams, StandupEnv

    env = StandupEnv(timestep=timestep_setting())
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

    data = mujoco.MjData(model)
    missing = offscreen_gl_missing()
    if missing:
        raise RenderError(
            f"cannot render ({missing}); install libosmesa6 or set MUJOCO_GL=egl"
        )
    try:
        renderer = mujoco.Renderer(model, height, width)
    except Exception as e:  # no GL platform
        raise RenderError(
            f"cannot render ({e.__class__.__name__}: {str(e).splitlines()[0]}); "
            "install libosmesa6 or set MUJOCO_GL=egl"
        ) from None
    images = []
    try:
        for qpos in frames:
            data.qpos[:] = qpos
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera="side")
            images.append(renderer.render().copy())
    finally:
        renderer.close()
    strip = np.concatenate(images, axis=1)
    with atomic(path) as f:
        plt.imsave(f, strip, format="png")
