"""Record the reference outputs that tests/test_reference.py judges (to rounding, or by what must hold).

Written before issue 12's move of BAORNN+ into parts (commit a87d051) and run once with that code, so
the move can be checked bit for bit: the paper's cell, the BAORNN+ preset in the unrolled network
(with and without joint velocity limits), a compiled counter-stream BAORNN+ tick, the Jacobian
baselines, and a checkpoint in the format written before the move. The builders below have since
been rewritten for the presets (the old code spelled the same cells as ``BAORNNCell(..., pairs=64,
adaptive_step=True, ...)`` and passed the predictive robot's velocity by hand); the recorded file is
the old code's. BAORNN+ gained its model robot since: its cases here turn it off, as the old code had it.

    .venv/bin/python tests/data/record_reference.py   # rewrites tests/data/reference.pt
"""

from __future__ import annotations

import sys
import warnings
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from baornn_torch import Circle, UnrolledNetwork, build_kinematics  # noqa: E402
from baornn_torch.baselines import ExtendedJacobianRCM, JacobianPseudoInverse  # noqa: E402
from baornn_torch.checkpoint import load_checkpoint, save_checkpoint  # noqa: E402, F401
from baornn_torch.presets import baornn_plus, compose, paper  # noqa: E402
from baornn_torch.rollout import Recorder  # noqa: E402

RCM = torch.tensor((0.55, 0.0, 0.35), dtype=torch.float64)
READY = torch.tensor((0.0, 0.5, 0.0, -1.2, 0.0, 0.9, 0.0), dtype=torch.float64)
X_REF = torch.tensor((0.58, 0.02, 0.24), dtype=torch.float64)


def start_poses(kin, batch, seed=2):
    gen = torch.Generator().manual_seed(seed)
    return kin.clamp(READY + 0.2 * torch.randn(batch, 7, generator=gen, dtype=torch.float64))


def iterations(cell, theta, n, x_ref=X_REF):
    state = cell.initial_state(theta, x_ref)
    rows = {"theta": [], "g": [], "accepted": []}
    for _ in range(n):
        state, info = cell(state, x_ref)
        rows["theta"].append(state.theta)
        rows["g"].append(state.g)
        rows["accepted"].append(info.accepted)
    return {k: torch.stack(v) for k, v in rows.items()}


def unrolled(cell, kin, steps, k, batch, lead=0, dt=None):
    circle = Circle()
    net = UnrolledNetwork(cell, iterations_per_step=k, dt=dt)
    lead_in = circle.lead_in(RCM, steps, lead) if lead else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        out = net(READY.repeat(batch, 1), circle.reference(RCM, steps), circle.start(RCM), lead_in=lead_in)
    return {"theta": out.theta, "g": out.g, "acceptance": out.acceptance, "theta_settled": out.theta_settled}


def compiled_tick(kin, options=None):
    """Six compiled BAORNN+ ticks. ``options=None``: Inductor's default code generation, as recorded; the
    one-arm options a tick is built with now (compiled.TICK_INDUCTOR_OPTIONS: scalar loops, no
    concatenation buffers) round differently, θ by up to 7e-7 rad after these 6 ticks, and build in about
    half the time (both graphs on a cold cache, one thread: 87 s against 169 s); test_baselines compares
    that tick with the eager one."""
    torch._dynamo.reset()
    cell = baornn_plus(kin, RCM, 2.5, pairs=8, model_robot=False, seed=6, rng="counter")
    cell.compile_tick(3, options={} if options is None else dict(options))
    state = cell.initial_state(READY[None], X_REF)
    rows = {"theta": [], "g": [], "accepted": []}
    for step in range(6):
        target = X_REF + torch.tensor((0.0, 0.001, 0.0), dtype=torch.float64) * step
        state, accepted = cell.tick(state, target, 3)  # the predictive robot's motion is in the state
        rows["theta"].append(state.theta)
        rows["g"].append(state.g)
        rows["accepted"].append(accepted)
    return {k: torch.stack(v) for k, v in rows.items()}


def checkpoint_network(kin):
    """The BAORNN+ cell (P=8) and network of the checkpoint case."""
    cell = baornn_plus(kin, RCM, 2.5, pairs=8, model_robot=False, seed=4)
    return cell, UnrolledNetwork(cell, iterations_per_step=3)


def checkpoint(kin, directory: Path):
    """An old-format checkpoint at step 12 of a 30-step BAORNN+ run, and the whole run's θ."""
    circle, steps = Circle(), 30

    def prepared():
        cell, net = checkpoint_network(kin)
        recorder = Recorder()
        state, _ = net.prepare(
            READY.repeat(2, 1), circle.reference(RCM, steps), circle.start(RCM), recorder=recorder, lead_in=circle.lead_in(RCM, steps, 5)
        )
        return cell, net, state, recorder

    _, net, state, full = prepared()
    net.run_steps(state, full, 0, steps)
    cell, net, state, part = prepared()
    net.run_steps(state, part, 0, 12)
    save_checkpoint(directory / "checkpoint_before_issue12.pt", part, cell)
    return full.buffers["theta"]


#: case name → a function of (pk kinematics, fused kinematics) giving the recorded tensors
CASES = {
    "paper": lambda pk, fused: iterations(paper(pk, RCM, 2.5, seed=12), start_poses(pk, 3), 40),
    "paper_general_step": lambda pk, fused: iterations(paper(pk, RCM, 2.5, step_gain=0.5, pairs=4, seed=3), start_poses(pk, 3), 30),
    "adaptive_pairs": lambda pk, fused: iterations(compose(pk, RCM, 2.5, pairs=16, adaptive_step=True, seed=5), start_poses(pk, 3), 30),
    "plus_unrolled": lambda pk, fused: unrolled(baornn_plus(fused, RCM, 2.5, model_robot=False, seed=0), fused, 30, 10, 2, lead=50),
    "plus_velocity_box": lambda pk, fused: unrolled(
        baornn_plus(fused, RCM, 2.5, pairs=16, model_robot=False, seed=1), fused, 30, 5, 2, lead=10, dt=0.002
    ),
    "paper_unrolled": lambda pk, fused: unrolled(paper(fused, RCM, 2.5, seed=0), fused, 30, 10, 2),
    "rcm_jacobian_box": lambda pk, fused: unrolled(ExtendedJacobianRCM(pk, RCM, damping=1e-6), pk, 40, 1, 1, dt=0.004),
    "jmpi": lambda pk, fused: unrolled(JacobianPseudoInverse(pk, RCM, damping=1e-6), pk, 20, 1, 1),
}


def main() -> None:
    pk = build_kinematics("urdf/iiwa14.urdf", tool_length=0.30)
    fused = build_kinematics("urdf/iiwa14.urdf", tool_length=0.30, backend="fused")
    here = Path(__file__).resolve().parent
    reference = {
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "torch": torch.__version__,
        **{name: case(pk, fused) for name, case in CASES.items()},
        "checkpoint_full_theta": checkpoint(fused, here),
        "compiled_plus_tick": compiled_tick(fused),
    }
    torch.save(reference, here / "reference.pt")
    print(f"wrote {here / 'reference.pt'}")


if __name__ == "__main__":
    main()
