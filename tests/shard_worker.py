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

COLLECTIVES = ("all-gather", "all-reduce", "all-to-all", "collective-permute")


def _record(module, name: str, calls: dict) -> None:
    """Wrap module.name, a factory of jitted programs, so that the first call of
    a program it makes is kept in calls[name] as (program, arguments)."""
    factory = getattr(module, name)

    def make(*a, **k):
        fn = factory(*a, **k)

        def call(*args):
            calls.setdefault(name, (fn, args))
            return fn(*args)

        return call

    setattr(module, name, make)


def main(run: str, out: str) -> None:
    set_dtype("float64")

    from mjx_standup.learn import loop, pipe
    from mjx_standup.learn import run as R
    from mjx_standup.sim.env import StandupEnv

    env = StandupEnv()
    # The programs the pipe and the learning run call, each with the arguments of
    # its first call, to read the collectives of exactly those programs (compiled
    # again from the persistent compilation cache, not anew).
    calls: dict = {}
    _record(pipe, "_branch_fn", calls)
    _record(loop, "_stream_fn", calls)
    os.makedirs(out, exist_ok=True)
    pipe.save(pipe.generate(pipe.PipeConfig(**TINY_PIPE), env), f"{out}/states.npz")
    with open(os.path.join(run, "config.json")) as f:
        cfg = R.config_from_dict(json.load(f)["learn"])
    learned = os.path.join(out, "run")
    os.makedirs(learned, exist_ok=True)
    shutil.copy(os.path.join(run, "states.npz"), learned)
    R.learn(learned, cfg, env=env)
    assert sorted(calls) == ["_branch_fn", "_stream_fn"], sorted(calls)
    programs = [fn.lower(*args) for fn, args in calls.values()]
    b = int(calls["_stream_fn"][1][0].shape[0])  # the episode program's batch
    found = {op: 0 for op in COLLECTIVES}
    entries = []  # each compiled module's ENTRY computations: its text was read
    for lowered in programs:
        text = lowered.compile().as_text()
        entries.append(text.count("\nENTRY "))
        for op in COLLECTIVES:
            found[op] += len(re.findall(rf"\b{op}(-start)?\(", text))
    report = dict(devices=shard.count(), collectives=found, batch=b, entries=entries)
    with open(os.path.join(out, "report.json"), "w") as f:
        json.dump(report, f)


if __name__ == "__main__":
    main(*sys.argv[1:])
