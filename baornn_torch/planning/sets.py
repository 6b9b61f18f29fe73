"""The point sets planning searches over: a box grid of targets and a disc of candidate ports on the body
surface. Each validates its input and says in one line what is wrong."""

from __future__ import annotations

import math

import torch

from ..errors import ConfigError, finite_vector, require


def target_grid(center, size, n, dtype=torch.float64, device="cpu") -> torch.Tensor:
    """n[0]·n[1]·n[2] points filling a box ``size`` around ``center``; point (i, j, k) is row (i·n1 + j)·n2 + k.

    An axis with one point sits at the centre; otherwise its points span the box's full extent.
    """
    center = finite_vector("plan.grid.center", center)
    size = finite_vector("plan.grid.size", size)
    require(all(s >= 0 for s in size), ConfigError, f"plan.grid.size must be >= 0 m per axis, got {size}")
    counts = list(n) if not isinstance(n, int) else [n] * 3
    require(
        len(counts) == 3 and all(int(c) == c and c >= 1 for c in counts),
        ConfigError,
        f"plan.grid.n must be three integers >= 1 (points per axis), got {list(counts)}",
    )
    axes = [
        torch.linspace(c - s / 2, c + s / 2, int(k), dtype=dtype) if k > 1 else torch.tensor([c], dtype=dtype)
        for c, s, k in zip(center, size, counts, strict=True)
    ]
    return torch.cartesian_prod(*axes).reshape(-1, 3).to(device)


def surface_frame(normal) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(u, v, n): an orthonormal frame with n along ``normal`` and u, v spanning the surface; u is the base
    frame's x projected onto the surface (its y where x is nearly normal to it), so a horizontal surface
    has u = x, v = y."""
    values = finite_vector("plan.surface.normal", normal)
    n = torch.tensor(values, dtype=torch.float64)
    norm = float(n.norm())
    require(norm > 1e-9, ConfigError, f"plan.surface.normal must have a length > 0, got {values}")
    n = n / norm
    axis = torch.tensor([1.0, 0.0, 0.0] if abs(float(n[0])) < 0.9 else [0.0, 1.0, 0.0], dtype=torch.float64)
    u = axis - (axis @ n) * n
    u = u / u.norm()
    return u, torch.linalg.cross(n, u), n


def port_disc(center, normal, radius: float, n: int, dtype=torch.float64, device="cpu") -> tuple[torch.Tensor, torch.Tensor]:
    """``n`` ports spread evenly over a disc of ``radius`` around ``center`` in the plane normal to ``normal``
    (a sunflower spiral: each port covers an equal area) → ports (n, 3) and their disc coordinates (n, 2)."""
    center = torch.tensor(finite_vector("plan.surface.center", center), dtype=torch.float64)
    require(math.isfinite(radius) and radius >= 0, ConfigError, f"plan.surface.radius must be a finite length >= 0 m, got {radius!r}")
    require(int(n) == n and n >= 1, ConfigError, f"plan.surface.n must be an integer >= 1 (candidate ports), got {n!r}")
    u, v, _ = surface_frame(normal)
    k = torch.arange(int(n), dtype=torch.float64)
    r = radius * torch.sqrt((k + 0.5) / n)
    angle = k * math.pi * (3.0 - math.sqrt(5.0))  # the golden angle
    coords = torch.stack([r * torch.cos(angle), r * torch.sin(angle)], dim=-1)
    ports = center + coords[:, :1] * u + coords[:, 1:] * v
    return ports.to(dtype=dtype, device=device), coords


def point_list(name: str, points) -> list[list[float]]:
    """An explicit list of [x, y, z] points, each finite; at least one."""
    points = list(points)
    require(len(points) >= 1, ConfigError, f"{name} is empty: give at least one [x, y, z]")
    return [finite_vector(f"{name}[{i}]", p) for i, p in enumerate(points)]
