"""The BAORNN cell: one iteration of Algorithm 1 as a batched ``nn.Module`` (the paper's Figure 3).

``forward(state, x_ref) -> (state, info)`` runs lines 5–11 of Algorithm 1 for B independent trials at
once. It does no I/O and no logging, and it never syncs with the host.
"""

from __future__ import annotations

import math
import warnings

import torch
from torch import nn

from .errors import ConfigError, NonFiniteError, ShapeError, require
from .kinematics import Kinematics
from .layers import IfGate, ObjectiveNeuron, Packing, Projection, RandomDirections, VirtualManipulator, kappa_admissible
from .state import CellState, StepInfo


def _as_tensor(value, like: torch.Tensor) -> torch.Tensor:
    return torch.as_tensor(value, dtype=like.dtype, device=like.device)


#: shaped antennae: the most a weak direction's antenna is lengthened against the stiffest's (100 ⇔ a
#: curvature ratio of 1e-4, the weakest task curvature measured along the benchmark's paths)
ANTENNA_CONDITION_CAP = 100.0


def _along(vectors: torch.Tensor, selected: torch.Tensor, velocity: torch.Tensor) -> torch.Tensor:
    """The part of ``velocity`` (B, m) in the span of the ``selected`` (B, m) eigenvectors (B, m, m)."""
    coordinates = (vectors.transpose(1, 2) @ velocity.unsqueeze(-1)).squeeze(-1) * selected
    return (vectors @ coordinates.unsqueeze(-1)).squeeze(-1)


def _antenna_shape(values: torch.Tensor, vectors: torch.Tensor, flat: torch.Tensor) -> torch.Tensor:
    """A = V diag(w) Vᵀ (B, m, m): w = sqrt(μ_max / |μ|) on curved directions (at most the cap), 1 on flat ones."""
    largest = values.abs().amax(-1, keepdim=True)
    weight = torch.sqrt(largest / values.abs().clamp_min(largest / ANTENNA_CONDITION_CAP**2))
    weight = torch.where(flat | (largest <= 0), torch.ones_like(weight), weight)
    return (vectors * weight.unsqueeze(-2)) @ vectors.transpose(1, 2)


def _shaped(directions: torch.Tensor, antennae: torch.Tensor | None) -> torch.Tensor:
    """Unit directions (..., B, m) through the antennae's shape A (B, m, m), normalised again."""
    if antennae is None:
        return directions
    shaped = torch.einsum("bij,...bj->...bi", antennae, directions)
    return shaped / torch.linalg.vector_norm(shaped, dim=-1, keepdim=True)


class BAORNNCell(nn.Module):
    """Beetle Antennae Olfactory RNN cell (eq. 17–24) for tracking under RCM constraints.

    Args:
        kinematics: the arm and tool (:class:`~baornn_torch.kinematics.Kinematics`).
        rcm_point: P_rcm, (3,) for all trials or (B, 3) per trial [m].
        rcm_weight: Λ ≥ 0 of eq. 14, a scalar or (B,) per trial.
        antenna_gain: c_λ in λ_k = c_λ·sqrt(g_k) (paper: 1).
        step_gain: c_δ in δ_k = c_δ·λ_k (paper: 1). With c_δ = 1 the step of eq. 21 lands exactly on
            the better projected antenna, so its FK is already known: no third FK pass is run.
        pairs: antenna pairs per iteration (paper: 1), all evaluated in one FK batch.
        adaptive_step: adapt a per-trial scale s_k of λ_k = c_λ s_k sqrt(g_k) by success and failure
            (× ``step_expand`` after an accepted step, × ``step_shrink`` after a rejected one, kept in
            [``scale_min``, ``scale_max``]). Off (the paper): s_k = 1. It lets the beetle shorten its
            antennae in a narrow valley (a large Λ, a joint at its limit) where sqrt(g) is far too long.
        insertion_weight: w of the insertion penalty w·(L·dist(κ, [0, 1]))², used only while a trial's
            tool is not yet through the incision (see :class:`~baornn_torch.layers.Projection`).
        kappa_mode: ``"strict"`` (the paper's eq. 19 once the tool is through the incision) or
            ``"penalty"`` (the κ condition is only the insertion penalty, never a hard fallback; the
            settling phase uses it, since the hard boundary κ = 1 can trap the tip at the incision).
        predictive: BAORNN+'s predictive virtual robot. At each new control step the unrolled network
            offers :meth:`predict` the last step's joint motion, extrapolated.
        self_motion_filter: the predictive robot extrapolates only the task-relevant part of that
            motion: the part along g's flat directions (the arm's self-motion, which moves neither the
            tip nor the tool's line) is dropped. The flat directions come from a curvature probe of g
            by virtual robots (:meth:`self_motion`), not from a Jacobian. Without it, search noise along
            the self-motion enters the extrapolated velocity and is carried on forever: the arm drifts
            along its self-motion, into joint limits and near-singular postures.
        shaped_antennae: draw the antennae's directions from the curvature of g, probed once per
            control step (:meth:`begin_control_step`): b = A z / |A z|, z ~ N(0, I), with A = H^(-1/2)
            on g's curved directions (normalised to 1 along the stiffest, capped at
            ``ANTENNA_CONDITION_CAP``) and 1 along the flat ones. g's narrow valleys (Λ, near-singular
            postures, where the weakest task direction is ~1e-4 as curved as the stiffest) then look
            round to the beetle, as a covariance-adapting evolution strategy makes them; the random
            search, λ = c_λ s_k √g, the projection and the if-gate are unchanged.
        keep_out: a :class:`~baornn_torch.keepout.KeepOut` whose penalty on the arm's links joins g.
        seed: seed of the direction generator; the same seed gives bit-identical runs.
        rng: the direction stream, ``"generator"`` (a ``torch.Generator``) or ``"counter"`` (a
            counter-based hash in tensor ops that a compiled step or tick draws inside its graph;
            see :class:`~baornn_torch.layers.RandomDirections`).
        limit_avoidance: τ ∈ [0, 1) (with ``pairs`` > 1; 0 = off, the paper's choice of the best step):
            among the pairs' steps that improve g by at least (1 − τ) of the best improvement, offer
            the gate the one least deep in the joints' outer bands. It is a tie-breaker, not a term
            of g, so λ = c_λ s √g and Theorem 1 are untouched; see :meth:`_away_from_limits`.
        limit_band: where a joint's outer band starts, as a fraction of its half-range from the centre.
    """

    def __init__(
        self,
        kinematics: Kinematics,
        rcm_point,
        rcm_weight=0.0,
        antenna_gain: float = 1.0,
        step_gain: float = 1.0,
        pairs: int = 1,
        adaptive_step: bool = False,
        step_expand: float = 1.5,
        step_shrink: float = 0.85,
        scale_min: float = 1e-6,
        scale_max: float = 4.0,
        insertion_weight: float = 10.0,
        kappa_mode: str = "strict",
        predictive: bool = False,
        self_motion_filter: bool = False,
        shaped_antennae: bool = False,
        keep_out: nn.Module | None = None,
        seed: int = 0,
        rng: str = "generator",
        limit_avoidance: float = 0.0,
        limit_band: float = 0.85,
    ) -> None:
        super().__init__()
        like = kinematics.lower
        rcm_point = _as_tensor(rcm_point, like)
        rcm_weight = _as_tensor(rcm_weight, like)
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
        for name, value in (("antenna_gain", antenna_gain), ("step_gain", step_gain)):
            require(math.isfinite(value) and value > 0, ConfigError, f"{name} must be finite and > 0, got {value!r}")
        require(
            step_expand >= 1.0 and 0.0 < step_shrink <= 1.0 and 0.0 < scale_min <= 1.0 <= scale_max,
            ConfigError,
            "adaptive step needs step_expand >= 1, 0 < step_shrink <= 1 and 0 < scale_min <= 1 <= scale_max, got "
            f"{step_expand!r}, {step_shrink!r}, [{scale_min!r}, {scale_max!r}]",
        )
        require(int(pairs) == pairs and pairs >= 1, ConfigError, f"pairs must be an integer >= 1, got {pairs!r}")
        require(math.isfinite(limit_avoidance) and 0.0 <= limit_avoidance < 1.0, ConfigError,
                f"limit_avoidance (τ) must be in [0, 1), got {limit_avoidance!r}")
        require(math.isfinite(limit_band) and 0.0 < limit_band < 1.0, ConfigError, f"limit_band must be in (0, 1), got {limit_band!r}")
        self.limit_avoidance, self.limit_band = float(limit_avoidance), float(limit_band)
        require(
            math.isfinite(insertion_weight) and insertion_weight >= 0,
            ConfigError,
            f"insertion_weight must be finite and >= 0, got {insertion_weight!r}",
        )
        require(kappa_mode in ("strict", "penalty"), ConfigError, f"kappa_mode must be 'strict' or 'penalty', got {kappa_mode!r}")
        self.kappa_mode = kappa_mode
        self.predictive = bool(predictive)
        require(not self_motion_filter or predictive, ConfigError,
                "self_motion_filter=True needs predictive=True (it filters the predictive robot's extrapolated motion)")
        self.self_motion_filter = bool(self_motion_filter)
        self.shaped_antennae = bool(shaped_antennae)
        self.kinematics = kinematics
        self.antenna_gain = float(antenna_gain)
        self.step_gain = float(step_gain)
        self.pairs = int(pairs)
        self.adaptive_step = bool(adaptive_step)
        self.step_expand, self.step_shrink = float(step_expand), float(step_shrink)
        self.scale_min, self.scale_max = float(scale_min), float(scale_max)
        # Figure 3's blocks.
        self.packing = Packing(kinematics.n_joints)
        self.directions = RandomDirections(kinematics.n_joints, seed, rng)
        self.projection = Projection(kinematics, self.packing)
        self.virtual_robots = VirtualManipulator(kinematics, keep_out)
        self.objective = ObjectiveNeuron(rcm_point, rcm_weight, insertion_weight, kinematics.tool_length)
        self.if_gate = IfGate(self.packing)
        # the curvature probe's directions: e_i and (e_i + e_j)/√2 (i < j), which fix a symmetric H exactly
        m = kinematics.n_joints
        eye = torch.eye(m, dtype=like.dtype, device=like.device)
        upper_i, upper_j = torch.triu_indices(m, m, 1, device=like.device)
        self.register_buffer("_probe_directions", torch.cat([eye, (eye[upper_i] + eye[upper_j]) / math.sqrt(2)]), persistent=False)
        self.register_buffer("_probe_pairs", torch.stack([upper_i, upper_j]), persistent=False)
        self._compiled_step = None
        self._compiled_ok = False  # the compiled step has run once (later failures are real errors)
        self._compiled_tick: dict | None = None

    @classmethod
    def for_settling(
        cls, kinematics: Kinematics, rcm_point, rcm_weight: float = 2.5, pairs: int = 8, seed: int = 1, keep_out=None
    ) -> BAORNNCell:
        """The insertion cell: BAORNN with 8 antenna pairs, an adaptive step and κ as a penalty.

        Settling is not the experiment: it only has to find a valid start (tip at x_r(0), tool through
        the incision) quickly and reliably, from any home pose, whatever Λ the experiment then uses.
        """
        return cls(
            kinematics, rcm_point, rcm_weight=rcm_weight, pairs=pairs, adaptive_step=True, kappa_mode="penalty",
            keep_out=keep_out, seed=seed,
        )

    @property
    def rcm_point(self) -> torch.Tensor:
        return self.objective.rcm_point

    @property
    def rcm_weight(self) -> torch.Tensor:
        return self.objective.rcm_weight

    @property
    def uses_step_shortcut(self) -> bool:
        """True when δ = λ, so the step is the better antenna and needs no FK pass of its own."""
        return self.step_gain == 1.0

    def initial_state(self, theta: torch.Tensor, x_ref: torch.Tensor) -> CellState:
        """The state at θ_0 (B, m), with g_0 evaluated against ``x_ref`` (B, 3) or (3,).

        Entry point: checks that θ_0 and x_ref are finite (forward, the hot path, does not sync to check).
        """
        self.kinematics.check_joints(theta)
        if not bool(torch.isfinite(theta).all()) or not bool(torch.isfinite(x_ref).all()):
            raise NonFiniteError("initial joints and reference must be finite (got NaN or infinity)")
        self._check_reference(x_ref, theta.shape[0])
        flange, tip, penalty = (t[0] for t in self.virtual_robots(theta.unsqueeze(0)))
        g = self.objective(flange, tip, x_ref).g + penalty
        return CellState(theta=theta, g=g, tip=tip, flange=flange, scale=torch.ones_like(g), penalty=penalty)

    def _check_reference(self, x_ref: torch.Tensor, batch: int) -> None:
        # Plain ifs: the messages are only built when something is wrong (this runs every iteration).
        like = self.kinematics.lower
        if not isinstance(x_ref, torch.Tensor) or x_ref.shape not in ((3,), (batch, 3)):
            shape = tuple(x_ref.shape) if isinstance(x_ref, torch.Tensor) else type(x_ref).__name__
            raise ShapeError(f"x_ref must have shape (3,) or ({batch}, 3), got {shape}")
        if x_ref.dtype != like.dtype or x_ref.device != like.device:
            raise ShapeError(f"x_ref is {x_ref.dtype} on {x_ref.device}, the cell is {like.dtype} on {like.device}")
        rcm = self.rcm_point
        if rcm.dim() == 2 and rcm.shape[0] != batch:
            raise ShapeError(f"rcm_point has shape {tuple(rcm.shape)}, which does not fit a batch of {batch} trials")

    def check_state(self, state: CellState) -> None:
        self.kinematics.check_joints(state.theta)
        batch = state.theta.shape[0]
        for name in ("g", "scale", "penalty", "tip", "flange"):
            value = getattr(state, name)
            shape = (batch, 3) if name in ("tip", "flange") else (batch,)
            if value.shape != shape:
                raise ShapeError(f"state.{name} must have shape {shape}, got {tuple(value.shape)}")
        square = (batch,) + 2 * tuple(state.theta.shape[1:])
        if state.antennae is not None and state.antennae.shape != square:
            raise ShapeError(f"state.antennae must have shape {square} or be None, got {tuple(state.antennae.shape)}")

    def forward(
        self,
        state: CellState,
        x_ref: torch.Tensor,
        directions: torch.Tensor | None = None,
        bounds: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> tuple[CellState, StepInfo]:
        """One BAORNN iteration for B trials.

        Args:
            state: θ_k (B, m), g_k (B,), tip and flange (B, 3), step scale (B,).
            x_ref: reference x_r(t), (B, 3) or (3,).
            directions: unit directions b (P, B, m), used as given; by default drawn from the cell's
                seeded stream (and shaped by ``state.antennae`` when it is set).
            bounds: optional per-trial joint box (lower, upper), each (B, m), inside the limits: the
                projection then clamps to it (joint velocity limits over one control step).
        Returns:
            The state after the if-gate and a :class:`StepInfo` of (B,) tensors.
        """
        self.check_state(state)
        self._check_reference(x_ref, state.theta.shape[0])
        if directions is None:
            if not self.directions.in_graph:  # a torch.Generator cannot enter a compiled graph
                directions = _shaped(self.directions(self.pairs, state.theta.shape[0], state.theta.dtype), state.antennae)
        elif directions.shape != (self.pairs,) + tuple(state.theta.shape):
            raise ShapeError(f"directions must have shape {(self.pairs,) + tuple(state.theta.shape)}, got {tuple(directions.shape)}")
        if self._compiled_step is not None:
            if self._compiled_ok:
                return self._compiled_step(state, x_ref, directions, bounds)
            try:  # torch.compile compiles at the first call: a failure there falls back to eager, loudly
                counter = self.directions.get_state() if self.directions.in_graph else None
                result = self._compiled_step(state, x_ref, directions, bounds)
            except Exception as exc:
                warnings.warn(f"torch.compile of the BAORNN step failed ({type(exc).__name__}: {str(exc)[:200]}); running eager", stacklevel=2)
                self._compiled_step = None
                if counter is not None:  # the failed attempt may have advanced the stream
                    self.directions.set_state(counter)
            else:
                self._compiled_ok = True
                return result
        return self._iteration(state, x_ref, directions, bounds)

    def _iteration(self, state, x_ref, directions, bounds):
        """Draw (if ``directions`` is None) and step: what :meth:`compile` compiles."""
        if directions is None:
            directions = _shaped(self.directions(self.pairs, state.theta.shape[0], state.theta.dtype), state.antennae)
        return self.step(state, x_ref, directions, bounds)

    def tick(
        self, state: CellState, x_ref: torch.Tensor, iterations: int, bounds=None, velocity: torch.Tensor | None = None
    ) -> tuple[CellState, torch.Tensor]:
        """One real-time control tick: the per-step layer (:meth:`begin_control_step`, given the last
        tick's joint motion ``velocity`` (B, m) or None) and ``iterations`` cell iterations against
        ``x_ref``, as one call. Without BAORNN+'s per-step switches the first part does nothing.

        With a ``torch.Generator`` the directions of all iterations are drawn at once, (K, P, B, m), so
        the random stream differs from K separate :meth:`forward` calls (each is reproducible under its
        seed); the counter stream draws per iteration, inside the tick's graph, and gives the same
        directions as K :meth:`forward` calls. After :meth:`compile_tick` the whole tick (curvature
        probe and prediction included) runs compiled.
        Returns the state and the number of accepted iterations per trial (B,).
        """
        self.check_state(state)
        self._check_reference(x_ref, state.theta.shape[0])
        if velocity is not None:
            self._check_velocity(velocity, state, finite=self.predictive)
        batch = state.theta.shape[0]
        directions = None
        if not self.directions.in_graph:
            directions = self.directions(iterations * self.pairs, batch, state.theta.dtype).reshape(iterations, self.pairs, batch, -1)
        compiled = self._compiled_tick or {}
        state, _ = compiled.get("begin", self._begin_control_step)(state, x_ref, velocity, bounds)
        return compiled.get(iterations, self._tick_body)(state, x_ref, directions, bounds, iterations)

    def _tick_body(self, state, x_ref, directions, bounds, iterations: int):
        accepted = torch.zeros(state.theta.shape[0], dtype=torch.long, device=state.theta.device)
        for k in range(iterations):
            # drawn before the tick, shaped by the antennae the per-step layer has just set
            drawn = None if directions is None else _shaped(directions[k], state.antennae)
            state, info = self._iteration(state, x_ref, drawn, bounds)
            accepted = accepted + info.accepted.long()
        return state, accepted

    def compile_tick(self, iterations: int, **options) -> BAORNNCell:
        """Compile :meth:`tick` for ``iterations``: the K unrolled iterations as one graph and, with
        BAORNN+'s per-step switches on, the per-step layer as another (fullgraph both; one graph for
        both takes inductor many minutes to build, two take seconds)."""
        options.setdefault("fullgraph", True)
        if self._compiled_tick is None:
            self._compiled_tick = {}
        self._compiled_tick[int(iterations)] = torch.compile(self._tick_body, **options)
        if self.shaped_antennae or self.predictive:
            self._compiled_tick.setdefault("begin", torch.compile(self._begin_control_step, **options))
        return self

    def predict(
        self, state: CellState, x_ref: torch.Tensor, velocity: torch.Tensor, bounds=None
    ) -> tuple[CellState, torch.Tensor]:
        """The predictive virtual robot (BAORNN+): try θ_k + velocity against a new reference.

        ``velocity`` (B, m) is the joint motion of the last control step; the candidate goes through the
        same projection, virtual robot, objective neuron and if-gate as an antenna, so Theorem 1 and
        the limits hold. Returns the state and which trials took the prediction (B,).
        """
        self._check_velocity(velocity, state)
        return self._predict(state, x_ref, velocity, bounds)

    def _predict(self, state, x_ref, velocity, bounds):
        row_k, strict = self._current_row(state, x_ref)
        guess = self.projection.clamp((state.theta + velocity).unsqueeze(0), bounds)
        row, accepted = self.if_gate(self._project(guess, x_ref, row_k, strict)[0], row_k)
        return self._unpack(row, state.scale, state.antennae), accepted

    def begin_control_step(
        self, state: CellState, x_ref: torch.Tensor, velocity: torch.Tensor | None = None, bounds=None
    ) -> tuple[CellState, torch.Tensor | None]:
        """What the unrolled network runs once per control step, before its K iterations.

        With ``shaped_antennae`` or ``self_motion_filter`` on, one curvature probe of g at θ_k
        (:meth:`curvature`); with shaped antennae, the state's ``antennae`` are set from it; then, with
        ``predictive`` on and a ``velocity`` (B, m) (the last step's joint motion; None at the first
        step), the predictive robot, offered only the task-relevant part of the motion when the
        self-motion filter is on. Returns the state and which trials took the prediction (None if
        no prediction was offered).
        """
        if velocity is not None:
            self._check_velocity(velocity, state, finite=self.predictive)
        return self._begin_control_step(state, x_ref, velocity, bounds)

    def _begin_control_step(self, state, x_ref, velocity, bounds):
        predict = self.predictive and velocity is not None
        if self.shaped_antennae or (predict and self.self_motion_filter):
            values, vectors, flat = self._curvature_eigen(state)
            if self.shaped_antennae:
                state = state._replace(antennae=_antenna_shape(values, vectors, flat))
            if predict and self.self_motion_filter:
                velocity = velocity - _along(vectors, flat, velocity)
        if not predict:
            return state, None
        return self._predict(state, x_ref, velocity, bounds)

    @staticmethod
    def _check_velocity(velocity: torch.Tensor, state: CellState, finite: bool = True) -> None:
        """Shape always; finiteness (a host sync) only where a prediction will read the velocity."""
        if not isinstance(velocity, torch.Tensor) or velocity.shape != state.theta.shape:
            got = tuple(velocity.shape) if isinstance(velocity, torch.Tensor) else type(velocity).__name__
            raise ShapeError(f"velocity must be a tensor of shape {tuple(state.theta.shape)} (the joint batch's), got {got}")
        if finite and not bool(torch.isfinite(velocity).all()):
            raise NonFiniteError("velocity must be finite (the last control step's joint motion), got NaN or infinite values")

    def curvature(self, state: CellState) -> torch.Tensor:
        """H (B, m, m), the curvature of g at θ_k, from central second differences of g alone.

        The reference is the state's own tip, so the tracking residual is zero and H is g's Gauss–Newton
        curvature 2 Jᵀ W J (plus the small RCM residual's own curvature where d⊥ ≠ 0): its flat
        directions are those that move neither the tip nor (with Λ > 0) the tool's line past P_rcm. Virtual robots at θ_k ± ρ u for the m(m+1)/2 probe
        directions u ∈ {e_i, (e_i + e_j)/√2} give uᵀ H u to O(ρ²), which fixes H; ρ = ε^(1/4) (1.2e-4 rad
        in float64), the step that balances truncation against rounding. As in model-based
        derivative-free optimisation (Powell's UOBYQA), only values of g are used: no derivative of
        the kinematics. The probes are virtual: they are not clamped to the limits and never executed.
        """
        theta = state.theta
        batch, m = theta.shape
        rho = torch.finfo(theta.dtype).eps ** 0.25
        u = self._probe_directions  # (n, m)
        n = u.shape[0]
        probes = torch.cat([theta + rho * u[:, None], theta - rho * u[:, None]])  # (2n, B, m)
        flange, tip, penalty = self.virtual_robots(probes)
        g = self.objective(flange, tip, state.tip).g + penalty  # (2n, B)
        g_k = self.objective(state.flange, state.tip, state.tip).g + state.penalty
        along = ((g[:n] + g[n:] - 2 * g_k) / rho**2).T  # (B, n): uᵀ H u
        diagonal = along[:, :m]
        i, j = self._probe_pairs
        off = along[:, m:] - (diagonal[:, i] + diagonal[:, j]) / 2  # (e_i + e_j)ᵀH(e_i + e_j)/2 = (H_ii + H_jj)/2 + H_ij
        curvature = torch.diag_embed(diagonal)
        curvature[:, i, j] = off
        curvature[:, j, i] = off
        return curvature

    def _curvature_eigen(self, state: CellState):
        """Eigenvalues (B, m), eigenvectors (B, m, m) of :meth:`curvature`, and which are flat (B, m).

        Flat: an eigenvalue below ``max(1e-6, 100 √ε)`` of the largest in size, far below any task
        direction's short of a singularity (for the iiwa along the benchmark's paths the weakest task
        curvature is about 1e-4 of the largest, the self-motion's about 1e-12). In float32 the
        threshold is 3.5e-2, so weak task directions may count as flat too.
        """
        values, vectors = torch.linalg.eigh(self.curvature(state))
        largest = values.abs().amax(-1, keepdim=True)
        threshold = max(1e-6, 100 * torch.finfo(values.dtype).eps ** 0.5)
        return values, vectors, (values.abs() <= threshold * largest) & (largest > 0)

    def self_motion(self, state: CellState, velocity: torch.Tensor) -> torch.Tensor:
        """The part of ``velocity`` (B, m) along g's flat directions at θ_k: the arm's self-motion."""
        _, vectors, flat = self._curvature_eigen(state)
        return _along(vectors, flat, velocity)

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

    def _away_from_limits(self, steps: torch.Tensor, best: torch.Tensor, g_k: torch.Tensor) -> torch.Tensor:
        """Index (1, B) of the pairs' step (P, B, D) to offer the gate, steering clear of joint limits.

        Among the steps that improve g by at least (1 − τ) of the best improvement (τ =
        ``limit_avoidance``), the one least deep in the joints' outer bands: the part of each joint's
        range beyond ``limit_band`` of its half-range from the centre. Where no candidate is in a band
        (far from every limit) this is the best step, as without it.
        """
        pk = self.packing
        g = steps[..., pk.g]  # (P, B)
        g_best = g.gather(0, best)  # (1, B)
        eligible = (g <= g_best + self.limit_avoidance * (g_k - g_best)) & (g < g_k)
        kin = self.kinematics
        centre, half = (kin.upper + kin.lower) / 2, (kin.upper - kin.lower) / 2
        depth = (((steps[..., : pk.m] - centre).abs() / half - self.limit_band).clamp_min(0.0)).square().sum(-1)
        depth = depth + (g - g_best) / (g_k - g_best).clamp_min(torch.finfo(g.dtype).tiny) * 1e-12  # ties: better g
        score = torch.where(eligible, depth, torch.full_like(depth, math.inf))
        return torch.where(eligible.any(0, keepdim=True), torch.argmin(score, dim=0, keepdim=True), best)

    def _unpack(self, row: torch.Tensor, scale: torch.Tensor, antennae: torch.Tensor | None) -> CellState:
        pk = self.packing
        return CellState(theta=row[:, : pk.m], g=row[:, pk.g], tip=row[:, pk.tip], flange=row[:, pk.flange], scale=scale,
                         penalty=row[:, pk.penalty], antennae=antennae)

    def compile(self, **options) -> BAORNNCell:
        """Run the iteration through ``torch.compile(fullgraph=True)`` from now on.

        With ``rng="counter"`` the random draw is part of the compiled graph; a ``torch.Generator``'s
        draws stay eager, between graphs.

        Every cell shares the ``_iteration`` code object, so Dynamo's recompile limit (8) is shared too: a process
        that compiles many differently shaped cells should call ``torch._dynamo.reset()`` in between.

        Raises:
            ConfigError: torch.compile is unavailable or fails on this machine (the message says why);
                the cell stays eager.
        """
        options.setdefault("fullgraph", True)
        try:
            self._compiled_ok = False
            self._compiled_step = torch.compile(self._iteration, **options)
        except Exception as exc:  # pragma: no cover - depends on the platform
            self._compiled_step = None
            raise ConfigError(f"torch.compile is unavailable here ({type(exc).__name__}: {exc}); use the eager cell") from None
        return self

    def step(self, state: CellState, x_ref: torch.Tensor, b: torch.Tensor, bounds=None) -> tuple[CellState, StepInfo]:
        """The deterministic part of one iteration, given the directions b (P, B, m): lines 6–11 of Algorithm 1."""
        pk = self.packing
        theta_k = state.theta
        batch = theta_k.shape[0]
        row_k, strict = self._current_row(state, x_ref)
        g_k = row_k[:, pk.g]

        # Antennae (eq. 17): θ ± λ b with λ_k = c_λ s_k sqrt(g_k); clamp, one FK pass, objective, κ check.
        lam = (self.antenna_gain * state.scale) * torch.sqrt(g_k)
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
            moved = self.projection.clamp(theta_k - (self.step_gain * lam)[:, None] * sign * b, bounds)  # (P, B, m)
            steps = self._project(moved, x_ref, row_k, strict)

        if self.pairs == 1:
            step, pair_left, pair_right = steps[0], g_left[0], g_right[0]
        else:  # the gate sees the best of the pairs' steps
            best = torch.argmin(steps[..., pk.g], dim=0, keepdim=True)  # (1, B)
            if self.limit_avoidance > 0:
                best = self._away_from_limits(steps, best, g_k)
            step = steps.gather(0, best.unsqueeze(-1).expand(1, batch, pk.width))[0]
            pair_left, pair_right = g_left.gather(0, best)[0], g_right.gather(0, best)[0]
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
        scale = state.scale
        if self.adaptive_step:
            scale = (scale * torch.where(accepted, self.step_expand, self.step_shrink)).clamp(self.scale_min, self.scale_max)
        return self._unpack(row, scale, state.antennae), info
