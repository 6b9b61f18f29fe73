"""Train a module upstream of BAORNN+ with the controller's implicit gradients.

A small network reads a circle's centre and radius and moves the whole circle by up to 2 cm, so that
BAORNN+ can follow it farther from the joint limits and with less joint motion. Its loss is the
joint-space cost of the path BAORNN+ runs (each joint's limit barrier plus the joint motion), plus the
shift's own squared size in units of 2 cm (the path should stay near the anatomy). A circle the arm can
only follow by reaching a joint limit (an infinite barrier) is left out of its batch's loss. The module
is trained on random circles and tested on held-out ones; the losses go to TensorBoard (``--logdir``)
and a JSON file.

    python scripts/train_path_offset.py --epochs 40 --logdir outputs/train_path_offset
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import torch
from torch import nn

from baornn_torch.baselines import ExtendedJacobianRCM
from baornn_torch.kinematics import PROJECT_ROOT, build_kinematics
from baornn_torch.pipeline import PathToJoints
from baornn_torch.planning.port_gradient import joint_cost
from baornn_torch.presets import baornn_plus
from baornn_torch.rollout.settle import SettleOptions, settle
from baornn_torch.trajectories import Circle

PORT = (0.55, 0.0, 0.35)
READY = (0.0, 0.5, 0.0, -1.2, 0.0, 0.9, 0.0)


class PathOffset(nn.Module):
    """A circle's (centre offset from the port (3), radius (1)) [m] → a shift of its path (3) [m], |·| ≤ 2 cm."""

    def __init__(self, hidden: int = 32, reach: float = 0.02) -> None:
        super().__init__()
        self.reach = reach
        self.net = nn.Sequential(nn.Linear(4, hidden), nn.Tanh(), nn.Linear(hidden, 3))
        nn.init.zeros_(self.net[2].weight)  # untrained: no shift
        nn.init.zeros_(self.net[2].bias)

    def forward(self, circles: torch.Tensor) -> torch.Tensor:
        return self.reach * torch.tanh(self.net(circles * 10.0))  # inputs in decimetres


def random_circles(count: int, generator: torch.Generator) -> torch.Tensor:
    """(count, 4): centres 8–12 cm below the port and up to 4 cm aside, radii 1–3 cm."""
    u = torch.rand(count, 4, generator=generator, dtype=torch.float64)
    return torch.stack([0.08 * u[:, 0] - 0.04, 0.08 * u[:, 1] - 0.04, -0.08 - 0.04 * u[:, 2], 0.01 + 0.02 * u[:, 3]], dim=-1)


def circle_paths(circles: torch.Tensor, port: torch.Tensor, points: int) -> torch.Tensor:
    return torch.stack([Circle(center_offset=tuple(c[:3].tolist()), radius=float(c[3])).reference(port, points) for c in circles])


class Follower:
    """BAORNN+ as a layer (the implicit backward), started for each batch at the path's first point."""

    def __init__(self, points: int, iterations: int, seed: int = 0) -> None:
        self.kin = build_kinematics(PROJECT_ROOT / "urdf" / "iiwa14.urdf", tool_length=0.30)
        self.port = torch.tensor(PORT, dtype=torch.float64)
        self.layer = PathToJoints(baornn_plus(self.kin, self.port, seed=seed, pairs=16), iterations, on_unconverged="zero")
        self.inserter = ExtendedJacobianRCM(self.kin, self.port, rcm_weight=1.0)  # a Gauss-Newton insertion
        self.points = points

    def cost(self, paths: torch.Tensor) -> torch.Tensor:
        """paths (B, T, 3), requiring grad through their shift → the joint cost of each (B,)."""
        home = torch.tensor(READY, dtype=torch.float64).expand(paths.shape[0], -1)
        with torch.no_grad():
            start = settle(self.inserter, home, paths[:, 0].detach(), SettleOptions(restart_stalled=False, check_every=20))[0].theta
        joints, _ = self.layer(paths, start)
        return joint_cost(joints.transpose(0, 1), self.kin.lower, self.kin.upper, motion_weight=10.0)


def loss_of(model: PathOffset, follower: Follower, circles: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The mean loss and joint cost over the circles the arm follows inside its limits."""
    shift = model(circles)
    paths = circle_paths(circles, follower.port, follower.points) + shift[:, None, :]
    cost = follower.cost(paths)
    inside = torch.isfinite(cost)
    loss = torch.where(inside, cost, 0.0) + (shift / 0.02).square().sum(-1)
    return (loss * inside).sum() / inside.sum(), torch.where(inside, cost, 0.0).sum() / inside.sum()


def train(epochs: int, batch: int, held_out: int, points: int, iterations: int, logdir: Path | None, seed: int = 0) -> dict:
    """Train for ``epochs`` batches of random circles → the losses (training, and held-out before and after;
    the held-out circles are the same each time, and so is the controller's seed)."""
    torch.manual_seed(seed)
    generator = torch.Generator().manual_seed(seed)
    model, follower = PathOffset().double(), Follower(points, iterations, seed)
    optimiser = torch.optim.Adam(model.parameters(), lr=0.02)
    test = random_circles(held_out, torch.Generator().manual_seed(seed + 1000))
    writer = None
    if logdir is not None:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(logdir))

    def held_out_loss() -> float:  # a fresh controller each time: the same seed before and after
        with torch.no_grad():
            return float(loss_of(model, Follower(points, iterations, seed + 1), test)[0])

    before = held_out_loss()
    history = []
    for epoch in range(epochs):
        optimiser.zero_grad()
        loss, cost = loss_of(model, follower, random_circles(batch, generator))
        loss.backward()
        optimiser.step()
        history.append(float(loss))
        if writer is not None:
            writer.add_scalar("train/loss", float(loss), epoch)
            writer.add_scalar("train/joint_cost", float(cost), epoch)
    after = held_out_loss()
    if writer is not None:
        writer.add_scalar("held_out/loss", before, 0)
        writer.add_scalar("held_out/loss", after, epochs)
        writer.close()
    return {
        "train_loss": history,
        "held_out_before": before,
        "held_out_after": after,
        "epochs": epochs,
        "batch": batch,
        "points": points,
        "last_layer_norm": float(model.net[2].weight.norm()),  # 0 untrained: the layer's gradients moved it
    }


def loss_figure(result: dict, path: Path) -> None:
    """The training loss per batch with its running mean over 8, and the held-out loss before and after."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    loss = np.asarray(result["train_loss"])
    fig, ax = plt.subplots(figsize=(6.4, 3.6), constrained_layout=True)
    ax.plot(loss, color="0.7", label="training batch")
    window = min(8, len(loss))
    ax.plot(np.arange(window - 1, len(loss)), np.convolve(loss, np.ones(window) / window, mode="valid"), label=f"running mean of {window}")
    ax.plot(
        [0, len(loss) - 1], [result["held_out_before"], result["held_out_after"]], "o--", color="black", label="held-out, before and after"
    )
    ax.set_xlabel("batch")
    ax.set_ylabel("loss")
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--epochs", type=int, default=40)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--held-out", type=int, default=16)
    parser.add_argument("--points", type=int, default=24, help="path points per circle")
    parser.add_argument("--iterations", type=int, default=10, help="BAORNN+ iterations per point")
    parser.add_argument("--logdir", type=Path, default=Path("outputs/train_path_offset"))
    parser.add_argument("--figure", type=Path, default=None, help="also draw the loss curve into this PNG")
    args = parser.parse_args()
    result = train(args.epochs, args.batch, args.held_out, args.points, args.iterations, args.logdir)
    args.logdir.mkdir(parents=True, exist_ok=True)
    (args.logdir / "losses.json").write_text(json.dumps(result, indent=1))
    if args.figure is not None:
        loss_figure(result, args.figure)
    change = 100 * (result["held_out_after"] / result["held_out_before"] - 1)
    print(
        f"held-out loss {result['held_out_before']:.4f} -> {result['held_out_after']:.4f} ({change:+.1f} %), TensorBoard in {args.logdir}"
    )
    assert math.isfinite(result["held_out_after"])


if __name__ == "__main__":
    main()
