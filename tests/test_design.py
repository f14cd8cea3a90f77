"""Gain design (cosim.design): the designed gains are certified for the loop they are designed for, checked
against the exact constant-delay margin of that loop (an independent computation: the characteristic
equation's roots); the bandwidth limit is respected; a winner on the grid's edge says so; a bandwidth limit
no gains meet is refused."""

import pytest

from cosim.design import ALPHAS, GAMMAS, DesignProblem, _edge_notes, bandwidth, candidate, design
from cosim.errors import InputError
from cosim.network.topology import from_edges
from cosim.stability.loop import LoopDescription
from cosim.stability.margin import loop_margin
from cosim.stability.sampled import sampled_margin

PATH4 = from_edges(4, [(0, 1), (1, 2), (2, 3)])


def held_loop(d, alpha=0.1, gamma=0.2):
    """A path of 4 with weak gains, the law held at 20 Hz, a shared delay in [0, d] with rate 0.3."""
    return LoopDescription(PATH4, alpha, gamma, network_delay_s=d, delay_rate=0.3, hold_s=0.05)


def test_designed_gains_are_certified_and_inside_the_exact_margin():
    d = 0.5
    result = design(DesignProblem(held_loop(d), bandwidth_rad_s=3.0))
    assert result.alpha in ALPHAS and result.gamma in GAMMAS and result.decay_rate_per_s > 0
    assert "small_gain" in result.certificate["certified_by"]
    assert result.bandwidth_rad_s <= 3.0
    chosen = candidate(held_loop(d), result.alpha, result.gamma, result.weight)
    assert bandwidth(chosen) == pytest.approx(result.bandwidth_rad_s)
    # the held law's exact constant-delay margin (the lifted discrete-time loop's spectral radius): a
    # certificate for every delay signal in [0, d] covers the constant ones, so it must exceed d
    held = sampled_margin(chosen, continuous=loop_margin(chosen))
    assert held.value_s > d
    weak = sampled_margin(held_loop(d), continuous=loop_margin(held_loop(d)))
    assert weak.value_s < d  # the gains the design replaced lose stability inside the delay class


def test_a_winner_on_the_grid_edge_is_noted_and_an_impossible_limit_refused():
    loop = held_loop(0.5)
    edge = _edge_notes(candidate(loop, max(ALPHAS), max(GAMMAS), 0.25), 0.25, (1.0, 0.5, 0.25))
    assert len(edge) == 1 and "alpha = 1.5" in edge[0] and "gamma = 1.6" in edge[0] and "weight = 0.25" in edge[0]
    assert _edge_notes(candidate(loop, 0.5, 0.75, 1.0), 1.0, (1.0, 0.5, 0.25)) == []
    with pytest.raises(InputError):
        design(DesignProblem(held_loop(0.5), bandwidth_rad_s=0.01))  # no gains on the grid are that slow


def test_gains_that_fail_with_the_couplings_between_the_axes_are_not_designed():
    """With the aircraft's lags, a coupling cycle that reverses an axis (gain 1 - 1.5 on one mode of the along /
    vertical pair: tests/test_coupled_margin.py) leaves no gains stable even without delay: the design refuses
    and says why; without the coupling the same problem is designed, and its gains' three-axis margin with a
    mild coupling cycle is above the delay bound, for the continuous-time law and held at 20 Hz as flown."""
    from dataclasses import replace

    from test_coupled_margin import LAGS

    from cosim.network.topology import parse_topology
    from cosim.pointmass import Coupling
    from cosim.stability.coupled import coupled_margin
    from cosim.stability.sampled import sampled_coupled_margin

    top = parse_topology("complete:3")
    loop = LoopDescription(top, 1.0, 1.0, network_delay_s=0.3, delay_rate=0.3, hold_s=0.05, lags=LAGS, lead_s=0.1)
    g = LAGS["along"]

    def cycle(eps):
        scaled = replace(g, c=eps * g.c)
        return (Coupling("along", "vertical", scaled), Coupling("vertical", "along", scaled))

    with pytest.raises(InputError, match="couplings between the axes"):  # (a bandwidth limit: fewer candidates)
        design(DesignProblem(loop, bandwidth_rad_s=1.5, couplings=cycle(1.5)))
    result = design(DesignProblem(loop, bandwidth_rad_s=1.5, couplings=cycle(0.1)))
    chosen = candidate(loop, result.alpha, result.gamma, result.weight)
    margin = coupled_margin(chosen.topology, chosen.alpha, chosen.gamma, LAGS, cycle(0.1), 0.1,
                            loop_margin(replace(chosen, hold_s=0.0)).value_s)
    assert margin.value_s > chosen.effective_max_delay_s
    # the loop as flown, held at 20 Hz: stable at every constant delay up to a period beyond the bound
    bound = chosen.effective_max_delay_s
    assert sampled_coupled_margin(chosen, cycle(0.1), bound + chosen.hold_s).value_s > bound
