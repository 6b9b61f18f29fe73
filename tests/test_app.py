"""The CLI end to end in a subprocess: results on disk, TensorBoard events, a multirun and its summary."""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from baornn_torch.kinematics import PROJECT_ROOT, build_kinematics
from baornn_torch.pipeline import PathToJoints
from baornn_torch.presets import compose
from baornn_torch.trajectories import Circle

from .conftest import RCM_POINT, READY, f64

METRIC_KEYS = {
    "tracking_rms_mm",
    "tracking_max_mm",
    "rcm_rms_mm",
    "rcm_max_mm",
    "kappa_min",
    "kappa_max",
    "joint_limit_violations",
    "incision_violation_steps",
    "settle",
    "steps",
    "trials",
    "iterations_per_step",
    "wall_s",
    "per_trial",
}
PANELS = {"a_tool_path", "b_joint_angles", "c_task_space", "d_tracking_error", "e_rcm_distance", "f_arm_snapshots"}


def cli(*args, timeout=300):
    env = dict(os.environ, PYTHONPATH=str(PROJECT_ROOT))
    return subprocess.run(
        [sys.executable, str(PROJECT_ROOT / "scripts" / "run.py"), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
        cwd=PROJECT_ROOT,
    )


@pytest.mark.slow
def test_cli_run_writes_every_result(tmp_path):
    run_dir = tmp_path / "run"
    proc = cli("steps=12", "trials=2", "controller.iterations_per_step=2", "logging.histogram_every=5", f"hydra.run.dir={run_dir}")
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert METRIC_KEYS <= set(metrics)
    assert metrics["steps"] == 12 and metrics["trials"] == 2 and metrics["partial"] is False
    assert len(metrics["per_trial"]["rcm_max_mm"]) == 2
    assert set(metrics["settle"]) >= {"iterations", "tracking_mm", "rcm_mm"}
    data = np.load(run_dir / "rollout.npz")
    assert data["theta"].shape == (12, 2, 7) and data["tip"].shape == (12, 2, 3)
    for key in ("reference", "d_perp", "kappa", "g"):
        assert data[key].shape[:2] == (12, 2)
    # the file agrees with the metrics it came with
    assert np.sqrt(np.mean(data["d_perp"] ** 2)) * 1e3 == pytest.approx(metrics["rcm_rms_mm"], rel=1e-9)
    assert {p.stem for p in (run_dir / "figures").glob("*.png")} == PANELS

    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(run_dir / "tb"), size_guidance={"scalars": 0, "images": 0, "histograms": 0})
    acc.Reload()
    tags = acc.Tags()
    assert len(acc.Scalars("tracking_error_mm/mean")) == 12
    assert len(acc.Scalars("d_perp_mm/max")) == 12
    assert {"kappa/mean", "g/mean", "acceptance_rate/mean"} <= set(tags["scalars"])
    assert len(acc.Histograms("hist/d_perp_mm")) == 3  # steps 0, 5, 10
    assert {t.removeprefix("figures/") for t in tags["images"] if t.startswith("figures/")} == PANELS
    # TensorBoard holds the pictures as saved, not a second drawing of the figures
    assert acc.Images("figures/a_tool_path")[0].encoded_image_string == (run_dir / "figures" / "a_tool_path.png").read_bytes()
    last = acc.Scalars("d_perp_mm/max")[-1]
    assert last.value == pytest.approx(data["d_perp"][-1].max() * 1e3, rel=1e-5)


@pytest.mark.slow
def test_cli_bad_override_prints_one_line_and_fails(tmp_path):
    proc = cli("controller.rcm_weight=-2", f"hydra.run.dir={tmp_path}")
    assert proc.returncode != 0
    lines = [line for line in proc.stderr.splitlines() if line.startswith("baornn: error")]
    assert lines == ["baornn: error: controller.rcm_weight (Λ) must be finite and >= 0, got -2.0"]
    assert "Traceback" not in proc.stderr


#: Hydra's launchers a sweep runs under: in this process (basic), in processes on this machine (joblib, the
#: cluster extra), and as submitit jobs (submitit_local: submitit_slurm's launcher, run here without SLURM)
LAUNCHERS = {
    "basic": [],
    "joblib": ["hydra/launcher=joblib", "hydra.launcher.n_jobs=2"],
    "submitit_local": ["hydra/launcher=submitit_local", "hydra.launcher.timeout_min=10"],
}


@pytest.mark.slow
@pytest.mark.parametrize("launcher", list(LAUNCHERS))
def test_multirun_and_summary(tmp_path, launcher):
    sweep = tmp_path / "sweep"
    proc = cli(
        "-m",
        "steps=6",
        "controller.iterations_per_step=1",
        "controller.rcm_weight=0,2.5",
        "logging.figures=false",
        f"hydra.sweep.dir={sweep}",
        *LAUNCHERS[launcher],
    )
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in sweep.iterdir() if p.is_dir() and not p.name.startswith(".")) == ["0", "1"]
    weights = sorted(json.loads((sweep / job / "metrics.json").read_text())["rcm_weight"] for job in ("0", "1"))
    assert weights == [0.0, 2.5]  # each job ran its own override, whatever process it ran in
    env = dict(os.environ, PYTHONPATH=str(PROJECT_ROOT))
    out = subprocess.run(
        [sys.executable, str(PROJECT_ROOT / "scripts" / "summarize.py"), str(sweep)], capture_output=True, text=True, env=env, timeout=120
    )
    assert out.returncode == 0, out.stderr
    table = (sweep / "summary.md").read_text().splitlines()
    assert len(table) == 4  # header, rule, two jobs
    assert "controller.rcm_weight=2.5" in table[3]
    csv_rows = (sweep / "summary.csv").read_text().strip().splitlines()
    assert len(csv_rows) == 3 and (sweep / "summary.png").exists()


def test_the_docs_slurm_sweep_composes_for_submitit_slurm():
    """The SLURM sweep the docs show (no SLURM here): its overrides compose into submitit's SLURM launcher
    with the partition, resources and sweep it names."""
    from hydra import compose, initialize_config_dir
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from baornn_torch.config import register_configs

    text = (PROJECT_ROOT / "docs" / "cli.md").read_text().replace("\\\n", " ")
    (command,) = [line.split() for line in text.splitlines() if "hydra/launcher=submitit_slurm" in line and line.startswith("baornn")]
    assert command[:2] == ["baornn", "-m"]
    overrides = OverridesParser.create().parse_overrides(command[2:])
    swept = {o.get_key_element(): list(o.sweep_string_iterator()) for o in overrides if o.is_sweep_override()}
    assert math.prod(len(values) for values in swept.values()) == 24  # Λ × path × seed: one SLURM job each
    first_job = [f"{o.get_key_element()}={swept[o.get_key_element()][0]}" if o.is_sweep_override() else o.input_line for o in overrides]
    register_configs()
    with initialize_config_dir(version_base="1.3", config_dir=str(PROJECT_ROOT / "conf")):
        cfg = compose(config_name="config", overrides=first_job, return_hydra_config=True)
    launcher = cfg.hydra.launcher
    assert launcher._target_.endswith("submitit_launcher.SlurmLauncher")
    assert (launcher.partition, launcher.cpus_per_task, launcher.mem_gb, launcher.timeout_min) == ("cpu", 2, 8, 60)
    assert (cfg.controller.rcm_weight, cfg.trajectory.kind, cfg.seed) == (0, "circle", 0)


@pytest.mark.parametrize(
    "plus",
    [{}, dict(pairs=8, adaptive_step=True, predictive=True, self_motion_filter=True, shaped_antennae=True)],
    ids=["paper", "baornn_plus"],
)
def test_cell_inside_a_larger_pipeline(plus):
    class Planner(torch.nn.Module):
        """A toy upstream stage (an offset in the patient frame) feeding the BAORNN layer."""

        def __init__(self, follower):
            super().__init__()
            self.offset = torch.nn.Parameter(torch.zeros(3))
            self.follower = follower

        def forward(self, paths, state):
            return self.follower(paths + self.offset, state)

    rcm = f64(*RCM_POINT)
    kin = build_kinematics("urdf/iiwa14.urdf")  # its own: .float() below converts in place
    model = Planner(PathToJoints(compose(kin, rcm, rcm_weight=2.5, seed=0, **plus), iterations_per_step=5)).float()
    assert model.follower.cell.kinematics.lower.dtype == torch.float32
    path = Circle().reference(rcm, 8).float()
    paths = path.unsqueeze(0).expand(3, -1, -1)
    with torch.inference_mode():
        joints, state = model(paths[:, :4], f64(*READY).float().repeat(3, 1))
        more, state = model(paths[:, 4:], state)  # the state carries over between chunks
    assert joints.shape == (3, 4, 7) and more.shape == (3, 4, 7) and joints.dtype == torch.float32
    lower, upper = model.follower.cell.kinematics.lower, model.follower.cell.kinematics.upper
    assert ((more >= lower) & (more <= upper)).all()
    assert torch.isfinite(state.g).all()
    assert (state.antennae is not None) == bool(plus)  # BAORNN+ shapes its antennae per point, in float32 too


def test_tensorboard_scalar_windows_keep_every_spike(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from baornn_torch.errors import ConfigError
    from baornn_torch.logging import TensorBoardObserver
    from baornn_torch.rollout import StepRecord

    with pytest.raises(ConfigError, match="logging.scalar_every must be an integer >= 1, got 0"):
        TensorBoardObserver(tmp_path / "bad", scalar_every=0)
    obs = TensorBoardObserver(tmp_path / "tb", histogram_every=100, scalar_every=5)
    zeros = torch.zeros(2, dtype=torch.float64)
    for step in range(12):
        track = torch.full((2,), 1e-6, dtype=torch.float64)
        if step == 2:
            track[1] = 1e-3  # a 1 mm spike inside the first window
        flags = torch.tensor([1 if step in (1, 3) else 0, 0])  # incision bit, trial 0
        obs.on_step(StepRecord(step, None, None, None, track, zeros, zeros, zeros, zeros + 1, flags))
    obs.close()  # writes the last, shorter window (steps 10–11)
    acc = EventAccumulator(str(tmp_path / "tb"), size_guidance={"scalars": 0})
    acc.Reload()
    peak = acc.Scalars("tracking_error_mm/max")
    assert [e.step for e in peak] == [4, 9, 11]
    assert peak[0].value == pytest.approx(1.0) and peak[1].value == pytest.approx(1e-3)
    # mean over the window's 5 steps × 2 trials: one 1 mm sample and nine 0.001 mm ones
    assert acc.Scalars("tracking_error_mm/mean")[0].value == pytest.approx((1.0 + 9e-3) / 10)
    assert [e.value for e in acc.Scalars("safety/incision_violations")] == [2.0, 0.0, 0.0]
