"""Checkpoints of a running experiment, and resuming one to bit-identical results.

A checkpoint is taken at a control-step boundary: the recorder (buffers, the controller's state, safety
memory) and what the controller itself must keep (:meth:`~baornn_torch.controller.Controller.checkpoint_state`:
its direction stream and per-trial Λ). Resuming restores them and runs the remaining steps. Since the
stream's state is the one at that boundary, the rest of the run replays exactly. With a physics plant
the closed loop's state is kept too (:meth:`~baornn_torch.rollout.ClosedLoop.checkpoint_state`: MuJoCo's
own state of each arm, the servo's integrators and command queue, the compensation, the noise stream,
the fault monitor), so a MuJoCo run resumes bit-identically as well. Checkpoints written
before the controller contract (with ``generator`` and ``previous_theta`` keys) still resume.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import torch

from .errors import ConfigError, require
from .rollout import Observer, Recorder, StepRecord

CHECKPOINT = "checkpoint.pt"


def save_checkpoint(path: Path, recorder: Recorder, cell, closed_loop=None) -> Path:
    """Write the checkpoint; with a physics plant, ``closed_loop`` adds the simulator's and the loop's state."""
    data = {
        "steps_done": recorder.steps_done,
        "buffers": recorder.buffers,
        "state": tuple(recorder.state),
        "state_type": type(recorder.state).__name__,
        "theta_settled": recorder.theta_settled,
        "settle": tuple(recorder.settle),
        "safe": recorder.safe,
        "violating": recorder.violating,
        "moving_port": recorder.moving_port,
        "controller": cell.checkpoint_state(),
        "closed_loop": None if closed_loop is None else closed_loop.checkpoint_state(),
    }
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=".checkpoint.", dir=path.parent)
    os.close(fd)
    torch.save(data, tmp)
    os.replace(tmp, path)  # atomic: a kill mid-save leaves the previous checkpoint intact
    return path


def load_checkpoint(path: Path, recorder: Recorder, cell, network=None) -> None:
    """Restore ``recorder`` and ``cell`` (generator, Λ) from ``path``; with ``network`` closed around a
    physics plant, the plant and the loop too."""
    from .rollout import SettleReport

    path = Path(path)
    require(path.is_file(), ConfigError, f"no checkpoint to resume from: {path} does not exist (was checkpoint_every > 0?)")
    data = torch.load(path, weights_only=False)
    from .baselines import JacobianState
    from .state import CellState

    types = {"CellState": CellState, "JacobianState": JacobianState}
    recorder.steps_done = data["steps_done"]
    recorder.buffers = data["buffers"]
    recorder.state = types[data["state_type"]](*data["state"])
    recorder.theta_settled = data["theta_settled"]
    recorder.settle = SettleReport(*data["settle"])
    recorder.safe, recorder.violating = data["safe"], data["violating"]
    recorder.moving_port = bool(data.get("moving_port", False))
    if "rcm_point" not in recorder.buffers:  # written before the port could move: it stood where the cell has it
        reference = recorder.buffers["reference"]
        recorder.buffers["rcm_point"] = cell.rcm_point.to(reference).expand(reference.shape).clone()
    loop = None if network is None else network.closed_loop
    saved_loop = data.get("closed_loop")
    require(
        (loop is None) == (saved_loop is None),
        ConfigError,
        f"{path}: the checkpoint was written {'with' if saved_loop is not None else 'without'} a physics plant, the run resumes "
        f"{'with' if loop is not None else 'without'} one",
    )
    if loop is not None:
        loop.load_checkpoint_state(saved_loop, network)
    if "controller" in data:
        cell.load_checkpoint_state(data["controller"])
        return
    # written before the controller contract: the stream and Λ under their own keys, and the predictive
    # robot's last θ in the recorder (now in the cell's state)
    saved = {"rcm_weight": data["rcm_weight"]}
    if data["generator"] is not None:
        saved["directions"] = data["generator"]
    cell.load_checkpoint_state(saved)
    if isinstance(recorder.state, CellState) and data.get("previous_theta") is not None:
        recorder.state = recorder.state._replace(last_theta=data["previous_theta"])


class CheckpointObserver(Observer):
    """Saves a checkpoint every ``every`` control steps (after the step's results are recorded)."""

    def __init__(self, path: Path, recorder: Recorder, cell, every: int, closed_loop=None) -> None:
        require(int(every) == every and every >= 1, ConfigError, f"checkpoint_every must be >= 1, got {every!r}")
        self.path, self.recorder, self.cell, self.every = Path(path), recorder, cell, int(every)
        self.closed_loop = closed_loop

    def on_step(self, record: StepRecord) -> None:
        """Write a checkpoint every ``every`` control steps."""
        if (record.step + 1) % self.every == 0:
            save_checkpoint(self.path, self.recorder, self.cell, self.closed_loop)
