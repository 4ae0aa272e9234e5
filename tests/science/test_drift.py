"""Why a slipping robot drifts sideways (docs/results.md, "The paper's drift"): only an
asymmetry between its two tyres (or the floor under them) turns slip into heading, and the
drift follows the sign of the grip difference."""
from __future__ import annotations

import numpy as np
import pytest

from platoon_sim.coordinator.inprocess import run_inprocess
from platoon_sim.coordinator.scenarios import load_scenario


def test_symmetric_tyres_on_a_uniform_floor_slip_straight():
    sc = load_scenario("paper-single-unlimited", ["surface.wheel_grip_spread=0", "surface.variation=0"])
    res = run_inprocess(sc)
    assert res.trace["slipping"].any()  # it slides, 0.13 N m against a 0.092 N m limit
    x, y, phi = res.trace["truth_pose"][-1, 0]
    assert x > 2.0
    assert abs(y) < 1e-9 and abs(phi) < 1e-9  # by symmetry: no yaw, no drift


@pytest.mark.parametrize("seed", [1, 3, 4])  # seeds whose two tyres differ by more than 1 %
def test_drift_follows_the_grip_difference(seed):
    """The wheel that grips better pushes harder while both slide: a better right tyre
    turns the robot left (y > 0 going +x). With the limit the same robot does not slide and
    does not drift."""
    sets = ["surface.wheel_grip_spread=0.3", "surface.variation=0"]
    res = run_inprocess(load_scenario("paper-single-unlimited", sets, seed=seed))
    g_r, g_l = res.world._grip[0]
    y = res.trace["truth_pose"][-1, 0, 1]
    assert abs(g_r - g_l) > 0.01
    assert np.sign(y) == np.sign(g_r - g_l) and abs(y) > 0.005
    limited = run_inprocess(load_scenario("paper-single", sets, seed=seed))
    assert not limited.trace["slipping"].any()
    assert abs(limited.trace["truth_pose"][-1, 0, 1]) < 1e-9


def test_drift_fit_of_the_docs_on_a_subset():
    """docs/make_drift.py on 4 of its runs (no texture): a robot that slides 0.37 s or more
    drifts 1.4 to 1.8 m x its tyres' grip difference (docs/results.md), Δg = 0 none."""
    from tests.helpers.docs_scripts import docs_script

    md = docs_script("make_drift")
    md.SPREADS, md.SEEDS = (0.0, 0.3), (1, 2)
    dg, slide, y = md.robots(texture=False).T
    assert np.abs(y[dg == 0]).max() < 1e-9 and (dg == 0).sum() == 6
    sliding = (slide >= 0.37) & (np.abs(dg) > 0.03)
    assert sliding.sum() >= 4
    assert np.all((y[sliding] / dg[sliding] > 1.4) & (y[sliding] / dg[sliding] < 1.8)), y[sliding] / dg[sliding]
