"""BAORNN+ and the paper's future work: switches, Theorem 1 per switch, keep-out, velocity limits, adaptive Λ."""

import warnings

import pytest
import torch

from baornn_torch.errors import ConfigError
from baornn_torch.keepout import HalfSpace, KeepOut, Sphere
from baornn_torch.layers import shape_directions
from baornn_torch.objective import evaluate
from baornn_torch.plus.per_step import ANTENNA_CONDITION_CAP, CurvatureProbe, SelfMotionFilter, antenna_shape
from baornn_torch.presets import compose, settling
from baornn_torch.rollout import RCMWeightSchedule, UnrolledNetwork
from baornn_torch.trajectories import Circle, lead_in_times

from .conftest import RCM_POINT, READY, checkpoint_round_trip, f64

RCM = f64(*RCM_POINT)
X_REF = f64(0.58, 0.02, 0.24)


def algorithm1(kin, theta, x_ref, rcm_weight, directions):
    """A direct transcription of Algorithm 1 (eq. 17-24), one trial at a time, for comparison."""

    def g_of(q):
        pose = kin(q[None])
        ev = evaluate(pose.flange[0], pose.tip[0], x_ref, RCM, rcm_weight)
        return ev.g, ev.kappa

    def project(q, theta_k):  # eq. 19
        q = kin.clamp(q[None])[0]
        _, kappa = g_of(q)
        return q if 0 <= kappa <= 1 else theta_k

    g_k, _ = g_of(theta)
    for b in directions:
        lam = torch.sqrt(g_k)  # λ_k = sqrt(g_k), δ = λ
        left, right = project(theta + lam * b, theta), project(theta - lam * b, theta)  # eq. 17-19
        g_left, g_right = g_of(left)[0], g_of(right)[0]  # eq. 20
        candidate = project(theta - lam * torch.sign(g_left - g_right) * b, theta)  # eq. 21
        g_new, _ = g_of(candidate)  # eq. 22
        if g_new < g_k:  # eq. 23-24
            theta, g_k = candidate, g_new
    return theta, g_k


def test_all_switches_off_is_the_papers_algorithm(iiwa):
    cell = compose(iiwa, RCM, rcm_weight=2.5, pairs=1, adaptive_step=False, predictive=False, seed=12)
    theta0 = f64(*READY).repeat(3, 1)
    state = cell.initial_state(theta0, X_REF)
    draws = []
    for _ in range(60):
        b = cell.directions(1, 3, torch.float64)
        draws.append(b[0])
        state, _ = cell(state, X_REF, directions=b)
    for trial in range(3):
        theta, g = algorithm1(iiwa, theta0[trial], X_REF, 2.5, [d[trial] for d in draws])
        torch.testing.assert_close(state.theta[trial], theta, atol=1e-12, rtol=0)
        torch.testing.assert_close(state.g[trial], g, atol=1e-15, rtol=0)


@pytest.mark.parametrize(
    "switch",
    [
        dict(pairs=16),
        dict(adaptive_step=True),
        dict(predictive=True),
        dict(predictive=True, self_motion_filter=True),
        dict(shaped_antennae=True),
        dict(pairs=16, limit_avoidance=0.3, limit_band=0.5),
        dict(model_robot=True),
        dict(predictive=True, model_robot=True),
    ],
)
def test_each_switch_keeps_theorem1_and_limits(iiwa, switch):
    cell = compose(iiwa, RCM, rcm_weight=2.5, seed=5, **switch)
    gen = torch.Generator().manual_seed(2)
    state = cell.initial_state(iiwa.clamp(f64(*READY) + 0.3 * torch.randn(8, 7, generator=gen, dtype=torch.float64)), X_REF)
    g_prev = state.g
    for i in range(120):
        if i % 10 == 0:  # a control step's own layer: curvature probe, a (wild) extrapolation to predict from
            state, _ = cell.begin_control_step(state, X_REF, 0.5 * torch.randn(8, 7, generator=gen, dtype=torch.float64))
            assert (state.antennae is not None) == switch.get("shaped_antennae", False)
        else:
            state, _ = cell(state, X_REF)
        assert (state.g <= g_prev).all()
        assert iiwa.within_limits(state.theta).all()
        g_prev = state.g


def g_by_autograd(iiwa, theta, x_ref, rcm, rcm_weight):
    """g(θ) (eq. 16) written out from the kinematics' tip and flange, differentiable by autograd."""
    pose = iiwa(theta[None])
    flange, tip = pose.flange[0], pose.tip[0]
    axis = (tip - flange) / torch.linalg.vector_norm(tip - flange)
    offset = rcm - flange
    d_perp = offset - (offset @ axis) * axis  # P_rcm minus its foot on the tool's line
    return ((x_ref - tip) ** 2).sum() + rcm_weight * (d_perp**2).sum()


def test_curvature_probe_is_the_hessian_of_g(iiwa):
    theta = f64(*READY) + f64(0.1, -0.2, 0.3, 0.1, -0.2, 0.1, 0.4)
    cell = compose(iiwa, RCM, rcm_weight=2.5)
    state = cell.initial_state(theta[None], X_REF)
    probed = CurvatureProbe(7)(cell, state)[0]
    tip = state.tip[0]  # the probe's reference is the state's own tip
    exact = torch.autograd.functional.hessian(lambda q: g_by_autograd(iiwa, q, tip, RCM, 2.5), theta)
    assert (probed - probed.T).abs().max() == 0  # symmetric by construction
    torch.testing.assert_close(probed, exact, atol=1e-6 * exact.abs().max().item(), rtol=0)


def rcm_on_the_tool(iiwa, theta, kappa=0.5):
    """An incision on the tool's own line at θ (d⊥ = 0), κ along it."""
    pose = iiwa(theta[None])
    return pose.flange[0] + kappa * (pose.tip[0] - pose.flange[0])


def task_jacobian(iiwa, theta, rcm):
    """(6, m): the tip's Jacobian over the Jacobian of P_rcm's offset from the tool's line, by autograd."""

    def task(q):
        pose = iiwa(q[None])
        flange, tip = pose.flange[0], pose.tip[0]
        axis = (tip - flange) / torch.linalg.vector_norm(tip - flange)
        offset = rcm - flange
        return torch.cat([tip, offset - (offset @ axis) * axis])

    return torch.autograd.functional.jacobian(task, theta)


def test_self_motion_is_the_task_jacobians_null_space(iiwa):
    theta = f64(*READY) + f64(0.2, 0.1, -0.3, 0.2, 0.1, -0.1, 0.3)
    rcm = rcm_on_the_tool(iiwa, theta)
    cell = compose(iiwa, rcm, rcm_weight=2.5, predictive=True, self_motion_filter=True)
    state = cell.initial_state(theta[None], iiwa(theta[None]).tip)
    probe = cell.per_step.probe

    def self_motion(v):
        return SelfMotionFilter.self_motion(probe, cell, state, v)

    _, singular, vh = torch.linalg.svd(task_jacobian(iiwa, theta, rcm))
    assert singular[4] > 1e-2 and singular[5] < 1e-9  # rank 5: tip (3) and the line through P_rcm (2)
    null, row = vh[5:], vh[:5]  # m - 5 = 2 self-motions: the tool's roll (q7) and the elbow's
    assert torch.linalg.vector_norm(null[:, 6]) > 1 - 1e-9  # e_7 lies in it: the tool runs along q7's axis
    e7 = f64(0, 0, 0, 0, 0, 0, 1)[None]
    torch.testing.assert_close(self_motion(e7), e7, atol=1e-6, rtol=0)
    for n in null:
        kept = self_motion(n[None])[0]
        torch.testing.assert_close(kept, n, atol=1e-6, rtol=0)  # self-motion: kept whole
    for r in row:
        assert torch.linalg.vector_norm(self_motion(r[None])[0]) < 1e-5  # task motion: (almost) none of it
    # the predictive robot is offered velocity minus its self-motion: a pure self-motion is not tried
    velocity = 0.01 * null[0][None]
    predicted, accepted = cell.begin_control_step(state, state.tip, velocity)
    assert not accepted.any() and torch.equal(predicted.theta, state.theta)


def test_a_locked_joint_leaves_the_self_motion_and_the_antennae(iiwa):
    """With joint 3's box closed, the self-motion is that of the six joints left (the task Jacobian's
    null space without column 3) and no antenna moves joint 3."""
    theta = f64(*READY) + f64(0.2, 0.1, -0.3, 0.2, 0.1, -0.1, 0.3)
    rcm = rcm_on_the_tool(iiwa, theta)
    cell = compose(iiwa, rcm, rcm_weight=2.5, pairs=64, shaped_antennae=True, predictive=True, self_motion_filter=True, seed=3)
    state = cell.initial_state(theta[None], iiwa(theta[None]).tip)
    closed = torch.zeros(1, 7, dtype=torch.bool)
    closed[0, 2] = True
    _, vectors, flat = cell.per_step.probe.eigen(cell, state, closed)
    jacobian = task_jacobian(iiwa, theta, rcm)
    jacobian[:, 2] = 0.0
    null = torch.linalg.svd(jacobian)[2][5:]  # 7 - 5 = 2 directions, one of them e_3 itself
    free_null = null - null[:, 2:3] * f64(0, 0, 1, 0, 0, 0, 0)  # their part on the six joints left
    free_null = torch.linalg.svd(free_null)[2][:1]  # rank 1: the six joints' one self-motion (the tool's roll)
    flat_vectors = vectors[0][:, flat[0]].T
    assert flat_vectors.shape[0] == 1 and flat_vectors[0, 2].abs() < 1e-9  # joint 3 takes no part in the self-motion
    torch.testing.assert_close(flat_vectors[0].abs(), free_null[0].abs(), atol=1e-6, rtol=0)
    bounds = (theta[None] - 0.01 * ~closed, theta[None] + 0.01 * ~closed)  # joint 3's box closed at its angle
    shaped, _ = cell.begin_control_step(state, X_REF, bounds=bounds)
    draws = shape_directions(cell.directions(64, 1, torch.float64), shaped.antennae)[:, 0]
    assert draws[:, 2].abs().max() == 0.0 and torch.allclose(torch.linalg.vector_norm(draws, dim=-1), torch.ones(64, dtype=torch.float64))


def test_antenna_shape_rounds_the_valley_and_leaves_flat_directions_alone():
    gen = torch.Generator().manual_seed(0)
    vectors = torch.linalg.qr(torch.randn(1, 5, 5, generator=gen, dtype=torch.float64))[0]
    values = f64(4.0, 1.0, 0.04, 1e-5, 1e-12)[None]  # stiffest, 1/4, 1/100, beyond the cap, flat
    flat = f64(0, 0, 0, 0, 1)[None].bool()
    weights = f64(1.0, 2.0, 10.0, ANTENNA_CONDITION_CAP, 1.0)  # sqrt(4/μ), capped; 1 on the flat one
    expected = vectors @ torch.diag_embed(weights[None]) @ vectors.transpose(1, 2)
    torch.testing.assert_close(antenna_shape(values, vectors, flat), expected, atol=1e-12, rtol=0)


def test_shaped_antennae_are_unit_directions_stretched_along_the_valley(iiwa):
    theta = f64(*READY) + f64(0.2, 0.1, -0.3, 0.2, 0.1, -0.1, 0.3)
    cell = compose(iiwa, rcm_on_the_tool(iiwa, theta), rcm_weight=2.5, pairs=4000, shaped_antennae=True, seed=3)
    state, accepted = cell.begin_control_step(cell.initial_state(theta[None], X_REF), X_REF)
    assert accepted is None and state.antennae.shape == (1, 7, 7)
    draws = shape_directions(cell.directions(4000, 1, torch.float64), state.antennae)[:, 0]
    torch.testing.assert_close(torch.linalg.vector_norm(draws, dim=-1), torch.ones(4000, dtype=torch.float64))
    values, vectors = torch.linalg.eigh(CurvatureProbe(7)(cell, state)[0])
    spread = (draws @ vectors).pow(2).mean(0)  # mean squared component along each eigenvector
    size = values.abs()
    stiff = size.argmax()
    weak = torch.where(size > 1e-6 * size.max(), size, torch.inf).argmin()  # the weakest curved (task) direction
    assert spread[weak] > 10 * spread[stiff]  # is searched far more than the stiffest (isotropic: the same)


def test_switches_off_leave_a_control_step_to_the_paper(iiwa):
    cell = compose(iiwa, RCM, rcm_weight=2.5, seed=12)
    state = cell.initial_state(f64(*READY).repeat(3, 1), X_REF)
    same, accepted = cell.begin_control_step(state, X_REF, torch.full((3, 7), 0.01, dtype=torch.float64))
    assert accepted is None and same is state  # no probe, no prediction, no antennae
    with pytest.raises(ConfigError, match="self_motion_filter=True needs predictive=True"):
        compose(iiwa, RCM, self_motion_filter=True)


def test_ramp_lead_in_accelerates_from_rest_into_the_path():
    steps, lead = 1000, 50
    times = lead_in_times(steps, lead, "ramp")
    assert times.shape == (lead,) and (times < 0).all()
    advance = torch.diff(torch.cat([times, torch.zeros(1, dtype=torch.float64)])) * steps  # u_1..u_L in path steps
    x = torch.arange(1, lead + 1, dtype=torch.float64) / (lead + 1)
    torch.testing.assert_close(advance, 3 * x**2 - 2 * x**3, atol=1e-9, rtol=0)  # S(j/(L+1))
    assert (advance.diff() > 0).all() and advance[0] < 3 / lead**2 and advance[-1] < 1  # slow start, then path speed (1)
    torch.testing.assert_close(lead_in_times(steps, 3, "constant"), f64(-3, -2, -1) / steps)
    with pytest.raises(ConfigError, match="lead-in profile must be one of \\['ramp', 'constant'\\], got 'jerk'"):
        lead_in_times(steps, lead, "jerk")


@pytest.mark.slow
def test_velocity_limits_are_never_exceeded(iiwa_fused):
    dt = 0.002
    cell = compose(iiwa_fused, RCM, rcm_weight=2.5, pairs=8, adaptive_step=True, predictive=True, seed=1)
    net = UnrolledNetwork(cell, iterations_per_step=5, dt=dt)
    circle = Circle()
    out = net(f64(*READY).repeat(2, 1), circle.reference(RCM, 60), circle.start(RCM))
    theta = torch.cat([out.theta_settled[None], out.theta])
    speed = theta.diff(dim=0).abs() / dt
    assert (speed <= iiwa_fused.velocity_limit * (1 + 1e-9)).all()
    # and the limit binds: without it the first steps move faster than the limit allows
    free = UnrolledNetwork(compose(iiwa_fused, RCM, rcm_weight=2.5, pairs=8, adaptive_step=True, seed=1), iterations_per_step=5)
    loose = free(f64(*READY).repeat(2, 1), circle.reference(RCM, 60) + f64(0.0, 0.0, 0.02), circle.start(RCM))
    jump = torch.cat([loose.theta_settled[None], loose.theta]).diff(dim=0).abs() / dt
    assert (jump > iiwa_fused.velocity_limit).any()


@pytest.mark.slow
def test_sphere_on_the_elbow_path_is_avoided(iiwa_fused):
    circle = Circle()
    ref = circle.reference(RCM, 100)
    # The unconstrained run's elbow (P_4) passes (0.20, 0.06, 0.72) at mid-path; a 5 cm sphere sits there.
    sphere = Sphere(center=(0.20, 0.06, 0.75), radius=0.05)
    probe = KeepOut([sphere])

    def run(keep_out):
        cell = compose(iiwa_fused, RCM, rcm_weight=2.5, pairs=16, adaptive_step=True, keep_out=keep_out, seed=1)
        settle_cell = settling(iiwa_fused, RCM, keep_out=keep_out)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return UnrolledNetwork(cell, iterations_per_step=5, settle_cell=settle_cell)(f64(*READY)[None], ref, circle.start(RCM))

    free = run(None)
    free_clearance = probe(iiwa_fused.link_points(free.theta[:, 0]))[1]
    assert free_clearance.min() < 0  # without the zone the arm goes through the sphere
    # the penalty is soft: a 1 cm margin makes it push back before contact
    guarded = run(KeepOut([Sphere(center=sphere.center, radius=sphere.radius, margin=0.01)], weight=100.0))
    assert guarded.clearance.min() >= 0  # with it, every recorded pose stays clear of the sphere itself
    assert guarded.tracking_error.max() < free.tracking_error.max() + 0.01  # and it still tracks


def test_halfspace_lets_only_the_tool_cross(iiwa):
    points = iiwa.link_points(f64(*READY)[None])  # the tool runs from flange x = 0.663 to tip x = 0.818
    plane_x = float(points[0, -2, 0] + points[0, -1, 0]) / 2
    assert (points[0, :-1, 0] < plane_x).all()  # every point but the tip on the allowed side
    body = HalfSpace(point=(plane_x, 0, 0), normal=(-1, 0, 0))  # the "body" is x > plane_x
    penalty, clearance = KeepOut([body])(points)
    assert clearance.item() > 0 and penalty.item() == 0.0  # the tool segment may cross
    tool_too = KeepOut([HalfSpace(point=(plane_x, 0, 0), normal=(-1, 0, 0), include_tool=True)])
    penalty, clearance = tool_too(points)
    assert clearance.item() == pytest.approx(plane_x - float(points[0, -1, 0])) and penalty.item() > 0


def test_adaptive_rcm_weight_rule():
    rule = RCMWeightSchedule(incision_radius=0.005, initial=1.0, minimum=0.5, maximum=10.0)
    weight = torch.ones(3, dtype=torch.float64)
    d_perp = f64(0.004, 0.002, 0.0001)  # near the edge (> 2.5 mm), in between, well inside (< 1.25 mm)
    new = rule.update(weight, d_perp)
    torch.testing.assert_close(new, f64(1.25, 1.0, 0.97))
    for _ in range(30):  # 1.25^30 > 10 and 0.97^30 < 0.5: both clamps are reached
        new = rule.update(new, d_perp)
    assert new[0] == 10.0 and new[1] == 1.0 and new[2] == 0.5  # bounded both ways; unchanged in between


@pytest.mark.slow
def test_baornn_plus_resumes_from_a_checkpoint_bit_identically(iiwa_fused, tmp_path):
    from baornn_torch.rollout import Recorder

    circle, steps = Circle(), 30

    def network():
        cell = compose(
            iiwa_fused,
            RCM,
            rcm_weight=2.5,
            pairs=8,
            adaptive_step=True,
            predictive=True,
            self_motion_filter=True,
            shaped_antennae=True,
            seed=4,
        )
        return cell, UnrolledNetwork(cell, iterations_per_step=3)

    def prepared(net):
        recorder = Recorder()
        state, _ = net.prepare(
            f64(*READY).repeat(2, 1),
            circle.reference(RCM, steps),
            circle.start(RCM),
            recorder=recorder,
            lead_in=circle.lead_in(RCM, steps, 5),
        )
        return state, recorder

    full, part, resumed = checkpoint_round_trip(network, prepared, 12, steps, tmp_path / "checkpoint.pt")
    assert part.state.antennae is not None  # the shaped antennae are part of the saved state
    assert torch.equal(resumed.buffers["theta"], full.buffers["theta"])


@pytest.mark.slow
def test_baornn_plus_keeps_its_accuracy_on_a_short_circle(iiwa_fused):
    """A regression bound, well inside BAORNN+'s targets (0.02 mm tracking max, 0.01 mm RCM max): a change
    that keeps Theorem 1 but loses accuracy fails here. Measured at P=16 K=5, 1000 steps, 2 trials (seed 0):
    0.0019 mm tracking max and 0.0010 mm RCM max."""
    from baornn_torch.presets import baornn_plus

    circle, steps = Circle(), 1000
    net = UnrolledNetwork(baornn_plus(iiwa_fused, RCM, pairs=16, seed=0), iterations_per_step=5)
    out = net(f64(*READY).repeat(2, 1), circle.reference(RCM, steps), circle.start(RCM), lead_in=circle.lead_in(RCM, steps, 50))
    assert out.tracking_error.max() < 0.01e-3 and out.d_perp.max() < 0.005e-3
