"""The Pinocchio speed peer: ``rcm_jacobian``'s tick written on Pinocchio's FK and frame Jacobians (numpy)."""

from __future__ import annotations

from ..qp.pinocchio import tool_jacobians
from .common import RCM, ROOT


class PinocchioRCMJacobian:
    """The speed peer: ``rcm_jacobian``'s formulation (unknowns θ and the RCM parameter λ, the 6-row task of
    tip and RCM errors, damped least squares, joints clamped) written on Pinocchio's FK and frame Jacobians,
    one arm, numpy."""

    def __init__(self, urdf="urdf/iiwa14.urdf", flange="iiwa_link_ee", tool_length=0.30, rcm=RCM, gain=1.0, damping=1e-6):
        import numpy as np
        import pinocchio as pin

        self.np, self.pin = np, pin
        self.model = pin.buildModelFromUrdf(str(ROOT / urdf))
        self.data = self.model.createData()
        self.frame = self.model.getFrameId(flange)
        self.tool = np.array([0.0, 0.0, tool_length])
        self.rcm, self.gain, self.damping = np.asarray(rcm, dtype=float), gain, damping
        self.lower, self.upper = self.model.lowerPositionLimit.copy(), self.model.upperPositionLimit.copy()

    def points(self, q):
        """Flange and tip of θ (FK only)."""
        self.pin.framesForwardKinematics(self.model, self.data, q)
        placement = self.data.oMf[self.frame]
        return placement.translation.copy(), placement.translation + placement.rotation @ self.tool

    def tick(self, q, lam, x_ref):
        """One control tick from (θ, λ) towards ``x_ref`` → the next (θ, λ), joints clamped."""
        np = self.np
        flange, tip, j_flange, j_tip = tool_jacobians(self.model, self.data, self.frame, self.tool, q)
        tool = tip - flange
        extended = np.zeros((6, q.shape[0] + 1))
        extended[:3, :-1] = j_tip
        extended[3:, :-1] = j_flange + lam * (j_tip - j_flange)
        extended[3:, -1] = tool
        error = self.gain * np.concatenate([x_ref - tip, self.rcm - (flange + lam * tool)])
        step = extended.T @ np.linalg.solve(extended @ extended.T + self.damping * np.eye(6), error)
        return np.clip(q + step[:-1], self.lower, self.upper), float(np.clip(lam + step[-1], 0.0, 1.0))
