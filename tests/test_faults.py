"""Faults in the loop (issue 23): each fault's effect on the simulated arm, the monitor's residual and
threshold, detection and its latency, the reactions, the targets on the default circle, and a MuJoCo run
killed with SIGKILL and resumed bit-identically."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
import warnings

import numpy as np
import pytest
import torch

from baornn_torch.errors import ConfigError, RunInterrupted
from baornn_torch.kinematics import PROJECT_ROOT
from baornn_torch.plant.faults import parse_faults

from .conftest import make_config, run_console

pytest.importorskip("mujoco")
CLI = [sys.executable, str(PROJECT_ROOT / "scripts" / "run.py")]  # the baornn console script

LINKS = [f"iiwa_link_{i}" for i in range(8)] + ["iiwa_link_ee"]
PUSH = "{kind:push,at:1.5,duration:0.2,link:iiwa_link_4,force:[0,30,0]}"


def _cfg(*overrides):
    return make_config(
        [
            "plant=mujoco",
            "controller=rcm_jacobian",
            "kinematics.backend=fused",  # what these runs check is in joint space; the fused FK is several times pk's speed
            "logging.tensorboard=false",
            "logging.figures=false",
            "feasibility.check=off",
            *overrides,
        ]
    )


def _run(tmp_path, *overrides):
    from baornn_torch.app import run

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return run(_cfg(*overrides), output_dir=tmp_path)


def _plant(*overrides):
    """The experiment's MuJoCo plant at rest at the home pose, its clock at the path's start."""
    from baornn_torch.experiment import build_experiment

    experiment = build_experiment(_cfg(*overrides))
    plant = experiment.network.plant
    plant.reset(experiment.home)
    plant.origin = 0  # the path starts now (the loop sets it at its first recorded step)
    return plant, experiment.home


# -- the spec ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "entry, message",
    [
        ({"kind": "meteor", "at": 1.0}, "kind must be one of"),
        ({"kind": "push", "at": 1.0, "link": "iiwa_link_9", "force": [0, 1, 0]}, "'iiwa_link_9' is not a link"),
        ({"kind": "push", "at": 1.0, "link": "iiwa_link_4", "force": [0, 1]}, "force must be three numbers"),
        ({"kind": "joint_lock", "at": 1.0, "joint": 8}, "joint number 1..7, got 8"),
        ({"kind": "joint_lock", "at": 1.0, "joint": 0}, "joint number 1..7, got 0"),
        ({"kind": "encoder_stale", "at": -0.1}, "at must be >= 0 s"),
        ({"kind": "command_loss", "at": 1.0, "duration": -1}, "duration must be >= 0 s"),
        ({"kind": "torque_drop", "at": 1.0, "joint": 2, "fraction": 0.0}, "fraction must be in (0, 1], got 0.0"),
        ({"kind": "torque_drop", "at": 1.0, "joint": 2, "fraction": 1.5}, "fraction must be in (0, 1], got 1.5"),
        ({"kind": "encoder_spike", "at": 1.0, "joint": 2}, "needs value"),
        ({"kind": "encoder_stale", "at": 1.0, "joint": 2}, "unknown key(s) ['joint']"),
    ],
)
def test_bad_fault_is_one_line(entry, message):
    with pytest.raises(ConfigError) as error:
        parse_faults([entry], 7, LINKS)
    assert message in str(error.value) and "\n" not in str(error.value)


def test_bad_fault_on_the_command_line_exits_2(tmp_path):
    from baornn_torch.app import main

    done = run_console(
        main, "baornn", "plant=mujoco", "plant.faults=[{kind:push,at:1,link:nowhere,force:[0,1,0]}]", f"hydra.run.dir={tmp_path}"
    )
    assert done.returncode == 2
    assert "'nowhere' is not a link of the plant model" in done.stderr and "Traceback" not in done.stderr


def test_faults_need_a_physics_plant(tmp_path):
    with pytest.raises(ConfigError, match="plant.faults need a physics plant"):
        _run(tmp_path, "plant=kinematic", f"plant.faults=[{PUSH}]")


# -- each fault in the plant ----------------------------------------------------------------------------
def _hold(plant, theta, periods, command=None):
    """Command ``theta`` (or ``command(k)``) for ``periods`` periods → the readings and the true joints, each (periods, m)."""
    readings, true = [], []
    for k in range(periods):
        readings.append(plant.measure()[0].numpy().copy())
        true.append(plant.joints()[0].copy())
        plant.command(theta if command is None else command(k))
        plant.advance()
    return np.array(readings), np.array(true)


def test_encoder_stale_repeats_the_reading_and_spike_jumps_one_reading():
    plant, home = _plant(
        "plant.sensor_noise=1e-5",
        "plant.faults=[{kind:encoder_stale,at:0.05,duration:0.03},{kind:encoder_spike,at:0.12,joint:2,value:0.01}]",
    )
    readings, true = _hold(plant, home, 20)
    assert np.array_equal(readings[5], readings[4]) and np.array_equal(readings[7], readings[4])  # t = 0.05, 0.06, 0.07
    assert not np.array_equal(readings[8], readings[7])  # fresh again at 0.08
    jump = readings - true
    assert abs(jump[12, 1] - 0.01) < 1e-4 and np.abs(jump[[11, 13], 1]).max() < 1e-4  # one reading, joint 2 only
    assert np.abs(np.delete(jump[12], 1)).max() < 1e-4


def test_command_loss_keeps_the_last_command_and_a_lock_holds_its_joint():
    plant, home = _plant("plant.faults=[{kind:command_loss,at:0.1,duration:0.05},{kind:joint_lock,at:0.3,joint:3}]")
    ramp = lambda k: home + 0.002 * k  # noqa: E731  every joint moves 2 mrad per period
    _, true = _hold(plant, home, 60, ramp)
    assert plant.lost_commands == 5
    # the servo kept the command of step 9: the arm stops near it while the ramp goes on
    assert abs(true[15, 0] - float(ramp(9)[0, 0])) < abs(true[15, 0] - float(ramp(14)[0, 0]))
    locked = true[31:, 2]
    assert np.ptp(locked) < 1e-9  # joint 3 stands still from the lock on (its brake)
    assert np.ptp(true[31:, 3]) > 0.03  # the others move on


def test_torque_drop_clips_at_the_fraction_and_a_push_moves_the_link_its_way():
    plant, home = _plant("plant.faults=[{kind:torque_drop,at:0.0,duration:0.2,joint:4,fraction:0.05}]")
    peaks = []
    for _ in range(10):
        plant.command(home)
        peaks.append(plant.advance()["torque"][0, 3].item())
    assert max(peaks) <= 0.05 * 176.0 + 1e-9 and plant.torque_saturated_steps > 0

    import mujoco

    plant, home = _plant("plant.faults=[{kind:push,at:0.0,duration:0.05,link:iiwa_link_4,force:[0,30,0]}]")
    body = plant.faults[0].body
    data = plant._data[0]
    mujoco.mj_kinematics(plant.arm.model, data)
    before = data.xipos[body].copy()
    _hold(plant, home, 3)
    mujoco.mj_kinematics(plant.arm.model, data)
    moved = data.xipos[body] - before
    assert moved[1] > 1e-5 and moved[1] > 3 * np.abs(moved[[0, 2]]).max()  # along the force


# -- the monitor -----------------------------------------------------------------------------------------
@pytest.mark.slow
def test_fault_free_residual_is_exact_and_the_threshold_is_the_noise_s(tmp_path):
    from baornn_torch.experiment import build_experiment

    metrics = _run(tmp_path / "exact", "steps=300")
    residual = np.load(tmp_path / "exact" / "rollout.npz")["residual"]
    assert np.abs(residual).max() < 1e-12  # the servo law is the physics' own, where the servo's model is right
    assert metrics["fault_detections"] == [] and metrics["safety"]["fault_flags"] == 0

    sigma = 2e-5
    metrics = _run(tmp_path / "noisy", "steps=1000", f"plant.sensor_noise={sigma}", "seed=3")
    residual = np.load(tmp_path / "noisy" / "rollout.npz")["residual"]
    assert metrics["fault_threshold_rad"] == pytest.approx(6 * sigma + 1e-6)
    assert metrics["fault_detections"] == []  # 7000 readings, none beyond six σ
    spread = residual[:, 0].std(0)  # N(0, σ²) per joint, less what the level b absorbs
    assert np.all(spread > 0.8 * sigma) and np.all(spread < 1.1 * sigma)
    monitor = build_experiment(_cfg(f"plant.sensor_noise={sigma}", "plant.monitor.sigmas=4")).network.closed_loop.faults.monitor
    assert monitor.threshold == pytest.approx(4 * sigma + 1e-6)


@pytest.mark.slow
def test_no_false_alarm_with_an_unknown_payload(tmp_path):
    metrics = _run(tmp_path, "plant.payload_error=0.3")
    assert metrics["fault_detections"] == [] and metrics["tracking_rms_mm"] < 0.01


@pytest.mark.slow
@pytest.mark.parametrize(
    "fault, kind, latency_ms",
    [
        (PUSH, "deviation", 10.0),
        ("{kind:encoder_stale,at:1.5,duration:0.05}", "stale", 0.0),
        ("{kind:encoder_spike,at:1.5,joint:2,value:0.01}", "outlier", 0.0),
        ("{kind:command_loss,at:1.5,duration:0.05}", "command_loss", 10.0),
        ("{kind:push,at:1.5,duration:0.2,link:iiwa_link_4,force:[30,0,0]}", "deviation", 10.0),
    ],
)
def test_each_fault_is_detected_within_two_periods_and_the_tool_stays_in(tmp_path, fault, kind, latency_ms):
    metrics = _run(tmp_path, "steps=400", f"plant.faults=[{fault}]")
    (record,) = metrics["faults"]
    assert record["observable"] and record["detected"] and record["classified_as"] == kind
    assert record["latency_ms"] == pytest.approx(latency_ms) and record["latency_ms"] <= 20.0
    assert record["d_perp_max_mm"] < 5.0 and record["recovered"] and record["recovery_s"] <= 1.0
    assert metrics["fault_false_alarms"] == 0 and metrics["safety"]["incision_flags"] == 0


@pytest.mark.slow
def test_a_spike_is_rejected_and_a_drop_that_never_binds_is_not_a_detection(tmp_path):
    metrics = _run(
        tmp_path,
        "steps=300",
        "plant.faults=[{kind:encoder_spike,at:1.0,joint:2,value:0.01},{kind:torque_drop,at:2.0,duration:0.5,joint:2,fraction:0.5}]",
    )
    spike, drop = metrics["faults"]
    assert spike["detected"] and spike["classified_as"] == "outlier"
    measured = np.load(tmp_path / "rollout.npz")["measured"]
    # the controller was given the prediction, on the joint's smooth course, not the 0.01 rad jump
    assert abs(measured[100, 0, 1] - (measured[99, 0, 1] + measured[101, 0, 1]) / 2) < 1e-4
    assert drop["observable"] is False and drop["detected"] is False
    assert metrics["safety"]["fault_flags"] == 0  # an outlier held out is not a confirmed fault


@pytest.mark.slow
def test_a_locked_joint_is_taken_out_and_the_circle_goes_on(tmp_path):
    metrics = _run(tmp_path, "plant.faults=[{kind:joint_lock,at:3.0,joint:3}]")  # the default circle, 1000 steps
    (record,) = metrics["faults"]
    assert record["detected"] and record["classified_as"] == "locked_joint" and record["latency_ms"] <= 20.0
    (lock,) = metrics["joints_locked"]
    assert lock["joint"] == 3 and lock["rest_feasible"] is True
    commanded = np.load(tmp_path / "rollout.npz")["commanded"][:, 0, 2]
    assert np.ptp(commanded[lock["step"] :]) == 0.0 and commanded[lock["step"]] == pytest.approx(lock["angle_rad"])
    assert record["d_perp_max_mm"] < 5.0 and record["tracking_rms_during_mm"] < 0.01


@pytest.mark.slow
def test_baornn_plus_goes_on_on_six_joints(tmp_path):
    metrics = _run(
        tmp_path,
        "controller=baornn_plus",
        "controller.pairs=16",
        "controller.iterations_per_step=5",
        "kinematics.backend=fused",
        "plant.faults=[{kind:joint_lock,at:3.0,joint:3}]",
    )
    (record,) = metrics["faults"]
    assert record["classified_as"] == "locked_joint" and record["latency_ms"] <= 20.0
    assert metrics["joints_locked"][0]["rest_feasible"] is True
    assert metrics["safety"]["incision_flags"] == 0 and record["d_perp_max_mm"] < 0.5
    # the curvature probe and the antennae see the six joints left (one-off: 0.0010 mm RMS before, 0.0014 during;
    # 0.078 mm when the antennae still spent a seventh of their length on the locked joint)
    assert record["tracking_rms_during_mm"] < 0.005
    theta = np.load(tmp_path / "rollout.npz")["theta"][:, 0, 2]
    assert np.ptp(theta[metrics["joints_locked"][0]["step"] :]) < 1e-9  # the arm's joint 3 never moved again


@pytest.mark.slow
def test_hold_holds_the_command_while_blind_and_stop_stops_on_a_confirmed_fault(tmp_path):
    metrics = _run(tmp_path / "hold", "steps=300", "safety.on_violation=hold", "plant.faults=[{kind:encoder_stale,at:1.5,duration:0.05}]")
    flags = np.load(tmp_path / "hold" / "rollout.npz")["safety_flags"][:, 0]
    commanded = np.load(tmp_path / "hold" / "rollout.npz")["commanded"][:, 0]
    assert np.nonzero(flags & 256)[0].tolist() == [150, 151, 152, 153, 154]  # the five stale readings
    assert np.ptp(commanded[150:155], axis=0).max() == 0.0 and np.abs(commanded[155] - commanded[154]).max() > 0  # held, then on
    assert np.array_equal(commanded[150], commanded[149])
    assert metrics["faults"][0]["d_perp_max_mm"] < 5.0 and metrics["faults"][0]["recovered"]
    with pytest.raises(RunInterrupted, match="a fault detected"):
        _run(tmp_path / "stop", "steps=300", "safety.on_violation=stop", f"plant.faults=[{PUSH}]")
    stopped = json.loads((tmp_path / "stop" / "metrics.json").read_text())
    # flagged at step 151 (held out), confirmed at 152, which is recorded before the stop
    assert stopped["partial"] and stopped["steps_done"] == 153


@pytest.mark.slow
def test_faults_reach_tensorboard_and_the_figures_with_their_steps(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    # listed out of time order: each is written at its own step
    _run(
        tmp_path,
        "steps=200",
        "logging.tensorboard=true",
        "logging.figures=true",
        f"plant.faults=[{{kind:joint_lock,at:1.8,joint:3}},{PUSH}]",
    )
    assert (tmp_path / "figures" / "h_faults.png").stat().st_size > 10_000  # the timeline of residual, d⊥ and tracking
    events = EventAccumulator(str(tmp_path / "tb")).Reload()
    assert [e.step for e in events.Scalars("faults/injected")] == [150, 180]
    assert [e.step for e in events.Scalars("faults/detected")] == [151]


# -- a run that resumes -----------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("feedback", ["compensate", "invert"])
def test_a_mujoco_run_killed_mid_run_resumes_bit_identically(tmp_path, feedback):
    """The console script killed (SIGKILL) after its first checkpoint, resumed, equals the run never killed to the
    last bit. The run never killed and the resumption run in this process (a program's start is 5 to 7 s of
    imports here): the same code as the console script's, whose own start is the killed run's."""
    from baornn_torch.app import run

    # 7 s: the push (3 s) and the lock (6 s) come after the first checkpoint (1 s), where the run is killed
    args = [
        "plant=mujoco",
        "controller=rcm_jacobian",
        "kinematics.backend=fused",
        "steps=700",
        "checkpoint_every=100",
        "plant.sensor_noise=1e-5",
        "plant.latency_cycles=1",
        "logging.figures=false",
        "logging.tensorboard=false",
        "feasibility.check=off",
        f"plant.feedback={feedback}",
        "plant.faults=[{kind:encoder_spike,at:0.5,joint:2,value:0.01},{kind:push,at:3.0,duration:0.2,link:iiwa_link_4,force:[0,30,0]},"
        "{kind:joint_lock,at:6.0,joint:3}]",
    ]
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        first = run(make_config(args), output_dir=whole)
    process = subprocess.Popen(
        [*CLI, *args, f"hydra.run.dir={killed}"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=PROJECT_ROOT
    )
    deadline = time.time() + 300
    while not (killed / "checkpoint.pt").exists() and time.time() < deadline and process.poll() is None:
        time.sleep(0.05)
    os.kill(process.pid, signal.SIGKILL)
    process.wait()
    steps_done = torch.load(killed / "checkpoint.pt", weights_only=False)["steps_done"]
    assert 100 <= steps_done < 700  # killed mid-run
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        resumed = run(make_config([f"resume={killed}"]))
    a, b = np.load(whole / "rollout.npz"), np.load(killed / "rollout.npz")
    assert a.files == b.files
    for name in a.files:
        assert np.array_equal(a[name], b[name], equal_nan=True), name
    assert json.loads((killed / "metrics.json").read_text())["resumed"]
    assert resumed["resumed"] and resumed["faults"] == first["faults"] and resumed["fault_detections"] == first["fault_detections"]
    assert math.isfinite(resumed["tracking_rms_mm"])


# -- the servo law's inverse (plant.feedback=invert) -----------------------------------------------------
def test_the_servo_law_is_the_plants_and_its_inverse_reaches_the_pose():
    from baornn_torch.plant.servo_law import ServoLaw

    plant, home = _plant()
    law = ServoLaw(plant.kp, plant.kd, plant.ki, plant.dt, plant.substeps, plant.lookahead)
    law.reset(home.numpy())
    t = np.arange(1, 61)[:, None, None] * plant.dt
    phase = np.arange(7)[None, None, :]
    wanted = home.numpy() + 0.02 * np.sin(2 * np.pi * 0.5 * t + phase) - 0.02 * np.sin(phase)  # every joint on a 0.5 Hz wave from rest
    worst = 0.0
    for pose in wanted:
        command = law.invert(pose)
        np.testing.assert_allclose(law.reach(command), pose, atol=1e-12)  # the inverse and its forward
        plant.command(torch.as_tensor(command))
        law.send(command)
        arm = plant.advance()["theta"].numpy()
        worst = max(worst, float(np.abs(arm - pose).max()))
    assert worst < 1e-9  # the simulated arm is where the law's inverse put it: the law is the servo's


@pytest.mark.slow
def test_inverted_commands_lead_the_servo_lag_on_the_spiral(tmp_path):
    plain = _run(
        tmp_path / "compensate",
        "experiment=clinical_spiral",
        "controller=rcm_jacobian",
        "plant=mujoco",
        "kinematics.backend=fused",
        "plant.feedback=compensate",
    )
    led = _run(tmp_path / "invert", "experiment=clinical_spiral", "controller=rcm_jacobian", "plant=mujoco", "kinematics.backend=fused")
    assert led["feedback"] == "invert"  # the plant's default
    kinematic = _run(
        tmp_path / "kinematic", "experiment=clinical_spiral", "controller=rcm_jacobian", "plant=kinematic", "kinematics.backend=fused"
    )
    # the servo lag (0.05 mm) is gone: the physics run tracks as the kinematic one does (0.025 mm)
    assert plain["tracking_max_mm"] > 0.04 and led["tracking_max_mm"] <= kinematic["tracking_max_mm"]
    assert led["command_limit_violations"] == 0 and led["fault_detections"] == []


@pytest.mark.slow
def test_with_tool_mass_the_servo_does_not_know_the_inverse_leads_without_overshoot(tmp_path):
    # the compensation's offset counters a slow error the law leaves out (the payload's sag): sent outside
    # the inverse, as the slow signal it is. Led dead-beat through it, this row overshot to 0.055 mm with 830
    # clamped commands (the 2026-12-17 invert rows), against compensate's 0.014 mm
    common = ("controller=rcm_jacobian", "plant=mujoco", "plant.payload_error=0.3", "kinematics.backend=fused", "logging.figures=false")
    plain = _run(tmp_path / "compensate", *common, "plant.feedback=compensate")
    led = _run(tmp_path / "invert", *common)  # the plant's default
    assert led["tracking_max_mm"] <= plain["tracking_max_mm"] and led["rcm_max_mm"] <= plain["rcm_max_mm"]
    assert led["command_clamped_steps"] == 0 and led["compensation_max_offset_rad"] > 0.01  # the sag, countered


# -- the loop's own FK ------------------------------------------------------------------------------------
@pytest.mark.slow
def test_the_measured_tools_fk_is_the_last_steps_where_the_reading_is_that_state(tmp_path, monkeypatch):
    """The loop's check of the measured tool takes the FK of the state the last step ended on where the reading
    is that state (one FK fewer a step, 0.18 ms on 2 cores), and computes it where the reading differs (the
    encoders' noise): either way the run is what computing it at every step gives, to the last bit."""
    from baornn_torch.rollout.closed_loop import ClosedLoop

    computed = ClosedLoop._points_measured
    reused: list[bool] = []

    def counting(self, measured):
        ended = self._ended_at
        points = computed(self, measured)
        reused.append(ended is not None and points[0] is ended[1])
        return points

    monkeypatch.setattr(ClosedLoop, "_points_measured", counting)
    runs = {}
    for name, extra in (("exact", []), ("noisy", ["plant.sensor_noise=1e-5"])):
        _run(tmp_path / name, "steps=300", *extra)
        runs[name], reused[:] = list(reused), []
    assert len(runs["exact"]) == 300 and sum(runs["exact"]) == 299  # every step but the first: the reading is the arm's state
    assert len(runs["noisy"]) == 300 and sum(runs["noisy"]) == 0  # noise on every reading: computed every time
    monkeypatch.setattr(ClosedLoop, "_points_measured", lambda self, measured: self.tool_points(measured))
    _run(tmp_path / "always", "steps=300")
    reused_run, always = np.load(tmp_path / "exact" / "rollout.npz"), np.load(tmp_path / "always" / "rollout.npz")
    for name in always.files:
        assert np.array_equal(reused_run[name], always[name], equal_nan=True), name
