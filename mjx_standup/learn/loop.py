"""Batched ε-greedy Q-learning on the pipe: B episodes with one Q, one jitted batch.

One *batch* = B episodes of at most `max_steps` actions, played with the same Q.
Every episode starts in the initial state (`start_states`); each step maps a
robot's observation to a state id (mapper.py), picks an ε-greedy action from Q (all
729 increment actions), steps the environment, maps the result, and records (s, a,
r, s', done) in a [T, B] record. An episode ends at a terminal state (goal,
fallen, collided, far) or at the step cap; later steps are padding. On MJX the
episodes stream through a fixed set of simulated robots one control period at a
time, so no robot waits for another (`_stream_fn`; `_episode_fn` is the lockstep
program, kept as the reference). After the batch its transitions update Q
once (qlearn.update: duplicates averaged) and are added to the observation counts.

The schedule is a function of the episodes played, whatever the batch size (the
paper's: α and ε ×0.999 per 40 episodes while > 0.1, `decay_every`): episode e of
the run learns with α(e) and explores with ε(e) after e // 40 decays
(`schedule`). `decay_every=None` decays once per batch instead. The reference's
ε-greedy explorer also multiplied ε by 0.999 on every action it chose, with no
floor: `epsilon_action_decay=0.999` (counted over the actions of earlier batches
and the robot's own).

Episodes may start from a prefix of the scripted stand-up (docs/PROTOCOL.md): robot b
plays SCRIPTED[:i] first, with P(i) = (n − i) / (n(n+1)/2) over i = 0..n−1; as in
the reference those steps are played but not recorded in Q or the counts
(`record_prefix=True` records them). Before learning, Q is initialised to 10 and
the scripted trajectories (of `warm_episodes` perturbed robots, or one batch) are
replayed `warm_passes` times with α = 1, so the scripted path is known first
(`warm_start`); as in the reference they write Q only (`warm_counts=True` adds them
to the counts).

Rewards are named terms: goal 1000, fallen/collided/far −100, every other step +1
(the paper; the reference used −1: `step=-1`).

Every batch uses the key fold_in(key(seed), batch index): a resumed run replays
exactly what an uninterrupted one would.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec as P

from mjx_standup import shard
from mjx_standup.learn import counts as M
from mjx_standup.learn import qlearn
from mjx_standup.learn.mapper import INIT_STATE, HostMapper, StateTable, map_states
from mjx_standup.sim import constants as C
from mjx_standup.sim import robots as rb
from mjx_standup.sim.env import EnvParams, StandupEnv, per_robot
from mjx_standup.sim.faults import parse_fault
from mjx_standup.sim.scripted import SCRIPTED

# Episode end codes, per robot.
CAP, GOAL, FALLEN, COLLIDED, FAR, RESET = 0, 1, 2, 3, 4, 5
END_NAMES = ("cap", "goal", "fallen", "collided", "far", "reset")


class Episodes(NamedTuple):
    """The record of B episodes, each field [T, B] (step t, robot b). Steps after
    a robot's episode ended are padding with `valid` False."""

    s: jax.Array  # int32 state id before the step
    a: jax.Array  # int32 action taken
    r: jax.Array  # float32 reward
    s_next: jax.Array  # int32 state id after the step
    done: jax.Array  # bool: the step ended the episode
    valid: jax.Array  # bool: the robot's episode was still running
    code: jax.Array  # int32 end code of the step (CAP: the episode goes on)
    scripted: jax.Array  # bool: a scripted prefix step (not the learner's choice)

    @classmethod
    def empty(cls, steps: int, batch: int, xp=jnp) -> Episodes:
        dtypes = (xp.int32, xp.int32, xp.float32, xp.int32, bool, bool, xp.int32, bool)
        return cls(*(xp.zeros((steps, batch), dt) for dt in dtypes))

    def learned(self, record_prefix: bool = False):
        """[T, B] bool: the steps that update Q and the counts."""
        return self.valid if record_prefix else self.valid & ~self.scripted

    def map(self, f) -> Episodes:
        """Apply f to every field."""
        return Episodes(*(f(x) for x in self))


@dataclasses.dataclass(frozen=True)
class Rewards:
    goal: float = 1000.0
    fallen: float = -100.0
    collided: float = -100.0
    far: float = -100.0
    step: float = 1.0


@dataclasses.dataclass(frozen=True)
class LearnShape:
    """The sizes of a learning run: they fix the compiled programs' shapes."""

    episodes: int = 100_000
    batch: int = 4096
    max_steps: int = 30
    counts_capacity: int = 1 << 22  # rows the counts table may grow to
    warm_passes: int = 5
    # Scripted trajectories the warm start plays (the reference recorded 50);
    # 0: one batch of `batch` robots (the same program as learning).
    warm_episodes: int = 0
    checkpoint_every: int = 10  # batches
    # How MJX plays a batch (`play`); neither changes a result, so a resumed run
    # may change them (EXECUTION_FIELDS): robots simulated (0: one per episode),
    # and the lockstep program instead of streaming.
    slots: int = 0
    lockstep: bool = False


EXECUTION_FIELDS = ("slots", "lockstep")


@dataclasses.dataclass(frozen=True)
class LearnParams:
    """The values of a learning run: numbers and rules, no shapes."""

    seed: int = 0
    prefix_starts: bool = True
    joint_noise_deg: float = 2.0  # initial joint noise of every episode
    alpha: float = 0.5
    gamma: float = 0.9
    epsilon: float = 0.15
    rewards: Rewards = dataclasses.field(default_factory=Rewards)
    # The schedule (module docstring): decays every `decay_every` episodes (None:
    # every batch) by `decay` while above `floor`; ε also ×`epsilon_action_decay`
    # per chosen action (the reference's explorer: 0.999; 1: off).
    decay_every: int | None = 40
    decay: float = 0.999
    floor: float = 0.1
    epsilon_action_decay: float = 1.0
    record_prefix: bool = False  # record the scripted prefix steps (reference: no)
    warm_counts: bool = False  # add the warm-start transitions to M (reference: no)
    # The robot learns with this fault (sim.faults; "none": the paper): learning
    # again on a faulty robot, the paper's future-work outer loop.
    fault: str = "none"


@dataclasses.dataclass(frozen=True)
class LearnConfig(LearnShape, LearnParams):
    """Every learning setting (flat, as config.json stores it)."""

    @property
    def shape(self) -> LearnShape:
        return LearnShape(
            **{f.name: getattr(self, f.name) for f in dataclasses.fields(LearnShape)}
        )

    @property
    def params(self) -> LearnParams:
        return LearnParams(
            **{f.name: getattr(self, f.name) for f in dataclasses.fields(LearnParams)}
        )

    def validate(self) -> None:
        for name in (
            "episodes",
            "batch",
            "max_steps",
            "counts_capacity",
        ):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be ≥ 1, got {getattr(self, name)}")
        parse_fault(self.fault)  # FaultError (a ValueError) naming the problem
        if not self.joint_noise_deg >= 0:
            raise ValueError(f"joint_noise_deg must be ≥ 0, got {self.joint_noise_deg}")
        if (
            self.warm_passes < 0
            or self.warm_episodes < 0
            or self.checkpoint_every < 1
            or self.slots < 0
        ):
            raise ValueError(
                "warm_passes, warm_episodes and slots must be ≥ 0 and "
                "checkpoint_every ≥ 1"
            )
        if not (0 < self.alpha <= 1 and 0 <= self.gamma < 1 and 0 <= self.epsilon <= 1):
            raise ValueError("need 0 < alpha ≤ 1, 0 ≤ gamma < 1, 0 ≤ epsilon ≤ 1")
        for name, v in dataclasses.asdict(self.rewards).items():
            if not math.isfinite(v):
                raise ValueError(f"the {name} reward must be a finite number, got {v}")
        if self.decay_every is not None and self.decay_every < 1:
            raise ValueError(f"decay_every must be ≥ 1, got {self.decay_every}")
        if not (0 < self.decay <= 1 and 0 <= self.floor < 1):
            raise ValueError("need 0 < decay ≤ 1 and 0 ≤ floor < 1")
        if not 0 < self.epsilon_action_decay <= 1:
            raise ValueError("epsilon_action_decay must be in (0, 1]")

    def schedule(self, batch_index: int, actions_before: int = 0):
        """(α [B], ε [B]) of the episodes of batch `batch_index`: episode
        e = batch_index·B + b after e // decay_every decays (or batch_index with
        decay_every None), ε also × epsilon_action_decay^actions_before."""
        e = batch_index * self.batch + np.arange(self.batch)
        k = e // self.decay_every if self.decay_every else np.full(e.shape, batch_index)
        alpha = qlearn.decayed(self.alpha, self.decay, self.floor, k)
        eps = qlearn.decayed(self.epsilon, self.decay, self.floor, k)
        if self.epsilon_action_decay < 1:
            eps = (eps * self.epsilon_action_decay ** float(actions_before)).astype(
                np.float32
            )
        return alpha, eps

    @property
    def n_batches(self) -> int:
        return -(-self.episodes // self.batch)

    def q_params(self) -> qlearn.QParams:
        return qlearn.QParams.reference(
            alpha=self.alpha, gamma=self.gamma, epsilon=self.epsilon
        )


def prefix_probabilities(n: int = len(SCRIPTED)) -> np.ndarray:
    """P(start after i scripted steps) = (n − i) / (n(n+1)/2), i = 0..n−1."""
    i = np.arange(n)
    return (n - i) / (n * (n + 1) / 2)


def _terminal_code(sid, table: StateTable):
    return jnp.select(
        [
            sid == table.goal,
            sid == table.fallen,
            sid == table.collided,
            sid == table.far,
        ],
        [GOAL, FALLEN, COLLIDED, FAR],
        CAP,
    )


def start_states(k: int) -> jax.Array:
    """The states [k] that k episodes start in: the initial state
    (`mapper.INIT_STATE`), as the DTMC does, whatever the reset pose reads (its
    joint noise, a stuck encoder's zero). Mapped, a pose with the paper preset's
    ±2° initial joint noise lies farther than FAR_DISTANCE from every stored state
    for about 46 % of robots in the paper's pipe (the pipe stores the unperturbed
    reset pose only), so such an episode would start in far and end before its
    first action (σ's reset action in monitoring); after the first scripted
    action none of 256 such robots was far."""
    return jnp.full(k, INIT_STATE, jnp.int32)


def _reward(code, rw: Rewards):
    return jnp.select(
        [code == GOAL, code == FALLEN, code == COLLIDED, code == FAR],
        [rw.goal, rw.fallen, rw.collided, rw.far],
        rw.step,
    ).astype(jnp.float32)


def _streams(keys, start_mode):
    """Per robot: (reset key, action key, prefix length). start_mode 0: no prefix,
    1: a random prefix (prefix_probabilities), 2: the whole scripted sequence."""
    n = len(SCRIPTED)
    probs = jnp.asarray(prefix_probabilities(n), jnp.float32)
    sub = jax.vmap(lambda k: jax.random.split(k, 3))(keys)
    k_reset, k_prefix, k_act = sub[:, 0], sub[:, 1], sub[:, 2]
    start = jax.vmap(lambda k: jax.random.choice(k, n, p=probs))(k_prefix)
    start = jnp.select([start_mode == 0, start_mode == 1], [0, start], n)
    return k_reset, k_act, start


def _choose(values, group, sid, k_act, t, epsilon, sample_mode, start, action_decay):
    """The actions [B] of step t (one for all, or [B]): the scripted step while
    t < start, else ε-greedy
    on the rows (sample_mode 0; the reset action excluded; robot b explores with
    ε[b]·action_decay^(t − start)) or a draw from them (sample_mode 1: rows are σ)."""
    scripted = jnp.asarray(SCRIPTED, jnp.int32)
    rows = values[group, sid]
    allowed = jnp.ones(rows.shape, bool).at[:, C.RESET_ACTION].set(False)
    k_t = jax.vmap(jax.random.fold_in)(k_act, jnp.broadcast_to(t, sid.shape))
    own = jnp.maximum(t - start, 0).astype(jnp.float32)
    eps = epsilon * jnp.power(action_decay, own)

    def greedy(_):
        return jax.vmap(
            lambda k, r, m, e: qlearn.epsilon_greedy(k, r[None], e, m[None])[0]
        )(k_t, rows, allowed, eps)

    def sampled(_):
        logp = jnp.log(jnp.maximum(rows, 0.0))
        return jax.vmap(jax.random.categorical)(k_t, logp).astype(jnp.int32)

    # Only the mode's own draws are made (both from k_t, so either is the same
    # whether or not the other is computed).
    chosen = jax.lax.cond(sample_mode == 1, sampled, greedy, None)
    return jnp.where(t < start, scripted[jnp.minimum(t, len(SCRIPTED) - 1)], chosen)


def _ending(a, sid2, table, rewards):
    """(end code, reward) [B] of a step that took actions a to states sid2."""
    code = jnp.where(a == C.RESET_ACTION, RESET, _terminal_code(sid2, table))
    return code, _reward(code, rewards)


@functools.lru_cache(maxsize=8)
def _episode_fn(env: StandupEnv, max_steps: int, rewards: Rewards, mesh=None):
    """Jitted: (keys, values, group, ε [B], modes, ε decay, table, grid, params) ->
    the [T, B] `Episodes` record.

    One program serves learning and monitoring. Robot b uses its own key (reset,
    prefix draw, action draws), its own EnvParams (faults and perturbations per
    robot) and the action table `values[group[b]]` ([G, S, 730]):
    `sample_mode` 0 picks ε-greedy actions on Q (the reset action excluded),
    1 samples from a stochastic policy σ (rows are probabilities; choosing the
    reset action, which σ gives a state with no tried action, ends the episode
    with code RESET: that step is no observation and must not be counted).

    With a device `mesh` (mjx_standup.shard) the program is a `shard_map` over
    the robot axis: every device plays its own B / n robots to their end (its own
    `while_loop`, stopping when its robots are done) with no collective at all;
    keys, group and params come sharded, values, table and grid replicated, and
    the records leave sharded along B.
    """
    reset = jax.vmap(env.reset)
    step = jax.vmap(env.step)

    def run(keys, values, group, epsilon, sample_mode, start_mode, action_decay,
            table, grid, params):  # fmt: skip
        k_reset, k_act, start = _streams(keys, start_mode)
        state = reset(k_reset, params)
        local = keys.shape[0]  # this device's robots (all of them unsharded)
        sid = start_states(local)
        alive = jnp.ones(local, bool)

        def body(carry):
            state, sid, alive, t, rec = carry
            a = _choose(
                values, group, sid, k_act, t, epsilon, sample_mode, start,
                action_decay,
            )  # fmt: skip
            nxt = step(state, a, params)
            sid2 = map_states(table, grid, nxt.obs, nxt.outcome)
            code, r = _ending(a, sid2, table, rewards)
            done = code != CAP
            row = Episodes(sid, a, r, sid2, done, alive, code, t < start)
            rec = Episodes(*(buf.at[t].set(x) for buf, x in zip(rec, row)))
            return nxt, sid2, alive & ~done, t + 1, rec

        # A while_loop rather than a scan: the batch stops as soon as every episode
        # has ended (under vmap, finished robots would otherwise still be simulated).
        carry = (state, sid, alive, jnp.int32(0), Episodes.empty(max_steps, local))
        carry = jax.lax.while_loop(
            lambda c: (c[3] < max_steps) & jnp.any(c[2]), body, carry
        )
        return carry[4]

    robots, shared = P(shard.AXIS), P()
    in_specs = (robots, shared, robots, robots) + (shared,) * 5 + (robots,)
    return shard.program(run, mesh, in_specs, P(None, shard.AXIS))


class Handoff(NamedTuple):
    """The robots of a streamed MJX program that stopped at the end of an action
    with their episode going on (`_stream_fn`'s `tail`), one row per robot slot:
    what MuJoCo C needs to play the rest of their episodes (`_finish_c`)."""

    parked: jax.Array  # [k] bool: this slot's episode goes on elsewhere
    ep: jax.Array  # [k] int32: its episode (index into this device's batch)
    t: jax.Array  # [k] int32: its next step
    sid: jax.Array  # [k] int32: its state id
    qpos: jax.Array  # [k, nq]
    qvel: jax.Array  # [k, nv]
    ctrl: jax.Array  # [k, nu]
    warmstart: jax.Array  # [k, nv] the constraint solver's warm start
    goal: jax.Array  # [k, 18]
    setpoint: jax.Array  # [k, 18]
    speed: jax.Array  # [k, 18]
    peak: jax.Array  # [k]
    steps: jax.Array  # [k] int32


@functools.lru_cache(maxsize=8)
def _stream_fn(env: StandupEnv, max_steps: int, rewards: Rewards, slots: int,
               mesh=None):  # fmt: skip
    """Jitted, same arguments and `Episodes` record as `_episode_fn`, with no
    lockstep: `slots` robots (per device) play the B episodes, one control period
    (`StandupEnv.advance`) per loop iteration. A robot whose action has ended
    records its step and picks its next action at once; a robot whose episode has
    ended takes the next episode not yet started (reset from that episode's key and
    params). So no robot waits for the slowest of the batch, neither within an
    action nor within an episode, and the loop ends when the last episode does.

    Every episode depends only on its own key, params and the action table, as
    in `_episode_fn`, so both programs give the same record (tested).

    The program returns (record, `Handoff`), and takes `tail` (an int32 operand,
    so that one compiled program serves every tail): with `tail` > 0, once every
    episode has started and at most `tail` robots (per device) still play, each
    of them stops at the end of its current action, its episode unfinished, and
    the loop ends when all have; their records hold the steps played so far. An
    iteration costs the same for 2,048 robots whether all of them or a few still
    play, so a batch's last long episodes (the 30-action cap) would otherwise keep
    the whole program running for them. With `tail` 0 no robot is ever parked
    (one is only when its episode goes on while none plays, which cannot be) and
    the Handoff says so."""
    reset = jax.vmap(env.reset)
    begin = jax.vmap(env.begin)
    advance = jax.vmap(env.advance)
    finish = jax.vmap(env.finish)
    instant = jax.vmap(env.instant)

    def run(keys, values, group, epsilon, sample_mode, start_mode, action_decay,
            table, grid, params, tail):  # fmt: skip
        k_reset, k_act, start = _streams(keys, start_mode)
        n = keys.shape[0]  # this device's episodes
        k = min(slots, n)

        def decide(go, state, move, a, skip, ep, sid, t):
            """The robots `go` choose and begin their episode's next action."""
            p = rb.take(params, ep)
            a2 = _choose(
                values, group[ep], sid, k_act[ep], t, epsilon[ep], sample_mode,
                start[ep], action_decay,
            )  # fmt: skip
            skip2, _ = instant(state, a2)
            started, move2 = begin(state, a2, p)
            state = rb.where(go & ~skip2, started, state)
            move = rb.where(go, move2, move)
            return state, move, jnp.where(go, a2, a), jnp.where(go, skip2, skip)

        ep = jnp.arange(k)
        state = reset(k_reset[:k], rb.take(params, ep))
        sid = start_states(k)
        t = jnp.zeros(k, jnp.int32)
        busy = jnp.ones(k, bool)
        _, move = begin(state, jnp.zeros(k, jnp.int32), rb.take(params, ep))  # shape
        a, skip = jnp.zeros(k, jnp.int32), jnp.zeros(k, bool)
        state, move, a, skip = decide(busy, state, move, a, skip, ep, sid, t)
        carry = (state, move, a, skip, sid, t, ep, busy, jnp.int32(k),
                 jnp.zeros(k, bool), Episodes.empty(max_steps, n))  # fmt: skip

        def body(c):
            state, move, a, skip, sid, t, ep, busy, next_ep, parked, rec = c
            p = rb.take(params, ep)
            # One control period for every robot in the middle of an action.
            physics = busy & ~skip & move.going
            moved, move2 = advance(state, move, p)
            state = rb.where(physics, moved, state)
            move = rb.where(physics, move2, move)
            # Actions that ended: their outcome, the step's record.
            over = busy & (skip | ~move.going)
            _, skipped = instant(state, a)
            ended = rb.where(
                skip, state.replace(outcome=skipped), finish(state, move, a, p)
            )
            state = rb.where(over, ended, state)
            sid2 = map_states(table, grid, state.obs, state.outcome)
            code, r = _ending(a, sid2, table, rewards)
            done = code != CAP
            row = Episodes(sid, a, r, sid2, done, over, code, t < start[ep])
            t_row = jnp.where(over, t, max_steps)  # out of range: not written
            rec = Episodes(
                *(buf.at[t_row, ep].set(x, mode="drop") for buf, x in zip(rec, row))
            )
            t = t + over
            sid = jnp.where(over, sid2, sid)
            finished = over & (done | (t >= max_steps))
            # Finished robots take the episodes not yet started, in order.
            new_ep = next_ep + jnp.cumsum(finished) - 1
            take = finished & (new_ep < n)
            ep = jnp.where(take, new_ep, ep)
            next_ep = next_ep + jnp.sum(take).astype(jnp.int32)
            busy = (busy & ~finished) | take

            def fresh(args):
                state, sid = args
                new = reset(k_reset[ep], rb.take(params, ep))
                return rb.where(take, new, state), jnp.where(take, INIT_STATE, sid)

            state, sid = jax.lax.cond(jnp.any(take), fresh, lambda x: x, (state, sid))
            t = jnp.where(take, 0, t)
            # Every robot whose action ended (and episode goes on) acts again,
            # but in the tail (`tail`) it stops there instead.
            go = (over & ~finished) | take
            handing = (next_ep >= n) & (jnp.sum(busy) <= tail)
            park = go & ~take & handing
            go, busy, parked = go & ~park, busy & ~park, parked | park
            state, move, a, skip = decide(go, state, move, a, skip, ep, sid, t)
            return state, move, a, skip, sid, t, ep, busy, next_ep, parked, rec

        carry = jax.lax.while_loop(lambda c: jnp.any(c[7]), body, carry)
        state, _, _, _, sid, t, ep, _, _, parked, rec = carry
        d = state.data
        return rec, Handoff(
            parked, ep, t, sid, d.qpos, d.qvel, d.ctrl, d.qacc_warmstart,
            state.goal, state.setpoint, state.speed, state.peak, state.steps,
        )  # fmt: skip

    robots, shared = P(shard.AXIS), P()
    in_specs = (robots, shared, robots, robots) + (shared,) * 5 + (robots, shared)
    out_specs = (P(None, shard.AXIS), P(shard.AXIS))
    return shard.program(rb.full_precision(run), mesh, in_specs, out_specs)


def play(
    env,
    keys,
    values,
    group,
    params,
    table,
    grid,
    *,
    max_steps: int,
    rewards: Rewards = Rewards(),
    epsilon=0.0,
    sample_mode: int = 0,
    start_mode: int = 0,
    action_decay: float = 1.0,
    slots: int | None = None,
    lockstep: bool = False,
):
    """The `Episodes` record ([T, B] per field) of B episodes: keys [B], values
    [G, S, 730], group [B], params per robot (`per_robot`), ε one number or one
    per robot.

    The episodes run in chunks of `robots.chunk_size(B)` rounded up to a multiple of the
    device count (every chunk padded to that size, so one compiled program serves
    them all), each chunk sharded over the devices (mjx_standup.shard). On MJX a
    chunk streams through `slots` simulated robots (None: one per episode), one
    control period at a time (`_stream_fn`); `lockstep=True` plays it with one
    robot per episode, every action of the batch waiting for the slowest robot
    (`_episode_fn`). Each episode depends only on its own key and params, so
    neither chunking, sharding, slots nor lockstep changes a result.
    """
    batch = int(jnp.shape(group)[0])
    eps = jnp.broadcast_to(jnp.asarray(epsilon, jnp.float32), (batch,))
    backend = getattr(env, "backend", "mjx")
    if backend == "hybrid":
        return _play_hybrid(
            env, keys, values, group, params, table, grid, eps,
            dict(
                max_steps=max_steps, rewards=rewards, sample_mode=sample_mode,
                start_mode=start_mode, action_decay=action_decay, slots=slots,
                lockstep=lockstep,
            ),
        )  # fmt: skip
    if backend == "mujoco":
        return _play_c(
            env, keys, values, group, params, table, grid, max_steps, rewards,
            eps, sample_mode, start_mode, action_decay,
        )  # fmt: skip
    rec, _ = _play_mjx(
        env, keys, values, group, params, table, grid, eps, max_steps, rewards,
        sample_mode, start_mode, action_decay, slots, lockstep,
    )  # fmt: skip
    return rec


def _play_mjx(env, keys, values, group, params, table, grid, eps, max_steps,
              rewards, sample_mode, start_mode, action_decay, slots, lockstep,
              tail: float = 0.0):  # fmt: skip
    """`play` on MJX: (record, handed) where, with `tail` > 0 (a fraction of each
    device's robots, `_stream_fn`), `handed` is (the robots [h] of the batch whose
    episodes stopped unfinished, their `Handoff` rows as NumPy) or None."""
    batch = int(jnp.shape(group)[0])
    size = shard.padded(rb.chunk_size(batch))
    tail_n = 0
    if lockstep:
        fn = _episode_fn(env, max_steps, rewards, shard.mesh())
    else:
        per_device = _slots_per_device(size, slots)
        tail_n = math.ceil(tail * per_device)
        fn = _stream_fn(env, max_steps, rewards, per_device, shard.mesh())
    group = jnp.asarray(group, jnp.int32)
    scalars = (jnp.int32(sample_mode), jnp.int32(start_mode), jnp.float32(action_decay))
    shared = shard.put_replicated((values, table, grid))
    parts, handed = [], []
    for lo in range(0, batch, size):
        idx = jnp.minimum(jnp.arange(lo, lo + size), batch - 1)  # pad: repeat last
        p = jax.tree_util.tree_map(lambda x, i=idx: x[i], params)
        k, g, e, p = shard.put_batch((keys[idx], group[idx], eps[idx], p))
        if lockstep:
            out = fn(k, shared[0], g, e, *scalars, *shared[1:], p)
        else:
            out, h = fn(k, shared[0], g, e, *scalars, *shared[1:], p, jnp.int32(tail_n))
            if tail_n:
                handed.append((lo, size, h))
        parts.append(out)
    if len(parts) == 1 and size == batch:
        rec = Episodes(*parts[0])
    else:
        rec = Episodes(
            *(
                jnp.concatenate([part[k] for part in parts], axis=1)[:, :batch]
                for k in range(len(parts[0]))
            )
        )
    if jax.process_count() > 1:
        # Several hosts: every host gets the whole batch's records once per batch
        # and updates its own (identical) Q and counts from them.
        rec = rec.map(lambda x: jnp.asarray(shard.to_host(x)))
    return rec, _handed(handed, batch) if tail_n else None


def _handed(chunks, batch: int):
    """(robots [h] of the batch, `Handoff` rows [h] as NumPy) of the slots that
    stopped unfinished in each chunk (lo, size, Handoff): a slot's episode index
    is within its device's share of the chunk."""
    robots, rows = [], []
    devices = shard.count()
    for lo, size, h in chunks:
        h = Handoff(*(shard.to_host(x) for x in h))
        per_device = size // devices
        slots = len(h.parked) // devices
        device = np.arange(len(h.parked)) // slots
        b = lo + device * per_device + h.ep
        keep = h.parked & (b < batch)  # a padding robot repeats the last one
        robots.append(b[keep])
        rows.append(Handoff(*(x[keep] for x in h)))
    return np.concatenate(robots), Handoff(*(np.concatenate(x) for x in zip(*rows)))


@jax.jit
def _c_start(keys, joint_noise, start_mode):
    from mjx_standup.sim.env import initial_noise

    k_reset, k_act, start = _streams(keys, start_mode)
    noise, _ = jax.vmap(initial_noise)(k_reset, joint_noise)
    return noise, k_act, start


_c_choose = jax.jit(_choose)


_c_ending = jax.jit(_ending, static_argnames=("rewards",))
# The MuJoCo C rollouts' state mapping: a k-d tree on the host, the same ids as
# `map_states` (mapper.HostMapper).
_c_mapper = HostMapper()
# The MJX half's tail (`_finish_c`) maps in another thread, with its own tree.
_tail_mapper = HostMapper()


def _c_map(table, grid, obs, outcome, a, rewards, mapper=_c_mapper):
    sid2 = mapper(table, grid, obs, outcome)
    code, r = _c_ending(a, sid2, table, rewards)
    return sid2, code, r


def _play_c(env, keys, values, group, params, table, grid, max_steps, rewards,
            epsilon, sample_mode, start_mode, action_decay):  # fmt: skip
    """`play` on the MuJoCo C backend (`sim.cpu_batch.CpuEnv`): the physics of all
    robots in one `CpuBatch`, the same key streams, action choices, mapping and
    rewards as the MJX program (shared functions, jitted on the host), stepping
    only the robots whose episode goes on. Records of ended robots are padding
    (valid = False), as in the MJX program."""
    batch = int(np.shape(group)[0])
    keys = jnp.asarray(keys)
    params = jax.tree_util.tree_map(np.asarray, params)
    noise, k_act, start = _c_start(keys, jnp.asarray(params.joint_noise), start_mode)
    sim = env.batch(batch, fault=params.fault, friction=params.friction_scale)
    sim.reset(env.initial_qpos(np.asarray(noise)))
    values = jnp.asarray(values)
    group = jnp.asarray(group, jnp.int32)
    sid = start_states(batch)
    alive = np.ones(batch, bool)
    rec = Episodes.empty(max_steps, batch, xp=np)
    eps, mode = jnp.asarray(epsilon, jnp.float32), jnp.int32(sample_mode)
    decay = jnp.float32(action_decay)
    start_h = np.asarray(start)
    physics, steps = 0.0, 0
    for t in range(max_steps):
        if not alive.any():
            break
        steps += 1
        a = _c_choose(values, group, sid, k_act, jnp.int32(t), eps, mode, start, decay)
        a_host = np.asarray(a)
        t0 = time.perf_counter()
        sim.step(a_host, active=alive)
        physics += time.perf_counter() - t0
        sid2, code, r = _c_map(table, grid, sim.obs(), sim.outcome, a, rewards)
        code_h = np.asarray(code)
        done = code_h != CAP
        row = Episodes(
            np.asarray(sid), a_host, np.asarray(r), np.asarray(sid2), done, alive,
            code_h, t < start_h,
        )  # fmt: skip
        for buf, x in zip(rec, row):
            buf[t] = x
        sid = sid2
        alive = alive & ~done
    # Where the time went (the JAX steps and the mapping are the rest).
    env.last_physics = dict(action_steps=steps, physics_s=physics)
    return rec.map(jnp.asarray)


def _finish_c(env, rec: Episodes, handed, keys, values, group, params, table,
              grid, eps, pad_to: int, max_steps, rewards, sample_mode,
              start_mode, action_decay) -> Episodes:  # fmt: skip
    """`rec` (the MJX record of these keys, ...) with the episodes that `handed`
    (`_play_mjx`'s robots and `Handoff` rows) stopped unfinished played to their
    end on MuJoCo C (`CpuEnv` `env`): each robot from its MJX state at the end of
    its last action (`CpuBatch.restore`), its next step and state id, with its
    own key's action draws, as `_play_c` plays (random faults' offsets from a
    stream seeded by the robot's key). The C batch is padded to `pad_to` robots
    (the most a batch can hand over) so that the small jitted steps compile once."""
    robots, h = handed
    n = len(robots)
    m = max(pad_to, n)
    pad = np.concatenate([np.arange(n), np.zeros(m - n, np.int64)])
    idx = np.asarray(robots)[pad]
    h = Handoff(*(np.asarray(x)[pad] for x in h))
    keys_h = jnp.asarray(np.asarray(keys)[idx])
    params_h = jax.tree_util.tree_map(lambda x: np.asarray(x)[idx], params)
    _, k_act, start = _c_start(keys_h, jnp.asarray(params_h.joint_noise), start_mode)
    seeds = [int.from_bytes(np.asarray(k).tobytes(), "little") for k in keys_h]
    sim = env.batch(
        m, fault=params_h.fault, friction=params_h.friction_scale, seeds=seeds
    )
    sim.restore(
        h.qpos, h.qvel, h.ctrl, h.warmstart, h.peak, h.goal, h.setpoint, h.speed,
        h.steps,
    )  # fmt: skip
    out = rec.map(np.array)  # a writable host copy
    vals, gidx = _tables_of(values, np.asarray(group)[idx])
    e = jnp.asarray(np.asarray(eps)[idx], jnp.float32)
    mode, decay = jnp.int32(sample_mode), jnp.float32(action_decay)
    t, sid = h.t.astype(np.int32), jnp.asarray(h.sid)
    alive = (np.arange(m) < n) & (t < max_steps)
    start_h = np.asarray(start)
    while alive.any():
        a = _c_choose(vals, gidx, sid, k_act, jnp.asarray(t), e, mode, start, decay)
        a_host = np.asarray(a)
        sim.step(a_host, active=alive)
        sid2, code, r = _c_map(
            table, grid, sim.obs(), sim.outcome, a, rewards, _tail_mapper
        )
        code_h = np.asarray(code)
        done = code_h != CAP
        row = (
            np.asarray(sid), a_host, np.asarray(r), np.asarray(sid2), done, alive,
            code_h, t < start_h,
        )  # fmt: skip
        at, b = t[alive], idx[alive]
        for buf, x in zip(out, row):
            buf[at, b] = x[alive]
        t = t + alive
        sid = jnp.where(jnp.asarray(alive), sid2, sid)
        alive = alive & ~done & (t < max_steps)
    return out


def _host_device():
    """JAX's CPU device, where the MuJoCo C half of a hybrid batch runs its small
    programs (action choice, state mapping) so that they never queue behind the
    MJX half's long program on the accelerator; None where JAX has no CPU
    platform (JAX_PLATFORMS without cpu)."""
    try:
        return jax.devices("cpu")[0]
    except RuntimeError:
        return None


def _play_hybrid(env, keys, values, group, params, table, grid, eps, kw):
    """`play` on a `HybridEnv`: the first `env.mjx_split(B)` robots on MJX, in a
    thread of their own (its compile and dispatch; the program then runs on the
    accelerator; with `env.tail`, then the rest of its last long episodes on
    MuJoCo C), the rest on MuJoCo C in this thread at the same time, their JAX
    steps on the CPU device; the record is both halves side by side, each
    robot's columns those its backend gives alone. `env.last_split` tells how
    long each half took (seconds, until its record was ready)."""
    import concurrent.futures
    import contextlib

    batch = int(np.shape(group)[0])
    k = env.mjx_split(batch)
    tail = getattr(env, "tail", 0.0)
    t0 = time.perf_counter()
    if k == 0 or (k == batch and not tail):  # all on one backend, as it plays
        sub = env.cpu if k == 0 else env.mjx
        rec = play(sub, keys, values, group, params, table, grid, epsilon=eps, **kw)
        jax.block_until_ready(rec)
        s = time.perf_counter() - t0
        env.last_split = dict(
            mjx_robots=k, mujoco_robots=batch - k, mjx_s=s if k else 0.0,
            mujoco_s=0.0 if k else s,
        )  # fmt: skip
        return rec

    def part(x, lo, hi):
        return jax.tree_util.tree_map(lambda a: a[lo:hi], x)

    c_kw = {n: v for n, v in kw.items() if n not in ("slots", "lockstep")}
    # The host half's inputs, copied to the CPU before the MJX half is queued
    # (a copy after it would wait for it): only the value tables its robots use.
    host = _host_device()
    host_in = None
    if k < batch:
        host_in = (
            *_tables_of(values, np.asarray(group)[k:]),
            part(keys, k, batch),
            part(params, k, batch),
            eps[k:],
            table,
            grid,
        )
        if host is not None:
            host_in = jax.device_put(host_in, host)
    t0 = time.perf_counter()

    def mjx_half():
        args = (
            part(keys, 0, k), values, part(group, 0, k), part(params, 0, k),
            table, grid, eps[:k],
        )  # fmt: skip
        rec, handed = _play_mjx(
            env.mjx, *args, kw["max_steps"], kw["rewards"], kw["sample_mode"],
            kw["start_mode"], kw["action_decay"], kw["slots"], kw["lockstep"],
            tail=tail,
        )  # fmt: skip
        jax.block_until_ready(rec)
        mjx_s = time.perf_counter() - t0
        n = 0 if handed is None else len(handed[0])
        if n:
            cap = tail_capacity(env, k, kw["slots"])
            rec = _finish_c(env.cpu, rec, handed, *args, cap, **c_kw)
            rec = rec.map(jnp.asarray)
        return rec, mjx_s, n, time.perf_counter() - t0 - mjx_s

    c_rec, c_s, physics = None, 0.0, {}
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        mjx_future = pool.submit(mjx_half)
        if host_in is not None:
            v, g, kk, p, e, tb, gr = host_in
            where = (
                contextlib.nullcontext() if host is None else jax.default_device(host)
            )
            with where:
                c_rec = _play_c(env.cpu, kk, v, g, p, tb, gr, epsilon=e, **c_kw)
            c_rec = c_rec.map(np.asarray)
            c_s = time.perf_counter() - t0
            physics = dict(
                mujoco_physics_s=env.cpu.last_physics["physics_s"],
                mujoco_action_steps=env.cpu.last_physics["action_steps"],
            )
        mjx_rec, mjx_s, handed, tail_s = mjx_future.result()
    env.last_split = dict(
        mjx_robots=k, mujoco_robots=batch - k, mjx_s=mjx_s, mujoco_s=c_s,
        **(dict(tail_robots=handed, tail_s=tail_s) if tail else {}),
        **physics,
    )  # fmt: skip
    if c_rec is None:
        return mjx_rec
    return Episodes(
        *(jnp.concatenate([a, jnp.asarray(b)], axis=1) for a, b in zip(mjx_rec, c_rec))
    )


def _slots_per_device(size: int, slots: int | None) -> int:
    """The robots each device simulates for a chunk of `size` episodes."""
    return max(1, min(size if slots is None else slots, size) // shard.count())


def tail_capacity(env, mjx_robots: int, slots: int | None = None) -> int:
    """The most robots the MJX half (`mjx_robots` episodes through `slots`) of a
    hybrid batch hands over to MuJoCo C: `HybridEnv.tail` of each device's
    robots, per chunk (`_play_mjx`)."""
    tail = getattr(env, "tail", 0.0)
    size = shard.padded(rb.chunk_size(mjx_robots))
    chunks = -(-mjx_robots // size)
    per_device = _slots_per_device(size, slots)
    return chunks * shard.count() * math.ceil(tail * per_device)


def _tables_of(values, group):
    """(the value tables [G', S, 730] that robots of `group` [b] use, each robot's
    index into them [b]): what the MuJoCo C half of a hybrid batch copies to the
    host (a monitoring batch has one table per scenario)."""
    used = np.unique(np.asarray(group))
    index = np.searchsorted(used, np.asarray(group))
    return jnp.asarray(values)[jnp.asarray(used)], jnp.asarray(index, jnp.int32)


def play_batch(env, cfg: LearnConfig, key, q, epsilon, table, grid, start_mode=None):
    """The `Episodes` record of one batch ([T, B] per field); ε one number or [B]."""
    params = EnvParams.default(
        parse_fault(cfg.fault), joint_noise=math.radians(cfg.joint_noise_deg)
    )
    if start_mode is None:
        start_mode = 1 if cfg.prefix_starts else 0
    return play(
        env,
        jax.random.split(key, cfg.batch),
        q[None],
        jnp.zeros(cfg.batch, jnp.int32),
        per_robot(params, cfg.batch),
        table,
        grid,
        max_steps=cfg.max_steps,
        rewards=cfg.rewards,
        epsilon=epsilon,
        start_mode=start_mode,
        action_decay=cfg.epsilon_action_decay,
        slots=cfg.slots or None,
        lockstep=cfg.lockstep,
    )


def episode_summary(rec: Episodes) -> dict:
    """Per batch: outcome counts, mean return and the longest episode's steps
    over the B episodes (a batch on MJX runs until its longest episode ends)."""
    r, valid = np.asarray(rec.r), np.asarray(rec.valid)
    ret = (r * valid).sum(0)
    _, last = _episode_end(rec)
    counts = {name: int((last == k).sum()) for k, name in enumerate(END_NAMES)}
    longest = int(valid.sum(0).max()) if valid.size else 0
    return dict(outcomes=counts, mean_return=float(ret.mean()), longest=longest)


def _episode_end(rec: Episodes) -> tuple[np.ndarray, np.ndarray]:
    """([B] the step each episode ended at, [B] its end code): the first valid
    step that ended it, or CAP at its last valid step."""
    done, valid, code = (np.asarray(x) for x in (rec.done, rec.valid, rec.code))
    ended = (done & valid).any(0)
    last_valid = np.maximum(valid.sum(0) - 1, 0)
    t = np.where(ended, np.argmax(done & valid, axis=0), last_valid)
    return t, np.where(ended, code[t, np.arange(code.shape[1])], CAP)


def episode_ends(rec: Episodes, top: int = 3) -> list[dict]:
    """Where the B episodes ended, the `top` most common first: each entry the
    end (END_NAMES), the step (1-based; for reset, the step at which σ chose
    it, no action played), the state the step started in, the action it took,
    and how many episodes ended so. An episode that hit the step cap ends at its
    last step. Ties in frequency go to the earlier step, then the lower state."""
    s, a = np.asarray(rec.s), np.asarray(rec.a)
    t, end = _episode_end(rec)
    b = np.arange(t.size)
    keys = np.stack([end, t, s[t, b], a[t, b]], axis=1).astype(np.int64)
    uniq, n = np.unique(keys, axis=0, return_counts=True)
    order = np.lexsort((uniq[:, 2], uniq[:, 1], -n))[:top]
    return [
        dict(
            end=END_NAMES[int(uniq[i, 0])],
            step=int(uniq[i, 1]) + 1,
            state=int(uniq[i, 2]),
            action=int(uniq[i, 3]),
            episodes=int(n[i]),
        )
        for i in order
    ]


@functools.partial(jax.jit, static_argnames=("record_prefix",))
def _apply(q, rec: Episodes, alpha, gamma, record_prefix: bool = False):
    """Q after the batch: every learned step with its episode's α (alpha [B])."""
    mask = rec.learned(record_prefix).reshape(-1)
    a_t = jnp.broadcast_to(alpha[None, :], rec.s.shape).reshape(-1)
    e = rec.map(lambda x: x.reshape(-1))
    return qlearn.update(q, e.s, e.a, e.r, e.s_next, e.done, a_t, gamma, mask)


def learn_batch(env, cfg: LearnConfig, key, q, counts: M.Counts, table, grid,
                batch_index: int, actions_before: int = 0):  # fmt: skip
    """One batch (the `batch_index`-th of the run, after `actions_before` chosen
    actions): play with ε of each episode, update Q with its α, add the counts.
    Returns (Q, counts, summary, actions chosen in this batch, (α, ε) [B])."""
    alpha, eps = cfg.schedule(batch_index, actions_before)
    rec = play_batch(env, cfg, key, q, jnp.asarray(eps), table, grid)
    q = _apply(q, rec, jnp.asarray(alpha), jnp.float32(cfg.gamma), cfg.record_prefix)
    mask = rec.learned(cfg.record_prefix)
    counts = M.add(counts, rec.s, rec.a, rec.s_next, mask.astype(jnp.float32),
                   limit=cfg.counts_capacity)  # fmt: skip
    chosen = int(np.sum(np.asarray(rec.valid & ~rec.scripted)))
    return q, counts, episode_summary(rec), chosen, (alpha, eps)


@functools.partial(jax.jit, static_argnames=("passes",))
def _replay(q, rec, gamma, passes: int):
    """`passes` replays of recorded episodes with α = 1, each backwards in time
    (step T-1 first, the B robots of a step as one batched update)."""
    steps = rec.s.shape[0]

    def one(i, q):
        t = steps - 1 - (i % steps)
        e = rec.map(lambda x: x[t])
        return qlearn.update(q, e.s, e.a, e.r, e.s_next, e.done, 1.0, gamma, e.valid)

    return jax.lax.fori_loop(0, passes * steps, one, q)


def warm_start(env, cfg: LearnConfig, q, table, grid, key):
    """Q after replaying scripted trajectories with α = 1 (the reference: recorded 50
    times, replayed 5 times), and those transitions for the counts. Here
    `cfg.warm_episodes` perturbed robots (0: one batch of `cfg.batch`, the same
    compiled program as learning) play the whole scripted sequence (its first
    `max_steps` steps), replayed `warm_passes` times. Under `hybrid` a set
    `warm_episodes` plays on its MuJoCo C half alone (no MJX program compiled for
    a shape used once). Each replay runs backwards in time, so one pass carries
    the goal reward along the whole trajectory (a forward or all-at-once replay
    moves it one step per pass: 5 passes would leave the first steps of a
    14-step stand-up at their initial value)."""
    if cfg.warm_episodes:
        cfg = dataclasses.replace(cfg, batch=cfg.warm_episodes)
        if getattr(env, "backend", None) == "hybrid":
            env = env.cpu
    rec = play_batch(env, cfg, key, q, 0.0, table, grid, start_mode=2)
    q = _replay(q, rec, jnp.float32(cfg.gamma), cfg.warm_passes)
    e = rec.map(lambda x: x.reshape(-1))
    return q, (e.s, e.a, e.s_next, e.valid)
