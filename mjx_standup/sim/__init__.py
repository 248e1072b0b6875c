"""sim/: the Bioloid MJCF and its robot facts, the 730-action vocabulary, action
execution as the servos' motion engine plays it (`motion`), terminal rules (`task`),
faults as data (`faults`), the scripted stand-up (`scripted`), and the environment on
two backends: MJX (`env`: pure reset/step, vmapped) and MuJoCo C (`cpu`: one robot;
`cpu_batch`: a threaded batch and `make_env`).
"""

from mjx_standup.sim.actions import decode, describe, encode

# The MuJoCo-backed names load on first use: the command line reads
# `sim.constants` while parsing (`--timestep`), before `scripted --render` has
# chosen MuJoCo's GL platform, which MuJoCo fixes when first imported.
_BASE = ("ModelError", "RobotSpec", "load_model", "robot_spec")


def __getattr__(name: str):
    if name in _BASE:
        from mjx_standup.sim import base

        return getattr(base, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "ModelError",
    "RobotSpec",
    "decode",
    "describe",
    "encode",
    "load_model",
    "robot_spec",
]
