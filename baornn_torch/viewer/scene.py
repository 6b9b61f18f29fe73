"""The replay as a viser scene: each shown arm (a trial of a run, or a job of a multirun) posed frame by
frame from a :class:`~baornn_torch.viewer.replay.Replay`, with its tool, the incision, the reference path,
the tip's trail, keep-out zones and, with a physics plant, the commanded arm as a translucent ghost.

:func:`write_html` records the frames into one standalone page (viser's scene serialiser and its
playback bar: time slider and play/pause); :func:`serve` shows them live with GUI controls.
"""

from __future__ import annotations

import contextlib
import io
import math
import time
from pathlib import Path
from typing import NamedTuple

import numpy as np

from .replay import Replay, frame_along, stick_visual

ARM_COLOR = (235, 110, 20)  # one colour for every arm, so a picture of the replay can be checked for it
GHOST_COLOR = (90, 140, 255)
TOOL_COLOR = (70, 70, 70)
PATH_COLOR = (30, 160, 60)
TRAIL_COLOR = (200, 30, 160)
INCISION_COLOR = (220, 40, 40)
#: side-by-side arms are this far apart along y [m]
SPACING = 1.0
TRAIL_SEGMENTS = 300
#: the initial camera, from the look-at point (scaled up to fit side-by-side arms) [m]; fov: viser's default
CAMERA_OFFSET = np.array([1.05, -1.0, 0.35])


class Arm(NamedTuple):
    """One arm in the scene: trial ``column`` of ``replay``, drawn ``offset`` away from where it ran."""

    replay: Replay
    column: int
    offset: np.ndarray  # (3,)
    label: str


def arms_side_by_side(replays: list[tuple[Replay, str]]) -> list[Arm]:
    """Every trial of every replay, spaced along y."""
    arms = []
    for replay, name in replays:
        for column, trial in enumerate(replay.trials):
            arms.append(Arm(replay, column, np.array([0.0, SPACING * len(arms), 0.0]), f"{name} trial {trial}"))
    return arms


def _wxyz(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (viser's own conversion)."""
    import viser.transforms

    return viser.transforms.SO3.from_matrix(rotation).wxyz


def cylinder_mesh(radius: float, length: float, segments: int = 24) -> tuple[np.ndarray, np.ndarray]:
    """A closed cylinder along z, centred at the origin: (vertices (V, 3), faces (F, 3))."""
    angle = np.linspace(0, 2 * math.pi, segments, endpoint=False)
    ring = np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=1)
    bottom = np.column_stack([ring, np.full(segments, -length / 2)])
    top = np.column_stack([ring, np.full(segments, length / 2)])
    vertices = np.vstack([bottom, top, [[0, 0, -length / 2], [0, 0, length / 2]]])
    faces = []
    for i in range(segments):
        j = (i + 1) % segments
        faces += [
            [i, j, segments + j],
            [i, segments + j, segments + i],  # side
            [2 * segments, j, i],
            [2 * segments + 1, segments + i, segments + j],
        ]  # caps
    return vertices.astype(np.float32), np.asarray(faces, dtype=np.uint32)


def _add_visual(scene, name: str, visual, color, opacity) -> None:
    pose = dict(wxyz=_wxyz(visual.origin[:3, :3]), position=visual.origin[:3, 3])
    if visual.kind == "cylinder":
        vertices, faces = cylinder_mesh(*visual.size)
        scene.add_mesh_simple(name, vertices, faces, color=color, opacity=opacity, **pose)
    elif visual.kind == "box":
        scene.add_box(name, color=color, dimensions=visual.size, opacity=opacity, **pose)
    elif visual.kind == "sphere":
        scene.add_icosphere(name, radius=visual.size[0], color=color, opacity=opacity, **pose)
    elif visual.kind == "mesh":
        import trimesh  # viser's own dependency

        mesh = trimesh.load(visual.mesh, force="mesh")
        scene.add_mesh_simple(
            name,
            np.asarray(mesh.vertices, dtype=np.float32) * np.asarray(visual.size, dtype=np.float32),
            np.asarray(mesh.faces, dtype=np.uint32),
            color=color,
            opacity=opacity,
            **pose,
        )


class ReplayScene:
    """The scene nodes of ``arms``; :meth:`show` poses them at frame ``k``."""

    def __init__(self, server, arms: list[Arm]) -> None:
        self.server, self.arms = server, arms
        scene = server.scene
        scene.set_up_direction("+z")
        scene.add_grid("/ground", width=2.0, height=2.0 + SPACING * (len(arms) - 1), position=(0.3, SPACING * (len(arms) - 1) / 2, 0.0))
        self.links, self.ghosts, self.labels, self.discs = [], [], [], []
        for a, arm in enumerate(arms):
            replay, root = arm.replay, f"/arm{a}"
            self.discs.append(self._static(scene, root, arm))
            self.links.append(self._arm(scene, f"{root}/arm", replay, ARM_COLOR, None))
            self.ghosts.append(None if replay.ghost_poses is None else self._arm(scene, f"{root}/commanded", replay, GHOST_COLOR, 0.35))
            self.labels.append(scene.add_label(f"{root}/readout", "", position=replay.rcm_point + arm.offset + np.array([0.0, 0.0, 0.30])))
        self.frame = -1

    @staticmethod
    def _static(scene, root: str, arm: Arm):
        """The scene around one arm → the incision disc's handle (it moves with the port)."""
        replay, offset = arm.replay, arm.offset
        # the incision: a thin disc of the incision radius, normal to the body surface
        vertices, faces = cylinder_mesh(replay.incision_radius, 0.002, 48)
        disc = scene.add_mesh_simple(
            f"{root}/incision",
            vertices,
            faces,
            color=INCISION_COLOR,
            opacity=0.8,
            wxyz=_wxyz(frame_along(replay.surface_normal)),
            position=replay.rcm_path[0, arm.column] + offset,
        )
        path = replay.reference_path + offset
        scene.add_line_segments(f"{root}/reference", np.stack([path[:-1], path[1:]], axis=1), PATH_COLOR, thickness=0.002)
        for z, zone in enumerate(replay.keep_out):
            if zone.get("kind") == "sphere":
                scene.add_icosphere(
                    f"{root}/keep_out_{z}",
                    radius=zone["radius"],
                    color=(200, 0, 0),
                    opacity=0.25,
                    position=np.asarray(zone["center"]) + offset,
                )
            elif zone.get("kind") == "halfspace":
                scene.add_box(
                    f"{root}/keep_out_{z}",
                    dimensions=(0.6, 0.6, 0.001),
                    color=(200, 0, 0),
                    opacity=0.15,
                    wxyz=_wxyz(frame_along(zone["normal"])),
                    position=np.asarray(zone["point"]) + offset,
                )
            elif zone.get("kind") == "capsule":
                start, end = np.asarray(zone["start"], dtype=float), np.asarray(zone["end"], dtype=float)
                _add_visual(
                    scene, f"{root}/keep_out_{z}", stick_visual(start + offset, end + offset, float(zone["radius"])), (200, 0, 0), 0.25
                )
                for e, point in enumerate((start, end)):
                    scene.add_icosphere(
                        f"{root}/keep_out_{z}_end{e}",
                        radius=float(zone["radius"]),
                        color=(200, 0, 0),
                        opacity=0.25,
                        position=point + offset,
                    )
        return disc

    def _arm(self, scene, root: str, replay: Replay, color, opacity) -> list:
        handles = []
        for name in replay.link_names:
            frame = scene.add_frame(f"{root}/{name}", show_axes=False)
            for v, visual in enumerate(replay.visuals.get(name, [])):
                _add_visual(scene, f"{root}/{name}/visual_{v}", visual, color, opacity)
            if name == replay.end_link:  # the tool, flange to tip along its axis
                tool = stick_visual(np.zeros(3), replay.tool_axis / np.linalg.norm(replay.tool_axis) * replay.tool_length, 0.004)
                _add_visual(scene, f"{root}/{name}/tool", tool, TOOL_COLOR, opacity)
            handles.append(frame)
        return handles

    def show(self, k: int) -> None:
        """Pose every arm at frame ``k`` and refresh its trail and readout."""
        for a, arm in enumerate(self.arms):
            replay, column = arm.replay, arm.column
            for handles, poses in ((self.links[a], replay.link_poses), (self.ghosts[a], replay.ghost_poses)):
                if handles is None:
                    continue
                for handle, pose in zip(handles, poses[k, column], strict=True):
                    handle.wxyz = _wxyz(pose[:3, :3])
                    handle.position = pose[:3, 3] + arm.offset
            self.discs[a].position = replay.rcm_path[k, column] + arm.offset
            step = int(replay.steps[k])
            trail = replay.tip_path[: step + 1, column]
            trail = trail[:: max(1, len(trail) // TRAIL_SEGMENTS)]
            if len(trail) >= 2:
                self.server.scene.add_line_segments(
                    f"/arm{a}/trail", np.stack([trail[:-1], trail[1:]], axis=1) + arm.offset, TRAIL_COLOR, thickness=0.002
                )
            self.labels[a].text = readout(arm, k)
        self.frame = k


def readout(arm: Arm, k: int) -> str:
    """The frame's figures against the incision radius; a safety event is flagged."""
    r, c = arm.replay, arm.column
    flag = "  ⚠ safety event" if bool(r.events[k, c]) else ""
    return (
        f"{arm.label} · step {int(r.steps[k])}: tracking {r.tracking_mm[k, c]:.3f} mm · d⊥ {r.d_perp_mm[k, c]:.3f} mm "
        f"(radius {r.incision_radius * 1e3:g} mm) · κ {r.kappa[k, c]:.3f}{flag}"
    )


def _camera(server, arms: list[Arm]) -> None:
    """Look at the incisions from the front-right, far enough to see every arm whole."""
    position, look_at = camera_pose(arms)
    server.initial_camera.look_at = look_at
    server.initial_camera.up = (0.0, 0.0, 1.0)
    server.initial_camera.position = position


def _frame_seconds(arm: Arm, k: int) -> float:
    r = arm.replay
    return float(r.steps[k + 1] - r.steps[k]) * r.dt if k + 1 < len(r.steps) else r.dt


def camera_pose(arms: list[Arm]) -> tuple[np.ndarray, np.ndarray]:
    """(position, look-at) of the initial camera (up is +z), for tests that project the scene."""
    centres = np.stack([arm.replay.rcm_point + arm.offset for arm in arms])
    look_at = np.array([centres[:, 0].mean() * 0.6, centres[:, 1].mean(), 0.45])
    span = 1.0 + SPACING * (len(arms) - 1)
    return look_at + CAMERA_OFFSET * max(1.0, span / 1.2), look_at


def write_html(arms: list[Arm], out: str | Path) -> Path:
    """Record every frame of ``arms`` into one standalone HTML page at ``out``; it plays offline."""
    import viser

    with contextlib.redirect_stdout(io.StringIO()):  # viser's banner: no server is offered here
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        _camera(server, arms)
        scene = ReplayScene(server, arms)
        scene.show(0)
        serializer = server.get_scene_serializer()
        frames = len(arms[0].replay.steps)
        for k in range(1, frames):
            serializer.insert_sleep(_frame_seconds(arms[0], k - 1))
            scene.show(k)
        serializer.insert_sleep(_frame_seconds(arms[0], frames - 1))
        html = serializer.as_html()
    finally:
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(html)
    return out


def _timeline(gui, arms: list[Arm]) -> None:
    """The run's timeline: each arm's d⊥ over its control steps against the incision radius, and a
    0/1 trace of the frames with a safety event (on its own scale)."""
    steps = arms[0].replay.steps.astype(float)
    data, series = [steps], [{"label": "control step"}]
    palette = ("#1f77b4", "#2ca02c", "#9467bd", "#8c564b", "#17becf")
    for a, arm in enumerate(arms):
        data.append(arm.replay.d_perp_mm[:, arm.column].astype(float))
        series.append({"label": f"{arm.label} d⊥ mm", "stroke": palette[a % len(palette)], "width": 1.5, "scale": "mm"})
    data.append(np.full_like(steps, arms[0].replay.incision_radius * 1e3))
    series.append({"label": "incision radius", "stroke": "#d62728", "dash": [6, 4], "width": 1, "scale": "mm"})
    events = np.stack([arm.replay.events[:, arm.column] for arm in arms]).any(0)
    data.append(events.astype(float))
    series.append({"label": "safety event", "stroke": "#ff7f0e", "fill": "rgba(255,127,14,0.25)", "width": 1, "scale": "event"})
    gui.add_uplot(
        tuple(data),
        tuple(series),
        title="timeline: d⊥ over the run",
        aspect=1.6,
        scales={"x": {"time": False}, "mm": {"auto": True}, "event": {"range": [0.0, 4.0]}},
        axes=({"label": "control step"}, {"scale": "mm", "label": "mm"}),
    )


def serve(arms: list[Arm], port: int = 8080) -> None:
    """Serve the replay live until Ctrl-C: a step slider, play/pause and speed, an arm selector, per-frame
    readouts, the safety events of the run (each a button that jumps there) and a timeline of d⊥ against
    the incision radius with those events marked."""
    import viser

    server = viser.ViserServer(port=port)
    _camera(server, arms)
    scene = ReplayScene(server, arms)
    frames = len(arms[0].replay.steps)
    gui = server.gui
    slider = gui.add_slider("frame", min=0, max=max(frames - 1, 1), step=1, initial_value=0)
    playing = gui.add_checkbox("play", initial_value=False)
    speed = gui.add_number("speed ×", initial_value=1.0, min=0.05, max=50.0, step=0.05)
    choice = gui.add_dropdown("arm", ["all"] + [arm.label for arm in arms], initial_value="all")
    text = gui.add_markdown("")

    @choice.on_update
    def _(_event) -> None:
        for a, arm in enumerate(arms):
            visible = choice.value in ("all", arm.label)
            for handle in scene.links[a] + (scene.ghosts[a] or []):
                handle.visible = visible
            scene.labels[a].visible = visible

    with gui.add_folder("safety events"):
        for arm in arms:
            hits = np.flatnonzero(arm.replay.events[:, arm.column])
            if not len(hits):
                gui.add_markdown(f"{arm.label}: none")
                continue
            # one button per stretch of consecutive event frames, at its first frame
            starts = hits[np.r_[True, np.diff(hits) > 1]][:20]
            for k in starts:
                button = gui.add_button(f"{arm.label}: step {int(arm.replay.steps[k])}")

                @button.on_click
                def _(_event, k=int(k)) -> None:
                    playing.value = False
                    slider.value = k

    _timeline(gui, arms)

    @slider.on_update
    def _(_event) -> None:
        scene.show(int(slider.value))
        text.content = "  \n".join(readout(arm, int(slider.value)) for arm in arms)

    scene.show(0)
    text.content = "  \n".join(readout(arm, 0) for arm in arms)
    print(f"baornn-view: serving on http://localhost:{server.get_port()} (Ctrl-C to stop)")
    try:
        while True:
            if playing.value:
                k = (int(slider.value) + 1) % frames
                slider.value = k
                time.sleep(_frame_seconds(arms[0], k) / float(speed.value))
            else:
                time.sleep(0.05)
    except KeyboardInterrupt:
        server.stop()
