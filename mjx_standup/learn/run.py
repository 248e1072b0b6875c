"""Learning runs on disk: config, checkpoints, metrics, resume, and reading a run.

A run directory holds `config.json` (the full LearnConfig, seed and versions),
`states.npz` (from `mjx-standup statespace`), `q.npy` [S, 730], `counts.npz`
(arrays s, a, s_next, n and the overflow count) and `metrics.jsonl` (one line per
batch: episodes, ε, α, outcome counts, mean return, episodes/s). Every file is
written to a temporary name and renamed. The resumable state is one file,
`checkpoint.npz` (Q, the counts table, the batch index and the schedule), renamed
into place last, so an interrupted run resumes from its last checkpoint and loses
nothing already written; metrics lines after the checkpoint are dropped on resume.

`load_learned` reads a finished run back (the state table, Q, the counts) for
checking, repair and monitoring; `LearnedRun.policy` is σ from its Q.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjx_standup import files
from mjx_standup.learn import counts as M
from mjx_standup.learn import loop, pipe, qlearn
from mjx_standup.learn.mapper import Grid, StateTable
from mjx_standup.sim import constants as C
from mjx_standup.sim.cpu_batch import mjx_contacts
from mjx_standup.sim.env import StandupEnv
from mjx_standup.verify.dtmc import (
    ActionIds,
    SpecialStates,
    policy_from_q,
    tried_from_counts,
)

# The robot's action vocabulary as verify/ reads it: 730 ids, 729 resets, σ never
# picks the null action (364).
ACTIONS = ActionIds(n=C.N_ACTIONS, reset=C.RESET_ACTION, never=(C.NULL_ACTION,))


class RunError(ValueError):
    """A run directory that cannot be used as asked (one line for the CLI)."""


RESULT_FILES = ("q.npy", "counts.npz", "metrics.jsonl")


def _config_dict(cfg: loop.LearnConfig) -> dict:
    return dataclasses.asdict(cfg)


def config_from_dict(d: dict) -> loop.LearnConfig:
    d = dict(d)
    d["rewards"] = loop.Rewards(**d.get("rewards", {}))
    return loop.LearnConfig(**d)


def save_learned(run, q, counts: M.Counts) -> None:
    """q.npy and counts.npz: what `load_learned` (and so a sweep) reads."""
    q = np.asarray(q)
    files.write_with(os.path.join(run, "q.npy"), lambda f: np.save(f, q))
    files.save_counts(
        os.path.join(run, "counts.npz"), counts.arrays(), float(counts.overflow)
    )


def _save_checkpoint(run, batch, q, counts: M.Counts, actions: int):
    q = np.asarray(q)
    arrays = dict(batch=np.int64(batch), q=q)
    arrays.update(counts.table_arrays())
    arrays.update(actions=np.int64(actions))
    save_learned(run, q, counts)
    files.save_npz(os.path.join(run, "checkpoint.npz"), **arrays)


CHECKPOINT_FIELDS = ("batch", "q", "key_sa", "key_next", "n", "size", "overflow",
                     "actions")  # fmt: skip


def _load_checkpoint(run, cfg: loop.LearnConfig, n_states: int):
    path = os.path.join(run, "checkpoint.npz")
    z = files.load_npz(path, required=CHECKPOINT_FIELDS)
    _check_checkpoint(path, z, cfg, n_states)
    counts = M.Counts.from_table_arrays(z)
    return int(z["batch"]), jnp.asarray(z["q"]), counts, int(z["actions"])


def _check_checkpoint(path, z, cfg, n_states) -> None:
    def bad(problem):
        raise files.RunFileError(path, problem)

    batch = z["batch"]
    if batch.shape != () or batch.dtype.kind not in "iu":
        bad("batch must be one whole number")
    if not 0 <= int(batch) <= cfg.n_batches:
        bad(f"batch {int(batch)} is not in 0..{cfg.n_batches} (the run's batches)")
    q = z["q"]
    if q.shape != (n_states, C.N_ACTIONS) or not np.all(np.isfinite(q)):
        bad(f"q must be finite with shape ({n_states}, {C.N_ACTIONS}), got {q.shape}")
    # The table's rows now (it grows up to the run's counts capacity); earlier
    # versions saved the whole table, as many rows as the capacity.
    limit = cap = cfg.counts_capacity
    if "capacity" in z:
        if z["capacity"].shape != () or not 1 <= int(z["capacity"]) <= limit:
            bad(f"capacity must be in 1..{limit} (the run's counts capacity)")
        cap = int(z["capacity"])
    size = z["size"]
    if size.shape != () or not 0 <= int(size) <= cap:
        bad(f"size must be in 0..{cap}")
    k = int(size)
    # The used rows (or, as earlier versions wrote, the whole table).
    rows = (k,) if "capacity" in z else (cap,)
    for name in ("key_sa", "key_next", "n"):
        if z[name].shape != rows:
            bad(f"{name} must have {rows[0]} rows")
    sa, nxt, n = z["key_sa"][:k], z["key_next"][:k], z["n"][:k]
    if k and not (
        0 <= sa.min() and sa.max() < n_states * C.N_ACTIONS
        and 0 <= nxt.min() and nxt.max() < n_states
        and np.all(np.isfinite(n)) and n.min() >= 0
    ):  # fmt: skip
        bad("the counts table holds ids out of range or non-finite counts")
    if z["overflow"].shape != () or not np.isfinite(z["overflow"]):
        bad("overflow must be one finite number")
    if (
        z["actions"].shape != ()
        or z["actions"].dtype.kind not in "iu"
        or int(z["actions"]) < 0
    ):
        bad("actions must be one whole number ≥ 0")


def _trim_metrics(path, batches):
    """Keep the metrics lines of checkpointed batches; a line cut short by the
    interruption is dropped with the rest (it is written again)."""
    if not os.path.exists(path):
        return
    lines = []
    with open(path) as f:
        for ln in f:
            try:
                if json.loads(ln)["batch"] < batches:
                    lines.append(ln if ln.endswith("\n") else ln + "\n")
            except (ValueError, KeyError, TypeError):
                continue
    files.write_text(path, "".join(lines))


def run_timestep(run: str) -> float:
    """The physics step a run's states were made with (its config.json; a run
    written before the step was recorded: the model's own)."""
    path = os.path.join(run, "config.json")
    saved = None
    if os.path.exists(path):
        try:
            saved = files.load_json(path).get("timestep")
        except (files.RunFileError, AttributeError):
            saved = None
    if isinstance(saved, (int, float)) and saved > 0:
        return float(saved)
    from mjx_standup.sim.base import load_model

    return float(load_model().opt.timestep)


def env_for_run(run: str, env=None):
    """The simulator for a command on `run`: `env`, or a new one (`make_env`)
    with the physics step asked for (--timestep) or else the run's own. A
    simulator whose step differs from the one the run's states were made with
    is a RunError: its transitions would not be the pipe's."""
    from mjx_standup.sim.cpu_batch import make_env, timestep_setting

    want = run_timestep(run)
    if env is None:
        asked = timestep_setting()
        env = make_env(timestep=want if asked is None else asked)
    got = getattr(env, "timestep", None)
    if got is not None and abs(got - want) > 1e-12:
        raise RunError(
            f"{run} was made with a {want:g} s physics step, this simulator "
            f"steps {got:g} s (pass --timestep {want:g}, or use a new run)"
        )
    return env


def _device(env) -> str:
    """`learn_device` of config.json: JAX's device (Q, counts, mapping; MJX's
    physics), or both simulators of a hybrid run."""
    if getattr(env, "backend", "mjx") == "hybrid":
        from mjx_standup.sim.cpu_batch import describe

        return describe(env)
    return str(jax.devices()[0])


def learn(
    run: str,
    cfg: loop.LearnConfig,
    *,
    resume: bool = False,
    progress=None,
    env: StandupEnv | None = None,
    stop_after: int | None = None,
    expect: dict | None = None,
    force: bool = False,
) -> dict:
    """Run (or resume) Q-learning in `run`; returns the final summary.

    A resumed run continues with its saved config; `expect` ({field: value} of
    LearnConfig) refuses to resume if the saved config differs in those fields.
    A new run refuses a directory holding results of another (q.npy, counts.npz,
    metrics.jsonl) unless `force`.
    `stop_after` ends after that many batches of this call (tests use it to
    simulate an interruption).
    """
    cfg.validate()
    states = os.path.join(run, "states.npz")
    if not os.path.exists(states):
        raise RunError(f"{states} not found: run `mjx-standup statespace --out {run}`")
    cfg_path = os.path.join(run, "config.json")
    ckpt = os.path.join(run, "checkpoint.npz")
    metrics = os.path.join(run, "metrics.jsonl")
    if resume:
        if not os.path.exists(ckpt):
            raise RunError(f"nothing to resume: {ckpt} not found")
        given = cfg
        try:
            with open(cfg_path) as f:
                cfg = config_from_dict(json.load(f)["learn"])
            cfg.validate()
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise RunError(f"{cfg_path}: not a learning run's config ({e})") from None
        # How a batch is played changes no result: this call's choice holds.
        cfg = dataclasses.replace(
            cfg, **{k: getattr(given, k) for k in loop.EXECUTION_FIELDS}
        )
        for name, value in (expect or {}).items():
            if name in loop.EXECUTION_FIELDS:
                continue
            if getattr(cfg, name) != value:
                raise RunError(
                    f"{run} was started with {name} = {getattr(cfg, name)!r}; "
                    f"--resume continues it as it was (drop the option, or use a "
                    "new --out)"
                )
    elif os.path.exists(ckpt):
        raise RunError(f"{run} already holds a learning run (use --resume)")
    else:
        results = [n for n in RESULT_FILES if os.path.lexists(os.path.join(run, n))]
        if results and not force:
            raise RunError(
                f"{run} holds results of an earlier run ({', '.join(results)}); "
                "use --force to replace them, or a new --out"
            )
    table, grid, init = pipe.load(states)
    env = env_for_run(run, env)
    if resume:
        done, q, counts, actions = _load_checkpoint(run, cfg, int(table.n))
        _trim_metrics(metrics, done)
    else:
        meta = files.load_json(cfg_path) if os.path.exists(cfg_path) else {}
        meta.update(
            learn=_config_dict(cfg),
            learn_versions=dict(jax=jax.__version__),
            learn_device=_device(env),
            learn_backend=env.backend,
            **(
                {"learn_mjx_share": env.share, "learn_mjx_tail": env.tail}
                if env.backend == "hybrid"
                else {}
            ),
            learn_mjx_contacts=mjx_contacts(env),
            learn_motion=env.motion.to_dict(),
            learn_timestep=getattr(env, "timestep", None),
            # XLA's flags, e.g. --deterministic's (a GPU run's reproducibility).
            learn_xla_flags=os.environ.get("XLA_FLAGS", ""),
        )
        files.write_text(cfg_path, json.dumps(meta, indent=1))
        q = qlearn.init(int(table.n))
        key = jax.random.PRNGKey(cfg.seed)
        q, (s, a, s2, valid) = loop.warm_start(
            env, cfg, q, table, grid, jax.random.fold_in(key, 1 << 30)
        )
        counts = M.Counts.start(cfg.counts_capacity)
        if cfg.warm_counts:
            counts = M.add(counts, s, a, s2, valid.astype(jnp.float32),
                           limit=cfg.counts_capacity)  # fmt: skip
        done = actions = 0
        _save_checkpoint(run, done, q, counts, actions)
        if os.path.exists(metrics):
            os.remove(metrics)
    base = jax.random.PRNGKey(cfg.seed)
    total = cfg.n_batches
    last = None
    this_call = 0
    while done < total and (stop_after is None or this_call < stop_after):
        t0 = time.perf_counter()
        q, counts, summary, chosen, (alpha, eps) = loop.learn_batch(
            env, cfg, jax.random.fold_in(base, done), q, counts, table, grid,
            done, actions,
        )  # fmt: skip
        jax.block_until_ready(q)
        actions += chosen
        seconds = time.perf_counter() - t0
        line = dict(
            batch=done,
            episodes=(done + 1) * cfg.batch,
            epsilon=float(eps[0]),
            alpha=float(alpha[0]),
            epsilon_last=float(eps[-1]),
            alpha_last=float(alpha[-1]),
            actions=actions,
            **summary,
            episodes_per_s=cfg.batch / seconds,
            counts_rows=int(counts.size),
            counts_overflow=float(counts.overflow),
        )
        if getattr(env, "last_split", None):  # hybrid: each half's seconds
            line["split"] = env.last_split
        with open(metrics, "a") as f:
            f.write(json.dumps(line) + "\n")
        done += 1
        this_call += 1
        last = line
        if done % cfg.checkpoint_every == 0 or done == total:
            _save_checkpoint(run, done, q, counts, actions)
        if progress is not None:
            progress(done, total, line)
    return dict(batches=done, total=total, last=last, init=init)


@dataclasses.dataclass
class LearnedRun:
    """What a learning run provides: the state table, Q and counts."""

    table: StateTable
    grid: Grid
    special: SpecialStates
    q: np.ndarray
    counts: tuple  # (s, a, s_next, n)

    def policy(self, tau: float) -> np.ndarray:
        """σ [S, 730] from Q by the reference's softmax (τ = 0: argmax) over the
        actions the counts show were tried; terminal states and states with no
        tried action take the reset action."""
        sp = self.special
        return policy_from_q(
            self.q,
            tau=tau,
            actions=ACTIONS,
            terminal=[sp.fallen, sp.collided, sp.far, sp.goal],
            tried=tried_from_counts(self.counts, self.q.shape),
        )

    def visits(self) -> np.ndarray:
        """Observations per state [S] in the counts."""
        return np.bincount(
            self.counts[0].astype(np.int64),
            weights=self.counts[3],
            minlength=self.q.shape[0],
        )


def load_learned(run: str) -> LearnedRun:
    """Read the state table, Q and counts of a learning run directory."""
    paths = {n: os.path.join(run, n) for n in ("states.npz", "q.npy", "counts.npz")}
    for path in paths.values():
        if not os.path.exists(path):
            raise RunError(
                f"{path} not found (a run needs `mjx-standup statespace` and `learn`)"
            )
    table, grid, init = pipe.load(paths["states.npz"])
    f, c, far, g = (
        int(table.fallen),
        int(table.collided),
        int(table.far),
        int(table.goal),
    )
    q = files.load_npy(paths["q.npy"])
    n = int(table.n)
    if q.shape != (n, C.N_ACTIONS) or q.dtype.kind != "f":
        raise files.RunFileError(
            paths["q.npy"],
            f"Q has shape {q.shape}, the run's {n} states x {C.N_ACTIONS} actions "
            "need a float array of that shape",
        )
    counts = files.read_counts(
        files.load_npz(paths["counts.npz"]), n, C.N_ACTIONS, source=paths["counts.npz"]
    )
    return LearnedRun(table, grid, SpecialStates(init, f, c, far, g), q, counts)
