"""Learning runs on disk: config, checkpoints, metrics, resume.

A run directory holds `config.json` (the full LearnConfig, seed and versions),
`states.npz` (from `mjx-standup statespace`), `q.npy` [S, 730], `counts.npz`
(arrays s, a, s_next, n and the overflow count) and `metrics.jsonl` (one line per
batch: episodes, ε, α, outcome counts, mean return, episodes/s). Every file is
written to a temporary name and renamed. The resumable state is one file,
`checkpoint.npz` (Q, the counts table, the batch index and the schedule), renamed
into place last, so an interrupted run resumes from its last checkpoint and loses
nothing already written; metrics lines after the checkpoint are dropped on resume.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjx_standup.learn import counts as M
from mjx_standup.learn import loop, pipe, qlearn
from mjx_standup.sim.env import StandupEnv


class RunError(ValueError):
    """A run directory that cannot be used as asked (one line for the CLI)."""


def _atomic(path, write):
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "wb") as f:
        write(f)
    os.replace(tmp, path)


def _config_dict(cfg: loop.LearnConfig) -> dict:
    return dataclasses.asdict(cfg)


def config_from_dict(d: dict) -> loop.LearnConfig:
    d = dict(d)
    d["rewards"] = loop.Rewards(**d.get("rewards", {}))
    return loop.LearnConfig(**d)


def _save_checkpoint(run, batch, q, counts: M.Counts, qp: qlearn.QParams):
    arrays = dict(
        batch=np.int64(batch),
        q=np.asarray(q),
        key_sa=np.asarray(counts.key_sa),
        key_next=np.asarray(counts.key_next),
        n=np.asarray(counts.n),
        size=np.int64(counts.size),
        overflow=np.float64(counts.overflow),
        alpha=np.float64(qp.alpha),
        epsilon=np.float64(qp.epsilon),
    )
    _atomic(os.path.join(run, "q.npy"), lambda f: np.save(f, arrays["q"]))
    s, a, s2, n = counts.arrays()
    _atomic(
        os.path.join(run, "counts.npz"),
        lambda f: np.savez(f, s=s, a=a, s_next=s2, n=n, overflow=arrays["overflow"]),
    )
    _atomic(os.path.join(run, "checkpoint.npz"), lambda f: np.savez(f, **arrays))


def _load_checkpoint(run, cfg: loop.LearnConfig):
    with np.load(os.path.join(run, "checkpoint.npz"), allow_pickle=False) as z:
        counts = M.Counts(
            key_sa=jnp.asarray(z["key_sa"]),
            key_next=jnp.asarray(z["key_next"]),
            n=jnp.asarray(z["n"]),
            size=jnp.int32(z["size"]),
            overflow=jnp.float32(z["overflow"]),
        )
        qp = dataclasses.replace(
            cfg.q_params(),
            alpha=jnp.float32(z["alpha"]),
            epsilon=jnp.float32(z["epsilon"]),
        )
        return int(z["batch"]), jnp.asarray(z["q"]), counts, qp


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
    _atomic(path, lambda f: f.write("".join(lines).encode()))


def learn(
    run: str,
    cfg: loop.LearnConfig,
    *,
    resume: bool = False,
    progress=None,
    env: StandupEnv | None = None,
    stop_after: int | None = None,
) -> dict:
    """Run (or resume) Q-learning in `run`; returns the final summary.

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
        with open(cfg_path) as f:
            saved = json.load(f)
        cfg = config_from_dict(saved["learn"])
    elif os.path.exists(ckpt):
        raise RunError(f"{run} already holds a learning run (use --resume)")
    table, grid, init = pipe.load(states)
    if env is None:
        from mjx_standup.sim.cpu_batch import make_env

        env = make_env()
    if resume:
        done, q, counts, qp = _load_checkpoint(run, cfg)
        _trim_metrics(metrics, done)
    else:
        meta = {}
        if os.path.exists(cfg_path):
            with open(cfg_path) as f:
                meta = json.load(f)
        meta.update(
            learn=_config_dict(cfg),
            learn_versions=dict(jax=jax.__version__),
            learn_device=str(jax.devices()[0]),
            learn_backend=env.backend,
            learn_motion=env.motion.to_dict(),
        )
        _atomic(cfg_path, lambda f: f.write(json.dumps(meta, indent=1).encode()))
        q = qlearn.init(int(table.n))
        key = jax.random.PRNGKey(cfg.seed)
        q, (s, a, s2, valid) = loop.warm_start(
            env, cfg, q, table, grid, jax.random.fold_in(key, 1 << 30)
        )
        counts = M.add(
            M.Counts.empty(cfg.counts_capacity), s, a, s2, valid.astype(jnp.float32)
        )
        qp = cfg.q_params()
        done = 0
        _save_checkpoint(run, done, q, counts, qp)
        if os.path.exists(metrics):
            os.remove(metrics)
    base = jax.random.PRNGKey(cfg.seed)
    total = cfg.n_batches
    last = None
    this_call = 0
    while done < total and (stop_after is None or this_call < stop_after):
        t0 = time.perf_counter()
        q, counts, qp_next, summary = loop.learn_batch(
            env, cfg, jax.random.fold_in(base, done), q, counts, qp, table, grid
        )
        jax.block_until_ready(q)
        seconds = time.perf_counter() - t0
        line = dict(
            batch=done,
            episodes=(done + 1) * cfg.batch,
            epsilon=float(qp.epsilon),
            alpha=float(qp.alpha),
            **summary,
            episodes_per_s=cfg.batch / seconds,
            counts_rows=int(counts.size),
            counts_overflow=float(counts.overflow),
        )
        qp = qp_next
        with open(metrics, "a") as f:
            f.write(json.dumps(line) + "\n")
        done += 1
        this_call += 1
        last = line
        if done % cfg.checkpoint_every == 0 or done == total:
            _save_checkpoint(run, done, q, counts, qp)
        if progress is not None:
            progress(done, total, line)
    return dict(batches=done, total=total, last=last, init=init)
