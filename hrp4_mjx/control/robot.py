"""The robot: MuJoCo/MJX models, names resolved to ids once, the initial posture.

Everything here runs once at construction (NumPy / C MuJoCo); nothing is traced.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
from mujoco import mjx

from hrp4_mjx.control.robots import HRP4_INITIAL_POSTURE_DEG as INITIAL_POSTURE_DEG  # noqa: F401 (API)
from hrp4_mjx.control.robots import HRP4_SCENE_XML as SCENE_XML  # noqa: F401 (API)
from hrp4_mjx.control.robots import MJCF_DIR, PACKAGE_DIR, RobotSpec, robot_spec  # noqa: F401 (API)

INITIAL_PENETRATION_M = 1e-3


@dataclasses.dataclass(frozen=True, eq=False)
class Robot:
    """Static description of the robot. Index arrays are NumPy (static under jit)."""

    spec: RobotSpec
    mj_model: mujoco.MjModel
    mjx_model: mjx.Model
    left_sole_site: int
    right_sole_site: int
    torso_body: int
    base_body: int
    sole_geoms: np.ndarray  # (2,) geom ids [left, right]
    posture_dofs: np.ndarray  # (P,) dof indices of the redundant joints
    torque_limit: np.ndarray  # (nu,) N*m, actuator k drives dof 6 + k
    total_mass: float  # kg
    init_qpos: np.ndarray  # (nq,) initial posture, soles on the floor, midpoint at origin
    init_com: np.ndarray  # (3,) m
    init_left_sole: np.ndarray  # (3,) [x, y, yaw]
    init_right_sole: np.ndarray  # (3,) [x, y, yaw]
    init_sole_height: float  # m, z of the sole sites at the initial posture

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def sole_size(self) -> tuple:
        """(length, width) m of the sole boxes."""
        return self.spec.sole_size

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


def initial_qpos(model: mujoco.MjModel, spec: RobotSpec) -> np.ndarray:
    """Initial posture with the sole midpoint at the origin, soles on the floor."""
    data = mujoco.MjData(model)
    qpos = model.qpos0.copy()
    qpos[3:7] = (1.0, 0.0, 0.0, 0.0)
    for joint, rad in spec.initial_posture().items():
        qpos[model.jnt_qposadr[_id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)]] = rad
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    soles = [_id(model, mujoco.mjtObj.mjOBJ_SITE, s) for s in (spec.left_sole, spec.right_sole)]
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


def load_robot(name: str = "hrp4") -> Robot:
    """Builds the robot's scene (hrp4: mjcf/scene.xml; talos: from example-robot-data),
    resolves every name once and computes the initial posture."""
    spec = robot_spec(name)
    model = spec.build()
    check_actuators(model)
    qpos = initial_qpos(model, spec)
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_forward(model, data)

    left = _id(model, mujoco.mjtObj.mjOBJ_SITE, spec.left_sole)
    right = _id(model, mujoco.mjtObj.mjOBJ_SITE, spec.right_sole)
    base = _id(model, mujoco.mjtObj.mjOBJ_BODY, spec.base_body)
    posture_dofs = np.array(
        [model.jnt_dofadr[_id(model, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in spec.posture_joints])

    def sole_pose(site):
        return np.array([data.site_xpos[site, 0], data.site_xpos[site, 1],
                         _yaw(data.site_xmat[site])])

    return Robot(
        spec=spec,
        mj_model=model,
        mjx_model=mjx.put_model(model),
        left_sole_site=left,
        right_sole_site=right,
        torso_body=_id(model, mujoco.mjtObj.mjOBJ_BODY, spec.torso_body),
        base_body=base,
        sole_geoms=np.array([_id(model, mujoco.mjtObj.mjOBJ_GEOM, n)
                             for n in (spec.left_sole, spec.right_sole)]),
        posture_dofs=posture_dofs,
        torque_limit=model.actuator_ctrlrange[:, 1].copy(),
        total_mass=float(model.body_subtreemass[base]),
        init_qpos=qpos,
        init_com=data.subtree_com[base].copy(),
        init_left_sole=sole_pose(left),
        init_right_sole=sole_pose(right),
        init_sole_height=float(data.site_xpos[left, 2]),
    )
