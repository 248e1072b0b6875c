"""The physics time step as a cost lever on MuJoCo C: per time step, a preset's
pipe and learning episodes from it (same seeds), their seconds, states, outcomes
and episodes/s (of the whole learning call, and of each batch alone), on the
host's cores (`CpuEnv`, MuJoCo's threads).

The model's step is 2 ms (25 substeps a 50 ms control period); a coarser step
that divides the period (5 ms: 10 substeps) costs proportionally less physics.
Whether the stand-up still holds at that step is `benchmarks.standup_reliability
--variant f32-dt5` (the variants are `benchmarks/gpu_levers.py`'s); this script
says what the step buys at the pipeline's scale and how far its pipe and
learning outcomes move. The JSON is rewritten after each step size, so a call cut
short keeps what it measured.

    python -m benchmarks.bench_timestep --preset paper --timesteps 0.002,0.005 \
        [--batches 2 | --episodes N] --out runs/gpu/timestep.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import shutil
import tempfile
import time


def measure(preset, timestep: float, episodes: int, work: str) -> dict:
    """Pipe + `episodes` learning episodes of `preset` at `timestep`."""
    from benchmarks.gpu_levers import Variant, variant_xml
    from mjx_standup import pipeline
    from mjx_standup.sim.constants import CONTROL_PERIOD_S
    from mjx_standup.sim.cpu_batch import CpuEnv

    path = variant_xml(Variant(timestep=timestep))
    env = CpuEnv(model_path=path)
    run = os.path.join(work, f"dt{timestep:g}")
    shutil.rmtree(run, ignore_errors=True)
    t0 = time.perf_counter()
    pipe = pipeline.statespace(run, preset.pipe, preset=preset.name, env=env)
    pipe_wall = time.perf_counter() - t0
    cfg = dataclasses.replace(preset.learn, episodes=episodes)
    learned = pipeline.learn(run, cfg, env=env)
    # The learning call's seconds include its warm start, compiles and the
    # files it saves; each batch's own rate is in the metrics.
    with open(os.path.join(run, "metrics.jsonl")) as f:
        batches = [json.loads(x)["episodes_per_s"] for x in f if x.strip()]
    return dict(
        timestep=timestep,
        substeps=round(CONTROL_PERIOD_S / timestep),
        pipe=dict(pipe, wall_seconds=pipe_wall),
        learn=dict(
            episodes=learned["episodes"],
            batch=cfg.batch,
            outcomes=learned["outcomes"],
            seconds=learned["seconds"],
            episodes_per_s=learned["episodes"] / learned["seconds"],
            batch_episodes_per_s=batches,
        ),
    )


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="demo")
    ap.add_argument("--timesteps", default="0.002,0.005")
    ap.add_argument("--episodes", type=int, help="default: --batches batches")
    ap.add_argument("--batches", type=int, default=2)
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    from mjx_standup import presets

    try:
        preset = presets.get(args.preset)
        steps = [float(x) for x in args.timesteps.split(",") if x]
    except ValueError as e:
        raise SystemExit(f"bench_timestep: {e}") from None
    if not steps or any(s <= 0 for s in steps):
        raise SystemExit("bench_timestep: --timesteps wants positive seconds")
    episodes = args.episodes or args.batches * preset.learn.batch
    if episodes < 1:
        raise SystemExit("bench_timestep: --episodes and --batches must be ≥ 1")
    import jax
    import mujoco

    report = dict(
        date=time.strftime("%Y-%m-%d %H:%M"),
        machine=f"{platform.node()}, {os.cpu_count()} cores, {jax.devices()[0]}",
        versions=dict(jax=jax.__version__, mujoco=mujoco.__version__),
        preset=args.preset,
        episodes=episodes,
        rows=[],
    )
    work = tempfile.mkdtemp(prefix="bench_timestep_")
    try:
        for dt in steps:
            try:
                row = measure(preset, dt, episodes, work)
            except ValueError as e:
                raise SystemExit(f"bench_timestep: {e}") from None
            report["rows"].append(row)
            print(json.dumps(row), flush=True)
            if args.out:
                from mjx_standup.files import write_json

                write_json(args.out, report)
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
