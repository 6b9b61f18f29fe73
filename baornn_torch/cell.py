"""The BAORNN cell: one iteration of Algorithm 1 as a batched ``nn.Module`` (the paper's Figure 3).

``forward(state, x_ref) -> (state, info)`` runs lines 5–11 of Algorithm 1 (eq. 17–24, with P antenna
pairs) for B trials at once, with no I/O, no logging and no host sync. Its extension points are parts
passed in, and with none passed it is the paper's cell: ``step_size`` (λ_k, δ_k), ``selector`` (which
pair's step the gate is offered) and ``per_step`` (a layer run once per control step), from
:mod:`baornn_torch.plus`; :mod:`baornn_torch.presets` composes them.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .checks import check_reference, check_state, check_velocity
from .compiled import CompiledCell
from .controller import Controller
from .errors import ConfigError, NonFiniteError, ShapeError, require
from .kinematics import Kinematics
from .layers import (
    IfGate,
    ObjectiveNeuron,
    Packing,
    Projection,
    RandomDirections,
    VirtualManipulator,
    kappa_admissible,
    shape_directions,
)
from .plus.selection import BestStep
from .plus.step_size import PaperStepSize
from .state import CellState, ControlStep, StepInfo


def _as_tensor(value, like: torch.Tensor) -> torch.Tensor:
    return torch.as_tensor(value, dtype=like.dtype, device=like.device)


class BAORNNCell(Controller):
    """Beetle Antennae Olfactory RNN cell (eq. 17–24) for tracking under RCM constraints.

    Args:
        kinematics: the arm and tool (:class:`~baornn_torch.kinematics.Kinematics`).
        rcm_point: P_rcm, (3,) for all trials or (B, 3) per trial [m].
        rcm_weight: Λ ≥ 0 of eq. 14, a scalar or (B,) per trial.
        pairs: antenna pairs per iteration (paper: 1), all evaluated in one FK batch.
        step_size: the rule for λ_k and δ_k, default :class:`~baornn_torch.plus.step_size.PaperStepSize`
            (λ_k = √g_k, δ_k = λ_k).
        selector: chooses among the pairs' steps, default :class:`~baornn_torch.plus.selection.BestStep`.
        per_step: the per-step layer (:class:`~baornn_torch.plus.per_step.PerStepLayer`), or None.
        keep_out: a :class:`~baornn_torch.keepout.KeepOut` whose penalty on the arm's links joins g.
        insertion_weight: w of the insertion penalty w·(L·dist(κ, [0, 1]))², used only while a trial's
            tool is not yet through the incision (see :class:`~baornn_torch.layers.Projection`).
        kappa_mode: ``"strict"`` (the paper's eq. 19 once the tool is through the incision) or
            ``"penalty"`` (the κ condition is only the insertion penalty, never a hard fallback; the
            settling phase uses it, since the hard boundary κ = 1 can trap the tip at the incision).
        seed: seed of the direction stream; the same seed gives bit-identical runs.
        rng: the direction stream, ``"generator"`` (a ``torch.Generator``) or ``"counter"`` (a
            counter-based hash in tensor ops that a compiled step or tick draws inside its graph;
            see :class:`~baornn_torch.layers.RandomDirections`).
    """

    adapts_rcm_weight = True

    def __init__(
        self,
        kinematics: Kinematics,
        rcm_point,
        rcm_weight=0.0,
        pairs: int = 1,
        step_size: PaperStepSize | None = None,
        selector: BestStep | None = None,
        per_step: nn.Module | None = None,
        keep_out: nn.Module | None = None,
        insertion_weight: float = 10.0,
        kappa_mode: str = "strict",
        seed: int = 0,
        rng: str = "generator",
    ) -> None:
        super().__init__()
        like = kinematics.lower
        rcm_point, rcm_weight = _as_tensor(rcm_point, like), _as_tensor(rcm_weight, like)
        require(
            rcm_point.shape[-1:] == (3,) and rcm_point.dim() in (1, 2),
            ShapeError,
            f"rcm_point must have shape (3,) or (B, 3), got {tuple(rcm_point.shape)}",
        )
        require(bool(torch.isfinite(rcm_point).all()), NonFiniteError, f"rcm_point must be finite, got {rcm_point.tolist()}")
        require(
            bool(torch.isfinite(rcm_weight).all()) and bool((rcm_weight >= 0).all()),
            ConfigError,
            f"rcm_weight (Λ) must be finite and >= 0, got {rcm_weight.tolist()}",
        )
        require(int(pairs) == pairs and pairs >= 1, ConfigError, f"pairs must be an integer >= 1, got {pairs!r}")
        require(
            math.isfinite(insertion_weight) and insertion_weight >= 0,
            ConfigError,
            f"insertion_weight must be finite and >= 0, got {insertion_weight!r}",
        )
        require(kappa_mode in ("strict", "penalty"), ConfigError, f"kappa_mode must be 'strict' or 'penalty', got {kappa_mode!r}")
        self.kinematics, self.pairs, self.kappa_mode = kinematics, int(pairs), kappa_mode
        self.step_size = step_size if step_size is not None else PaperStepSize()
        self.selector = selector if selector is not None else BestStep()
        self.per_step = per_step
        # Figure 3's blocks.
        self.packing = Packing(kinematics.n_joints)
        self.directions = RandomDirections(kinematics.n_joints, seed, rng)
        self.projection = Projection(kinematics, self.packing)
        self.virtual_robots = VirtualManipulator(kinematics, keep_out)
        self.objective = ObjectiveNeuron(rcm_point, rcm_weight, insertion_weight, kinematics.tool_length)
        self.if_gate = IfGate(self.packing)
        self.compiled = CompiledCell()

    @property
    def rcm_point(self) -> torch.Tensor:
        """P_rcm, (3,) or (B, 3) [m]."""
        return self.objective.rcm_point

    @property
    def rcm_weight(self) -> torch.Tensor:
        """Λ of eq. 14, a scalar or (B,)."""
        return self.objective.rcm_weight

    def set_rcm_weight(self, weight: torch.Tensor) -> None:
        """Set Λ (a scalar or (B,)): what an adaptive-Λ schedule calls after each control step."""
        self.objective.rcm_weight = weight

    def _store_rcm_point(self, point: torch.Tensor) -> None:
        self.objective.rcm_point = point

    @property
    def keep_out(self) -> nn.Module | None:
        """The keep-out zones whose penalty joins g, or None."""
        return self.virtual_robots.keep_out

    @property
    def uses_step_shortcut(self) -> bool:
        """True when δ = λ, so the step is the better antenna and needs no FK pass of its own."""
        return self.step_size.steps_to_antenna

    def checkpoint_state(self) -> dict:
        """What a checkpoint keeps of the cell besides the recurrent state: Λ and the direction stream's state."""
        return {"rcm_weight": self.rcm_weight, "directions": self.directions.get_state()}

    def load_checkpoint_state(self, saved: dict) -> None:
        """Restore what :meth:`checkpoint_state` saved."""
        self.set_rcm_weight(saved["rcm_weight"])
        self.directions.set_state(saved["directions"])

    def initial_state(self, theta: torch.Tensor, x_ref: torch.Tensor) -> CellState:
        """The state at θ_0 (B, m), g_0 against ``x_ref`` (B, 3) or (3,); checks both are finite (a sync
        that ``forward``, the hot path, does not make)."""
        self.kinematics.check_joints(theta)
        if not bool(torch.isfinite(theta).all()) or not bool(torch.isfinite(x_ref).all()):
            raise NonFiniteError("initial joints and reference must be finite (got NaN or infinity)")
        check_reference(self, x_ref, theta.shape[0])
        flange, tip, penalty = (t[0] for t in self.virtual_robots(theta.unsqueeze(0)))
        g = self.objective(flange, tip, x_ref).g + penalty
        state = CellState(theta=theta, g=g, tip=tip, flange=flange, scale=torch.ones_like(g), penalty=penalty)
        return CellState(*(None if t is None else t.contiguous() for t in state))  # the layout a compiled step returns

    def rebase(self, state: CellState, theta: torch.Tensor, x_ref: torch.Tensor) -> CellState:
        """``state`` at the measured joints ``theta`` (one FK pass), keeping its step scale, antennae and
        remembered motion: ``last_theta`` moves with the pose, so the predictive robot extrapolates the
        controller's own last step, not the servo's response to it (which fed back and diverged)."""
        fresh = self.initial_state(theta, x_ref)
        last = None if state.last_theta is None else state.last_theta + (theta - state.theta)
        return fresh._replace(scale=state.scale, antennae=state.antennae, last_theta=last)

    def forward(
        self,
        state: CellState,
        x_ref: torch.Tensor,
        directions: torch.Tensor | None = None,
        bounds: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> tuple[CellState, StepInfo]:
        """One BAORNN iteration for B trials → the state after the if-gate and a :class:`StepInfo`.

        ``directions`` (P, B, m) are used as given; by default they are drawn from the cell's seeded
        stream, shaped by ``state.antennae`` when set. ``bounds`` (lower, upper), each (B, m) inside
        the limits, is a per-trial joint box the projection clamps to (joint velocity limits).
        """
        check_state(self, state)
        check_reference(self, x_ref, state.theta.shape[0])
        if directions is None:
            if not self.directions.in_graph:  # a torch.Generator cannot enter a compiled graph
                directions = shape_directions(self.directions(self.pairs, state.theta.shape[0], state.theta.dtype), state.antennae)
        elif directions.shape != (self.pairs,) + tuple(state.theta.shape):
            raise ShapeError(f"directions must have shape {(self.pairs,) + tuple(state.theta.shape)}, got {tuple(directions.shape)}")
        if self.compiled.iteration is not None:
            return self.compiled.run_iteration(self, state, x_ref, directions, bounds)
        return self._iteration(state, x_ref, directions, bounds)

    def _iteration(self, state, x_ref, directions, bounds):
        """Draw (if ``directions`` is None) and step."""
        if directions is None:
            directions = shape_directions(self.directions(self.pairs, state.theta.shape[0], state.theta.dtype), state.antennae)
        return self.step(state, x_ref, directions, bounds)

    def _contiguous_iteration(self, state, x_ref, directions, bounds):
        """One iteration with its state's fields contiguous: what :meth:`compile` compiles (see :func:`_contiguous`)."""
        state, info = self._iteration(state, x_ref, directions, bounds)
        return _contiguous(state), info

    def begin_control_step(self, state: CellState, x_ref: torch.Tensor, velocity: torch.Tensor | None = None, bounds=None):
        """What runs once per control step, before its K iterations: the per-step layer, if any.

        ``velocity`` (B, m) overrides the motion the predictive robot extrapolates (by default the
        state's own, θ_k − ``state.last_theta``). Returns the state and which trials took the prediction
        (None where none was offered). Without a per-step layer (the paper) the state is returned as is.
        """
        if velocity is not None:
            check_velocity(self, velocity, state)
        return self._begin_control_step(state, x_ref, velocity, bounds)

    def _begin_control_step(self, state, x_ref, velocity, bounds):
        if self.per_step is None:
            return state, None
        if velocity is None and state.last_theta is not None:
            velocity = state.theta - state.last_theta
        step = self.per_step(self, ControlStep(state, x_ref, bounds, velocity))
        return step.state, step.accepted

    def tick(self, state: CellState, x_ref: torch.Tensor, iterations: int, bounds=None, velocity: torch.Tensor | None = None):
        """One real-time control tick: :meth:`begin_control_step` and ``iterations`` cell iterations
        against ``x_ref``, as one call → the state and the number of accepted iterations per trial (B,).

        With a ``torch.Generator`` the directions of all iterations are drawn at once, (K, P, B, m), so
        the random stream differs from K separate :meth:`forward` calls (each is reproducible under its
        seed); the counter stream draws per iteration, inside the tick's graph, and gives the same
        directions as K :meth:`forward` calls. After :meth:`compile_tick` the whole tick runs compiled.
        """
        check_state(self, state)
        check_reference(self, x_ref, state.theta.shape[0])
        if velocity is not None:
            check_velocity(self, velocity, state)
        batch, directions = state.theta.shape[0], None
        if not self.directions.in_graph:
            directions = self.directions(iterations * self.pairs, batch, state.theta.dtype).reshape(iterations, self.pairs, batch, -1)
        return self.compiled.ticks.get(iterations, self._whole_tick)(state, x_ref, directions, bounds, velocity, iterations)

    def _whole_tick(self, state, x_ref, directions, bounds, velocity, iterations: int):
        """The per-step layer and K iterations: what :meth:`compile_tick` compiles, as one graph."""
        state, _ = self._begin_control_step(state, x_ref, velocity, bounds)
        accepted = torch.zeros(state.theta.shape[0], dtype=torch.long, device=state.theta.device)
        for k in range(iterations):
            # drawn before the tick, shaped by the antennae the per-step layer has just set
            drawn = None if directions is None else shape_directions(directions[k], state.antennae)
            state, info = self._iteration(state, x_ref, drawn, bounds)
            accepted = accepted + info.accepted.long()
        return _contiguous(state), accepted

    def compile(self, **options) -> BAORNNCell:
        """Run the iteration through ``torch.compile(fullgraph=True)`` from now on.

        With ``rng="counter"`` the random draw is part of the compiled graph; a ``torch.Generator``'s
        draws stay eager, between graphs. Every cell shares the ``_contiguous_iteration`` code object, so Dynamo's
        recompile limit (8) is shared too: a process that compiles many differently shaped cells should
        call ``torch._dynamo.reset()`` in between.

        Raises:
            ConfigError: torch.compile is unavailable here (the message says why); the cell stays eager.
        """
        self.compiled.compile_iteration(self, **options)
        return self

    def compile_tick(self, iterations: int, **options) -> BAORNNCell:
        """Compile :meth:`tick` for ``iterations``: the per-step layer, if any, and the K iterations as one
        graph, built for one arm (see :class:`~baornn_torch.compiled.CompiledCell`; ``options`` go to
        ``torch.compile``)."""
        self.compiled.compile_tick(self, iterations, **options)
        return self

    def gate(self, state: CellState, x_ref: torch.Tensor, candidate: torch.Tensor) -> tuple[CellState, torch.Tensor]:
        """Offer a clamped candidate pose (B, m) to the if-gate, through the same projection, virtual robot
        and objective neuron as an antenna (eq. 19–20, 23–24) → the state and which trials took it (B,)."""
        row_k, strict = self._current_row(state, x_ref)
        row, accepted = self.if_gate(self._project(candidate.unsqueeze(0), x_ref, row_k, strict)[0], row_k)
        return self._unpack(row, state, state.scale), accepted

    def _current_row(self, state: CellState, x_ref: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """θ_k's packed row with g_k against the current reference (which moves between control steps,
        eq. 15), and which trials are in strict mode (tool through the incision: eq. 19 as written)."""
        row_k = self.packing.pack(state.theta, state.flange, state.tip, self.objective(state.flange, state.tip, x_ref), state.penalty)
        return row_k, kappa_admissible(row_k[:, self.packing.kappa]) & (self.kappa_mode == "strict")

    def _project(self, candidates: torch.Tensor, x_ref: torch.Tensor, row_k: torch.Tensor, strict: torch.Tensor) -> torch.Tensor:
        """Clamped candidates (N, B, m) → packed, projected rows (N, B, D): one FK pass (virtual robots),
        the objective neurons, then the κ fallback of the projection neurons (eq. 19–20/22)."""
        flange, tip, penalty = self.virtual_robots(candidates)
        rows = self.packing.pack(candidates, flange, tip, self.objective(flange, tip, x_ref), penalty)
        return self.projection(rows, row_k, strict)

    def _unpack(self, row: torch.Tensor, state: CellState, scale: torch.Tensor) -> CellState:
        pk = self.packing
        return CellState(
            theta=row[:, : pk.m],
            g=row[:, pk.g],
            tip=row[:, pk.tip],
            flange=row[:, pk.flange],
            scale=scale,
            penalty=row[:, pk.penalty],
            antennae=state.antennae,
            last_theta=state.last_theta,
        )

    def step(self, state: CellState, x_ref: torch.Tensor, b: torch.Tensor, bounds=None) -> tuple[CellState, StepInfo]:
        """The deterministic part of one iteration, given the directions b (P, B, m): lines 6–11 of Algorithm 1."""
        pk = self.packing
        theta_k = state.theta
        batch = theta_k.shape[0]
        row_k, strict = self._current_row(state, x_ref)
        g_k = row_k[:, pk.g]

        # Antennae (eq. 17): θ ± λ b; clamp, one FK pass, objective, κ check.
        lam = self.step_size.antenna_length(g_k, state.scale)
        offset = lam[:, None] * b
        antennae = self.projection.clamp(torch.cat([theta_k + offset, theta_k - offset]), bounds)  # (2P, B, m)
        rows = self._project(antennae, x_ref, row_k, strict)
        left, right = rows[: self.pairs], rows[self.pairs :]  # (P, B, D) each
        g_left, g_right = left[..., pk.g], right[..., pk.g]  # eq. 20

        if self.uses_step_shortcut:
            # δ = λ: θ_k − λ sign(g_L − g_R) b is the better raw antenna, so its projection is the better
            # projected antenna (eq. 21) and its row, g' included (eq. 22), is already known. A tie
            # (sign 0) steps to θ_k itself, whose g_k the gate then rejects.
            steps = torch.where((g_left < g_right).unsqueeze(-1), left, torch.where((g_right < g_left).unsqueeze(-1), right, row_k))
        else:
            # δ ≠ λ: the step of eq. 21 needs the third virtual robot and objective neuron.
            sign = torch.sign(g_left - g_right).unsqueeze(-1)
            moved = self.projection.clamp(theta_k - (self.step_size.step_gain * lam)[:, None] * sign * b, bounds)  # (P, B, m)
            steps = self._project(moved, x_ref, row_k, strict)

        if self.pairs == 1:
            step, pair_left, pair_right = steps[0], g_left[0], g_right[0]
        else:  # the gate sees the selector's choice among the pairs' steps
            chosen = self.selector.select(steps, pk, g_k)  # (1, B)
            step = steps.gather(0, chosen.unsqueeze(-1).expand(1, batch, pk.width))[0]
            pair_left, pair_right = g_left.gather(0, chosen)[0], g_right.gather(0, chosen)[0]
        row, accepted = self.if_gate(step, row_k)

        info = StepInfo(
            g_left=pair_left,
            g_right=pair_right,
            g_candidate=step[:, pk.g],
            accepted=accepted,
            kappa=row[:, pk.kappa],
            d_perp=torch.sqrt(row[:, pk.d_perp_sq]),
            tracking_error=torch.sqrt(row[:, pk.tracking_sq]),
        )
        return self._unpack(row, state, self.step_size.next_scale(state.scale, accepted)), info


def _contiguous(state: CellState) -> CellState:
    """The state with contiguous fields, not views of the packed row it was computed in: the next
    compiled call's inputs then have the layout of this one's, so a compiled iteration or tick is built
    once per kind of state instead of once more for strides."""
    return CellState(*(None if t is None else t.clone(memory_format=torch.contiguous_format) for t in state))
