"""Runtime monitoring under faults (paper §III-E), for one scenario or a whole sweep.

Every iteration, for each scenario still running (`monitor.config.Scenario`):

1. build the learned model from the current policy σ and counts M
   (`verify.build_choice_model`) and check it: P(F goal), P(F fallen),
   P(F collided), P(F far) and `total` = P(F fallen | collided | far), read at the
   initial state;
2. repair σ (`verify.repair`; the reference monitor's "total" repair by default,
   or a δ schedule) and check again (`total_af`, the `_af` readings); on a GPU
   steps 1-2 of all scenarios run as batched device programs (`verify_batch`),
   the models built where σ and the counts are (`verify.device`);
3. then all scenarios' episodes run as one batch in one compiled program (the
   fault and perturbations are per-robot data, σ a [G, S, 730] table indexed by
   scenario), each robot sampling its actions from its scenario's repaired σ;
4. each scenario's observed transitions are added to its counts and its terminal
   outcomes recorded. (s, a) totals above K = 1000 are rescaled to K once, when
   the learned counts are loaded (the reference), or after every iteration
   (`MonitorConfig.rescale="iteration"`).

Iteration 0 takes σ from the learned Q (softmax, τ = 10, over the actions the
counts show were tried); later iterations start from the last repaired σ.

A scenario stops with a reason (`config.Stop`): `bound` when the policy it ran
already met λ on the evidence it produced (total ≤ λ before repair), `converged`
when repair gained less than ε (total − total_af < ε, from the second iteration
on), or `iterations`. A stopped scenario's robots keep their place in the batch (so
the compiled program never changes) but are no longer recorded.

Files (`monitor.store`): a resumed run trims rows past the checkpoint and replays
the rest exactly: robot j of a scenario in iteration i uses the key
fold_in(fold_in(key(seed), i), j).
"""

from __future__ import annotations

import dataclasses
import math
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

from mjx_standup import files
from mjx_standup.learn import counts as M
from mjx_standup.learn import loop as L
from mjx_standup.learn.run import (
    ACTIONS,
    LearnedRun,
    RunError,
    env_for_run,
    load_learned,
)
from mjx_standup.monitor import catalogue, store
from mjx_standup.monitor.config import (
    MonitorConfig,
    MonitorError,
    Scenario,
    Schedule,
    Stop,
    parse_schedule,
)
from mjx_standup.monitor.store import OUTCOMES, Row, ScenarioFiles
from mjx_standup.sim.cpu_batch import mjx_contacts
from mjx_standup.sim.env import EnvParams, StandupEnv
from mjx_standup.sim.faults import FaultError
from mjx_standup.verify.device import DeviceModel, device_model, reach_labels_device
from mjx_standup.verify.dtmc import UNSAFE_LABELS, build_choice_model
from mjx_standup.verify.reach import reach_labels_many
from mjx_standup.verify.repair import repair, repair_many


def readings(model, weights, precision):
    """({label: P(F label) at init}, the ReachResult of `total`)."""
    return readings_many([model], [weights], [precision])[0]


def readings_many(models, weights, precisions, layout="ell"):
    """`readings` of several models (ChoiceModels, or DeviceModels: read on the
    device), as batched programs (one per precision); `layout`: the mat-vec's
    (`verify.reach.LAYOUTS`)."""
    out = [None] * len(models)
    for p in sorted(set(precisions)):
        which = [i for i, q in enumerate(precisions) if q == p]
        if isinstance(models[which[0]], DeviceModel):
            res = reach_labels_device(
                [models[i] for i in which],
                [weights[i] for i in which],
                OUTCOMES,
                unsafe=UNSAFE_LABELS,
                epsilon=p,
                layout=layout,
            )
        else:
            res = reach_labels_many(
                [models[i].dtmc(weights[i]) for i in which],
                labels=OUTCOMES,
                unsafe=UNSAFE_LABELS,
                epsilon=p,
                layout=layout,
            )
        for i, r in zip(which, res):
            m = models[i]
            out[i] = ({k: float(v.at(m.init)) for k, v in r.items()}, r["total"])
    return out


def _capacity(n_rows: int, extra: int) -> int:
    need = max(1024, 2 * (n_rows + extra))
    return 1 << math.ceil(math.log2(need))


def _robot_keys(scenarios, episodes, iteration):
    keys = []
    for sc, n in zip(scenarios, episodes):
        k = jax.random.fold_in(jax.random.PRNGKey(sc.seed), iteration)
        keys.append(jax.vmap(lambda j, k=k: jax.random.fold_in(k, j))(jnp.arange(n)))
    return jnp.concatenate(keys)


@dataclasses.dataclass
class _State:
    """What changes from one iteration to the next, per scenario."""

    done: int  # iterations finished
    policies: list[np.ndarray]  # σ [S, 730]
    counts: list[M.Counts]
    reasons: list[int]  # Stop values


@dataclasses.dataclass
class _Before:
    """One scenario's learned model and readings before repair."""

    model: object  # verify.ChoiceModel
    weights: np.ndarray  # σ on the model's choices
    readings: dict  # label -> P(F label) at init
    total: object  # the ReachResult of total
    started: float  # perf_counter at the check's start


@dataclasses.dataclass
class _Checked:
    """One scenario's check, repair and re-check in one iteration."""

    row: Row
    repaired: np.ndarray  # σ [S, 730] to play
    extra: dict  # for iterations.jsonl


class _Monitor:
    """The monitoring of a list of scenarios on one learned run (see the module)."""

    def __init__(self, run, out, scenarios, cfg, env):
        cfg.validate()
        if not scenarios:
            raise MonitorError("no scenarios to run")
        slugs = [s.slug for s in scenarios]
        if len(set(slugs)) != len(slugs):
            raise MonitorError(
                "two scenarios are the same (fault, schedule, seed and episodes)"
            )
        self.schedules: list[Schedule] = [parse_schedule(s.schedule) for s in scenarios]
        # Each scenario's settings: the config with the scenario's own values.
        self.cfgs = [sc.config(cfg) for sc in scenarios]
        try:
            self.learned: LearnedRun = load_learned(run)
            self.sigma0 = self.learned.policy(cfg.tau)
            self.sigma0s = [
                self.sigma0 if c.tau == cfg.tau else self.learned.policy(c.tau)
                for c in self.cfgs
            ]
        except (RunError, ValueError) as e:
            raise MonitorError(f"{run}: {e}" if run not in str(e) else str(e)) from None
        self.top = catalogue.top_actions(
            self.sigma0, self.learned.visits(), catalogue.MAX_TOP
        )
        try:
            resolved = [catalogue.resolve(s.fault, self.top) for s in scenarios]
        except FaultError as e:
            raise MonitorError(str(e)) from None
        self.run, self.out, self.cfg = run, out, cfg
        self.scenarios = scenarios
        self.specs = [r[0] for r in resolved]
        self.faults = [r[1] for r in resolved]
        self.episodes = [s.episodes or cfg.episodes for s in scenarios]
        self.iterations = [s.iterations or cfg.iterations for s in scenarios]
        try:
            self.env = env_for_run(run, env)
        except RunError as e:
            raise MonitorError(str(e)) from None
        self.group = np.repeat(np.arange(len(scenarios)), self.episodes)
        faults = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *self.faults)
        n = self.group.size
        self.params = EnvParams(
            fault=jax.tree_util.tree_map(lambda x: x[jnp.asarray(self.group)], faults),
            joint_noise=jnp.asarray(
                [math.radians(self.cfgs[g].joint_noise_deg) for g in self.group],
                jnp.float32,
            ),
            friction_scale=jnp.ones(n, jnp.float32),
        )
        self.meta = store.config_json(cfg, scenarios, run, self.specs, self.top)
        self.cfg_path = os.path.join(out, "config.json")
        self.ckpt = os.path.join(out, "checkpoint.npz")

    # -- start or resume

    def start(self, resume: bool, force: bool = False) -> _State:
        try:
            files.check_writable(self.out)
        except files.RunFileError as e:
            raise MonitorError(str(e)) from None
        self.files = [ScenarioFiles(self.out, s) for s in self.scenarios]
        if resume:
            return self._resume()
        if os.path.exists(self.ckpt):
            raise MonitorError(
                f"{self.out} already holds a monitoring run (use --resume)"
            )
        earlier = [f.csv for f in self.files if os.path.lexists(f.csv)]
        if earlier and not force:
            raise MonitorError(
                f"{earlier[0]} exists (results of an earlier run); use --force to "
                "replace them, or another --out"
            )
        timestep = getattr(self.env, "timestep", None)
        meta = dict(
            self.meta,
            versions=store.versions(),
            xla_flags=os.environ.get("XLA_FLAGS", ""),  # e.g. --deterministic's
            device=self.env_device(),
            backend=self.env.backend,
            **(
                {"mjx_share": self.env.share, "mjx_tail": self.env.tail}
                if self.env.backend == "hybrid"
                else {}
            ),
            mjx_contacts=mjx_contacts(self.env),
            motion=self.env.motion.to_dict(),
            timestep=timestep,
            # The physical reference of the summary: the scripted stand-up
            # under each fault (catalogue.scripted_outcomes).
            scripted=catalogue.scripted_outcomes(
                dict(zip(self.specs, self.faults)),
                getattr(self.env, "model_path", None),
                self.env.motion,
                timestep,
            ),
        )
        files.write_json(self.cfg_path, meta)
        for f in self.files:
            f.clear()
        extra = max(self.iterations) * sum(self.episodes) * self.cfg.max_steps
        cap = _capacity(self.learned.counts[0].size, extra)
        s, a, s2, n = self.learned.counts
        base = M.add(M.Counts.empty(cap), s, a, s2, np.asarray(n, np.float32))
        counts = [
            M.rescale(base, c.rescale_k) if c.rescale == "load" else base
            for c in self.cfgs
        ]
        k = len(self.scenarios)
        return _State(0, list(self.sigma0s), counts, [int(Stop.RUNNING)] * k)

    def env_device(self) -> str:
        if self.env.backend == "mjx":
            return str(jax.devices()[0])
        from mjx_standup.sim.cpu_batch import describe

        return describe(self.env)

    def _resume(self) -> _State:
        if not os.path.exists(self.ckpt):
            raise MonitorError(f"nothing to resume: {self.ckpt} not found")
        store.check_same_run(self.cfg_path, self.meta, self.out)
        done, policies, counts, reasons = store.load_checkpoint(
            self.ckpt, len(self.scenarios), self.learned.q.shape
        )
        for f in self.files:
            f.trim(done)
        return _State(done, policies, counts, reasons)

    # -- one iteration, step by step

    def model(self, policy: np.ndarray, counts):
        """(the learned model, σ's weights on it) from σ and the counts."""
        return build_choice_model(
            policy, counts.arrays(), self.learned.special, actions=ACTIONS
        )

    def device_model(self, policy: np.ndarray, counts: M.Counts) -> DeviceModel:
        """The learned model built on the device, from σ and the counts table
        where they are (`verify.device`): what the batched check reads."""
        return device_model(
            policy,
            counts.key_sa,
            counts.key_next,
            counts.n,
            counts.size,
            self.learned.special,
            n_actions=ACTIONS.n,
            reset=ACTIONS.reset,
        )

    def check(self, g: int, policy: np.ndarray, counts):
        """The scenario's learned model, σ on it and its readings before repair."""
        ts = time.perf_counter()
        model, w = self.model(policy, counts)
        before, total = readings(model, w, self.cfgs[g].precision)
        return _Before(model, w, before, total, ts)

    def repair_options(self, g: int) -> dict:
        cfg, schedule = self.cfgs[g], self.schedules[g]
        return dict(
            bound=cfg.bound,
            deltas=schedule.deltas,
            improve_eps=cfg.improve_eps,
            mode=schedule.mode.value,
            ties=cfg.repair_ties,
        )

    def finish(self, g: int, it: int, b: _Before, rep, after=None) -> _Checked:
        """Check the repaired σ (unless `after` holds its readings); the
        iteration's row and extras."""
        cfg = self.cfgs[g]
        if after is None:
            after = readings(b.model, rep.weights, cfg.precision)
        after, total_af = after
        row = Row(
            iteration=it,
            total=b.readings["total"],
            total_af=after["total"],
            **{f"p_{k}": b.readings[k] for k in OUTCOMES},
            **{f"p_{k}_af": after[k] for k in OUTCOMES},
            bound_reached=bool(after["total"] + total_af.bound <= cfg.bound),
            repair_sweeps=rep.sweeps,
        )
        extra = dict(
            repair_reason=rep.reason,
            total_bound=b.total.bound,
            total_af_bound=total_af.bound,
            states=b.model.n_states,
            choices=b.model.n_choices,
            check_repair_seconds=time.perf_counter() - b.started,
        )
        return _Checked(row, b.model.dense_policy(rep.weights, ACTIONS.n), extra)

    def check_and_repair(self, g: int, it: int, policy: np.ndarray, counts) -> _Checked:
        """Check σ on the scenario's model, repair it, check the repaired σ."""
        b = self.check(g, policy, counts)
        return self.finish(
            g, it, b, repair(b.model, b.weights, **self.repair_options(g))
        )

    def check_and_repair_all(self, it: int, todo, policies, counts, status=None):
        """`check_and_repair` of every scenario in `todo` as batched device
        programs: the learned models built on the device, the readings of all of
        them (`verify.device.reach_labels_device`), their repairs
        (`verify.repair_many`), the readings of the repaired σ."""
        if status is not None:
            status(
                f"iteration {it + 1}: check and repair {len(todo)} scenarios, batched"
            )
        ts = time.perf_counter()
        models = [self.device_model(policies[g], counts[g]) for g in todo]
        weights = [m.w for m in models]
        precisions = [self.cfgs[g].precision for g in todo]
        before = readings_many(models, weights, precisions)
        reps = repair_many(
            models, weights, options=[self.repair_options(g) for g in todo]
        )
        after = readings_many(models, [r.weights for r in reps], precisions)
        return {
            g: self.finish(
                g, it, _Before(models[j], weights[j], *before[j], ts), reps[j], after[j]
            )
            for j, g in enumerate(todo)
        }

    def play(self, it: int, policies: list[np.ndarray]) -> L.Episodes:
        """Every scenario's episodes of iteration `it`, one batch."""
        values = jnp.stack([jnp.asarray(p, jnp.float32) for p in policies])
        return L.play(
            self.env,
            _robot_keys(self.scenarios, self.episodes, it),
            values,
            self.group,
            self.params,
            self.learned.table,
            self.learned.grid,
            max_steps=self.cfg.max_steps,
            sample_mode=1,
            start_mode=0,
        )

    def stop_reason(self, g: int, it: int, row: Row) -> Stop:
        cfg = self.cfgs[g]
        if cfg.early_stop and row.total <= cfg.bound:
            return Stop.BOUND
        if cfg.early_stop and it >= 1 and row.total - row.total_af < cfg.improve_eps:
            return Stop.CONVERGED
        if it + 1 >= self.iterations[g]:
            return Stop.ITERATIONS
        return Stop.RUNNING

    def iteration(self, st: _State, status, progress) -> None:
        it, n = st.done, len(self.scenarios)
        total_its = max(self.iterations)
        t0 = time.perf_counter()
        checked: dict[int, _Checked] = {}
        todo = [g for g in range(n) if not st.reasons[g]]
        if self.verify_batch and len(todo) > 1:
            checked = self.check_and_repair_all(
                it, todo, st.policies, st.counts, status
            )
        for g in todo if not checked else ():
            if status is not None:
                status(
                    f"iteration {it + 1}/{total_its}: check and repair "
                    f"{g + 1}/{n} ({self.scenarios[g].fault})"
                )
            checked[g] = self.check_and_repair(g, it, st.policies[g], st.counts[g])
        check_seconds = time.perf_counter() - t0  # all scenarios' check + repair
        if status is not None:
            status(f"iteration {it + 1}/{total_its}: {self.group.size} episodes")
        playing = [checked[g].repaired if g in checked else p for g, p in
                   enumerate(st.policies)]  # fmt: skip
        rec = self.play(it, playing)
        observed = np.asarray(rec.valid) & (np.asarray(rec.a) != ACTIONS.reset)
        rec_np = rec.map(np.asarray)
        seconds = time.perf_counter() - t0
        for g, c in checked.items():
            cols = self.group == g
            mine = rec_np.map(lambda x, c=cols: x[:, c])
            summary = L.episode_summary(mine)
            weight = jnp.asarray(observed & cols[None, :], jnp.float32)
            st.counts[g] = M.add(st.counts[g], rec.s, rec.a, rec.s_next, weight)
            if self.cfgs[g].rescale == "iteration":
                st.counts[g] = M.rescale(st.counts[g], self.cfgs[g].rescale_k)
            st.policies[g] = c.repaired
            out = summary["outcomes"]
            row = dataclasses.replace(
                c.row,
                **{k: out[k] for k in OUTCOMES},
                cap=out["cap"],
                reset=out["reset"],
                seconds=seconds,
            )
            reason = self.stop_reason(g, it, row)
            c.extra.update(
                scenario=self.scenarios[g].slug,
                spec=self.specs[g],
                episodes=self.episodes[g],
                stop=reason.label if reason else None,
                counts_rows=int(st.counts[g].size),
                counts_overflow=float(st.counts[g].overflow),
                check_seconds=check_seconds,
                checked=len(checked),
                ends=L.episode_ends(mine),
            )
            self.files[g].append(row, c.extra)
            st.reasons[g] = int(reason)
            if progress is not None:
                progress(it, self.scenarios[g], row, reason.label if reason else None)
        st.done += 1
        store.save_checkpoint(self.ckpt, st.done, st.policies, st.counts, st.reasons)

    def results(self, st: _State) -> dict:
        return {
            s.slug: dict(
                rows=store.read_rows(f.csv) if os.path.exists(f.csv) else [],
                reason=Stop(st.reasons[g]).label,
                spec=self.specs[g],
                dir=f.dir,
            )
            for g, (s, f) in enumerate(zip(self.scenarios, self.files))
        }


def monitor(
    run: str,
    out: str,
    scenarios: list[Scenario],
    cfg: MonitorConfig | None = None,
    *,
    resume: bool = False,
    progress=None,
    status=None,
    env: StandupEnv | None = None,
    stop_after: int | None = None,
    force: bool = False,
    verify_batch: bool | None = None,
) -> dict:
    """Monitor every scenario on the learned `run`, writing into `out`.

    `verify_batch`: check and repair all scenarios of an iteration as batched
    device programs (models built on the device, `verify.device`; readings and
    `verify.repair_many`; same results); None: where JAX runs on an
    accelerator, since on a CPU a batch costs its slowest member's iterations for
    every member.

    `progress(iteration, scenario, row, reason)` is called after each scenario's
    row (a `store.Row`), `status(text)` when a phase of an iteration starts.
    `stop_after` ends after that many iterations of this call (tests use it to
    simulate an interruption). A new run refuses to replace the rows of an
    earlier one in `out` unless `force`. Returns {slug: {"rows": [...], "reason":
    ...}}.
    """
    cfg = MonitorConfig() if cfg is None else cfg
    m = _Monitor(run, out, scenarios, cfg, env)
    m.verify_batch = (
        jax.default_backend() != "cpu" if verify_batch is None else verify_batch
    )
    st = m.start(resume, force)
    this_call = 0
    while st.done < max(m.iterations) and any(r == Stop.RUNNING for r in st.reasons):
        if stop_after is not None and this_call >= stop_after:
            break
        m.iteration(st, status, progress)
        this_call += 1
    return m.results(st)
