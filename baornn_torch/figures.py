"""The paper's figure panels (Figures 6-9, (a)-(e)) and the arm rendering of Figure 10, from a rollout.

Pure consumers: they read a :class:`~baornn_torch.rollout.Rollout` (one trial) and the kinematic model,
and return matplotlib figures. Nothing here runs the controller.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
logging.getLogger("matplotlib").setLevel(logging.WARNING)  # mathtext font notes would flood the run's log
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from .rollout import Rollout  # noqa: E402

MM = 1e3


def _incision_circle(rcm: np.ndarray, radius: float, n: int = 100) -> np.ndarray:
    phase = np.linspace(0, 2 * math.pi, n)
    return rcm + radius * np.stack([np.cos(phase), np.sin(phase), np.zeros(n)], axis=1)


def paper_panels(rollout: Rollout, rcm_point, incision_radius: float, lower, upper, trial: int = 0) -> dict:
    """The five panels of Figures 6-9 for one trial: name → matplotlib Figure."""
    r = rollout.valid()
    tip = r.tip[:, trial].cpu().numpy()
    flange = r.flange[:, trial].cpu().numpy()
    ref = r.reference[:, trial].cpu().numpy()
    theta = r.theta[:, trial].cpu().numpy()
    track = r.tracking_error[:, trial].cpu().numpy() * MM
    dperp = r.d_perp[:, trial].cpu().numpy() * MM
    rcm = np.asarray(torch.as_tensor(rcm_point).reshape(-1, 3)[min(trial, torch.as_tensor(rcm_point).reshape(-1, 3).shape[0] - 1)].cpu())
    steps = np.arange(1, len(track) + 1)
    figures = {}

    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    every = max(1, len(tip) // 40)
    for k in range(0, len(tip), every):  # the tool shaft at a few instants
        ax.plot(*np.stack([flange[k], tip[k]]).T, color="0.6", lw=0.6)
    ax.plot(*ref.T, "r--", lw=1.2, label="reference $x_r$")
    ax.plot(*tip.T, "b-", lw=1.0, label="tool tip")
    ax.plot(*_incision_circle(rcm, incision_radius).T, color="tab:cyan", lw=2, label="incision")
    ax.scatter(*rcm, color="k", s=10, label="$P_{rcm}$")
    ax.set_xlabel("x [m]"), ax.set_ylabel("y [m]"), ax.set_zlabel("z [m]")
    ax.set_title("(a) tool and tip path")
    ax.legend(loc="upper left", fontsize=7)
    figures["a_tool_path"] = fig

    fig, ax = plt.subplots(figsize=(7, 4))
    lo, hi = np.asarray(lower.cpu()), np.asarray(upper.cpu())
    for j in range(theta.shape[1]):
        line = ax.plot(steps, theta[:, j], lw=1, label=f"$\\theta_{j + 1}$")[0]
        ax.axhline(lo[j], color=line.get_color(), ls=":", lw=0.6)
        ax.axhline(hi[j], color=line.get_color(), ls=":", lw=0.6)
    ax.set_xlabel("control step"), ax.set_ylabel("joint angle [rad]"), ax.set_title("(b) joint angles (dotted: limits)")
    ax.legend(ncol=4, fontsize=7)
    figures["b_joint_angles"] = fig

    fig, axes = plt.subplots(3, 1, figsize=(7, 5), sharex=True)
    for i, name in enumerate("xyz"):
        axes[i].plot(steps, ref[:, i], "r--", lw=1, label="reference")
        axes[i].plot(steps, tip[:, i], "b-", lw=0.8, label="tip")
        axes[i].set_ylabel(f"{name} [m]")
    axes[0].legend(fontsize=7), axes[0].set_title("(c) task-space coordinates"), axes[-1].set_xlabel("control step")
    figures["c_task_space"] = fig

    fig, ax = plt.subplots(figsize=(7, 3))
    ax.plot(steps, track, lw=0.8)
    ax.set_xlabel("control step"), ax.set_ylabel("tracking error [mm]"), ax.set_title("(d) tracking error")
    figures["d_tracking_error"] = fig

    fig, ax = plt.subplots(figsize=(7, 3))
    radius_mm = incision_radius * MM
    top = max(radius_mm * 2, float(np.nanmax(dperp)) * 1.1 if len(dperp) else 1.0)
    ax.axhspan(0, radius_mm, color="tab:green", alpha=0.25, label="inside incision")
    ax.axhspan(radius_mm, top, color="tab:red", alpha=0.2, label="outside")
    ax.plot(steps, dperp, "k-", lw=0.8)
    ax.set_ylim(0, top)
    ax.set_xlabel("control step"), ax.set_ylabel("$d_\\perp$ [mm]"), ax.set_title("(e) distance of the tool from $P_{rcm}$")
    ax.legend(fontsize=7, loc="upper right")
    figures["e_rcm_distance"] = fig
    return figures


def arm_snapshots(rollout: Rollout, kinematics, rcm_point, incision_radius: float, instants: int = 4, trial: int = 0):
    """Figure 10: the arm and tool drawn from the kinematic model at a few instants of the run."""
    r = rollout.valid()
    picks = np.linspace(0, r.steps_done - 1, instants).round().astype(int) if r.steps_done else np.array([], int)
    rcm = np.asarray(torch.as_tensor(rcm_point).reshape(-1, 3)[0].cpu())
    fig = plt.figure(figsize=(4 * max(1, len(picks)), 4.5))
    for n, k in enumerate(picks):
        ax = fig.add_subplot(1, len(picks), n + 1, projection="3d")
        theta = r.theta[k, trial : trial + 1].to(kinematics.lower.dtype)
        with torch.no_grad():
            pose = kinematics(theta)
        chain = np.concatenate([np.zeros((1, 3)), pose.joints[0].cpu().numpy(), pose.flange.cpu().numpy()])
        ax.plot(*chain.T, "-o", color="tab:orange", lw=3, ms=3)
        ax.plot(*np.concatenate([pose.flange.cpu().numpy(), pose.tip.cpu().numpy()]).T, color="0.2", lw=2)
        ax.plot(*r.reference[:, trial].cpu().numpy().T, "r--", lw=0.8)
        ax.plot(*_incision_circle(rcm, incision_radius).T, color="tab:cyan", lw=2)
        ax.set_title(f"step {k + 1}")
        ax.set_xlim(-0.2, 0.9), ax.set_ylim(-0.55, 0.55), ax.set_zlim(0, 1.1)
    fig.suptitle("arm and tool at a few instants (Figure 10)")
    return fig


def fault_timeline(rollout: Rollout, faults: list[dict], threshold: float, incision_radius: float, dt: float, trial: int = 0):
    """The faults of a physics run over time: each fault's span shaded (``faults``: metrics.json's records),
    the monitor's largest |r| per reading against τ (log scale), and d⊥ and the tracking error."""
    r = rollout.valid()
    time = np.arange(r.steps_done) * dt
    residual = r.plant["residual"][:, trial].abs().amax(-1).cpu().numpy() if r.plant is not None else np.full(r.steps_done, np.nan)
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    top.semilogy(time, np.maximum(residual, 1e-16), lw=0.8, label="largest |r| of the reading")
    top.axhline(threshold, color="tab:red", ls="--", lw=0.8, label=f"τ = {threshold:.2g} rad (without the model's drift)")
    bottom.plot(time, r.d_perp[:, trial].cpu().numpy() * MM, lw=0.8, label="d⊥ [mm]")
    bottom.plot(time, r.tracking_error[:, trial].cpu().numpy() * MM, lw=0.8, label="tracking error [mm]")
    bottom.axhline(incision_radius * MM, color="tab:red", ls="--", lw=0.8, label="incision radius")
    for n, fault in enumerate(faults):
        start = fault["at_s"]
        if fault["kind"] == "encoder_spike":  # one reading
            end = start + dt
        else:
            end = time[-1] if fault["duration_s"] == 0 else start + max(fault["duration_s"], dt)
        for ax in (top, bottom):
            ax.axvspan(start, end, color=f"C{2 + n % 6}", alpha=0.2)
        marker = "detected" if fault.get("detected") else "not detected"
        top.text(start, 0.03, f" {fault['kind']} ({marker})", transform=top.get_xaxis_transform(), fontsize=7, rotation=90, va="bottom")
    top.set_ylabel("residual [rad]"), bottom.set_ylabel("mm"), bottom.set_xlabel("t [s]")
    top.legend(fontsize=7, loc="upper right"), bottom.legend(fontsize=7, loc="upper right")
    fig.suptitle("faults in the loop: the monitor's residual, d⊥ and tracking")
    return fig


def save_figures(figures: dict, directory: Path) -> list[Path]:
    """Save each figure as ``<name>.png`` in ``directory`` → their paths."""
    directory.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, fig in figures.items():
        path = directory / f"{name}.png"
        fig.savefig(path, dpi=110, bbox_inches="tight")
        paths.append(path)
    return paths


def close_all(figures: dict) -> None:
    """Close every figure of ``figures``."""
    for fig in figures.values():
        plt.close(fig)
