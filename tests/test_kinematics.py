"""FK of the URDF models against hand-computed poses and an independent standard-DH model."""

import math

import numpy as np
import pytest
import torch

from baornn_torch.errors import ModelError, ShapeError
from baornn_torch.kinematics import PROJECT_ROOT, build_kinematics

# Standard DH of the iiwa 14 (d, a, alpha), written independently of the URDF.
IIWA_DH = [
    (0.36, 0, -math.pi / 2),
    (0, 0, math.pi / 2),
    (0.42, 0, math.pi / 2),
    (0, 0, -math.pi / 2),
    (0.40, 0, -math.pi / 2),
    (0, 0, math.pi / 2),
    (0.126, 0, 0),
]
# Standard DH of the UR5e on its 0.10 m pedestal.
UR5E_DH = [(0.1625, 0, math.pi / 2), (0, -0.425, 0), (0, -0.3922, 0), (0.1333, 0, math.pi / 2), (0.0997, 0, -math.pi / 2), (0.0996, 0, 0)]


def dh_flange(q, table, base_z=0.0):
    T = np.eye(4)
    T[2, 3] = base_z
    for theta, (d, a, alpha) in zip(q, table, strict=True):
        ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
        T = T @ np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0, sa, ca, d], [0, 0, 0, 1]])
    return T


@pytest.mark.parametrize(
    "q, flange, tip",
    [
        # all zero: the arm stands straight up, the tool continues upwards
        ((0, 0, 0, 0, 0, 0, 0), (0, 0, 1.306), (0, 0, 1.606)),
        # A2 at 90°: everything above A2 (0.42 + 0.40 + 0.126 m) lies along +x at z = 0.36
        ((0, math.pi / 2, 0, 0, 0, 0, 0), (0.946, 0, 0.36), (1.246, 0, 0.36)),
        # plus A1 at 90°: the same, turned onto +y
        ((math.pi / 2, math.pi / 2, 0, 0, 0, 0, 0), (0, 0.946, 0.36), (0, 1.246, 0.36)),
        # A4 (axis −y, at z = 0.78) at 90°: the forearm points along −x
        ((0, 0, 0, math.pi / 2, 0, 0, 0), (-0.526, 0, 0.78), (-0.826, 0, 0.78)),
        # A6 at −90° (axis +y, at z = 1.18): only the 0.126 m wrist and the tool swing to −x
        ((0, 0, 0, 0, 0, -math.pi / 2, 0), (-0.126, 0, 1.18), (-0.426, 0, 1.18)),
    ],
)
def test_iiwa_hand_computed_poses(iiwa, q, flange, tip):
    pose = iiwa(torch.tensor([q], dtype=torch.float64))
    torch.testing.assert_close(pose.flange[0], torch.tensor(flange, dtype=torch.float64), atol=1e-6, rtol=0)
    torch.testing.assert_close(pose.tip[0], torch.tensor(tip, dtype=torch.float64), atol=1e-6, rtol=0)


def test_iiwa_joint_origins_at_zero(iiwa):
    pose = iiwa(torch.zeros(1, 7, dtype=torch.float64))
    heights = torch.tensor([0.1575, 0.36, 0.5645, 0.78, 0.9645, 1.18, 1.261], dtype=torch.float64)
    torch.testing.assert_close(pose.joints[0, :, 2], heights, atol=1e-6, rtol=0)
    assert pose.joints[0, :, :2].abs().max() < 1e-9


@pytest.mark.parametrize("backend", ["pk", "fused"])
def test_iiwa_matches_dh_on_random_poses(backend):
    kin = build_kinematics("urdf/iiwa14.urdf", tool_length=0.3, backend=backend)
    gen = torch.Generator().manual_seed(3)
    q = (torch.rand(64, 7, generator=gen, dtype=torch.float64) * 2 - 1) * kin.upper
    pose = kin(q)
    for i in range(q.shape[0]):
        T = dh_flange(q[i].tolist(), IIWA_DH)
        np.testing.assert_allclose(pose.flange[i].numpy(), T[:3, 3], atol=1e-6)
        np.testing.assert_allclose(pose.tip[i].numpy(), T[:3, 3] + 0.3 * T[:3, 2], atol=1e-6)


def test_second_arm_ur5e_matches_dh(ur5e):
    gen = torch.Generator().manual_seed(4)
    q = (torch.rand(32, 6, generator=gen, dtype=torch.float64) * 2 - 1) * 3.0
    pose = ur5e(q)
    assert ur5e.n_joints == 6 and pose.joints.shape == (32, 6, 3)
    for i in range(q.shape[0]):
        T = dh_flange(q[i].tolist(), UR5E_DH, base_z=0.10)
        np.testing.assert_allclose(pose.flange[i].numpy(), T[:3, 3], atol=1e-6)
        np.testing.assert_allclose(pose.tip[i].numpy(), T[:3, 3] + 0.2 * T[:3, 2], atol=1e-6)


def test_batched_equals_looped(iiwa):
    q = torch.rand(16, 7, dtype=torch.float64, generator=torch.Generator().manual_seed(5))
    batched = iiwa(q)
    for i in range(16):
        single = iiwa(q[i : i + 1])
        torch.testing.assert_close(batched.tip[i], single.tip[0], atol=1e-12, rtol=0)
        torch.testing.assert_close(batched.joints[i], single.joints[0], atol=1e-12, rtol=0)


@pytest.mark.parametrize("backend", ["pk", "fused"])
def test_float32_and_double_follow_the_module(backend):
    kin = build_kinematics("urdf/iiwa14.urdf", backend=backend, dtype=torch.float32)
    q = torch.rand(8, 7, generator=torch.Generator().manual_seed(6))
    pose32 = kin(q)
    assert pose32.tip.dtype == torch.float32 and kin.lower.dtype == torch.float32
    kin64 = kin.double()
    pose64 = kin64(q.double())
    assert pose64.tip.dtype == torch.float64 and kin64.chain.dtype == torch.float64
    torch.testing.assert_close(pose32.tip.double(), pose64.tip, atol=2e-6, rtol=0)


def test_fused_equals_pk(iiwa, iiwa_fused):
    q = (torch.rand(256, 7, dtype=torch.float64, generator=torch.Generator().manual_seed(7)) * 2 - 1) * 2.9
    a, b = iiwa(q), iiwa_fused(q)
    assert (a.tip - b.tip).abs().max() < 1e-6
    assert (a.joints - b.joints).abs().max() < 1e-6


def test_limits_are_buffers_from_urdf(iiwa):
    deg = torch.tensor([170, 120, 170, 120, 170, 120, 175], dtype=torch.float64)
    torch.testing.assert_close(iiwa.upper, torch.deg2rad(deg), atol=1e-5, rtol=0)
    torch.testing.assert_close(iiwa.lower, -torch.deg2rad(deg), atol=1e-5, rtol=0)
    vel = torch.deg2rad(torch.tensor([85, 85, 100, 75, 130, 135, 135], dtype=torch.float64))
    torch.testing.assert_close(iiwa.velocity_limit, vel, atol=1e-5, rtol=0)
    assert {"lower", "upper", "velocity_limit", "tool_offset"} <= set(dict(iiwa.named_buffers()))


def test_bad_models_are_refused(tmp_path):
    with pytest.raises(ModelError, match="URDF file not found"):
        build_kinematics(tmp_path / "missing.urdf")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot><link name='a'></robot>")
    with pytest.raises(ModelError, match="malformed URDF"):
        build_kinematics(bad)
    with pytest.raises(ModelError, match="valid links: .*iiwa_link_ee"):
        build_kinematics("urdf/iiwa14.urdf", end_link="nope")
    with pytest.raises(ModelError, match="no movable joint"):
        build_kinematics("urdf/iiwa14.urdf", end_link="iiwa_link_0")
    with pytest.raises(ModelError, match="tool_length must be"):
        build_kinematics("urdf/iiwa14.urdf", tool_length=0.0)


def test_joint_batch_shape_and_dtype_checked(iiwa):
    with pytest.raises(ShapeError, match=r"shape \(B, 7\)"):
        iiwa.check_joints(torch.zeros(3, 6, dtype=torch.float64))
    with pytest.raises(ShapeError, match="float32"):
        iiwa.check_joints(torch.zeros(3, 7))


@pytest.mark.parametrize("urdf", ["urdf/iiwa14.urdf", "urdf/ur5e.urdf"])
def test_fused_tool_points_equal_pk(urdf):
    fused, ref = build_kinematics(urdf, backend="fused"), build_kinematics(urdf)
    assert fused._structured is not None  # both arms are axis-aligned: the structured chain runs
    q = (torch.rand(300, ref.n_joints, dtype=torch.float64, generator=torch.Generator().manual_seed(8)) * 2 - 1) * 3
    for a, b in zip(fused.tool_points(q), ref.tool_points(q), strict=True):
        assert (a - b).abs().max() < 1e-6
    # the whole polyline too (keep-out zones use it): joint origins, flange, tip
    points = fused.link_points(q)
    assert points.shape == (300, ref.n_joints + 2, 3)
    assert (points - ref.link_points(q)).abs().max() < 1e-6


def test_fused_falls_back_to_dense_chain_for_tilted_axes(tmp_path):
    text = (PROJECT_ROOT / "urdf" / "iiwa14.urdf").read_text().replace('<axis xyz="0 1 0"/>', '<axis xyz="0 0.6 0.8"/>', 1)
    tilted = tmp_path / "tilted.urdf"
    tilted.write_text(text)
    fused, ref = build_kinematics(tilted, backend="fused"), build_kinematics(tilted)
    assert fused._structured is None
    q = torch.rand(50, 7, dtype=torch.float64, generator=torch.Generator().manual_seed(9)) * 2 - 1
    for a, b in zip(fused.tool_points(q), ref.tool_points(q), strict=True):
        assert (a - b).abs().max() < 1e-6
    assert (fused.link_points(q) - ref.link_points(q)).abs().max() < 1e-6
