"""Planning: reachability through a port, the pre-flight check of a run, and the baornn-plan app.

Verdicts are checked against geometry worked out by hand (depth beyond the tool, a pose's own tool line)
and against an independent method (the extended-Jacobian controller from many starts)."""

import copy
import json
import math
import os
import subprocess
import sys

import pytest
import torch

from baornn_torch.app import run
from baornn_torch.errors import ConfigError, InfeasiblePath, NonFiniteError
from baornn_torch.kinematics import PROJECT_ROOT
from baornn_torch.planning import ReachOptions, search_reach
from baornn_torch.planning.app import plan
from baornn_torch.planning.feasibility import check_path, sample_path
from baornn_torch.planning.peer import jacobian_reach
from baornn_torch.planning.sets import port_disc, target_grid

from .conftest import RCM_POINT, READY, f64, make_config, run_console

#: the issue's infeasible scene: joint 6 would need more than its 120° on part of this circle
INFEASIBLE = ["scene.rcm_point=[0.60,-0.10,0.40]", "scene.tip_length=0.35", "trajectory.radius=0.04"]
FAST = ReachOptions(starts=8, iterations=40)
#: the same search with the S-R-S proofs off, so that its "no"s are the search's own
SEARCH_ONLY = ReachOptions(starts=8, iterations=40, proofs=False)


def valid_line(kinematics, kappa_port=0.5):
    """A pose of the arm and, on its tool line, a port at κ = ``kappa_port`` and the tip."""
    pose = f64(*READY) + f64(0.2, -0.1, 0.3, 0.2, -0.2, 0.1, 0.4)
    flange, tip = (t[0] for t in kinematics.tool_points(pose[None]))
    return pose, flange + kappa_port * (tip - flange), tip, flange


# --- geometry truths -------------------------------------------------------------------------------


def test_a_target_deeper_than_the_tool_is_unreachable(iiwa_fused):
    port = f64(*RCM_POINT)
    deep = port + f64(0.0, 0.0, -0.31)  # 1 cm beyond the 0.30 m tool
    result = search_reach(iiwa_fused, port, deep[None], f64(*READY), FAST)
    assert not bool(result.reachable[0, 0]) and bool(result.too_deep[0, 0])
    # the least tip error any pose through the port can have is depth − L, worked out by hand: 10 mm
    assert float(result.tip_error[0, 0]) == pytest.approx(0.01, abs=1e-12)
    assert "insertion depth exceeds the tool length by 10.0 mm" in result.binding(0, 0, iiwa_fused)


def test_a_port_beyond_the_arm_reach_is_answered_without_a_search(iiwa_fused):
    port = f64(3.0, 0.0, 0.3)
    result = search_reach(iiwa_fused, port, (port + f64(0.0, 0.0, -0.1))[None], f64(*READY), FAST)
    assert bool(result.beyond_reach[0, 0]) and not bool(result.reachable[0, 0])
    # the flange must be 0.2 m above the port, at (3.0, 0, 0.5): 3.0005 m from the first joint at (0, 0, 0.1575)
    assert float(result.flange_distance[0, 0]) == pytest.approx(math.hypot(3.0, 0.5 - 0.1575), abs=1e-9)
    assert "beyond the arm's reach" in result.binding(0, 0, iiwa_fused) and math.isnan(float(result.tip_error[0, 0]))
    assert result.starts_used[0, 0] == 0  # no start was spent on it


def test_a_target_on_a_valid_pose_tool_line_is_reachable_from_random_starts(iiwa_fused):
    pose, port, tip, _ = valid_line(iiwa_fused)
    result = search_reach(iiwa_fused, port, tip[None], home=None, options=FAST)  # no hint of the pose
    assert bool(result.reachable[0, 0])
    assert float(result.tip_error[0, 0]) <= 1e-5 and float(result.d_perp[0, 0]) <= 1e-5
    assert 0.0 <= float(result.kappa[0, 0]) <= 1.0
    assert bool(iiwa_fused.within_limits(result.theta[0])[0])
    # the pose found is a valid one by its own forward kinematics
    flange, found_tip = (t[0] for t in iiwa_fused.tool_points(result.theta[0, :1]))
    assert float((found_tip - tip).norm()) <= 1e-5


def test_moving_the_port_along_its_tool_axis_keeps_an_on_axis_target_reachable(iiwa_fused):
    _, _, tip, flange = valid_line(iiwa_fused)
    ports = torch.stack([flange + k * (tip - flange) for k in (0.2, 0.5, 0.8, 1.0)])
    result = search_reach(iiwa_fused, ports, tip[None], home=None, options=FAST)
    assert bool(result.reachable.all())
    # the same target through the port mirrored to the flange's far side (κ > 1 for any pose): never
    behind = flange - 0.5 * (tip - flange)
    assert not bool(search_reach(iiwa_fused, behind, tip[None], options=FAST).reachable.any())


def test_narrowing_the_joint_limits_never_adds_reachable_targets(iiwa_fused):
    port = f64(*RCM_POINT)
    targets = target_grid([0.55, 0.0, 0.25], [0.12, 0.12, 0.08], [3, 3, 3])
    wide = search_reach(iiwa_fused, port, targets, f64(*READY), FAST).reachable[0]
    narrow_kin = copy.deepcopy(iiwa_fused)
    narrow_kin.upper[5] = math.radians(60.0)  # joint 6 is what binds on the shallow edge of the grid
    narrow_kin.lower[5] = math.radians(-60.0)
    narrow = search_reach(narrow_kin, port, targets, f64(*READY).clamp(narrow_kin.lower, narrow_kin.upper), FAST).reachable[0]
    assert bool((narrow <= wide).all())  # narrow ⊆ wide
    assert int(narrow.sum()) < int(wide.sum())  # and the narrowing bites, so the test can fail


@pytest.mark.slow
def test_small_grid_agrees_with_the_jacobian_baseline(iiwa):
    port = f64(*RCM_POINT)
    targets = target_grid([0.55, 0.0, 0.27], [0.12, 0.12, 0.04], [3, 3, 2])  # the shallow layer holds "no"s
    ours = search_reach(iiwa, port, targets, f64(*READY)).reachable[0]
    peer = jacobian_reach(iiwa, port, targets, starts=32, iterations=200, home=f64(*READY)).reachable
    assert 0 < int(ours.sum()) < len(targets)  # both verdicts occur
    assert torch.equal(ours, peer)


def test_the_search_is_reproducible_under_its_seed(iiwa_fused):
    port = f64(*RCM_POINT)
    targets = target_grid([0.55, 0.0, 0.29], [0.12, 0.12, 0.0], [2, 2, 1])
    a, b = (search_reach(iiwa_fused, port, targets, None, SEARCH_ONLY) for _ in range(2))
    assert 0 < int(a.reachable.sum()) < 4  # both verdicts, so every start of the "no"s is replayed
    assert torch.equal(a.reachable, b.reachable) and torch.equal(a.theta, b.theta)


def test_the_pool_gives_the_same_verdicts_in_small_batches(iiwa_fused):
    port = f64(*RCM_POINT)
    targets = target_grid([0.55, 0.0, 0.27], [0.12, 0.12, 0.04], [3, 3, 2])
    whole = search_reach(iiwa_fused, port, targets, f64(*READY), SEARCH_ONLY).reachable
    pooled = search_reach(iiwa_fused, port, targets, f64(*READY), ReachOptions(starts=8, iterations=40, batch=5, proofs=False)).reachable
    assert 0 < int(whole.sum()) < len(targets)
    assert torch.equal(whole, pooled)


@pytest.mark.slow
def test_a_float32_model_is_searched_in_float64_with_the_same_verdicts(iiwa_fused, tmp_path):
    port = f64(*RCM_POINT)
    targets = target_grid([0.55, 0.0, 0.27], [0.12, 0.12, 0.04], [3, 3, 2])
    wide = search_reach(iiwa_fused, port, targets, f64(*READY), FAST)
    single = copy.deepcopy(iiwa_fused).float()
    narrow = search_reach(single, port.float(), targets.float(), f64(*READY).float(), FAST)
    assert torch.equal(narrow.reachable, wide.reachable) and narrow.tip_error.dtype == torch.float64
    assert single.lower.dtype == torch.float32  # the caller's model is left as it was
    metrics = run(
        make_config(
            overrides=[
                "dtype=float32",
                "steps=30",
                "controller.iterations_per_step=2",
                "logging.tensorboard=false",
                "logging.figures=false",
            ]
        ),
        tmp_path,
    )
    assert metrics["feasibility"]["feasible"] is True  # a float32 run of the default scene is not refused


def test_path_sampling_keeps_the_ends_and_the_spacing():
    path = torch.stack(
        [torch.linspace(0, 0.01, 101, dtype=torch.float64), torch.zeros(101, dtype=torch.float64), torch.zeros(101, dtype=torch.float64)],
        -1,
    )  # 10 mm in 0.1 mm steps
    chosen = sample_path(path, 0.002)
    assert chosen.tolist() == [0, 20, 40, 60, 80, 100]
    with pytest.raises(ConfigError, match="feasibility.spacing"):
        sample_path(path, 0.0)


def test_check_path_finds_the_first_unreachable_step(iiwa_fused):
    port = f64(*RCM_POINT)
    # straight down from the port, 1 mm apart at depths 200.5 … 400.5 mm: the 0.30 m tool reaches no deeper
    # than 300 mm, so path point 100 (300.5 mm) is the first it cannot reach; point 0 is x_r(0), point 1 step 0
    depth = 0.2005 + 0.001 * torch.arange(201, dtype=torch.float64)
    path = port + torch.stack([torch.zeros_like(depth), torch.zeros_like(depth), -depth], -1)
    verdict = check_path(iiwa_fused, port, path, f64(*READY), lead_steps=0, spacing=0.02, options=FAST)
    assert not verdict.feasible
    assert verdict.first["step"] == 99 and verdict.first["step_label"] == "step 99 of 200"
    assert verdict.unreachable >= 1 and verdict.checked < 201  # the unreachable stretch is sampled, not searched step by step
    assert "insertion depth exceeds the tool length" in verdict.first["binding"]


# --- the pre-flight check in a run -------------------------------------------------------------------


@pytest.mark.slow
def test_the_default_run_passes_the_check(tmp_path):
    cfg = make_config(overrides=["steps=40", "controller.iterations_per_step=2", "logging.tensorboard=false", "logging.figures=false"])
    metrics = run(cfg, tmp_path)
    assert metrics["feasibility"]["feasible"] is True and metrics["feasibility"]["check"] == "refuse"
    assert metrics["feasibility"]["checked"] >= 2


@pytest.mark.slow
def test_an_unreachable_path_is_refused_with_the_reason(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(PROJECT_ROOT))
    proc = subprocess.run(
        [sys.executable, str(PROJECT_ROOT / "scripts" / "run.py"), *INFEASIBLE, f"hydra.run.dir={tmp_path}"],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        cwd=PROJECT_ROOT,
    )
    assert proc.returncode == 2
    errors = [line for line in proc.stderr.splitlines() if line.startswith("baornn: error:")]
    assert len(errors) == 1 and "Traceback" not in proc.stderr
    assert "not reachable through the incision" in errors[0] and "joint 6 would need at least" in errors[0] and "step " in errors[0]
    # nothing written but the refusal record (and Hydra's own log)
    assert {p.name for p in tmp_path.iterdir()} <= {"metrics.json", ".hydra", "baornn.log"}
    record = json.loads((tmp_path / "metrics.json").read_text())
    assert record["refused"] is True and record["feasibility"]["feasible"] is False
    first = record["feasibility"]["first_unreachable"]
    assert first["binding"].startswith("joint 6 would need at least") and first["tip_error_mm"] is None  # proven: no pose to report


@pytest.mark.slow
def test_warn_runs_on_and_records_the_verdict(tmp_path, capsys):
    cfg = make_config(
        overrides=[
            *INFEASIBLE,
            "feasibility.check=warn",
            "steps=30",
            "controller.iterations_per_step=2",
            "logging.tensorboard=false",
            "logging.figures=false",
            "feasibility.spacing=0.01",
        ]
    )
    metrics = run(cfg, tmp_path)
    assert metrics["feasibility"]["feasible"] is False and metrics["feasibility"]["check"] == "warn"
    assert "feasibility.check=warn" in capsys.readouterr().err
    assert (tmp_path / "rollout.npz").is_file()
    with pytest.raises(InfeasiblePath):
        run(make_config(overrides=[*INFEASIBLE, "steps=30", "feasibility.spacing=0.01", "logging.tensorboard=false"]), tmp_path / "refused")
    off = run(
        make_config(
            overrides=[
                *INFEASIBLE,
                "feasibility.check=off",
                "steps=5",
                "controller.iterations_per_step=1",
                "logging.tensorboard=false",
                "logging.figures=false",
            ]
        ),
        tmp_path / "off",
    )
    assert "feasibility" not in off
    with pytest.raises(ConfigError, match="feasibility.check must be one of"):
        run(make_config(overrides=["feasibility.check=maybe"]), tmp_path / "bad")


# --- baornn-plan -------------------------------------------------------------------------------------


def test_plan_reach_writes_its_record(tmp_path):
    cfg = make_config(["plan.grid.n=[3,3,2]", "plan.search.starts=8"], "plan")
    record = plan(cfg, tmp_path)
    saved = json.loads((tmp_path / "reach.json").read_text())
    assert saved == record
    for key in ("port", "targets", "reachable", "joint_margin_rad", "tip_error_mm", "d_perp_mm", "starts", "wall_s"):
        assert key in saved
    assert len(saved["targets"]) == 18 and saved["starts"] == 8
    assert (tmp_path / "figures" / "reach_map.png").is_file()
    for ok, margin, tip, dp in zip(saved["reachable"], saved["joint_margin_rad"], saved["tip_error_mm"], saved["d_perp_mm"], strict=True):
        if ok:
            assert tip <= 0.01 and dp <= 0.01 and margin >= 0


def test_plan_port_ranks_the_ports_in_the_order_given(tmp_path):
    far = [1.5, 0.0, 0.35]  # every target is over a metre from it: deeper than the tool
    cfg = make_config(["plan=port", f"plan.ports=[{far},{list(RCM_POINT)}]", "plan.targets=[[0.55,0.0,0.25],[0.57,0.02,0.24]]"], "plan")
    record = plan(cfg, tmp_path)
    assert record["reachable_fraction"] == [0.0, 1.0] and record["mean_margin_rad"][0] is None
    assert record["best"]["index"] == 1 and record["best"]["port"] == list(RCM_POINT)
    assert (tmp_path / "ports.json").is_file() and (tmp_path / "figures" / "port_map.png").is_file()


def test_port_disc_spreads_ports_on_the_surface():
    ports, coords = port_disc([0.5, 0.0, 0.3], [0.0, 0.0, 2.0], 0.05, 50)
    assert ports.shape == (50, 3) and torch.allclose(ports[:, 2], torch.full((50,), 0.3, dtype=torch.float64))
    radial = (ports[:, :2] - torch.tensor([0.5, 0.0], dtype=torch.float64)).norm(dim=-1)
    assert float(radial.max()) <= 0.05 + 1e-12
    # equal areas: half of the ports lie inside the radius that holds half the disc's area
    assert int((radial < 0.05 / math.sqrt(2)).sum()) == 25
    # on a horizontal surface the disc's coordinates are the base frame's x and y about the centre
    assert torch.allclose(coords, ports[:, :2] - torch.tensor([0.5, 0.0], dtype=torch.float64), atol=1e-15)
    with pytest.raises(ConfigError, match="plan.surface.radius"):
        port_disc([0.5, 0.0, 0.3], [0.0, 0.0, 1.0], -0.01, 5)


def test_whole_numbers_in_a_list_of_points_are_numbers(tmp_path):
    """A person types 0, not 0.0 (issue 20): plan.targets and plan.ports take integers."""
    record = plan(make_config(["plan.targets=[[0.55,0,0.25]]", "plan.search.starts=4"], "plan"), tmp_path / "reach")
    assert record["targets"] == [[0.55, 0.0, 0.25]] and record["reachable"] == [True]
    record = plan(
        make_config(["plan=port", "plan.ports=[[0.55,0,0.35]]", "plan.targets=[[0.55,0,0.25]]", "plan.search.starts=4"], "plan"),
        tmp_path / "port",
    )
    assert record["ports"] == [[0.55, 0.0, 0.35]] and record["reachable_fraction"] == [1.0]


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["plan.targets=[]"], "plan.targets is empty"),
        (["plan.targets=[[0.5,abc,0.2]]"], "plan.targets[0] must be 3 finite numbers, got [0.5, 'abc', 0.2]"),
        (["plan.targets=[0.5,0.0,0.2]"], "plan.targets[0] must be 3 finite numbers"),
        (["plan.grid.n=[3,0,2]"], "plan.grid.n must be three integers >= 1"),
        (["plan=port", "plan.surface.normal=[0,0,0]"], "plan.surface.normal must have a length > 0"),
        (["plan=port", "plan.ports=[[0.5,0.0,nan]]"], "plan.ports[0] must be 3 finite numbers"),
        (["plan.targets=[[0.5,inf,0.2]]"], "plan.targets[0] must be 3 finite numbers"),
        (["plan.search.antenna_iterations=-1"], "reach search: antenna_iterations must be an integer >= 0, got -1"),
        (["plan.search.iterations=0"], "reach search: iterations must be an integer >= 1, got 0"),
    ],
)
def test_bad_plan_input_is_one_clear_line(tmp_path, overrides, message):
    with pytest.raises(ConfigError) as info:
        plan(make_config(overrides, "plan"), tmp_path)
    assert message in str(info.value) and "\n" not in str(info.value)


def test_bad_points_given_to_the_search_are_named(iiwa_fused):
    with pytest.raises(NonFiniteError, match="targets must be finite: point 1"):
        search_reach(iiwa_fused, f64(*RCM_POINT), [[0.5, 0.0, 0.2], [float("nan"), 0.0, 0.2]])
    with pytest.raises(ConfigError, match="targets is empty"):
        search_reach(iiwa_fused, f64(*RCM_POINT), torch.zeros(0, 3, dtype=torch.float64))


def test_plan_cli_exits_with_one_line_on_bad_input(tmp_path):
    from baornn_torch.planning.app import main

    proc = run_console(main, "baornn-plan", "plan.grid.n=[0,1,1]", f"hydra.run.dir={tmp_path}")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert [line for line in proc.stderr.splitlines() if line.startswith("baornn-plan: error:")] == [
        "baornn-plan: error: plan.grid.n must be three integers >= 1 (points per axis), got [0, 1, 1]"
    ]


@pytest.mark.slow
def test_a_multirun_over_port_sets_writes_one_record_per_job(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(PROJECT_ROOT))
    proc = subprocess.run(
        [
            sys.executable,
            str(PROJECT_ROOT / "scripts" / "plan.py"),
            "-m",
            "plan=port",
            "plan.surface.n=3",
            "plan.grid.n=[2,1,1]",
            "figures=false",
            "plan.surface.center=[0.55,0,0.35],[0.50,0.05,0.35]",
            f"hydra.sweep.dir={tmp_path}",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        cwd=PROJECT_ROOT,
    )
    assert proc.returncode == 0, proc.stderr
    # each job searched the disc its override names
    for job, centre in (("0", [0.55, 0.0, 0.35]), ("1", [0.50, 0.05, 0.35])):
        ports = json.loads((tmp_path / job / "ports.json").read_text())["ports"]
        assert torch.allclose(torch.tensor(ports, dtype=torch.float64), port_disc(centre, [0.0, 0.0, 1.0], 0.05, 3)[0], atol=1e-12)
