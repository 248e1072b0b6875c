"""sim/: the Bioloid MJCF, name-resolved indices and the 730-action vocabulary.

Not yet here (see the sim issue's note): the MJX step/reset, terminal detection,
faults and a reliable scripted stand-up.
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
