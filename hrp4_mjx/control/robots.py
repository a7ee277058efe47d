"""Robots the controller can walk: per-robot figures, and models built at run time.

A `RobotSpec` is everything robot-specific: how to build the MuJoCo scene, the names of
the sole sites/geoms, the torso and base bodies, the redundant joints of the posture
task, the initial posture, the sole size, and controller figures that depend on the
robot (lateral foot offset, ZMP box, gains). Nothing else in the library names a joint.

* `hrp4` (default): `mjcf/hrp4.xml`, written for this project from the reference figures.
* `talos`: PAL Robotics' TALOS, built at run time from the installed `example-robot-data`
  package (`talos_reduced.urdf`, 32 actuated joints): the URDF's kinematics, inertials,
  joint ranges and effort limits, its SRDF's `half_sitting` posture and rotor parameters
  (armature = rotor inertia x gear ratio^2 = 1e-5 x 100^2 = 0.1 kg m^2), and primitive
  sole boxes for contact (the URDF's meshes are not loaded: visuals and collisions are
  stripped, so no mesh file is needed).
"""

from __future__ import annotations

import dataclasses
import hashlib
import os
import xml.etree.ElementTree as ET
from typing import Callable

import mujoco
import numpy as np

PACKAGE_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # hrp4_mjx/


def _mjcf_dir() -> str:
    """The HRP-4 model folder: hrp4_mjx/mjcf/, where a wheel ships it (pyproject.toml maps
    the repository's mjcf/ to the package data hrp4_mjx.mjcf), else the repository's
    mjcf/ (a checkout or an editable install)."""
    candidates = (os.path.join(PACKAGE_DIR, "mjcf"), os.path.join(os.path.dirname(PACKAGE_DIR), "mjcf"))
    for folder in candidates:
        if os.path.isfile(os.path.join(folder, "scene.xml")):
            return folder
    return candidates[-1]  # MuJoCo's error then names the missing file


MJCF_DIR = _mjcf_dir()
HRP4_SCENE_XML = os.path.join(MJCF_DIR, "scene.xml")


@dataclasses.dataclass(frozen=True)
class RobotSpec:
    """What differs between robots (see the module docstring)."""

    name: str
    build: Callable[[], mujoco.MjModel]  # the compiled scene (robot + floor + light)
    source_files: Callable[[], tuple]  # files the model is built from (cache keys)
    torso_body: str
    base_body: str
    posture_joints: tuple  # redundant joints held by the posture task
    initial_posture: Callable[[], dict]  # joint name -> rad (unlisted: 0)
    sole_size: tuple  # (length, width) m of the sole boxes
    # ControllerConfig fields that depend on the robot (h is always the measured CoM height)
    controller_overrides: tuple = ()
    left_sole: str = "l_sole"  # site and geom name
    right_sole: str = "r_sole"

    def digest(self) -> str:
        """Hash of the model's source files and this spec's figures (cache keys)."""
        h = hashlib.sha256()
        for path in self.source_files():
            with open(path, "rb") as f:
                h.update(f.read())
        h.update(repr((self.name, self.posture_joints, sorted(self.initial_posture().items()),
                       self.sole_size, self.controller_overrides)).encode())
        return h.hexdigest()[:16]


# ---- HRP-4 ---------------------------------------------------------------------------

HRP4_INITIAL_POSTURE_DEG = {
    "R_HIP_R": -3.0, "R_HIP_P": -25.0, "R_KNEE_P": 50.0, "R_ANKLE_P": -25.0, "R_ANKLE_R": 3.0,
    "L_HIP_R": 3.0, "L_HIP_P": -25.0, "L_KNEE_P": 50.0, "L_ANKLE_P": -25.0, "L_ANKLE_R": -3.0,
    "R_SHOULDER_P": 4.0, "R_SHOULDER_R": -8.0, "R_ELBOW_P": -25.0,
    "L_SHOULDER_P": 4.0, "L_SHOULDER_R": 8.0, "L_ELBOW_P": -25.0,
}

HRP4 = RobotSpec(
    name="hrp4",
    build=lambda: mujoco.MjModel.from_xml_path(HRP4_SCENE_XML),
    source_files=lambda: (HRP4_SCENE_XML, os.path.join(MJCF_DIR, "hrp4.xml")),
    torso_body="torso",
    base_body="base",
    # reference: necks, shoulders, elbows
    posture_joints=("NECK_Y", "NECK_P", "R_SHOULDER_P", "R_SHOULDER_R", "R_SHOULDER_Y", "R_ELBOW_P",
                    "L_SHOULDER_P", "L_SHOULDER_R", "L_SHOULDER_Y", "L_ELBOW_P"),
    initial_posture=lambda: {k: float(np.deg2rad(v)) for k, v in HRP4_INITIAL_POSTURE_DEG.items()},
    sole_size=(0.25, 0.13),
    # the LIP height: HRP-4's initial CoM is 0.7610 m (tests/test_model.py); 0.762 is what
    # the reference-figure walks were tuned and measured with (within 1 mm)
    controller_overrides=(("h", 0.762),),
)


# ---- TALOS from example-robot-data ---------------------------------------------------

TALOS_URDF = "talos_reduced.urdf"
TALOS_SRDF = "talos.srdf"
# Sole box 0.20 x 0.13 m: TALOS's foot figures as TSID's talos_conf gives them (lxp 0.10,
# lxn 0.11, lyp = lyn 0.069: 0.21 x 0.138), rounded inwards so the contact box never
# claims support the real foot does not give. 0.05 m thick, bottom at the sole frame.
TALOS_SOLE = (0.20, 0.13)
SOLE_THICKNESS_M = 0.05


def example_robot_data_file(name: str) -> str:
    """Path of a TALOS file of the installed example-robot-data package.

    Looked up in $EXAMPLE_ROBOT_DATA_DIR (the package's share/example-robot-data folder,
    e.g. of a conda or robotpkg install, which pip does not know), then in the pip
    package's files, then under $CONDA_PREFIX and /opt/openrobots.
    """
    import importlib.metadata as md

    sub = os.path.join("robots", "talos_data", "srdf" if name.endswith(".srdf") else "robots", name)
    roots = [os.environ.get("EXAMPLE_ROBOT_DATA_DIR", "")]
    roots += [os.path.join(p, "share", "example-robot-data")
              for p in (os.environ.get("CONDA_PREFIX", ""), "/opt/openrobots") if p]
    for root in roots:
        if root and os.path.exists(os.path.join(root, sub)):
            return os.path.join(root, sub)
    try:
        for f in md.files("example-robot-data") or []:
            if str(f).endswith(sub):
                return str(f.locate())
    except md.PackageNotFoundError:
        pass
    raise ValueError(f"robot 'talos' needs {sub} of the example-robot-data package: "
                     "pip install example-robot-data, or set EXAMPLE_ROBOT_DATA_DIR")


def _srdf(path: str):
    root = ET.parse(path).getroot()
    posture = {}
    for state in root.findall("group_state"):
        if state.get("name") == "half_sitting":
            for j in state.findall("joint"):
                if j.get("name") != "root_joint":
                    posture[j.get("name")] = float(j.get("value"))
    armature = {}
    rotors = root.find("rotor_params")
    if rotors is not None:
        for j in rotors.findall("joint"):
            armature[j.get("name")] = float(j.get("mass")) * float(j.get("gear_ratio")) ** 2
    return posture, armature


def urdf_without_geometry(path: str, root_link: str) -> tuple[str, ET.Element]:
    """The URDF text with visuals/collisions removed and a floating joint from a dummy root
    to `root_link` (MuJoCo's URDF import would otherwise fuse the root link into the world)."""
    root = ET.parse(path).getroot()
    for link in root.findall("link"):
        for tag in ("visual", "collision"):
            for e in link.findall(tag):
                link.remove(e)
    ET.SubElement(root, "link", name="hrp4mjx_world")
    joint = ET.SubElement(root, "joint", name="root", type="floating")
    ET.SubElement(joint, "parent", link="hrp4mjx_world")
    ET.SubElement(joint, "child", link=root_link)
    mj = ET.SubElement(root, "mujoco")
    # fusestatic: links on fixed joints are merged into their parent (fewer bodies);
    # the inertials are kept as the URDF gives them
    # (no discardvisual: it would also drop the massless capsules added for rendering)
    ET.SubElement(mj, "compiler", fusestatic="true", balanceinertia="true", autolimits="true")
    return ET.tostring(root, encoding="unicode"), root


def _sole_frames(urdf_root: ET.Element) -> dict:
    """sole link -> (parent link, xyz offset) from the URDF's fixed sole joints."""
    out = {}
    for j in urdf_root.findall("joint"):
        child = j.find("child").get("link")
        if child in ("left_sole_link", "right_sole_link"):
            xyz = [float(v) for v in j.find("origin").get("xyz").split()]
            out[child] = (j.find("parent").get("link"), np.array(xyz))
    return out


def add_scene(spec: mujoco.MjSpec) -> None:
    """Floor (the only geom the soles touch), light, sky, offscreen size: as scene.xml."""
    spec.worldbody.add_light(pos=[0, 0, 3.5], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05],
                            contype=0, conaffinity=1, condim=3, rgba=[0.2, 0.3, 0.4, 1])
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 720


def set_walking_options(spec: mujoco.MjSpec) -> None:
    """The physics settings of mjcf/hrp4.xml (see its comment for why)."""
    spec.option.timestep = 0.01
    spec.option.iterations = 4
    spec.option.ls_iterations = 8
    spec.option.solver = mujoco.mjtSolver.mjSOL_NEWTON
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_EULERDAMP


def build_talos() -> mujoco.MjModel:
    urdf_path = example_robot_data_file(TALOS_URDF)
    text, urdf_root = urdf_without_geometry(urdf_path, "base_link")
    _, armature = _srdf(example_robot_data_file(TALOS_SRDF))
    spec = mujoco.MjSpec.from_string(text)
    set_walking_options(spec)
    limits = {j.get("name"): float(j.find("limit").get("effort")) for j in urdf_root.findall("joint")
              if j.get("type") == "revolute" and j.find("limit") is not None}
    hinges = [j for j in spec.joints if j.type == mujoco.mjtJoint.mjJNT_HINGE]
    for j in hinges:
        j.armature = armature.get(j.name, 0.1)
        j.damping = [0.0, 0.0, 0.0]
        j.actfrcrange = [-limits[j.name], limits[j.name]]
    # actuator k drives hinge k = dof 6 + k (the controller's tau[6 + k] -> ctrl[k])
    for j in hinges:
        spec.add_actuator(name=j.name, target=j.name, trntype=mujoco.mjtTrn.mjTRN_JOINT,
                          ctrlrange=[-limits[j.name], limits[j.name]], ctrllimited=True,
                          gear=[1, 0, 0, 0, 0, 0])
    length, width = TALOS_SOLE
    frames = _sole_frames(urdf_root)
    for side, name in (("left_sole_link", "l_sole"), ("right_sole_link", "r_sole")):
        parent, offset = frames[side]
        body = spec.body(parent)
        body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX,
                      size=[length / 2, width / 2, SOLE_THICKNESS_M / 2],
                      pos=offset + np.array([0, 0, SOLE_THICKNESS_M / 2]), contype=1, conaffinity=0,
                      condim=3, friction=[1.0, 0.005, 0.0001], mass=0, group=2,
                      rgba=[0.25, 0.3, 0.35, 1])
        body.add_site(name=name, pos=offset, size=[0.01, 0.01, 0.01])
    # massless capsules from each body to its children, for rendering (no contact)
    for body in spec.bodies:
        for child in body.bodies:
            if np.linalg.norm(child.pos) > 1e-3:
                body.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, fromto=[0, 0, 0, *child.pos],
                              size=[0.03, 0, 0], contype=0, conaffinity=0, mass=0, group=1,
                              rgba=[0.75, 0.75, 0.8, 1])
    add_scene(spec)
    return spec.compile()


def _talos_posture():
    return _srdf(example_robot_data_file(TALOS_SRDF))[0]


TALOS = RobotSpec(
    name="talos",
    build=build_talos,
    source_files=lambda: (example_robot_data_file(TALOS_URDF), example_robot_data_file(TALOS_SRDF),
                          os.path.abspath(__file__)),
    torso_body="torso_2_link",
    base_body="base_link",
    posture_joints=("head_1_joint", "head_2_joint",
                    *(f"arm_{s}_{i}_joint" for s in ("left", "right") for i in range(1, 8)),
                    "gripper_left_joint", "gripper_right_joint"),
    initial_posture=_talos_posture,
    sole_size=TALOS_SOLE,
    # feet 0.17 m apart at half-sitting (URDF hip offsets); the ZMP box stays inside the
    # smaller sole with the same margin as HRP-4's (0.1 of 0.13 m)
    controller_overrides=(("lateral_offset", 0.085), ("foot_size", 0.1)),
)

ROBOTS = {"hrp4": HRP4, "talos": TALOS}


def robot_spec(name: str) -> RobotSpec:
    if name not in ROBOTS:
        raise ValueError(f"unknown robot {name!r}; choose one of {sorted(ROBOTS)}")
    return ROBOTS[name]
