"""What the closed loop does about a fault: the monitor's verdict on each reading, and the reaction.

Always, whatever ``safety.on_violation``: a stale reading or a held-out outlier is replaced by the servo
model's prediction before the controller sees it (:class:`~baornn_torch.plant.monitor.FaultMonitor`), the
compensation does not learn from it nor from a lost command (:meth:`FaultReaction.frozen`), and
a joint found locked is taken out of the controller's joints: its bounds are closed at the measured angle
(:meth:`~baornn_torch.rollout.UnrolledNetwork.lock_joints`), the controller's state is re-based there and
its command is the locked angle, so the remaining redundancy carries the task. A detection sets the
``FAULT`` safety bit; beyond that, ``safety.on_violation`` decides:

* ``warn``: one line when a trial's episode begins, and the run goes on;
* ``hold``: while the encoders are stale (the loop is blind: the controller sees only the prediction),
  the arm is sent the last command from before the episode (the locked joints at their angle); once the
  readings are fresh again the controller is re-based on the measured arm and goes on from there. Against
  a deviation (a push, a lost command) the command is not held: the servo already holds the arm on the
  commanded path, and holding the command while the path moves on only defers a catch-up at the joints'
  speed limit (measured, one-off, rcm_jacobian: holding through the 30 N push on link 4 took d⊥ to 20 mm,
  against 0.69 mm going on);
* ``stop``: the run stops once a fault is confirmed (partial results kept), as on any violation.

The ``FAULT`` bit marks the confirmed readings; a reading held out as a possible outlier is not one yet
(the next says), so an encoder spike is rejected without holding or stopping the arm.

Observers receive each injected fault as it begins and each detection (``on_fault``), so TensorBoard
writes them with their times.
"""

from __future__ import annotations

import warnings

import torch

from .safety import FAULT


class FaultReaction:
    """The monitor in the loop (see the module docstring) for ``plant`` with its ``monitor``."""

    def __init__(self, plant, monitor) -> None:
        self.plant, self.monitor = plant, monitor
        self.held: torch.Tensor | None = None  # (B, m) the command sent before the current episode
        self.lock_mask: torch.Tensor | None = None  # (B, m) bool: joints taken out
        self.lock_angle: torch.Tensor | None = None  # (B, m)
        self.locks: list[dict] = []  # each joint taken out: trial, joint (from 1), step, angle
        self.announced: set[int] = set()  # the injected faults (by index) reported to observers so far
        self.holding: torch.Tensor | None = None  # (B,) bool: held this step (safety.on_violation=hold)
        self.resume: torch.Tensor | None = None  # (B,) bool: the hold ended: re-base the controller next step

    def reset(self, theta: torch.Tensor) -> None:
        """Start the monitor and the reaction at ``theta`` (B, m), with no lock and nothing held."""
        self.monitor.reset(theta.detach().cpu().numpy())
        self.held = theta.clone()
        self.lock_mask, self.lock_angle = torch.zeros_like(theta, dtype=torch.bool), theta.clone()
        self.locks, self.announced = [], set()
        self.holding, self.resume = torch.zeros(theta.shape[0], dtype=torch.bool, device=theta.device), None

    def measure(self, k: int, record: bool, observers=(), holding: bool = False):
        """The plant's reading of step ``k`` judged → (what the controller is given (B, m), the observation);
        ``holding``: the arm holds its start pose (before the lead-in)."""
        reading = self.plant.measure()
        if record:
            self._announce(k, observers)
        obs = self.monitor.observe(
            reading.detach().cpu().numpy(), k if record else None, getattr(self.plant, "truth", None) if record else None, holding
        )
        accepted = torch.as_tensor(obs.accepted, dtype=reading.dtype, device=reading.device)
        return accepted, obs

    def _announce(self, k: int, observers) -> None:
        """Tell observers of the injected faults that begin at step ``k``."""
        t = self.plant.clock()
        for i, fault in enumerate(self.plant.faults):  # in any order the list gives them
            if i not in self.announced and fault.at <= t + 1e-9:
                for observer in observers:
                    observer.on_fault({"event": "injected", "step": k, **fault.record(), "description": fault.describe()})
                self.announced.add(i)

    def adjust(self, obs, network, state, measured: torch.Tensor, x_aim: torch.Tensor, k: int, observers=()):
        """The controller's state for this step: re-based on the measured arm where a hold ends (the
        controller goes on from where the arm is, not from where it would have been), and with the joints
        the monitor found locked taken out."""
        if self.resume is not None and bool(self.resume.any()):
            state = network.cell.rebase(state, torch.where(self.resume.unsqueeze(-1), measured, state.theta), x_aim)
            self.resume = None
        if not obs.locked:
            return state
        for trial, joint, angle in obs.locked:
            self.lock_mask[trial, joint] = True
            self.lock_angle[trial, joint] = angle
            event = {"event": "joint_locked", "step": k, "trial": trial, "joint": joint + 1, "angle_rad": angle}
            self.locks.append(event)
            for observer in observers:
                observer.on_fault(event)
        network.lock_joints(self.lock_mask, self.lock_angle)
        theta = torch.where(self.lock_mask, self.lock_angle.to(state.theta), state.theta)
        return network.cell.rebase(state, theta, x_aim)

    def frozen(self, obs, saturated: torch.Tensor | None, commands, pose: torch.Tensor) -> torch.Tensor | None:
        """The joints (B, m) whose compensation must not learn this step: those the servo saturated, and every
        joint of a trial whose reading was held out or whose servo never got its command (neither error is
        the servo's lag). Where a command was lost, the command path learns which one the servo kept."""
        faulty = obs.held | obs.catching_up
        if not faulty.any():
            return saturated
        if obs.lost.any():
            commands.received(torch.as_tensor(obs.lost, device=pose.device), torch.as_tensor(obs.kept).to(pose))
        faulty = torch.as_tensor(faulty, device=pose.device).unsqueeze(-1).expand_as(pose)
        return faulty if saturated is None else saturated | faulty

    def react(self, sent: torch.Tensor, obs, flags, safety, k: int, observers=()):
        """The command after the reaction, and the flags with the FAULT bit."""
        sent = torch.where(self.lock_mask, self.lock_angle, sent)
        flagged = torch.as_tensor(obs.flagged, device=sent.device)
        started = torch.as_tensor(obs.started, device=sent.device)
        if bool(started.any()):
            for trial in torch.nonzero(started).flatten().tolist():
                episode = self.monitor.open[trial]
                for observer in observers:
                    observer.on_fault({"event": "detected", "step": k, "trial": trial, "joints": sorted(episode.joints)})
                if safety is not None and safety.on_violation != "stop":  # stop raises once the fault is confirmed
                    warnings.warn(
                        f"step {k}: a fault detected for trial {trial}: joint(s) {sorted(episode.joints) or 'all'} read off the "
                        f"servo model's prediction by more than τ ({self.monitor.threshold:.3g} rad and the model's drift)",
                        stacklevel=3,
                    )
        confirmed = torch.as_tensor(obs.confirmed, device=sent.device)
        if flags is not None:
            flags = flags | confirmed.int() * FAULT
        hold = safety is not None and safety.on_violation == "hold"
        if hold:  # blind: the readings are stale, the controller sees only the prediction
            blind = confirmed & torch.as_tensor(obs.held, device=sent.device)
            if bool(blind.any()):
                held = torch.where(self.lock_mask, self.lock_angle, self.held)
                sent = torch.where(blind.unsqueeze(-1), held, sent)
            self.resume = self.holding & ~blind  # the next step re-bases these on the arm
            self.holding = blind
        quiet = ~flagged.unsqueeze(-1)
        self.held = torch.where(quiet, sent, self.held)  # the last command from before an episode
        return sent, flags

    def sent(self, command: torch.Tensor) -> None:
        """The command that left this period: the monitor's law runs the period with it."""
        self.monitor.command(command.detach().cpu().numpy())

    def state(self) -> dict:
        """What a checkpoint keeps: the monitor, the held command, the locks and the warnings given."""
        return {
            "monitor": self.monitor.state(),
            "held": self.held,
            "lock_mask": self.lock_mask,
            "lock_angle": self.lock_angle,
            "locks": list(self.locks),
            "announced": sorted(self.announced),
            "holding": self.holding,
            "resume": self.resume,
        }

    def load_state(self, state: dict, network) -> None:
        """Restore what :meth:`state` saved, re-closing the locked joints' bounds on ``network``."""
        self.monitor.load_state(state["monitor"])
        self.held, self.lock_mask, self.lock_angle = state["held"], state["lock_mask"], state["lock_angle"]
        self.locks, self.announced = list(state["locks"]), set(state["announced"])
        self.holding, self.resume = state["holding"], state["resume"]
        if bool(self.lock_mask.any()):
            network.lock_joints(self.lock_mask, self.lock_angle)
