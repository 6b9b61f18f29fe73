"""Safety monitor, runs that lose nothing (partial results on a signal, checkpoint and resume), memory."""

import json
import os
import signal
import subprocess
import sys
import time
import tracemalloc

import numpy as np
import pytest
import torch

from baornn_torch import Circle, UnrolledNetwork
from baornn_torch.errors import RunInterrupted
from baornn_torch.kinematics import PROJECT_ROOT
from baornn_torch.presets import compose
from baornn_torch.rollout import HELD, INCISION, Recorder, SafetyMonitor

from .conftest import RCM_POINT, READY, f64, make_config

RCM = f64(*RCM_POINT)


def monitored(iiwa_fused, policy, weight=0.0, steps=40):
    cell = compose(iiwa_fused, RCM, rcm_weight=weight, seed=0)
    net = UnrolledNetwork(cell, iterations_per_step=3, safety=SafetyMonitor(0.005, on_violation=policy))
    circle = Circle()
    recorder = Recorder()
    try:
        net(f64(*READY)[None], circle.reference(RCM, steps), circle.start(RCM), recorder=recorder)
    except RunInterrupted as stop:
        return recorder, stop
    return recorder, None


@pytest.mark.slow
def test_hold_keeps_the_arm_still_until_the_constraint_holds_again(iiwa_fused):
    recorder, _ = monitored(iiwa_fused, "hold")  # Λ = 0: the tool drifts out of the incision
    out = recorder.rollout()
    held = (out.safety_flags[:, 0] & HELD) > 0
    assert held.any()
    theta = out.theta[:, 0]
    for k in torch.nonzero(held).flatten().tolist():
        previous = theta[k - 1] if k > 0 else out.theta_settled[0]
        assert torch.equal(theta[k], previous)  # the executed pose does not move while held
    assert (out.d_perp[~held] <= 0.005).all()  # every pose the arm moved to was inside the incision


def test_stop_raises_and_keeps_the_steps_done(iiwa_fused):
    recorder, stop = monitored(iiwa_fused, "stop")
    assert isinstance(stop, RunInterrupted) and "safety stop at control step" in str(stop)
    out = recorder.rollout()
    assert 0 < out.steps_done < 40
    assert (out.safety_flags[out.steps_done - 1] & INCISION).any()


@pytest.mark.slow
def test_warn_flags_without_changing_the_motion(iiwa_fused):
    with pytest.warns(UserWarning, match="left the incision"):
        warned, _ = monitored(iiwa_fused, "warn")
    plain = UnrolledNetwork(compose(iiwa_fused, RCM, rcm_weight=0.0, seed=0), iterations_per_step=3)
    out = plain(f64(*READY)[None], Circle().reference(RCM, 40), Circle().start(RCM))
    assert torch.equal(warned.rollout().theta, out.theta)
    assert (warned.rollout().safety_flags & INCISION).any()


def _cli(*args, **kw):
    env = dict(os.environ, PYTHONPATH=str(PROJECT_ROOT))
    return subprocess.Popen(
        [sys.executable, str(PROJECT_ROOT / "scripts" / "run.py"), *args],
        env=env,
        cwd=PROJECT_ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


#: long enough that a SIGTERM 0.5 s after the first checkpoint lands mid-run (about 200 steps in, on 2 cores)
RUN = [
    "steps=1500",
    "controller.iterations_per_step=2",
    "controller.rcm_weight=2.5",
    "logging.figures=false",
    "logging.tensorboard=false",
    "checkpoint_every=25",
    "seed=3",
]


def _run_here(*overrides, output_dir=None) -> dict:
    """A run in this process, as the console script runs it (``app.run`` of the composed config)."""
    from baornn_torch.app import run

    return run(make_config(overrides), output_dir=output_dir)


@pytest.mark.slow
def test_killed_run_leaves_partial_results_and_resumes_bit_identically(tmp_path):
    """The console script stopped by SIGTERM mid-run keeps what it did; resumed by the console script
    (``resume=DIR``), it equals the run never stopped to the last bit. That run is in this process (a program's
    start is 5 to 7 s of imports here); the MuJoCo runs killed and resumed resume in process."""
    killed, full = tmp_path / "killed", tmp_path / "full"
    _run_here(*RUN, output_dir=full)
    proc = _cli(*RUN, f"hydra.run.dir={killed}")
    deadline = time.time() + 240
    while not (killed / "checkpoint.pt").exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=120)
    assert proc.returncode != 0, "the run finished before it could be killed"
    metrics = json.loads((killed / "metrics.json").read_text())
    assert metrics["partial"] is True and 0 < metrics["steps_done"] < 1500
    assert "SIGTERM" in metrics["error"]
    data = np.load(killed / "rollout.npz")
    assert int(data["steps_done"]) == metrics["steps_done"]
    assert np.isfinite(data["theta"][: metrics["steps_done"]]).all()

    resumed = _cli(f"resume={killed}", f"hydra.run.dir={tmp_path / 'resume-log'}")
    _, err = resumed.communicate(timeout=400)
    assert resumed.returncode == 0, err
    a, b = np.load(killed / "rollout.npz"), np.load(full / "rollout.npz")
    assert int(a["steps_done"]) == 1500 and json.loads((killed / "metrics.json").read_text())["partial"] is False
    np.testing.assert_array_equal(a["theta"], b["theta"])  # bit-identical
    np.testing.assert_array_equal(a["d_perp"], b["d_perp"])


@pytest.mark.slow
def test_python_memory_does_not_grow_with_steps(iiwa_fused):
    cell = compose(iiwa_fused, RCM, rcm_weight=2.5, seed=0)
    net = UnrolledNetwork(cell, iterations_per_step=1)
    circle = Circle()
    state, reference = net.prepare(f64(*READY)[None], circle.reference(RCM, 400), circle.start(RCM), recorder=(rec := Recorder()))
    net.run_steps(state, rec, 0, 20)  # warm up
    tracemalloc.start()
    net.run_steps(rec.state, rec, 20, 100)
    after_short = tracemalloc.get_traced_memory()[0]
    net.run_steps(rec.state, rec, 100, 400)
    after_long = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    assert after_long - after_short < 64 * 1024  # 300 more steps: no per-step Python objects kept
