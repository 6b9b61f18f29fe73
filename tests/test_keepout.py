"""Keep-out zones with thickness (issue 21): the segment distance, capsule zones, links as capsules, the
clearance every controller is measured by, the virtual fixture's steps, and the anatomy scene."""

import math
import warnings

import pytest
import torch

from baornn_torch.app import run
from baornn_torch.errors import ConfigError, InfeasiblePath
from baornn_torch.experiment import build_experiment
from baornn_torch.keepout import Capsule, KeepOut, Sphere, segment_distance

from .conftest import f64, make_config


def brute_force(p1, q1, p2, q2, n=801):
    """The least distance over n × n points of the two segments: an independent estimate."""
    s = torch.linspace(0, 1, n, dtype=torch.float64)
    a = p1 + s[:, None] * (q1 - p1)
    b = p2 + s[:, None] * (q2 - p2)
    return float(torch.cdist(a, b).min())


def test_the_segment_distance_agrees_with_sampling_the_segments():
    gen = torch.Generator().manual_seed(7)
    for _ in range(20):
        p1, q1, p2, q2 = (torch.rand(3, generator=gen, dtype=torch.float64) for _ in range(4))
        assert float(segment_distance(p1, q1, p2, q2)) == pytest.approx(brute_force(p1, q1, p2, q2), abs=2e-3)
    # parallel segments side by side, 0.3 apart, overlapping along their length
    assert float(segment_distance(f64(0, 0, 0), f64(1, 0, 0), f64(0.5, 0.3, 0), f64(2, 0.3, 0))) == pytest.approx(0.3, abs=1e-12)
    # collinear, apart along their line by 0.5
    assert float(segment_distance(f64(0, 0, 0), f64(1, 0, 0), f64(1.5, 0, 0), f64(3, 0, 0))) == pytest.approx(0.5, abs=1e-12)
    # crossing at right angles 0.2 apart; a point-like segment against a segment
    assert float(segment_distance(f64(-1, 0, 0), f64(1, 0, 0), f64(0, -1, 0.2), f64(0, 1, 0.2))) == pytest.approx(0.2, abs=1e-12)
    assert float(segment_distance(f64(0.5, 0.4, 0), f64(0.5, 0.4, 0), f64(0, 0, 0), f64(1, 0, 0))) == pytest.approx(0.4, abs=1e-12)


def test_a_capsule_and_a_thick_link_by_hand():
    zone = Capsule(start=(0, 0, 0), end=(0, 0, 1), radius=0.1)
    # a link crossing 0.5 m from the capsule's axis, at mid-height: 0.4 m clear, 0.35 m with a 5 cm radius
    link = f64(0.5, -1, 0.5, 0.5, 1, 0.5).reshape(2, 3)
    tool = f64(0.5, 1, 0.5, 0.5, 1, 0.0).reshape(2, 3)[1:]  # the tool goes on from the link's end
    points = torch.cat([link, tool])[None]  # (1, 3, 3): two segments, the second the tool
    assert float(KeepOut([zone])(points)[1]) == pytest.approx(0.4, abs=1e-12)
    thick = KeepOut([zone], radii=[0.05, 0.004])
    per_segment = thick.clearances(points)[0, 0]
    assert per_segment.tolist() == pytest.approx([0.35, math.hypot(0.5, 1.0) - 0.1 - 0.004], abs=1e-12)
    with pytest.raises(ConfigError, match=r"link radii: 3 given, the arm has 2 segments \(1 links and the tool\)"):
        KeepOut([zone], radii=[0.05, 0.05, 0.004]).clearances(points)


def test_the_capsules_taken_together_give_each_capsules_own_clearance_to_the_bit():
    """KeepOut runs its capsules in one stacked pass: the same operations on each element as one capsule at a
    time, so the same bits, for a batch of polylines with a point-like segment, beside a sphere and a capsule
    that exempts the tool; and within sampling's error of the distance by hand."""
    zones = [
        Capsule((0.5, 0.1, 0.3), (0.6, -0.1, 0.5), 0.02),
        Sphere((0.4, 0.0, 0.6), 0.05),
        Capsule((0.3, 0.2, 0.1), (0.35, 0.25, 0.7), 0.01, include_tool=False),
        Capsule((0.7, 0.0, 0.2), (0.7, 0.0, 0.2001), 0.03),
    ]
    keep_out = KeepOut(zones, radii=[0.05] * 5 + [0.004])
    points = torch.rand(4, 3, 7, 3, dtype=torch.float64, generator=torch.Generator().manual_seed(5))
    points[0, 0, 3] = points[0, 0, 2]  # a segment of no length
    start, end = points[..., :-1, :], points[..., 1:, :]
    thickness = torch.tensor([0.05] * 5 + [0.004], dtype=torch.float64)
    found = keep_out.clearances(points)
    for i, zone in enumerate(zones):
        own = zone.clearance(start, end) - thickness
        if not zone.include_tool:
            own[..., -1] = float("inf")
        assert torch.equal(found[i], own), zone
    alone = KeepOut(zones[:1], radii=[0.05] * 5 + [0.004]).clearances(points)[0]  # one capsule takes the same pass
    assert torch.equal(alone, zones[0].clearance(start, end) - thickness)
    a, b = f64(*zones[0].start), f64(*zones[0].end)
    by_hand = brute_force(points[1, 2, 4], points[1, 2, 5], a, b) - 0.02 - 0.05
    assert abs(float(found[0, 1, 2, 4]) - by_hand) < 1e-4


def test_a_zones_slack_is_its_least_clearance_over_the_segments_less_its_margin():
    zones = KeepOut([Sphere((0.0, 0.0, 0.0), 0.1, margin=0.02), Sphere((0.0, 0.0, 1.0), 0.05)])
    # two poses of a two-segment polyline: the first passes 0.3 m from the origin (a segment along y at x = 0.3),
    # the second 0.15 m (at x = 0.15); both are 1 m below the second sphere's centre, less 0.2 at their top end
    points = torch.stack([f64(0.3, -1, 0, 0.3, 0, 0, 0.3, 0, 0.8).reshape(3, 3), f64(0.15, -1, 0, 0.15, 0, 0, 0.15, 0, 0.8).reshape(3, 3)])
    slack = zones.slack(points)
    assert slack.shape == (2, 2)
    torch.testing.assert_close(slack[0], f64(0.3 - 0.1 - 0.02, 0.15 - 0.1 - 0.02))
    torch.testing.assert_close(slack[1], f64(0.3**2 + 0.2**2, 0.15**2 + 0.2**2).sqrt() - 0.05)


@pytest.mark.parametrize(
    "build, message",
    [
        (
            lambda: Capsule(start=(0, 0, 0), end=(0, 0, 0), radius=0.1),
            "capsule start and end must differ (a length > 0 m), both are [0.0, 0.0, 0.0]",
        ),
        (lambda: Capsule(start=(0, 0, 0), end=(0, 0, 1), radius=0.0), "capsule radius must be > 0 m, got 0.0"),
        (lambda: KeepOut([Sphere(center=(0, 0, 0), radius=0.1)], radii=[0.1, -0.01]), "link radii must be >= 0 m, got [0.1, -0.01]"),
    ],
)
def test_bad_zones_are_one_clear_line(build, message):
    with pytest.raises(ConfigError) as info:
        build()
    assert message in str(info.value) and "\n" not in str(info.value)


def test_link_radii_of_the_wrong_length_are_one_line():
    with pytest.raises(ConfigError) as info:
        build_experiment(make_config(["scene=anatomy", "robot.link_radii=[0.08,0.08]"]))
    assert str(info.value) == "robot.link_radii has 2 radii, iiwa14 has 7 links (one per joint): give 7"


@pytest.mark.slow
def test_every_controller_is_measured_against_the_zones_and_the_fixture_steps_are_counted(tmp_path):
    """The default line passes 10 cm below the port. A 1 cm sphere 5 cm below the port sits on the tool's line at
    the line's middle: following step k (s = k/20) exactly puts the 4 mm tool into it while the tip is less
    than 2 × 14 mm from the middle, |s − 1/2| · 0.1 m / 2 < 0.014 m, that is k = 5..15 (11 steps)."""
    vessel = "{kind: sphere, name: vessel, center: [0.55, 0.0, 0.30], radius: 0.01, margin: 0.0, fixture: true}"
    beside = "{kind: sphere, name: beside, center: [0.65, 0.0, 0.30], radius: 0.01, margin: 0.0}"
    overrides = ["controller=rcm_jacobian", "trajectory=line", "steps=20", "logging.tensorboard=false", "logging.figures=false"]
    metrics = run(make_config([*overrides, f"scene.keep_out=[{vessel},{beside}]"]), tmp_path / "on")
    assert metrics["fixture_steps"] == 11 and set(metrics["zones"]) == {"vessel", "beside"}
    # the Jacobian controller cannot see the zone: at the middle its tool's axis runs through the vessel's centre
    assert metrics["zones"]["vessel"]["violation_steps"] > 0
    assert metrics["zones"]["vessel"]["min_clearance_mm"] == pytest.approx(-14.0, abs=0.5)
    assert metrics["zones"]["beside"]["violation_steps"] == 0 and metrics["zones"]["beside"]["min_clearance_mm"] > 50
    assert metrics["tracking_max_outside_fixture_mm"] <= metrics["tracking_max_mm"]
    # the pre-flight check saw the same 11 recorded steps cross the fixture (and warned: it is a fixture)
    assert metrics["feasibility"]["feasible"] and metrics["feasibility"]["fixture_points"] == 11
    assert metrics["feasibility"]["first_fixture_point"]["step"] == 4 and metrics["feasibility"]["first_fixture_point"]["zone"] == "vessel"
    metrics = run(make_config([*overrides, f"scene.keep_out=[{beside}]"]), tmp_path / "off")
    assert metrics["fixture_steps"] == 0 and metrics["tracking_max_outside_fixture_mm"] == pytest.approx(metrics["tracking_max_mm"])
    assert metrics["feasibility"]["fixture_points"] == 0


def test_a_path_through_a_zone_that_is_no_fixture_is_refused_naming_the_zone_and_the_step(tmp_path):
    vessel = "{kind: sphere, name: vessel, center: [0.55, 0.0, 0.30], radius: 0.01, margin: 0.0}"
    cfg = make_config(["controller=rcm_jacobian", "trajectory=line", "steps=20", f"scene.keep_out=[{vessel}]"])
    with pytest.raises(InfeasiblePath) as info:
        run(cfg, tmp_path)
    message = str(info.value)
    assert "\n" not in message and message.startswith("the path is not reachable outside the keep-out zones: step 4 of 20")
    assert "inside zone 'vessel'" in message and "11 of" in message


@pytest.mark.slow
def test_in_the_anatomy_scene_an_arm_that_ignores_the_zones_enters_them_and_baornn_plus_enters_none(tmp_path):
    # the preset's circle in 300 steps rather than 1000: the zones are entered all along the path (measured at
    # 1000, 500 and 300 steps: 381, 191 and 123 steps inside the holder, 90, 45 and 27 inside the instrument)
    common = [
        "experiment=clinical_anatomy",
        "steps=300",
        "kinematics.backend=fused",
        "logging.tensorboard=false",
        "logging.figures=false",
        "controller.pairs=16",
        "controller.iterations_per_step=5",
    ]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        blind = run(make_config([*common, "scene.keep_out_mode=measure"]), tmp_path / "measure")
        jacobian = run(make_config([*common, "controller=rcm_jacobian"]), tmp_path / "jacobian")
        plus = run(make_config(common), tmp_path / "avoid")
    # the second instrument and the endoscope holder each matter: an arm that does not avoid them enters one or the
    # other, as its self-motion goes (BAORNN+ with the zones only measured swings its elbow into the holder, the
    # extended-Jacobian controller's forearm passes through the instrument)
    assert blind["zones"]["endoscope holder"]["violation_steps"] > 0
    assert jacobian["zones"]["second instrument"]["violation_steps"] > 0
    assert all(zone["violation_steps"] == 0 for zone in plus["zones"].values())
    assert plus["clearance_violation_steps"] == 0 and plus["incision_violation_steps"] == 0
    # and keeps out while it tracks: its zone-aware self-motion clears the zones ahead (0.0029 mm at this
    # budget in the 2026-12-17 bench row, 1000 steps; 0.61 mm on 2026-12-16, when only g's penalty kept it out)
    assert plus["tracking_max_mm"] < 0.02
