"""Unitree Go2 constants and models: one URDF, two simulators.

Both the MuJoCo model (:func:`build_mj_spec` / :func:`build_mj_model`) and the Pinocchio model
(:func:`build_pinocchio_model`) are built from example-robot-data's ``go2.urdf``, located through
the installed distribution, so the two agree by construction (``tests/test_go2.py`` checks it).

Joint order (MuJoCo and Pinocchio alike, the URDF's order): FL, FR, RL, RR legs, each
(hip, thigh, calf). Note that Unitree's SDK order is FR, FL, RR, RL.
"""
from __future__ import annotations

import functools
import importlib.metadata
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from .geometry import rpy_matrix

LEGS = ("FL", "FR", "RL", "RR")
JOINT_NAMES = tuple(f"{leg}_{part}_joint" for leg in LEGS for part in ("hip", "thigh", "calf"))
FOOT_NAMES = tuple(f"{leg}_foot" for leg in LEGS)
NUM_JOINTS = 12

#: The stand pose shared by every controller (the policies' action and observation offset, the
#: `stand` controller, the evaluator's settle, the MPC's nominal pose), joint order above: legged_gym's
#: Go2 pose (hip ±0.1, thigh 0.8 front / 1.0 rear, calf −1.5). A PD stand at the policies' gains
#: (kp 25, kd 0.6) holds it (base ~0.25 m); the SRDF's "standing" state (:func:`srdf_standing_joint_pos`,
#: thigh 0.785 on all legs) tips over backwards at kp 25 (docs/training.md, `tests/test_go2.py`).
DEFAULT_JOINT_POS = np.array([0.1, 0.8, -1.5, -0.1, 0.8, -1.5,
                              0.1, 1.0, -1.5, -0.1, 1.0, -1.5])
#: Base height of the stand pose with the front feet on the ground [m] (rear feet 9 mm above).
STANDING_HEIGHT = 0.32
#: The policies' joint PD gains [N·m/rad, N·m·s/rad] (legged_gym's Go2), also the model actuators' defaults.
PD_KP, PD_KD = 25.0, 0.6
#: PD gains [N·m/rad, N·m·s/rad] of the stand pose held by the `stand` controller, the evaluator's
#: pre-episode settle and the MPC's fallback (stiffer than the policies' kp 25 / kd 0.6).
STAND_KP, STAND_KD = 60.0, 3.0

#: Motor limits from the URDF (<limit effort, velocity>), per (hip, thigh, calf).
TORQUE_LIMIT = np.tile([23.7, 23.7, 45.43], 4)  # N·m
VELOCITY_LIMIT = np.tile([30.1, 30.1, 15.7], 4)  # rad/s
FOOT_RADIUS = 0.022  # m, the foot collision sphere
CALF_LENGTH = 0.213  # m, calf joint to foot centre
#: Reflected rotor inertia and viscous damping per joint (menagerie-like values; the URDF's rotor
#: links already carry the rotor mass). Documented constants, not from the URDF.
ARMATURE = 0.01  # kg·m²
DAMPING = 0.1  # N·m·s/rad
#: Unitree's advertised top speeds [m/s]: Air 2.5, Pro 3.5, EDU 3.7.
TOP_SPEED = 3.5

#: Points whose ground contact counts as a fall (body frame, metres): trunk box corners and knees.
TRUNK_HALF_EXTENTS = (0.19, 0.047, 0.057)


@functools.cache
def description_dir() -> Path:
    """Folder of example-robot-data's go2_description, found through the installed distribution."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as exc:  # pragma: no cover - install problem
        raise RuntimeError("example-robot-data is not installed: pip install example-robot-data") from exc
    for f in dist.files or ():
        if str(f).endswith("go2_description/urdf/go2.urdf"):
            return Path(str(dist.locate_file(f))).parent.parent
    raise RuntimeError("example-robot-data does not ship go2_description/urdf/go2.urdf")


def urdf_path() -> Path:
    return description_dir() / "urdf" / "go2.urdf"


def srdf_path() -> Path:
    return description_dir() / "srdf" / "go2.srdf"


def _geometry_free_urdf() -> str:
    """The URDF with visual/collision meshes removed (MuJoCo can't read .dae) and MuJoCo options."""
    root = ET.parse(urdf_path()).getroot()
    for link in root.iter("link"):
        for tag in ("visual", "collision"):
            for el in link.findall(tag):
                link.remove(el)
    mj = ET.SubElement(root, "mujoco")
    ET.SubElement(mj, "compiler", {"fusestatic": "true", "discardvisual": "false",
                                   "balanceinertia": "false", "angle": "radian"})
    return ET.tostring(root, encoding="unicode")


def build_mj_spec():
    """MjSpec of the Go2 on a floor: free joint, foot spheres (the only colliding robot geoms),
    visual capsules, PD+torque actuators, torque limits, sensors.

    Actuator i drives joint i with force ``ctrl - kp q - kd qdot``: the simulation writes
    ``ctrl = kp q* + kd dq* + tau`` and keeps ``-kp, -kd`` in ``actuator_biasprm``. The joint's
    ``actfrcrange`` clamps the total to the Go2 torque limit.

    Sensors (in order): touch per foot (4), then framepos of the fall checkpoints (trunk corners 8,
    knees 4) (36 values).
    """
    import mujoco

    spec = mujoco.MjSpec.from_string(_geometry_free_urdf())
    spec.modelname = "go2"
    spec.option.timestep = 0.005
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    spec.compiler.degree = False

    world = spec.worldbody
    floor = world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05],
                           rgba=[0.5, 0.55, 0.6, 1])
    floor.contype, floor.conaffinity = 1, 0
    floor.friction = [1.0, 0.005, 0.0001]
    world.add_light(pos=[0, 0, 4], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)

    base = spec.body("base")
    base.add_freejoint(name="root")
    hx, hy, hz = TRUNK_HALF_EXTENTS
    vis = base.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[hx, hy, hz], rgba=[0.2, 0.2, 0.25, 1])
    vis.contype = vis.conaffinity = 0
    vis.group = 1
    vis.mass = 0
    for sx in (1, -1):
        for sy in (1, -1):
            for sz in (1, -1):
                base.add_site(name=f"trunk_{sx:+d}{sy:+d}{sz:+d}", pos=[sx * hx, sy * hy, sz * hz])

    for leg in LEGS:
        thigh, calf = spec.body(f"{leg}_thigh"), spec.body(f"{leg}_calf")
        for body in (thigh, calf):
            g = body.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.018, 0, 0],
                              fromto=[0, 0, 0, 0, 0, -0.2], rgba=[0.6, 0.6, 0.65, 1])
            g.contype = g.conaffinity = 0
            g.group = 1
            g.mass = 0
        calf.add_site(name=f"{leg}_knee", pos=[0, 0, 0])
        foot = calf.add_geom(name=f"{leg}_foot", type=mujoco.mjtGeom.mjGEOM_SPHERE,
                             size=[FOOT_RADIUS, 0, 0], pos=[0, 0, -CALF_LENGTH], rgba=[0.1, 0.1, 0.1, 1])
        foot.contype, foot.conaffinity = 0, 1
        foot.mass = 0
        foot.condim = 3
        calf.add_site(name=f"{leg}_foot", pos=[0, 0, -CALF_LENGTH], size=[FOOT_RADIUS * 1.3, 0, 0])

    for i, name in enumerate(JOINT_NAMES):
        j = spec.joint(name)
        j.armature = ARMATURE
        j.damping = [DAMPING, 0, 0] if np.ndim(j.damping) else DAMPING
        j.actfrclimited = mujoco.mjtLimited.mjLIMITED_TRUE
        j.actfrcrange = [-TORQUE_LIMIT[i], TORQUE_LIMIT[i]]
        j.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        act = spec.add_actuator(name=name.replace("_joint", ""), target=name,
                                trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        act.gainprm[0] = 1.0
        act.biasprm[:3] = [0.0, -PD_KP, -PD_KD]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE

    for leg in LEGS:
        spec.add_sensor(name=f"{leg}_touch", type=mujoco.mjtSensor.mjSENS_TOUCH,
                        objtype=mujoco.mjtObj.mjOBJ_SITE, objname=f"{leg}_foot")
    for site in fall_site_names():
        spec.add_sensor(name=f"{site}_pos", type=mujoco.mjtSensor.mjSENS_FRAMEPOS,
                        objtype=mujoco.mjtObj.mjOBJ_SITE, objname=site)
    return spec


def _urdf_origin(el) -> np.ndarray:
    """4×4 transform of an ``<origin xyz rpy>`` child of ``el`` (identity when absent)."""
    T = np.eye(4)
    o = el.find("origin") if el is not None else None
    if o is not None:
        T[:3, :3] = rpy_matrix([float(v) for v in o.get("rpy", "0 0 0").split()])
        T[:3, 3] = [float(v) for v in o.get("xyz", "0 0 0").split()]
    return T


def _attr(el: ET.Element, path: str, key: str) -> str:
    """Attribute ``key`` of ``el``'s child at ``path``; ValueError naming both when the URDF lacks it."""
    child = el.find(path)
    value = None if child is None else child.get(key)
    if value is None:
        raise ValueError(f"{urdf_path()}: <{el.tag} name={el.get('name')!r}> has no {path} with a {key!r}")
    return value


def mesh_visuals() -> list[tuple[str, Path, np.ndarray]]:
    """The Go2's STL meshes, for display only: ``[(mujoco body name, stl path, 4×4 pose in that body)]``.

    example-robot-data ships the visual meshes as ``.dae`` (MuJoCo reads STL/OBJ) and convex
    ``collisions/*.stl``; these are the URDF's ``<collision>`` meshes, and for a link with a
    ``<visual>`` but no ``<collision>`` (the front hips) ``collisions/<visual name>_convex.stl`` at
    the visual's origin. Fixed-joint links (feet, rotors) are placed in the body MuJoCo fuses them
    into (``fusestatic``). The physics model (:func:`build_mj_model`) has none of them.
    """
    root = ET.parse(urdf_path()).getroot()
    parent_joint = {_attr(j, "child", "link"): j for j in root.iter("joint")}
    meshes_dir = description_dir() / "collisions"
    out = []
    for link in root.iter("link"):
        name = link.get("name", "")
        items = [(c, Path(_attr(c, "geometry/mesh", "filename")).name) for c in link.findall("collision")
                 if c.find("geometry/mesh") is not None]
        if not items:
            items = [(v, Path(_attr(v, "geometry/mesh", "filename")).stem + "_convex.stl")
                     for v in link.findall("visual") if v.find("geometry/mesh") is not None]
        if not items:
            continue
        body, T_body = name, np.eye(4)  # walk up fixed joints to the MuJoCo body this link is fused into
        while body in parent_joint and parent_joint[body].get("type") == "fixed":
            T_body = _urdf_origin(parent_joint[body]) @ T_body
            body = _attr(parent_joint[body], "parent", "link")
        for el, stl in items:
            if (meshes_dir / stl).exists():
                out.append((body, meshes_dir / stl, T_body @ _urdf_origin(el)))
    return out


def fall_site_names() -> tuple[str, ...]:
    corners = tuple(f"trunk_{sx:+d}{sy:+d}{sz:+d}" for sx in (1, -1) for sy in (1, -1) for sz in (1, -1))
    return corners + tuple(f"{leg}_knee" for leg in LEGS)


@functools.cache
def build_mj_model():
    """Compiled MuJoCo model (cached; copy it before editing)."""
    return build_mj_spec().compile()


def standing_qpos(height: float = STANDING_HEIGHT) -> np.ndarray:
    """MuJoCo qpos (19,) of the standing pose at the origin facing +x, quaternion (w, x, y, z)."""
    return np.concatenate([[0.0, 0.0, height, 1.0, 0.0, 0.0, 0.0], DEFAULT_JOINT_POS])


def build_pinocchio_model():
    """Pinocchio model of the same URDF with a free-flyer root (nq 19, nv 18), armature set."""
    import pinocchio as pin

    model = pin.buildModelFromUrdf(str(urdf_path()), pin.JointModelFreeFlyer())
    model.armature[6:] = ARMATURE
    return model


def mj_to_pin_q(qpos: np.ndarray) -> np.ndarray:
    """MuJoCo qpos (…, 19) → Pinocchio q: quaternion (w,x,y,z) → (x,y,z,w); same joint order."""
    q = np.array(qpos, dtype=float, copy=True)
    q[..., 3:7] = qpos[..., [4, 5, 6, 3]]
    return q


def srdf_standing_joint_pos() -> np.ndarray:
    """The SRDF's "standing" joint values, in JOINT_NAMES order (not held at kp 25; see DEFAULT_JOINT_POS)."""
    text = srdf_path().read_text()
    found = re.search(r'<group_state name="standing".*?</group_state>', text, re.S)
    if found is None:
        raise ValueError(f"{srdf_path()}: no group_state named 'standing'")
    state = found.group(0)
    values = dict(re.findall(r'<joint name="(\w+)" value="([^"]+)"', state))
    return np.array([float(values[n]) for n in JOINT_NAMES])
