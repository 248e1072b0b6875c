"""The state-action "pipe" around the scripted stand-up: the discretized state space.

After the reference implementation (docs/PROTOCOL.md, "Pipe"): for every prefix
length t of the scripted sequence, play the prefix, then each non-null increment
action once; repeat R times.
Our repetitions differ by seeded perturbations of the start (uniform initial joint
noise of ±`joint_noise_deg` and a sliding-friction factor in 1 ± `friction_jitter`,
one draw per repetition), since MJX itself is deterministic.

The rollouts share their prefixes: the R robots play the prefixes once, in a batch
of their own, keeping the state after each; every prefix state is then branched
into all actions. On MJX the P × R × A single actions stream through `chunk`
simulated robots, one control period at a time, a robot taking the next branch
as soon as its action has settled (no robot waits for the slowest of a batch);
on MuJoCo C every action runs in the library's threads. Fallen and collided
samples are dropped; per-dimension bounds are the sample min/max widened by `margin`
(0.1, in the units of each dimension, as the reference) on each side; samples are
rounded to the grid (mapper.py) and deduplicated.
The initial (supine) state is added and marked, the goal vector is the discretized
end state of the unperturbed scripted stand-up, and the four special states fallen,
collided, far and goal take the last four ids, as in the reference.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import PartitionSpec as P

from mjx_standup import files, shard
from mjx_standup.learn.mapper import INIT_STATE, Grid, StateTable, default_cells
from mjx_standup.sim import constants as C
from mjx_standup.sim import robots as rb
from mjx_standup.sim import task
from mjx_standup.sim.env import EnvParams, StandupEnv, per_robot
from mjx_standup.sim.faults import parse_fault
from mjx_standup.sim.scripted import SCRIPTED

SPECIAL = ("fallen", "collided", "far", "goal")


@dataclasses.dataclass(frozen=True)
class PipeConfig:
    prefixes: int = len(SCRIPTED)  # prefix lengths 0..prefixes-1
    actions: tuple[int, ...] | None = None  # None: all 728 non-null increments
    repetitions: int = 10
    joint_noise_deg: float = 2.0
    friction_jitter: float = 0.2
    margin: float = 0.1  # added to both bounds of every dimension
    chunk: int = 8192
    seed: int = 0
    # The mapping's precedence, stored with the states: far overrides goal (the
    # reference's rule) or, False, goal overrides far (mapper.map_states).
    far_first: bool = True
    # The robots' fault (sim.faults; "none": the paper): a pipe of a faulty
    # robot, for learning again on it (the paper's future-work outer loop).
    fault: str = "none"

    def action_ids(self) -> np.ndarray:
        if self.actions is None:
            ids = np.arange(C.N_INCREMENT_ACTIONS)
            return ids[ids != C.NULL_ACTION]
        return np.asarray(self.actions, np.int64)

    def validate(self) -> None:
        if not 1 <= self.prefixes <= len(SCRIPTED):
            raise ValueError(
                f"prefixes must be in 1..{len(SCRIPTED)}, got {self.prefixes}"
            )
        ids = self.action_ids()
        if ids.size == 0 or ids.min() < 0 or ids.max() >= C.N_INCREMENT_ACTIONS:
            raise ValueError("pipe actions must be increment ids 0..728")
        if self.repetitions < 1 or self.chunk < 1:
            raise ValueError("repetitions and chunk must be ≥ 1")
        if self.joint_noise_deg < 0 or not 0 <= self.friction_jitter < 1:
            raise ValueError("joint_noise_deg must be ≥ 0, friction_jitter in [0, 1)")
        parse_fault(self.fault)  # FaultError (a ValueError) naming the problem
        if self.margin < 0:
            raise ValueError(f"margin must be ≥ 0, got {self.margin}")


@dataclasses.dataclass(frozen=True)
class Pipe:
    table: StateTable
    grid: Grid
    init: int  # id of the initial (supine) state
    samples: int  # rollouts made
    kept: int  # samples neither fallen nor collided
    seconds: float
    raw: np.ndarray  # [kept + 1, 25] the initial state and the kept samples, raw

    @property
    def n_states(self) -> int:
        return int(self.table.n)


def _perturbations(cfg: PipeConfig):
    key = jax.random.PRNGKey(cfg.seed)
    k_reset, k_fric = jax.random.split(key)
    keys = jax.random.split(k_reset, cfg.repetitions)
    jitter = cfg.friction_jitter
    fric = jax.random.uniform(
        k_fric, (cfg.repetitions,), minval=1 - jitter, maxval=1 + jitter
    )
    base = EnvParams.default(
        parse_fault(cfg.fault), joint_noise=math.radians(cfg.joint_noise_deg)
    )
    params = per_robot(base, cfg.repetitions)
    return keys, dataclasses.replace(params, friction_scale=fric)


class ResumeError(ValueError):
    """A parts file that does not belong to this generation (one line)."""


class Parts:
    """The finished parts of a pipe generation, kept in one NPZ at `path` that is
    rewritten atomically after every part: an interrupted generation resumes at
    the first part not written, with the same result, since every part is
    deterministic for the configuration (`key`: pipe config, backend, motion,
    floats, part layout; a file made with another key is refused). `path` None:
    nothing is kept."""

    def __init__(self, path, key: dict, resume: bool):
        self.path, self.key = path, json.dumps(key, sort_keys=True)
        self.done: dict[int, list[np.ndarray]] = {}
        self.seconds = 0.0  # of earlier calls
        self.t0 = time.perf_counter()
        if path is None or not resume or not os.path.exists(path):
            return
        z = files.load_npz(path, required=("key", "seconds"))
        if str(z["key"]) != self.key:
            raise ResumeError(
                f"{path} holds the parts of another pipe (other settings, backend "
                "or floats); run without --resume to start afresh"
            )
        self.seconds = float(z["seconds"])
        for name in sorted(k for k in z if k.startswith("part")):
            c, i = (int(x) for x in name[4:].split("_"))
            self.done.setdefault(c, []).append((i, z[name]))
        self.done = {c: [a for _, a in sorted(v)] for c, v in self.done.items()}

    def elapsed(self) -> float:
        return self.seconds + time.perf_counter() - self.t0

    def put(self, c: int, arrays) -> None:
        self.done[c] = [np.asarray(a) for a in arrays]
        if self.path is None:
            return
        out = {f"part{k}_{i}": a for k, v in self.done.items() for i, a in enumerate(v)}
        files.save_npz(
            self.path, key=np.array(self.key), seconds=np.array(self.elapsed()), **out
        )


def open_parts(cfg: PipeConfig, env, path, resume: bool) -> Parts:
    """The parts store at `path` (None: kept in memory only) for a generation of
    `cfg` on `env`; with `resume`, the parts a cut-off call left there
    (ResumeError or files.RunFileError, before any simulation, for a file it
    cannot resume)."""
    key = dict(
        pipe=dataclasses.asdict(cfg),
        backend=getattr(env, "backend", "mjx"),
        motion=env.motion.to_dict(),
        timestep=getattr(env, "timestep", None),
        x64=bool(jax.config.jax_enable_x64),
        devices=shard.count(),
    )
    return Parts(None if path is None else os.fspath(path), key, resume)


def generate(
    cfg: PipeConfig,
    env: StandupEnv | None = None,
    progress=None,
    *,
    parts: Parts | None = None,
) -> Pipe:
    """Build the pipe state space for `cfg` (deterministic for cfg.seed).

    `parts` (`open_parts`): keeps each finished part (MJX: 4 × chunk branches;
    MuJoCo C: one prefix length) as it is done, in its file if it has one; the
    parts it already holds are not played again. The caller removes the file
    once the pipe is saved."""
    cfg.validate()
    if env is None:
        from mjx_standup.sim.cpu_batch import make_env

        env = make_env()
    if getattr(env, "backend", "mjx") == "hybrid":
        env = env.cpu  # the pipe's branches on MuJoCo C (HybridEnv)
    done = open_parts(cfg, env, None, False) if parts is None else parts
    if getattr(env, "backend", "mjx") == "mujoco":
        init_obs, obs_out, keep_out = _samples_c(cfg, env, progress, done)
    else:
        init_obs, obs_out, keep_out = _samples_stream(cfg, env, progress, done)
    return _build(cfg, env, init_obs, obs_out, keep_out, done.elapsed)


def _lead(cfg: PipeConfig, env, size: int):
    """(batched step, reset states, params, the unperturbed initial observation)
    of the R repetition robots in a batch of `size` (rows ≥ R repeat robot 0)."""
    keys, params = _perturbations(cfg)
    reset, step = _batched(env)
    lead = np.where(np.arange(size) < cfg.repetitions, np.arange(size), 0)
    lead_keys = keys[jnp.asarray(lead)]
    params = jax.tree_util.tree_map(lambda x: x[jnp.asarray(lead)], params)
    lead_keys, params = shard.put_batch((lead_keys, params))
    state = reset(lead_keys, params)
    init_obs = shard.to_host(reset(lead_keys, _unperturbed(params)).obs)[0]
    return step, state, params, init_obs


def _samples_stream(cfg: PipeConfig, env, progress, done: Parts):
    """The branch samples on MJX without lockstep: the R repetition robots play the
    scripted prefixes in a batch of their own (padded to the device count),
    keeping the state after every prefix; then the P × R × A single actions stream
    through `chunk` robots (`_branch_fn`), a robot taking the next branch as soon
    as its action has ended, in parts of 4 × `chunk` branches (one progress line
    each)."""
    r, actions = cfg.repetitions, np.asarray(cfg.action_ids())
    rows = cfg.prefixes * r * actions.size
    slots = shard.padded(rb.chunk_size(min(cfg.chunk, rows)))
    size = shard.padded(r)
    step, state, params, init_obs = _lead(cfg, env, size)
    starts = [state]
    for t in range(1, cfg.prefixes):
        a = shard.put_batch(jnp.full(size, SCRIPTED[t - 1], jnp.int32))
        starts.append(step(starts[-1], a, params))
    starts = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *starts)  # [P, size]
    # Branch b: prefix t, repetition i, action j (t-major), padded with branches
    # that take the reset action (no physics, never kept).
    part = min(4 * slots, shard.padded(rows))
    n_parts = -(-rows // part)
    pad = n_parts * part - rows
    t_of = np.repeat(np.arange(cfg.prefixes), r * actions.size)
    rep_of = np.tile(np.repeat(np.arange(r), actions.size), cfg.prefixes)
    act_of = np.tile(actions, cfg.prefixes * r)
    t_of, rep_of = (np.concatenate([x, np.zeros(pad, int)]) for x in (t_of, rep_of))
    act_of = np.concatenate([act_of, np.full(pad, C.RESET_ACTION)])
    fn = _branch_fn(env, slots // shard.count(), shard.mesh())
    starts, params = shard.put_replicated((starts, params))
    for c in range(n_parts):
        sel = slice(c * part, (c + 1) * part)
        if c not in done.done:
            jobs = (jnp.asarray(x[sel], jnp.int32) for x in (t_of, rep_of, act_of))
            out = fn(starts, params, *shard.put_batch(tuple(jobs)))
            done.put(c, [shard.to_host(x) for x in out])
        if progress is not None:
            progress(int(t_of[min(sel.stop, rows) - 1]), c, n_parts)
    outs = [done.done[c] for c in range(n_parts)]
    obs, outcome, live = (np.concatenate(x)[:rows] for x in zip(*outs))
    keep = _keep(live, outcome)
    t_of = t_of[:rows]
    obs_out = [obs[(t_of == t) & keep] for t in range(cfg.prefixes)]
    keep_out = [int(np.sum(t_of == t)) for t in range(cfg.prefixes)]
    return init_obs, obs_out, keep_out


@functools.lru_cache(maxsize=4)
def _branch_fn(env: StandupEnv, slots: int, mesh=None):
    """Jitted (starts [P, R] states, params [R], t, rep, action [N] per branch) ->
    (observation [N, 25], outcome [N], alive after the prefix [N]): branch b takes
    action[b] from starts[t[b], rep[b]] with params[rep[b]]. `slots` robots play
    the branches one control period per loop iteration, each taking the next
    branch when its action has ended (sharded: every device its N / n branches
    and its own robots)."""
    begin = jax.vmap(env.begin)
    advance = jax.vmap(env.advance)
    finish = jax.vmap(env.finish)
    instant = jax.vmap(env.instant)

    def run(starts, params, t_of, rep_of, act_of):
        n = act_of.shape[0]
        k = min(slots, n)

        def load(job):
            state = jax.tree_util.tree_map(lambda x: x[t_of[job], rep_of[job]], starts)
            a = act_of[job]
            started, move = begin(state, a, rb.take(params, rep_of[job]))
            skip, outcome = instant(state, a)
            return (
                rb.where(skip, state.replace(outcome=outcome), started),
                move,
                skip,
            )

        job = jnp.arange(k)
        state, move, skip = load(job)
        obs = jnp.zeros((n, state.obs.shape[-1]), state.obs.dtype)
        outcome = jnp.zeros(n, jnp.int32)
        busy = jnp.ones(k, bool)

        def body(c):
            state, move, skip, job, busy, next_job, obs, outcome = c
            p = rb.take(params, rep_of[job])
            physics = busy & ~skip & move.going
            moved, move2 = advance(state, move, p)
            state = rb.where(physics, moved, state)
            move = rb.where(physics, move2, move)
            over = busy & (skip | ~move.going)
            done = rb.where(skip, state, finish(state, move, act_of[job], p))
            row = jnp.where(over, job, n)  # out of range: not written
            obs = obs.at[row].set(done.obs, mode="drop")
            outcome = outcome.at[row].set(done.outcome, mode="drop")
            new_job = next_job + jnp.cumsum(over) - 1
            take = over & (new_job < n)
            job = jnp.where(take, new_job, job)
            next_job = next_job + jnp.sum(take).astype(jnp.int32)
            busy = (busy & ~over) | take

            def fresh(args):
                state, move, skip = args
                new = load(job)
                return (
                    rb.where(take, new[0], state),
                    rb.where(take, new[1], move),
                    jnp.where(take, new[2], skip),
                )

            state, move, skip = jax.lax.cond(
                jnp.any(take), fresh, lambda x: x, (state, move, skip)
            )
            return state, move, skip, job, busy, next_job, obs, outcome

        c = (state, move, skip, job, busy, jnp.int32(k), obs, outcome)
        c = jax.lax.while_loop(lambda c: jnp.any(c[4]), body, c)
        live = starts.outcome[t_of, rep_of] == task.RUNNING
        return c[6], c[7], live

    robots, shared = P(shard.AXIS), P()
    specs = (shared, shared, robots, robots, robots)
    return shard.program(rb.full_precision(run), mesh, specs, (robots, robots, robots))


def _keep(live, oc):
    """Branch samples that become states: alive after the prefix, and no fall,
    collision or blow-up."""
    return live & (oc != task.FALLEN) & (oc != task.COLLIDED) & (oc != task.UNSTABLE)


def _samples_c(cfg: PipeConfig, env, progress, done: Parts):
    """The branch samples on the MuJoCo C backend (`sim.cpu_batch.CpuEnv`): the
    repetition robots play the prefix in one batch; for each prefix length, a
    batch of repetitions × actions robots copies their states and takes one
    action each. Same keys, perturbations and rules as the MJX path. A resumed
    generation replays the prefix (10 robots) but not the branches it has."""
    from mjx_standup.sim.env import initial_noise

    keys, params = _perturbations(cfg)
    r, actions = cfg.repetitions, np.asarray(cfg.action_ids())
    noise, _ = jax.jit(jax.vmap(initial_noise))(keys, params.joint_noise)
    fric = np.asarray(params.friction_scale)
    fault = parse_fault(cfg.fault)
    lead = env.batch(r, fault=fault, friction=fric)
    lead.reset(env.initial_qpos(np.asarray(noise)))
    calm = env.batch(1, fault=fault)
    init_obs = calm.obs()[0]
    rep_of = np.repeat(np.arange(r), actions.size)
    act_of = np.tile(actions, r)
    branch = env.batch(rep_of.size, fault=fault, friction=fric[rep_of])
    for t in range(cfg.prefixes):
        if t > 0:
            lead.step(np.full(r, SCRIPTED[t - 1]))
        if t not in done.done:
            branch.copy_from(lead, rep_of)
            live = branch.outcome == task.RUNNING
            oc = branch.step(act_of)
            done.put(t, [branch.obs()[_keep(live, oc)]])
        if progress is not None:
            progress(t, 0, 1)
    obs_out = [done.done[t][0] for t in range(cfg.prefixes)]
    return init_obs, obs_out, [rep_of.size] * cfg.prefixes


def _build(cfg, env, init_obs, obs_out, keep_out, elapsed) -> Pipe:
    samples = np.concatenate([init_obs[None]] + obs_out).astype(np.float64)
    kept = samples.shape[0] - 1
    goal_obs = _goal_observation(env.motion)
    lo, hi = samples.min(0) - cfg.margin, samples.max(0) + cfg.margin
    grid = Grid(
        jnp.asarray(lo, jnp.float32),
        jnp.asarray(hi, jnp.float32),
        jnp.asarray(default_cells(), jnp.float32),
    )
    disc = np.asarray(grid.discretize(jnp.asarray(samples, jnp.float32)))
    uniq, first = np.unique(disc, axis=0, return_index=True)
    uniq = uniq[np.argsort(first)]  # keep first-seen order: the initial state is 0
    goal_vec = np.asarray(grid.discretize(jnp.asarray(goal_obs, jnp.float32)))
    n_ord = uniq.shape[0]
    vectors = np.concatenate([uniq, np.zeros((4, uniq.shape[1]), np.float32)])
    vectors[n_ord + 3] = goal_vec
    table = StateTable.build(
        vectors, range(n_ord, n_ord + 4), goal_vec, far_first=cfg.far_first
    )
    return Pipe(
        table=table,
        grid=grid,
        init=INIT_STATE,
        samples=sum(keep_out),
        kept=kept,
        seconds=elapsed(),  # this call and those it resumed
        raw=samples,
    )


def _batched(env: StandupEnv):
    """Jitted, vmapped reset and step, sharded over the robot axis (shard.py)."""
    return tuple(shard.robot_program(f) for f in _vmapped(env))


@functools.lru_cache(maxsize=4)
def _vmapped(env: StandupEnv):
    return jax.vmap(env.reset), jax.vmap(env.step)


def _unperturbed(params: EnvParams) -> EnvParams:
    return dataclasses.replace(
        params,
        joint_noise=jnp.zeros_like(params.joint_noise),
        friction_scale=jnp.ones_like(params.friction_scale),
    )


def _goal_observation(motion_cfg) -> np.ndarray:
    """The end state of the unperturbed scripted stand-up (MuJoCo C twin)."""
    from mjx_standup.sim.cpu import CpuStandup

    cpu = CpuStandup(model_path=None, motion_cfg=motion_cfg)
    for a in SCRIPTED:
        cpu.step(a)
    return cpu.obs()


def save(pipe: Pipe, path) -> None:
    """states.npz (plain arrays, loaded with allow_pickle=False), atomically."""
    t = pipe.table
    arrays = dict(
        vectors=np.asarray(t.vectors)[: int(t.n)],
        special=np.array([int(t.fallen), int(t.collided), int(t.far), int(t.goal)]),
        special_names=np.array(SPECIAL),
        init=np.int64(pipe.init),
        lo=np.asarray(pipe.grid.lo),
        hi=np.asarray(pipe.grid.hi),
        cells=np.asarray(pipe.grid.cells),
        goal_vector=np.asarray(t.goal_vector),
        far_first=np.bool_(t.far_first),
    )
    files.save_npz(path, **arrays)


STATE_FIELDS = ("vectors", "special", "init", "lo", "hi", "cells", "goal_vector")


def load(path, capacity: int | None = None) -> tuple[StateTable, Grid, int]:
    """(table, grid, init) from states.npz; `capacity` leaves room to grow.

    The file is checked first (files.RunFileError naming it): every array present
    with its shape, finite numbers, bounds lo < hi, whole cell counts ≥ 1, the four
    special ids the last four rows, the initial id an ordinary row, no duplicate
    state vectors."""
    z = files.load_npz(path, required=STATE_FIELDS)
    _check_states(path, z)
    # Files written before the precedence was stored had goal overriding far.
    far_first = bool(z["far_first"]) if "far_first" in z else False
    table = StateTable.build(
        z["vectors"], z["special"], z["goal_vector"], capacity, far_first=far_first
    )
    grid = Grid(jnp.asarray(z["lo"]), jnp.asarray(z["hi"]), jnp.asarray(z["cells"]))
    return table, grid, int(z["init"])


def _check_states(path, z) -> None:
    def bad(problem):
        raise files.RunFileError(path, problem)

    v = z["vectors"]
    if v.ndim != 2 or v.shape[0] < 5 or v.dtype.kind != "f":
        bad(f"vectors must be a float [S ≥ 5, D] array, got {v.dtype} {v.shape}")
    n, d = v.shape
    for name in ("lo", "hi", "cells", "goal_vector"):
        if z[name].shape != (d,):
            bad(f"{name} has shape {z[name].shape}, the vectors' dimension is {d}")
    for name in ("vectors", "lo", "hi", "goal_vector"):
        if z[name].dtype.kind not in "iuf" or not np.all(np.isfinite(z[name])):
            bad(f"{name} must hold finite numbers")
    if not np.all(z["lo"] < z["hi"]):
        bad("every grid bound lo must be below its hi")
    cells = z["cells"]
    if (
        cells.dtype.kind not in "iuf"
        or not np.all(np.isfinite(cells))
        or np.any(cells != np.round(cells))
        or cells.min() < 1
    ):
        bad("cells must be whole numbers ≥ 1")
    special, init = z["special"], z["init"]
    if special.shape != (4,) or special.tolist() != list(range(n - 4, n)):
        bad(f"special must be the last four ids {n - 4}..{n - 1}")
    if init.shape != () or init.dtype.kind not in "iu" or not 0 <= int(init) < n - 4:
        bad(f"init must be an ordinary state id in 0..{n - 5}")
    ordinary = v[: n - 4]
    if np.unique(ordinary, axis=0).shape[0] != ordinary.shape[0]:
        bad("two states have the same vector")
