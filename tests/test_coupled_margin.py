"""The margin of the aircraft's loop with couplings between its axes (cosim.stability.coupled), against
independent truth.

* No coupling: the three-axis frequency-domain pencil must give the per-axis margins of
  cosim.stability.margin.loop_margin, a state-space construction (the frequency-dependent pencil of each axis's
  local model z = (q, p, lag states)).
* A symmetric coupling proportional to the axes' own response, G = g [[1, eps], [eps, 1]] on two axes with the
  same lag g: its eigenvectors are constant, so the coupled loop splits exactly into two single-axis loops with
  the gains (1 + eps) g and (1 - eps) g, whose margins loop_margin gives; with eps > 1 one of them has a negative
  gain and is unstable without any delay, which the zero-delay check must see.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from cosim.network.topology import parse_topology
from cosim.pointmass import Coupling
from cosim.stability import LoopDescription, loop_margin
from cosim.stability.coupled import coupled_margin
from cosim.stability.loop import AxisLag

LEAD_S = 0.1


def _sopdt(gain: float, dead_time_s: float, w: float, zeta: float) -> AxisLag:
    return AxisLag(np.array([[0.0, 1.0], [-w * w, -2 * zeta * w]]), np.array([0.0, w * w]), np.array([gain, 0.0]),
                   dead_time_s, "sopdt")


LAGS = {"along": _sopdt(1.0, 0.03, 8.0, 0.8), "cross": _sopdt(1.0, 0.0, 12.0, 0.8),
        "vertical": _sopdt(1.0, 0.03, 8.0, 0.8)}  # along and vertical alike: the symmetric case below


def _per_axis(top, alpha: float, gamma: float, lags: dict):
    return loop_margin(LoopDescription(top, alpha, gamma, lags=lags, lead_s=LEAD_S))


@pytest.mark.parametrize("spec, alpha, gamma", [("complete:3", 0.2, 0.3), ("star:5", 0.6, 0.8),
                                                ("paper", 0.3, 0.4), ("path:4", 0.2, 0.5)])
def test_without_couplings_it_is_the_per_axis_margin(spec, alpha, gamma):
    top = parse_topology(spec)
    lags = {**LAGS, "vertical": _sopdt(1.05, 0.04, 9.0, 0.9)}
    truth = _per_axis(top, alpha, gamma, lags)
    ours = coupled_margin(top, alpha, gamma, lags, (), LEAD_S, truth.value_s)
    assert 0.0 < truth.value_s < math.inf
    assert ours.value_s == pytest.approx(truth.value_s, rel=1e-6)


@pytest.mark.parametrize("eps", [0.05, 0.2, -0.3])
def test_a_symmetric_coupling_splits_into_loops_of_scaled_gain(eps):
    """G = g [[1, eps], [eps, 1]] (along and vertical): the margin is the least of the loops with gains
    (1 + eps) g and (1 - eps) g and of the cross-track loop."""
    top = parse_topology("complete:3")
    alpha, gamma = 0.2, 0.3
    g = LAGS["along"]
    scaled = replace(g, c=eps * g.c)
    couplings = (Coupling("along", "vertical", scaled), Coupling("vertical", "along", scaled))
    truth = min(_per_axis(top, alpha, gamma, {**LAGS, "along": replace(g, c=(1 + sign * eps) * g.c)}).value_s
                for sign in (1, -1))
    ours = coupled_margin(top, alpha, gamma, LAGS, couplings, LEAD_S, _per_axis(top, alpha, gamma, LAGS).value_s)
    assert ours.value_s == pytest.approx(truth, rel=1e-6)


def test_a_coupling_that_reverses_an_axis_is_unstable_without_delay():
    """eps = 1.5: the loop of gain (1 - eps) g = -0.5 g pushes away from the formation at any delay."""
    top = parse_topology("complete:3")
    g = LAGS["along"]
    scaled = replace(g, c=1.5 * g.c)
    couplings = (Coupling("along", "vertical", scaled), Coupling("vertical", "along", scaled))
    assert _per_axis(top, 0.2, 0.3, {**LAGS, "along": replace(g, c=-0.5 * g.c)}).value_s == 0.0
    ours = coupled_margin(top, 0.2, 0.3, LAGS, couplings, LEAD_S, _per_axis(top, 0.2, 0.3, LAGS).value_s)
    assert ours.value_s == 0.0 and "without network delay" in ours.method


@pytest.mark.jsbsim
def test_the_aerosondes_couplings_lower_its_margin():
    """On complete:3 with alpha 0.2, gamma 0.3 the along-track and vertical loops cross at nearly the same
    frequency; the identified couplings between them (throttle -> vertical, vertical -> along) split the two and
    cut the continuous-time law's margin well below the axes' own."""
    from cosim.flight.identify import identify
    from cosim.pointmass import aircraft_lags, coupling_lags

    response = identify("aerosonde", 20.0, 300.0)
    lags, couplings = aircraft_lags(response), coupling_lags(response)
    top = parse_topology("complete:3")
    per_axis = _per_axis(top, 0.2, 0.3, lags)
    ours = coupled_margin(top, 0.2, 0.3, lags, couplings, LEAD_S, per_axis.value_s)
    assert 0.0 < ours.value_s < 0.8 * per_axis.value_s


def test_a_coupled_margin_below_the_delay_bound_is_warned_about_before_the_flight():
    """The run's pre-flight check reads the certificate's aircraft block: a coupled margin below the delay bound
    (and below the axes' own) is a warning that names both; one above the bound is not."""
    from pathlib import Path

    from cosim.runner import preflight_events
    from cosim.scenario import load_scenario

    sc = load_scenario(Path(__file__).resolve().parent.parent / "scenarios" / "paper.toml")  # 0.7 s
    axes = {"value_s": 0.9, "infinite": False, "lower_bound": False}
    craft = {"exact_margin_s": 0.9, "exact_margin": axes, "certified_by": ["small_gain"],
             "exact_margin_coupled": {"value_s": 0.33, "infinite": False, "lower_bound": False}}
    cert = {"exact_margin_s": None, "aircraft": craft, "region": {}}
    (warning,) = [e for e in preflight_events(sc, cert) if "couplings" in e.message]
    assert "0.33 s" in warning.message and "0.9 s" in warning.message and warning.severity == "warning"
    craft["exact_margin_coupled"]["value_s"] = 0.8
    assert not [e for e in preflight_events(sc, cert) if "couplings" in e.message]
    # the held law's margin with the couplings is the loop as flown: it is the one warned about when it is known,
    # and a scan cut short (a lower bound) falls back on the continuous-time law's
    craft["exact_margin_coupled_sampled"] = {"value_s": 0.24, "infinite": False, "lower_bound": False}
    (warning,) = [e for e in preflight_events(sc, cert) if "couplings" in e.message]
    assert "0.24 s" in warning.message and "held at the control rate" in warning.message
    craft["exact_margin_coupled_sampled"]["lower_bound"] = True
    assert not [e for e in preflight_events(sc, cert) if "couplings" in e.message]


def test_a_certificate_of_the_axes_alone_that_the_couplings_refute_is_withdrawn():
    """lowgain_k3's loop with alpha = gamma = 1 at a constant 0.1 s, first-order lags: Jensen certifies the axes
    alone. A strong coupling cycle between along track and vertical puts the held law's three-axis margin below
    0.1 s, so a constant delay inside the bound destabilises the loop as flown -- which the point masses carrying
    the couplings confirm by flying it (their differential error grows from 1 cm, and decays without the
    couplings) -- and the certificate must
    not stand: ``certified_by`` is empty, the per-axis verdict is kept as ``certified_by_axes_alone`` with the
    reason, and the run warns before it flies. With a mild cycle the certificate stands, saying what it covers."""
    from pathlib import Path

    from test_sampled import COUPLINGS as MILD_CYCLE
    from test_sampled import LAGS as FIRST_ORDER
    from test_sampled import _differential_growth, _fopdt

    from cosim.runner import preflight_events
    from cosim.scenario import load_scenario
    from cosim.stability.report import certify_scenario

    root = Path(__file__).resolve().parent.parent
    cycle = (Coupling("along", "vertical", _fopdt(0.3, 0.02, 0.3)),
             Coupling("vertical", "along", _fopdt(-3.0, 0.06, 0.15)))
    over = {"control": {"alpha": 1.0, "gamma": 1.0}, "delay": {"kind": "constant", "max_delay_s": 0.1}}
    sc = load_scenario(root / "scenarios" / "lowgain_k3.toml", over)
    alone = certify_scenario(sc, lags=FIRST_ORDER, budget_s=20)["aircraft"]
    assert alone["certified_by"] and "couplings_note" not in alone
    mild = certify_scenario(sc, lags=FIRST_ORDER, couplings=MILD_CYCLE, budget_s=20)["aircraft"]
    assert mild["certified_by"] == alone["certified_by"] and "each axis alone" in mild["couplings_note"]
    cert = certify_scenario(sc, lags=FIRST_ORDER, couplings=cycle, budget_s=20)
    craft = cert["aircraft"]
    held = craft["exact_margin_coupled_sampled"]
    assert not held["lower_bound"] and held["value_s"] < 0.1
    assert craft["certified_by"] == [] and craft["certified_by_axes_alone"] == alone["certified_by"]
    assert "0.1 s" in craft["refuted_by_couplings"]
    (warning,) = [e for e in preflight_events(sc, cert) if "no criterion certifies" in e.message]
    assert "couplings" in warning.message
    explicit = {**over, "duration_s": 40.0, "initial": {
        "kind": "explicit", "positions_m": [[0.01, 0.0, 0.01], [-0.01, 0.0, -0.01], [0.0, 0.0, 0.0]],
        "velocities_mps": [[20.0, 0.0, 0.0]] * 3}}
    flown = load_scenario(root / "scenarios" / "lowgain_k3.toml", explicit)
    assert _differential_growth(flown, FIRST_ORDER, (), axes=(0, 2)) < 0 < _differential_growth(
        flown, FIRST_ORDER, cycle, axes=(0, 2))
