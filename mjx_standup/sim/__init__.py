"""sim/: the Bioloid MJCF and its robot facts, the 730-action vocabulary, action
execution as the servos' motion engine plays it (`motion`), terminal rules (`task`),
faults as data (`faults`), the scripted stand-up (`scripted`), and the environment on
two backends: MJX (`env`: pure reset/step, vmapped) and MuJoCo C (`cpu`: one robot;
`cpu_batch`: a threaded batch and `make_env`).
"""

from mjx_standup.sim.actions import decode, describe, encode
from mjx_standup.sim.base import ModelError, RobotSpec, load_model, robot_spec

__all__ = [
    "ModelError",
    "RobotSpec",
    "decode",
    "describe",
    "encode",
    "load_model",
    "robot_spec",
]
