"""The plant in the loop: the MuJoCo model against the kinematics, the servo's physics, the closed loop."""

import subprocess
import sys
import warnings

import mujoco
import numpy as np
import pytest
import torch

from baornn_torch import Circle, UnrolledNetwork
from baornn_torch.errors import ConfigError, ModelError
from baornn_torch.kinematics import PROJECT_ROOT
from baornn_torch.plant import KinematicPlant, ServoCompensation, make_plant
from baornn_torch.plant.model import build_arm_model
from baornn_torch.plant.mujoco_plant import IIWA14_TORQUE_LIMITS
from baornn_torch.presets import baornn_plus, paper

from .conftest import RCM_POINT, READY, f64, run_console

RCM = f64(*RCM_POINT)
HOME = f64(*READY)[None]


def arm_model(kin, tool_mass=0.2, path="urdf/iiwa14.urdf", end_frame="iiwa_link_ee", timestep=0.001):
    return build_arm_model(path, kin.joint_names, end_frame, kin.tool_length, (0, 0, 1), tool_mass, RCM_POINT, 0.005, timestep)


def plant_for(kin, **options):
    return make_plant(
        "mujoco",
        kinematics=kin,
        urdf="urdf/iiwa14.urdf",
        end_frame="iiwa_link_ee",
        rcm_point=RCM_POINT,
        incision_radius=0.005,
        dt=options.pop("dt", 0.01),
        **options,
    )


def test_mujoco_fk_of_the_built_model_equals_the_kinematics(iiwa):
    arm = arm_model(iiwa)
    data = mujoco.MjData(arm.model)
    gen = torch.Generator().manual_seed(4)
    poses = iiwa.lower + (iiwa.upper - iiwa.lower) * torch.rand(32, 7, generator=gen, dtype=torch.float64)
    flange, tip = iiwa.tool_points(poses)
    for pose, f, t in zip(poses.numpy(), flange.numpy(), tip.numpy(), strict=True):
        data.qpos[arm.qpos] = pose
        mujoco.mj_kinematics(arm.model, data)
        # pk parses URDF origins as float32: agreement to ~1e-8 m, far below any figure reported
        assert np.abs(data.site_xpos[arm.flange_site] - f).max() < 1e-7
        assert np.abs(data.site_xpos[arm.tip_site] - t).max() < 1e-7
    masses = arm.model.body_mass
    assert masses[arm.model.body("baornn_tool").id] == pytest.approx(0.2)
    assert sorted(np.round(masses[masses > 1.0], 2).tolist()) == [1.2, 1.8, 3.5, 3.5, 3.5, 5.0, 5.76, 6.35]  # link 0 (base) included


def test_gravity_compensation_holds_a_static_pose(iiwa):
    plant = plant_for(iiwa)
    plant.reset(HOME)
    for _ in range(100):  # one second
        plant.command(HOME)
        out = plant.advance()
    assert (out["theta"] - HOME).abs().max() < 1e-9
    # what holds it is gravity: the servo's torque equals MuJoCo's bias force at rest (joint 2 carries the most)
    data = mujoco.MjData(plant.arm.model)
    data.qpos[plant.arm.qpos] = HOME[0].numpy()
    mujoco.mj_forward(plant.arm.model, data)
    torch.testing.assert_close(out["torque"][0], torch.as_tensor(np.abs(data.qfrc_bias[plant.arm.dofs])), atol=1e-6, rtol=0)
    assert out["torque"][0, 1] > 20.0


def test_a_torque_limit_saturates_and_is_reported(iiwa):
    limits = list(IIWA14_TORQUE_LIMITS)
    limits[1] = 10.0  # joint 2 needs ~50 N m against gravity at this pose
    plant = plant_for(iiwa, torque_limit=limits)
    plant.reset(HOME)
    for _ in range(20):
        plant.command(HOME)
        out = plant.advance()
    assert out["torque"][0, 1] == pytest.approx(10.0)
    assert plant.summary()["torque_saturated_physics_steps"] == 200  # every physics step of the 20 periods
    assert (out["theta"] - HOME).abs().max() > 1e-3  # and the arm sags


def test_noise_is_seeded_and_latency_delays_the_command_by_whole_periods(iiwa):
    def measurements(seed):
        plant = plant_for(iiwa, sensor_noise=1e-5, seed=seed)
        plant.reset(HOME)
        return torch.stack([plant.measure() for _ in range(5)])

    assert torch.equal(measurements(3), measurements(3)) and not torch.equal(measurements(3), measurements(4))
    assert (measurements(3) - HOME).std() == pytest.approx(1e-5, rel=0.5)
    plant = plant_for(iiwa, latency_cycles=2)
    plant.reset(HOME)
    step = HOME + 1e-3
    moved = []
    for _ in range(4):
        plant.command(step)  # a step input, sent at every period from period 0 on
        moved.append(float((plant.advance()["theta"] - HOME).abs().max()))
    assert moved[0] == 0.0 and moved[1] == 0.0  # periods 0 and 1 still run the command sent before the step
    assert moved[2] > 1e-4  # the command sent at period 0 takes effect in period 2


@pytest.mark.slow
def test_ideal_servo_follows_the_commanded_joints_to_micrometres(iiwa_fused):
    circle, steps = Circle(), 80

    def run(plant):
        cell = baornn_plus(iiwa_fused, RCM, pairs=8, seed=2)
        # open loop; the controller keeps the velocity limits of the 10 ms period, so no command is clamped
        net = UnrolledNetwork(cell, iterations_per_step=3, dt=0.01, plant=plant)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return net(HOME, circle.reference(RCM, steps), circle.start(RCM), lead_in=circle.lead_in(RCM, steps, 40))

    kinematic = run(None)
    # ω = 1000 rad/s, torque unlimited, no latency, no noise
    stiff = run(plant_for(iiwa_fused, kp=[1e6] * 7, torque_limit=[1e9] * 7, timestep=1e-4))
    assert torch.equal(stiff.plant["commanded"], kinematic.theta)  # open loop: the controller never saw the plant
    assert (stiff.tip - kinematic.tip).norm(dim=-1).max() < 2e-6  # the arm follows within 2 µm
    assert (stiff.tracking_error - kinematic.tracking_error).abs().max() < 2e-6


@pytest.mark.slow
def test_kinematic_plant_is_the_rollout_without_a_plant(iiwa_fused):
    circle = Circle()
    runs = [
        UnrolledNetwork(paper(iiwa_fused, RCM, 2.5, seed=1), iterations_per_step=4, plant=plant)(
            HOME.repeat(2, 1), circle.reference(RCM, 30), circle.start(RCM)
        )
        for plant in (None, KinematicPlant())
    ]
    assert runs[0].plant is None and runs[1].plant is None
    assert torch.equal(runs[0].theta, runs[1].theta) and torch.equal(runs[0].tracking_error, runs[1].tracking_error)


@pytest.mark.slow
def test_closing_the_loop_removes_an_unknown_payloads_error(iiwa_fused):
    """0.3 kg of tool the servo does not know sags the arm by millimetres at the tip; measured feedback removes it."""
    circle, steps = Circle(), 400

    def run(feedback):
        plant = plant_for(iiwa_fused, payload_error=0.3)
        compensation = ServoCompensation.for_period(0.01, 0.015, 0.2) if feedback else None
        net = UnrolledNetwork(
            baornn_plus(iiwa_fused, RCM, pairs=8, seed=0), iterations_per_step=4, plant=plant, compensation=compensation, hold_steps=100
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            out = net(HOME, circle.reference(RCM, steps), circle.start(RCM), lead_in=circle.lead_in(RCM, steps, 100))
        return out.tracking_error.square().mean().sqrt(), out.d_perp.max()

    open_rms, open_rcm = run(False)
    closed_rms, closed_rcm = run(True)
    assert open_rms > 1e-3  # over a millimetre open loop
    assert closed_rms < open_rms / 50 and closed_rcm < open_rcm / 20


def test_a_users_model_file_by_path(iiwa, tmp_path):
    # an MJCF of the arm, as MuJoCo writes it from the URDF: joints are found by name, the flange by body
    spec = mujoco.MjSpec.from_file(str(PROJECT_ROOT / "urdf/iiwa14.urdf"))
    spec.compiler.fusestatic = False
    path = tmp_path / "iiwa.xml"
    path.write_text(spec.to_xml())
    arm = arm_model(iiwa, path=path)
    assert arm.joint_names == iiwa.joint_names
    # renamed joints are paired by plant.joint_map, never by order
    renamed = tmp_path / "renamed.xml"
    renamed.write_text(path.read_text().replace("iiwa_joint_", "j"))
    with pytest.raises(
        ModelError, match=r"cannot be paired .* the robot has iiwa_joint_1, .* the model's hinges are j1, j2, .*plant.joint_map"
    ):
        arm_model(iiwa, path=renamed)
    names = [f"j{i}" for i in range(1, 8)]
    mapped = build_arm_model(
        renamed, iiwa.joint_names, "iiwa_link_ee", iiwa.tool_length, (0, 0, 1), 0.2, RCM_POINT, 0.005, 0.001, joint_map=names
    )
    assert mapped.joint_names == names
    # a model whose tool would not sit where the kinematics put it is refused
    with pytest.raises(ModelError, match="flange or tool tip is up to .* mm from the kinematics'"):
        make_plant(
            "mujoco", kinematics=iiwa, urdf="urdf/iiwa14.urdf", end_frame="iiwa_link_7", rcm_point=RCM_POINT, incision_radius=0.005, dt=0.01
        )


@pytest.mark.parametrize(
    "name, build, error, match",
    [
        (
            "no inertials",
            lambda k: build_arm_model("urdf/ur5e.urdf", ["shoulder_pan_joint"], "flange", 0.2, (0, 0, 1), 0.2, RCM_POINT, 0.005, 0.001),
            ModelError,
            r"ur5e.urdf has no <inertial> \(mass and inertia\) for moving link\(s\) .*physics needs them",
        ),
        ("missing file", lambda k: arm_model(k, path="nowhere.urdf"), ModelError, "plant model not found: 'nowhere.urdf'"),
        ("malformed file", lambda k: arm_model(k, path=PROJECT_ROOT / "README.md"), ModelError, "malformed plant model"),
        ("negative noise", lambda k: plant_for(k, sensor_noise=-1e-5), ConfigError, "plant.sensor_noise must be >= 0 rad, got -1e-05"),
        (
            "negative latency",
            lambda k: plant_for(k, latency_cycles=-1),
            ConfigError,
            "plant.latency_cycles must be a whole number >= 0, got -1",
        ),
        (
            "dt not a multiple",
            lambda k: plant_for(k, dt=0.0125, timestep=0.001),
            ConfigError,
            r"dt=0.0125 s must be a whole multiple of plant.timestep=0.001 s",
        ),
        (
            "torque limits of the wrong length",
            lambda k: plant_for(k, torque_limit=[320.0] * 6),
            ConfigError,
            r"plant.torque_limit must be 7 finite numbers >= 0 \(one per joint\)",
        ),
        (
            "unknown plant",
            lambda k: make_plant("bullet", kinematics=k, urdf="", end_frame="", rcm_point=RCM_POINT, incision_radius=0.005, dt=0.01),
            ConfigError,
            r"plant.name must be one of \['kinematic', 'mujoco'\], got 'bullet'",
        ),
    ],
)
def test_bad_plant_input_is_one_clear_line(iiwa, name, build, error, match):
    with pytest.raises(error, match=match) as info:
        build(iiwa)
    assert "\n" not in str(info.value)


@pytest.mark.slow
def test_mujoco_run_writes_the_plants_figures_and_arrays(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run(
        [
            sys.executable,
            str(PROJECT_ROOT / "scripts" / "run.py"),
            "plant=mujoco",
            "controller=rcm_jacobian",
            "steps=40",
            "plant.hold_s=0.1",
            "plant.lead_in_s=0.1",
            "safety.on_divergence=warn",  # so short a lead-in leaves the incision at once: this test is about the files
            "logging.tensorboard=false",
            f"hydra.run.dir={out}",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=PROJECT_ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    import json

    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["plant"] == "mujoco" and metrics["feedback"] == "invert"  # the plant's default
    for key in (
        "peak_torque_fraction",
        "servo_lag_max_rad",
        "real_time_factor",
        "command_gap_max_mm",
        "torque_saturated_physics_steps",
        "command_clamped_steps",
        "compensation_max_offset_rad",
    ):
        assert key in metrics
    assert metrics["command_limit_violations"] == 0
    assert 0 < metrics["peak_torque_fraction"] <= 1 and (metrics["peak_torque_fraction"] < 1) == (
        metrics["torque_saturated_physics_steps"] == 0
    )
    arrays = np.load(out / "rollout.npz")
    assert {"commanded", "measured", "torque", "servo_lag"} <= set(arrays) and arrays["torque"].shape == (40, 1, 7)
    assert len(list((out / "figures").glob("g_mujoco_step*.png"))) == 4 or "no offscreen rendering" in proc.stderr


def test_cli_refuses_bad_plant_input_with_one_line(tmp_path):
    from baornn_torch.app import main

    proc = run_console(main, "baornn", "plant=mujoco", "plant.latency_cycles=-2", f"hydra.run.dir={tmp_path}")
    assert proc.returncode == 2
    lines = [line for line in proc.stderr.splitlines() if line.startswith("baornn: error:")]
    assert lines == ["baornn: error: plant.latency_cycles must be a whole number >= 0, got -2"]


@pytest.mark.slow
def test_a_seed_reproduces_a_noisy_closed_loop_run_exactly(iiwa_fused):
    circle, rcm = Circle(), f64(*RCM_POINT)

    def run(noise_seed):
        plant = make_plant(
            "mujoco",
            kinematics=iiwa_fused,
            urdf="urdf/iiwa14.urdf",
            end_frame="iiwa_link_ee",
            rcm_point=RCM_POINT,
            incision_radius=0.005,
            dt=0.01,
            sensor_noise=1e-5,
            latency_cycles=1,
            seed=noise_seed,
        )
        net = UnrolledNetwork(
            baornn_plus(iiwa_fused, rcm, pairs=8, seed=1),
            iterations_per_step=3,
            plant=plant,
            compensation=ServoCompensation.for_period(0.01, 0.015, 0.2, latency_cycles=1),
            hold_steps=20,
        )
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return net(f64(*READY)[None], circle.reference(rcm, 300), circle.start(rcm), lead_in=circle.lead_in(rcm, 300, 100))

    a, b, c = run(5), run(5), run(6)
    assert torch.equal(a.plant["measured"], b.plant["measured"]) and torch.equal(a.theta, b.theta)
    assert not torch.equal(a.plant["measured"], c.plant["measured"])
    assert a.d_perp.max() < 0.005  # the tool stays inside the 5 mm incision


@pytest.mark.slow
def test_a_deferred_record_follows_the_next_command_changes_nothing_and_never_delays_a_stop(iiwa_fused):
    """``baornn-ros`` records each step once the next step's command is out (``defer_records``): step k's
    record comes after command k + 1, the last step's at the loop's end, and the rollout is the in-process
    order's to the bit; a step that calls for a safety stop is recorded at once, before any other command."""
    from baornn_torch.errors import RunInterrupted
    from baornn_torch.rollout import Observer, SafetyMonitor

    circle, steps, events = Circle(), 6, []

    class Logged(Observer):
        def on_step(self, record) -> None:
            events.append(f"R{record.step}")

    def run(defer: bool, safety=None):
        plant = plant_for(iiwa_fused)
        compensation = ServoCompensation.for_period(0.01, 0.015, 0.2)
        net = UnrolledNetwork(paper(iiwa_fused, RCM, 2.5, seed=1), 2, plant=plant, compensation=compensation, safety=safety)
        net.closed_loop.defer_records = defer
        send = plant.command
        plant.command = lambda theta: (events.append("C"), send(theta))
        events.clear()
        out = net(HOME, circle.reference(RCM, steps), circle.start(RCM), observers=[Logged()])
        return out, events[-2 * steps :]

    first, order = run(False)
    assert order == [event for k in range(steps) for event in ("C", f"R{k}")]
    deferred, order = run(True)
    assert order == ["C", "C", "R0", "C", "R1", "C", "R2", "C", "R3", "C", "R4", "R5"]
    for name in ("theta", "tracking_error", "d_perp", "safety_flags"):
        assert torch.equal(getattr(first, name), getattr(deferred, name)), name
    assert first.plant.keys() == deferred.plant.keys()
    for name, recorded in first.plant.items():  # (the fault monitor's residual is NaN where there is none)
        assert torch.equal(recorded.nan_to_num(), deferred.plant[name].nan_to_num()), name
    with warnings.catch_warnings(), pytest.raises(RunInterrupted, match="safety stop at control step 0"):
        warnings.simplefilter("ignore")  # the step's own: it left the 1e-12 m incision
        run(True, SafetyMonitor(incision_radius=1e-12, on_divergence="stop"))  # d⊥ ~1e-10 m: past twice the radius
    assert events[-2:] == ["C", "R0"]
