"""Proofs of "no" for an arm with a spherical shoulder and a spherical wrist (S-R-S, like the iiwa).

With the tip on the target and the shaft through the port, the tool's direction u = (x_t − P_rcm)/|·| and
the flange F = x_t − L u are fixed (eq. 5, 9), and so is the wrist point W = F − d u, where joints 5–7's
axes meet. The shoulder point S, where joints 1–3's axes meet, is fixed too. Then, for every pose that
could put the tool there:

* the elbow angle follows from D = |W − S| alone: D² = a² + b² + 2ab cos θ₄ (a = |E − S|, b = |W − E|),
  so |θ₄| = arccos((D² − a² − b²)/2ab), and D > a + b or D < |a − b| is out of reach;
* the forearm's direction (W − E)/b lies on the cone of half-angle γ_W (the triangle's angle at W) about
  (W − S)/D, and |θ₆| is its angle to u, at least |∠((W − S), u) − γ_W|;
* the upper arm's direction (E − S)/a lies on the cone of half-angle γ_S about the same axis, and |θ₂|
  is its angle to joint 1's axis, at least |∠((W − S), z₁) − γ_S|.

The swivel angle is left free, so each bound holds whatever joints 1, 3, 5 and 7 do: a pair whose required
angle exceeds the joint's limit (its larger magnitude) is unreachable. :meth:`SphericalArm.of` checks
the structure on random poses of the model (each relation to 1e-6 m or rad: URDF angles parsed in float32, such as π in an rpy, miss by 1e-7) and returns None for an arm that
does not have it (the UR5e, the Panda), which then gets no proof and the search decides.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch

from ..kinematics import Kinematics

#: how closely random poses must satisfy each relation of the structure [m or rad]
STRUCTURE_TOLERANCE = 1e-6


class Proof(NamedTuple):
    """Per pair: ruled out, the joint that proves it (0-based, −1 where none does) and the angle it would need [rad]."""

    ruled_out: torch.Tensor  # (N,) bool
    joint: torch.Tensor  # (N,) long: 1, 3 or 5; −1 where none does or where the wrist is beyond the arm's stretch
    needed: torch.Tensor  # (N,) [rad]; for a wrist beyond the arm's stretch, +inf


def _angle(u: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    cos = (u * v).sum(-1) / (u.norm(dim=-1) * v.norm(dim=-1)).clamp_min(1e-300)
    return torch.arccos(cos.clamp(-1.0, 1.0))


def _line_distance(point: torch.Tensor, origin: torch.Tensor, axis: torch.Tensor) -> torch.Tensor:
    offset = point - origin
    return (offset - (offset * axis).sum(-1, keepdim=True) * axis).norm(dim=-1)


class SphericalArm:
    """The S-R-S facts of a 7-joint arm: S, a, b, d, joint 1's axis and the limits of joints 2, 4, 6."""

    def __init__(self, shoulder, axis_1, upper_arm: float, forearm: float, wrist_to_flange: float, limits) -> None:
        self.shoulder, self.axis_1 = shoulder, axis_1
        self.a, self.b, self.d = upper_arm, forearm, wrist_to_flange
        self.limit_2, self.limit_4, self.limit_6 = limits

    @classmethod
    def of(cls, kinematics: Kinematics, poses: int = 64, seed: int = 0) -> SphericalArm | None:
        """The arm's S-R-S facts, checked on ``poses`` random poses, or None where the structure is absent."""
        if kinematics.n_joints != 7:
            return None
        like = kinematics.lower
        generator = torch.Generator(device=like.device).manual_seed(seed)
        q = kinematics.lower + torch.rand((poses, 7), generator=generator, dtype=like.dtype, device=like.device) * (
            kinematics.upper - kinematics.lower
        )
        q[0] = 0.0
        origins, axes, flange, tool = kinematics.joint_axes(q)  # (B, 7, 3) each, (B, 3), (B, 3)
        shoulder, elbow, wrist = origins[:, 1], origins[:, 3], origins[:, 5]
        checks = [_line_distance(shoulder, origins[:, i], axes[:, i]) for i in (0, 2)]
        checks += [_line_distance(wrist, origins[:, i], axes[:, i]) for i in (4, 6)]
        u = tool / tool.norm(dim=-1, keepdim=True)
        d = (flange - wrist).norm(dim=-1)
        checks.append((flange - wrist - d[:, None] * u).norm(dim=-1))
        a, b = (elbow - shoulder).norm(dim=-1), (wrist - elbow).norm(dim=-1)
        checks += [a - a[0], b - b[0], d - d[0], shoulder - shoulder[0], axes[:, 0] - axes[0, 0]]
        checks.append(_angle(elbow - shoulder, wrist - elbow) - q[:, 3].abs())
        checks.append(_angle(wrist - elbow, u) - q[:, 5].abs())
        checks.append(_angle(elbow - shoulder, axes[:, 0]) - q[:, 1].abs())
        if max(float(c.abs().max()) for c in checks) > STRUCTURE_TOLERANCE or float(a[0]) <= 0 or float(b[0]) <= 0:
            return None
        limits = [float(torch.maximum(kinematics.lower[j].abs(), kinematics.upper[j].abs())) for j in (1, 3, 5)]
        return cls(shoulder[0], axes[0, 0], float(a[0]), float(b[0]), float(d[0]), limits)

    def prove(self, ports: torch.Tensor, targets: torch.Tensor, tool_length: float, tolerance: float) -> Proof:
        """Which pairs (N, 3) no pose within ``tolerance`` can reach, and by which joint's limit.

        "Reachable" allows the tip and the shaft ``tolerance`` off, so u may turn by s_u = asin(2 tol/depth)
        and W move by s_W = tol + (L + d) s_u; every angle is bounded over that slack: D over [D − s_W,
        D + s_W] (at its ends and at the one stationary point of the triangle's angles, D² = |a² − b²|),
        the cone axis's angles by s_u + asin(s_W/D). A pair within 10 tolerances of its port gets no proof.
        """
        offset = targets - ports
        depth = offset.norm(dim=-1)
        u = offset / depth[:, None].clamp_min(1e-300)
        wrist = targets - (tool_length + self.d) * u
        axis = wrist - self.shoulder
        distance = axis.norm(dim=-1)
        a, b = self.a, self.b
        slack_u = torch.asin((2 * tolerance / depth.clamp_min(1e-300)).clamp(max=1.0))
        slack_w = tolerance + (tool_length + self.d) * slack_u
        slack_axis = torch.asin((slack_w / distance.clamp_min(1e-300)).clamp(max=1.0)) + STRUCTURE_TOLERANCE * 10
        low, high = (distance - slack_w).clamp_min(1e-12), distance + slack_w
        stretch = (low > a + b) | (high < abs(a - b))
        # the elbow's angle falls as D grows: the least it can need is at the far end
        elbow = torch.arccos(((high.square() - a * a - b * b) / (2 * a * b)).clamp(-1.0, 1.0)) - STRUCTURE_TOLERANCE * 10
        stationary = math.sqrt(abs(a * a - b * b))
        spans = [low, high, torch.where((low < stationary) & (stationary < high), stationary, low)]

        def triangle_angle(near: float, far: float) -> tuple[torch.Tensor, torch.Tensor]:
            """The triangle's angle at the end whose side is ``near`` (opposite ``far``), its least and most over D's span."""
            angles = torch.stack([torch.arccos(((near * near + D.square() - far * far) / (2 * near * D)).clamp(-1.0, 1.0)) for D in spans])
            return angles.amin(0), angles.amax(0)

        def least_bend(cone_axis_angle: torch.Tensor, cone: tuple[torch.Tensor, torch.Tensor], slack: torch.Tensor) -> torch.Tensor:
            """min |α − γ| over α within the slack of the cone axis's angle and γ over the cone's span."""
            alpha_low, alpha_high = cone_axis_angle - slack, cone_axis_angle + slack
            return torch.maximum(torch.maximum(alpha_low - cone[1], cone[0] - alpha_high), torch.zeros_like(alpha_low))

        # the forearm's cone is measured against u, which turns too; the upper arm's against joint 1's fixed axis
        wrist_bend = least_bend(_angle(axis, u), triangle_angle(b, a), slack_axis + slack_u)
        shoulder_bend = least_bend(_angle(axis, self.axis_1.expand_as(axis)), triangle_angle(a, b), slack_axis)
        needed = torch.stack([shoulder_bend, elbow, wrist_bend], dim=-1)  # joints 2, 4, 6
        limits = torch.tensor([self.limit_2, self.limit_4, self.limit_6], dtype=needed.dtype, device=needed.device)
        excess = needed - limits
        worst = excess.argmax(-1)
        joint = torch.tensor([1, 3, 5], device=needed.device)[worst]
        ruled_out = (stretch | (excess.amax(-1) > 0)) & (depth > 10 * tolerance)
        angle = torch.where(stretch, math.inf, needed.gather(-1, worst[:, None])[:, 0])
        return Proof(ruled_out, torch.where(ruled_out & ~stretch, joint, -1), angle)
