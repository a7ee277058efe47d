"""The robot: MuJoCo/MJX models, names resolved to ids once, the initial posture.

Everything here runs once at construction (NumPy / C MuJoCo); nothing is traced.
"""

from __future__ import annotations

import dataclasses
import os

import mujoco
import numpy as np
from mujoco import mjx

PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))
MJCF_DIR = os.path.join(os.path.dirname(PACKAGE_DIR), "mjcf")
SCENE_XML = os.path.join(MJCF_DIR, "scene.xml")

LEFT_SOLE_SITE = "l_sole"
RIGHT_SOLE_SITE = "r_sole"
TORSO_BODY = "torso"
BASE_BODY = "base"

# Redundant joints, regulated by the posture task (reference: necks, shoulders, elbows).
POSTURE_JOINTS = (
    "NECK_Y", "NECK_P",
    "R_SHOULDER_P", "R_SHOULDER_R", "R_SHOULDER_Y", "R_ELBOW_P",
    "L_SHOULDER_P", "L_SHOULDER_R", "L_SHOULDER_Y", "L_ELBOW_P",
)

# Initial posture of the reference controller, degrees (unlisted joints: 0).
INITIAL_POSTURE_DEG = {
    "R_HIP_R": -3.0, "R_HIP_P": -25.0, "R_KNEE_P": 50.0, "R_ANKLE_P": -25.0, "R_ANKLE_R": 3.0,
    "L_HIP_R": 3.0, "L_HIP_P": -25.0, "L_KNEE_P": 50.0, "L_ANKLE_P": -25.0, "L_ANKLE_R": -3.0,
    "R_SHOULDER_P": 4.0, "R_SHOULDER_R": -8.0, "R_ELBOW_P": -25.0,
    "L_SHOULDER_P": 4.0, "L_SHOULDER_R": 8.0, "L_ELBOW_P": -25.0,
}


INITIAL_PENETRATION_M = 1e-3


@dataclasses.dataclass(frozen=True, eq=False)
class Robot:
    """Static description of the robot. Index arrays are NumPy (static under jit)."""

    mj_model: mujoco.MjModel
    mjx_model: mjx.Model
    left_sole_site: int
    right_sole_site: int
    torso_body: int
    base_body: int
    sole_geoms: np.ndarray  # (2,) geom ids [left, right]
    posture_dofs: np.ndarray  # (10,) dof indices of the redundant joints
    torque_limit: np.ndarray  # (nu,) N*m, actuator k drives dof 6 + k
    total_mass: float  # kg
    init_qpos: np.ndarray  # (nq,) initial posture, soles on the floor, midpoint at origin
    init_com: np.ndarray  # (3,) m
    init_left_sole: np.ndarray  # (3,) [x, y, yaw]
    init_right_sole: np.ndarray  # (3,) [x, y, yaw]
    init_sole_height: float  # m, z of the sole sites at the initial posture

    @property
    def nv(self) -> int:
        return self.mj_model.nv

    @property
    def nu(self) -> int:
        return self.mj_model.nu


def _id(model: mujoco.MjModel, kind: mujoco.mjtObj, name: str) -> int:
    idx = mujoco.mj_name2id(model, kind, name)
    if idx < 0:
        raise ValueError(f"{kind.name} {name!r} not found in the model")
    return idx


def _yaw(xmat: np.ndarray) -> float:
    rot = xmat.reshape(3, 3)
    return float(np.arctan2(rot[1, 0], rot[0, 0]))


def initial_qpos(model: mujoco.MjModel) -> np.ndarray:
    """Initial posture with the sole midpoint at the origin, soles on the floor."""
    data = mujoco.MjData(model)
    qpos = model.qpos0.copy()
    qpos[3:7] = (1.0, 0.0, 0.0, 0.0)
    for joint, deg in INITIAL_POSTURE_DEG.items():
        qpos[model.jnt_qposadr[_id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)]] = np.deg2rad(deg)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    soles = [_id(model, mujoco.mjtObj.mjOBJ_SITE, s) for s in (LEFT_SOLE_SITE, RIGHT_SOLE_SITE)]
    midpoint = data.site_xpos[soles].mean(axis=0)
    qpos[0:3] -= midpoint
    # start with the soles pressed into the floor by the soft contact's static
    # penetration, so the contacts carry the weight from the first physics step
    # (at exactly zero distance MuJoCo's contact rows are inactive and the robot would
    # drop for one step while the ID assumes support)
    qpos[2] -= INITIAL_PENETRATION_M
    return qpos


def check_actuators(model: mujoco.MjModel) -> None:
    """The controller maps tau[6 + k] to ctrl[k]: actuator k must drive dof 6 + k."""
    for k in range(model.nu):
        dof = model.jnt_dofadr[model.actuator_trnid[k, 0]]
        if dof != 6 + k:
            raise ValueError(f"actuator {k} drives dof {dof}, expected {6 + k}")


def load_robot(scene_xml: str = SCENE_XML) -> Robot:
    """Loads the scene, resolves every name once and computes the initial posture."""
    model = mujoco.MjModel.from_xml_path(scene_xml)
    check_actuators(model)
    qpos = initial_qpos(model)
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_forward(model, data)

    left = _id(model, mujoco.mjtObj.mjOBJ_SITE, LEFT_SOLE_SITE)
    right = _id(model, mujoco.mjtObj.mjOBJ_SITE, RIGHT_SOLE_SITE)
    base = _id(model, mujoco.mjtObj.mjOBJ_BODY, BASE_BODY)
    posture_dofs = np.array(
        [model.jnt_dofadr[_id(model, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in POSTURE_JOINTS])

    def sole_pose(site):
        return np.array([data.site_xpos[site, 0], data.site_xpos[site, 1],
                         _yaw(data.site_xmat[site])])

    return Robot(
        mj_model=model,
        mjx_model=mjx.put_model(model),
        left_sole_site=left,
        right_sole_site=right,
        torso_body=_id(model, mujoco.mjtObj.mjOBJ_BODY, TORSO_BODY),
        base_body=base,
        sole_geoms=np.array([_id(model, mujoco.mjtObj.mjOBJ_GEOM, n) for n in ("l_sole", "r_sole")]),
        posture_dofs=posture_dofs,
        torque_limit=model.actuator_ctrlrange[:, 1].copy(),
        total_mass=float(model.body_subtreemass[base]),
        init_qpos=qpos,
        init_com=data.subtree_com[base].copy(),
        init_left_sole=sole_pose(left),
        init_right_sole=sole_pose(right),
        init_sole_height=float(data.site_xpos[left, 2]),
    )
