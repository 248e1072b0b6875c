"""Benchmarks and stand-up design/validation scripts (`python -m benchmarks.NAME`);
BENCHMARKS.md records what they measured."""


def run_header(**extra) -> dict:
    """What every benchmark JSON names first: the date and time, the machine and its
    CPU count, the first JAX device and JAX's version; then `extra`."""
    import os
    import platform
    import time

    import jax

    return dict(
        date=time.strftime("%Y-%m-%d %H:%M"),
        machine=f"{platform.node()} {os.cpu_count()} cpus",
        device=str(jax.devices()[0]),
        jax=jax.__version__,
        **extra,
    )
