"""The browser replay: its data is the run (the project's FK of rollout.npz's θ), its page shows the arm
where that FK puts it, and bad input is one line."""

import math
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch

from baornn_torch.app import run
from baornn_torch.kinematics import PROJECT_ROOT, build_kinematics
from baornn_torch.viewer import ViewerError, build_replay, load_run
from baornn_torch.viewer.app import main as view_main
from baornn_torch.viewer.app import select_arms
from baornn_torch.viewer.replay import frame_steps, urdf_visuals

from .conftest import make_config, run_console

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
QUIET = ["logging.tensorboard=false", "logging.figures=false"]


@pytest.fixture(scope="module")
def iiwa_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("iiwa_run")
    run(make_config(["steps=40", "trials=2", "controller.iterations_per_step=5", *QUIET]), out)
    return out


@pytest.fixture(scope="module")
def ur5e_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("ur5e_run")
    run(
        make_config(
            ["robot=ur5e", "scene.rcm_point=[0.45,0.1,0.3]", "scene.tip_length=0.2", "steps=20", "controller.iterations_per_step=5", *QUIET]
        ),
        out,
    )
    return out


@pytest.mark.parametrize("which, urdf, tool", [("iiwa_run", "urdf/iiwa14.urdf", 0.30), ("ur5e_run", "urdf/ur5e.urdf", 0.20)])
@pytest.mark.slow
def test_replay_poses_are_the_project_fk_of_the_rollout(request, which, urdf, tool):
    run_dir = request.getfixturevalue(which)
    replay = build_replay(load_run(run_dir), frames=7)
    data = np.load(run_dir / "rollout.npz")
    theta = torch.as_tensor(data["theta"][replay.steps])  # (F, B, m)
    f, b, m = theta.shape
    # the fused backend: a different code path from the pk chain the replay poses links with
    kin = build_kinematics(urdf, tool_length=tool, backend="fused")
    points = kin.link_points(theta.reshape(f * b, m)).reshape(f, b, m + 2, 3).numpy()
    origins = replay.link_poses[..., :3, 3]  # (F, B, L, 3)
    # every joint origin P_1..P_m and the flange is the origin of one of the replay's link frames
    for j in range(m + 1):
        gap = np.linalg.norm(origins - points[:, :, j, None], axis=-1).min(-1)
        assert gap.max() < 1e-9, f"point {j} is not a replay link origin (off by {gap.max():.2e} m)"
    # the tool drawn from the end link's frame ends at the rollout's tip
    end = replay.link_poses[:, :, replay.link_names.index(replay.end_link)]
    tip = end[..., :3, 3] + np.einsum("fbij,j->fbi", end[..., :3, :3], replay.tool_axis) * replay.tool_length
    assert np.abs(tip - data["tip"][replay.steps]).max() < 1e-9
    assert np.allclose(replay.d_perp_mm, data["d_perp"][replay.steps] * 1e3)


def test_frames_spread_over_the_run_and_bad_counts_are_refused():
    assert frame_steps(10, None).tolist() == list(range(10))
    assert frame_steps(101, 5).tolist() == [0, 25, 50, 75, 100]
    assert frame_steps(3, 50).tolist() == [0, 1, 2]
    with pytest.raises(ViewerError, match="--frames must be an integer >= 1, got 0"):
        frame_steps(10, 0)


def test_urdf_visuals_are_read_in_their_link_frames():
    visuals = urdf_visuals("urdf/iiwa14.urdf")
    base = visuals["iiwa_link_0"][0]
    # <cylinder length="0.1575" radius="0.09"/> at <origin xyz="0 0 0.07875"/>, by hand from the file
    assert base.kind == "cylinder" and base.size == (0.09, 0.1575) and np.allclose(base.origin[:3, 3], [0, 0, 0.07875])


@pytest.mark.slow
def test_a_physics_run_shows_the_commanded_arm_as_a_ghost(tmp_path):
    # so short a lead-in takes the tool out of the incision (the default stop would end the run): this test is about the ghost
    overrides = [
        "plant=mujoco",
        "controller=rcm_jacobian",
        "steps=10",
        "plant.hold_s=0.05",
        "plant.lead_in_s=0.05",
        "safety.on_divergence=warn",
    ]
    run(make_config([*overrides, *QUIET]), tmp_path)
    replay = build_replay(load_run(tmp_path))
    assert replay.ghost_poses is not None and replay.ghost_poses.shape == replay.link_poses.shape
    commanded = np.load(tmp_path / "rollout.npz")["commanded"]
    kin = build_kinematics("urdf/iiwa14.urdf", tool_length=0.30, backend="fused")
    flange = kin(torch.as_tensor(commanded[:, 0])).flange.numpy()
    ghost_flange = replay.ghost_poses[:, 0, replay.link_names.index(replay.end_link), :3, 3]
    assert np.abs(ghost_flange - flange).max() < 1e-9


def test_bad_input_is_one_line(tmp_path, capsys):
    assert view_main([str(tmp_path / "missing")]) == 2
    assert "is not a directory" in capsys.readouterr().err
    assert view_main([str(tmp_path)]) == 2
    assert "is not a baornn run directory" in capsys.readouterr().err
    (tmp_path / "metrics.json").write_text('{"refused": true}')
    assert view_main([str(tmp_path)]) == 2
    assert "the pre-flight check refused" in capsys.readouterr().err
    (tmp_path / "config.yaml").write_text("steps: 1\n")
    assert view_main([str(tmp_path)]) == 2
    assert "has no rollout.npz" in capsys.readouterr().err


def test_frames_zero_exits_with_one_line(iiwa_run):
    from baornn_torch.viewer.app import console

    proc = run_console(console, "baornn-view", str(iiwa_run), "--html", "x.html", "--frames", "0")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert proc.stderr.strip().splitlines() == ["baornn-view: error: --frames must be an integer >= 1, got 0"]


@pytest.mark.slow
def test_multirun_jobs_are_picked_or_laid_side_by_side(tmp_path, iiwa_run):
    for job in ("0", "1"):
        shutil.copytree(iiwa_run, tmp_path / job)
    arms = select_arms(tmp_path, 5, jobs=[0, 1], trials=[0])
    assert [arm.label for arm in arms] == ["0 trial 0", "1 trial 0"]
    assert arms[1].offset[1] - arms[0].offset[1] == pytest.approx(1.0)
    assert len(select_arms(tmp_path, 5, job=1)) == 2  # one job, both its trials
    with pytest.raises(ViewerError, match=r"job 7 is not in .*: it has jobs \[0, 1\]"):
        select_arms(tmp_path, 5, job=7)


def test_logging_viewer_writes_the_page_into_the_run(tmp_path):
    run(make_config(["steps=10", "controller.iterations_per_step=2", "logging.viewer=true", *QUIET]), tmp_path)
    page = (tmp_path / "replay.html").read_text()
    assert "__VISER_EMBED_DATA__" in page and len(page) < 5e6


def _project(points, camera, look_at, width, height, fov=math.radians(75.0)):
    """Pixel coordinates of world points for a pinhole camera with +z up (three.js's vertical fov)."""
    forward = (look_at - camera) / np.linalg.norm(look_at - camera)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    v = points - camera
    x, y, z = v @ right, v @ up, v @ forward
    t = math.tan(fov / 2)
    return np.stack([(x / (z * t * width / height) + 1) / 2 * width, (1 - y / (z * t)) / 2 * height], -1)


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="needs a system Chromium (.ci/run installs Debian's chromium)")
def test_the_standalone_page_shows_the_arm_where_the_fk_puts_it(tmp_path, iiwa_run):
    from playwright.sync_api import sync_playwright

    from baornn_torch.viewer.scene import ARM_COLOR, camera_pose, write_html

    arms = select_arms(iiwa_run, 3, trials=[0])
    page_file = write_html(arms, tmp_path / "replay.html")
    with sync_playwright() as p:
        browser = p.chromium.launch(
            executable_path=CHROMIUM, args=["--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
        )
        page = browser.new_page(viewport={"width": 1000, "height": 700})
        page.goto(page_file.as_uri())
        page.wait_for_selector("canvas", timeout=120_000)
        page.wait_for_timeout(8000)  # WebGL in software (SwiftShader): give the scene time to draw
        box = page.locator("canvas").first.bounding_box()
        page.screenshot(path=str(tmp_path / "shot.png"))
        browser.close()
    from PIL import Image

    image = np.asarray(Image.open(tmp_path / "shot.png").convert("RGB")).astype(int)
    assert len(np.unique(image.reshape(-1, 3), axis=0)) > 50  # not blank
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    arm_like = (r > 140) & (r - b > 90) & (g > 40) & (g < r - 40)  # the arm's orange under any shading
    assert ARM_COLOR[0] - ARM_COLOR[2] > 90  # (the colour the mask looks for)
    camera, look_at = camera_pose(arms)
    replay = arms[0].replay
    # the arm holds still over a 40-step run to well within the window, so any frame's joints will do
    joints = replay.link_poses[0, 0, 1:-1, :3, 3]
    pixels = _project(joints, camera, look_at, box["width"], box["height"]) + [box["x"], box["y"]]
    hits = 0
    for px, py in pixels:
        x, y = int(round(px)), int(round(py))
        hits += bool(arm_like[max(0, y - 6) : y + 7, max(0, x - 6) : x + 7].any())
    assert hits >= len(pixels) - 1, f"arm colour found at {hits} of {len(pixels)} projected joints"
    # and not everywhere: the corners are background
    assert not arm_like[:40, -40:].any() and not arm_like[-80:-40, :40].any()


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="needs a system Chromium (.ci/run installs Debian's chromium)")
def test_the_live_server_serves_the_scene_and_its_controls(iiwa_run):
    import contextlib
    import socket
    import time

    from playwright.sync_api import TimeoutError as PlaywrightTimeout
    from playwright.sync_api import sync_playwright

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    env = dict(os.environ, PYTHONPATH=str(PROJECT_ROOT))
    server = subprocess.Popen(
        [sys.executable, "-m", "baornn_torch.viewer.app", str(iiwa_run), "--port", str(port), "--frames", "10"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    try:
        deadline = time.time() + 120
        for line in server.stdout:
            if f"baornn-view: serving on http://localhost:{port}" in line or time.time() > deadline:
                break
        with sync_playwright() as p:
            browser = p.chromium.launch(
                executable_path=CHROMIUM, args=["--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
            )
            page = browser.new_page()
            page.goto(f"http://localhost:{port}")
            page.wait_for_selector("canvas", timeout=120_000)
            # the controls and the readout: frame slider, play, speed, arm selector, the run's safety events
            shown = ["frame", "play", "speed", "arm", "safety events", "run trial 0 · step 0: tracking", "timeline: d⊥ over the run"]
            with contextlib.suppress(PlaywrightTimeout):  # the assertions below name what never came
                page.wait_for_function(
                    "texts => texts.every(t => document.documentElement.outerHTML.includes(t))", arg=shown, timeout=60_000
                )
            content = page.content()
            browser.close()
        for text in shown:
            assert text in content, text
    finally:
        server.terminate()
        server.wait(timeout=30)


def test_mesh_visuals_are_found_beside_the_urdf_or_by_package(tmp_path):
    import trimesh

    from baornn_torch.viewer.scene import _add_visual

    (tmp_path / "arm_description" / "meshes").mkdir(parents=True)
    trimesh.creation.box(extents=(0.1, 0.2, 0.3)).export(tmp_path / "arm_description" / "meshes" / "link.stl")
    urdf = tmp_path / "arm_description" / "robot.urdf"
    urdf.write_text("""<robot name="r">
      <link name="a"><visual><origin xyz="0 0 0.5"/><geometry><mesh filename="package://arm_description/meshes/link.stl" scale="2 2 2"/></geometry></visual></link>
      <link name="b"><visual><geometry><mesh filename="meshes/link.stl"/></geometry></visual></link>
      <link name="c"><visual><geometry><mesh filename="package://elsewhere/missing.stl"/></geometry></visual></link>
      <joint name="j" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
      <joint name="k" type="revolute"><parent link="b"/><child link="c"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
    </robot>""")
    visuals = urdf_visuals(urdf)
    assert visuals["a"][0].kind == "mesh" and visuals["a"][0].mesh.name == "link.stl" and visuals["a"][0].size == (2.0, 2.0, 2.0)
    assert visuals["b"][0].mesh == tmp_path / "arm_description" / "meshes" / "link.stl"
    assert visuals["c"] == []  # not found: the link is drawn as a stick instead

    class Recorder:
        def add_mesh_simple(self, name, vertices, faces, **kwargs):
            self.extent = vertices.max(0) - vertices.min(0)

    recorder = Recorder()
    _add_visual(recorder, "/a", visuals["a"][0], (0, 0, 0), None)
    assert np.allclose(recorder.extent, [0.2, 0.4, 0.6])  # the mesh at its scale
