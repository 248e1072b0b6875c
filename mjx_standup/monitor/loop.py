"""Runtime monitoring under faults (paper §III-E), for one scenario or a whole sweep.

A *scenario* is a fault, a repair schedule, a seed and a number of episodes per
iteration. Every iteration, for each scenario still running:

1. build the learned model from the current policy σ and counts M
   (`verify.build_choice_model`) and check it: P(F goal), P(F fallen),
   P(F collided), P(F far) and `total` = P(F fallen | collided | far), read at the
   initial state;
2. repair σ (`verify.repair`; the reference monitor's "total" repair by default,
   or a δ schedule) and check again (`total_af`, the `_af` readings);
3. then all scenarios' episodes run as one batch in one compiled program (the
   fault and perturbations are per-robot data, σ a [G, S, 730] table indexed by
   scenario), each robot sampling its actions from its scenario's repaired σ;
4. each scenario's observed transitions are added to its counts, whose (s, a)
   totals above K = 1000 are rescaled to K, and its terminal outcomes recorded.

Iteration 0 takes σ from the learned Q (softmax, τ = 10, over the actions the
counts show were tried); later iterations start from the last repaired σ.

A scenario stops with a reason: `bound` when the policy it ran already met λ on
the evidence it produced (total ≤ λ before repair), `converged` when repair
gained less than ε (total − total_af < ε, from the second iteration on), or
`iterations`. A stopped scenario's robots keep their place in the batch (so the
compiled program never changes) but are no longer recorded.

On disk (`out`): `config.json` (config, scenarios, source run, versions),
per scenario `<slug>/iterations.csv` and `<slug>/iterations.jsonl` (one row per
iteration, appended as it finishes) and one `checkpoint.npz` for all scenarios
(σ and counts, renamed into place after the rows are written). A resumed run
trims rows past the checkpoint and replays the rest exactly: robot j of a
scenario in iteration i uses the key fold_in(fold_in(key(seed), i), j).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import re
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjx_standup.learn import counts as M
from mjx_standup.learn import loop as L
from mjx_standup.learn import pipe
from mjx_standup.monitor import catalogue
from mjx_standup.sim.env import EnvParams, StandupEnv
from mjx_standup.sim.faults import FaultError
from mjx_standup.verify.dtmc import (
    RESET_ACTION,
    UNSAFE_LABELS,
    SpecialStates,
    build_choice_model,
    policy_from_q,
    tried_from_counts,
)
from mjx_standup.verify.reach import reach_labels
from mjx_standup.verify.repair import PAPER_DELTAS, TOTAL_DELTA, repair

OUTCOMES = ("goal", "fallen", "collided", "far")
COLUMNS = (
    "iteration",
    "goal",
    "fallen",
    "collided",
    "far",
    "total",
    "total_af",
    "p_goal",
    "p_fallen",
    "p_collided",
    "p_far",
    "p_fallen_af",
    "p_collided_af",
    "p_far_af",
    "bound_reached",
    "seconds",
    # Beyond the paper's columns: episodes that hit the step cap, or reached a
    # state with no tried action (σ: reset), and the repaired goal reading.
    "cap",
    "reset",
    "p_goal_af",
    "repair_sweeps",
)
STOP_REASONS = ("running", "bound", "converged", "iterations")


class MonitorError(ValueError):
    """A monitoring run that cannot be done as asked (one line for the CLI)."""


@dataclasses.dataclass(frozen=True)
class MonitorConfig:
    iterations: int = 10
    episodes: int = 50  # per iteration and scenario (a scenario may override)
    max_steps: int = 30
    tau: float = 10.0  # softmax temperature of σ from Q
    bound: float = 1e-3  # λ
    improve_eps: float = 1e-6  # ε
    joint_noise_deg: float = 2.0  # initial joint noise of every episode
    rescale_k: float = M.RESCALE_K
    precision: float = 1e-6  # certified error of every check
    early_stop: bool = True

    def validate(self) -> None:
        for name in ("iterations", "episodes", "max_steps"):
            if getattr(self, name) < 1:
                raise MonitorError(f"{name} must be ≥ 1, got {getattr(self, name)}")
        if not 0 <= self.bound <= 1:
            raise MonitorError(f"the bound λ must be in [0, 1], got {self.bound}")
        if not 0 < self.improve_eps < 1 or not 0 < self.precision < 1:
            raise MonitorError("ε and the precision must be in (0, 1)")
        for name in ("tau", "joint_noise_deg", "rescale_k"):
            if not math.isfinite(getattr(self, name)):
                raise MonitorError(
                    f"{name} must be a finite number, got {getattr(self, name)}"
                )
        if self.tau < 0 or self.joint_noise_deg < 0 or self.rescale_k <= 0:
            raise MonitorError("need τ ≥ 0, joint noise ≥ 0 and K > 0")


def parse_schedule(text: str) -> tuple[str, tuple[float, ...]]:
    """`total` (δ = 1e-6), `total:<δ>`, or a δ list such as `0.2,0.1,0.05,0.01`."""
    t = text.strip()
    if t in ("total", ""):
        return "total", (TOTAL_DELTA,)
    if t == "paper":
        return "delta", PAPER_DELTAS
    mode, values = ("total", t[6:]) if t.startswith("total:") else ("delta", t)
    try:
        deltas = tuple(float(v) for v in values.split(",") if v.strip())
    except ValueError:
        deltas = ()
    if not deltas or any(not 0 < d < 1 for d in deltas):
        raise MonitorError(
            f"bad repair schedule {text!r}: use 'total', 'total:<δ>', 'paper' or "
            "δ values in (0, 1) such as 0.2,0.1,0.05,0.01"
        )
    if mode == "total" and len(deltas) != 1:
        raise MonitorError(f"bad repair schedule {text!r}: 'total' takes one δ")
    return mode, deltas


@dataclasses.dataclass(frozen=True)
class Scenario:
    fault: str  # a catalogue name or fault grammar
    schedule: str = "total"
    seed: int = 0
    episodes: int | None = None  # None: MonitorConfig.episodes

    @property
    def slug(self) -> str:
        f = re.sub(r"[^A-Za-z0-9._-]+", "-", self.fault).strip("-")
        s = re.sub(r"[^A-Za-z0-9._-]+", "-", self.schedule).strip("-")
        return f"{f}__{s}__seed{self.seed}"


@dataclasses.dataclass
class _Learned:
    """What a learning run provides: the state table, Q and counts."""

    table: object
    grid: object
    special: SpecialStates
    q: np.ndarray
    counts: tuple


def load_learned(run: str) -> _Learned:
    files = {n: os.path.join(run, n) for n in ("states.npz", "q.npy", "counts.npz")}
    for path in files.values():
        if not os.path.exists(path):
            raise MonitorError(
                f"{path} not found (a run needs `mjx-standup statespace` and `learn`)"
            )
    table, grid, init = pipe.load(files["states.npz"])
    f, c, far, g = (
        int(table.fallen),
        int(table.collided),
        int(table.far),
        int(table.goal),
    )
    q = np.load(files["q.npy"], allow_pickle=False)
    with np.load(files["counts.npz"], allow_pickle=False) as z:
        counts = tuple(np.asarray(z[k]) for k in ("s", "a", "s_next", "n"))
    if q.shape[0] != int(table.n):
        raise MonitorError(
            f"{files['q.npy']} has {q.shape[0]} states, the table {int(table.n)}"
        )
    return _Learned(table, grid, SpecialStates(init, f, c, far, g), q, counts)


def initial_policy(learned: _Learned, tau: float) -> np.ndarray:
    sp = learned.special
    return policy_from_q(
        learned.q,
        tau=tau,
        terminal=[sp.fallen, sp.collided, sp.far, sp.goal],
        tried=tried_from_counts(learned.counts, learned.q.shape),
    )


def _counts_table(arrays, capacity: int) -> M.Counts:
    s, a, s2, n = arrays
    return M.add(M.Counts.empty(capacity), s, a, s2, np.asarray(n, np.float32))


def _capacity(n_rows: int, extra: int) -> int:
    need = max(1024, 2 * (n_rows + extra))
    return 1 << math.ceil(math.log2(need))


def _readings(model, weights, precision):
    """({label: P(F label) at init}, the ReachResult of `total`)."""
    res = reach_labels(
        model.dtmc(weights),
        labels=OUTCOMES,
        unsafe=UNSAFE_LABELS,
        epsilon=precision,
    )
    return {k: float(v.at(model.init)) for k, v in res.items()}, res["total"]


def write_text(path: str, text: str) -> None:
    """Write a text file atomically (a temporary name, then a rename)."""
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, path)


class _Writer:
    """Per-scenario CSV and JSONL files, appended row by row."""

    def __init__(self, out: str, sc: Scenario):
        self.dir = os.path.join(out, sc.slug)
        os.makedirs(self.dir, exist_ok=True)
        self.csv = os.path.join(self.dir, "iterations.csv")
        self.jsonl = os.path.join(self.dir, "iterations.jsonl")

    def trim(self, rows: int) -> None:
        """Keep the header and the first `rows` complete rows of both files."""
        for path, header in ((self.csv, True), (self.jsonl, False)):
            if not os.path.exists(path):
                continue
            with open(path) as f:
                lines = [ln for ln in f if ln.endswith("\n")]
            write_text(path, "".join(lines[: rows + (1 if header else 0)]))

    def append(self, row: dict, extra: dict) -> None:
        new = not os.path.exists(self.csv)
        buf = io.StringIO()
        w = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
        if new:
            w.writeheader()
        w.writerow({k: _cell(row[k]) for k in COLUMNS})
        with open(self.csv, "a") as f:
            f.write(buf.getvalue())
        with open(self.jsonl, "a") as f:
            f.write(json.dumps({**row, **extra}) + "\n")


def _cell(v):
    if isinstance(v, bool):
        return int(v)
    if isinstance(v, float):
        return repr(float(v))
    return v


def read_rows(path: str) -> list[dict]:
    """The rows of an iterations.csv, numbers parsed."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))

    def number(v: str):
        try:
            return int(v)
        except ValueError:
            return float(v)

    return [{k: number(v) for k, v in r.items()} for r in rows]


def _versions() -> dict:
    import mujoco

    return dict(jax=jax.__version__, mujoco=mujoco.__version__, numpy=np.__version__)


def _config_json(cfg, scenarios, run, specs, top) -> dict:
    return dict(
        monitor=dataclasses.asdict(cfg),
        scenarios=[
            dataclasses.asdict(s) | dict(slug=s.slug, spec=specs[i])
            for i, s in enumerate(scenarios)
        ],
        run=os.path.abspath(run),
        top_actions=top,
    )


def _save_checkpoint(path, iteration, policies, counts, reasons):
    arrays = dict(iteration=np.int64(iteration), reasons=np.asarray(reasons, np.int64))
    for g, (pol, cnt) in enumerate(zip(policies, counts)):
        st, ac = np.nonzero(pol)
        arrays[f"g{g}_state"] = st.astype(np.int32)
        arrays[f"g{g}_action"] = ac.astype(np.int32)
        arrays[f"g{g}_prob"] = pol[st, ac]
        arrays[f"g{g}_key_sa"] = np.asarray(cnt.key_sa)
        arrays[f"g{g}_key_next"] = np.asarray(cnt.key_next)
        arrays[f"g{g}_n"] = np.asarray(cnt.n)
        arrays[f"g{g}_size"] = np.int64(cnt.size)
        arrays[f"g{g}_overflow"] = np.float64(cnt.overflow)
    tmp = f"{path}.tmp{os.getpid()}.npz"
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def _load_checkpoint(path, n_scen, shape):
    with np.load(path, allow_pickle=False) as z:
        policies, counts = [], []
        for g in range(n_scen):
            pol = np.zeros(shape)
            pol[z[f"g{g}_state"], z[f"g{g}_action"]] = z[f"g{g}_prob"]
            policies.append(pol)
            counts.append(
                M.Counts(
                    key_sa=jnp.asarray(z[f"g{g}_key_sa"]),
                    key_next=jnp.asarray(z[f"g{g}_key_next"]),
                    n=jnp.asarray(z[f"g{g}_n"]),
                    size=jnp.int32(z[f"g{g}_size"]),
                    overflow=jnp.float32(z[f"g{g}_overflow"]),
                )
            )
        return int(z["iteration"]), policies, counts, [int(r) for r in z["reasons"]]


def _robot_keys(scenarios, episodes, iteration):
    keys = []
    for sc, n in zip(scenarios, episodes):
        k = jax.random.fold_in(jax.random.PRNGKey(sc.seed), iteration)
        keys.append(jax.vmap(lambda j, k=k: jax.random.fold_in(k, j))(jnp.arange(n)))
    return jnp.concatenate(keys)


def monitor(
    run: str,
    out: str,
    scenarios: list[Scenario],
    cfg: MonitorConfig = MonitorConfig(),
    *,
    resume: bool = False,
    progress=None,
    status=None,
    env: StandupEnv | None = None,
    stop_after: int | None = None,
) -> dict:
    """Monitor every scenario on the learned `run`, writing into `out`.

    `progress(iteration, scenario, row, reason)` is called after each scenario's
    row, `status(text)` when a phase of an iteration starts. `stop_after` ends
    after that many iterations of this call (tests use it to simulate an
    interruption). Returns {slug: {"rows": [...], "reason": ...}}.
    """
    cfg.validate()
    if not scenarios:
        raise MonitorError("no scenarios to run")
    slugs = [s.slug for s in scenarios]
    if len(set(slugs)) != len(slugs):
        raise MonitorError("two scenarios are the same (fault, schedule and seed)")
    schedules = [parse_schedule(s.schedule) for s in scenarios]
    learned = load_learned(run)
    try:
        sigma0 = initial_policy(learned, cfg.tau)
    except ValueError as e:
        raise MonitorError(f"{run}: {e}") from None
    visits = np.bincount(
        learned.counts[0].astype(np.int64),
        weights=learned.counts[3],
        minlength=learned.q.shape[0],
    )
    top = catalogue.top_actions(sigma0, visits, catalogue.MAX_TOP)
    try:
        resolved = [catalogue.resolve(s.fault, top) for s in scenarios]
    except FaultError as e:
        raise MonitorError(str(e)) from None
    specs = [r[0] for r in resolved]
    episodes = [s.episodes or cfg.episodes for s in scenarios]
    meta = _config_json(cfg, scenarios, run, specs, top)
    if env is None:
        from mjx_standup.sim.cpu_batch import make_env

        env = make_env()
    os.makedirs(out, exist_ok=True)
    cfg_path = os.path.join(out, "config.json")
    ckpt = os.path.join(out, "checkpoint.npz")
    writers = [_Writer(out, s) for s in scenarios]
    shape = learned.q.shape
    if resume:
        if not os.path.exists(ckpt):
            raise MonitorError(f"nothing to resume: {ckpt} not found")
        with open(cfg_path) as f:
            saved = json.load(f)
        if {k: saved[k] for k in ("monitor", "scenarios", "run")} != {
            k: meta[k] for k in ("monitor", "scenarios", "run")
        }:
            raise MonitorError(
                f"{out} holds a monitoring run with other settings; resume it with "
                "the same options, or choose another --out"
            )
        done, policies, counts, reasons = _load_checkpoint(ckpt, len(scenarios), shape)
        for w in writers:
            w.trim(done)
    else:
        if os.path.exists(ckpt):
            raise MonitorError(f"{out} already holds a monitoring run (use --resume)")
        meta["versions"] = _versions()
        meta["device"] = str(jax.devices()[0])
        meta["backend"] = env.backend
        meta["motion"] = env.motion.to_dict()
        write_text(cfg_path, json.dumps(meta, indent=1))
        for w in writers:
            w.trim(0)
            for p in (w.csv, w.jsonl):
                if os.path.exists(p):
                    os.remove(p)
        extra = cfg.iterations * sum(episodes) * cfg.max_steps
        cap = _capacity(learned.counts[0].size, extra)
        base = _counts_table(learned.counts, cap)
        counts = [base] * len(scenarios)
        policies = [sigma0] * len(scenarios)
        reasons = [0] * len(scenarios)
        done = 0
    group = np.repeat(np.arange(len(scenarios)), episodes)
    noise = math.radians(cfg.joint_noise_deg)
    faults = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[r[1] for r in resolved])
    params = EnvParams(
        fault=jax.tree_util.tree_map(lambda x: x[jnp.asarray(group)], faults),
        joint_noise=jnp.full(group.size, noise, jnp.float32),
        friction_scale=jnp.ones(group.size, jnp.float32),
    )
    this_call = 0
    while done < cfg.iterations and any(r == 0 for r in reasons):
        if stop_after is not None and this_call >= stop_after:
            break
        it = done
        t0 = time.perf_counter()
        rows, repaired = {}, []
        for g, sc in enumerate(scenarios):
            if reasons[g]:
                repaired.append(policies[g])
                continue
            if status is not None:
                status(
                    f"iteration {it + 1}/{cfg.iterations}: check and repair "
                    f"{g + 1}/{len(scenarios)} ({sc.fault})"
                )
            ts = time.perf_counter()
            model, w = build_choice_model(
                policies[g], counts[g].arrays(), learned.special
            )
            before, total = _readings(model, w, cfg.precision)
            mode, deltas = schedules[g]
            rep = repair(
                model,
                w,
                bound=cfg.bound,
                deltas=deltas,
                improve_eps=cfg.improve_eps,
                mode=mode,
            )
            after, total_af = _readings(model, rep.weights, cfg.precision)
            repaired.append(model.dense_policy(rep.weights, shape[1]))
            rows[g] = dict(
                iteration=it,
                total=before["total"],
                total_af=after["total"],
                **{f"p_{k}": before[k] for k in OUTCOMES},
                **{f"p_{k}_af": after[k] for k in OUTCOMES},
                bound_reached=bool(after["total"] + total_af.bound <= cfg.bound),
                repair_sweeps=rep.sweeps,
                _extra=dict(
                    repair_reason=rep.reason,
                    total_bound=total.bound,
                    total_af_bound=total_af.bound,
                    states=model.n_states,
                    choices=model.n_choices,
                    check_repair_seconds=time.perf_counter() - ts,
                ),
            )
        if status is not None:
            status(f"iteration {it + 1}/{cfg.iterations}: {group.size} episodes")
        values = jnp.stack([jnp.asarray(p, jnp.float32) for p in repaired])
        rec = L.play(
            env,
            _robot_keys(scenarios, episodes, it),
            values,
            group,
            params,
            learned.table,
            learned.grid,
            max_steps=cfg.max_steps,
            sample_mode=1,
            start_mode=0,
        )
        s, a, _, s2, _, valid, _ = rec
        observed = np.asarray(valid) & (np.asarray(a) != RESET_ACTION)
        rec_np = [np.asarray(x) for x in rec]
        seconds = time.perf_counter() - t0
        for g, sc in enumerate(scenarios):
            if reasons[g]:
                continue
            cols = group == g
            summary = L.episode_summary([x[:, cols] for x in rec_np])["outcomes"]
            weight = jnp.asarray(observed & cols[None, :], jnp.float32)
            counts[g] = M.rescale(M.add(counts[g], s, a, s2, weight), cfg.rescale_k)
            policies[g] = repaired[g]
            row = rows[g]
            extra = row.pop("_extra")
            row.update(
                {k: summary[k] for k in OUTCOMES},
                cap=summary["cap"],
                reset=summary["reset"],
                seconds=seconds,
            )
            reason = 0
            if cfg.early_stop and row["total"] <= cfg.bound:
                reason = 1
            elif (
                cfg.early_stop
                and it >= 1
                and row["total"] - row["total_af"] < cfg.improve_eps
            ):
                reason = 2
            elif it + 1 >= cfg.iterations:
                reason = 3
            extra.update(
                scenario=sc.slug,
                spec=specs[g],
                episodes=episodes[g],
                stop=STOP_REASONS[reason] if reason else None,
                counts_rows=int(counts[g].size),
                counts_overflow=float(counts[g].overflow),
            )
            writers[g].append(row, extra)
            reasons[g] = reason
            if progress is not None:
                progress(it, sc, row, STOP_REASONS[reason] if reason else None)
        done += 1
        this_call += 1
        _save_checkpoint(ckpt, done, policies, counts, reasons)
    return {
        s.slug: dict(
            rows=read_rows(w.csv) if os.path.exists(w.csv) else [],
            reason=STOP_REASONS[reasons[g]],
            spec=specs[g],
            dir=w.dir,
        )
        for g, (s, w) in enumerate(zip(scenarios, writers))
    }
