"""The margin of the law as flown, sampled and held (cosim.stability.sampled), against independent truth.

* Packets at the control rate on double integrators: the lifted companion model of tests/test_soundness.py,
  written there from scratch (x_{k+1} = Phi x_k + Gamma u_k, the neighbours' state m ticks old). The margin is
  the largest stable delay, one period below the first unstable m h.
* A fast hold: the sampled margin tends to the continuous-time law's exact margin (the frequency-domain pencil
  of cosim.stability.margin, a different method), with and without lags and dead time.
* The point-mass model (cosim.pointmass.fly_pointmass): a time-stepping simulation at the FDM rate of the same
  loop (law held at 20 Hz, ideal channel with its interpolation, lag and dead time stepped per FDM step) decays
  below the sampled margin and grows above it.
* The three axes with couplings between them (sampled_coupled_margin): without couplings the one lifted map of
  the three axes, each with its own dead time, has the least of the per-axis margins; with them a fast hold
  tends to the continuous-time law's margin of cosim.stability.coupled (a frequency-domain pencil); and the
  point-mass model, which carries the couplings, decays below the margin and grows above it.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from test_soundness import cases
from test_soundness import sampled_margin as lifted_truth

from cosim.network.topology import parse_topology
from cosim.pointmass import Coupling
from cosim.stability import LoopDescription, ideal_loop, loop_margin
from cosim.stability.coupled import coupled_margin
from cosim.stability.loop import AxisLag
from cosim.stability.sampled import sampled_coupled_margin, sampled_margin

ROOT = Path(__file__).resolve().parent.parent


def _fopdt(gain: float, dead_time_s: float, time_constant_s: float) -> AxisLag:
    return AxisLag(np.array([[-1.0 / time_constant_s]]), np.array([gain / time_constant_s]), np.array([1.0]),
                   dead_time_s, "fopdt")


LAGS = {"along": _fopdt(1.05, 0.03, 0.19), "cross": _fopdt(1.0, 0.09, 0.10), "vertical": _fopdt(0.96, 0.05, 0.12)}


def test_packets_on_double_integrators_match_the_independent_lifted_model():
    """Packets: the margin is one period below the first unstable m h of the independent model. Ideal network:
    at d = m h the interpolated state is the broadcast of tick k - m itself, so the margin lies in
    [(m* - 1) h, m* h] -- between the packets' margin and one period above it."""
    h = 0.05
    for top, alpha, gamma, _m in cases(8, 7):
        loop = replace(ideal_loop(top, alpha, gamma, 1.0, 0.0), hold_s=h, semantics="packet", broadcast_period_s=h)
        ours = sampled_margin(loop)
        first_unstable = lifted_truth(top, alpha, gamma, h)
        assert not ours.lower_bound
        assert ours.value_s == pytest.approx(first_unstable - h, abs=1e-9)
        ideal = sampled_margin(replace(loop, semantics="ideal", broadcast_period_s=None)).value_s
        assert first_unstable - h - 1e-9 <= ideal <= first_unstable + 1e-9


@pytest.mark.parametrize("lags", [None, LAGS], ids=["double integrators", "lags and dead time"])
def test_a_fast_hold_tends_to_the_continuous_margin(lags):
    """The hold and the sampled neighbour state cost margin in proportion to the period: below the
    continuous-time law's (the pencil's) at 20 Hz and 100 Hz, and 5 times closer to it at 100 Hz (within 30 %
    of that ratio)."""
    top = parse_topology("complete:3")
    loop = LoopDescription(top, 0.2, 0.3, lags=lags, lead_s=0.1 if lags else 0.0)
    exact = loop_margin(replace(loop, network_delay_s=1.0, constant_delay_s=1.0)).value_s
    gap_fast = exact - sampled_margin(replace(loop, hold_s=0.01)).value_s
    gap_slow = exact - sampled_margin(replace(loop, hold_s=0.05)).value_s
    assert 0 < gap_fast < gap_slow
    assert gap_slow / gap_fast == pytest.approx(5.0, rel=0.3)


def _differential_growth(scenario, lags, couplings: tuple = (), axes: tuple[int, ...] = (1,)) -> float:
    """Growth rate (1/s) of |(q_1 - q_2) - (c_1 - c_2)| on the NED ``axes`` (across track by default): log-slope of
    its peaks per 10 s window."""
    from cosim.network.delay import make_delay
    from cosim.network.faults import FaultTimeline
    from cosim.pointmass import PointMassModel, fly_pointmass

    q0, p0 = scenario.initial_state()
    delay = make_delay(scenario.delay, FaultTimeline.from_scenario(scenario).union_links, scenario.rng("delay"))
    traj, status = fly_pointmass(scenario, PointMassModel(lags, None, couplings=couplings), q0, p0, delay)
    assert status.ok
    slots = np.asarray(scenario.offsets)
    diff = np.linalg.norm(traj.q[:, 0, axes] - traj.q[:, 1, axes] - (slots[0, axes] - slots[1, axes]), axis=1)
    edges = np.arange(10.0, traj.t[-1] + 1e-9, 10.0)
    peaks = [diff[(traj.t >= lo) & (traj.t < hi)].max() for lo, hi in itertools.pairwise(edges)]
    return float(np.polyfit(0.5 * (edges[:-1] + edges[1:]), np.log(peaks), 1)[0])


@pytest.mark.slow
def test_the_point_mass_simulation_changes_stability_at_the_sampled_margin():
    """lowgain_k3's loop (complete:3, alpha 0.2, gamma 0.3, law held at 20 Hz, ideal network, 0.1 s lead) with
    the lags above, started 1 m apart across track: the simulation decays at 0.93 x the sampled margin and
    grows at 1.07 x; the continuous-time margin, 0.1 s higher, would have it stable at both."""
    from cosim.scenario import load_scenario
    from cosim.stability.loop import loop_from_scenario

    base = load_scenario(ROOT / "scenarios" / "lowgain_k3.toml")
    loop = loop_from_scenario(base, "flown", lags=LAGS)
    held = sampled_margin(loop).per_axis["cross"]
    continuous = loop_margin(loop).per_axis["cross"]
    assert held < 0.9 * continuous
    positions = [[0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, 0.0]]
    rates = []
    for d in (0.93 * held, 1.07 * held):
        sc = load_scenario(ROOT / "scenarios" / "lowgain_k3.toml", {
            "duration_s": 70.0, "delay": {"kind": "constant", "max_delay_s": d},
            "initial": {"kind": "explicit", "positions_m": positions, "velocities_mps": [[20.0, 0.0, 0.0]] * 3}})
        rates.append(_differential_growth(sc, LAGS))
    assert rates[0] < 0 < rates[1], rates


def test_a_scan_stopped_by_the_time_budget_is_a_lower_bound():
    """With no time to scan, the margin is the lower bound of what was verified (0 s here), says so, and lies
    below the margin of the full scan; the run's pre-flight warning then falls back on the continuous-time
    law's margin instead of reporting a loss of stability that was never found."""
    from cosim.runner import _margin

    loop = replace(ideal_loop(parse_topology("complete:3"), 0.2, 0.3, 1.0, 0.0), hold_s=0.05, lags=LAGS,
                   lead_s=0.1)
    full = sampled_margin(loop)
    cut = sampled_margin(loop, budget_s=1e-9)
    assert not full.lower_bound and cut.lower_bound and "time budget" in cut.method
    assert 0.0 <= cut.value_s < full.value_s
    block = {"exact_margin_s": 0.5, "exact_margin_sampled_s": cut.json_value, "exact_margin_sampled": cut.to_dict()}
    assert _margin(block) == (0.5, False)
    block["exact_margin_sampled"], block["exact_margin_sampled_s"] = full.to_dict(), full.json_value
    assert _margin(block) == (full.value_s, True)


def test_the_time_budget_gives_the_same_answer_on_a_busy_machine(monkeypatch):
    """The budget is spent in predicted seconds: a machine whose clock races (a busy one, as in a parallel
    test run or a sweep) gets the margin an idle one does, cut at the same delay."""
    import time

    loop = replace(ideal_loop(parse_topology("complete:3"), 0.2, 0.3, 1.0, 0.0), hold_s=0.05, lags=LAGS,
                   lead_s=0.1)
    idle = sampled_margin(loop, budget_s=0.005)
    assert idle.lower_bound and "time budget" in idle.method  # the budget cuts the scan short
    clock = iter(range(0, 10**9, 1000))  # 1000 s pass at every look at the clock
    monkeypatch.setattr(time, "perf_counter", lambda: float(next(clock)))
    busy = sampled_margin(loop, budget_s=0.005)
    assert busy.value_s == idle.value_s and busy.lower_bound == idle.lower_bound and busy.method == idle.method


#: A cycle of couplings between the along-track and vertical axes (a throttle change moves the aircraft
#: vertically, a vertical command moves it along track, as identified on the Aerosonde) that lowers the margin
#: of the LAGS above: with it the held law's margin on lowgain_k3's loop is well below both the axes' own and the
#: continuous-time law's.
COUPLINGS = (Coupling("along", "vertical", _fopdt(0.1, 0.02, 0.3)),
             Coupling("vertical", "along", _fopdt(-0.1, 0.06, 0.15)))


def _lowgain_loop(hold_s: float) -> LoopDescription:
    return LoopDescription(parse_topology("complete:3"), 0.2, 0.3, lags=LAGS, lead_s=0.1, hold_s=hold_s)


@pytest.mark.parametrize("spec, alpha, gamma, semantics", [("complete:3", 0.2, 0.3, "ideal"),
                                                        ("star:4", 0.6, 0.3, "ideal"), ("path:4", 0.2, 0.3, "packet")])
def test_the_three_axes_without_couplings_have_the_least_per_axis_margin(spec, alpha, gamma, semantics):
    """One lifted map of the three axes, each path with its own dead time (0.03, 0.09, 0.05 s: a fraction of the
    0.05 s period, one period and a fraction, exactly one period), is block-diagonal without couplings: its
    margin is the least axis's."""
    h = 0.05
    loop = LoopDescription(parse_topology(spec), alpha, gamma, lags=LAGS, lead_s=0.1, hold_s=h, semantics=semantics,
                           broadcast_period_s=h if semantics == "packet" else None)
    continuous = loop_margin(loop)  # where the scans may stop: sampling only lowers a margin
    per_axis = sampled_margin(loop, continuous=continuous)
    ours = sampled_coupled_margin(loop, (), continuous=continuous)
    assert not per_axis.lower_bound and not ours.lower_bound
    assert ours.value_s == pytest.approx(min(per_axis.per_axis.values()), abs=2e-4)


def test_with_couplings_a_fast_hold_tends_to_the_continuous_coupled_margin():
    """As for one axis, the hold costs margin in proportion to its period: the gap to the frequency-domain
    pencil's margin with the same couplings is 5 times smaller at 100 Hz than at 20 Hz (within 30 %)."""
    exact = coupled_margin(parse_topology("complete:3"), 0.2, 0.3, LAGS, COUPLINGS, 0.1, math.inf).value_s
    gap_fast = exact - sampled_coupled_margin(_lowgain_loop(0.01), COUPLINGS).value_s
    gap_slow = exact - sampled_coupled_margin(_lowgain_loop(0.05), COUPLINGS).value_s
    assert 0 < gap_fast < gap_slow
    assert gap_slow / gap_fast == pytest.approx(5.0, rel=0.3)


@pytest.mark.slow
def test_the_point_masses_with_couplings_change_stability_at_the_coupled_sampled_margin():
    """lowgain_k3's loop with LAGS and COUPLINGS, started 1 cm apart along track and vertically (small enough
    for the path frame's geometry to stay linear): the point masses decay at 0.93 x the held law's three-axis
    margin and grow at 1.07 x -- where the axes alone (held) and the continuous-time law with the couplings both
    call the loop stable."""
    from cosim.scenario import load_scenario

    held = sampled_coupled_margin(_lowgain_loop(0.05), COUPLINGS).value_s
    assert 1.07 * held < sampled_margin(_lowgain_loop(0.05)).value_s
    assert 1.07 * held < coupled_margin(parse_topology("complete:3"), 0.2, 0.3, LAGS, COUPLINGS, 0.1,
                                        math.inf).value_s
    positions = [[0.01, 0.0, 0.01], [-0.01, 0.0, -0.01], [0.0, 0.0, 0.0]]
    rates = []
    for d in (0.93 * held, 1.07 * held):
        sc = load_scenario(ROOT / "scenarios" / "lowgain_k3.toml", {
            "duration_s": 80.0, "delay": {"kind": "constant", "max_delay_s": d},
            "initial": {"kind": "explicit", "positions_m": positions, "velocities_mps": [[20.0, 0.0, 0.0]] * 3}})
        rates.append(_differential_growth(sc, LAGS, COUPLINGS, axes=(0, 2)))
    assert rates[0] < 0 < rates[1], rates
