"""The stand-up environment on MJX: pure `reset(key, params)` / `step(state, action,
params)` for one robot, lifted with `jax.vmap`.

One action step (sim/motion.py says why and how): the action's increments (times a
partial fault's fraction) move the commanded joints' goals, a random fault's offset
is added to this action's target, held joints keep goal 0; every physics step the
servo setpoints follow their trapezoidal profile toward the target, and disabled
actuators hold 0. An action lasts `MotionConfig.periods` control periods of 50 ms,
or, with `periods=0`, until the setpoints have arrived and the observation changes
by less than 0.01 between periods (at most 20 periods); under `vmap` the bounded
`while_loop` lets each robot of a batch settle independently. Once an episode has
an outcome, further steps leave the state unchanged.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

# MJX prints "Failed to import warp" to stdout when the optional Warp backend is not
# installed; that would corrupt our --json output, so the import is kept quiet.
with contextlib.redirect_stdout(io.StringIO()):
    from mujoco import mjx

from mjx_standup.sim import constants as C
from mjx_standup.sim import motion, task
from mjx_standup.sim.actions import decode
from mjx_standup.sim.base import load_model, robot_spec
from mjx_standup.sim.cpu_batch import contacts_setting
from mjx_standup.sim.faults import FaultParams
from mjx_standup.sim.robots import full_precision


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class EnvParams:
    """Everything a sweep may vary: faults and perturbations."""

    fault: FaultParams
    joint_noise: jax.Array  # [] float32, half-width of the initial joint noise (rad)
    friction_scale: jax.Array  # [] float32, multiplies the sliding friction

    @classmethod
    def default(cls, fault: FaultParams | None = None, joint_noise=0.0, friction=1.0):
        return cls(
            fault=FaultParams.none() if fault is None else fault,
            joint_noise=jnp.float32(joint_noise),
            friction_scale=jnp.float32(friction),
        )


def per_robot(params: EnvParams, batch: int) -> EnvParams:
    """EnvParams with every leaf repeated along a leading batch axis.

    One broadcast a leaf: `jnp.stack([x] * batch)` gives the same arrays but
    compiles a concatenation of `batch` operands (on the VM over two minutes a
    leaf at 16,384 robots)."""
    return jax.tree_util.tree_map(
        lambda x: jnp.broadcast_to(x, (batch,) + jnp.shape(x)), params
    )


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class EnvState:
    data: mjx.Data
    obs: jax.Array  # [25] the paper's observation (faults applied)
    outcome: jax.Array  # [] int32, task.RUNNING / GOAL / FALLEN / ...
    steps: jax.Array  # [] int32, actions taken
    periods: jax.Array  # [] int32, control periods the last action took
    peak: jax.Array  # [] highest torso height so far
    key: jax.Array  # PRNG key for random faults
    goal: jax.Array  # [18] commanded joint goals (no random offset)
    setpoint: jax.Array  # [18] servo setpoints
    speed: jax.Array  # [18] setpoint velocities (rad/s)

    def replace(self, **kw) -> EnvState:
        return dataclasses.replace(self, **kw)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Move:
    """An action in progress (`StandupEnv.begin` / `advance`)."""

    target: jax.Array  # [18] this action's servo targets
    prev: jax.Array  # [25] the raw observation after the last period
    periods: jax.Array  # [] int32, control periods played
    going: jax.Array  # [] bool, another period follows


def initial_noise(key, joint_noise):
    """(joint offsets [18], the state's key) of a reset: the draw both backends use."""
    k_noise, k_state = jax.random.split(key)
    noise = jax.random.uniform(k_noise, (18,), minval=-1.0, maxval=1.0)
    return noise * joint_noise, k_state


class StandupEnv:
    """Holds the static model; `reset` and `step` are pure and jittable."""

    backend = "mjx"

    def __init__(
        self,
        model_path=None,
        motion_cfg: motion.MotionConfig | None = None,
        timestep: float | None = None,
        max_contacts: int | None = None,
    ):
        self.motion = motion.MotionConfig() if motion_cfg is None else motion_cfg
        self.model_path = model_path
        # MJX's contact slots (C.MJX_MAX_CONTACTS; 0: every slot).
        self.max_contacts = contacts_setting(max_contacts)
        self.mj_model = load_model(model_path, timestep, self.max_contacts)
        self.timestep = float(self.mj_model.opt.timestep)
        self.spec = robot_spec(self.mj_model)
        # Under jax.distributed the default device may be another host's: the
        # model lives on this process's first device.
        here = jax.local_devices()[0] if jax.process_count() > 1 else None
        self.mx = mjx.put_model(self.mj_model, device=here)
        self.substeps = int(round(C.CONTROL_PERIOD_S / self.mj_model.opt.timestep))
        s = self.spec
        self._qpos_adr = jnp.asarray(s.qpos_adr)
        self._qvel_adr = jnp.asarray(s.qvel_adr)
        self._actuator = jnp.asarray(s.actuator)
        self._group = jnp.asarray(s.group_joint)
        self._held = jnp.asarray(s.held_joint)
        self._lo, self._hi = jnp.asarray(s.lo), jnp.asarray(s.hi)
        commanded = np.zeros(18)
        commanded[s.group_joint.ravel()] = 1.0
        self._commanded = jnp.asarray(commanded)
        self._data0 = mjx.make_data(self.mx, device=here)

    # -------------------------------------------------------------- helpers
    def _raw(self, d: mjx.Data) -> jax.Array:
        """True 25-vector (no faults): what the stationarity test compares."""
        return jnp.concatenate(
            [d.subtree_com[self.spec.torso_body], d.qpos[3:7], d.qpos[self._qpos_adr]]
        )

    def _obs(self, d, fault):
        return task.observation(
            jnp,
            d.subtree_com[self.spec.torso_body],
            d.qpos[3:7],
            d.qpos[self._qpos_adr],
            fault.encoder_ok,
        )

    def _flags(self, d, peak):
        impl = getattr(d, "_impl", None)
        c = impl.contact if impl is not None and hasattr(impl, "contact") else d.contact
        xmat = d.xmat[self.spec.torso_body]
        return task.flags(
            jnp,
            self.spec,
            xmat,
            d.qpos[2],
            peak,
            d.qpos[self._qpos_adr],
            d.qpos,
            d.qvel,
            c.dist,
            c.geom1,
            c.geom2,
        )

    def command(self, goal, q, action, fault, key):
        """(new goal, this action's target) [18] for an increment action."""
        vec = decode(jnp.clip(action, 0, C.N_INCREMENT_ACTIONS - 1)).astype(q.dtype)
        dq = jnp.zeros(18, q.dtype)
        dq = dq.at[self._group[:, 0]].set(vec).at[self._group[:, 1]].set(vec)
        goal = motion.command(
            jnp,
            self.motion,
            goal,
            q,
            dq,
            fault.gain,
            self._lo,
            self._hi,
            self._commanded,
        )
        offset = jax.random.uniform(key, (18,), q.dtype, -1.0, 1.0) * fault.noise
        target = jnp.clip(goal + offset * self._commanded, self._lo, self._hi)
        return goal, target

    # ------------------------------------------------------------------ api
    @full_precision  # see sim/robots.py
    def reset(self, key: jax.Array, params: EnvParams) -> EnvState:
        """The robot lying at its start pose (joint noise from `key`), at rest.

        Only the positions are computed (kinematics and centres of mass: what
        the observation and the first stationarity test read). The rest of what
        `mjx.forward` would fill (contacts, constraints, forces) no physics step
        reads: each `mjx.step` computes it anew from qpos, qvel, ctrl and the
        warm start, which a forward leaves as they are. So the trajectories are
        those of a full forward at reset, bit for bit, while every program that
        starts episodes (the streamed ones twice) holds one copy of the
        collision and constraint pipeline fewer to compile and run."""
        noise, k_state = initial_noise(key, params.joint_noise)
        qpos = jnp.asarray(self.mj_model.qpos0, self._data0.qpos.dtype)
        qpos = qpos.at[self._qpos_adr].add(noise.astype(qpos.dtype))
        d = self._data0.replace(qpos=qpos)
        model = self._model(params)
        d = mjx.com_pos(model, mjx.kinematics(model, d))
        return EnvState(
            data=d,
            obs=self._obs(d, params.fault),
            outcome=jnp.int32(task.RUNNING),
            steps=jnp.int32(0),
            periods=jnp.int32(0),
            peak=d.qpos[2],
            key=k_state,
            goal=jnp.zeros(18, qpos.dtype),
            setpoint=jnp.zeros(18, qpos.dtype),
            speed=jnp.zeros(18, qpos.dtype),
        )

    def _model(self, params):
        friction = self.mx.geom_friction.at[:, 0].multiply(params.friction_scale)
        return self.mx.replace(geom_friction=friction)

    def begin(self, state: EnvState, action, params: EnvParams):
        """(state with the action's goals and key, its `Move`): an action starts."""
        key, k_act = jax.random.split(state.key)
        goal, target = self.command(
            state.goal, state.data.qpos[self._qpos_adr], action, params.fault, k_act
        )
        move = Move(target, self._raw(state.data), jnp.int32(0), jnp.bool_(True))
        return state.replace(key=key, goal=goal), move

    def advance(self, state: EnvState, move: Move, params: EnvParams):
        """(state, move) after one control period of the action in progress: every
        physics step the setpoints follow their profile toward the target (a dead
        servo holds 0); the move goes on while the setpoints travel or the robot
        moves (`settle`, at most MAX_PERIODS) or for the fixed number of periods."""
        model = self._model(params)
        cfg = self.motion
        dt = self.mj_model.opt.timestep
        enabled = params.fault.enabled.astype(move.target.dtype)

        def physics_step(_, c):
            d, p, v = c
            p, v = motion.setpoint_step(
                jnp, p, v, move.target, cfg.speed, cfg.accel, dt
            )
            d = d.replace(ctrl=d.ctrl.at[self._actuator].set(p * enabled))
            return mjx.step(model, d), p, v

        c = (state.data, state.setpoint, state.speed)
        d, p, v = jax.lax.fori_loop(0, self.substeps, physics_step, c)
        k = move.periods + 1
        now = self._raw(d)
        if cfg.settle:
            arrived = jnp.all(p == move.target) & jnp.all(v == 0)
            moving = jnp.max(jnp.abs(now - move.prev)) >= C.STATIONARY_TOL
            going = (moving | ~arrived) & (k < C.MAX_PERIODS)
        else:
            going = k < cfg.periods
        state = state.replace(data=d, setpoint=p, speed=v)
        return state, Move(move.target, now, k, going)

    def finish(self, state: EnvState, move: Move, action, params) -> EnvState:
        """The state after its action ended: outcome, observation, counters."""
        d = state.data
        peak = jnp.maximum(state.peak, d.qpos[2])
        is_goal, fallen, collided, unstable = self._flags(d, peak)
        collided = collided | params.fault.action_collides[action]
        outcome = task.outcome(jnp, is_goal, fallen, collided, unstable)
        return state.replace(
            obs=self._obs(d, params.fault),
            outcome=outcome.astype(jnp.int32),
            steps=state.steps + 1,
            periods=move.periods,
            peak=peak,
        )

    def _act(self, state: EnvState, action, params: EnvParams) -> EnvState:
        state, move = self.begin(state, action, params)

        def body(c):
            return self.advance(*c, params)

        state, move = jax.lax.while_loop(lambda c: c[1].going, body, (state, move))
        return self.finish(state, move, action, params)

    def instant(self, state: EnvState, action):
        """(no physics, outcome): an action on a finished episode changes nothing,
        the reset action ends a running one with outcome RESET."""
        running = state.outcome == task.RUNNING
        is_reset = action == C.RESET_ACTION
        outcome = jnp.where(running & is_reset, task.RESET, state.outcome)
        return ~running | is_reset, outcome.astype(jnp.int32)

    @full_precision
    def step(self, state: EnvState, action, params: EnvParams) -> EnvState:
        """One action (id 0..729) for one robot; a finished episode is unchanged."""
        action = jnp.asarray(action, jnp.int32)
        skip, outcome = self.instant(state, action)
        new = jax.lax.cond(
            skip, lambda s: s, lambda s: self._act(s, action, params), state
        )
        return new.replace(outcome=jnp.where(skip, outcome, new.outcome))


@partial(jax.jit, static_argnums=0)
def rollout(env: StandupEnv, key, actions, params):
    """Play one action sequence [T] from reset; returns the stacked states."""
    state = env.reset(key, params)

    def body(s, a):
        s = env.step(s, a, params)
        return s, (s.obs, s.outcome, s.data.qpos[2], s.periods)

    return jax.lax.scan(body, state, actions)


def batch_rollout(env: StandupEnv, keys, actions, params, batched_params=False):
    """vmap of `rollout` over robots: keys [B, 2], actions [B, T]. With
    `batched_params`, every leaf of params has a leading batch axis (faults or
    perturbations per robot); otherwise one params serves the whole batch."""
    axes = 0 if batched_params else None
    return jax.vmap(lambda k, a, p: rollout(env, k, a, p), in_axes=(0, 0, axes))(
        keys, actions, params
    )
