"""What a replay shows, computed from a run directory alone: the run's own config (its robot URDF, tool,
scene) and rollout.npz's joint angles, posed by the project's forward kinematics (pytorch-kinematics'
chain of that URDF). Nothing here imports viser, so the data can be checked on its own."""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from omegaconf import OmegaConf

from ..errors import BAORNNError, require
from ..kinematics import build_kinematics, mesh_file, resolve_path


class ViewerError(BAORNNError, ValueError):
    """A run directory cannot be replayed (not a run, no rollout, bad frame count)."""


class Visual(NamedTuple):
    """One URDF <visual> of a link, in the link's frame."""

    kind: str  # cylinder | box | sphere | mesh
    size: tuple[float, ...]  # cylinder (radius, length) along local z; box (x, y, z); sphere (radius,); mesh scale (x, y, z)
    origin: np.ndarray  # (4, 4) in the link frame
    mesh: Path | None = None  # the mesh file (mesh visuals)


class Run(NamedTuple):
    """A loaded run directory: its path, config, rollout arrays and metrics."""

    path: Path
    cfg: object  # the run's OmegaConf config, as saved at its start
    arrays: dict
    metrics: dict


class Replay(NamedTuple):
    """Per-frame data of one run's trials, all in the base frame [m]; F frames, B trials, L links."""

    steps: np.ndarray  # (F,) control step of each frame
    trials: list[int]  # which trials of the run (columns of B)
    link_names: list[str]
    link_poses: np.ndarray  # (F, B, L, 4, 4): each link's frame by the project's FK of rollout θ
    ghost_poses: np.ndarray | None  # (F, B, L, 4, 4): the commanded arm with a physics plant, else None
    visuals: dict  # link name → [Visual]: the URDF's primitives, or a stick to the next joint where it has none
    tip: np.ndarray  # (F, B, 3)
    flange: np.ndarray  # (F, B, 3)
    reference: np.ndarray  # (F, B, 3)
    tracking_mm: np.ndarray  # (F, B)
    d_perp_mm: np.ndarray  # (F, B)
    kappa: np.ndarray  # (F, B)
    events: np.ndarray  # (F, B) bool: the incision left (d⊥ > radius) or a joint within the safety margin of a limit
    reference_path: np.ndarray  # (T, 3): the whole path of the first trial
    tip_path: np.ndarray  # (T, B, 3): the tip at every step (the trail)
    rcm_point: np.ndarray  # (3,) the port at rest (P_rcm(0))
    rcm_path: np.ndarray  # (F, B, 3) the port at each frame (it moves with scene.port_motion)
    incision_radius: float
    surface_normal: np.ndarray  # (3,) the body surface's outward normal at the incision (a half-space zone's, else +z)
    keep_out: list  # the scene's keep-out zones, as dicts
    tool_length: float
    tool_axis: np.ndarray  # (3,) in the end link's frame
    end_link: str
    dt: float  # seconds per control step (the playback's clock)


def run_dirs(path: str | Path) -> list[Path]:
    """The run directories under ``path``: itself if it is a run, else its numbered jobs (a multirun)."""
    path = Path(path)
    require(path.is_dir(), ViewerError, f"{str(path)!r} is not a directory (give a baornn run or multirun directory)")
    if (path / "config.yaml").is_file():
        return [path]
    metrics = path / "metrics.json"
    if metrics.is_file() and json.loads(metrics.read_text()).get("refused"):
        raise ViewerError(
            f"{str(path)!r} is a run the pre-flight check refused (its metrics.json says why): nothing ran, nothing to replay"
        )
    jobs = sorted(
        (p for p in path.iterdir() if p.is_dir() and p.name.isdigit() and (p / "config.yaml").is_file()), key=lambda p: int(p.name)
    )
    require(bool(jobs), ViewerError, f"{str(path)!r} is not a baornn run directory: no config.yaml there (nor numbered multirun jobs)")
    return jobs


def load_run(path: str | Path) -> Run:
    """A run directory's config, rollout.npz and metrics.json."""
    path = Path(path)
    require((path / "config.yaml").is_file(), ViewerError, f"{str(path)!r} is not a baornn run directory: no config.yaml there")
    require(
        (path / "rollout.npz").is_file(),
        ViewerError,
        f"{str(path)!r} has no rollout.npz: the run was refused or failed before its first step, so there is nothing to replay",
    )
    cfg = OmegaConf.load(path / "config.yaml")
    with np.load(path / "rollout.npz") as data:
        arrays = {key: data[key] for key in data.files}
    metrics_file = path / "metrics.json"
    metrics = json.loads(metrics_file.read_text()) if metrics_file.is_file() else {}
    return Run(path, cfg, arrays, metrics)


def _rotation_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def urdf_visuals(urdf: str | Path) -> dict:
    """link name → [Visual] for the URDF's cylinder, box, sphere and (found) mesh visuals."""
    urdf = resolve_path(urdf)
    root = ET.fromstring(urdf.read_bytes())
    visuals = {}
    for link in root.findall("link"):
        found = []
        for visual in link.findall("visual"):
            origin = np.eye(4)
            element = visual.find("origin")
            if element is not None:
                origin[:3, 3] = [float(v) for v in element.get("xyz", "0 0 0").split()]
                origin[:3, :3] = _rotation_rpy(*(float(v) for v in element.get("rpy", "0 0 0").split()))
            geometry = visual.find("geometry")
            shape = None if geometry is None else next(iter(geometry), None)
            if shape is None:
                continue
            if shape.tag == "cylinder":
                found.append(Visual("cylinder", (float(shape.get("radius")), float(shape.get("length"))), origin))
            elif shape.tag == "box":
                found.append(Visual("box", tuple(float(v) for v in shape.get("size").split()), origin))
            elif shape.tag == "sphere":
                found.append(Visual("sphere", (float(shape.get("radius")),), origin))
            elif shape.tag == "mesh":
                path = mesh_file(shape.get("filename", ""), urdf)
                if path is not None:  # a mesh that cannot be found leaves the link to its stick
                    scale = tuple(float(v) for v in shape.get("scale", "1 1 1").split())
                    found.append(Visual("mesh", scale, origin, path))
        visuals[link.get("name")] = found
    return visuals


def frame_along(direction) -> np.ndarray:
    """A rotation (3, 3) whose z column is ``direction`` (normalised); x and y complete it."""
    z = np.asarray(direction, dtype=float)
    z = z / np.linalg.norm(z)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def stick_visual(start: np.ndarray, end: np.ndarray, radius: float) -> Visual:
    """A cylinder from ``start`` to ``end`` (link-frame points)."""
    length = float(np.linalg.norm(end - start))
    origin = np.eye(4)
    origin[:3, :3] = frame_along(end - start)
    origin[:3, 3] = (start + end) / 2
    return Visual("cylinder", (radius, length), origin)


def _frames(kinematics, theta: np.ndarray, names: list[str]) -> np.ndarray:
    """(N, L, 4, 4) link frames of joint batch ``theta`` (N, m) by the chain's FK."""
    q = torch.as_tensor(theta, dtype=kinematics.lower.dtype)
    frames = kinematics.chain.forward_kinematics(q, end_only=False)
    return np.stack([frames[name].get_matrix().detach().cpu().numpy() for name in names], axis=1)


def frame_steps(steps_done: int, frames: int | None) -> np.ndarray:
    """Indices of the frames a replay shows: every step, or ``frames`` of them evenly spread (ends included)."""
    if frames is not None:
        require(int(frames) == frames and frames >= 1, ViewerError, f"--frames must be an integer >= 1, got {frames!r}")
    if frames is None or frames >= steps_done:
        return np.arange(steps_done)
    return np.unique(np.round(np.linspace(0, steps_done - 1, int(frames))).astype(int))


def build_replay(run: Run, frames: int | None = None, trials: list[int] | None = None) -> Replay:
    """The replay of ``run``'s ``trials`` (default: all) at ``frames`` evenly spread steps (default: every step)."""
    cfg, arrays = run.cfg, run.arrays
    done = int(arrays["steps_done"])
    require(done >= 1, ViewerError, f"{str(run.path)!r}: the run stopped before its first step (steps_done = 0), nothing to replay")
    n_trials = arrays["theta"].shape[1]
    trials = list(range(n_trials)) if trials is None else list(trials)
    for t in trials:
        require(0 <= t < n_trials, ViewerError, f"trial {t} is not in this run: it has trials 0..{n_trials - 1}")
    model = cfg.robot.get("mjcf") or cfg.robot.urdf
    kinematics = build_kinematics(
        model,
        end_link=cfg.robot.end_link,
        tool_length=cfg.scene.tip_length,
        tool_axis=tuple(cfg.robot.tool_axis),
        dtype=torch.float64,
    )
    chain_names = [name for name in kinematics.chain.forward_kinematics(kinematics.lower[None], end_only=False)]
    steps = frame_steps(done, frames)
    theta = arrays["theta"][steps][:, trials]  # (F, B, m)
    f, b, m = theta.shape
    poses = _frames(kinematics, theta.reshape(f * b, m), chain_names).reshape(f, b, len(chain_names), 4, 4)
    ghost = None
    if "commanded" in arrays:
        commanded = arrays["commanded"][steps][:, trials]
        ghost = _frames(kinematics, commanded.reshape(f * b, m), chain_names).reshape(f, b, len(chain_names), 4, 4)

    # the URDF's primitives, and a stick to the next link's origin where a link has none
    visuals = {} if cfg.robot.get("mjcf") else urdf_visuals(cfg.robot.urdf)  # an MJCF arm is drawn as sticks
    zero = _frames(kinematics, np.zeros((1, m)), chain_names)[0]
    shown = {}
    for i, name in enumerate(chain_names):
        own = visuals.get(name, [])
        if not own and i + 1 < len(chain_names):
            local_next = np.linalg.solve(zero[i], np.append(zero[i + 1][:3, 3], 1.0))[:3]
            if np.linalg.norm(local_next) > 1e-6:
                own = [stick_visual(np.zeros(3), local_next, 0.035)]
        shown[name] = own

    scene = cfg.scene
    radius = float(scene.incision_radius)
    safety_margin = float(cfg.safety.limit_margin) if "safety" in cfg else 0.035
    lower, upper = kinematics.lower.numpy(), kinematics.upper.numpy()
    d_perp = arrays["d_perp"][steps][:, trials]
    near_limit = ((theta - lower < safety_margin) | (upper - theta < safety_margin)).any(-1)
    normal = np.array([0.0, 0.0, 1.0])
    zones = [dict(OmegaConf.to_container(zone, resolve=True)) for zone in (scene.get("keep_out") or [])]
    for zone in zones:
        if zone.get("kind") == "halfspace" and zone.get("normal") is not None:
            normal = np.asarray(zone["normal"], dtype=float) / np.linalg.norm(zone["normal"])
            break
    dt = cfg.get("dt") or 0.01
    return Replay(
        steps=steps,
        trials=trials,
        link_names=chain_names,
        link_poses=poses,
        ghost_poses=ghost,
        visuals=shown,
        tip=arrays["tip"][steps][:, trials],
        flange=arrays["flange"][steps][:, trials],
        reference=arrays["reference"][steps][:, trials],
        tracking_mm=arrays["tracking_error"][steps][:, trials] * 1e3,
        d_perp_mm=d_perp * 1e3,
        kappa=arrays["kappa"][steps][:, trials],
        events=(d_perp > radius) | near_limit,
        reference_path=arrays["reference"][:done, trials[0]],
        tip_path=arrays["tip"][:done][:, trials],
        rcm_point=np.asarray(scene.rcm_point, dtype=float),
        rcm_path=(
            arrays["rcm_point"][steps][:, trials]
            if "rcm_point" in arrays  # written before the port could move: it stood still
            else np.broadcast_to(np.asarray(scene.rcm_point, dtype=float), (len(steps), len(trials), 3)).copy()
        ),
        incision_radius=radius,
        surface_normal=normal,
        keep_out=zones,
        tool_length=float(scene.tip_length),
        tool_axis=np.asarray(cfg.robot.tool_axis, dtype=float),
        end_link=kinematics.end_link,
        dt=float(dt),
    )
