"""What the world does over time (issue 21): a port that breathes, the path in the body's frame, a spiral whose
depth changes; every controller given the moving port, and what measures the incision measuring against it."""

import math
import warnings

import numpy as np
import pytest
import torch

from baornn_torch import Circle, UnrolledNetwork
from baornn_torch.app import run
from baornn_torch.baselines import ExtendedJacobianRCM, JacobianPseudoInverse
from baornn_torch.errors import ConfigError, ShapeError
from baornn_torch.experiment import build_experiment
from baornn_torch.kinematics import PROJECT_ROOT
from baornn_torch.objective import evaluate
from baornn_torch.presets import baornn_plus, paper
from baornn_torch.scene import PortMotion, port_path, run_times
from baornn_torch.trajectories import Spiral

from .conftest import RCM_POINT, READY, checkpoint_round_trip, f64, make_config

RCM = f64(*RCM_POINT)


# --- the port's motion and the spiral, worked out by hand ---------------------------------------------


def test_a_breathing_port_rises_and_falls_along_its_direction():
    motion = PortMotion("breathing", amplitude=0.005, frequency=0.25, direction=(0, 0, 2))
    # a quarter breath (1 s at 0.25 Hz) is the top, half is the rest point, three quarters the bottom
    offsets = motion.offsets(f64(0.0, 1.0, 2.0, 3.0))
    assert torch.allclose(offsets, f64(0, 0, 0, 0, 0, 0.005, 0, 0, 0, 0, 0, -0.005).reshape(4, 3), atol=1e-15)
    tilted = PortMotion("breathing", amplitude=0.004, direction=(1, 0, 1)).offsets(f64(1.0))
    assert torch.allclose(tilted, f64(0.004 / math.sqrt(2), 0, 0.004 / math.sqrt(2))[None], atol=1e-15)
    assert not PortMotion().moves and torch.equal(PortMotion().offsets(f64(0.3)), torch.zeros(1, 3, dtype=torch.float64))


def test_the_run_clock_puts_the_start_at_zero():
    recorded, lead = run_times(steps=4, dt=0.01, lead_steps=3)
    assert torch.allclose(recorded, f64(0.01, 0.02, 0.03, 0.04)) and torch.allclose(lead, f64(-0.03, -0.02, -0.01))
    ports = port_path(RCM, PortMotion("breathing", amplitude=0.005, frequency=25.0), steps=4, dt=0.01, trials=2, lead_steps=3)
    assert ports.steps.shape == (4, 2, 3) and ports.lead_in.shape == (3, 2, 3)
    # 25 Hz: the first recorded step (t = 0.01 s) is a quarter breath, the top
    assert torch.allclose(ports.steps[0, 1], RCM + f64(0, 0, 0.005), atol=1e-15)
    assert torch.allclose(ports.lead_in[-1, 0], RCM - f64(0, 0, 0.005), atol=1e-15)


def test_the_spiral_turns_about_the_port_axis_as_its_depth_changes():
    spiral = Spiral(radius=0.02, turns=3, depth_start=0.06, depth_end=0.12)
    s = f64(0.0, 1 / 12, 0.5, 1.0)
    points = spiral(s, RCM) - RCM
    # s = 0: 6 cm down, on +x; 1/12 of the way is a quarter turn (+y) 6.5 cm down; half way 1.5 turns (−x) 9 cm down
    expected = f64(0.02, 0, -0.06, 0, 0.02, -0.065, -0.02, 0, -0.09, 0.02, 0, -0.12).reshape(4, 3)
    assert torch.allclose(points, expected, atol=1e-12)
    assert spiral.farthest() == pytest.approx(math.hypot(0.12, 0.02))
    # on a pose with the tool through the port, κ (the port's place along the tool) falls as the tip goes deeper
    length = 0.30
    kappas = [1 - float(p.norm()) / length for p in points]
    assert kappas == sorted(kappas, reverse=True)


@pytest.mark.parametrize(
    "make_motion, message",
    [
        (lambda: PortMotion("breathing", amplitude=-0.001), "scene.port_motion.amplitude must be >= 0 m, got -0.001"),
        (lambda: PortMotion("breathing", frequency=0.0), "scene.port_motion.frequency must be > 0 Hz, got 0.0"),
        (lambda: PortMotion("breathing", direction=(0, 0, 0)), "scene.port_motion.direction must have a length > 0, got [0.0, 0.0, 0.0]"),
        (lambda: PortMotion("sway"), "scene.port_motion.kind must be one of ['none', 'breathing'], got 'sway'"),
        (lambda: Spiral(turns=0), "spiral turns must be finite and > 0, got 0"),
        (lambda: Spiral(depth_end=-0.1), "spiral depth_end must be a depth > 0 m below the port, got -0.1"),
    ],
)
def test_bad_scene_input_is_one_clear_line(make_motion, message):
    with pytest.raises(ConfigError) as info:
        make_motion()
    assert message in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["trajectory=spiral", "trajectory.depth_end=0.35"], "the spiral reaches 0.3506 m from the port"),
        (["scene.port_motion.kind=breathing"], "scene.port_motion.kind=breathing moves the port in seconds: set dt"),
        (["scene.path_frame=world"], "scene.path_frame must be one of ['body', 'base'], got 'world'"),
    ],
)
def test_bad_scene_config_is_one_clear_line(overrides, message):
    with pytest.raises(ConfigError) as info:
        build_experiment(make_config(overrides))
    assert message in str(info.value) and "\n" not in str(info.value)


# --- every controller follows the moving port -----------------------------------------------------


@pytest.mark.parametrize(
    "build",
    [
        lambda kin, rcm: paper(kin, rcm, 2.5, seed=0),
        lambda kin, rcm: ExtendedJacobianRCM(kin, rcm),
        lambda kin, rcm: JacobianPseudoInverse(kin, rcm),
    ],
)
def test_set_rcm_point_moves_the_port_without_touching_the_one_given(iiwa_fused, build):
    given = RCM.clone()
    controller = build(iiwa_fused, given)
    moved = RCM + f64(0, 0, 0.004)
    controller.set_rcm_point(moved)
    assert torch.equal(controller.rcm_point, moved) and torch.equal(given, RCM)
    address = controller.rcm_point.data_ptr()
    controller.set_rcm_point(RCM)  # later calls write in place: a compiled step keeps its graph
    assert controller.rcm_point.data_ptr() == address and torch.equal(controller.rcm_point, RCM)
    state = controller.initial_state(f64(*READY)[None], RCM + f64(0, 0, -0.1))
    flange, tip = iiwa_fused.tool_points(f64(*READY)[None])
    assert torch.allclose(state.g, evaluate(flange, tip, RCM + f64(0, 0, -0.1), RCM, controller.rcm_weight).g)


def breathing_run(kin, cell, k, steps=300, amplitude=0.005, frequency=0.5, dt=0.01, lead=50, direction=(1, 0, 1)):
    circle = Circle()
    motion = PortMotion("breathing", amplitude=amplitude, frequency=frequency, direction=direction)
    ports = port_path(RCM, motion, steps, dt, 1, lead)
    reference = circle.reference(RCM, steps)[:, None] + (ports.steps - RCM)
    lead_in = circle.lead_in(RCM, steps, lead)[:, None] + (ports.lead_in - RCM)
    net = UnrolledNetwork(cell, iterations_per_step=k, dt=dt)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return net(f64(*READY)[None], reference, circle.start(RCM), lead_in=lead_in, port=ports.steps, lead_in_port=ports.lead_in), ports


@pytest.mark.slow
def test_baornn_plus_keeps_the_tool_in_a_breathing_port_and_its_d_perp_is_against_the_moving_port(iiwa_fused):
    out, ports = breathing_run(iiwa_fused, baornn_plus(iiwa_fused, RCM, pairs=16, seed=0), k=5)
    assert torch.equal(out.rcm_point, ports.steps)
    # the recorded d⊥ is the executed pose's distance from the port where it was at that step
    foot = evaluate(out.flange[:, 0], out.tip[:, 0], out.reference[:, 0], ports.steps[:, 0], 0.0)
    assert torch.allclose(out.d_perp[:, 0], foot.d_perp_sq.sqrt(), atol=1e-15)
    assert float(out.d_perp.max()) < 1e-4 and float(out.tracking_error.max()) < 1e-4
    # against the port held still instead, the same poses are millimetres off (the port swings 3.5 mm across the
    # tool's line each side): the controller followed the motion
    still = evaluate(out.flange[:, 0], out.tip[:, 0], out.reference[:, 0], RCM, 0.0).d_perp_sq.sqrt()
    assert float(still.max()) > 2e-3


@pytest.mark.slow
def test_a_run_after_one_with_a_moving_port_starts_from_the_rest_point_again(iiwa_fused):
    cell = paper(iiwa_fused, RCM, 2.5, seed=3)
    circle, steps = Circle(), 20
    net = UnrolledNetwork(cell, iterations_per_step=3)
    moving = RCM + torch.linspace(0, 0.004, steps, dtype=torch.float64)[:, None] * f64(1, 0, 0)
    net(f64(*READY)[None], circle.reference(RCM, steps), circle.start(RCM), port=moving)
    assert torch.equal(cell.rcm_point.reshape(3), moving[-1])
    still = net(f64(*READY)[None], circle.reference(RCM, steps), circle.start(RCM))
    assert torch.equal(cell.rcm_point.reshape(3), RCM) and torch.equal(still.rcm_point, RCM.expand(steps, 1, 3))


@pytest.mark.slow
def test_a_still_port_given_as_a_path_is_the_run_without_one(iiwa_fused):
    circle, steps = Circle(), 40
    plain = UnrolledNetwork(paper(iiwa_fused, RCM, 2.5, seed=3), iterations_per_step=3)(
        f64(*READY)[None], circle.reference(RCM, steps), circle.start(RCM)
    )
    net = UnrolledNetwork(paper(iiwa_fused, RCM, 2.5, seed=3), iterations_per_step=3)
    given = net(f64(*READY)[None], circle.reference(RCM, steps), circle.start(RCM), port=RCM.expand(steps, 3).clone())
    assert torch.equal(plain.theta, given.theta) and torch.equal(plain.d_perp, given.d_perp)
    assert torch.equal(plain.rcm_point, RCM.expand(steps, 1, 3))
    with pytest.raises(ShapeError, match=r"port must have shape \(40, 3\) or \(40, 1, 3\), got \(39, 3\)"):
        net(f64(*READY)[None], circle.reference(RCM, steps), circle.start(RCM), port=RCM.expand(steps - 1, 3))


# --- through the app: the presets, the feasibility check, the records ---------------------------------


@pytest.mark.slow
def test_the_breathing_preset_records_the_moving_port_and_checks_the_path_against_it(tmp_path):
    cfg = make_config(
        [
            "experiment=clinical_breathing",
            "controller.pairs=16",
            "controller.iterations_per_step=5",
            "steps=200",
            "logging.tensorboard=false",
            "logging.figures=false",
            "kinematics.backend=fused",
        ]
    )
    metrics = run(cfg, tmp_path)
    arrays = np.load(tmp_path / "rollout.npz")
    ports = arrays["rcm_point"][:, 0]
    # 200 steps of 10 ms at 0.25 Hz: the port rises to 5 mm above its rest point at t = 1 s (step 99)
    assert ports[:, 2].max() == pytest.approx(RCM_POINT[2] + 0.005, abs=1e-9) and int(ports[:, 2].argmax()) == 99
    assert np.allclose(ports[:, :2], RCM_POINT[:2], atol=1e-15)
    # the path moved with the tissue: each reference point sits where the still circle's does, shifted with the port
    still = Circle().reference(RCM, 200).numpy()
    assert np.allclose(arrays["reference"][:, 0] - still, ports - np.asarray(RCM_POINT), atol=1e-12)
    assert metrics["feasibility"]["feasible"] and metrics["incision_violation_steps"] == 0 and metrics["rcm_max_mm"] < 0.05


def test_a_path_fixed_in_the_base_frame_does_not_move_with_the_port():
    _, _, _, reference, _, rcm, _, port = build_experiment(
        make_config(["experiment=clinical_breathing", "scene.path_frame=base", "steps=50"])
    )
    assert torch.allclose(reference[:, 0], Circle().reference(rcm, 50)) and not torch.allclose(port.steps[:, 0], rcm.expand(50, 3))


@pytest.mark.slow
def test_the_replay_moves_the_incision_with_the_port_and_draws_the_capsules(tmp_path):
    from baornn_torch.viewer import build_replay, load_run
    from baornn_torch.viewer.app import select_arms
    from baornn_torch.viewer.scene import write_html

    cfg = make_config(
        [
            "experiment=clinical_all",
            "controller=rcm_jacobian",
            "steps=60",
            "scene.port_motion.frequency=2.0",
            "logging.tensorboard=false",
            "logging.figures=false",
            "kinematics.backend=fused",
            "feasibility.check=off",
        ]
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run(cfg, tmp_path)
    replay = build_replay(load_run(tmp_path), frames=12)
    arrays = np.load(tmp_path / "rollout.npz")
    assert np.array_equal(replay.rcm_path[:, 0], arrays["rcm_point"][replay.steps, 0])
    assert np.ptp(replay.rcm_path[:, 0, 2]) > 0.005  # 60 steps at 2 Hz: more than a breath, 5 mm each side
    assert {zone["kind"] for zone in replay.keep_out} == {"capsule", "sphere"}
    page = write_html(select_arms(tmp_path, 12), tmp_path / "replay.html")
    assert page.stat().st_size > 10_000


@pytest.mark.slow
def test_a_run_through_a_breathing_port_resumes_from_its_checkpoint_bit_identically(iiwa_fused, tmp_path):
    from baornn_torch.rollout import Recorder

    circle, steps, lead = Circle(), 40, 5
    ports = port_path(RCM, PortMotion("breathing", amplitude=0.004, frequency=1.0, direction=(1, 0, 1)), steps, 0.01, 1, lead)
    reference = circle.reference(RCM, steps)[:, None] + (ports.steps - RCM)
    lead_in = circle.lead_in(RCM, steps, lead)[:, None] + (ports.lead_in - RCM)

    def network():
        cell = baornn_plus(iiwa_fused, RCM, pairs=8, seed=4)
        return cell, UnrolledNetwork(cell, iterations_per_step=3, dt=0.01)

    def prepared(net):
        recorder = Recorder()
        state, _ = net.prepare(
            f64(*READY)[None],
            reference,
            circle.start(RCM),
            recorder=recorder,
            lead_in=lead_in,
            port=ports.steps,
            lead_in_port=ports.lead_in,
        )
        return state, recorder

    full, _, resumed = checkpoint_round_trip(
        network, prepared, 17, steps, tmp_path / "checkpoint.pt"
    )  # resumed in a fresh controller, built at the port's rest point
    assert resumed.moving_port and torch.equal(resumed.buffers["rcm_point"], ports.steps)
    assert torch.equal(resumed.buffers["theta"], full.buffers["theta"]) and torch.equal(resumed.buffers["d_perp"], full.buffers["d_perp"])


@pytest.mark.slow
def test_the_clinical_presets_run_from_the_cli_as_one_multirun(tmp_path):
    import json
    import os
    import subprocess
    import sys

    sweep = tmp_path / "sweep"
    env = dict(os.environ, PYTHONPATH=str(PROJECT_ROOT))
    proc = subprocess.run(
        [
            sys.executable,
            str(PROJECT_ROOT / "scripts" / "run.py"),
            "-m",
            "experiment=clinical_breathing,clinical_spiral,clinical_anatomy,clinical_fixture,clinical_all",
            "controller=rcm_jacobian",
            "steps=30",
            # the fused FK: the presets' settled starts are then the replay test's and the QP tests' (one search each)
            "kinematics.backend=fused",
            "logging.figures=false",
            "logging.tensorboard=false",
            "feasibility.check=off",
            f"hydra.sweep.dir={sweep}",
        ],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
        cwd=PROJECT_ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    jobs = {json.loads((sweep / str(i) / "metrics.json").read_text())["experiment"] for i in range(5)}
    assert jobs == {"clinical_breathing", "clinical_spiral", "clinical_anatomy", "clinical_fixture", "clinical_all"}
    fixture = next(
        json.loads((sweep / str(i) / "metrics.json").read_text())
        for i in range(5)
        if json.loads((sweep / str(i) / "metrics.json").read_text())["experiment"] == "clinical_fixture"
    )
    assert fixture["fixture_steps"] > 0 and "vessel" in fixture["zones"]
