"""The same environment on MuJoCo C (`mujoco.MjData`), for one robot on the host.

Semantics are those of `sim/env.py` (goals and setpoints from `sim/motion.py`,
settling rule, terminal rules from `sim/task.py`), so the two backends can be
compared step by step. Used by
`mjx-standup scripted --backend mujoco`, by rendering and by the tests.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from mjx_standup.sim import constants as C
from mjx_standup.sim import motion, task
from mjx_standup.sim.actions import decode
from mjx_standup.sim.base import load_model, robot_spec


@dataclasses.dataclass
class CpuFault:
    """NumPy twin of `FaultParams` (see sim/faults.py)."""

    enabled: np.ndarray
    encoder_ok: np.ndarray
    gain: np.ndarray
    noise: np.ndarray
    action_collides: np.ndarray

    @classmethod
    def from_params(cls, fault) -> CpuFault:
        return cls(
            **{
                f.name: np.asarray(getattr(fault, f.name))
                for f in dataclasses.fields(fault)
            }
        )


def data_flags(d: mujoco.MjData, s, peak: float):
    """(goal, fallen, collided, unstable) of one MjData by `task.flags`."""
    con = d.contact  # the active contacts' fields as arrays, without a loop
    return task.flags(
        np,
        s,
        d.xmat[s.torso_body].reshape(3, 3),
        d.qpos[2],
        peak,
        d.qpos[s.qpos_adr],
        d.qpos,
        d.qvel,
        np.array(con.dist, float),
        np.array(con.geom1, int),
        np.array(con.geom2, int),
    )


class CpuStandup:
    def __init__(
        self,
        model_path=None,
        fault=None,
        joint_noise=0.0,
        friction=1.0,
        seed=0,
        motion_cfg: motion.MotionConfig | None = None,
        timestep: float | None = None,
    ):
        from mjx_standup.sim.faults import FaultParams

        self.motion = motion.MotionConfig() if motion_cfg is None else motion_cfg
        self.model = load_model(model_path, timestep)
        if friction != 1.0:
            self.model.geom_friction[:, 0] *= friction
        self.spec = robot_spec(self.model)
        self.fault = CpuFault.from_params(
            fault if fault is not None else FaultParams.none()
        )
        self.joint_noise = joint_noise
        self.commanded = np.zeros(18)
        self.commanded[self.spec.group_joint.ravel()] = 1.0
        self.substeps = int(round(C.CONTROL_PERIOD_S / self.model.opt.timestep))
        self.rng = np.random.default_rng(seed)
        self.reset()

    def reset(self):
        self.data = mujoco.MjData(self.model)
        noise = self.rng.uniform(-1.0, 1.0, 18) * self.joint_noise
        self.data.qpos[self.spec.qpos_adr] += noise
        mujoco.mj_forward(self.model, self.data)
        self.peak = float(self.data.qpos[2])
        self.outcome = task.RUNNING
        self.steps = 0
        self.periods = 0
        self.goal = np.zeros(18)
        self.setpoint = np.zeros(18)
        self.speed = np.zeros(18)
        return self.obs()

    def raw(self) -> np.ndarray:
        d, s = self.data, self.spec
        return np.concatenate(
            [d.subtree_com[s.torso_body], d.qpos[3:7], d.qpos[s.qpos_adr]]
        )

    def obs(self) -> np.ndarray:
        d, s = self.data, self.spec
        return task.observation(
            np,
            d.subtree_com[s.torso_body].copy(),
            d.qpos[3:7].copy(),
            d.qpos[s.qpos_adr].copy(),
            self.fault.encoder_ok,
        )

    def flags(self):
        return data_flags(self.data, self.spec, self.peak)

    def command(self, action: int) -> tuple[np.ndarray, np.ndarray]:
        """(new goal, this action's target) [18] for an increment action."""
        s, f = self.spec, self.fault
        q = self.data.qpos[s.qpos_adr].copy()
        vec = decode(int(action)).astype(float)
        dq = np.zeros(18)
        dq[s.group_joint[:, 0]] = vec
        dq[s.group_joint[:, 1]] = vec
        goal = motion.command(
            np, self.motion, self.goal, q, dq, f.gain, s.lo, s.hi, self.commanded
        )
        offset = self.rng.uniform(-1.0, 1.0, 18) * f.noise
        return goal, np.clip(goal + offset * self.commanded, s.lo, s.hi)

    def _physics_step(self, target):
        cfg, dt = self.motion, self.model.opt.timestep
        self.setpoint, self.speed = motion.setpoint_step(
            np, self.setpoint, self.speed, target, cfg.speed, cfg.accel, dt
        )
        self.data.ctrl[self.spec.actuator] = self.setpoint * self.fault.enabled
        mujoco.mj_step(self.model, self.data)

    def step(self, action: int) -> int:
        """Apply one action (0..729); returns the outcome code."""
        if self.outcome != task.RUNNING:
            return self.outcome
        if action == C.RESET_ACTION:
            self.outcome = task.RESET
            return self.outcome
        self.goal, target = self.command(action)
        cfg = self.motion
        prev = self.raw()
        for k in range(cfg.max_periods):  # noqa: B007 (read after the loop)
            for _ in range(self.substeps):
                self._physics_step(target)
            if cfg.settle:
                now = self.raw()
                moving = np.max(np.abs(now - prev)) >= C.STATIONARY_TOL
                arrived = (self.setpoint == target).all() and not self.speed.any()
                prev = now
                if not moving and arrived:
                    break
        self.periods = k + 1
        self.steps += 1
        self.peak = max(self.peak, float(self.data.qpos[2]))
        goal, fallen, collided, unstable = self.flags()
        collided = collided or bool(self.fault.action_collides[action])
        self.outcome = int(task.outcome(np, goal, fallen, collided, unstable))
        return self.outcome
