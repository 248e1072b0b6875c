"""Play an action sequence on the Bioloid in plain MuJoCo C and print each step.

A design aid for the scripted stand-up: each action sets new position targets
(measured angle + 30° per unit on the coupled joints, held joints at 0), then
steps control periods until the observation is stationary or 20 periods pass,
as the reference implementation did. Prints the torso height, how upright the
torso is, and the right-side angles of the six groups.

    python -m sweeps.explore_standup 394 394 394 445 445 445 473 473 365
"""

from __future__ import annotations

import argparse

import mujoco
import numpy as np

from mjx_standup.sim import constants as C
from mjx_standup.sim.actions import decode, describe
from mjx_standup.sim.base import load_model, robot_spec


def play(model, spec, actions, *, seed=None, out=print):
    data = mujoco.MjData(model)
    if seed is not None:
        rng = np.random.default_rng(seed)
        data.qpos[spec.qpos_adr] += rng.uniform(-1, 1, 18) * np.radians(2)
    mujoco.mj_forward(model, data)
    sub = int(round(C.CONTROL_PERIOD_S / model.opt.timestep))

    def obs():
        com = data.subtree_com[spec.torso_body]
        return np.concatenate([com, data.qpos[3:7], data.qpos[spec.qpos_adr]])

    for k, a in enumerate(actions):
        vec = decode(a)
        q = data.qpos[spec.qpos_adr].copy()
        target = q.copy()
        target[spec.held_joint] = 0.0
        for g in range(6):
            for j in spec.group_joint[g]:
                target[j] = np.clip(q[j] + C.STEP_RAD * vec[g], spec.lo[j], spec.hi[j])
        data.ctrl[spec.actuator] = target
        prev = obs()
        for period in range(C.MAX_PERIODS):  # noqa: B007 (read after the loop)
            for _ in range(sub):
                mujoco.mj_step(model, data)
            now = obs()
            if np.max(np.abs(now - prev)) < C.STATIONARY_TOL:
                break
            prev = now
        up = data.xmat[spec.torso_body].reshape(3, 3)[2, 2]
        angles = np.degrees(data.qpos[spec.qpos_adr][spec.group_joint[:, 0]])
        out(
            f"{k:2d} {a:3d} {describe(a):>20} periods {period + 1:2d} "
            f"height {data.qpos[2]:.3f} upright {up:+.2f} "
            f"angles {np.round(angles).astype(int).tolist()}"
        )
    return data


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("actions", nargs="+", type=int, help="action ids 0..728")
    ap.add_argument("--seed", type=int, help="±2° initial joint noise")
    args = ap.parse_args(argv)
    model = load_model()
    play(model, robot_spec(model), args.actions, seed=args.seed)


if __name__ == "__main__":
    main()
