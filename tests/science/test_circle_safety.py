"""What the friction-circle claim on `curve-circle` counts on (docs/results.md, "Curved
paths"): the limit keeps the wheels inside safety x mu_nominal, so no wheel slips on a
floor whose grip is above that, and the limit needs safety < 1 to hold on a floor exactly
at mu_nominal. In-process runs of the 15 s scenario on a uniform floor, identical tyres."""
from __future__ import annotations

import pytest

from platoon_sim.coordinator.inprocess import run_inprocess
from platoon_sim.coordinator.scenarios import load_scenario

EXACT = ["surface.variation=0", "surface.wheel_grip_spread=0"]


def _slip(*sets: str) -> float:
    res = run_inprocess(load_scenario("curve-circle", EXACT + list(sets)), trace=False)
    return sum(r.slip_time for r in res.summary.robots.values())


def test_curve_circle_keeps_a_margin_below_the_circle():
    safety = load_scenario("curve-circle").limiter.safety
    assert safety < 1.0
    assert _slip() == 0.0  # a floor exactly at mu_nominal
    assert _slip("limiter.safety=1.0") > 0.5  # on the circle itself the wheels micro-slip


@pytest.mark.parametrize("mu, slips", [(0.234, False), (0.225, True)])
def test_no_slip_holds_down_to_safety_times_the_nominal_grip(mu, slips):
    """0.97 x 0.24 = 0.2328: a floor above it keeps every wheel rolling, one below does not."""
    assert (_slip(f"surface.mu_s={mu}", f"surface.mu_k={mu}") > 0.0) is slips
