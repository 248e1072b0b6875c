"""Loads the Bioloid MJCF and resolves every index by name (never `qpos[7:]`).

`RobotSpec` holds the integer index arrays both backends use: qpos/qvel addresses
of the 18 joints in the paper's order, the actuator of each joint, the joints of
each of the 6 commanded groups, joint ranges, and the geom ids that terminal
detection needs.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import mujoco
import numpy as np

from mjx_standup.sim import constants as C


class ModelError(ValueError):
    """The MJCF is missing, malformed, or lacks a required name."""


@dataclass(frozen=True)
class RobotSpec:
    qpos_adr: np.ndarray  # [18] int, qpos address of each joint (paper order)
    qvel_adr: np.ndarray  # [18] int
    actuator: np.ndarray  # [18] int, actuator driving each joint
    group_joint: np.ndarray  # [6, 2] int, joint index (0..17) of (right, left)
    held_joint: np.ndarray  # [6] int, joints that hold 0
    lo: np.ndarray  # [18] float, joint range
    hi: np.ndarray  # [18] float
    torso_body: int
    floor_geom: int
    head_geom: int
    foot_geoms: np.ndarray  # [2] int
    robot_geoms: np.ndarray  # [G] bool, geoms that belong to the robot
    pair_geoms: np.ndarray  # [P, 2] int, the self-collision pairs
    sensor_quat_adr: int
    mass: float
    standing_height: float  # torso-origin height with soles on the floor


def load_model(
    path: str | os.PathLike | None = None,
    timestep: float | None = None,
    max_contacts: int | None = None,
) -> mujoco.MjModel:
    """The robot's MjModel (ours by default), with its physics step replaced by
    `timestep` seconds when given. The step must divide the 50 ms control
    period (an action's settle loop counts whole periods of substeps): a model
    or a `timestep` that does not is a ModelError naming both. With
    `max_contacts` N, the model's `max_contact_points` numeric is N (0: none),
    which only MJX reads (it keeps the N deepest contacts; C.MJX_MAX_CONTACTS);
    every other array is the file's, bit for bit (tested)."""
    path = C.MODEL_XML if path is None else path
    if not os.path.exists(path):
        raise ModelError(f"{path}: no such model file")
    try:
        if max_contacts is None:
            model = mujoco.MjModel.from_xml_path(str(path))
        else:
            model = _with_contacts(path, C.check_contacts(max_contacts))
    except ValueError as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else "cannot load"
        raise ModelError(f"{path}: {first}") from None
    if timestep is not None:
        model.opt.timestep = C.check_timestep(timestep)
    else:
        try:
            C.check_timestep(float(model.opt.timestep))
        except ValueError as e:
            raise ModelError(f"{path}: {e}") from None
    return model


def _with_contacts(path, n: int) -> mujoco.MjModel:
    """The model file compiled by MjSpec with MJX's contact cap set to `n`."""
    spec = mujoco.MjSpec.from_file(str(path))
    for num in list(spec.numerics):
        if num.name == "max_contact_points":
            spec.delete(num)
    if n > 0:
        num = spec.add_numeric()
        num.name = "max_contact_points"
        num.data = [float(n)]
    return spec.compile()


def _id(model, kind, name):
    i = mujoco.mj_name2id(model, kind, name)
    if i < 0:
        raise ModelError(f"the model has no {kind.name.lower()[5:]} named {name!r}")
    return i


def robot_spec(model: mujoco.MjModel) -> RobotSpec:
    J, G = mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_GEOM
    jids = [_id(model, J, n) for n in C.JOINTS]
    trn = {int(model.actuator_trnid[a, 0]): a for a in range(model.nu)}
    missing = [C.JOINTS[k] for k, j in enumerate(jids) if j not in trn]
    if missing:
        raise ModelError(f"no actuator drives {', '.join(missing)}")
    index = {n: k for k, n in enumerate(C.JOINTS)}
    group = np.array(
        [[index[f"{s}_{g}_joint"] for s in C.SIDES] for g in C.GROUPS], np.int32
    )
    held = np.array(
        [index[f"{s}_{h}_joint"] for h in C.HELD for s in C.SIDES], np.int32
    )
    torso = _id(model, mujoco.mjtObj.mjOBJ_BODY, C.TORSO_BODY)
    robot = np.zeros(model.ngeom, bool)
    robot[model.geom_bodyid >= torso] = True
    pairs = np.stack([model.pair_geom1, model.pair_geom2], axis=1).astype(np.int32)
    sensor = _id(model, mujoco.mjtObj.mjOBJ_SENSOR, "torso_quat")
    # Standing height: zero pose, sole at z = 0.
    data = mujoco.MjData(model)
    data.qpos[:] = model.qpos0
    data.qpos[3:7] = (1, 0, 0, 0)
    mujoco.mj_kinematics(model, data)
    sole = data.site_xpos[_id(model, mujoco.mjtObj.mjOBJ_SITE, "right_sole")][2]
    return RobotSpec(
        qpos_adr=np.array([model.jnt_qposadr[j] for j in jids], np.int32),
        qvel_adr=np.array([model.jnt_dofadr[j] for j in jids], np.int32),
        actuator=np.array([trn[j] for j in jids], np.int32),
        group_joint=group,
        held_joint=held,
        lo=np.array([model.jnt_range[j, 0] for j in jids]),
        hi=np.array([model.jnt_range[j, 1] for j in jids]),
        torso_body=torso,
        floor_geom=_id(model, G, C.FLOOR_GEOM),
        head_geom=_id(model, G, C.HEAD_GEOM),
        foot_geoms=np.array([_id(model, G, n) for n in C.FOOT_GEOMS], np.int32),
        robot_geoms=robot,
        pair_geoms=pairs,
        sensor_quat_adr=int(model.sensor_adr[sensor]),
        mass=float(model.body_subtreemass[torso]),
        standing_height=float(data.qpos[2] - sole),
    )


RAW_RAD = 0.005119  # one AX-12A position unit (300° over 0..1023)
RAW_IDS = (  # ROBOTIS servo ids 1..18, in id order
    "right_shoulder_swing",
    "left_shoulder_swing",
    "right_shoulder_lateral",
    "left_shoulder_lateral",
    "right_elbow",
    "left_elbow",
    "right_hip_twist",
    "left_hip_twist",
    "right_hip_lateral",
    "left_hip_lateral",
    "right_hip_swing",
    "left_hip_swing",
    "right_knee",
    "left_knee",
    "right_ankle_swing",
    "left_ankle_swing",
    "right_ankle_lateral",
    "left_ankle_lateral",
)
# Raw reading of each servo in the zero pose: 512, except the Premium kit's hip
# twist servos, whose legs point straight ahead at 358 (id 7) and 666 (id 8).
RAW_NEUTRAL = {"right_hip_twist": 358, "left_hip_twist": 666}


def raw_to_angles(raw) -> np.ndarray:
    """Joint angles [18] (paper order, our signs) of 18 raw servo positions given
    in servo-id order 1..18, as ROBOTIS motion files store them."""
    raw = np.asarray(raw, float)
    if raw.shape != (18,):
        raise ValueError(f"expected 18 raw servo positions, got shape {raw.shape}")
    q = np.zeros(18)
    for r, name in zip(raw, RAW_IDS):
        joint = f"{name}_joint"
        q[C.JOINTS.index(joint)] = (
            C.SERVO_SIGN[joint] * (r - RAW_NEUTRAL.get(name, 512)) * RAW_RAD
        )
    return q
