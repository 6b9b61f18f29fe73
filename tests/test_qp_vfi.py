"""The constrained peer (issue 22): ``controller=qp_vfi``, one QP per control step with the incision, the
keep-out zones and the joint limits as vector-field inequalities. Its Jacobians against finite differences,
every VFI row against the finite-difference rate of its distance, its hard constraints over random zones
and poses, an infeasible QP held and counted, its runs against the issue's targets, its bad input."""

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from baornn_torch.app import run
from baornn_torch.errors import ConfigError
from baornn_torch.experiment import build_experiment
from baornn_torch.keepout import Capsule, HalfSpace, KeepOut, Sphere
from baornn_torch.qp import IncisionVFI, QPVFIController, ZoneVFI, linearize
from baornn_torch.rollout.safety import UNSOLVED

from .conftest import RCM_POINT, READY, checkpoint_round_trip, f64, make_config

pytest.importorskip("qpsolvers")
RCM = f64(*RCM_POINT)
QUIET = ["logging.tensorboard=false", "logging.figures=false"]


def central(fn, theta, direction, h=1e-6):
    """The finite-difference rate of ``fn`` along ``direction``: an independent value of J · direction."""
    return (fn(theta + h * direction) - fn(theta - h * direction)) / (2 * h)


# --- the Jacobians -------------------------------------------------------------------------------------


@pytest.mark.parametrize("arm", ["iiwa", "iiwa_fused", "ur5e"])
def test_every_point_jacobian_matches_finite_differences(arm, request):
    kin = request.getfixturevalue(arm)
    theta = torch.rand(4, kin.n_joints, dtype=torch.float64, generator=torch.Generator().manual_seed(3)) * 2 - 1
    points, jac = kin.point_jacobians(theta)
    assert torch.equal(points, kin.link_points(theta)) or torch.allclose(points, kin.link_points(theta), atol=1e-14)
    for j in range(kin.n_joints):
        e = torch.zeros(kin.n_joints, dtype=torch.float64)
        e[j] = 1.0
        assert torch.allclose(jac[..., j], central(kin.link_points, theta, e), atol=1e-8)
    # joint i's origin moves with the joints before it only: the base joint's origin never moves
    assert torch.equal(jac[:, 0], torch.zeros_like(jac[:, 0]))


def ready_linearization(kin, batch=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    theta = f64(*READY).expand(batch, -1) + 0.2 * (torch.rand(batch, 7, dtype=torch.float64, generator=g) - 0.5)
    return theta, g


def test_every_vfi_row_is_the_rate_of_its_distance(iiwa):
    """The incision's D = d⊥² and each zone's clearance (sphere, capsule, half-space, links with thickness and
    the tool), differentiated along random joint directions, against their rows' J."""
    theta, g = ready_linearization(iiwa)
    keep_out = KeepOut(
        [Sphere((0.3, 0.2, 0.8), 0.05), Capsule((0.55, 0.13, 0.35), (0.55, 0.17, 0.8), 0.005), HalfSpace((0.0, 0.0, 0.3), (0.0, 0.0, 1.0))],
        radii=[0.07] * 7 + [0.004],
    )
    incision, zones = IncisionVFI(0.001), ZoneVFI(keep_out)
    port = RCM.expand(theta.shape[0], 3)
    directions = incision.directions(linearize(iiwa, theta))  # the rows' n_i, held fixed as θ moves
    along, j_incision = incision.distance(linearize(iiwa, theta), port, directions)
    c, j_zones = zones.distance(linearize(iiwa, theta))
    assert torch.isfinite(c).sum() == theta.shape[0] * (3 * 8 - 1)  # the half-space exempts the tool
    for _ in range(3):
        v = torch.randn(7, dtype=torch.float64, generator=g)
        rate = central(lambda q: incision.distance(linearize(iiwa, q), port, directions)[0], theta, v)
        assert torch.allclose((j_incision @ v), rate, atol=1e-7)
        finite = torch.isfinite(c)
        rate = central(lambda q: zones.distance(linearize(iiwa, q))[0], theta, v)
        assert torch.allclose((j_zones @ v)[finite], rate[finite], atol=1e-7)
    assert float(along.abs().max()) > 1e-3  # the poses are off the port: the incision rows are not trivially zero
    # the polygon's normals are unit vectors across the tool
    tool = iiwa.tool_points(theta)[1] - iiwa.tool_points(theta)[0]
    assert (
        torch.allclose(directions.norm(dim=-1), torch.ones(3, 8, dtype=torch.float64))
        and float((directions @ tool.unsqueeze(-1)).abs().max()) < 1e-12
    )


# --- the QP's hard constraints -------------------------------------------------------------------------


def controller(iiwa, keep_out=None, **options):
    return QPVFIController(iiwa, RCM, incision_bound=0.001, incision_radius=0.005, keep_out=keep_out, **options)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    seed=st.integers(0, 10_000),
    radius=st.floats(0.02, 0.12),
    gap=st.floats(0.002, 0.03),
    reach=st.floats(0.0, 0.002),
    offset=st.floats(0.0, 0.0009),
    solver=st.sampled_from(["daqp", "proxsuite", "osqp"]),
)
def test_a_step_keeps_every_hard_constraint_over_random_zones_and_poses(iiwa, seed, radius, gap, reach, offset, solver):
    """A sphere placed ``gap`` beside a random link's midpoint and a capsule beside the wrist; the port up to 0.9 mm
    off the tool's line (the bound is 1 mm); the reference up to 2 mm away (ten times the default circle's step),
    pulling anywhere, within one 10 ms step's velocity box: the step meets every VFI row and the joint box to
    the solver's tolerance, and the arm it gives stays out of the zones and inside the bound, up to the
    first-order model's own error (second order in the step)."""
    g = torch.Generator().manual_seed(seed)
    theta = f64(*READY).unsqueeze(0) + 0.05 * (torch.rand(1, 7, dtype=torch.float64, generator=g) - 0.5)
    points = iiwa.link_points(theta)[0]
    link = int(torch.randint(2, 7, (1,), generator=g))
    middle = 0.5 * (points[link] + points[link + 1])
    away = torch.randn(3, dtype=torch.float64, generator=g)
    away = (
        away
        - (away @ (points[link + 1] - points[link])) * (points[link + 1] - points[link]) / (points[link + 1] - points[link]).square().sum()
    )
    center = middle + away / away.norm() * (radius + gap + 0.001)
    wrist = points[6]
    keep_out = KeepOut(
        [
            Sphere(tuple(center.tolist()), radius, margin=0.001),
            Capsule(tuple((wrist + f64(0.0, 0.06, -0.1)).tolist()), tuple((wrist + f64(0.0, 0.06, 0.1)).tolist()), 0.01, margin=0.001),
        ],
        radii=[0.0] * 7 + [0.004],
    )
    cell = controller(iiwa, keep_out, solver=solver)
    flange, tip = iiwa.tool_points(theta)
    across = torch.linalg.cross(tip - flange, torch.randn(1, 3, dtype=torch.float64, generator=g), dim=-1)
    cell.set_rcm_point(flange + 0.6 * (tip - flange) + offset * across / across.norm())  # the port off the tool's line
    start = keep_out.clearances(points.unsqueeze(0)).amin()
    if float(start) < 0.001:  # the random zone came out on another link
        return
    x_ref = tip + reach * torch.randn(1, 3, dtype=torch.float64, generator=g)
    box = (theta - iiwa.velocity_limit * 0.01, theta + iiwa.velocity_limit * 0.01)
    P, q, G, h, lb, ub = cell.problem(theta, x_ref, box)
    step, unsolved = cell.solve(P, q, G, h, lb, ub)
    assert not bool(unsolved.any())
    finite = torch.isfinite(h)
    tol = 100 * cell.solver.tolerance
    assert float(((G @ step.unsqueeze(-1)).squeeze(-1) - h)[finite].max()) <= tol * max(1.0, float(h[finite].abs().max()))
    assert bool(((step >= lb - tol) & (step <= ub + tol)).all())
    state, info = cell(cell.initial_state(theta, x_ref), x_ref, bounds=box)
    assert bool(info.accepted.all()) and bool(iiwa.within_limits(state.theta).all())
    assert float(keep_out.clearances(iiwa.link_points(state.theta)).amin()) > 0
    assert float(info.d_perp.max()) <= 0.001 + 2e-5


def test_the_solvers_agree_on_the_step(iiwa):
    theta, _ = ready_linearization(iiwa, batch=2)
    keep_out = KeepOut([Sphere((0.3, 0.2, 0.8), 0.05, margin=0.005)], radii=[0.07] * 7 + [0.004])
    steps = {}
    for name in ("daqp", "proxsuite", "osqp"):
        cell = controller(iiwa, keep_out, solver=name)
        steps[name], unsolved = cell.solve(*cell.problem(theta, RCM + f64(0.0, 0.0, -0.12), None))
        assert not bool(unsolved.any())
    assert torch.allclose(steps["daqp"], steps["proxsuite"], atol=1e-7) and torch.allclose(steps["daqp"], steps["osqp"], atol=1e-6)


def test_without_a_binding_constraint_the_step_is_the_tasks_least_squares_step(iiwa):
    """Far from every bound the QP is the unconstrained least-squares problem: the step solves its normal
    equations, computed here from the two tasks' rows directly."""
    theta, _ = ready_linearization(iiwa, batch=2)
    cell = QPVFIController(iiwa, RCM, incision_bound=0.005, incision_gain=1.0, joint_gain=1.0)
    flange, tip = iiwa.tool_points(theta)
    cell.set_rcm_point(flange + 0.6 * (tip - flange))
    x_ref = tip + f64(0.0005, -0.0003, 0.0002)
    P, q, G, h, lb, ub = cell.problem(theta, x_ref, None)
    step, _ = cell.solve(P, q, G, h, lb, ub)
    assert torch.allclose(step, torch.linalg.solve(P, -q), atol=1e-10)
    lin = linearize(iiwa, theta)
    assert torch.allclose((lin.jacobians[:, -1] @ step.unsqueeze(-1)).squeeze(-1), x_ref - tip, atol=1e-6)


def test_the_pinocchio_tick_takes_the_same_step_as_the_controller(iiwa):
    """The benchmark's tick row computes the same QP on Pinocchio's kinematics (with the project's joint
    placements: pk parses URDF origins in float32): the same step to 1e-9 rad, with the port on the tool's
    line and 1.2 mm off it (beyond the 1 mm bound: the incision rows bind), within a 10 ms velocity box."""
    pytest.importorskip("pinocchio")
    from baornn_torch.qp.pinocchio import PinocchioQPVFI

    theta, g = ready_linearization(iiwa, batch=4, seed=5)
    flange, tip = iiwa.tool_points(theta)
    x_ref = tip + 0.002 * torch.randn(4, 3, dtype=torch.float64, generator=g)
    box = (theta - iiwa.velocity_limit * 0.01, theta + iiwa.velocity_limit * 0.01)
    peer = PinocchioQPVFI("urdf/iiwa14.urdf", iiwa.end_link, 0.30, RCM.numpy(), incision_bound=0.001).match_geometry(iiwa)
    for port_offset in (0.0, 0.0012):
        across = torch.linalg.cross(tip - flange, f64(0.0, 0.0, 1.0).expand(4, 3), dim=-1)
        port = flange + 0.6 * (tip - flange) + port_offset * across / across.norm(dim=-1, keepdim=True)
        cell = QPVFIController(iiwa, RCM, incision_bound=0.001, incision_radius=0.005)
        cell.set_rcm_point(port)
        steps, unsolved = cell.solve(*cell.problem(theta, x_ref, box))
        for b in range(4):
            peer.rcm = port[b].numpy()
            step, solved = peer.step(theta[b].numpy(), x_ref[b].numpy(), (box[0][b].numpy(), box[1][b].numpy()))
            assert solved and not bool(unsolved[b])
            assert float((torch.as_tensor(step) - steps[b]).abs().max()) <= 1e-9


@pytest.mark.slow
def test_a_qp_no_step_can_satisfy_holds_the_pose_is_counted_and_flagged(tmp_path):
    """A sphere around the iiwa's shoulder: its first two joint origins lie on the base axis and never move, so
    the segment between them stays inside whatever the joints do, and no step meets that zone's row."""
    shoulder = "{kind: sphere, name: pillar, center: [0.0, 0.0, 0.25], radius: 0.05, margin: 0.0}"
    with pytest.warns(UserWarning, match="no step meets the controller's hard constraints"):
        # the fused FK: the insertion beside an unclearable zone searches 5600 iterations, at pk's speed 29 s
        overrides = ["controller=qp_vfi", "steps=6", "trials=2", "kinematics.backend=fused", f"scene.keep_out=[{shoulder}]", *QUIET]
        metrics = run(make_config(overrides), tmp_path)
    assert metrics["qp_infeasible_steps"] == 12 and metrics["safety"]["unsolved_flags"] == 12
    assert metrics["acceptance_rate"] == 0.0 and metrics["qp_solver"] == "daqp" and metrics["qp_solver_tolerance"] == 1e-9
    import numpy as np

    rollout = np.load(tmp_path / "rollout.npz")
    assert np.array_equal(rollout["theta"][-1], rollout["theta_settled"]) and bool(((rollout["safety_flags"] & UNSOLVED) > 0).all())


# --- runs -----------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_on_the_default_circle_it_meets_the_issues_targets(tmp_path):
    metrics = run(make_config(["controller=qp_vfi", "trials=2", "kinematics.backend=fused", *QUIET]), tmp_path)
    assert metrics["tracking_rms_mm"] <= 0.005 and metrics["rcm_max_mm"] <= 0.01
    assert metrics["qp_infeasible_steps"] == 0 and metrics["incision_violation_steps"] == 0


@pytest.mark.slow
def test_it_follows_a_breathing_port_and_keeps_out_of_the_anatomy(tmp_path):
    metrics = run(make_config(["experiment=clinical_breathing", "controller=qp_vfi", "kinematics.backend=fused", *QUIET]), tmp_path / "b")
    assert metrics["rcm_max_mm"] <= 0.01 and metrics["tracking_max_mm"] <= 0.01
    metrics = run(make_config(["experiment=clinical_anatomy", "controller=qp_vfi", "kinematics.backend=fused", *QUIET]), tmp_path / "a")
    assert metrics["clearance_violation_steps"] == 0 and metrics["qp_infeasible_steps"] == 0
    # the self-motion clears both zones without giving up the path (the issue's target: 0.01 mm)
    assert metrics["tracking_max_mm"] <= 0.01 and metrics["rcm_max_mm"] <= 0.01
    # every zone binds: the VFI holds the arm at the margins (3 mm from the second instrument, 5 mm from the holder)
    zones = metrics["zones"]
    assert zones["second instrument"]["min_clearance_mm"] == pytest.approx(3.0, abs=0.1)
    assert zones["endoscope holder"]["min_clearance_mm"] == pytest.approx(5.0, abs=0.1)


@pytest.mark.slow
def test_a_virtual_fixture_keeps_the_tool_out_and_rejoins_the_path(tmp_path):
    metrics = run(make_config(["experiment=clinical_fixture", "controller=qp_vfi", "kinematics.backend=fused", *QUIET]), tmp_path)
    assert metrics["zones"]["vessel"]["violation_steps"] == 0 and metrics["zones"]["vessel"]["min_clearance_mm"] >= 2.0 - 1e-3
    assert metrics["fixture_steps"] > 0 and metrics["tracking_max_mm"] > 1.0  # it gave way inside the vessel's shadow
    assert metrics["tracking_max_outside_fixture_mm"] <= 0.05


@pytest.mark.slow
def test_its_run_resumes_from_a_checkpoint_bit_identically(iiwa, tmp_path):
    from baornn_torch.rollout import Recorder, UnrolledNetwork
    from baornn_torch.trajectories import Circle

    steps = 12

    def network():
        cell = controller(iiwa)
        return cell, UnrolledNetwork(cell, 1, dt=0.01)

    def prepared(net):
        recorder = Recorder()
        state, _ = net.prepare(f64(*READY).expand(2, -1).clone(), Circle().reference(RCM, steps), Circle().start(RCM), recorder=recorder)
        return state, recorder

    full, _, resumed = checkpoint_round_trip(network, prepared, 5, steps, tmp_path / "checkpoint.pt")
    assert resumed.steps_done == steps and torch.equal(resumed.buffers["theta"], full.buffers["theta"])


# --- bad input ------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("controller.gain=-1", "controller.gain must be in (0, 2], got -1.0"),
        ("controller.incision_bound=0.006", "controller.incision_bound must be in (0, 0.005] m (the incision radius), got 0.006"),
        ("controller.incision_bound=0", "controller.incision_bound must be in (0, 0.005] m (the incision radius), got 0.0"),
        ("controller.zone_gain=1.5", "controller.zone_gain must be in (0, 1] (a VFI gain per control step), got 1.5"),
        ("controller.solver=cvxopt", "controller.solver must be one of ['daqp', 'osqp', 'proxsuite'], got 'cvxopt'"),
    ],
)
def test_bad_input_is_one_line(override, message):
    with pytest.raises(ConfigError) as info:
        build_experiment(make_config(["controller=qp_vfi", override]))
    assert str(info.value) == message


def test_a_solver_that_is_not_installed_says_which_package_installs_it(monkeypatch):
    import qpsolvers

    monkeypatch.setattr(qpsolvers, "available_solvers", ["daqp"])
    with pytest.raises(ConfigError) as info:
        build_experiment(make_config(["controller=qp_vfi", "controller.solver=osqp"]))
    assert (
        str(info.value)
        == "controller.solver=osqp is not installed: pip install osqp (or the project's extra: pip install 'baornn_torch[qp]')"
    )
