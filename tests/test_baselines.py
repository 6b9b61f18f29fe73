"""The Jacobian baselines in the BAORNN harness, and the cell's compiled step."""

import pytest
import torch

from baornn_torch.baselines import ExtendedJacobianRCM, JacobianPseudoInverse
from baornn_torch.presets import compose
from baornn_torch.rollout import UnrolledNetwork
from baornn_torch.trajectories import Circle

from .conftest import RCM_POINT, READY, f64

RCM = f64(*RCM_POINT)


def track(controller, steps=1000):
    circle = Circle()
    net = UnrolledNetwork(controller, iterations_per_step=1)
    return net(f64(*READY).repeat(2, 1), circle.reference(RCM, steps), circle.start(RCM))


def test_tip_jacobian_matches_finite_differences(iiwa):
    ctrl = JacobianPseudoInverse(iiwa, RCM)
    theta = f64(*READY).unsqueeze(0) + 0.1
    _, tip, _, j_tip = ctrl._jacobians(theta)
    eps = 1e-6
    for j in range(7):
        d = torch.zeros_like(theta)
        d[0, j] = eps
        numeric = (iiwa(theta + d).tip - iiwa(theta - d).tip)[0] / (2 * eps)
        torch.testing.assert_close(j_tip[0, :, j], numeric, atol=1e-6, rtol=0)


@pytest.mark.slow
def test_rcm_jacobian_tracks_circle_with_rcm(iiwa):
    out = track(ExtendedJacobianRCM(iiwa, RCM, damping=1e-6))
    assert out.tracking_error.max() < 1e-5  # under 0.01 mm
    assert out.d_perp.max() < 1e-5
    assert ((out.kappa >= 0) & (out.kappa <= 1)).all()
    assert iiwa.within_limits(out.theta.reshape(-1, 7)).all()


@pytest.mark.slow
def test_jmpi_tracks_but_ignores_the_incision(iiwa):
    out = track(JacobianPseudoInverse(iiwa, RCM, damping=1e-6))
    assert out.tracking_error.max() < 1e-5
    assert out.d_perp.max() > 5e-3  # it leaves the 5 mm incision: the paper's point


def test_baselines_respect_joint_limits_when_pushed(iiwa):
    # a far target drives the joints into their limits; the clamp holds them there
    ctrl = JacobianPseudoInverse(iiwa, RCM, gain=1.0)
    state = ctrl.initial_state(f64(*READY).repeat(3, 1), f64(1.5, 0.0, 0.3))
    for _ in range(50):
        state, _ = ctrl(state, f64(1.5, 0.0, 0.3))
        assert iiwa.within_limits(state.theta).all()


@pytest.mark.slow
def test_compiled_cell_equals_eager(iiwa_fused):
    """The compiled iteration gives the eager one's poses, and is built once: the state it returns has the
    layout of the one it was given (contiguous fields, as initial_state gives them)."""
    from torch._dynamo.utils import counters

    torch._dynamo.reset()
    counters.clear()
    x_ref = f64(0.58, 0.02, 0.24)
    eager = compose(iiwa_fused, RCM, rcm_weight=2.5, seed=4)
    compiled = compose(iiwa_fused, RCM, rcm_weight=2.5, seed=4).compile()
    a = eager.initial_state(f64(*READY).repeat(4, 1), x_ref)
    b = a
    for _ in range(20):
        a, _ = eager(a, x_ref)
        b, _ = compiled(b, x_ref)
    torch.testing.assert_close(a.theta, b.theta, atol=1e-12, rtol=0)
    assert compiled.compiled.iteration is not None and compiled.compiled.iteration_ran  # it did compile, not fall back
    assert counters["stats"]["unique_graphs"] == 1


@pytest.mark.slow
def test_compiled_tick_equals_eager_tick_and_is_built_once_for_its_own_state(iiwa_fused):
    """The paper's tick compiled (K = 2: the state threads from one iteration to the next inside the graph)
    gives the eager tick's poses and acceptances; and it returns its state's fields contiguous, not as
    views of its packed row, so a state fed back has the layout the graph was built for: one graph, not
    one more for strides."""
    from torch._dynamo.utils import counters

    torch._dynamo.reset()
    counters.clear()
    x_ref = f64(0.58, 0.02, 0.24)
    eager = compose(iiwa_fused, RCM, rcm_weight=2.5, seed=6)
    compiled = compose(iiwa_fused, RCM, rcm_weight=2.5, seed=6).compile_tick(2)
    a = eager.initial_state(f64(*READY)[None], x_ref)
    b = a
    for _ in range(4):
        a, na = eager.tick(a, x_ref, 2)
        b, nb = compiled.tick(b, x_ref, 2)
    torch.testing.assert_close(a.theta, b.theta, atol=1e-12, rtol=0)
    assert torch.equal(na, nb)
    assert all(t.stride() == (t.shape[-1], 1)[-t.dim() :] for t in b if t is not None and t.dim())
    assert counters["stats"]["unique_graphs"] == 1


@pytest.mark.slow
def test_compiled_baornn_plus_tick_equals_eager_tick(iiwa_fused):
    """The whole BAORNN+ tick (probe, antennae, filtered prediction, K = 2 iterations) compiles as one graph.

    Each tick is compared from the same state: the probe's second differences divide by ρ² ≈ 1.5e-8, so
    the compiled kernels' last-bit rounding reaches the antennae at ~1e-7 and, over many ticks, the
    random search's path; one tick's result agrees to ~1e-10 rad.
    """
    torch._dynamo.reset()
    plus = dict(pairs=8, adaptive_step=True, predictive=True, self_motion_filter=True, shaped_antennae=True)
    x_ref = f64(0.58, 0.02, 0.24)
    eager = compose(iiwa_fused, RCM, rcm_weight=2.5, seed=6, **plus)
    compiled = compose(iiwa_fused, RCM, rcm_weight=2.5, seed=6, **plus).compile_tick(2)
    state, previous = eager.initial_state(f64(*READY)[None], x_ref), None
    for step in range(6):
        target = x_ref + f64(0.0, 0.001, 0.0) * step
        velocity = None if previous is None else state.theta - previous
        previous = state.theta
        a, na = eager.tick(state, target, 2, velocity=velocity)
        b, nb = compiled.tick(state, target, 2, velocity=velocity)
        torch.testing.assert_close(a.theta, b.theta, atol=1e-8, rtol=0)
        torch.testing.assert_close(a.antennae, b.antennae, atol=1e-5, rtol=0)
        assert torch.equal(na, nb)
        state = a  # (fullgraph=True: a graph break in the per-step layer would raise, not run eager)


@pytest.mark.slow
@pytest.mark.parametrize("peer", [ExtendedJacobianRCM, JacobianPseudoInverse], ids=["rcm_jacobian", "jmpi"])
def test_a_jacobian_peers_compiled_tick_equals_its_eager_steps_and_can_be_stored(iiwa_fused, peer):
    """A Jacobian peer's tick (K = 2 steps, inside the velocity box of a real-time loop) compiled as one
    graph gives its eager steps' poses along a moving reference, with one graph for every tick, and the
    graph is one Inductor stores (the next start loads it)."""
    from torch._dynamo.utils import counters

    from baornn_torch.compiled import measured_build

    torch._dynamo.reset()
    counters.clear()
    eager, compiled = peer(iiwa_fused, RCM, damping=1e-6), peer(iiwa_fused, RCM, damping=1e-6).compile_tick(2)
    x_ref = f64(0.58, 0.02, 0.24)
    reach = iiwa_fused.velocity_limit * 0.01

    def along_the_reference() -> None:
        state = eager.initial_state(f64(*READY)[None], x_ref)
        for step in range(5):
            target = x_ref + f64(0.0, 0.002, 0.0) * step
            bounds = (state.theta - reach, state.theta + reach)
            expected = state
            for _ in range(2):
                expected, _ = eager(expected, target, bounds)
            got, accepted = compiled.tick(state, target, 2, bounds=bounds)
            torch.testing.assert_close(got.theta, expected.theta, atol=1e-12, rtol=0)
            torch.testing.assert_close(got.rcm_parameter, expected.rcm_parameter, atol=1e-12, rtol=0)
            assert accepted.tolist() == [2]
            state = expected

    build = measured_build(along_the_reference)
    assert build.unstored == 0 and build.built + build.loaded == 1, build
    assert counters["stats"]["unique_graphs"] == 1


@pytest.mark.slow
def test_baseline_under_velocity_limits(iiwa):
    circle = Circle()
    ref = circle.reference(RCM, 200)
    for dt in (0.004, 0.02):  # the free controller needs 1.85× the limits at 4 ms per step, 0.37× at 20 ms
        out = UnrolledNetwork(ExtendedJacobianRCM(iiwa, RCM, damping=1e-6), iterations_per_step=1, dt=dt)(
            f64(*READY)[None], ref, circle.start(RCM)
        )
        speed = torch.cat([out.theta_settled[None], out.theta]).diff(dim=0).abs() / dt
        assert (speed <= iiwa.velocity_limit * (1 + 1e-9)).all()  # the limit always holds
    # where the path is feasible within the limits, the RCM parameter carries over and it still tracks
    assert out.d_perp.max() < 1e-4 and out.tracking_error.max() < 1e-4
