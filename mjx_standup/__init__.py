"""mjx-standup: learn, verify and repair a humanoid stand-up routine in MuJoCo MJX.

`set_dtype` picks the simulator's floating-point width for the whole process
(JAX's x64 switch); call it before any array is made. The command line uses
float64 unless `--dtype float32` (or MJX_STANDUP_DTYPE=float32) asks
otherwise: the stand-up's flip (steps 9-10) is chaotic enough that float32
rounding alone decides it (16 identical robots in one float32 batch on a CPU fell
back while one robot stood up), and float64 MJX agrees with MuJoCo C (float64).
"""

__version__ = "0.1.0"

DTYPES = ("float64", "float32")


def set_dtype(name: str) -> None:
    """'float64' or 'float32' for every JAX array made after this call."""
    if name not in DTYPES:
        raise ValueError(f"unknown dtype {name!r} (choose float64 or float32)")
    import jax

    jax.config.update("jax_enable_x64", name == "float64")
