"""κ, d⊥ and g against geometry worked out by hand."""

import math

import pytest
import torch

from baornn_torch.objective import combined_objective, evaluate, kappa_violation, rcm_geometry, tracking_sq

from .conftest import f64

# The tool runs from the flange (0, 0, 1) straight down to the tip (0, 0, 0): κ = 1 − z along it.
FLANGE, TIP = f64(0, 0, 1), f64(0, 0, 0)


@pytest.mark.parametrize(
    "rcm, kappa, d_perp",
    [
        ((0, 0, 0.5), 0.5, 0.0),  # the tool passes through the point, half inserted
        ((0.1, 0, 0.25), 0.75, 0.1),  # beside the tool, 10 cm off, foot three quarters along
        ((0.3, 0.4, 0.6), 0.4, 0.5),  # 3-4-5 offset: d⊥ = 0.5
        ((0, 0, 1.5), -0.5, 0.0),  # on the line but behind the flange: eq. 11 as printed would say +0.25
        ((0.3, 0.4, -1), 2.0, 0.5),  # beyond the tip
    ],
)
def test_rcm_geometry_by_hand(rcm, kappa, d_perp):
    geom = rcm_geometry(FLANGE, TIP, f64(*rcm))
    assert geom.kappa.item() == pytest.approx(kappa, abs=1e-12)
    assert math.sqrt(geom.d_perp_sq.item()) == pytest.approx(d_perp, abs=1e-12)


def test_d_perp_matches_eq7_pythagoras():
    gen = torch.Generator().manual_seed(0)
    flange, tip, rcm = (torch.randn(100, 3, generator=gen, dtype=torch.float64) for _ in range(3))
    v, w = rcm - flange, tip - flange
    eq7 = v.square().sum(-1) - ((v * w).sum(-1) / w.norm(dim=-1)).square()
    torch.testing.assert_close(rcm_geometry(flange, tip, rcm).d_perp_sq, eq7, atol=1e-10, rtol=1e-8)


def test_tracking_and_combined():
    assert tracking_sq(f64(1, 2, 2), f64(0, 0, 0)).item() == pytest.approx(9.0)
    assert combined_objective(f64(1.0), f64(0.5), 2.5).item() == pytest.approx(2.25)


def test_kappa_violation():
    torch.testing.assert_close(kappa_violation(f64(-0.5, 0.0, 0.3, 1.0, 1.25)), f64(0.5, 0.0, 0.0, 0.0, 0.25))


def test_evaluate_combines_terms_and_insertion_penalty():
    # tip 3 cm from x_r, RCM 4 cm beside the tool with κ = 0.5
    ev = evaluate(FLANGE, TIP, f64(0.03, 0, 0), f64(0.04, 0, 0.5), rcm_weight=2.0)
    assert ev.g.item() == pytest.approx(0.03**2 + 2.0 * 0.04**2)
    # RCM behind the flange (κ = −0.5) with w = 10 and L = 0.3: penalty 10·(0.3·0.5)²
    ev = evaluate(FLANGE, TIP, f64(0, 0, 0), f64(0, 0, 1.5), rcm_weight=0.0, insertion_weight=10.0, tool_length=0.3)
    assert ev.g.item() == pytest.approx(10 * (0.3 * 0.5) ** 2)
    # inside [0, 1] the penalty contributes exactly nothing
    inside = evaluate(FLANGE, TIP, f64(0, 0, 0), f64(0, 0, 0.5), rcm_weight=0.0, insertion_weight=10.0)
    assert inside.g.item() == 0.0
