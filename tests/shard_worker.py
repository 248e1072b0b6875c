"""Run by tests/test_shard.py in a process with 4 (forced) host devices.

Repeats, sharded over the 4 devices, what the session fixtures computed on one
device: the fixture's pipe (tiny_states) and its learning run (learned_run). It
writes the sharded results into OUT_DIR and a JSON report: the device count and
the collectives in the compiled sharded episode and pipe-branch programs.

    XLA_FLAGS=--xla_force_host_platform_device_count=4 \\
        python tests/shard_worker.py RUN OUT_DIR
"""

import json
import os
import re
import shutil
import sys

sys.path.insert(0, os.path.dirname(__file__))

from conftest import TINY_PIPE  # noqa: E402

from mjx_standup import set_dtype, shard  # noqa: E402
from mjx_standup.sim import robots as rb  # noqa: E402

COLLECTIVES = ("all-gather", "all-reduce", "all-to-all", "collective-permute")


def main(run: str, out: str) -> None:
    set_dtype("float64")
    import jax
    import jax.numpy as jnp

    from mjx_standup.learn import loop, pipe
    from mjx_standup.learn import run as R
    from mjx_standup.sim.env import EnvParams, StandupEnv

    env = StandupEnv()
    os.makedirs(out, exist_ok=True)
    pipe.save(pipe.generate(pipe.PipeConfig(**TINY_PIPE), env), f"{out}/states.npz")
    with open(os.path.join(run, "config.json")) as f:
        cfg = R.config_from_dict(json.load(f)["learn"])
    learned = os.path.join(out, "run")
    os.makedirs(learned, exist_ok=True)
    shutil.copy(os.path.join(run, "states.npz"), learned)
    R.learn(learned, cfg, env=env)
    # The compiled sharded programs of that run and that pipe, for collectives.
    table, grid, _ = pipe.load(os.path.join(run, "states.npz"))
    b = shard.padded(rb.chunk_size(cfg.batch))
    fn = loop._stream_fn(
        env, cfg.max_steps, cfg.rewards, b // shard.count(), shard.mesh()
    )
    values, table, grid = shard.put_replicated(
        (jnp.zeros((1, int(table.n), 730), jnp.float32), table, grid)
    )
    keys, group, eps, params = shard.put_batch(
        (
            jax.random.split(jax.random.PRNGKey(0), b),
            jnp.zeros(b, jnp.int32),
            jnp.full(b, 0.1, jnp.float32),
            loop.per_robot(EnvParams.default(), b),
        )
    )
    scalars = (jnp.int32(0), jnp.int32(1), jnp.float32(1.0))
    programs = [fn.lower(keys, values, group, eps, *scalars, table, grid, params)]
    # The pipe's branch program with the shapes of the pipe above (prefixes x
    # its robots; its branches, as many robots).
    cfg_p = pipe.PipeConfig(**TINY_PIPE)
    rows = cfg_p.prefixes * cfg_p.repetitions * len(cfg_p.actions)
    lead = shard.padded(cfg_p.repetitions)
    reset, _ = pipe._batched(env)
    p_lead = shard.put_batch(loop.per_robot(EnvParams.default(), lead))
    state = reset(
        shard.put_batch(jax.random.split(jax.random.PRNGKey(0), lead)), p_lead
    )
    starts = jax.tree_util.tree_map(lambda x: jnp.stack([x] * cfg_p.prefixes), state)
    branch = pipe._branch_fn(env, shard.padded(rows) // shard.count(), shard.mesh())
    jobs = shard.put_batch(
        tuple(jnp.zeros(shard.padded(rows), jnp.int32) for _ in "tra")
    )
    programs.append(branch.lower(*shard.put_replicated((starts, p_lead)), *jobs))
    found = {op: 0 for op in COLLECTIVES}
    for lowered in programs:
        text = lowered.compile().as_text()
        for op in COLLECTIVES:
            found[op] += len(re.findall(rf"\b{op}(-start)?\(", text))
    report = dict(devices=shard.count(), collectives=found, batch=b)
    with open(os.path.join(out, "report.json"), "w") as f:
        json.dump(report, f)


if __name__ == "__main__":
    main(*sys.argv[1:])
