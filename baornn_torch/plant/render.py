"""Pictures of a physics run from MuJoCo's offscreen renderer: the arm, the tool, the incision disc, the
reference path and the tip's trail, at a few instants (``figures/``, TensorBoard) and as a short GIF.

Rendering needs an OpenGL context; headless machines use EGL (``MUJOCO_GL=egl``, set by
:mod:`baornn_torch` before MuJoCo is first imported, unless the environment chose another). Where none can be made, :func:`render_instants` returns None after one
warning line, and the run goes on.
"""

from __future__ import annotations

import warnings

import numpy as np

from .model import INCISION, ArmModel

PATH_RGBA = np.array([0.9, 0.1, 0.1, 1.0], dtype=np.float32)
TRAIL_RGBA = np.array([0.1, 0.7, 0.2, 1.0], dtype=np.float32)


def _renderer(model, height: int, width: int):
    import mujoco

    try:
        return mujoco.Renderer(model, height, width)
    except Exception as exc:  # no GL context on this machine
        warnings.warn(
            f"no offscreen rendering here ({type(exc).__name__}: {str(exc).splitlines()[0][:120]}); skipping the MuJoCo pictures",
            stacklevel=3,
        )
        return None


def _add_points(scene, points: np.ndarray, radius: float, rgba: np.ndarray) -> None:
    import mujoco

    for point in points:
        if scene.ngeom >= scene.maxgeom:
            return
        mujoco.mjv_initGeom(
            scene.geoms[scene.ngeom],
            mujoco.mjtGeom.mjGEOM_SPHERE,
            np.array([radius, 0, 0]),
            np.asarray(point, dtype=np.float64),
            np.eye(3).flatten(),
            rgba,
        )
        scene.ngeom += 1


def _camera(rcm_point):
    import mujoco

    camera = mujoco.MjvCamera()
    camera.lookat[:] = [0.6 * float(rcm_point[0]), 0.6 * float(rcm_point[1]), 0.5]
    camera.distance, camera.azimuth, camera.elevation = 1.45, 125.0, -15.0
    return camera


def render_instants(
    arm: ArmModel,
    theta: np.ndarray,
    reference: np.ndarray,
    tip: np.ndarray,
    rcm_point,
    steps,
    height: int = 480,
    width: int = 640,
    port: np.ndarray | None = None,
) -> list[np.ndarray] | None:
    """RGB images (H, W, 3) of trial 0 at control ``steps``: θ (T, m), reference and tip (T, 3); ``port`` (T, 3),
    where the incision disc is at each step when the port moves (default: where the model has it)."""
    import mujoco

    renderer = _renderer(arm.model, height, width)
    if renderer is None:
        return None
    data = mujoco.MjData(arm.model)
    camera = _camera(rcm_point)
    path = reference[:: max(1, len(reference) // 120)]
    disc = arm.model.geom(INCISION).id
    rest = arm.model.geom_pos[disc].copy()
    images = []
    try:
        for k in steps:
            if port is not None:
                arm.model.geom_pos[disc] = port[k]
            data.qpos[arm.qpos] = theta[k]
            mujoco.mj_forward(arm.model, data)
            renderer.update_scene(data, camera)
            _add_points(renderer.scene, path, 0.0012, PATH_RGBA)
            _add_points(renderer.scene, tip[: k + 1][:: max(1, (k + 1) // 150)], 0.0009, TRAIL_RGBA)
            images.append(renderer.render().copy())
    finally:
        arm.model.geom_pos[disc] = rest
        renderer.close()
    return images


def write_gif(images: list[np.ndarray], path, frame_s: float = 0.08) -> None:
    """An animated GIF of ``images`` (Pillow, which matplotlib already needs)."""
    from PIL import Image

    frames = [Image.fromarray(image) for image in images]
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=int(frame_s * 1000), loop=0)
