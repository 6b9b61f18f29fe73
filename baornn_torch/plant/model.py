"""The MuJoCo model of the arm, its tool and the incision, built from the robot's URDF (or a user's MJCF).

MuJoCo imports the URDF; :class:`mujoco.MjSpec` then adds what the kinematic model keeps apart: the tool
as a rigid body at the flange (a thin rod of ``tool_mass`` kg along the tool axis, with a site at its
tip), a marker disc at the incision, and visual capsules along the links for rendering (no collisions:
the task has no contact, so contacts are off unless asked for). The physics uses the file's own
``<inertial>`` elements; a link that moves without mass (its own or that of links welded to it) is
refused with the link's name, since MuJoCo would otherwise invent a mass from geometry. A URDF's meshes
are found as the viewer finds them (beside the file, or ``package://PKG/…`` in a ``PKG`` folder beside or
above it); joints the robot does not have (a gripper's fingers) are welded.
"""

from __future__ import annotations

import math
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ModelError, require
from ..kinematics import mesh_file, resolve_path

TOOL_BODY, TOOL_TIP, INCISION = "baornn_tool", "baornn_tool_tip", "baornn_incision"
TOOL_RADIUS = 0.004  # m, the shaft's radius (inertia about its axis and the drawn capsule)


@dataclass
class ArmModel:
    """A compiled MuJoCo model and where the project's joints and points live in it."""

    model: object  # mujoco.MjModel
    qpos: np.ndarray  # (m,) qpos address of each of the project's joints, in the kinematics' order
    dofs: np.ndarray  # (m,) dof address of each
    tip_site: int  # site id of the tool tip
    flange_site: int  # site id of the flange (where the tool starts)
    joint_names: list[str]  # the model's names of the mapped joints
    drive: Drive | None = None  # how the plant drives them (plant.servo); None: applied torques
    keyframes: np.ndarray | None = None  # (K, m) the model's keyframe poses of the mapped joints (pairing checks)


def _urdf_links_without_inertia(root) -> list[str]:
    """Links of a URDF that a movable joint moves but whose rigid body carries no mass: neither the link
    nor any link welded to it by fixed joints has an <inertial> with a positive mass."""
    links = {link.get("name"): link for link in root.iter("link")}
    joints = list(root.iter("joint"))
    welded: dict[str, list[str]] = {}
    for joint in joints:
        if joint.get("type") == "fixed" and joint.find("parent") is not None and joint.find("child") is not None:
            welded.setdefault(joint.find("parent").get("link"), []).append(joint.find("child").get("link"))

    def mass(name: str) -> float:
        inertial = links[name].find("inertial") if name in links else None
        element = inertial.find("mass") if inertial is not None else None
        own = float(element.get("value", 0)) if element is not None else 0.0
        return own + sum(mass(child) for child in welded.get(name, []))

    moved = {joint.find("child").get("link") for joint in joints if joint.get("type") in ("revolute", "continuous", "prismatic")}
    return sorted(name for name in moved if not mass(name) > 0)


def _urdf_with_meshes_found(path: Path, root) -> str:
    """The URDF's text with every mesh at the absolute path it names (relative to the URDF, or
    ``package://PKG/…`` looked up beside or above it, as :func:`~baornn_torch.kinematics.mesh_file` does);
    a visual or collision whose mesh is not found is dropped, with one warning line (the link's mass and
    inertia come from its <inertial>, not its geometry, and the plant draws every link as a capsule)."""
    missing = []
    for link in root.iter("link"):
        for kind in ("visual", "collision"):
            for element in link.findall(kind):
                mesh = element.find("geometry/mesh")
                if mesh is None:
                    continue
                found = mesh_file(mesh.get("filename", ""), path)
                if found is None:
                    missing.append(mesh.get("filename", ""))
                    link.remove(element)
                else:
                    mesh.set("filename", str(found.resolve()))
    if missing:
        warnings.warn(
            f"plant model {path.name}: {len(missing)} mesh(es) not found ({', '.join(sorted(set(missing))[:3])}"
            f"{', ...' if len(set(missing)) > 3 else ''}); those links are drawn as capsules",
            stacklevel=3,
        )
    return ET.tostring(root, encoding="unicode")


def _load_spec(given):
    import mujoco

    path = resolve_path(given)
    require(path.is_file(), ModelError, f"plant model not found: {str(given)!r} (looked at {path})")
    is_urdf = path.suffix.lower() == ".urdf"
    text = None
    if is_urdf:
        try:
            root = ET.parse(path).getroot()
        except ET.ParseError as exc:
            raise ModelError(f"malformed plant model {str(path)!r}: {exc}") from None
        missing = _urdf_links_without_inertia(root)
        require(
            not missing,
            ModelError,
            f"plant model {path.name} has no <inertial> (mass and inertia) for moving link(s) {', '.join(missing)}: "
            "physics needs them; add them to the URDF or give plant.model=<an MJCF or URDF with inertials>",
        )
        text = _urdf_with_meshes_found(path, root)
    try:
        spec = mujoco.MjSpec.from_string(text) if is_urdf else mujoco.MjSpec.from_file(str(path))
    except Exception as exc:  # MuJoCo raises ValueError with its parser's message
        raise ModelError(f"malformed plant model {str(path)!r}: {str(exc).strip().splitlines()[0]}") from None
    if is_urdf:
        spec.compiler.fusestatic = False  # keep the end link (a fixed joint's child) as a body to attach the tool to
        spec.compiler.discardvisual = False
    else:
        _missing_meshes(spec, path)
    return spec


def _map_joints(spec, names: list[str], joint_map=None) -> list[str]:
    """The model's hinge joints for the kinematics' joints ``names``, in their order: by name, or as
    ``joint_map`` says (``plant.joint_map``: the model's names in the robot's joint order, or a mapping
    robot joint → model joint); one line listing both sets where they cannot be paired."""
    import mujoco

    hinges = [j.name for j in spec.joints if j.type == mujoco.mjtJoint.mjJNT_HINGE]
    if joint_map is None:
        mapped = list(names)
    elif isinstance(joint_map, dict):
        unknown = sorted(set(joint_map) - set(names))
        require(
            not unknown,
            ModelError,
            f"plant.joint_map names {', '.join(unknown)}, which the robot does not have; its joints: {', '.join(names)}",
        )
        mapped = [str(joint_map.get(name, name)) for name in names]
    else:
        mapped = [str(name) for name in joint_map]
        require(
            len(mapped) == len(names),
            ModelError,
            f"plant.joint_map lists {len(mapped)} joint(s), the robot has {len(names)} ({', '.join(names)}): give one model joint per robot joint",
        )
    missing = [name for name in mapped if name not in hinges]
    require(
        not missing and len(set(mapped)) == len(mapped),
        ModelError,
        f"plant model joints cannot be paired with the robot's: the robot has {', '.join(names)}; the model's hinges are "
        f"{', '.join(hinges) or 'none'}{' (not found: ' + ', '.join(missing) + ')' if missing else ' (one named twice)'}; "
        "give plant.joint_map=[the model's joint for each robot joint, in order]",
    )
    return mapped


def _missing_meshes(spec, path: Path) -> None:
    """Drop an MJCF's geoms whose mesh file is not found (a model taken without its asset folder), with one
    warning line: the plant's physics uses the bodies' inertials and draws every link as a capsule."""
    import mujoco

    folder = path.parent / (spec.meshdir or "")
    missing = {mesh.name or Path(mesh.file).stem: mesh for mesh in spec.meshes if mesh.file and not (folder / mesh.file).is_file()}
    if not missing:
        return
    for geom in list(spec.worldbody.find_all(mujoco.mjtObj.mjOBJ_GEOM)):
        if geom.type == mujoco.mjtGeom.mjGEOM_MESH and geom.meshname in missing:
            spec.delete(geom)
    for mesh in missing.values():
        spec.delete(mesh)
    names = sorted(missing)
    warnings.warn(
        f"plant model {path.name}: {len(names)} mesh(es) not found ({', '.join(names[:3])}{', ...' if len(names) > 3 else ''}); "
        "those geoms are dropped and the links drawn as capsules",
        stacklevel=3,
    )


SERVOS = ("auto", "model", "project")


@dataclass
class Drive:
    """How the plant drives the mapped joints (``plant.servo``), read from the model's actuators.

    ``kind``: ``model`` (position actuators: ctrl is their setpoint, the model's servo holds it),
    ``motor`` (motor actuators: the project's servo's torque, written into ctrl through the gear) or
    ``applied`` (no actuator: the project's servo's torque as ``qfrc_applied``). Per joint (m,):
    ``actuators`` (ids, or None for ``applied``), ``scale`` (joint torque per unit ctrl for a motor,
    joint angle per unit ctrl for a position actuator), ``ctrl_range`` (m, 2), and for position
    actuators their joint stiffness ``stiffness`` [N m/rad] and damping ``damping`` [N m s/rad]."""

    kind: str
    actuators: np.ndarray | None = None
    scale: np.ndarray | None = None
    ctrl_range: np.ndarray | None = None
    stiffness: np.ndarray | None = None
    damping: np.ndarray | None = None


def _actuator_kind(model, a: int) -> str:
    """``position`` (gain kp, bias (0, −kp, −kv)), ``motor`` (fixed gain, no bias) or what else it is."""
    import mujoco

    if int(model.actuator_trntype[a]) != int(mujoco.mjtTrn.mjTRN_JOINT):
        return "not a joint transmission"
    if int(model.actuator_dyntype[a]) != int(mujoco.mjtDyn.mjDYN_NONE) or int(model.actuator_gaintype[a]) != int(
        mujoco.mjtGain.mjGAIN_FIXED
    ):
        return "dynamic or muscle"
    gain, bias = float(model.actuator_gainprm[a, 0]), model.actuator_biasprm[a, :3]
    biastype = int(model.actuator_biastype[a])
    if biastype == int(mujoco.mjtBias.mjBIAS_NONE) and gain != 0:
        return "motor"
    if biastype == int(mujoco.mjtBias.mjBIAS_AFFINE) and gain > 0 and bias[0] == 0 and math.isclose(-bias[1], gain, rel_tol=1e-9):
        return "position"
    return "velocity or other"


def _choose_drive(model, mapped: list[str], servo: str, path) -> tuple[Drive, list[int], str | None]:
    """The drive ``servo`` asks for on ``model`` (compiled, joints welded) → (the drive, the actuators it
    leaves unused, why); a servo that does not fit the model is one line."""
    require(servo in SERVOS, ModelError, f"plant.servo must be one of {list(SERVOS)}, got {servo!r}")
    name = Path(path).name
    joint_ids = [model.joint(j).id for j in mapped]
    per_joint: dict[int, list[int]] = {j: [] for j in joint_ids}
    for a in range(model.nu):
        target = int(model.actuator_trnid[a, 0])
        if _actuator_kind(model, a) != "not a joint transmission" and target in per_joint:
            per_joint[target].append(a)
    kinds = []
    for j, name_j in zip(joint_ids, mapped, strict=True):
        acts = per_joint[j]
        require(
            len(acts) <= 1,
            ModelError,
            f"plant model {name}: joint {name_j} has {len(acts)} actuators ({', '.join(model.actuator(a).name or str(a) for a in acts)}); "
            "the plant drives each joint through at most one",
        )
        kinds.append(_actuator_kind(model, acts[0]) if acts else "none")
    chosen = [per_joint[j][0] if per_joint[j] else -1 for j in joint_ids]
    described = ", ".join(f"{j}: {k}" for j, k in zip(mapped, kinds, strict=True))
    every = lambda kind: all(k == kind for k in kinds)  # noqa: E731
    if servo == "auto":
        require(
            every("position") or every("motor") or every("none"),
            ModelError,
            f"plant.servo=auto: the actuators of {name} do not drive every joint one way ({described}); "
            "plant.servo=project disables them and drives the joints with the project's servo",
        )
        servo = "model" if every("position") else "project"
    if servo == "model":
        require(
            every("position"),
            ModelError,
            f"plant.servo=model needs a position actuator (gain kp, bias 0 −kp −kv) on every joint of {name}; it has {described}",
        )
        acts = np.array(chosen)
        gear = model.actuator_gear[acts, 0]
        kp, kv = model.actuator_gainprm[acts, 0], -model.actuator_biasprm[acts, 2]
        drive = Drive("model", acts, 1.0 / gear, model.actuator_ctrlrange[acts].copy(), kp * gear**2, kv * gear**2)
        drive.ctrl_range[~model.actuator_ctrllimited[acts].astype(bool)] = [-np.inf, np.inf]
        why = "plant.servo=model drives the joints through their position actuators"
    elif every("motor"):
        acts = np.array(chosen)
        drive = Drive("motor", acts, model.actuator_gear[acts, 0] * model.actuator_gainprm[acts, 0], model.actuator_ctrlrange[acts].copy())
        drive.ctrl_range[~model.actuator_ctrllimited[acts].astype(bool)] = [-np.inf, np.inf]
        why = "the project's servo drives the joints through their motors"
    else:
        drive, why = Drive("applied"), "plant.servo=project drives the joints with the project's servo (applied joint torques)"
    used = set() if drive.actuators is None else {int(a) for a in drive.actuators}
    return drive, [a for a in range(model.nu) if a not in used], why


def _disable(model, unused: list[int], why: str | None, path) -> None:
    """Zero the unused actuators' gain and bias (they exert nothing), with one line saying which and why."""
    if not unused:
        return
    for a in unused:
        model.actuator_gainprm[a] = 0.0
        model.actuator_biasprm[a] = 0.0
    names = [model.actuator(a).name or f"#{a}" for a in unused]
    warnings.warn(f"plant model {Path(path).name}: actuator(s) {', '.join(names)} disabled: {why}", stacklevel=3)


def _end_frame(spec, end_frame: str):
    """The body the tool is attached to and the flange's pose in it (pos, quat), from a body or site name."""
    for body in spec.bodies:
        if body.name == end_frame:
            return body, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])
    for site in spec.sites:
        if site.name == end_frame:
            return site.parent, np.array(site.pos, dtype=float), np.array(site.quat, dtype=float)
    names = [b.name for b in spec.bodies if b.name] + [s.name for s in spec.sites if s.name]
    raise ModelError(f"plant.end_frame {end_frame!r} is neither a body nor a site of the plant model; it has: {', '.join(names)}")


def build_arm_model(
    path,
    joint_names: list[str],
    end_frame: str,
    tool_length: float,
    tool_axis,
    tool_mass: float,
    rcm_point,
    incision_radius: float,
    timestep: float,
    link_radius: float = 0.03,
    contacts: bool = False,
    servo: str = "auto",
    joint_map=None,
) -> ArmModel:
    """Compile the plant: the model at ``path`` plus the tool (``tool_mass`` kg) and the incision marker.

    Args:
        path: the robot's URDF (with inertials) or an MJCF file.
        joint_names: the kinematics' joint names, in order (mapped by name, else by order).
        end_frame: body or site of the model where the flange (the tool's start) is.
        tool_length, tool_axis: the tool beyond the flange, as the kinematics have it (axis in the flange frame).
        rcm_point, incision_radius: where to draw the incision disc (horizontal, radius r).
        timestep: the physics step [s].
        servo: ``plant.servo``: ``auto`` (the model's position actuators where every joint has one, its
            motors where every joint has one, else applied torques), ``model`` or ``project`` (see :class:`Drive`).
        joint_map: ``plant.joint_map``, where the model's joint names differ from the robot's.
        contacts: keep MuJoCo's contacts between the model's collision geometry. Off by default: the task
            has no contact, and a URDF's collision meshes are coarse stand-ins (convex hulls) that touch
            where the arm does not: pybullet_data's iiwa hulls of links 5 and 7 meet at joint 6 ≈ 1.97 rad,
            inside its ±2.09 rad limit, and its base hull overlaps link 1's at every pose.
    """
    import mujoco

    require(math.isfinite(tool_mass) and tool_mass > 0, ModelError, f"plant.tool_mass must be > 0 kg, got {tool_mass!r}")
    spec = _load_spec(path)
    mapped = _map_joints(spec, list(joint_names), joint_map)
    keyframes = _keyframe_poses(spec, mapped, path)
    # a joint the robot does not have (a gripper's finger) is welded where it is, with what couples it (a
    # mimic) and what drives it
    welded = {joint.name for joint in spec.joints if joint.name not in mapped}
    for equality in list(spec.equalities):
        if {equality.name1, equality.name2} & welded:
            spec.delete(equality)
    dropped = [a.name or a.target for a in spec.actuators if a.target in welded]
    for actuator in list(spec.actuators):
        if actuator.target in welded:
            spec.delete(actuator)
    if dropped:
        warnings.warn(
            f"plant model {Path(path).name}: actuator(s) {', '.join(dropped)} removed: they drive joints the robot does not have (welded)",
            stacklevel=2,
        )
    for joint in list(spec.joints):
        if joint.name in welded:
            spec.delete(joint)
    if not contacts:
        spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    spec.option.timestep = float(timestep)
    body, flange_pos, flange_quat = _end_frame(spec, end_frame)
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, flange_quat / np.linalg.norm(flange_quat))
    rot = rot.reshape(3, 3)
    axis = rot @ (np.asarray(tool_axis, dtype=float) / np.linalg.norm(tool_axis))
    # the tool: a rod from the flange along its axis; inertia about its centre, m L²/12 across, m r²/2 along
    centre = flange_pos + axis * tool_length / 2
    across = tool_mass * tool_length**2 / 12
    inertia = across * (np.eye(3) - np.outer(axis, axis)) + tool_mass * TOOL_RADIUS**2 / 2 * np.outer(axis, axis)
    tool = body.add_body(name=TOOL_BODY, pos=centre.tolist())
    tool.explicitinertial = True
    tool.mass = tool_mass
    tool.fullinertia = [inertia[0, 0], inertia[1, 1], inertia[2, 2], inertia[0, 1], inertia[0, 2], inertia[1, 2]]
    half = axis * tool_length / 2
    tool.add_geom(
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=[*(-half), *half],
        size=[TOOL_RADIUS, 0, 0],
        contype=0,
        conaffinity=0,
        rgba=[0.85, 0.85, 0.9, 1],
        mass=0,
    )
    tool.add_site(name=TOOL_TIP, pos=half.tolist(), size=[0.002, 0, 0])
    body.add_site(name="baornn_flange", pos=flange_pos.tolist(), size=[0.002, 0, 0])
    disc = spec.worldbody.add_geom(
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        name=INCISION,
        pos=list(map(float, rcm_point)),
        size=[incision_radius, 0.0005, 0],
        contype=0,
        conaffinity=0,
        rgba=[0.2, 0.4, 1.0, 0.6],
    )
    disc.mass = 0
    # for the pictures only: a light and a ground plate (no collision, no mass)
    spec.worldbody.add_light(pos=[0.3, -0.6, 2.5], dir=[0, 0.2, -1], diffuse=[0.8, 0.8, 0.8])
    ground = spec.worldbody.add_geom(
        type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1.5, 1.5, 0.01], contype=0, conaffinity=0, rgba=[0.82, 0.84, 0.86, 1]
    )
    ground.mass = 0
    _add_link_capsules(spec, link_radius)
    model = _compile(spec, path)
    qpos = np.array([model.jnt_qposadr[model.joint(name).id] for name in mapped])
    dofs = np.array([model.jnt_dofadr[model.joint(name).id] for name in mapped])
    drive, unused, why = _choose_drive(model, mapped, servo, path)
    _disable(model, unused, why, path)
    return ArmModel(model, qpos, dofs, model.site(TOOL_TIP).id, model.site("baornn_flange").id, mapped, drive, keyframes)


def _compile(spec, path):
    """``spec`` compiled, or one line naming the model and MuJoCo's reason."""
    try:
        return spec.compile()
    except Exception as exc:
        raise ModelError(f"plant model {Path(path).name} does not compile in MuJoCo: {str(exc).strip().splitlines()[0]}") from None


def _keyframe_poses(spec, mapped: list[str], path) -> np.ndarray | None:
    """The model's keyframes' angles of the ``mapped`` joints (K, m), or None; the keyframes themselves are
    removed (the run starts where the settle phase put the arm, and welding would change their size)."""
    if not spec.keys:
        return None
    model = _compile(spec, path)
    addresses = [model.jnt_qposadr[model.joint(name).id] for name in mapped]
    poses = np.array([model.key_qpos[k][addresses] for k in range(model.nkey)])
    for key in list(spec.keys):
        spec.delete(key)
    return poses


def _add_link_capsules(spec, radius: float) -> None:
    """Visual capsules from each body's origin to each child's (the arm as drawn; no collision, no mass)."""
    import mujoco

    for body in spec.bodies:
        if body.name in ("world", TOOL_BODY) or body.parent is None:
            continue
        for child in body.bodies:
            if child.name == TOOL_BODY:
                continue
            end = np.array(child.pos, dtype=float)
            if np.linalg.norm(end) < 1e-6:
                continue
            geom = body.add_geom(
                type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                fromto=[0, 0, 0, *end],
                size=[radius, 0, 0],
                contype=0,
                conaffinity=0,
                rgba=[1.0, 0.42, 0.04, 1.0],
            )
            geom.mass = 0
