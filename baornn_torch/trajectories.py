"""Reference paths x_r(t) of section 4.1, defined relative to the RCM point and batched over trials.

A path maps normalised time s ∈ [0, 1] (s = t/T) to a point. ``reference(rcm_point, steps)`` gives the
(T, B, 3) reference of a run of T control steps: step k = 1..T is at s = k/T, so the path completes over
the T steps, and s = 0 is the start that settling reaches. Times outside [0, 1] extend the path
smoothly (the circle goes round again, the line goes on), which is what a lead-in before the start uses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from .errors import ConfigError, finite_vector, require


def _vector(name: str, value) -> torch.Tensor:
    return torch.tensor(finite_vector(name, value), dtype=torch.float64)


def _plane(name: str, axis_a, axis_b) -> tuple[torch.Tensor, torch.Tensor]:
    """Two orthonormal directions A, B from ``axis_a`` and ``axis_b`` (B made orthogonal to A)."""
    a = _vector(f"{name} axis_a", axis_a)
    b = _vector(f"{name} axis_b", axis_b)
    require(float(a.norm()) > 0, ConfigError, f"{name} axes must be two independent directions, got {axis_a} and {axis_b}")
    b = b - (b @ a) / (a @ a) * a
    require(float(b.norm()) > 1e-9, ConfigError, f"{name} axes must be two independent directions, got {axis_a} and {axis_b}")
    return a / a.norm(), b / b.norm()


class Trajectory:
    """Base class: subclasses give ``offsets(s)``, the path relative to P_rcm, (S,) → (S, 3)."""

    def offsets(self, s: torch.Tensor) -> torch.Tensor:  # pragma: no cover - abstract
        """Offsets (N, 3) from P_rcm at path parameters ``s`` (N,) in [0, 1]."""
        raise NotImplementedError

    def __call__(self, s: torch.Tensor, rcm_point: torch.Tensor) -> torch.Tensor:
        """Points x_r(s) for times s (S,) and RCM points (3,) or (B, 3) → (S, 3) or (S, B, 3)."""
        offsets = self.offsets(s.to(torch.float64)).to(dtype=rcm_point.dtype, device=rcm_point.device)
        if rcm_point.dim() == 1:
            return rcm_point + offsets
        return rcm_point.unsqueeze(0) + offsets.unsqueeze(1)

    def reference(self, rcm_point: torch.Tensor, steps: int) -> torch.Tensor:
        """The T-step reference, (T, 3) or (T, B, 3) following ``rcm_point``'s shape."""
        require(int(steps) == steps and steps >= 1, ConfigError, f"steps must be an integer >= 1, got {steps!r}")
        s = torch.arange(1, steps + 1, dtype=torch.float64) / steps
        return self(s, rcm_point)

    def lead_in(self, rcm_point: torch.Tensor, steps: int, lead_steps: int, profile: str = "ramp") -> torch.Tensor:
        """The L = ``lead_steps`` points before x_r(0) that a lead-in runs through, (L, 3) or (L, B, 3).

        Settling brings the tip to the first of them, at rest; the controller then runs the rest and
        x_r(0) before the T recorded steps, so the arm starts them in motion (see :func:`lead_in_times`).
        """
        return self(lead_in_times(steps, lead_steps, profile), rcm_point)

    def start(self, rcm_point: torch.Tensor) -> torch.Tensor:
        """x_r(0), the point settling brings the tip to."""
        return self(torch.zeros(1, dtype=torch.float64), rcm_point)[0]


@dataclass
class Circle(Trajectory):
    """x_r(s) = C + r cos(2πs) A + r sin(2πs) B (eq. 27), with C = P_rcm + ``center_offset``.

    A and B are orthonormalised from ``axis_a`` and ``axis_b`` (default: the horizontal plane).
    """

    center_offset: tuple = (0.0, 0.0, -0.10)
    radius: float = 0.03
    axis_a: tuple = (1.0, 0.0, 0.0)
    axis_b: tuple = (0.0, 1.0, 0.0)

    def __post_init__(self) -> None:
        require(
            math.isfinite(self.radius) and self.radius > 0,
            ConfigError,
            f"circle radius must be finite and > 0 m, got {self.radius!r}",
        )
        self._center = _vector("circle center_offset", self.center_offset)
        self._a, self._b = _plane("circle", self.axis_a, self.axis_b)

    def offsets(self, s: torch.Tensor) -> torch.Tensor:
        """Points of the circle (eq. 27) at ``s`` (N,): one turn over [0, 1]."""
        phase = 2 * math.pi * s[:, None]
        return self._center + self.radius * (torch.cos(phase) * self._a + torch.sin(phase) * self._b)


@dataclass
class Line(Trajectory):
    """x_r(s) = L1 + s (L2 − L1) (section 4.1), with L1, L2 = P_rcm + ``start_offset``, ``end_offset``."""

    start_offset: tuple = (-0.04, -0.03, -0.10)
    end_offset: tuple = (0.04, 0.03, -0.10)

    def __post_init__(self) -> None:
        self._start = _vector("line start_offset", self.start_offset)
        self._end = _vector("line end_offset", self.end_offset)
        require(
            float((self._end - self._start).norm()) > 0,
            ConfigError,
            f"line start and end must differ, both are {self.start_offset}",
        )

    def offsets(self, s: torch.Tensor) -> torch.Tensor:
        """Points of the segment at ``s`` (N,), start to end."""
        return self._start + s[:, None] * (self._end - self._start)


@dataclass
class Spiral(Trajectory):
    """A helix about the port's axis with the insertion depth changing along it:

        x_r(s) = P_rcm − d(s) n + r cos(2π N s) A + r sin(2π N s) B,   d(s) = d_0 + (d_1 − d_0) s,

    N = ``turns``, d_0, d_1 = ``depth_start``, ``depth_end`` below the port, A and B orthonormalised from
    ``axis_a``, ``axis_b`` and n = A × B (the port's axis points out of the body: the default A, B are
    the horizontal plane and n is up). κ, the port's place along the tool, changes along it.
    """

    radius: float = 0.02
    turns: float = 3.0
    depth_start: float = 0.06
    depth_end: float = 0.12
    axis_a: tuple = (1.0, 0.0, 0.0)
    axis_b: tuple = (0.0, 1.0, 0.0)

    def __post_init__(self) -> None:
        require(math.isfinite(self.radius) and self.radius > 0, ConfigError, f"spiral radius must be finite and > 0 m, got {self.radius!r}")
        require(math.isfinite(self.turns) and self.turns > 0, ConfigError, f"spiral turns must be finite and > 0, got {self.turns!r}")
        for name in ("depth_start", "depth_end"):
            value = getattr(self, name)
            require(math.isfinite(value) and value > 0, ConfigError, f"spiral {name} must be a depth > 0 m below the port, got {value!r}")
        self._a, self._b = _plane("spiral", self.axis_a, self.axis_b)
        self._n = torch.linalg.cross(self._a, self._b)

    def farthest(self) -> float:
        """The largest distance [m] of a point of the path (s ∈ [0, 1]) from the port."""
        return math.hypot(max(self.depth_start, self.depth_end), self.radius)

    def offsets(self, s: torch.Tensor) -> torch.Tensor:
        """Points of the helix at ``s`` (N,): ``turns`` turns about the port's axis, depth from start to end."""
        phase = 2 * math.pi * self.turns * s[:, None]
        depth = self.depth_start + (self.depth_end - self.depth_start) * s[:, None]
        return -depth * self._n + self.radius * (torch.cos(phase) * self._a + torch.sin(phase) * self._b)


@dataclass
class Hold(Trajectory):
    """A fixed point P_rcm + ``offset``: a static target (regulation rather than tracking)."""

    offset: tuple = (0.0, 0.0, -0.10)

    def __post_init__(self) -> None:
        self._offset = _vector("hold offset", self.offset)

    def offsets(self, s: torch.Tensor) -> torch.Tensor:
        """The one point, held for every ``s``."""
        return self._offset.expand(s.shape[0], 3)


LEAD_IN_PROFILES = ("ramp", "constant")


def lead_in_times(steps: int, lead_steps: int, profile: str = "ramp") -> torch.Tensor:
    """Normalised times (L,) of the lead-in points before s = 0, for a run of T = ``steps`` steps.

    ``constant``: the path's own previous points, s = −L/T … −1/T, so the arm is asked for full path
    speed at the first lead-in step, straight from rest.
    ``ramp``: the arm accelerates smoothly from rest. The lead-in's j-th step advances the path by
    u_j/T with u_j = S(j/(L+1)), S(x) = x²(3 − 2x), j = 1..L: u rises from about 3/L² to nearly 1
    with zero slope at both ends, and the first recorded step (x_r(0) → x_r(1/T)) is u = 1, so speed
    and acceleration join the path's continuously. The search's correction at each step then stays
    small, and so does the search noise that the predictive robot would carry into the run.
    """
    require(profile in LEAD_IN_PROFILES, ConfigError, f"lead-in profile must be one of {list(LEAD_IN_PROFILES)}, got {profile!r}")
    require(int(steps) == steps and steps >= 1, ConfigError, f"steps must be an integer >= 1, got {steps!r}")
    require(int(lead_steps) == lead_steps and lead_steps >= 1, ConfigError, f"lead-in steps must be an integer >= 1, got {lead_steps!r}")
    if profile == "constant":
        return torch.arange(-lead_steps, 0, dtype=torch.float64) / steps
    x = torch.arange(1, lead_steps + 1, dtype=torch.float64) / (lead_steps + 1)
    advance = x * x * (3 - 2 * x)  # u_1..u_L: step j goes from the point at s_{j-1} to s_j (s_L = 0)
    return -torch.flip(torch.cumsum(torch.flip(advance, [0]), 0), [0]) / steps  # s_{j-1} = s_j − u_j/T


TRAJECTORIES = {"circle": Circle, "line": Line, "spiral": Spiral, "hold": Hold}


def make_trajectory(kind: str, **params) -> Trajectory:
    """Build a trajectory by name (``circle``, ``line``, ``spiral``, ``hold``)."""
    require(kind in TRAJECTORIES, ConfigError, f"trajectory must be one of {sorted(TRAJECTORIES)}, got {kind!r}")
    return TRAJECTORIES[kind](**params)
