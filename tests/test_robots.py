"""A second humanoid (TALOS, built at run time from example-robot-data's URDF) through the
same controller; its model checked against the URDF's own inertial data."""

import xml.etree.ElementTree as ET

import jax
import mujoco
import numpy as np
import pytest

from hrp4_mjx.control import controller as ctl
from hrp4_mjx.control import robots
from hrp4_mjx.control.robot import load_robot
from hrp4_mjx.rl.env_config import make_env_config


@pytest.fixture(scope="module")
def talos():
    return load_robot("talos")


def _rpy(rpy):
    r, p, y = rpy
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


def _axis_angle(axis, q):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(q) * k + (1 - np.cos(q)) * k @ k


def _floats(text, default):
    return np.array([float(v) for v in text.split()]) if text else np.array(default, float)


def urdf_mass_and_com(path, base_pos, base_rot, q):
    """Independent oracle: total mass and CoM of a URDF at joint angles q (name -> rad),
    by plain forward kinematics over its <joint> origins and <link> inertials."""
    root = ET.parse(path).getroot()
    children = {}
    for j in root.findall("joint"):
        children.setdefault(j.find("parent").get("link"), []).append(j)
    links = {link.get("name"): link for link in root.findall("link")}
    mass, moment = 0.0, np.zeros(3)
    stack = [("base_link", base_pos, base_rot)]
    while stack:
        name, pos, rot = stack.pop()
        inertial = links[name].find("inertial")
        if inertial is not None:
            m = float(inertial.find("mass").get("value"))
            origin = inertial.find("origin")
            c = _floats(origin.get("xyz") if origin is not None else None, [0, 0, 0])
            mass += m
            moment += m * (pos + rot @ c)
        for j in children.get(name, []):
            origin = j.find("origin")
            xyz = _floats(origin.get("xyz") if origin is not None else None, [0, 0, 0])
            rpy = _floats(origin.get("rpy") if origin is not None else None, [0, 0, 0])
            r = rot @ _rpy(rpy)
            if j.get("type") in ("revolute", "continuous"):
                axis = _floats(j.find("axis").get("xyz"), [1, 0, 0])
                r = r @ _axis_angle(axis, q.get(j.get("name"), 0.0))
            stack.append((j.find("child").get("link"), pos + rot @ xyz, r))
    return mass, moment / mass


def test_talos_mass_and_com_match_the_urdf(talos):
    m = talos.mj_model
    q = {m.joint(i).name: float(talos.init_qpos[m.jnt_qposadr[i]]) for i in range(m.njnt)
         if m.jnt_type[i] == mujoco.mjtJoint.mjJNT_HINGE}
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, talos.init_qpos[3:7])
    mass, com = urdf_mass_and_com(robots.example_robot_data_file(robots.TALOS_URDF),
                                  talos.init_qpos[:3], rot.reshape(3, 3), q)
    assert talos.total_mass == pytest.approx(mass, rel=1e-6)
    np.testing.assert_allclose(talos.init_com, com, atol=1e-6)
    assert 85 < mass < 95  # TALOS is ~90 kg (sanity of the oracle itself)


def test_talos_model_is_built_from_the_package(talos):
    m = talos.mj_model
    root = ET.parse(robots.example_robot_data_file(robots.TALOS_URDF)).getroot()
    effort = {j.get("name"): float(j.find("limit").get("effort")) for j in root.findall("joint")
              if j.get("type") == "revolute"}
    assert m.nu == len(effort) == 32 and m.nv == 38
    for k in range(m.nu):
        joint = m.joint(m.actuator_trnid[k, 0]).name
        assert m.actuator_ctrlrange[k, 1] == pytest.approx(effort[joint])
    # armature from the SRDF's rotor parameters (1e-5 kg m^2 x gear 100^2)
    np.testing.assert_allclose(m.dof_armature[6:], 0.1)
    # only the sole boxes collide; they rest on the floor at the initial posture
    colliding = [m.geom(i).name for i in range(m.ngeom) if m.geom_contype[i] or m.geom_conaffinity[i]]
    assert sorted(colliding) == ["floor", "l_sole", "r_sole"]
    assert talos.init_sole_height == pytest.approx(-1e-3, abs=1e-6)
    np.testing.assert_allclose(talos.init_left_sole[:2], [0.0, 0.085], atol=1e-6)
    assert talos.sole_size == (0.20, 0.13)


def test_talos_controller_config_is_its_own(talos):
    cfg = ctl.default_controller_config(talos)
    assert cfg.h == pytest.approx(float(talos.init_com[2]), abs=1e-3)
    assert cfg.lateral_offset == 0.085
    assert ctl.default_controller_config(load_robot("hrp4")).h == 0.762


def test_talos_walks_a_few_steps(talos):
    ctrl = ctl.make_controller(talos)
    plan = ctl.build_plan(ctrl, "straight")
    state = ctl.init_walker(ctrl, plan)
    ticks = 500  # initial double support (200 ticks) + 3 steps
    state, info = jax.jit(lambda s: ctl.rollout(ctrl, s, ticks))(state)
    com = np.asarray(info.com_pos)
    assert np.all(np.isfinite(com))
    assert np.max(np.abs(com[:, 2] - ctrl.cfg.h)) < 0.03
    assert np.all(np.asarray(info.mpc_converged)) and np.all(np.asarray(info.id_ok))
    # walked forward: the CoM is ~2 steps ahead, the soles landed where planned
    assert com[-1, 0] > 0.1
    step = int(info.step_index[-1])
    assert step >= 3
    sole = np.asarray(info.sole_pos[-1])
    pose = np.asarray(state.controller.plan.pose)
    left = bool(np.asarray(state.controller.plan.support_left)[step])
    support = sole[0] if left else sole[1]
    np.testing.assert_allclose(support[:2], pose[step, :2], atol=0.01)


def test_unknown_robot_is_rejected():
    with pytest.raises(ValueError, match="atlas"):
        load_robot("atlas")
    with pytest.raises(ValueError, match="robot"):
        make_env_config(robot="atlas")


def test_env_takes_the_robot_and_its_sole_box(talos):
    from hrp4_mjx.rl.env import FootstepEnv, make_env_controller

    cfg = make_env_config(robot="talos")
    env = FootstepEnv(cfg, controller=make_env_controller(cfg, talos))
    assert (env.cfg.action.collision_box_x, env.cfg.action.collision_box_y) == (0.20, 0.17)
    assert env.ctrl.robot.name == "talos"
    hrp4 = FootstepEnv(make_env_config())
    assert (hrp4.cfg.action.collision_box_x, hrp4.cfg.action.collision_box_y) == (0.25, 0.17)
    with pytest.raises(ValueError, match="talos"):
        FootstepEnv(make_env_config(), controller=ctl.make_controller(talos))
    with pytest.raises(ValueError, match="collision_box_x"):
        make_env_config(collision_box_x=-1.0)
