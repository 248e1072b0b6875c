"""The pipeline as library calls: statespace → learn → check → repair → monitor.

Each stage works on a run directory and takes a typed config (`presets` has the
named ones):

    from mjx_standup import pipeline, presets
    p = presets.get("tiny")
    pipeline.statespace("runs/a", p.pipe)
    pipeline.learn("runs/a", p.learn)
    before = pipeline.check("runs/a")            # P(F label) of σ from Q
    rep = pipeline.repair("runs/a", bound=1e-3)  # greedy repair of that σ
    pipeline.monitor("runs/a", "runs/a/monitor", scenarios, p.monitor)

The command line (`mjx_standup.cli`), `demo` and `sweep` call these functions; so
can any script. Errors a user can cause raise `PipelineError` with one line.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

from mjx_standup import files, presets

PIPE_PARTS = "pipe_parts.npz"  # a statespace call's finished parts, until it ends


class PipelineError(ValueError):
    """A stage that cannot run as asked (one line for the CLI)."""


def _device(env) -> str:
    from mjx_standup.sim.cpu_batch import describe

    return describe(env)


# ------------------------------------------------------------------ stages


def statespace(
    run: str,
    cfg,
    *,
    preset: str | None = None,
    force: bool = False,
    resume: bool = False,
    env=None,
    progress=None,
    announce=None,
) -> dict:
    """The pipe state space (`learn.pipe.PipeConfig`) into run/states.npz and
    run/config.json; returns the result summary. `announce(text)` is told what
    runs on what before the work starts.

    While it runs, run/pipe_parts.npz keeps the parts already played; `resume`
    continues from it (the same pipe as one uninterrupted call), otherwise a
    left-over parts file is discarded. It is removed once the pipe is saved."""
    from mjx_standup.learn import pipe

    try:
        cfg.validate()
    except ValueError as e:
        raise PipelineError(str(e)) from None
    states = os.path.join(run, "states.npz")
    if os.path.exists(os.path.join(run, "checkpoint.npz")):
        raise PipelineError(
            f"{run} holds a learning run on its states; use a new directory"
        )
    if os.path.exists(states) and not force:
        raise PipelineError(f"{states} exists (use --force to replace it)")
    try:
        files.check_writable(run)  # before minutes of simulation
    except files.RunFileError as e:
        raise PipelineError(str(e)) from None

    import jax
    import mujoco

    if env is None:
        from mjx_standup.sim.cpu_batch import make_env

        env = make_env()
    if env.backend == "hybrid":
        env = env.cpu  # a hybrid run's pipe plays on MuJoCo C (HybridEnv)
    config = dict(
        command="statespace",
        preset=preset,
        pipe=dataclasses.asdict(cfg),
        backend=env.backend,
        motion=env.motion.to_dict(),
        timestep=getattr(env, "timestep", None),
        versions=dict(jax=jax.__version__, mujoco=mujoco.__version__),
        device=_device(env),
        date=time.strftime("%Y-%m-%d %H:%M:%S"),
    )
    parts = os.path.join(run, PIPE_PARTS)
    if not resume and os.path.exists(parts):
        os.remove(parts)
    try:
        stored = pipe.open_parts(cfg, env, parts, resume)
    except (pipe.ResumeError, files.RunFileError) as e:
        raise PipelineError(str(e)) from None
    if announce is not None:
        if stored.done:
            announce(f"resuming: {len(stored.done)} part(s) from {parts}")
        announce(
            f"pipe '{preset or 'custom'}': {cfg.prefixes} prefixes x "
            f"{len(cfg.action_ids())} actions x {cfg.repetitions} repetitions "
            f"on {config['device']}"
        )
    result = pipe.generate(cfg, env, progress=progress, parts=stored)
    pipe.save(result, states)
    config["result"] = dict(
        states=result.n_states,
        ordinary_states=result.n_states - 4,
        samples=result.samples,
        kept=result.kept,
        seconds=result.seconds,
    )
    files.write_text(os.path.join(run, "config.json"), json.dumps(config, indent=1))
    if os.path.exists(parts):
        os.remove(parts)
    return config["result"]


def learn(
    run: str,
    cfg,
    *,
    resume: bool = False,
    env=None,
    progress=None,
    stop_after: int | None = None,
    expect: dict | None = None,
    force: bool = False,
) -> dict:
    """Q-learning (`learn.loop.LearnConfig`) in `run`; returns the run's summary:
    batches, episodes, outcome totals, seconds of this call, counts rows.

    A resumed run continues with the settings it was started with; `expect`
    (LearnConfig fields) refuses to resume when those settings differ."""
    from mjx_standup.learn import run as R

    try:
        cfg.validate()
    except ValueError as e:
        raise PipelineError(str(e)) from None
    start = time.perf_counter()
    try:
        out = R.learn(
            run, cfg, resume=resume, progress=progress, env=env,
            stop_after=stop_after, expect=expect, force=force,
        )  # fmt: skip
    except R.RunError as e:
        raise PipelineError(str(e)) from None
    seconds = time.perf_counter() - start
    with open(os.path.join(run, "metrics.jsonl")) as f:
        lines = [json.loads(x) for x in f if x.strip()]
    totals: dict[str, int] = {}
    for ln in lines:
        for k, v in ln["outcomes"].items():
            totals[k] = totals.get(k, 0) + v
    return dict(
        batches=out["batches"],
        episodes=sum(sum(ln["outcomes"].values()) for ln in lines),
        outcomes=totals,
        seconds=seconds,
        counts_rows=lines[-1]["counts_rows"] if lines else 0,
        counts_overflow=lines[-1]["counts_overflow"] if lines else 0.0,
    )


@dataclasses.dataclass(frozen=True)
class LearnedModel:
    """σ from a learning run's Q on its learned model."""

    model: object  # verify.ChoiceModel
    weights: object  # [C] σ on the model's choices
    tau: float


def learned_model(run: str, tau: float = 10.0) -> LearnedModel:
    """The learned model of a run and σ from its Q (softmax with temperature τ
    over the tried actions), checked as a model file is."""
    from mjx_standup.learn.run import ACTIONS, RunError, load_learned
    from mjx_standup.verify.dtmc import build_choice_model

    try:
        learned = load_learned(run)
    except RunError as e:
        raise PipelineError(str(e)) from None
    try:
        policy = learned.policy(tau)
        model, w = build_choice_model(
            policy, learned.counts, learned.special, actions=ACTIONS
        )
        model.dtmc(w)  # refuses NaNs and rows that do not sum to one
    except ValueError as e:
        raise PipelineError(f"{run}: {e}") from None
    return LearnedModel(model, w, tau)


def check(run: str, tau: float = 10.0, precision: float = 1e-6) -> dict:
    """P(F goal | fallen | collided | far) and `total` (the union of the unsafe
    labels) at the initial state, for σ from the run's Q, with the certified bound
    of `total`."""
    from mjx_standup.monitor.loop import readings

    lm = learned_model(run, tau)
    values, total = readings(lm.model, lm.weights, precision)
    return dict(values, bound=total.bound, certified=bool(total.certified))


def save_policy(path: str, model, weights) -> None:
    """A repaired σ as policy .npz: arrays state, action, probability."""
    files.save_npz(
        path,
        state=model.choice_state,
        action=model.choice_action,
        probability=weights,
    )


def repair(
    run: str,
    *,
    tau: float = 10.0,
    bound: float = 1e-3,
    deltas=None,
    mode: str = "delta",
    improve_eps: float = 1e-6,
    unsafe=("fallen", "collided", "far"),
    out: str | None = None,
    ties: bool = True,
):
    """Greedy repair of σ from the run's Q (`deltas` None: the mode's own, see
    verify.repair); the repaired σ goes to `out` (default run/policy_repaired.npz).
    Returns (LearnedModel, verify.RepairResult, path)."""
    from mjx_standup.verify.repair import repair as greedy

    lm = learned_model(run, tau)
    res = greedy(
        lm.model,
        lm.weights,
        bound=bound,
        deltas=deltas,
        mode=mode,
        improve_eps=improve_eps,
        unsafe=list(unsafe),
        ties=ties,
    )
    path = out or os.path.join(run, "policy_repaired.npz")
    save_policy(path, lm.model, res.weights)
    return lm, res, path


def monitor(
    run: str,
    out: str,
    scenarios,
    cfg,
    *,
    resume: bool = False,
    progress=None,
    status=None,
    env=None,
    figures: bool = True,
    force: bool = False,
    verify_batch: bool | None = None,
) -> dict:
    """Runtime monitoring (`monitor.loop.monitor`) of `scenarios` on the learned
    `run` into `out`, then the figures and summary (`monitor.report`)."""
    from mjx_standup.monitor import MonitorError
    from mjx_standup.monitor import monitor as run_monitor

    try:
        result = run_monitor(
            run, out, scenarios, cfg, resume=resume, progress=progress,
            status=status, env=env, force=force, verify_batch=verify_batch,
        )  # fmt: skip
    except MonitorError as e:
        raise PipelineError(str(e)) from None
    if figures:
        if status is not None:
            status("figures and summary")
        from mjx_standup.monitor.report import plot_run

        plot_run(out)
    return result


def learned_run(run: str, preset: presets.Preset, **kw) -> tuple[dict | None, dict]:
    """statespace + learn of `preset` in `run`, continuing whatever is there: a
    run with states.npz keeps it; a learning checkpoint resumes (or returns at
    once when finished). Keywords go to statespace (env, progress, announce);
    `learn_progress` to learn. Returns (the statespace summary or None, the
    learning summary)."""
    learn_progress = kw.pop("learn_progress", None)
    made = None
    if not os.path.exists(os.path.join(run, "states.npz")):
        made = statespace(run, preset.pipe, preset=preset.name, **kw)
    resume = os.path.exists(os.path.join(run, "checkpoint.npz"))
    summary = learn(
        run, preset.learn, resume=resume, env=kw.get("env"), progress=learn_progress
    )
    return made, summary
