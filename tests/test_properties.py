"""Guarantees of the cell, property-tested with hypothesis over states, references, Λ, seeds, dtypes."""

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from baornn_torch.kinematics import build_kinematics
from baornn_torch.presets import compose

from .conftest import RCM_POINT, READY

KIN = {
    torch.float64: build_kinematics("urdf/iiwa14.urdf", backend="fused", dtype=torch.float64),
    torch.float32: build_kinematics("urdf/iiwa14.urdf", backend="fused", dtype=torch.float32),
}
PROPERTY = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])

cases = st.fixed_dictionaries(
    {
        "dtype": st.sampled_from([torch.float64, torch.float32]),
        "seed": st.integers(0, 2**31 - 1),
        "rcm_weight": st.floats(0.0, 5.0),
        "pairs": st.integers(1, 4),
        "step_gain": st.sampled_from([1.0, 0.5, 1.5]),
        "adaptive": st.booleans(),
        "shaped": st.booleans(),  # antennae shaped by g's probed curvature (BAORNN+)
        "spread": st.floats(0.0, 0.6),  # how far the start pose is from the ready pose [rad]
        "target": st.tuples(st.floats(-0.08, 0.08), st.floats(-0.08, 0.08), st.floats(-0.2, 0.0)),
    }
)


def setup(case, batch=6):
    kin = KIN[case["dtype"]]
    gen = torch.Generator().manual_seed(case["seed"])
    theta = torch.tensor(READY, dtype=case["dtype"]) + case["spread"] * torch.randn(batch, 7, generator=gen).to(case["dtype"])
    theta = kin.clamp(theta)
    rcm = torch.tensor(RCM_POINT, dtype=case["dtype"])
    x_ref = rcm + torch.tensor(case["target"], dtype=case["dtype"])
    cell = compose(
        kin,
        rcm,
        rcm_weight=case["rcm_weight"],
        pairs=case["pairs"],
        step_gain=case["step_gain"],
        adaptive_step=case["adaptive"],
        shaped_antennae=case["shaped"],
        seed=case["seed"],
    )
    return kin, cell, theta, x_ref


def start(cell, theta, x_ref):
    """θ_0's state, with its antennae shaped when the cell's switch is on (once, as a control step would)."""
    return cell.begin_control_step(cell.initial_state(theta, x_ref), x_ref)[0]


@pytest.mark.slow
@PROPERTY
@given(cases)
def test_invariants_hold_along_any_run(case):
    kin, cell, theta, x_ref = setup(case)
    state = start(cell, theta, x_ref)
    assert (state.antennae is not None) == case["shaped"]
    # the spread start poses put the tool inside or outside the incision (κ on either side of [0, 1])
    kappa0 = cell.objective(state.flange, state.tip, x_ref).kappa
    started_inside = (kappa0 >= 0) & (kappa0 <= 1)
    for _ in range(25):
        new, info = cell(state, x_ref)
        assert kin.within_limits(new.theta).all()  # joint limits, always
        for t in new:
            assert t is None or torch.isfinite(t).all()  # finite outputs
        assert (new.g <= state.g).all()  # Theorem 1 for a fixed reference
        # once through the incision, every accepted state keeps κ in [0, 1]
        inside = (info.kappa >= 0) & (info.kappa <= 1)
        assert inside[started_inside].all()
        started_inside = started_inside | inside
        state = new


@pytest.mark.slow
@PROPERTY
@given(cases)
def test_same_seed_same_result(case):
    results = []
    for _ in range(2):
        _, cell, theta, x_ref = setup(case)
        state = start(cell, theta, x_ref)
        for _ in range(10):
            state, _ = cell(state, x_ref)
        results.append(state)
    for a, b in zip(*results, strict=True):
        assert (a is None and b is None) or torch.equal(a, b)
