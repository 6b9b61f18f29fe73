"""Every bad input raises a baornn_torch error naming the bad value and what is allowed (table-driven)."""

import warnings

import pytest
import torch

from baornn_torch import Circle, SettleOptions, UnrolledNetwork, build_kinematics, settle
from baornn_torch.errors import BAORNNError, ConfigError, ModelError, NonFiniteError, SettleError, ShapeError
from baornn_torch.presets import compose, settling

from .conftest import RCM_POINT, READY, f64, run_console

RCM = f64(*RCM_POINT)


def kin():
    return build_kinematics("urdf/iiwa14.urdf", backend="fused")


def cell(**kw):
    return compose(kin(), RCM, **kw)


def state_of(c, batch=2):
    return c.initial_state(f64(*READY).repeat(batch, 1), f64(0.58, 0.0, 0.25))


def bad_urdf(tmp):
    path = tmp / "bad.urdf"
    path.write_text("<robot name='x'><link name='a'/>")
    return path


def jointless_urdf(tmp):
    path = tmp / "jointless.urdf"
    path.write_text("<robot name='x'><link name='a'/><link name='b'/></robot>")
    return path


CASES = [
    (
        "URDF without joints",
        lambda t: build_kinematics(jointless_urdf(t)),
        ModelError,
        "URDF jointless.urdf has no <joint>: a serial chain needs at least one movable joint",
    ),
    ("missing URDF", lambda t: build_kinematics(t / "none.urdf"), ModelError, "URDF file not found: .*none.urdf"),
    ("malformed URDF", lambda t: build_kinematics(bad_urdf(t)), ModelError, "malformed URDF"),
    (
        "end link not in chain",
        lambda t: build_kinematics("urdf/iiwa14.urdf", end_link="tool0"),
        ModelError,
        "end link 'tool0' is not in iiwa14.urdf; valid links: iiwa_link_0, .*iiwa_link_ee",
    ),
    ("no movable joint", lambda t: build_kinematics("urdf/iiwa14.urdf", end_link="iiwa_link_0"), ModelError, "has no movable joint"),
    (
        "tool length <= 0",
        lambda t: build_kinematics("urdf/iiwa14.urdf", tool_length=-0.1),
        ModelError,
        "tool_length must be a finite length > 0 m, got -0.1",
    ),
    ("unknown backend", lambda t: build_kinematics("urdf/iiwa14.urdf", backend="gpu"), ModelError, "backend must be one of"),
    ("negative Λ", lambda t: cell(rcm_weight=-0.5), ConfigError, r"rcm_weight \(Λ\) must be finite and >= 0, got \[?-0.5"),
    ("NaN RCM point", lambda t: compose(kin(), (0.5, float("nan"), 0.3)), NonFiniteError, "rcm_point must be finite"),
    ("infinite RCM point", lambda t: compose(kin(), (0.5, 0.0, float("inf"))), NonFiniteError, "rcm_point must be finite"),
    (
        "NaN reference at start",
        lambda t: cell().initial_state(f64(*READY)[None], f64(0.5, float("nan"), 0.2)),
        NonFiniteError,
        "must be finite",
    ),
    (
        "NaN reference in a rollout",
        lambda t: UnrolledNetwork(cell())(f64(*READY)[None], torch.full((3, 3), float("nan"), dtype=torch.float64)),
        NonFiniteError,
        r"reference contains NaN or infinite values at \[\[0, 0, 0\]",
    ),
    (
        "reference batch mismatch",
        lambda t: cell()(state_of(cell(), 2), torch.zeros(3, 3, dtype=torch.float64)),
        ShapeError,
        r"x_ref must have shape \(3,\) or \(2, 3\), got \(3, 3\)",
    ),
    (
        "rollout batch mismatch",
        lambda t: UnrolledNetwork(cell())(f64(*READY).repeat(2, 1), torch.zeros(4, 3, 3, dtype=torch.float64)),
        ShapeError,
        "reference has 3 trials, theta_home has 2",
    ),
    (
        "RCM point batch mismatch",
        lambda t: compose(kin(), RCM.repeat(3, 1))(state_of(cell(), 2), f64(0.58, 0.0, 0.25)),
        ShapeError,
        r"rcm_point has shape \(3, 3\), which does not fit a batch of 2",
    ),
    (
        "state shape mismatch",
        lambda t: cell()(state_of(cell(), 2)._replace(g=torch.zeros(3, dtype=torch.float64)), f64(0.58, 0.0, 0.25)),
        ShapeError,
        r"state.g must have shape \(2,\), got \(3,\)",
    ),
    (
        "joint count mismatch",
        lambda t: cell().initial_state(torch.zeros(2, 6, dtype=torch.float64), f64(0.5, 0, 0.2)),
        ShapeError,
        r"shape \(B, 7\), got \(2, 6\)",
    ),
    (
        "dtype mismatch",
        lambda t: cell().initial_state(f64(*READY)[None].float(), f64(0.5, 0, 0.2)),
        ShapeError,
        "joint batch is torch.float32 on cpu, the model is torch.float64 on cpu",
    ),
    (
        "reference dtype mismatch",
        lambda t: cell().initial_state(f64(*READY)[None], torch.tensor([0.5, 0.0, 0.2])),
        ShapeError,
        "x_ref is torch.float32 on cpu, the cell is torch.float64",
    ),
    (
        "bad iterations",
        lambda t: UnrolledNetwork(cell(), iterations_per_step=0),
        ConfigError,
        "iterations_per_step must be an integer >= 1, got 0",
    ),
    ("bad pairs", lambda t: cell(pairs=0), ConfigError, "pairs must be an integer >= 1, got 0"),
    (
        "unknown rng",
        lambda t: cell(rng="mersenne"),
        ConfigError,
        r"rng \(the direction stream\) must be one of \('generator', 'counter'\), got 'mersenne'",
    ),
    (
        "velocity shape mismatch",
        lambda t: cell(predictive=True).begin_control_step(
            state_of(cell(), 2), f64(0.58, 0.0, 0.25), torch.zeros(2, 6, dtype=torch.float64)
        ),
        ShapeError,
        r"velocity must be a tensor of shape \(2, 7\) \(the joint batch's\), got \(2, 6\)",
    ),
    (
        "NaN velocity",
        lambda t: cell(predictive=True).begin_control_step(
            state_of(cell(), 2), f64(0.58, 0.0, 0.25), torch.full((2, 7), float("nan"), dtype=torch.float64)
        ),
        NonFiniteError,
        "velocity must be finite",
    ),
    (
        "antennae shape mismatch",
        lambda t: cell()(state_of(cell(), 2)._replace(antennae=torch.eye(7, dtype=torch.float64)), f64(0.58, 0.0, 0.25)),
        ShapeError,
        r"state.antennae must have shape \(2, 7, 7\) or be None, got \(7, 7\)",
    ),
    ("bad settle options", lambda t: SettleOptions(rcm_tolerance=0), ConfigError, "settle.rcm_tolerance must be > 0 m, got 0"),
    (
        "unreachable scene",
        lambda t: settle(
            settling(kin(), f64(3.0, 0, 0.35)),
            f64(*READY).repeat(2, 1),
            Circle().start(f64(3.0, 0, 0.35)),
            SettleOptions(max_iterations=200),
        ),
        SettleError,
        "settling found no valid start for any of 2 trial",
    ),
]


@pytest.mark.parametrize("name, call, error, message", CASES, ids=[c[0] for c in CASES])
def test_bad_input(tmp_path, name, call, error, message):
    with pytest.raises(error, match=message) as info:
        call(tmp_path)
    assert isinstance(info.value, BAORNNError)
    assert "\n" not in str(info.value)  # one line


@pytest.mark.slow
def test_unreachable_trial_is_reported_and_the_others_run():
    k = kin()
    rcm = torch.stack([RCM, f64(3.0, 0.0, 0.35)])  # trial 1's incision is 3 m away
    c = compose(k, rcm, rcm_weight=2.5, seed=0)
    settle_cell = settling(k, rcm)
    net = UnrolledNetwork(c, iterations_per_step=2, settle_cell=settle_cell, settle_options=SettleOptions(max_iterations=3000))
    ref = Circle().reference(rcm, 5)
    with pytest.warns(UserWarning, match=r"trials \[1\] did not settle"):
        out = net(f64(*READY).repeat(2, 1), ref, start_reference=Circle().start(rcm))
    assert out.settle.settled.tolist() == [True, False]
    assert out.steps_done == 5 and torch.isfinite(out.tracking_error[:, 0]).all()


def test_cli_no_valid_start_exits_nonzero_with_one_line(tmp_path):
    from baornn_torch.app import main

    proc = run_console(
        main,
        "baornn",
        "scene.rcm_point=[3.0,0.0,0.35]",
        "settle.max_iterations=200",
        "steps=5",
        "feasibility.check=off",
        f"hydra.run.dir={tmp_path}",
    )
    assert proc.returncode == 2
    errors = [line for line in proc.stderr.splitlines() if line.startswith("baornn: error:")]
    assert len(errors) == 1 and "settling found no valid start" in errors[0]
    assert "Traceback" not in proc.stderr
    warnings.filterwarnings("ignore")
