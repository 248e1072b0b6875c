"""Many robots on MuJoCo C at once: `mujoco.batch.Batch` over the host's threads.

The semantics are those of the one-robot twin `sim/cpu.py` (and so of the MJX
environment `sim/env.py`): goals and setpoints from `sim/motion.py`, the settling
rule, terminal rules from `sim/task.py`, faults as data. Each robot has its own
friction (an expanded model field), its own faults and its own random stream, drawn
in the same order as `CpuStandup` draws them, so robot i of a batch and a
`CpuStandup` with the same seed and settings play the same episode. Robots that
have settled or ended cost nothing: every control period steps only the robots
still moving, in MuJoCo's own threads (`mujoco.batch`), with the period's setpoints
computed for all of them at once in NumPy. `HybridEnv` pairs this backend with
MJX: each batch of episodes split between them, played at once (learn.loop.play).
"""

from __future__ import annotations

import os

import mujoco
import mujoco.batch
import numpy as np

from mjx_standup.sim import constants as C
from mjx_standup.sim import motion, task
from mjx_standup.sim.actions import decode
from mjx_standup.sim.base import load_model, robot_spec
from mjx_standup.sim.cpu import data_flags


def _per_robot(x, n, shape=(), dtype=float) -> np.ndarray:
    """[n, *shape]: one value for all robots, or one per robot."""
    a = np.asarray(x, dtype)
    if a.shape not in (tuple(shape), (n, *shape)):
        raise ValueError(
            f"expected shape {tuple(shape)} or {(n, *shape)}, got {a.shape}"
        )
    return np.broadcast_to(a, (n, *shape)).copy()


class CpuBatch:
    """B robots; `reset()` then `step(actions)` with one action id per robot."""

    def __init__(
        self,
        n: int,
        model_path=None,
        fault=None,
        joint_noise=0.0,
        friction=1.0,
        seeds=None,
        motion_cfg: motion.MotionConfig | None = None,
        threads: int | None = None,
        timestep: float | None = None,
    ):
        from mjx_standup.sim.faults import FaultParams

        if n < 1:
            raise ValueError(f"a batch needs at least one robot, got {n}")
        self.n = n
        self.motion = motion.MotionConfig() if motion_cfg is None else motion_cfg
        self.model = load_model(model_path, timestep)
        self.spec = robot_spec(self.model)
        threads = os.cpu_count() if threads is None else threads
        self.sim = mujoco.batch.Batch(
            self.model, nsim=n, nthread=min(threads, n), persistent=True
        )
        friction = _per_robot(friction, n)
        if (friction != 1.0).any():
            self.sim.expand("geom_friction")[:, :, 0] *= friction[:, None]
        fault = FaultParams.none() if fault is None else fault
        self.enabled = _per_robot(fault.enabled, n, (18,))
        self.encoder_ok = _per_robot(fault.encoder_ok, n, (18,))
        self.gain = _per_robot(fault.gain, n, (18,))
        self.noise = _per_robot(fault.noise, n, (18,))
        self.collides = _per_robot(fault.action_collides, n, (C.N_ACTIONS,), bool)
        self.joint_noise = _per_robot(joint_noise, n)
        seeds = range(n) if seeds is None else seeds
        self.rngs = [np.random.default_rng(int(s)) for s in seeds]
        if len(self.rngs) != n:
            raise ValueError(f"{len(self.rngs)} seeds for {n} robots")
        self.substeps = int(round(C.CONTROL_PERIOD_S / self.model.opt.timestep))
        self.commanded = np.zeros(18)
        self.commanded[self.spec.group_joint.ravel()] = 1.0
        self.qpos = self.sim.bind("qpos")
        self.qvel = self.sim.bind("qvel")
        self.ctrl = self.sim.bind("ctrl")
        self.xmat = self.sim.bind("xmat")
        self._data = mujoco.MjData(self.model)
        self.reset()

    # ------------------------------------------------------------- state
    def reset(self, qpos=None) -> np.ndarray:
        """Supine start with each robot's initial joint noise (or the given
        qpos [B, nq]); returns the observations [B, 25]."""
        s = self.spec
        self.sim.reset()
        self.qpos[:] = self.model.qpos0
        for i, rng in enumerate(self.rngs):
            noise = rng.uniform(-1.0, 1.0, 18) * self.joint_noise[i]
            self.qpos[i, s.qpos_adr] += noise
        if qpos is not None:
            self.qpos[:] = qpos
        self.ctrl[:] = 0.0
        self.sim.forward()
        self.peak = self.qpos[:, 2].copy()
        self.outcome = np.full(self.n, task.RUNNING, np.int32)
        self.steps = np.zeros(self.n, np.int32)
        self.periods = np.zeros(self.n, np.int32)
        self.goal = np.zeros((self.n, 18))
        self.setpoint = np.zeros((self.n, 18))
        self.speed = np.zeros((self.n, 18))
        return self.obs()

    def raw(self, ids=slice(None)) -> np.ndarray:
        """[B, 25]: COM, torso quaternion, joint angles (no faults applied)."""
        s = self.spec
        com = self.sim.bind("subtree_com")[ids, s.torso_body]
        return np.concatenate(
            [com, self.qpos[ids, 3:7], self.qpos[ids][:, s.qpos_adr]], axis=1
        )

    def obs(self) -> np.ndarray:
        s = self.spec
        com = self.sim.bind("subtree_com")[:, s.torso_body]
        quat = self.qpos[:, 3:7]
        quat = np.where(quat[:, :1] < 0, -quat, quat)
        joints = self.qpos[:, s.qpos_adr] * self.encoder_ok
        return np.concatenate([com, quat, joints], axis=1)

    def flags(self, i: int):
        """(goal, fallen, collided, unstable) of robot i, as `CpuStandup.flags`."""
        return data_flags(self.sim.get_data(i, self._data), self.spec, self.peak[i])

    def flags_of(self, ids) -> tuple[np.ndarray, ...]:
        """(goal, fallen, collided, unstable), each [k], of robots `ids`: `flags`
        robot by robot, with only the contacts read one robot at a time (the
        batch binds no contact arrays) and the rules applied to all at once."""
        s, ids = self.spec, np.asarray(ids, np.int64)
        dist, geom1, geom2, owner = [], [], [], []
        for j, i in enumerate(ids):
            con = self.sim.get_data(int(i), self._data).contact
            dist.append(np.array(con.dist, float))
            geom1.append(np.array(con.geom1, np.int64))
            geom2.append(np.array(con.geom2, np.int64))
            owner.append(np.full(len(dist[-1]), j))
        self_hit, head_hit = task.contact_hits(
            np, s, *(np.concatenate(x) for x in (dist, geom1, geom2))
        )
        owner = np.concatenate(owner)
        k = len(ids)
        hits = [np.bincount(owner[h], minlength=k) > 0 for h in (self_hit, head_hit)]
        qpos, qvel = self.qpos[ids], self.qvel[ids]
        xmat = self.xmat[ids, s.torso_body].reshape(k, 3, 3)
        return task.posture_flags(
            np, s, xmat, qpos[:, 2], self.peak[ids], qpos[:, s.qpos_adr], qpos,
            qvel, *hits,
        )  # fmt: skip

    # -------------------------------------------------------------- step
    def _command(self, ids, actions):
        s = self.spec
        q = self.qpos[ids][:, s.qpos_adr]
        vec = decode(np.asarray(actions)).astype(float)  # [k, 6]
        dq = np.zeros((len(ids), 18))
        dq[:, s.group_joint[:, 0]] = vec
        dq[:, s.group_joint[:, 1]] = vec
        goal = motion.command(
            np, self.motion, self.goal[ids], q, dq, self.gain[ids], s.lo, s.hi,
            self.commanded,
        )  # fmt: skip
        offset = np.stack([self.rngs[i].uniform(-1.0, 1.0, 18) for i in ids])
        offset *= self.noise[ids]
        return goal, np.clip(goal + offset * self.commanded, s.lo, s.hi)

    def copy_from(self, other: CpuBatch, src) -> None:
        """Robot i takes robot src[i] of `other` (same model): physics state,
        setpoints, goals, outcome and step count; its own friction, faults and
        random stream stay."""
        src = np.asarray(src, np.int64).reshape(self.n)
        self.sim.state[:] = other.sim.state[src]
        for name in (
            "peak",
            "outcome",
            "steps",
            "periods",
            "goal",
            "setpoint",
            "speed",
        ):
            getattr(self, name)[:] = getattr(other, name)[src]
        self.sim.forward()

    def restore(
        self, qpos, qvel, ctrl, warmstart, peak, goal, setpoint, speed, steps
    ) -> None:
        """Every robot continues from another simulator's state at the end of an
        action, its episode running: positions, velocities, controls and the
        solver's warm start, the servos' setpoints and speeds, the goals, the
        highest torso height and the actions taken (each [B, ...]; an MJX robot
        handed over mid-episode: learn.loop._finish_c)."""
        self.qpos[:] = qpos
        self.qvel[:] = qvel
        self.ctrl[:] = ctrl
        self.sim.bind("qacc_warmstart")[:] = warmstart
        self.sim.forward()
        self.peak[:] = peak
        self.goal[:] = goal
        self.setpoint[:] = setpoint
        self.speed[:] = speed
        self.steps[:] = steps
        self.periods[:] = 0
        self.outcome[:] = task.RUNNING

    def step(self, actions, active=None) -> np.ndarray:
        """One action per robot (ids 0..729); returns the outcome codes [B].
        Robots whose episode has ended, and those not `active` [B] bool, are left
        as they are."""
        actions = np.asarray(actions, np.int64).reshape(self.n)
        if ((actions < 0) | (actions >= C.N_ACTIONS)).any():
            raise ValueError("action ids are 0..729")
        running = self.outcome == task.RUNNING
        if active is not None:
            running &= np.asarray(active, bool).reshape(self.n)
        self.outcome[running & (actions == C.RESET_ACTION)] = task.RESET
        ids = np.flatnonzero(running & (actions != C.RESET_ACTION))
        if ids.size == 0:
            return self.outcome.copy()
        cfg, dt, s = self.motion, self.model.opt.timestep, self.spec
        goal, target = self._command(ids, actions[ids])
        self.goal[ids] = goal
        act = ids
        k = np.zeros(self.n, np.int32)
        prev = self.raw(act)
        tgt = target
        for _ in range(cfg.max_periods):
            p, v = self.setpoint[act], self.speed[act]
            ctrl = np.zeros((len(act), self.substeps, self.model.nu))
            for t in range(self.substeps):
                p, v = motion.setpoint_step(np, p, v, tgt, cfg.speed, cfg.accel, dt)
                ctrl[:, t, s.actuator] = p * self.enabled[act]
            self.sim.rollout(self.substeps, control=ctrl, record=("qpos",), ids=act)
            self.setpoint[act], self.speed[act] = p, v
            k[act] += 1
            if not cfg.settle:
                continue
            now = self.raw(act)
            moving = np.max(np.abs(now - prev), axis=1) >= C.STATIONARY_TOL
            arrived = np.all(p == tgt, axis=1) & ~np.any(v, axis=1)
            keep = moving | ~arrived
            act, prev, tgt = act[keep], now[keep], tgt[keep]
            if act.size == 0:
                break
        self.periods[ids] = k[ids]
        self.steps[ids] += 1
        self.peak[ids] = np.maximum(self.peak[ids], self.qpos[ids, 2])
        goal, fallen, collided, unstable = self.flags_of(ids)
        collided = collided | self.collides[ids, actions[ids]]
        self.outcome[ids] = task.outcome(np, goal, fallen, collided, unstable)
        return self.outcome.copy()


class CpuEnv:
    """The MuJoCo C backend as an environment object: what `learn`, `monitor` and
    the pipe take in place of the MJX `StandupEnv` (`make_env`)."""

    backend = "mujoco"

    def __init__(self, model_path=None, motion_cfg=None, threads=None, timestep=None):
        self.model_path = model_path
        self.motion = motion.MotionConfig() if motion_cfg is None else motion_cfg
        self.mj_model = load_model(model_path, timestep)
        self.timestep = float(self.mj_model.opt.timestep)
        self.spec = robot_spec(self.mj_model)
        self.threads = threads

    def batch(self, n, fault=None, friction=1.0, seeds=None) -> CpuBatch:
        return CpuBatch(
            n,
            self.model_path,
            fault=fault,
            friction=friction,
            seeds=seeds,
            motion_cfg=self.motion,
            threads=self.threads,
            timestep=self.timestep,
        )

    def initial_qpos(self, noise) -> np.ndarray:
        """[B, nq]: the supine start plus joint offsets noise [B, 18] (the MJX
        reset's draw, so that both backends start every robot alike)."""
        noise = np.asarray(noise, float)
        qpos = np.tile(self.mj_model.qpos0, (noise.shape[0], 1))
        qpos[:, self.spec.qpos_adr] += noise
        return qpos


# 128 of 2,048 MJX robots: on an H100 host it took the capped batches' MJX half
# from 13.5 to 7.0 s (BENCHMARKS.md, 2026-12-22, "The MJX half's tail").
TAIL_DEFAULT = 0.0625


class HybridEnv:
    """MJX on the accelerator and MuJoCo C on the host's cores at once: every batch
    of episodes (`learn.loop.play`: learning and monitoring) is split, its first
    `mjx_split(B)` robots on MJX and the rest on MuJoCo C, both playing at the
    same time; what is not a batch of episodes (the pipe, scripted runs) runs on
    MuJoCo C, whose attributes this object otherwise has. The split depends on
    B and `share` only, so a run is reproducible; each robot's episode is the
    one its backend plays alone (tested).

    With `tail` > 0, once every episode of the MJX half has started and at most
    that fraction of its robots still play, each stops at the end of its action
    and MuJoCo C plays the rest of its episode from there (learn.loop._finish_c),
    so the MJX program does not run on for a few long episodes (an iteration of
    2,048 robots costs the same with 20 of them playing). Those robots' episodes
    are then MJX's up to that action and MuJoCo C's after it."""

    backend = "hybrid"

    def __init__(
        self, mjx_env, cpu_env: CpuEnv, share: float = 0.5, tail: float = TAIL_DEFAULT
    ):
        self.mjx = mjx_env
        self.cpu = cpu_env
        self.share = check_share(share)
        self.tail = check_share(tail, "MJX tail")

    def __getattr__(self, name):
        if name in ("mjx", "cpu"):  # not set yet (copy, unpickling)
            raise AttributeError(name)
        return getattr(self.cpu, name)

    def mjx_split(self, batch: int) -> int:
        """How many of a batch of `batch` robots play on MJX (the first ones)."""
        return int(round(self.share * batch))


def check_share(share, what: str = "MJX share") -> float:
    """A fraction under `hybrid` (of each batch on MJX, or the MJX tail handed
    to MuJoCo C): a number in [0, 1]."""
    try:
        x = float(share)
    except (TypeError, ValueError):
        raise ValueError(
            f"the {what} must be a number in [0, 1], got {share!r}"
        ) from None
    if not 0.0 <= x <= 1.0:
        raise ValueError(f"the {what} must be in [0, 1], got {share!r}")
    return x


# The fraction of each batch on MJX under `hybrid`. With 16 contact slots
# (C.MJX_MAX_CONTACTS) an H100 host's paper learning at 0.65 took 5.9 s a batch
# for its 2,662 MJX robots and 7.4 s for the 1,434 on MuJoCo C's 16 cores
# (BENCHMARKS.md, 2026-12-22): C is still the slower half there, at 0.5 it was
# twice as slow as MJX.
SHARE_DEFAULT = 0.65


def share_setting(share: float | None = None) -> float:
    """The MJX share asked for: `share`, else $MJX_STANDUP_MJX_SHARE (the command
    line's --mjx-share sets it), else SHARE_DEFAULT."""
    if share is None:
        share = os.environ.get("MJX_STANDUP_MJX_SHARE") or SHARE_DEFAULT
    return check_share(share)


def tail_setting(tail: float | None = None) -> float:
    """The MJX tail asked for (`HybridEnv`): `tail`, else $MJX_STANDUP_MJX_TAIL
    (the command line's --mjx-tail sets it), else TAIL_DEFAULT."""
    if tail is None:
        tail = os.environ.get("MJX_STANDUP_MJX_TAIL") or TAIL_DEFAULT
    return check_share(tail, "MJX tail")


def contacts_setting(contacts: int | str | None = None) -> int:
    """MJX's contact slots asked for (C.MJX_MAX_CONTACTS says why): `contacts`,
    else $MJX_STANDUP_MJX_CONTACTS (the command line's --mjx-contacts sets it),
    else C.MJX_MAX_CONTACTS; 0 is every slot. MuJoCo C does not read it."""
    if contacts is None:
        contacts = os.environ.get("MJX_STANDUP_MJX_CONTACTS") or C.MJX_MAX_CONTACTS
    return C.check_contacts(contacts)


def threads_setting(threads: int | str | None = None) -> int | None:
    """MuJoCo C's threads asked for: `threads`, else $MJX_STANDUP_THREADS (the
    command line's --threads sets it), else None (one per core). Results do not
    depend on it: each robot is stepped on its own `MjData`."""
    if threads is None:
        threads = os.environ.get("MJX_STANDUP_THREADS") or None
        if threads is None:
            return None
    try:
        n = int(str(threads).strip())  # "1.5", 1.5 and True are not counts
    except ValueError:
        n = 0
    if n < 1:
        raise ValueError(
            f"MuJoCo C's threads must be a whole number >= 1, got {threads!r}"
        )
    return n


def mjx_contacts(env) -> int | None:
    """The contact slots of an environment's MJX part (0: every slot), or None
    where nothing runs on MJX (run files' `mjx_contacts`)."""
    if env.backend == "mujoco":
        return None
    return int(getattr(getattr(env, "mjx", env), "max_contacts", 0))


BACKENDS = ("auto", "mjx", "mujoco", "hybrid")


def describe(env) -> str:
    """Where an environment simulates, in words (run files' `device`)."""
    threads = f"MuJoCo C, {getattr(env, 'threads', None) or os.cpu_count()} threads"
    if env.backend == "mujoco":
        return threads
    import jax

    n = mjx_contacts(env)
    mjx = f"MJX on {jax.devices()[0]}"
    mjx += f" ({n} contact slots" if n else " (every contact slot"
    if env.backend == "hybrid":
        return f"{mjx}, {env.share:.0%} of each batch) + {threads}"
    return mjx + ")"


def resolve(backend: str | None = None) -> str:
    """'mjx', 'mujoco' or 'hybrid' for a backend name (None: $MJX_STANDUP_BACKEND,
    which the command line's --backend sets, else auto); `auto`: MuJoCo C when
    JAX runs on a CPU (MJX is about 30x slower there), MJX on an accelerator."""
    if backend is None:
        backend = os.environ.get("MJX_STANDUP_BACKEND", "auto")
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r} (choose {', '.join(BACKENDS)})")
    if backend == "auto":
        import jax

        backend = "mujoco" if jax.default_backend() == "cpu" else "mjx"
    return backend


def timestep_setting(timestep: float | None = None) -> float | None:
    """The physics step asked for: `timestep`, else $MJX_STANDUP_TIMESTEP (the
    command line's --timestep sets it), else None (the model's own)."""
    if timestep is None and os.environ.get("MJX_STANDUP_TIMESTEP"):
        try:
            timestep = float(os.environ["MJX_STANDUP_TIMESTEP"])
        except ValueError:
            raise ValueError(
                "MJX_STANDUP_TIMESTEP must be a number of seconds, got "
                f"{os.environ['MJX_STANDUP_TIMESTEP']!r}"
            ) from None
    return None if timestep is None else C.check_timestep(timestep)


def make_env(
    backend: str | None = None,
    model_path=None,
    motion_cfg=None,
    timestep=None,
    share: float | None = None,
    threads: int | None = None,
    tail: float | None = None,
    contacts: int | None = None,
):
    """`StandupEnv` (MJX), `CpuEnv` (MuJoCo C) or `HybridEnv` (both, MJX taking
    `share_setting(share)` of each batch, its tail `tail_setting(tail)`) for a
    backend name (`resolve`), with
    the physics step `timestep_setting(timestep)`, MuJoCo C over
    `threads_setting(threads)` threads and MJX over `contacts_setting(contacts)`
    contact slots."""
    timestep = timestep_setting(timestep)
    threads = threads_setting(threads)
    name = resolve(backend)
    share = share_setting(share) if name == "hybrid" else None
    if name == "mujoco":
        return CpuEnv(model_path, motion_cfg, threads=threads, timestep=timestep)
    from mjx_standup.sim.env import StandupEnv

    mjx_env = StandupEnv(
        model_path, motion_cfg, timestep=timestep, max_contacts=contacts
    )
    if name == "hybrid":
        cpu_env = CpuEnv(model_path, motion_cfg, threads=threads, timestep=timestep)
        return HybridEnv(mjx_env, cpu_env, share, tail_setting(tail))
    return mjx_env
