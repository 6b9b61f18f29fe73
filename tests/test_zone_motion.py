"""BAORNN+'s zone-aware self-motion (issue 21): the self-motion it adds leaves the tip and the tool's line in
place to first order, raises the clearance of a zone the arm approaches, and does nothing where it has nothing
to do. Geometry: a pose whose tool line passes exactly through the port (d⊥ = 0), so the self-motion is the
iiwa's two-dimensional null space of the tip and the line."""

import pytest
import torch

from baornn_torch.errors import ConfigError
from baornn_torch.keepout import KeepOut, Sphere
from baornn_torch.objective import rcm_geometry
from baornn_torch.plus.per_step import Curvature, CurvatureProbe
from baornn_torch.plus.zone_motion import BUFFER, GAIN, MAX_STEP, MIN_RATE, ZoneSelfMotion
from baornn_torch.presets import compose
from baornn_torch.state import ControlStep

from .conftest import READY, f64

ELBOW = 3  # link point index of the elbow (joint 4's origin)


def through_port(iiwa):
    """READY, with P_rcm put on its tool line a third of the way from the flange: d⊥ = 0, κ = 1/3."""
    theta = f64(*READY)[None]
    pose = iiwa(theta)
    port = pose.flange[0] + (pose.tip[0] - pose.flange[0]) / 3
    return theta, port, pose.tip[0]


def cell_with(iiwa, port, zones=None, rcm_weight=2.5):
    keep_out = None if zones is None else KeepOut(zones)
    return compose(iiwa, port, rcm_weight, predictive=True, self_motion_filter=True, zone_self_motion=True, keep_out=keep_out)


def the_step(cell, theta, x_ref, velocity, bounds=None):
    state = cell.initial_state(theta, x_ref)
    step = ControlStep(state, x_ref, bounds, velocity)
    return step, Curvature(CurvatureProbe(theta.shape[1]), cell, state, bounds)


def self_motion(iiwa, port, theta, x_ref):
    """The elbow's swing at θ: the unit self-motion direction (1, m) that moves the elbow most (the other is
    the roll about the tool, mostly joint 7), and the elbow's velocity along it (3,) [m/rad]."""
    cell = cell_with(iiwa, port)
    step, curvature = the_step(cell, theta, x_ref, torch.zeros_like(theta))
    vectors, _ = ZoneSelfMotion.directions(cell, step, curvature)
    t = 1e-6
    rates = []
    for i in range(2):
        direction = vectors[:, :, i]
        ahead, behind = iiwa.link_points(theta + t * direction), iiwa.link_points(theta - t * direction)
        rates.append((direction, (ahead[0, ELBOW] - behind[0, ELBOW]) / (2 * t)))
    return max(rates, key=lambda pair: float(pair[1].norm()))


def approaching(iiwa, gap=0.008, speed=0.015):
    """A sphere ``gap`` beyond its margin from the elbow, on the side that the self-motion v (``speed`` rad
    along the elbow's swing, which moves the elbow by about 0.09 m/rad) drives it to."""
    theta, port, x_ref = through_port(iiwa)
    direction, elbow_rate = self_motion(iiwa, port, theta, x_ref)
    elbow = iiwa.link_points(theta)[0, ELBOW]
    radius, margin = 0.05, 0.005
    center = elbow + elbow_rate / elbow_rate.norm() * (radius + margin + gap)
    zone = Sphere(tuple(center.tolist()), radius, margin=margin)
    return theta, port, x_ref, speed * direction, zone


def test_the_self_motion_directions_count_the_tasks_rank(iiwa):
    theta, port, x_ref = through_port(iiwa)
    for weight, expected in ((2.5, [True, True, False, False]), (0.0, [True] * 4)):
        cell = cell_with(iiwa, port, rcm_weight=weight)
        step, curvature = the_step(cell, theta, x_ref, torch.zeros_like(theta))
        assert ZoneSelfMotion.directions(cell, step, curvature)[1][0].tolist() == expected
    # a locked joint (its box closed) takes one direction away
    lower, upper = theta - 0.1, theta + 0.1
    lower[0, 2] = upper[0, 2] = theta[0, 2]
    cell = cell_with(iiwa, port)
    step, curvature = the_step(cell, theta, x_ref, torch.zeros_like(theta), (lower, upper))
    assert ZoneSelfMotion.directions(cell, step, curvature)[1][0].tolist() == [True, False, False, False]


def test_the_added_motion_moves_neither_the_tip_nor_the_line_to_first_order(iiwa):
    theta, port, x_ref, velocity, zone = approaching(iiwa)
    cell = cell_with(iiwa, port, [zone])
    step, curvature = the_step(cell, theta, x_ref, velocity)
    delta = ZoneSelfMotion().correction(cell, step, curvature)
    assert 1e-4 < float(delta.norm()) <= MAX_STEP + 1e-15
    unit, t = delta / delta.norm(), 1e-5
    ahead, behind = iiwa(theta + t * unit), iiwa(theta - t * unit)
    tip_rate = float((ahead.tip - behind.tip).norm()) / (2 * t)
    d_perp = [float(rcm_geometry(p.flange, p.tip, port)[1].sqrt()) for p in (ahead, behind)]
    # a joint motion of the same size in a task direction moves the tip by ~0.1–1 m/rad
    assert tip_rate < 1e-3 and max(d_perp) / t < 1e-3


def test_the_added_motion_keeps_an_approaching_zone_on_its_approach_law(iiwa):
    theta, port, x_ref, velocity, zone = approaching(iiwa)
    cell = cell_with(iiwa, port, [zone])
    step, curvature = the_step(cell, theta, x_ref, velocity)
    moved = ZoneSelfMotion()(cell, step, curvature).velocity
    slack = ZoneSelfMotion.slack(cell, torch.stack([theta, theta + velocity, theta + moved]))[0, :, 0]
    now, unsteered, steered = slack.tolist()
    assert unsteered < now - 0.001  # the extrapolated motion alone drives the elbow 1+ mm towards the zone
    floor = (1 - GAIN) * now + GAIN * BUFFER
    assert steered == pytest.approx(floor, abs=1e-5)  # the law's floor, up to the linearisation
    assert float((moved - velocity).norm()) < MAX_STEP  # within the cap, so the law is met in full


def test_a_step_beyond_the_cap_is_cut_to_it_and_pushes_the_zone_back_all_the_same(iiwa):
    theta, port, x_ref, velocity, zone = approaching(iiwa, speed=0.05)
    cell = cell_with(iiwa, port, [zone])
    step, curvature = the_step(cell, theta, x_ref, velocity)
    delta = ZoneSelfMotion().correction(cell, step, curvature)
    assert float(delta.norm()) == pytest.approx(MAX_STEP, rel=1e-12)
    slack = ZoneSelfMotion.slack(cell, torch.stack([theta + velocity, theta + velocity + delta]))[0, :, 0]
    assert float(slack[1] - slack[0]) > 0.5 * 0.09 * MAX_STEP  # the elbow's swing moves it ~0.09 m/rad


def test_it_does_nothing_without_zones_without_motion_or_far_from_every_zone(iiwa):
    theta, port, x_ref, velocity, near = approaching(iiwa)
    step, curvature = the_step(cell_with(iiwa, port), theta, x_ref, velocity)
    assert ZoneSelfMotion()(cell_with(iiwa, port), step, curvature) is step  # no zones
    cell = cell_with(iiwa, port, [near])
    step, curvature = the_step(cell, theta, x_ref, None)
    assert ZoneSelfMotion()(cell, step, curvature) is step  # no motion yet (the first control step)
    far = Sphere(tuple((torch.tensor(near.center) + 0.03).tolist()), near.radius, margin=near.margin)  # beyond INFLUENCE
    cell = cell_with(iiwa, port, [far])
    step, curvature = the_step(cell, theta, x_ref, velocity)
    assert torch.equal(ZoneSelfMotion().correction(cell, step, curvature), torch.zeros_like(theta))


@pytest.mark.parametrize("margin", [0.0, 0.008])
def test_a_zone_by_the_tool_is_left_to_g_self_motion_cannot_move_the_tool(iiwa, margin):
    theta, port, x_ref, velocity, _ = approaching(iiwa)
    # a vessel 5 mm beside the tool's tip: the port and the tip fix the tool, so its clearance's rates are ~0;
    # with an 8 mm margin the tool is inside it, and the penalty (weight 1e4) bends g's curvature both ways
    side = torch.linalg.cross(x_ref - port, f64(0.0, 0.0, 1.0))
    vessel = Sphere(tuple((x_ref + side / side.norm() * 0.015).tolist()), 0.01, margin=margin)
    cell = compose(iiwa, port, 2.5, predictive=True, zone_self_motion=True, keep_out=KeepOut([vessel], weight=1e4))
    step, curvature = the_step(cell, theta, x_ref, velocity)
    assert (float(step.state.penalty) > 0) == (margin > 0)
    vectors, selected = ZoneSelfMotion.directions(cell, step, curvature)
    rho = 1e-5
    probes = theta + rho * vectors[0, :, :2].T  # the two self-motion directions
    tip_rates = (iiwa(probes).tip - iiwa(theta).tip).norm(dim=-1) / rho
    assert float(tip_rates.max()) < 1e-3
    rates = (ZoneSelfMotion.slack(cell, probes[:, None]) - ZoneSelfMotion.slack(cell, theta[None])) / rho
    assert float(rates.abs().max()) < MIN_RATE
    assert torch.equal(ZoneSelfMotion().correction(cell, step, curvature), torch.zeros_like(theta))


def test_the_switch_is_an_ablation_keyword_and_needs_the_predictive_robot(iiwa):
    theta, port, x_ref, _, zone = approaching(iiwa)
    on = compose(iiwa, port, 2.5, predictive=True, zone_self_motion=True, keep_out=KeepOut([zone]))
    off = compose(iiwa, port, 2.5, predictive=True, keep_out=KeepOut([zone]))
    assert any(isinstance(p, ZoneSelfMotion) for p in on.per_step.parts)
    assert not any(isinstance(p, ZoneSelfMotion) for p in off.per_step.parts)
    with pytest.raises(ConfigError, match="zone_self_motion=True needs predictive=True"):
        compose(iiwa, port, 2.5, zone_self_motion=True)


def test_with_zones_one_batch_of_probe_robots_gives_both_curvatures(iiwa, monkeypatch):
    theta, port, x_ref, velocity, zone = approaching(iiwa)
    cell = cell_with(iiwa, port, [zone])
    step, curvature = the_step(cell, theta, x_ref, velocity)
    calls = []
    real = CurvatureProbe.curvatures
    monkeypatch.setattr(
        CurvatureProbe, "curvatures", lambda self, c, s, with_task=False: calls.append(with_task) or real(self, c, s, with_task)
    )
    assert curvature.task_eigen is not None and curvature.eigen is not None and calls == [True]
    probe = CurvatureProbe(7)
    # the task's H is g's without the penalty: the same as g's where no link is inside a margin (here)
    torch.testing.assert_close(probe(cell, step.state, task_only=True), probe(cell, step.state), rtol=0, atol=0)
