"""The reachability search's parts: the S-R-S proofs of "no" (geometry worked out by hand, soundness on
poses known to reach), the model robot (Theorem 1, quadratic convergence) and the Drake peer's verdicts."""

import importlib.util
import math
from pathlib import Path

import pytest
import torch

from baornn_torch import build_kinematics, presets
from baornn_torch.planning import ReachOptions, search_reach
from baornn_torch.planning.proofs import SphericalArm
from baornn_torch.planning.sets import target_grid
from baornn_torch.plus.model_robot import ModelRobot

from .conftest import RCM_POINT, READY, f64

TOL = 1e-5
SHOULDER_Z, UPPER_ARM, FOREARM, WRIST_TO_FLANGE = 0.36, 0.42, 0.40, 0.126  # the iiwa 14's link lengths (urdf/iiwa14.urdf)
PYBULLET_DATA = importlib.util.find_spec("pybullet_data")


def test_the_iiwa_is_recognised_as_spherical_shoulder_and_wrist(iiwa_fused, ur5e):
    arm = SphericalArm.of(iiwa_fused)
    assert arm is not None
    assert (arm.a, arm.b, arm.d) == pytest.approx((UPPER_ARM, FOREARM, WRIST_TO_FLANGE), abs=1e-7)
    assert arm.shoulder.tolist() == pytest.approx([0.0, 0.0, SHOULDER_Z], abs=1e-7)
    assert arm.limit_4 == pytest.approx(math.radians(120.0), abs=1e-4)  # the URDF says 2.0944
    assert SphericalArm.of(ur5e) is None  # six joints, offset wrist: no proof


@pytest.mark.skipif(PYBULLET_DATA is None, reason="pybullet_data is not installed")
def test_third_party_models_get_the_proofs_only_where_the_structure_holds():
    root = Path(PYBULLET_DATA.origin).parent
    kuka = build_kinematics(root / "kuka_iiwa" / "model.urdf", tool_length=0.3)  # its rpy's π parse in float32
    panda = build_kinematics(root / "franka_panda" / "panda.urdf", end_link="panda_link8", tool_length=0.2)
    assert SphericalArm.of(kuka) is not None
    assert SphericalArm.of(panda) is None  # the Panda's elbow and wrist are offset


def _vertical_tool_pair(elbow_deg: float, depth: float = 0.1):
    """A port and a target with the tool vertical and the wrist level with the shoulder, D from it, where
    D² = a² + b² + 2ab cos θ₄ for the given elbow angle (worked out by hand)."""
    a, b = UPPER_ARM, FOREARM
    distance = math.sqrt(a * a + b * b + 2 * a * b * math.cos(math.radians(elbow_deg)))
    target = f64(distance, 0.0, SHOULDER_Z - 0.30 - WRIST_TO_FLANGE)
    return target + f64(0.0, 0.0, depth), target


def test_the_elbow_bound_is_the_law_of_cosines(iiwa_fused):
    arm = SphericalArm.of(iiwa_fused)
    port, target = _vertical_tool_pair(125.0)
    proof = arm.prove(port[None], target[None], 0.30, TOL)
    # the forearm's cone leaves joints 2 and 6 some 30° and 25° inside their limits, so joint 4 proves it
    assert bool(proof.ruled_out[0]) and int(proof.joint[0]) == 3
    assert math.degrees(float(proof.needed[0])) == pytest.approx(125.0, abs=0.05)  # less the tolerance's slack
    result = search_reach(iiwa_fused, port, target[None], f64(*READY))
    assert bool(result.proven[0, 0]) and "joint 4 would need at least 12" in result.binding(0, 0, iiwa_fused)
    # at 115° the bound is silent and the search finds the pose
    port, target = _vertical_tool_pair(115.0)
    assert not bool(arm.prove(port[None], target[None], 0.30, TOL).ruled_out[0])
    assert bool(search_reach(iiwa_fused, port, target[None], f64(*READY)).reachable[0, 0])


def test_a_wrist_beyond_the_arms_stretch_is_ruled_out(iiwa_fused):
    # port (0.55, 0, 0.35), target (0.49, 0, 0.29): u = (−1, 0, −1)/√2, W = x_t − (L + d) u =
    # (0.7912, 0, 0.5912), 0.8243 m from the shoulder (0, 0, 0.36), beyond a + b = 0.82 m
    arm = SphericalArm.of(iiwa_fused)
    proof = arm.prove(f64(*RCM_POINT)[None], f64(0.49, 0.0, 0.29)[None], 0.30, TOL)
    assert bool(proof.ruled_out[0]) and int(proof.joint[0]) == -1 and math.isinf(float(proof.needed[0]))
    wrist = f64(0.49, 0.0, 0.29) + (0.30 + WRIST_TO_FLANGE) / math.sqrt(2) * f64(1.0, 0.0, 1.0)
    assert float((wrist - f64(0.0, 0.0, SHOULDER_Z)).norm()) == pytest.approx(0.8243, abs=1e-4)


def test_no_pose_that_reaches_is_ever_ruled_out(iiwa_fused):
    """Soundness: 400 random poses in the limits, each with a port on its own shaft (κ in [0.1, 0.9]) and
    its own tip as the target: every pair is reachable, so no proof may rule one out."""
    generator = torch.Generator().manual_seed(3)
    kin = iiwa_fused
    poses = kin.lower + torch.rand((400, 7), generator=generator, dtype=torch.float64) * (kin.upper - kin.lower)
    flange, tip = kin.tool_points(poses)
    kappa = 0.1 + 0.8 * torch.rand((400, 1), generator=generator, dtype=torch.float64)
    ports = flange + kappa * (tip - flange)
    proof = SphericalArm.of(kin).prove(ports, tip, kin.tool_length, TOL)
    assert not bool(proof.ruled_out.any())
    # the bound is tight where a joint sits at its limit: poses with joint 6 at 119° leave it under 120°
    poses[:, 5] = math.radians(119.0)
    flange, tip = kin.tool_points(poses)
    proof = SphericalArm.of(kin).prove(flange + 0.5 * (tip - flange), tip, kin.tool_length, TOL)
    assert not bool(proof.ruled_out.any())


@pytest.mark.slow
def test_every_proven_no_survives_a_four_times_larger_search(iiwa_fused):
    port = f64(*RCM_POINT)
    targets = target_grid([0.55, 0.0, 0.25], [0.12, 0.12, 0.08], [5, 5, 3])  # the bench's reach map
    proven = search_reach(iiwa_fused, port, targets, f64(*READY)).proven[0]
    assert int(proven.sum()) == 9  # the shallow layer's joint-4 and joint-6 bounds and one over-stretched wrist
    searched = search_reach(iiwa_fused, port, targets[proven], f64(*READY), ReachOptions(starts=64, iterations=240, proofs=False, seed=1))
    assert not bool(searched.reachable.any())
    # and without the proofs the search alone gives the same 66 verdicts of "reachable"
    alone = search_reach(iiwa_fused, port, targets, f64(*READY), ReachOptions(proofs=False))
    assert int(alone.reachable.sum()) == 66 and not bool(alone.reachable[0][proven].any())


def test_the_model_robot_never_raises_g_and_converges_quadratically(iiwa_fused):
    kin = iiwa_fused
    port, target = f64(*RCM_POINT), f64(0.57, 0.02, 0.24)
    cell = presets.compose(kin, port, 2.5, kappa_mode="penalty")
    model = ModelRobot(kin, 2.5)
    state = cell.initial_state(f64(*READY)[None], target[None])
    damping = torch.full((1,), 1e-3, dtype=torch.float64)
    history = [float(state.g)]
    for _ in range(12):
        candidate = model.propose(state.theta, state.flange, state.tip, target[None], port[None], damping)
        state, accepted = cell.gate(state, target[None], candidate)
        damping = torch.where(accepted, damping / 3, damping * 8)
        history.append(float(state.g))
        assert bool(kin.within_limits(state.theta).all())
    assert all(b <= a for a, b in zip(history, history[1:], strict=False))  # Theorem 1: the if-gate
    assert history[-1] < 1e-20  # g ~ (1e-10 m)²: far inside the 1e-5 m tolerance
    # the last steps before the floor shrink g by orders of magnitude each (quadratic, not linear)
    falling = [b / a for a, b in zip(history, history[1:], strict=False) if a > 1e-18]
    assert min(falling) < 1e-3


def test_antenna_iterations_after_the_model_step_keep_the_verdicts(iiwa_fused):
    port = f64(*RCM_POINT)
    targets = target_grid([0.55, 0.0, 0.27], [0.12, 0.12, 0.04], [3, 3, 2])
    model_only = search_reach(iiwa_fused, port, targets, f64(*READY), ReachOptions(proofs=False))
    with_antennae = search_reach(iiwa_fused, port, targets, f64(*READY), ReachOptions(proofs=False, antenna_iterations=3))
    assert 0 < int(model_only.reachable.sum()) < len(targets)
    assert torch.equal(model_only.reachable, with_antennae.reachable)
    reached = with_antennae.reachable[0]
    assert float(with_antennae.tip_error[0][reached].max()) <= TOL and float(with_antennae.d_perp[0][reached].max()) <= TOL


@pytest.mark.skipif(importlib.util.find_spec("pydrake") is None, reason="pydrake is not installed (dev extra)")
def test_the_drake_peer_gives_the_same_verdicts(iiwa_fused):
    from baornn_torch.planning.drake_peer import DrakeReach

    port = f64(*RCM_POINT)
    targets = target_grid([0.55, 0.0, 0.27], [0.12, 0.12, 0.04], [3, 3, 2])  # the shallow layer holds "no"s
    peer = DrakeReach("urdf/iiwa14.urdf", iiwa_fused).solve(port, targets, f64(*READY), starts=16)
    ours = search_reach(iiwa_fused, port, targets, f64(*READY))
    assert 0 < int(ours.reachable.sum()) < len(targets)
    assert torch.equal(peer.reachable, ours.reachable)
    assert peer.solves >= len(targets)
