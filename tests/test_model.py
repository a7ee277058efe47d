"""mjcf/hrp4.xml against the reference HRP-4 files (figures only; never copied).

The reference path is optional (it lives beside the project in this workplace); when it
is absent the comparison figures recorded from it are used.
"""

import os

import mujoco
import numpy as np
import pytest

from hrp4_mjx.control.robot import INITIAL_POSTURE_DEG, load_robot

REFERENCE_SCENE = os.environ.get(
    "HRP4_REFERENCE_SCENE",
    os.path.join(os.path.dirname(__file__), "..", "..", "shared", "reference", "hrp4", "scene.xml"))

# Measured once from the reference scene (placeholder soles left out), for machines
# without the reference files: total mass (kg) minus 2 kg placeholder soles, CoM (m),
# sole positions (m) at the initial posture with the sole midpoint at the origin.
RECORDED_REFERENCE = {
    "mass": 38.05487832,
    "com": np.array([-6.50365622e-04, 4.66598051e-04, 7.62030951e-01]),
    "left_sole": np.array([0.0, 0.101638576, 0.0]),
    "right_sole": np.array([0.0, -0.101638576, 0.0]),
}


def reference_figures():
    if not os.path.exists(REFERENCE_SCENE):
        return RECORDED_REFERENCE
    model = mujoco.MjModel.from_xml_path(REFERENCE_SCENE)
    data = mujoco.MjData(model)
    qpos = model.qpos0.copy()
    for joint, deg in INITIAL_POSTURE_DEG.items():
        qpos[model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, joint)]] = np.deg2rad(deg)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    soles = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in ("l_sole", "r_sole")]
    data.qpos[:3] -= data.xpos[soles].mean(axis=0)
    mujoco.mj_forward(model, data)
    mass = model.body_mass.copy()
    assert np.allclose(mass[soles], 1.0), "reference placeholder soles are 1 kg each"
    mass[soles] = 0.0  # the placeholder soles are not part of the robot
    return {
        "mass": mass.sum(),
        "com": (mass[:, None] * data.xipos).sum(axis=0) / mass.sum(),
        "left_sole": data.xpos[soles[0]].copy(),
        "right_sole": data.xpos[soles[1]].copy(),
    }


@pytest.fixture(scope="module")
def robot():
    return load_robot()


def test_mass_com_and_soles_match_reference(robot):
    ref = reference_figures()
    assert abs(robot.total_mass - ref["mass"]) / ref["mass"] < 0.01
    assert np.linalg.norm(robot.init_com - ref["com"]) < 5e-3
    left = np.array([*robot.init_left_sole[:2], robot.init_sole_height])
    right = np.array([*robot.init_right_sole[:2], robot.init_sole_height])
    assert np.linalg.norm(left - ref["left_sole"]) < 5e-3
    assert np.linalg.norm(right - ref["right_sole"]) < 5e-3
    # the LIP height the controller uses is this model's CoM height (not 0.72/0.724)
    assert 0.755 < robot.init_com[2] < 0.77


def test_model_structure(robot):
    m = robot.mj_model
    assert (m.nq, m.nv, m.nu) == (31, 30, 24)
    # torque actuators with the reference limits, on dof 6 + k
    assert np.all(m.actuator_gear[:, 0] == 1.0)
    assert np.all(m.actuator_ctrllimited == 1)
    for k in range(m.nu):
        assert m.jnt_dofadr[m.actuator_trnid[k, 0]] == 6 + k
    limits = dict(zip([mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, k) for k in range(m.nu)],
                      m.actuator_ctrlrange[:, 1], strict=True))
    assert limits["R_KNEE_P"] == pytest.approx(242.76)
    assert limits["NECK_P"] == pytest.approx(12.4)
    # only the two sole boxes collide, with the floor only
    colliding = [g for g in range(m.ngeom) if m.geom_contype[g] or m.geom_conaffinity[g]]
    names = sorted(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) for g in colliding)
    assert names == ["floor", "l_sole", "r_sole"]
    for g in robot.sole_geoms:
        assert np.allclose(2 * m.geom_size[g], [0.25, 0.13, 0.05])
        assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
    # no placeholder sole inertia: no body of ~1 kg with unit inertia
    assert not np.any(np.all(np.isclose(m.body_inertia, 1.0), axis=1))
