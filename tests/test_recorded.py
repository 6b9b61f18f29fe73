"""Recorded tip paths from a file (``trajectory=file``): the formats, the resampling, the filter, the
placement, the checks before a run, and the shipped recording replayed."""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest
import torch

from baornn_torch.errors import ConfigError
from baornn_torch.kinematics import PROJECT_ROOT
from baornn_torch.recorded import Recorded, from_file, low_pass, read_recording

from .conftest import make_config, run_console

RECORDING = PROJECT_ROOT / "baornn_torch/data/recordings/needle_driving.csv"
RCM = [0.55, 0.0, 0.35]


def _wave(t):
    """A smooth test path [mm], offsets from the port."""
    return np.stack([10 * np.sin(1.3 * t), 6 * np.cos(0.7 * t) - 6, -100 + 4 * np.sin(0.9 * t)], axis=-1)


def _csv(path, t, points, header="t_s,x_mm,y_mm,z_mm"):
    rows = [header] if header else []
    rows += [f"{a:.9f},{x:.9f},{y:.9f},{z:.9f}" for a, (x, y, z) in zip(t, points, strict=True)]
    path.write_text("\n".join(rows) + "\n")
    return path


def test_every_format_gives_the_same_path(tmp_path):
    t = np.arange(60) / 30.0
    mm = _wave(t)
    csv = _csv(tmp_path / "a.csv", t, mm)
    txt = tmp_path / "b.txt"
    txt.write_text("# x y z in mm, 30 Hz\n" + "\n".join(" ".join(f"{v:.9f}" for v in row) for row in mm) + "\n")
    np.save(tmp_path / "c.npy", np.column_stack([t, mm]))
    np.savez(tmp_path / "d.npz", points=mm, time=t)
    paths = [
        from_file(csv, units="mm"),
        from_file(txt, units="mm", rate=30.0),
        from_file(tmp_path / "c.npy", units="mm"),
        from_file(tmp_path / "d.npz", units="mm"),
    ]
    s = torch.linspace(-0.1, 1.1, 57, dtype=torch.float64)
    first = paths[0].offsets(s)
    for path in paths[1:]:
        assert torch.allclose(path.offsets(s), first, atol=1e-12)
    assert paths[0].recording.duration == pytest.approx(59 / 30)
    assert np.allclose(paths[0].points, mm * 1e-3)


def test_a_wide_log_is_read_by_its_column_names_or_indices(tmp_path):
    # 76 columns, as a surgical-kinematics recording has; the tip's x, y, z in columns 38–40, time in 0
    t = np.arange(40) / 30.0
    table = np.random.default_rng(0).normal(size=(40, 76))
    table[:, 0], table[:, 38:41] = t, _wave(t) * 1e-3
    names = ["time"] + [f"c{i}" for i in range(1, 76)]
    names[38:41] = ["tip_x", "tip_y", "tip_z"]
    wide = tmp_path / "wide.csv"
    wide.write_text(",".join(names) + "\n" + "\n".join(",".join(f"{v:.12g}" for v in row) for row in table) + "\n")
    by_name = read_recording(wide, columns=["tip_x", "tip_y", "tip_z"], time_column="time")
    by_index = read_recording(wide, columns=[38, 39, 40], time_column=0)
    assert np.allclose(by_name.points, _wave(t) * 1e-3) and np.array_equal(by_name.points, by_index.points)
    with pytest.raises(ConfigError, match=r"wide.csv has 76 columns: give trajectory.columns=\[x, y, z\]"):
        read_recording(wide)
    with pytest.raises(ConfigError, match=r"column 80 for z is out of range: wide.csv has columns 0..75"):
        read_recording(wide, columns=[38, 39, 80], time_column=0)
    with pytest.raises(ConfigError, match=r"no column named 'tip_w' for z; its columns are time, c1"):
        read_recording(wide, columns=["tip_x", "tip_y", "tip_w"], time_column="time")


def test_a_recording_in_another_frame_is_placed_by_rotation_and_offset(tmp_path):
    t = np.arange(10) / 10.0
    points = np.column_stack([t, 2 * t, np.zeros_like(t)])  # [m]
    path = _csv(tmp_path / "p.csv", t, points, header=None)
    turn = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # 90° about z
    port = read_recording(path, rotation=turn, offset=[0.0, 0.0, -0.1])
    assert np.allclose(port.points, np.column_stack([-2 * t, t, np.full_like(t, -0.1)]))
    base = read_recording(path, frame="base", offset=[0.5, 0.0, 0.3], rcm_point=RCM)  # points in the base frame
    assert np.allclose(base.points + RCM, points + [0.5, 0.0, 0.3])
    with pytest.raises(ConfigError, match=r"trajectory.rotation must be a 3×3 rotation matrix"):
        read_recording(path, rotation=[[1, 0, 0], [0, 1, 0], [0, 0, -1]])  # a reflection


def test_resampling_passes_through_every_recorded_point_and_keeps_the_velocity_continuous(tmp_path):
    t = np.arange(91) / 30.0  # 3 s at 30 Hz
    recorded = from_file(_csv(tmp_path / "w.csv", t, _wave(t)), units="mm")
    assert np.abs(recorded.at(t) - _wave(t) * 1e-3).max() < 1e-9  # through every recorded point
    # on the run's 100 Hz clock (span 3 s, 300 steps): step k is at k/100 s; every 10th step is a recorded sample
    reference = recorded.reference(torch.tensor(RCM, dtype=torch.float64), 300) - torch.tensor(RCM, dtype=torch.float64)
    assert float((reference[29::30] - torch.as_tensor(_wave(t[9::9]) * 1e-3)).abs().max()) < 1e-9
    # C¹ (C² in fact) at the knots: the velocity from either side of each knot agrees
    knots = t[1:-1]
    h = 1e-7
    left = (recorded.at(knots) - recorded.at(knots - h)) / h
    right = (recorded.at(knots + h) - recorded.at(knots)) / h
    assert np.abs(left - right).max() < 1e-5  # m/s; a polyline's would differ by its slope changes, ~1e-3
    # and it is close to the motion recorded: within 2 µm of the smooth wave between its samples
    fine = np.linspace(0.2, 2.8, 500)
    assert np.abs(recorded.at(fine) - _wave(fine) * 1e-3).max() < 2e-6
    # past the ends, along the end tangents
    after = recorded.at(np.array([t[-1] + 0.5]))[0]
    assert np.allclose(after, recorded.at(t[-1:])[0] + 0.5 * recorded._end_velocity)


def test_the_low_pass_takes_out_noise_without_lag():
    rate, t = 30.0, np.arange(300) / 30.0
    slow = np.sin(2 * np.pi * 0.5 * t)
    noisy = slow + 0.2 * np.sin(2 * np.pi * 12 * t)
    out = low_pass(np.column_stack([noisy] * 3), rate, 4.0)[:, 0]
    inner = slice(30, 270)
    # 12 Hz gone (> 95 %), 0.5 Hz kept, and no lag: a lag of one sample would leave 0.1 here
    assert np.abs(out[inner] - slow[inner]).max() < 0.01
    with pytest.raises(ConfigError, match=r"trajectory.smooth must be a cut-off in \(0, 15\) Hz"):
        low_pass(np.zeros((10, 3)), rate, 20.0)


def _cfg(*overrides):
    return make_config(["logging.tensorboard=false", "logging.figures=false", "kinematics.backend=fused", *overrides])


def _bad(tmp_path):
    t = np.arange(30) / 30.0
    good = _wave(t)
    cases = {}
    cases["missing"] = ([f"trajectory.path={tmp_path / 'nowhere.csv'}"], "trajectory.path not found: ")
    (tmp_path / "log.xlsx").write_text("x")
    cases["format"] = ([f"trajectory.path={tmp_path / 'log.xlsx'}"], r"log.xlsx: unknown format '.xlsx'; one of .csv, .txt, .npy, .npz")
    nan = good.copy()
    nan[7, 1] = np.nan
    cases["nan"] = ([f"trajectory.path={_csv(tmp_path / 'nan.csv', t, nan)}"], r"nan.csv: row 8 is not finite: \[")
    back = t.copy()
    back[12] = back[11]
    cases["time"] = ([f"trajectory.path={_csv(tmp_path / 'back.csv', back, good)}"], r"back.csv: time does not increase at row 13: 0.3666")
    cases["few"] = (
        [f"trajectory.path={_csv(tmp_path / 'few.csv', t[:3], good[:3])}"],
        r"few.csv has 3 point\(s\): a cubic path needs at least 4",
    )
    cases["column"] = (
        [f"trajectory.path={_csv(tmp_path / 'ok.csv', t, good)}", "trajectory.columns=[1,2,7]", "trajectory.time_column=0"],
        r"column 7 for z is out of range: ok.csv has columns 0..3",
    )
    cases["text"] = (
        [f"trajectory.path={_csv(tmp_path / 'ok.csv', t, good)}", "trajectory.units=inch"],
        r"trajectory.units must be one of \['m', 'mm'\], got 'inch'",
    )
    return cases


@pytest.mark.parametrize("case", ["missing", "format", "nan", "time", "few", "column", "text"])
def test_each_bad_recording_is_one_line_before_the_run(tmp_path, case):
    from baornn_torch.experiment import build_experiment

    overrides, message = _bad(tmp_path)[case]
    with pytest.raises(ConfigError, match=message) as caught:
        build_experiment(_cfg("trajectory=file", "trajectory.units=mm", *overrides))
    assert "\n" not in str(caught.value)


def test_a_bad_recording_exits_2_with_one_line_and_writes_no_results(tmp_path):
    overrides, _ = _bad(tmp_path)["time"]
    out = tmp_path / "run"
    from baornn_torch.app import main

    proc = run_console(main, "baornn", "trajectory=file", "trajectory.units=mm", *overrides, f"hydra.run.dir={out}")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert [line for line in proc.stderr.splitlines() if line.startswith("baornn: error:")] == [
        "baornn: error: trajectory.path back.csv: time does not increase at row 13: 0.366666667 s after 0.366666667 s"
    ]
    assert not (out / "metrics.json").exists() and not (out / "rollout.npz").exists() and not (out / "config.yaml").exists()


def _run(tmp_path, *overrides):
    from baornn_torch.app import run

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return run(_cfg(*overrides), output_dir=tmp_path)


@pytest.mark.slow
def test_a_hand_written_csv_in_mm_at_30_hz_runs_for_its_own_length(tmp_path, capfd):
    t = np.arange(91) / 30.0
    path = _csv(tmp_path / "hand.csv", t, _wave(t))
    metrics = _run(tmp_path / "run", "trajectory=file", f"trajectory.path={path}", "trajectory.units=mm", "controller=rcm_jacobian")
    assert metrics["steps"] == 300  # 3 s at dt = 0.01 s
    assert metrics["tracking_max_mm"] < 0.01 and metrics["incision_violation_steps"] == 0
    saved = (tmp_path / "run" / "config.yaml").read_text()
    assert "steps: 300" in saved  # the run's length is in its saved config, so a resumed run keeps it
    assert "the path needs joint" not in capfd.readouterr().err


def test_a_path_faster_than_the_arm_is_warned_with_its_step_and_speed(tmp_path, capfd):
    t = np.arange(90) / 30.0
    x = np.where(t < 2, 10 * t, 20 + 300 * (t - 2)) - 10  # mm: 10 mm/s, then 300 mm/s
    path = _csv(tmp_path / "fast.csv", t, np.column_stack([x, 0 * t, -100 + 0 * t]))
    from baornn_torch.experiment import build_experiment, preflight

    cfg = _cfg("trajectory=file", f"trajectory.path={path}", "trajectory.units=mm", "controller=rcm_jacobian")
    record = preflight(cfg, build_experiment(cfg))
    fast = record["too_fast"]
    assert 195 <= fast["step"] <= 215 and fast["needed_rad_s"] > fast["limit_rad_s"]
    err = capfd.readouterr().err
    assert f"baornn: warning: step {fast['step']}: the path needs joint {fast['joint']} at " in err and "above its θ̇_max" in err


@pytest.mark.slow
def test_the_shipped_recording_is_followed_to_the_targets(tmp_path):
    metrics = _run(tmp_path / "kinematic", "experiment=recorded_path")
    assert metrics["steps"] == 900 and metrics["experiment"] == "recorded_path"
    assert metrics["tracking_max_mm"] <= 0.01 and metrics["rcm_max_mm"] <= 0.01 and metrics["incision_violation_steps"] == 0
    # the MuJoCo plant, its first 3 s
    metrics = _run(tmp_path / "mujoco", "experiment=recorded_path", "plant=mujoco", "steps=300")
    assert metrics["tracking_max_mm"] <= 0.03 and metrics["rcm_max_mm"] <= 0.03 and metrics["incision_violation_steps"] == 0


@pytest.mark.slow
def test_the_recording_is_the_app_s_path_and_moves_with_a_breathing_port(tmp_path):
    from baornn_torch.experiment import build_experiment

    cfg = _cfg("experiment=recorded_path", "steps=120")
    experiment = build_experiment(cfg)
    own = from_file(RECORDING, units="mm", smooth=5.0, span=1.2)
    rcm = torch.tensor(RCM, dtype=torch.float64)
    assert isinstance(own, Recorded) and torch.allclose(experiment.reference[:, 0], own.reference(rcm, 120))
    # a moving port carries the recorded path with the tissue (scene.path_frame=body), as it does the circle
    moving = build_experiment(_cfg("experiment=recorded_path", "steps=120", "scene.port_motion.kind=breathing"))
    shift = moving.reference[:, 0] - experiment.reference[:, 0]
    assert torch.allclose(shift, moving.port.steps[:, 0] - rcm) and float(shift.abs().max()) > 1e-3
    metrics = _run(tmp_path, "experiment=recorded_path", "steps=120", "scene.port_motion.kind=breathing", "controller=rcm_jacobian")
    assert metrics["incision_violation_steps"] == 0 and not math.isnan(metrics["tracking_max_mm"])
    assert json.loads((tmp_path / "metrics.json").read_text())["steps"] == 120
