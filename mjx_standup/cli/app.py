"""The `mjx-standup` parser and entry point: global options, then one command.

Every user error (bad file, bad option value, unknown fault or label, unusable run
directory) ends in one line on stderr, `mjx-standup: error: ...`, and exit status
2, with no traceback.
"""

from __future__ import annotations

import argparse
import os
import sys

from mjx_standup.cli import learn, monitor, sim, verify
from mjx_standup.cli.args import (
    Parser,
    UserError,
    contacts,
    count,
    share,
    timestep,
)


def build_parser() -> argparse.ArgumentParser:
    p = Parser(
        prog="mjx-standup",
        description="Learn, verify and repair a humanoid stand-up (MuJoCo MJX).",
    )
    p.add_argument(
        "--dtype",
        choices=["float64", "float32"],
        default=os.environ.get("MJX_STANDUP_DTYPE", "float64"),
        help="simulator floats (default float64, or $MJX_STANDUP_DTYPE)",
    )
    p.add_argument(
        "--backend",
        choices=["auto", "mjx", "mujoco", "hybrid"],
        default=os.environ.get("MJX_STANDUP_BACKEND", "auto"),
        help="simulator of every command: MJX, MuJoCo C, hybrid (each batch of "
        "episodes split between MJX on the accelerator and MuJoCo C on the host's "
        "cores, played at once; the pipe on MuJoCo C), or auto (MuJoCo C when JAX "
        "runs on a CPU, MJX on an accelerator; default, or $MJX_STANDUP_BACKEND)",
    )
    p.add_argument(
        "--mjx-share",
        type=share,
        metavar="FRACTION",
        default=os.environ.get("MJX_STANDUP_MJX_SHARE") or None,
        help="under --backend hybrid, the fraction of each batch on MJX (default "
        "0.65, or $MJX_STANDUP_MJX_SHARE); a run's results depend on it",
    )
    p.add_argument(
        "--mjx-tail",
        type=share,
        metavar="FRACTION",
        default=os.environ.get("MJX_STANDUP_MJX_TAIL") or None,
        help="under --backend hybrid, once at most this fraction of the MJX half's "
        "robots still play, they finish their episodes on MuJoCo C (default "
        "0.0625, or $MJX_STANDUP_MJX_TAIL; 0: off); a run's results depend on it",
    )
    p.add_argument(
        "--mjx-contacts",
        type=contacts,
        metavar="N",
        default=os.environ.get("MJX_STANDUP_MJX_CONTACTS") or None,
        help="MJX's contact slots a robot: the N deepest contacts (default 16, "
        "or $MJX_STANDUP_MJX_CONTACTS; 0: every possible one, 71). MuJoCo C "
        "never saw more than 14 touch at once; fewer slots, fewer constraint rows "
        "(docs/NUMERICS.md)",
    )
    p.add_argument(
        "--threads",
        type=count(4096),
        metavar="N",
        default=os.environ.get("MJX_STANDUP_THREADS") or None,
        help="MuJoCo C's threads (default one per core, or $MJX_STANDUP_THREADS); "
        "results do not depend on it",
    )
    p.add_argument(
        "--timestep",
        type=timestep,
        metavar="SECONDS",
        default=os.environ.get("MJX_STANDUP_TIMESTEP") or None,
        help="physics step of every simulation (default: the model's 0.002, or "
        "$MJX_STANDUP_TIMESTEP; a learned run's own for commands on it); it must "
        "divide the 50 ms control period; 0.005 simulates about 2x faster "
        "(docs/PROTOCOL.md)",
    )
    p.add_argument(
        "--deterministic",
        action="store_true",
        default=os.environ.get("MJX_STANDUP_DETERMINISTIC", "") not in ("", "0"),
        help="on a GPU, XLA's deterministic ops: one seed gives one run bit for bit "
        "(MJX about 1.5x slower; default off, or $MJX_STANDUP_DETERMINISTIC=1); on "
        "a CPU every run already is",
    )
    p.add_argument(
        "--devices",
        type=int,
        metavar="N",
        help="spread robots over the first N devices (default all, or "
        "$MJX_STANDUP_DEVICES)",
    )
    d = p.add_argument_group(
        "several hosts (jax.distributed; run the same command on every host)"
    )
    d.add_argument("--coordinator", metavar="HOST:PORT", help="process 0's address")
    d.add_argument("--processes", type=int, metavar="N", help="processes in all")
    d.add_argument("--process-id", type=int, dest="process_id", metavar="I")
    d.add_argument(
        "--distributed",
        action="store_true",
        help="join with the values JAX finds itself (e.g. under SLURM)",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    verify.add_commands(sub)
    sim.add_commands(sub)
    learn.add_commands(sub)
    monitor.add_commands(sub)
    return p


def _devices(args) -> None:
    """jax.distributed first (if asked), then the --devices limit."""
    from mjx_standup import shard

    many = (args.coordinator, args.processes, args.process_id)
    if args.distributed or any(v is not None for v in many):
        if not args.distributed and any(v is None for v in many):
            raise UserError(
                "--coordinator, --processes and --process-id go together "
                "(or --distributed, for JAX's cluster detection)"
            )
        if args.processes is not None and args.process_id is not None:
            if not 0 <= args.process_id < args.processes:
                raise UserError(f"--process-id must be in 0..{args.processes - 1}")
        try:
            shard.initialize_distributed(*many)
        except Exception as e:  # JAX's own message says what failed
            msg = str(e).strip().splitlines()
            raise UserError(f"jax.distributed: {msg[0] if msg else e}") from None
    if args.devices is not None:
        shard.set_devices(args.devices)
    else:
        shard.devices()  # checks $MJX_STANDUP_DEVICES


DETERMINISTIC_FLAG = "--xla_gpu_deterministic_ops=true"


def deterministic_xla(environ=os.environ) -> None:
    """Add XLA's deterministic GPU ops to $XLA_FLAGS (kept flags, once): read when
    JAX starts its backends, so it must come before any computation. Without it
    a GPU sums scatter-adds in no fixed order, and two runs of one seed part in
    their first batch (BENCHMARKS.md). A RuntimeError where this process's JAX
    has started its backends already (the flag would be ignored)."""
    bridge = sys.modules.get("jax._src.xla_bridge")  # loaded once JAX is
    started = getattr(bridge, "backends_are_initialized", None)
    if environ is os.environ and started is not None and started():
        raise RuntimeError(
            "XLA's deterministic ops must be set before JAX starts its backends"
        )
    flags = environ.get("XLA_FLAGS", "").split()
    if DETERMINISTIC_FLAG not in flags:
        environ["XLA_FLAGS"] = " ".join([*flags, DETERMINISTIC_FLAG])


def _compile_cache() -> None:
    """JAX's persistent compilation cache under the user's cache directory, so a
    second run skips MJX's minutes of compiling: $JAX_COMPILATION_CACHE_DIR if
    set, else $XDG_CACHE_HOME (or ~/.cache)/mjx-standup/jax;
    MJX_STANDUP_COMPILE_CACHE=off turns it off."""
    if os.environ.get("MJX_STANDUP_COMPILE_CACHE", "").lower() in ("off", "0", "no"):
        return
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return  # JAX reads it itself
    import jax

    base = os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache")
    jax.config.update(
        "jax_compilation_cache_dir", os.path.join(base, "mjx-standup", "jax")
    )


# The library's errors that a user's input can cause (one line each), by module.
USER_ERRORS = (
    ("mjx_standup.files", "RunFileError"),
    ("mjx_standup.learn.run", "RunError"),
    ("mjx_standup.monitor.config", "MonitorError"),
    ("mjx_standup.pipeline", "PipelineError"),
    ("mjx_standup.sim.faults", "FaultError"),
    ("mjx_standup.sim.playback", "RenderError"),
    ("mjx_standup.verify.explicit", "ModelFileError"),
)


def _user_errors() -> tuple[type[BaseException], ...]:
    """UserError and those of USER_ERRORS whose modules are loaded: an error of a
    module that was never imported cannot have been raised, and importing one
    only to compare would load JAX and the simulator (3 s for a `check` of a
    missing file)."""
    found = [
        getattr(sys.modules[m], name) for m, name in USER_ERRORS if m in sys.modules
    ]
    return (UserError, *found)


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.deterministic:
            deterministic_xla()
        if args.command != "check":  # a one-shot check runs on the host, no JAX
            from mjx_standup import set_dtype

            _compile_cache()
            set_dtype(args.dtype)
            _devices(args)
        # Read by mjx_standup.sim.cpu_batch.make_env (no import needed here).
        os.environ["MJX_STANDUP_BACKEND"] = args.backend
        if args.timestep is not None:
            os.environ["MJX_STANDUP_TIMESTEP"] = repr(float(args.timestep))
        if args.mjx_share is not None:
            os.environ["MJX_STANDUP_MJX_SHARE"] = repr(float(args.mjx_share))
        if args.mjx_tail is not None:
            os.environ["MJX_STANDUP_MJX_TAIL"] = repr(float(args.mjx_tail))
        if args.threads is not None:
            os.environ["MJX_STANDUP_THREADS"] = str(int(args.threads))
        if args.mjx_contacts is not None:
            os.environ["MJX_STANDUP_MJX_CONTACTS"] = str(int(args.mjx_contacts))
    except (ValueError, UserError) as e:
        print(f"mjx-standup: error: {e}", file=sys.stderr)
        return 2

    try:
        return int(args.func(args) or 0)
    except OSError as e:  # the disk, a permission, a full or missing path
        where = f"{e.filename}: " if e.filename else ""
        print(f"mjx-standup: error: {where}{e.strerror or e}", file=sys.stderr)
        return 2
    except Exception as e:
        if not isinstance(e, _user_errors()):
            raise
        print(f"mjx-standup: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mjx-standup: interrupted", file=sys.stderr)
        return 130
