"""The certification layer describes the loop that is flown (issue #7): law variants, per-link delays,
packets and the law's sample-and-hold; typed statuses; the literal law's offsets against the closed form."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from cosim.network import topology as topo
from cosim.scenario import load_scenario
from cosim.stability import certify_loop, certify_scenario, certify_topology, ideal_loop, loop_from_scenario
from cosim.stability.criteria import Options, by_name

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"
QUICK = Options(budget_s=None, max_delay=False, decay=False)


def statuses(loop, names=None) -> dict[str, str]:
    rep = certify_loop(loop, by_name(names), QUICK)
    return {n: c.status.value for n, c in rep.certificates.items()}


def test_velocity_predict_at_a_constant_1_2_s_delay_is_certified_by_no_criterion():
    res = certify_topology(topo.paper(), 1.0, 1.0, 0.0, 1.2, law="velocity_predict", max_delay=False)
    assert all(c["status"] != "certified" for c in res["criteria"].values()), res["criteria"]
    # its own characteristic equation (THEORY.md 2.1: 0.9925 s), not the compensated loop's (infinite)
    assert res["exact_margin_s"] == pytest.approx(0.9925, abs=2e-3)
    assert res["loop"]["law"] == "velocity_predict"
    # below the margin the same loop is certified
    ok = certify_topology(topo.paper(), 1.0, 1.0, 0.0, 0.5, law="velocity_predict", max_delay=False)
    assert ok["certified_by"]


def test_json_keys_of_the_issue():
    res = certify_topology(topo.paper(), 1.0, 1.0, 0.5, 0.7, max_delay=False)
    for name, c in res["criteria"].items():
        assert c["status"] in ("certified", "not_certified", "not_applicable", "skipped"), name
        assert isinstance(c["reason"], str) and "feasible" in c and "max_delay_s" in c
    loop = res["loop"]
    assert {"law", "per_link", "effective_max_delay_s", "rate_bounded"} <= set(loop)
    assert loop["rate_bounded"] is True and loop["effective_max_delay_s"] == 0.7
    json.dumps(res, allow_nan=False)


def test_per_link_delays_single_channel_lmis_are_not_applicable_jensen_and_small_gain_apply():
    loop = ideal_loop(topo.paper(), 1.0, 1.0, 0.7, 0.5, per_link=True)
    st = statuses(loop)
    assert st["paper"] == st["delay_independent"] == st["wirtinger"] == "not_applicable"
    assert st["small_gain"] == "certified" and st["jensen"] in ("certified", "not_certified")
    rep = certify_loop(loop, by_name(["small_gain"]), QUICK)
    assert "shared constant delay" in rep.margin.label and "per-link" in rep.margin.label
    # one channel per directed link: 4 links on the paper's graph
    (system,) = loop.systems()
    assert sum(ch.name.startswith("link") for ch in system.channels) == 4


def test_a_loop_without_delay_is_an_ode_jensen_certifies_it_the_single_channel_lmis_do_not_apply():
    """No delay at all (``delay.kind = "none"`` or a zero constant, continuous law): no delay channel, so the
    single-channel criteria are not applicable (they used to crash), and jensen's functional is P alone."""
    loop = ideal_loop(topo.paper(), 1.0, 1.0, 0.0, 0.0, constant=True)
    st = statuses(loop)
    assert st["paper"] == st["delay_independent"] == st["wirtinger"] == "not_applicable"
    assert st["jensen"] == st["small_gain"] == "certified"


def test_packets_and_the_hold_make_the_delay_a_sawtooth_without_a_rate_bound():
    sc = load_scenario(PAPER, {"network.semantics": "packet", "network.broadcast_rate_hz": 10.0,
                               "network.loss_probability": 0.05, "network.max_consecutive_losses": 2})
    loop = loop_from_scenario(sc, "flown")
    # d + (k + 1) / broadcast rate + control period = 0.7 + 3 * 0.1 + 0.05
    assert loop.effective_max_delay_s == pytest.approx(1.05)
    assert not loop.rate_bounded and loop.rate is None
    st = statuses(loop, ["paper", "delay_independent", "wirtinger", "small_gain"])
    assert st["paper"] == st["delay_independent"] == st["wirtinger"] == "not_applicable"
    # with loss and no bound on consecutive losses there is no deterministic delay bound: nothing applies
    lossy = replace(loop, max_consecutive_losses=None)
    assert lossy.effective_max_delay_s is None
    rep = certify_loop(lossy, options=QUICK)
    assert all(c.status.value == "not_applicable" for c in rep.certificates.values())
    assert "max_consecutive_losses" in rep.certificates["jensen"].reason


def test_the_flown_loop_of_a_jsbsim_scenario_is_not_the_reference_loop():
    sc = load_scenario(PAPER)
    flown, ref = loop_from_scenario(sc, "flown"), loop_from_scenario(sc, "reference")
    assert flown.hold_s == pytest.approx(0.05) and ref.hold_s == 0.0
    assert ref.rate_bounded and not flown.rate_bounded


def test_literal_law_offsets_match_the_closed_form():
    """THEORY.md 2.1: tau = 0.7 s, p0 = 20 m/s on the paper's graph: -17.5, -17.5, -21.0 m (solved by hand:
    (L + I) x = -deg p0 tau with L = [[1,0,-1],[0,1,-1],[-1,-1,2]], deg = (1, 1, 2))."""
    sc = load_scenario(ROOT / "scenarios" / "paper_ideal.toml",
                       {"control.law": "literal", "delay.kind": "constant", "delay.max_delay_s": 0.7})
    res = certify_scenario(sc, max_delay=False)
    lit = res["literal"]
    np.testing.assert_allclose(lit["constant_delay_offset_m"], [-17.5, -17.5, -21.0], atol=1e-9)
    # the small-gain bound covers any delay signal up to the age bound: it cannot be below the steady offset
    assert lit["bound_m"] is not None
    assert np.all(np.array(lit["bound_m"]) >= np.abs(lit["constant_delay_offset_m"]) - 1e-9)
    # and the homogeneous part is certified as the compensated loop is
    assert res["certified_by"]


def test_one_budget_one_answer_a_skipped_criterion_is_skipped_not_infeasible():
    g = topo.random_connected(12, 0.3, 1)
    loop = ideal_loop(g, 1.0, 1.0, 0.5, 0.3)
    rep = certify_loop(loop, by_name(["wirtinger", "small_gain"]), Options(budget_s=1.0, max_delay=False))
    w = rep.certificates["wirtinger"]
    assert w.status.value == "skipped" and "budget of 1 s" in w.reason and w.feasible is None
    # the same loop and budget give the same statuses again (the skip is predicted, not timed)
    again = certify_loop(loop, by_name(["wirtinger", "small_gain"]), Options(budget_s=1.0, max_delay=False))
    assert {n: c.status for n, c in again.certificates.items()} == {n: c.status for n, c in rep.certificates.items()}


def test_a_search_still_feasible_at_its_cap_is_at_least_the_cap_not_unbounded(monkeypatch):
    from cosim.stability import criteria

    monkeypatch.setattr(criteria, "SEARCH_CAP_S", 4.0)
    loop = ideal_loop(topo.paper(), 1.0, 1.0, 0.5, 0.3)  # delay-independent stable: feasible at every d
    rep = certify_loop(loop, by_name(["jensen"]), Options(budget_s=None, max_delay=True, decay=False))
    b = rep.certificates["jensen"].bound
    assert b.kind == "at_least" and b.value_s >= 2.0 and "cap" in b.note


def test_aircraft_margin_with_no_dead_time_tends_to_the_ideal_margin():
    """A lag with no dead time (a fitted second-order model at its bound, theta = 2.5e-22 s as measured) is
    not a delay: the aircraft's margin is finite and, as the lag vanishes, tends to the ideal loop's (issue #8:
    complete:3, alpha 0.2, gamma 0.3 loses stability at 1.065 s)."""
    from cosim.stability import loop_margin
    from cosim.stability.loop import AxisLag, LoopDescription

    assert AxisLag.first_order(0.1, 2.5e-22).dead_time_s == 0.0
    margins = []
    for t in (0.1, 0.01, 1e-4):
        lag = AxisLag.first_order(t, 2.5e-22)
        loop = LoopDescription(topo.complete(3), 0.2, 0.3, lags={a: lag for a in ("along", "cross", "vertical")})
        margins.append(loop_margin(loop).value_s)
    assert 0 < margins[0] < margins[1] < margins[2]
    assert margins[2] == pytest.approx(1.065, rel=1e-3)  # the lag on the own state costs ~6 T here
    # a second-order lag with no dead time: finite, and tending to the ideal margin as it gets faster
    second = []
    for wn in (10.0, 100.0, 1e4):
        lag = AxisLag(np.array([[0.0, 1.0], [-wn * wn, -2 * 0.78 * wn]]), np.array([0.0, wn * wn]),
                      np.array([1.0, 0.0]), 0.0)
        m = loop_margin(LoopDescription(topo.complete(3), 0.2, 0.3, lags={a: lag for a in ("along", "cross",
                                                                                              "vertical")}))
        assert m.method != "unstable without network delay"
        second.append(m.value_s)
    assert 0 < second[0] < second[1] < second[2] and second[2] == pytest.approx(1.065, rel=1e-3)


def test_an_aircraft_margin_not_computed_is_not_read_as_infinite():
    """velocity_predict with the aircraft's lags has no aircraft margin (JSON null, which elsewhere means
    infinite): the report says "not computed" and the pre-flight check falls back to the loop's own margin
    (0.9925 s on the paper's graph, THEORY.md 2.1) when the delay bound exceeds it."""
    from cosim.report.html import certificate_view
    from cosim.runner import preflight_events

    sc = load_scenario(PAPER, {"control.law": "velocity_predict", "delay.kind": "constant",
                                "delay.max_delay_s": 1.2})
    cert = {"exact_margin_s": 0.9925, "certified_by": [],
            "aircraft": {"exact_margin_s": None, "exact_margin": None, "certified_by": [], "criteria": {},
                         "loop": {}}}
    texts = [e.message for e in preflight_events(sc, cert)]
    assert any("0.993 s" in t and "not computed" in t for t in texts), texts
    rows = dict(map(tuple, certificate_view(cert)["other"].rows))
    assert rows["aircraft's loop: exact margin"].startswith("not computed")
    cert["exact_margin_s"] = 1.5  # above the bound: no such warning
    assert not any("own characteristic equation" in e.message for e in preflight_events(sc, cert))


def test_without_d_only_the_search_for_d_star_is_reported():
    """Without d the question is d*: nothing of the nominal loop the search starts from (its delay bound, the
    numpy re-check of it) may show up; the paper's LMI certifies every d below its d* = 0.354 s at rate 0.5
    (README, Table 2), the small-gain certificate every bound."""
    res = certify_topology(topo.paper(), 1.0, 1.0, 0.5, None, ["paper", "small_gain"])
    assert "delay in [0, 0.5]" not in res["loop"]["summary"] and "searched (d*)" in res["loop"]["summary"]
    paper, small = res["criteria"]["paper"], res["criteria"]["small_gain"]
    assert paper["verified"] is None and paper["status"] == "certified"
    assert paper["bound"]["value_s"] == pytest.approx(0.354, abs=2e-3) and "every d below 0.354" in paper["reason"]
    assert small["bound"]["kind"] == "every" and "every delay bound" in small["reason"]
