"""The BAORNN cell: projection, Theorem 1, convergence, seeds, and the δ = λ shortcut."""

import pytest
import torch

from baornn_torch.cell import BAORNNCell
from baornn_torch.errors import ConfigError, NonFiniteError, ShapeError
from baornn_torch.layers import Packing, Projection
from baornn_torch.plus.step_size import PaperStepSize
from baornn_torch.presets import compose

from .conftest import RCM_POINT, READY, f64


def ready(batch):
    return f64(*READY).repeat(batch, 1)


def run(cell, theta, x_ref, iterations):
    state = cell.initial_state(theta, x_ref)
    history = [state.g]
    for _ in range(iterations):
        state, info = cell(state, x_ref)
        history.append(state.g)
    return state, info, torch.stack(history)


def test_projection_clamps_and_falls_back(iiwa):
    packing = Packing(7)
    proj = Projection(iiwa, packing)
    wild = torch.full((2, 3, 7), 10.0, dtype=torch.float64) * f64(1.0, -1.0).view(2, 1, 1)
    clamped = proj.clamp(wild)
    assert torch.equal(clamped[0], iiwa.upper.expand(3, 7)) and torch.equal(clamped[1], iiwa.lower.expand(3, 7))
    # candidates whose κ is out of [0, 1] fall back to θ_k's whole row (angles, pose, g)
    row_k = torch.arange(3 * packing.width, dtype=torch.float64).reshape(3, packing.width)
    rows = -torch.ones(1, 3, packing.width, dtype=torch.float64)
    rows[0, :, packing.kappa] = f64(-0.1, 0.5, 1.1)
    strict = torch.tensor([True, True, False])
    out = proj(rows, row_k, strict)
    assert torch.equal(out[0, 0], row_k[0])  # κ < 0 → θ_k
    assert torch.equal(out[0, 1], rows[0, 1])  # κ inside → kept
    assert torch.equal(out[0, 2], rows[0, 2])  # not in strict mode: the penalty acts instead


def test_projection_in_the_cell_never_leaves_the_limits(iiwa):
    # a huge antenna (g large, far target) would throw the joints far outside their limits unclamped
    cell = compose(iiwa, RCM_POINT, rcm_weight=0.0, antenna_gain=50.0, seed=3)
    state = cell.initial_state(ready(64), f64(0.9, 0.4, 0.9))
    for _ in range(30):
        state, _ = cell(state, f64(0.9, 0.4, 0.9))
        assert iiwa.within_limits(state.theta).all()


@pytest.mark.parametrize("rcm_weight, pairs, step_gain", [(0.0, 1, 1.0), (2.5, 1, 1.0), (3.0, 4, 1.0), (2.5, 1, 0.5)])
def test_theorem1_g_never_increases_and_limits_hold(iiwa, rcm_weight, pairs, step_gain):
    cell = compose(iiwa, RCM_POINT, rcm_weight=rcm_weight, pairs=pairs, step_gain=step_gain, seed=11)
    theta = ready(16) + 0.3 * torch.randn(16, 7, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    theta = iiwa.clamp(theta)
    x_ref = f64(0.58, 0.02, 0.24)
    state, info, history = run(cell, theta, x_ref, 300)
    assert (history[1:] <= history[:-1]).all()  # eq. 25
    assert history[-1].mean() < history[0].mean()
    assert iiwa.within_limits(state.theta).all()
    assert torch.isfinite(state.theta).all()


def test_accepted_states_keep_kappa_in_range(iiwa):
    cell = compose(iiwa, RCM_POINT, rcm_weight=1.0, seed=2)
    state = cell.initial_state(ready(32), f64(0.60, 0.05, 0.22))
    for _ in range(200):
        state, info = cell(state, f64(0.60, 0.05, 0.22))
        assert ((info.kappa >= 0) & (info.kappa <= 1)).all()


@pytest.mark.slow
def test_lambda0_converges_on_static_target(iiwa):
    # a target reachable with the tool through the incision (1 cm beside the ready tip)
    cell = compose(iiwa, RCM_POINT, rcm_weight=0.0, seed=3)
    x_ref = iiwa(ready(1)).tip[0] + f64(0.01, -0.01, 0.005)
    _, info, _ = run(cell, ready(4), x_ref, 2000)
    assert (info.tracking_error < 1e-6).all()  # under 1e-3 mm


def test_same_seed_same_run_different_seed_differs(iiwa):
    x_ref = f64(0.58, 0.02, 0.24)
    a = run(compose(iiwa, RCM_POINT, rcm_weight=2.5, seed=5), ready(8), x_ref, 50)[0]
    b = run(compose(iiwa, RCM_POINT, rcm_weight=2.5, seed=5), ready(8), x_ref, 50)[0]
    c = run(compose(iiwa, RCM_POINT, rcm_weight=2.5, seed=6), ready(8), x_ref, 50)[0]
    assert torch.equal(a.theta, b.theta) and torch.equal(a.g, b.g)
    assert not torch.equal(a.theta, c.theta)


def test_step_shortcut_equals_general_path(iiwa, monkeypatch):
    x_ref = f64(0.58, 0.02, 0.24)
    fast = run(compose(iiwa, RCM_POINT, rcm_weight=2.5, seed=7), ready(8), x_ref, 100)[0]
    monkeypatch.setattr(BAORNNCell, "uses_step_shortcut", property(lambda self: False))
    general_cell = compose(iiwa, RCM_POINT, rcm_weight=2.5, seed=7)
    assert not general_cell.uses_step_shortcut
    general = run(general_cell, ready(8), x_ref, 100)[0]
    torch.testing.assert_close(fast.theta, general.theta, atol=1e-12, rtol=0)
    torch.testing.assert_close(fast.g, general.g, atol=1e-15, rtol=0)


def test_shortcut_runs_one_fk_pass_per_iteration(iiwa, monkeypatch):
    calls = []
    real = iiwa.tool_points

    def counting(q):
        calls.append(q.shape[0])
        return real(q)

    monkeypatch.setattr(iiwa, "tool_points", counting)
    cell = compose(iiwa, RCM_POINT, rcm_weight=2.5, seed=1)
    state = cell.initial_state(ready(5), f64(0.58, 0.02, 0.24))
    calls.clear()
    cell(state, f64(0.58, 0.02, 0.24))
    assert calls == [10]  # both antennae of 5 trials, one batch
    cell.step_size = PaperStepSize(step_gain=0.5)
    calls.clear()
    cell(state, f64(0.58, 0.02, 0.24))
    assert calls == [10, 5]  # the general path adds the third virtual robot


def test_float32_cell_runs(iiwa):
    kin32 = type(iiwa)(iiwa.chain, tool_length=0.3).float()
    cell = compose(kin32, RCM_POINT, rcm_weight=2.5, seed=1)
    state, info, history = run(cell, ready(4).float(), torch.tensor([0.58, 0.02, 0.24]), 100)
    assert state.theta.dtype == torch.float32 and (history[1:] <= history[:-1]).all()


@pytest.mark.slow
def test_second_arm_cell_converges(ur5e):
    q0 = f64(0.0, -1.2, 1.6, -1.9, -1.57, 0.0).repeat(4, 1)
    pose = ur5e(q0)
    rcm = (pose.flange[0] + 0.5 * (pose.tip[0] - pose.flange[0])).tolist()
    cell = compose(ur5e, rcm, rcm_weight=2.5, seed=1)
    x_ref = pose.tip[0] + f64(0.005, 0.005, -0.005)
    _, info, history = run(cell, q0, x_ref, 1500)
    assert (history[1:] <= history[:-1]).all()
    assert (info.tracking_error < 1e-3).all() and (info.d_perp < 1e-3).all()


def test_bad_cell_parameters(iiwa):
    with pytest.raises(ConfigError, match="rcm_weight"):
        compose(iiwa, RCM_POINT, rcm_weight=-1.0)
    with pytest.raises(NonFiniteError, match="rcm_point must be finite"):
        compose(iiwa, (0.5, float("nan"), 0.3))
    with pytest.raises(ShapeError, match="rcm_point must have shape"):
        compose(iiwa, (0.5, 0.3))
    cell = compose(iiwa, RCM_POINT)
    state = cell.initial_state(ready(2), f64(0.5, 0, 0.3))
    with pytest.raises(ShapeError, match=r"x_ref must have shape \(3,\) or \(2, 3\)"):
        cell(state, torch.zeros(3, 3, dtype=torch.float64))


def test_tick_runs_k_iterations_and_keeps_theorem1(iiwa):
    cell = compose(iiwa, RCM_POINT, rcm_weight=2.5, seed=9)
    state = cell.initial_state(ready(3), f64(0.58, 0.02, 0.24))
    g0 = state.g
    after, accepted = cell.tick(state, f64(0.58, 0.02, 0.24), iterations=5)
    assert accepted.shape == (3,) and ((accepted >= 0) & (accepted <= 5)).all()
    assert (after.g <= g0).all() and iiwa.within_limits(after.theta).all()
    # the same K steps, fed the tick's directions one by one, give the same state
    replay = compose(iiwa, RCM_POINT, rcm_weight=2.5, seed=9)
    b = replay.directions(5, 3, torch.float64).reshape(5, 1, 3, 7)
    for k in range(5):
        state, _ = replay(state, f64(0.58, 0.02, 0.24), directions=b[k])
    assert torch.equal(state.theta, after.theta)
