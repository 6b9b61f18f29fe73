"""Forward kinematics of a serial arm with a straight surgical tool, as an ``nn.Module``.

The model comes from a URDF through pytorch-kinematics (pk), which stays the single source of the
robot's geometry. Two backends evaluate it:

* ``"pk"`` (default, the reference): pk's own ``forward_kinematics_tensor``.
* ``"fused"``: a vectorised product of the same chain — pk's fixed joint-origin transforms and joint
  axes, read once from the pk chain — that skips pk's general tree bookkeeping (a serial chain needs
  one matrix product per joint and nothing else).

Both return, for a joint batch ``q`` of shape (B, m): the joint origins P_1..P_m (B, m, 3), the flange
(B, 3), the flange's tool axis (B, 3) and the tool tip (B, 3), all in the base frame.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import NamedTuple

import pytorch_kinematics as pk
import torch
from torch import nn

from .errors import ModelError, ShapeError, require

#: Repository root, so that relative URDF paths in configs resolve wherever a run starts.
PROJECT_ROOT = Path(__file__).resolve().parent.parent

BACKENDS = ("pk", "fused")


class ArmPose(NamedTuple):
    """Task-space positions of a joint batch, all (B, ...) in the base frame [m]."""

    joints: torch.Tensor  # (B, m, 3) origins of the movable joints P_1..P_m
    flange: torch.Tensor  # (B, 3)   P_{m-1} of the paper: where the tool starts
    tip: torch.Tensor  # (B, 3)      P_m of the paper: the tool tip, f(θ) in eq. 1


def resolve_path(path: str | Path) -> Path:
    """A relative path is taken from the current directory, else from the project root."""
    path = Path(path)
    if path.is_absolute() or path.exists():
        return path
    return PROJECT_ROOT / path


def mesh_file(filename: str, urdf: Path) -> Path | None:
    """The file a URDF mesh names: a path relative to the URDF (or absolute), or ``package://PKG/rest`` looked
    up as ``rest`` beside the URDF, in a ``PKG`` folder next to it or above it; None where it is not found."""
    if filename.startswith("file://"):
        filename = filename[len("file://") :]
    if filename.startswith("package://"):
        package, _, rest = filename[len("package://") :].partition("/")
        places = [urdf.parent / rest] + [folder / package / rest for folder in [urdf.parent, *urdf.parent.parents]]
    else:
        places = [Path(filename) if Path(filename).is_absolute() else urdf.parent / filename]
    return next((place for place in places if place.is_file()), None)


MJCF_SUFFIXES = (".xml", ".mjcf")


def load_serial_chain(urdf: str | Path, end_link: str | None = None) -> pk.SerialChain:
    """Parse ``urdf`` into a pk serial chain ending at ``end_link`` (default: the URDF's last link). A
    MuJoCo model (``.xml``, ``.mjcf``) is read by :func:`load_mjcf_chain`.

    Raises:
        ModelError: file missing or not a URDF, unknown end link (the valid names are listed), or a
            chain without a movable joint.
    """
    path = resolve_path(urdf)
    if path.suffix.lower() in MJCF_SUFFIXES:
        return load_mjcf_chain(path, end_link)
    require(path.is_file(), ModelError, f"URDF file not found: {str(urdf)!r} (looked at {path})")
    text = path.read_bytes()
    try:
        import xml.etree.ElementTree as ET

        joints = ET.fromstring(text).findall("joint")
    except ET.ParseError as exc:
        raise ModelError(f"malformed URDF {str(path)!r}: {exc}") from None
    # pk cannot find a root link without joints (it fails with an internal UnboundLocalError)
    require(joints, ModelError, f"URDF {path.name} has no <joint>: a serial chain needs at least one movable joint")
    try:
        tree = pk.build_chain_from_urdf(text)
    except Exception as exc:  # pk raises assorted XML/parse errors; turn them into one clear line
        raise ModelError(f"malformed URDF {str(path)!r}: {type(exc).__name__}: {exc}") from None
    links = tree.get_link_names()
    if end_link is None:
        end_link = links[-1]
    require(
        end_link in links,
        ModelError,
        f"end link {end_link!r} is not in {path.name}; valid links: {', '.join(links)}",
    )
    chain = pk.SerialChain(tree, end_link)
    require(
        len(chain.get_joint_parameter_names()) > 0,
        ModelError,
        f"the chain of {path.name} ending at {end_link!r} has no movable joint",
    )
    return chain


def _without_meshes(spec) -> None:
    """Drop an MJCF's mesh geoms and mesh assets: FK needs none of them, and a model taken without its
    asset folder (a Menagerie arm's meshes) would not compile with them."""
    import mujoco

    for geom in list(spec.worldbody.find_all(mujoco.mjtObj.mjOBJ_GEOM)):
        if geom.type == mujoco.mjtGeom.mjGEOM_MESH:
            spec.delete(geom)
    for mesh in list(spec.meshes):
        spec.delete(mesh)


def load_mjcf_chain(mjcf: str | Path, end_frame: str | None = None) -> pk.SerialChain:
    """A MuJoCo model (MJCF) as a pk serial chain ending at the body or site ``end_frame`` (default: the
    last body), compiled by MuJoCo and laid out in pk's frames.

    pk's own MJCF reader (``pk.build_chain_from_mjcf``) fails on MuJoCo 4's joint types (a KeyError on
    ``np.int32(3)``) and places a joint's ``pos`` without moving the body back from it; here each body
    is MuJoCo's: the parent's frame, the body's pos and quat, the joint's pos, the rotation, and the
    joint's pos undone for the children. Joint ranges come from the model; velocity limits (MJCF has
    none) from :func:`build_kinematics`'s ``velocity_limit``.

    Raises:
        ModelError: file missing or malformed, unknown end frame (the valid names are listed), a body
            with more than one joint or a ball or free joint, a hinge without a range or with a ``ref``.
    """
    import mujoco
    import pytorch_kinematics.transforms as tf
    from pytorch_kinematics import frame as pkf

    path = resolve_path(mjcf)
    require(path.is_file(), ModelError, f"MJCF file not found: {str(mjcf)!r} (looked at {path})")
    try:
        spec = mujoco.MjSpec.from_file(str(path))
        _without_meshes(spec)
        model = spec.compile()
    except Exception as exc:  # MuJoCo raises ValueError with its parser's message
        raise ModelError(f"malformed MJCF {str(path)!r}: {str(exc).strip().splitlines()[0]}") from None

    def transform(pos, quat=None) -> tf.Transform3d:
        pos = torch.as_tensor(pos, dtype=torch.float64).reshape(1, 3)
        rot = None if quat is None else torch.as_tensor(quat, dtype=torch.float64).reshape(1, 4)
        return tf.Transform3d(pos=pos, rot=rot, dtype=torch.float64)

    def children(parent: int, undo) -> list:
        """The frames below body ``parent``; ``undo``: the parent's joint pos, undone (None: none)."""
        found = []
        for body in range(1, model.nbody):
            if model.body_parentid[body] != parent:
                continue
            name = model.body(body).name or f"body{body}"
            count = int(model.body_jntnum[body])
            require(count <= 1, ModelError, f"MJCF {path.name}: body {name!r} has {count} joints; a serial arm has at most one per body")
            offset = transform(model.body_pos[body], model.body_quat[body])
            if undo is not None:
                offset = undo.compose(offset)
            joint, moved = pkf.Joint(f"{name}_fixed", dtype=torch.float64), None
            if count:
                j = int(model.body_jntadr[body])
                jname = model.joint(j).name or f"joint{j}"
                kind = int(model.jnt_type[j])
                require(
                    kind in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)),
                    ModelError,
                    f"MJCF {path.name}: joint {jname!r} is a {mujoco.mjtJoint(kind).name}; a serial arm has hinge joints",
                )
                require(
                    bool(model.jnt_limited[j]),
                    ModelError,
                    f'MJCF {path.name}: joint {jname!r} has no range; the controller needs joint limits (give it range="lower upper")',
                )
                require(
                    float(model.qpos0[model.jnt_qposadr[j]]) == 0.0,
                    ModelError,
                    f"MJCF {path.name}: joint {jname!r} has ref={float(model.qpos0[model.jnt_qposadr[j]])!r}; only ref=0 is supported",
                )
                kind_name = "revolute" if kind == int(mujoco.mjtJoint.mjJNT_HINGE) else "prismatic"
                low, high = (float(v) for v in model.jnt_range[j])
                joint = pkf.Joint(
                    jname,
                    offset=transform(model.jnt_pos[j]),
                    joint_type=kind_name,
                    axis=tuple(float(v) for v in model.jnt_axis[j]),
                    dtype=torch.float64,
                    limits=(low, high),
                    velocity_limits=(-math.inf, math.inf),
                )
                if bool((model.jnt_pos[j] != 0).any()):
                    moved = transform(-model.jnt_pos[j])
            node = pkf.Frame(name=name, link=pkf.Link(name, offset=offset), joint=joint)
            sites = []
            for site in range(model.nsite):
                if model.site_bodyid[site] == body:
                    site_name = model.site(site).name or f"site{site}"
                    site_offset = transform(model.site_pos[site], model.site_quat[site])
                    if moved is not None:
                        site_offset = moved.compose(site_offset)
                    sites.append(
                        pkf.Frame(name=site_name, link=pkf.Link(site_name, offset=site_offset), joint=pkf.Joint(f"{site_name}_fixed"))
                    )
            node.children = children(body, moved) + sites
            found.append(node)
        return found

    root = pkf.Frame(name="world", link=pkf.Link("world"), joint=pkf.Joint("world_fixed"))
    root.children = children(0, None) + [
        pkf.Frame(name=model.site(s).name, link=pkf.Link(model.site(s).name, offset=transform(model.site_pos[s], model.site_quat[s])))
        for s in range(model.nsite)
        if model.site_bodyid[s] == 0 and model.site(s).name
    ]
    tree = pk.Chain(root, dtype=torch.float64)
    names = tree.get_frame_names(exclude_fixed=False)
    if end_frame is None:
        end_frame = model.body(model.nbody - 1).name
    require(
        end_frame in names, ModelError, f"end link {end_frame!r} is neither a body nor a site of {path.name}; it has: {', '.join(names)}"
    )
    chain = pk.SerialChain(tree, end_frame, dtype=torch.float64)
    require(
        len(chain.get_joint_parameter_names()) > 0, ModelError, f"the chain of {path.name} ending at {end_frame!r} has no movable joint"
    )
    return chain


def _frame_matrix(transform) -> torch.Tensor:
    if transform is None:
        return torch.eye(4, dtype=torch.float64)
    return transform.get_matrix().reshape(4, 4).to(torch.float64)


def _sparse(vector: torch.Tensor, tol: float = 1e-12) -> list[tuple[int, float]]:
    return [(i, float(v)) for i, v in enumerate(vector.tolist()) if abs(v) > tol]


def _add_columns(point: torch.Tensor, cols: list[torch.Tensor], terms: list[tuple[int, float]]) -> torch.Tensor:
    """point + R t for R given by its columns (3, B) each and t by its sparse (column, value) terms."""
    for axis, value in terms:
        point = point + cols[axis] * value
    return point


def _signed_permutation(matrix: torch.Tensor, tol: float = 1e-9):
    """(perm, signs) if ``matrix`` is a signed permutation, column k being signs[k]·e_{perm[k]}, else None.

    Then R @ matrix has columns signs[k]·R[:, perm[k]]: a product that needs no arithmetic."""
    perm, signs = [], []
    for k in range(3):
        column = matrix[:, k]
        i = int(column.abs().argmax())
        if abs(abs(float(column[i])) - 1.0) > tol or float(column.abs().sum()) - 1.0 > tol:
            return None
        perm.append(i)
        signs.append(1.0 if float(column[i]) > 0 else -1.0)
    return perm, signs


def _structure(rotations, axes, translations):
    """Per-joint recipes for :meth:`Kinematics._structured_chain`, or None if the arm is not axis-aligned.

    Joint j's recipe is (perm, signs, a, b, flip, trans): R O_j = signed column permutation of R;
    rotation about ±e_axis turns columns a and b (flip for a negative axis); trans its sparse origin.
    """
    recipes = []
    for rot, axis, trans in zip(rotations, axes, translations, strict=True):
        sp = _signed_permutation(rot)
        i = int(axis.abs().argmax())
        if sp is None or abs(abs(float(axis[i])) - 1.0) > 1e-9:
            return None
        a, b = {0: (1, 2), 1: (2, 0), 2: (0, 1)}[i]  # right-handed: rotation about e_i turns (a, b)
        recipes.append((sp[0], sp[1], a, b, float(axis[i]) < 0, _sparse(trans)))
    return recipes


class Kinematics(nn.Module):
    """Batched FK of a serial arm plus a straight tool of length ``tool_length`` along ``tool_axis``.

    Joint limits, velocity limits and the tool offset are buffers, so ``.to(dtype/device)`` and
    ``.double()`` carry them, and the pk chain (not an nn.Module) is moved along with them.

    Args:
        chain: a pk ``SerialChain`` (see :func:`load_serial_chain`); it is copied, never shared.
        tool_length: tool length L beyond the flange [m], > 0.
        tool_axis: tool direction in the flange frame (normalised), default +z.
        backend: ``"pk"`` or ``"fused"``.
    """

    def __init__(
        self,
        chain: pk.SerialChain,
        tool_length: float = 0.30,
        tool_axis: tuple[float, float, float] = (0.0, 0.0, 1.0),
        backend: str = "pk",
    ) -> None:
        super().__init__()
        require(
            math.isfinite(tool_length) and tool_length > 0,
            ModelError,
            f"tool_length must be a finite length > 0 m, got {tool_length!r}",
        )
        require(backend in BACKENDS, ModelError, f"kinematics backend must be one of {BACKENDS}, got {backend!r}")
        axis = torch.tensor(tool_axis, dtype=torch.float64)
        require(
            axis.shape == (3,) and bool(torch.isfinite(axis).all()) and float(axis.norm()) > 0,
            ModelError,
            f"tool_axis must be a non-zero 3-vector, got {tool_axis!r}",
        )
        self.backend = backend
        self.tool_length = float(tool_length)
        self._chain = copy.deepcopy(chain).to(dtype=torch.float64)
        self.joint_names: list[str] = list(self._chain.get_joint_parameter_names())
        low, high = self._chain.get_joint_limits()
        vel_low, vel_high = self._chain.get_joint_velocity_limits()
        self.register_buffer("lower", torch.tensor(low, dtype=torch.float64))
        self.register_buffer("upper", torch.tensor(high, dtype=torch.float64))
        self.register_buffer("velocity_limit", torch.tensor(vel_high, dtype=torch.float64).abs())
        self.register_buffer("tool_offset", axis / axis.norm() * tool_length)

        frames = self._chain._serial_frames
        names = [f.name for f in frames]
        # Frame indices of pk's (num_frames, B, 4, 4) output: the movable joints and the end link.
        self._joint_frames = [self._chain.frame_to_idx[f.name] for f in frames if f.joint.joint_type != "fixed"]
        self._end_frame = self._chain.frame_to_idx[names[-1]]
        require(
            all(f.joint.joint_type == "revolute" for f in frames if f.joint.joint_type != "fixed"),
            ModelError,
            "only revolute joints are supported; found "
            + ", ".join(f"{f.joint.name}:{f.joint.joint_type}" for f in frames if f.joint.joint_type not in ("fixed", "revolute")),
        )
        # each joint's axis in its own frame, for the geometric Jacobian (a rotation leaves its own axis alone)
        axes = torch.stack([f.joint.axis.to(torch.float64).reshape(3) for f in frames if f.joint.joint_type != "fixed"])
        self.register_buffer("_joint_axes", axes / axes.norm(dim=-1, keepdim=True))
        self._build_fused(frames)

    # -- the fused backend's tables, read from the pk chain -------------------------------------
    def _build_fused(self, frames) -> None:
        """Fold every fixed transform into the next movable joint: T = O_1 R_1 O_2 R_2 ... O_m R_m O_end.

        O_j is the fixed transform before joint j (pk's link offset and joint offset of every frame up to
        and including joint j's frame), R_j the rotation about joint j's axis, O_end the fixed remainder
        up to the end link. pk's serial root offset is reset to identity, as pk itself does. With
        Rodrigues' formula R_j = I + sin θ K_j + (1 − cos θ) K_j², the rotation part of O_j R_j is
        O_j + sin θ (O_j K_j) + (1 − cos θ)(O_j K_j²), so the tables hold O_j, O_j K_j and O_j K_j².
        """
        rotations, translations, axes = [], [], []
        pending = torch.eye(4, dtype=torch.float64)
        for i, frame in enumerate(frames):
            if i > 0:
                pending = pending @ _frame_matrix(frame.link.offset) @ _frame_matrix(frame.joint.offset)
            if frame.joint.joint_type != "fixed":
                rotations.append(pending[:3, :3])
                translations.append(pending[:3, 3])
                axes.append(frame.joint.axis.to(torch.float64).reshape(3))
                pending = torch.eye(4, dtype=torch.float64)
        k = torch.stack(axes)
        k = k / k.norm(dim=-1, keepdim=True)
        skew = torch.zeros(len(axes), 3, 3, dtype=torch.float64)
        skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
        skew = skew - skew.transpose(1, 2)
        rot = torch.stack(rotations)
        self._structured = _structure(rotations, k, translations)
        self.register_buffer("_fused_rot", rot)  # (m, 3, 3) O_j
        self.register_buffer("_fused_rot_k", rot @ skew)  # (m, 3, 3) O_j K_j
        self.register_buffer("_fused_rot_k2", rot @ skew @ skew)  # (m, 3, 3) O_j K_j²
        self.register_buffer("_fused_trans", torch.stack(translations))  # (m, 3) origin of joint j in frame j−1
        self.register_buffer("_fused_end_rot", pending[:3, :3].clone())
        self.register_buffer("_fused_end_trans", pending[:3, 3].clone())
        # flange and tip offsets from the last joint frame, as sparse (column, value) terms
        tip_offset = pending[:3, 3] + pending[:3, :3] @ (self.tool_offset.to(torch.float64))
        self._structured_end = (_sparse(pending[:3, 3]), _sparse(tip_offset))

    @property
    def end_link(self) -> str:
        """The URDF link the chain ends at: the flange, where the tool starts."""
        return self._chain._serial_frames[-1].name

    @property
    def n_joints(self) -> int:
        """m, the number of revolute joints."""
        return len(self.joint_names)

    @property
    def chain(self) -> pk.SerialChain:
        """The pk chain, in this module's dtype and device (for Jacobians and other pk queries)."""
        return self._chain

    def _apply(self, fn, recurse=True):
        # nn.Module.to()/.double()/.cuda() reach buffers through _apply; the pk chain follows them.
        super()._apply(fn, recurse)
        self._chain.to(dtype=self.lower.dtype, device=self.lower.device)
        return self

    def check_joints(self, q: torch.Tensor) -> None:
        """Raise ShapeError unless ``q`` is a (B, m) tensor in this module's dtype and device."""
        # plain ifs: the hot path runs this every iteration, and the messages are built only on failure
        if not isinstance(q, torch.Tensor) or q.dim() != 2 or q.shape[-1] != self.n_joints:
            shape = tuple(q.shape) if isinstance(q, torch.Tensor) else type(q).__name__
            raise ShapeError(f"joint batch must have shape (B, {self.n_joints}), got {shape}")
        like = self.lower
        if q.dtype != like.dtype or q.device != like.device:
            raise ShapeError(f"joint batch is {q.dtype} on {q.device}, the model is {like.dtype} on {like.device}")

    def flange_transforms(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Joint origins (B, m, 3) and the flange's homogeneous transform (B, 4, 4)."""
        if self.backend == "fused":
            joints, rot, pos = self._fused_chain(q, keep_joints=True)
            rot, pos = rot.permute(2, 0, 1), pos.transpose(0, 1)
            flange = torch.zeros(q.shape[0], 4, 4, dtype=q.dtype, device=q.device)
            flange[:, :3, :3] = rot @ self._fused_end_rot
            flange[:, :3, 3] = pos + rot @ self._fused_end_trans
            flange[:, 3, 3] = 1.0
            return joints, flange
        frames = self._chain.forward_kinematics_tensor(q, analytical_grad=False)  # (F, B, 4, 4)
        joints = frames[self._joint_frames, :, :3, 3].transpose(0, 1)
        return joints, frames[self._end_frame]

    def _fused_chain(self, q: torch.Tensor, keep_joints: bool):
        """Last joint's rotation (B, 3, 3) and origin (B, 3), and all joint origins if asked.

        Works batch-last, (3, 3, B): a 3×3 product is then one elementwise multiply and a sum over B
        lanes, which beats batched 3×3 matmul kernels at every batch size measured.
        """
        qt = q.transpose(0, 1)[:, None, None, :]  # (m, 1, 1, B)
        local = (
            self._fused_rot[..., None] + torch.sin(qt) * self._fused_rot_k[..., None] + (1 - torch.cos(qt)) * self._fused_rot_k2[..., None]
        )  # (m, 3, 3, B) rotation part of O_j R_j
        trans = self._fused_trans[..., None, None]  # (m, 3, 1, 1)
        rot = local[0]
        pos = self._fused_trans[0][:, None].expand(3, q.shape[0])
        joints = [pos]
        for j in range(1, q.shape[1]):
            pos = pos + (rot * trans[j, :, 0][None, :, :]).sum(1)
            rot = (rot[:, :, None, :] * local[j][None, :, :, :]).sum(1)
            if keep_joints:
                joints.append(pos)
        joints = torch.stack(joints, dim=0).permute(2, 0, 1) if keep_joints else None
        return joints, rot, pos  # (B, m, 3) or None, (3, 3, B), (3, B)

    def _structured_chain(self, q: torch.Tensor, joints: list | None = None):
        """The fused chain for axis-aligned arms: rotation (3, 3, B) as columns, origin (3, B).

        Each joint's fixed rotation is a signed column permutation, its motion a rotation of two
        columns (c·a + s·b, c·b − s·a), and its translation touches only its non-zero components, so
        no 3×3 product is formed. ``_structure`` decides at build time whether the arm qualifies.
        Given a list ``joints``, it appends each joint's origin (3, B) to it.
        """
        qt = q.transpose(0, 1)
        sin, cos = torch.sin(qt), torch.cos(qt)  # (m, B)
        eye = torch.eye(3, dtype=q.dtype, device=q.device)
        cols = [eye[:, i, None].expand(3, q.shape[0]) for i in range(3)]  # the base frame's columns
        pos = torch.zeros(3, q.shape[0], dtype=q.dtype, device=q.device)
        for j, (perm, signs, a, b, flip, trans) in enumerate(self._structured):
            pos = _add_columns(pos, cols, trans)  # origin of joint j: pos += R t_j
            if joints is not None:
                joints.append(pos)
            cols = [cols[p] if sg > 0 else -cols[p] for p, sg in zip(perm, signs, strict=True)]  # R O_j
            s_j = -sin[j] if flip else sin[j]
            ca, cb = cols[a], cols[b]
            cols[a], cols[b] = ca * cos[j] + cb * s_j, cb * cos[j] - ca * s_j  # R Rot_axis(θ)
        return cols, pos

    def link_points(self, q: torch.Tensor) -> torch.Tensor:
        """The arm as a polyline (B, m + 2, 3): joint origins P_1..P_m, then the flange, then the tip."""
        if self.backend == "fused" and self._structured is not None:
            points: list[torch.Tensor] = []
            cols, pos = self._structured_chain(q, points)
            points += [_add_columns(pos, cols, terms) for terms in self._structured_end]
            return torch.stack(points).permute(2, 0, 1)  # (m + 2, 3, B) → (B, m + 2, 3)
        pose = self(q)
        return torch.cat([pose.joints, pose.flange.unsqueeze(1), pose.tip.unsqueeze(1)], dim=1)

    def tool_points(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Flange and tip (B, 3) each: the two points the objective needs, with the least work."""
        if self.backend == "fused":
            return self.fused_tool_points(q)
        frames = self._chain.forward_kinematics_tensor(q, analytical_grad=False)[self._end_frame]
        flange = frames[:, :3, 3]
        return flange, flange + frames[:, :3, :3] @ self.tool_offset

    def fused_tool_points(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`tool_points` on the fused product whatever the backend: the same points to rounding (a few
        1e-16 m) at a fraction of pk's cost, for the checks around a controller (the measured arm, the
        command) that need not repeat its FK's last bits."""
        if self._structured is not None:
            cols, pos = self._structured_chain(q)
            # both offsets are taken from the last joint's origin
            flange, tip = (_add_columns(pos, cols, terms) for terms in self._structured_end)
            return flange.transpose(0, 1), tip.transpose(0, 1)
        _, rot, pos = self._fused_chain(q, keep_joints=False)
        ends = torch.stack([self._fused_end_trans, self._fused_end_trans + self._fused_end_rot @ self.tool_offset], dim=1)
        points = pos[:, None, :] + (rot[:, :, None, :] * ends[None, :, :, None]).sum(1)  # (3, 2, B)
        return points[:, 0].transpose(0, 1), points[:, 1].transpose(0, 1)

    def joint_axes(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Each joint's origin and unit axis in the base frame (B, m, 3) each, the flange (B, 3) and the tool
        vector tip − flange (B, 3), from pk's frames."""
        frames = self._chain.forward_kinematics_tensor(q, analytical_grad=False)  # (F, B, 4, 4)
        joint_frames = frames[self._joint_frames]
        origins = joint_frames[..., :3, 3].transpose(0, 1)
        axes = (joint_frames[..., :3, :3] @ self._joint_axes[:, None, :, None]).squeeze(-1).transpose(0, 1)
        end = frames[self._end_frame]
        return origins, axes, end[:, :3, 3], end[:, :3, :3] @ self.tool_offset

    def point_jacobians(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The polyline of :meth:`link_points` (B, n, 3), n = m + 2, and each point's position Jacobian
        (B, n, 3, m), from pk's frames: a revolute joint j turns every point P downstream of it about its
        axis a_j through its origin O_j, ∂P/∂θ_j = a_j × (P − O_j) (the geometric Jacobian); joint origin
        P_i moves with the joints before it only."""
        origins, axes, flange, tool = self.joint_axes(q)
        tip = flange + tool
        points = torch.cat([origins, flange.unsqueeze(1), tip.unsqueeze(1)], dim=1)  # (B, n, 3)
        lever = points[:, :, None, :] - origins[:, None, :, :]  # (B, n, m, 3): P − O_j
        jac = torch.linalg.cross(axes[:, None, :, :].expand_as(lever), lever, dim=-1)  # (B, n, m, 3)
        m = q.shape[1]
        downstream = torch.ones(points.shape[1], m, dtype=torch.bool, device=q.device).tril(-1)  # P_i: joints j < i
        downstream[m:] = True  # flange and tip: every joint
        return points, (jac * downstream[None, :, :, None]).transpose(-1, -2)

    def forward(self, q: torch.Tensor) -> ArmPose:
        """FK of a joint batch ``q`` (B, m) → :class:`ArmPose` of (B, m, 3), (B, 3), (B, 3)."""
        joints, flange = self.flange_transforms(q)
        tip = flange[:, :3, 3] + flange[:, :3, :3] @ self.tool_offset
        return ArmPose(joints=joints, flange=flange[:, :3, 3], tip=tip)

    def clamp(self, q: torch.Tensor) -> torch.Tensor:
        """Clamp each joint to [lower, upper] (the limit part of P_Ω, eq. 19)."""
        return torch.maximum(torch.minimum(q, self.upper), self.lower)

    def within_limits(self, q: torch.Tensor) -> torch.Tensor:
        """(B,) True where every joint of q lies in its limits."""
        return ((q >= self.lower) & (q <= self.upper)).all(dim=-1)

    def extra_repr(self) -> str:
        """The module's one-line summary (joints, tool length, backend)."""
        return f"joints={self.n_joints}, tool_length={self.tool_length}, backend={self.backend!r}"


def build_kinematics(
    urdf: str | Path,
    end_link: str | None = None,
    tool_length: float = 0.30,
    tool_axis: tuple[float, float, float] = (0.0, 0.0, 1.0),
    backend: str = "pk",
    dtype: torch.dtype = torch.float64,
    device: str | torch.device = "cpu",
    velocity_limit=None,
) -> Kinematics:
    """Load ``urdf`` (or an MJCF, ``.xml``) and return a :class:`Kinematics` in ``dtype`` on ``device``.

    ``velocity_limit`` (m values [rad/s]) replaces the model's joint velocity limits; an MJCF has none,
    so without it its arm has none (infinite: no velocity clamp)."""
    chain = load_serial_chain(urdf, end_link)
    kinematics = Kinematics(chain, tool_length=tool_length, tool_axis=tool_axis, backend=backend)
    if velocity_limit is not None:
        values = torch.as_tensor([float(v) for v in velocity_limit], dtype=torch.float64)
        require(
            values.shape == kinematics.velocity_limit.shape and bool(torch.isfinite(values).all()) and bool((values > 0).all()),
            ModelError,
            f"robot.velocity_limit must be {kinematics.n_joints} finite speeds > 0 rad/s (one per joint), got {[float(v) for v in velocity_limit]}",
        )
        kinematics.velocity_limit.copy_(values)
    return kinematics.to(dtype=dtype, device=device)
