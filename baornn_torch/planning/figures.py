"""Figures of a plan: slices of a reach map (which targets, and with how much joint margin) and a port
map (the score of each candidate port over the surface). Pure consumers of numpy arrays."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

MM = 1e3


def reach_slices(targets: np.ndarray, reachable: np.ndarray, margin: np.ndarray, grid_n=None, port=None):
    """One column per depth of the grid (z), two rows: reachable or not, and the joint margin where reachable.

    ``grid_n`` (nx, ny, nz) is the grid's shape (targets in :func:`~baornn_torch.planning.sets.target_grid`'s
    order); without it (a target list) a single 3D scatter is drawn.
    """
    if grid_n is None or int(np.prod(grid_n)) != len(targets):
        return _reach_scatter(targets, reachable, margin, port)
    nx, ny, nz = (int(k) for k in grid_n)
    pts = targets.reshape(nx, ny, nz, 3)
    ok = reachable.reshape(nx, ny, nz)
    mar = np.where(ok, margin.reshape(nx, ny, nz), np.nan)
    finite = mar[np.isfinite(mar)]
    vmax = float(finite.max()) if finite.size else 1.0
    fig, axes = plt.subplots(2, nz, figsize=(3.2 * nz + 1.0, 6.2), squeeze=False, constrained_layout=True)
    for k in range(nz):
        x, y = pts[:, :, k, 0] * MM, pts[:, :, k, 1] * MM
        top, bottom = axes[0, k], axes[1, k]
        top.scatter(x[ok[:, :, k]], y[ok[:, :, k]], c="tab:green", marker="o", s=60, label="reachable")
        top.scatter(x[~ok[:, :, k]], y[~ok[:, :, k]], c="tab:red", marker="x", s=60, label="unreachable")
        image = bottom.scatter(x, y, c=mar[:, :, k], cmap="viridis", vmin=0.0, vmax=vmax, s=90, marker="s")
        bottom.scatter(x[~ok[:, :, k]], y[~ok[:, :, k]], c="lightgrey", marker="x", s=60)
        top.set_title(f"z = {pts[0, 0, k, 2] * MM:.0f} mm")
        for ax in (top, bottom):
            if port is not None:
                ax.plot(port[0] * MM, port[1] * MM, "k+", ms=12, mew=2)
            ax.set_aspect("equal")
            ax.set_xlabel("x [mm]")
        if k == 0:
            top.set_ylabel("y [mm]")
            bottom.set_ylabel("y [mm]")
            top.legend(loc="lower left", fontsize=7)
    fig.colorbar(image, ax=axes[1, :].tolist(), label="joint margin [rad]")
    fig.suptitle(f"reach map: {int(reachable.sum())} of {len(targets)} targets reachable (+: the port)")
    return fig


def _reach_scatter(targets, reachable, margin, port):
    fig = plt.figure(figsize=(6.5, 5.5))
    ax = fig.add_subplot(projection="3d")
    ok = reachable.astype(bool)
    image = ax.scatter(*(targets[ok] * MM).T, c=margin[ok], cmap="viridis", vmin=0.0, s=40, label="reachable (joint margin)")
    ax.scatter(*(targets[~ok] * MM).T, c="tab:red", marker="x", s=40, label="unreachable")
    if port is not None:
        ax.scatter(*(np.asarray(port)[None] * MM).T, c="k", marker="+", s=120, label="port")
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    ax.set_zlabel("z [mm]")
    ax.legend(fontsize=7)
    fig.colorbar(image, ax=ax, label="joint margin [rad]", shrink=0.7)
    fig.suptitle(f"reach map: {int(ok.sum())} of {len(targets)} targets reachable")
    return fig


def port_map(coords: np.ndarray | None, ports: np.ndarray, fraction: np.ndarray, best: int):
    """The reachable fraction of each candidate port, over the surface disc (``coords`` (N, 2) [m]) or, for a
    port list, over the ports' x and y."""
    plane = coords if coords is not None else ports[:, :2]
    fig, ax = plt.subplots(figsize=(6.0, 5.0), constrained_layout=True)
    image = ax.scatter(plane[:, 0] * MM, plane[:, 1] * MM, c=fraction, cmap="viridis", vmin=0.0, vmax=1.0, s=70)
    ax.scatter(
        plane[best, 0] * MM,
        plane[best, 1] * MM,
        facecolors="none",
        edgecolors="red",
        s=260,
        linewidths=2,
        label=f"best: {fraction[best] * 100:.0f}% reachable",
    )
    ax.set_aspect("equal")
    ax.set_xlabel("u on the surface [mm]" if coords is not None else "x [mm]")
    ax.set_ylabel("v on the surface [mm]" if coords is not None else "y [mm]")
    ax.legend(loc="upper right", fontsize=8)
    fig.colorbar(image, ax=ax, label="fraction of targets reachable")
    fig.suptitle(f"port map: {len(ports)} candidate ports")
    return fig


def gradient_port_map(record: dict):
    """The grid's cost of each port over the disc, its best port, and the port the gradient search reached."""
    grid, found = record["grid"], record["gradient"]
    coords = np.asarray(grid["coords"])
    costs = np.array([np.nan if c is None else c for c in grid["costs"]], dtype=float)
    fig, ax = plt.subplots(figsize=(6.0, 5.0), constrained_layout=True)
    finite = np.isfinite(costs)
    image = ax.scatter(coords[finite, 0] * MM, coords[finite, 1] * MM, c=np.log10(costs[finite]), cmap="viridis_r", s=12)
    ax.scatter(coords[~finite, 0] * MM, coords[~finite, 1] * MM, marker="x", color="grey", s=10, label="a joint reaches its limit")
    best = grid["best"]["coords"]
    ax.scatter(
        best[0] * MM, best[1] * MM, facecolors="none", edgecolors="red", s=200, linewidths=2, label=f"grid best: {grid['best']['cost']:.4g}"
    )
    ax.scatter(found["coords"][0] * MM, found["coords"][1] * MM, marker="*", color="black", s=160, label=f"gradient: {found['cost']:.4g}")
    ax.set_aspect("equal")
    ax.set_xlabel("u on the surface [mm]")
    ax.set_ylabel("v on the surface [mm]")
    ax.legend(loc="upper right", fontsize=8)
    fig.colorbar(image, ax=ax, label="log10 cost")
    fig.suptitle(f"port by gradient ({found['rollouts']} rollouts) vs a grid of {grid['n']}")
    return fig
