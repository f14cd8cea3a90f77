"""Gain design: the gains (alpha, gamma) and an edge-weight scale w that hold in flight (THEORY.md 6, last item).

With two scalar gains and one weight scale there is no need for non-convex synthesis: a search over
(alpha, gamma, w), each candidate judged by certificates that cost little, picks the largest *guaranteed*
decay rate of the loop that will be flown -- the aircraft's loop when its identified response is given (the
lags and dead times per axis, the lead, the law's hold, the network), else the flown loop of double
integrators -- subject to:

* the certificate holds at the delay class: the vector small-gain certificate (any delay signal up to the
  effective bound, per link, any rate; :mod:`cosim.stability.smallgain`) with a decay rate > 0;
* the bandwidth gamma (max_deg w + alpha) stays below the limit found by identification (the frequency above
  which a surface hits its stop for the cross-track commands; :class:`cosim.flight.identify.Envelope`);
* the acceleration demand of the initial spread stays inside the envelope on the cross-track and vertical axes
  when some certified candidate allows it: the law's demand of agent i is bounded by
  (k_i + deg_i w)(|e_axis| + gamma |v_axis|) with k_i = deg_i w + alpha and the largest initial position and
  velocity errors on that axis (the own and the neighbours' terms at their worst). The along-track box of a
  fixed-wing aircraft (it cannot brake harder than its drag) is not a design constraint: acquisition from a
  spread larger than a few metres saturates it for every useful gain, and the monitors report it.

Search: a coarse grid, ranked with a coarse estimate of the small-gain decay rate (one phase grid, a 5 %
bisection), then the best candidates re-judged with the verified certificate of the loop that is flown; the
winner's full certificate (small gain and Jensen) is attached. ``cosim design``.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from cosim.errors import InputError
from cosim.network.topology import Topology
from cosim.stability.criteria import Options, SmallGain
from cosim.stability.loop import LoopDescription

#: the coarse grid
ALPHAS = (0.1, 0.25, 0.5, 1.0, 1.5)
GAMMAS = (0.3, 0.5, 0.75, 1.1, 1.6)
#: candidates re-judged with the exact certificate
REFINE = 4
#: Wall time (s) the held law's three-axis margin of one candidate may take (cosim.stability.sampled); a scan
#: cut short leaves the continuous-time law's verdict.
COUPLED_BUDGET_S = 10.0


@dataclass(frozen=True)
class DesignProblem:
    """What the design must respect.

    Attributes
    ----------
    loop : LoopDescription
        The loop to be flown with the current gains (graph, delay class, network, hold, lags, lead): the design
        changes ``alpha``, ``gamma`` and the weights only.
    bandwidth_rad_s : float or None
        The upper limit of gamma (max_deg w + alpha) (rad/s); None: no limit.
    spread_m, spread_mps : ndarray
        ``(3,)`` largest initial position / velocity error per axis (along, cross, vertical).
    box_mps2 : ndarray or None
        ``(3,)`` half-width of the acceleration box per axis (along, cross, vertical); None: no envelope.
    couplings : tuple of cosim.pointmass.Coupling
        The identified couplings between the axes (with ``loop.lags``): gains whose three-axis margin with them
        (the law held as flown, :func:`cosim.stability.sampled.sampled_coupled_margin`, else the continuous-time
        law's, :mod:`cosim.stability.coupled`) is not above the delay bound are rejected -- a constant delay at
        the bound is one signal of the class the certificate must cover.
    """

    loop: LoopDescription
    bandwidth_rad_s: float | None = None
    spread_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    spread_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    box_mps2: np.ndarray | None = None
    couplings: tuple = ()


@dataclass(frozen=True)
class Design:
    """The designed gains and why."""

    alpha: float
    gamma: float
    weight: float
    decay_rate_per_s: float
    certificate: dict[str, Any]
    bandwidth_rad_s: float
    demand_ratio: list[float] | None
    envelope_ok: bool | None
    notes: list[str]
    candidates: int

    def to_dict(self) -> dict[str, Any]:
        return {"alpha": self.alpha, "gamma": self.gamma, "weight": self.weight,
                "decay_rate_per_s": self.decay_rate_per_s, "certificate": self.certificate,
                "bandwidth_rad_s": self.bandwidth_rad_s, "demand_ratio": self.demand_ratio,
                "envelope_ok": self.envelope_ok, "notes": self.notes, "candidates": self.candidates}


def candidate(loop: LoopDescription, alpha: float, gamma: float, weight: float) -> LoopDescription:
    """The loop with other gains and the edge weights scaled by ``weight``."""
    top = Topology(np.asarray(loop.topology.adjacency) * weight, loop.topology.name + (
        f" (weights x {weight:g})" if weight != 1 else ""))
    return replace(loop, topology=top, alpha=float(alpha), gamma=float(gamma))


def bandwidth(loop: LoopDescription) -> float:
    """gamma (max degree + alpha) (rad/s): the crossover of the own terms of the law."""
    return float(loop.gamma * (np.max(loop.topology.degrees) + loop.alpha))


def demand_ratio(loop: LoopDescription, problem: DesignProblem) -> np.ndarray | None:
    """Per axis, the bound of the initial demand over the box half-width (module docstring)."""
    if problem.box_mps2 is None:
        return None
    deg = loop.topology.degrees
    k = deg + loop.alpha
    worst = float(np.max(k + deg))
    demand = worst * (np.asarray(problem.spread_m) + loop.gamma * np.asarray(problem.spread_mps))
    return demand / np.asarray(problem.box_mps2)


def _decay(loop: LoopDescription, exact: bool) -> float:
    """The small-gain decay rate: verified (``exact``) or a coarse unverified estimate (ranking)."""
    try:
        rate = SmallGain().decay_rate(loop, tol=1e-3 if exact else 5e-2, fast=not exact)
    except ValueError:  # no deterministic delay bound
        return 0.0
    return 0.0 if rate is None else float(rate)


def design(problem: DesignProblem, weights: tuple[float, ...] | None = None) -> Design:
    """Search the gains of largest certified decay rate (module docstring)."""
    loop = problem.loop
    if loop.effective_max_delay_s is None:
        raise InputError("network.max_consecutive_losses", None,
                         "a design needs a deterministic delay bound: set the bound on consecutive losses")
    max_deg = float(np.max(loop.topology.degrees))
    if weights is None:  # scale the weights down when the degrees would push the bandwidth up
        weights = tuple(sorted({1.0, *(w for w in (0.5, 0.25) if max_deg * w >= 0.5)}, reverse=True))
    ranked = []
    for alpha, gamma, w in itertools.product(ALPHAS, GAMMAS, weights):
        cand = candidate(loop, alpha, gamma, w)
        bw = bandwidth(cand)
        if problem.bandwidth_rad_s is not None and bw > problem.bandwidth_rad_s:
            continue
        rate = _decay(cand, exact=False)
        if rate <= 0:
            continue
        ratio = demand_ratio(cand, problem)
        inside = None if ratio is None else bool(np.all(ratio[1:] <= 1.0))
        ranked.append((rate, inside, cand, ratio))
    notes = []
    if not ranked:
        raise InputError("design", loop.summary(), "no gains on the search grid are certified for this loop "
                         "within the bandwidth limit: shorten the delay or relax the limit")
    if any(r[1] for r in ranked):
        pool = [r for r in ranked if r[1]]
    else:
        pool = ranked
        if problem.box_mps2 is not None:
            notes.append("no certified gains keep the initial demand inside the cross-track and vertical box for "
                         "this spread: the acquisition will saturate (designed for the decay rate)")
    pool.sort(key=lambda r: -r[0])
    best, judged, coupled_out = None, 0, []
    for _rank, inside, cand, ratio in pool:
        if judged >= REFINE:
            break
        if not _holds_with_couplings(cand, problem.couplings):  # not counted: the next candidate is judged
            coupled_out.append(f"alpha {cand.alpha:g}, gamma {cand.gamma:g}")
            continue
        judged += 1
        exact = _decay(cand, exact=True)
        if exact > 0 and (best is None or exact > best[0]):
            best = (exact, inside, cand, ratio)
    if coupled_out:
        notes.append(f"rejected for the couplings between the axes (their three-axis margin is not above the delay "
                     f"bound, cosim.stability.sampled): {'; '.join(coupled_out)}")
    if best is None:
        raise InputError("design", loop.summary(), "the best-ranked gains are not certified with the exact "
                         "sampled-data certificate" + (" or fail with the couplings between the axes" if coupled_out
                                                        else "") + "; shorten the delay or the control period")
    rate, inside, cand, ratio = best
    weight = float(np.max(cand.topology.adjacency) / max(np.max(loop.topology.adjacency), 1e-12))
    notes += _edge_notes(cand, weight, weights)
    from cosim.stability.criteria import by_name
    from cosim.stability.report import certify_loop

    cert = certify_loop(cand, by_name(["small_gain", "jensen"]), Options(max_delay=False)).to_dict()
    return Design(cand.alpha, cand.gamma, round(weight, 6), rate, cert, bandwidth(cand),
                  None if ratio is None else [float(x) for x in ratio], inside, notes, len(ranked))


def _holds_with_couplings(cand: LoopDescription, couplings: tuple) -> bool:
    """Whether the candidate's three-axis margin with the ``couplings`` exceeds its effective delay bound (True
    without couplings or lags): the law's held at the control rate as flown
    (:func:`cosim.stability.sampled.sampled_coupled_margin`) where it is computed, else the continuous-time
    law's (:func:`cosim.stability.coupled.coupled_margin`)."""
    if not couplings or cand.lags is None:
        return True
    from cosim.stability.coupled import coupled_margin
    from cosim.stability.margin import loop_margin
    from cosim.stability.sampled import sampled_coupled_margin

    bound = float(cand.effective_max_delay_s)
    plain = replace(cand, hold_s=0.0, semantics="ideal", jitter_s=0.0, per_link=False)
    margin = coupled_margin(cand.topology, cand.alpha, cand.gamma, cand.lags, couplings, cand.lead_s,
                            loop_margin(plain).value_s)
    if margin.value_s <= bound:
        return False
    # the held law's margin only needs scanning to the bound: a loss beyond it does not reject
    held = sampled_coupled_margin(cand, couplings, bound + float(cand.hold_s), margin, budget_s=COUPLED_BUDGET_S)
    if held is None or held.lower_bound:  # not computed, or cut short by the size or time limit
        return True
    return held.value_s > bound


def _edge_notes(cand: LoopDescription, weight: float, weights: tuple[float, ...]) -> list[str]:
    """A note when the chosen gains (``cand``, its edge weights scaled by ``weight`` of the ``weights`` tried)
    sit on the edge of the search grid: the certified decay rate may still grow beyond it, so the design is
    the grid's best, not necessarily the best there is."""
    edges = [f"alpha = {cand.alpha:g} (the largest tried)" if cand.alpha == max(ALPHAS) else "",
             f"gamma = {cand.gamma:g} (the largest tried)" if cand.gamma == max(GAMMAS) else "",
             f"weight = {weight:g} (the smallest tried)" if len(weights) > 1 and math.isclose(weight, min(weights))
             else ""]
    edges = [e for e in edges if e]
    if not edges:
        return []
    return ["the best gains lie on the edge of the search grid (" + ", ".join(edges) + "): the certified decay rate "
            "may grow beyond it; these are the grid's best, within the bandwidth limit"]


def problem_from_scenario(scenario, model=None, response=None) -> DesignProblem:
    """The design problem of a scenario: its flown loop (with the aircraft's lags when ``model`` -- a
    :class:`cosim.pointmass.PointMassModel` -- is given), the identified bandwidth and envelope (``response``:
    :class:`cosim.flight.identify.AircraftResponse`), its initial spread."""
    from cosim.stability.loop import loop_from_scenario

    loop = loop_from_scenario(scenario, "flown", lags=None if model is None else model.lags)
    couplings = () if model is None else tuple(model.couplings)
    q, p = scenario.initial_state()
    q0, p0, _ = scenario.reference_state(0.0)
    err_q = q - scenario.offsets - q0
    err_p = p - p0
    # along the reference track, across it, vertical
    track = np.asarray(p0, float) / max(float(np.linalg.norm(p0)), 1e-9)
    cross = np.array([-track[1], track[0], 0.0])
    axes = np.stack([track, cross, np.array([0.0, 0.0, -1.0])])
    spread_m = np.max(np.abs(err_q @ axes.T), axis=0)
    spread_mps = np.max(np.abs(err_p @ axes.T), axis=0)
    bw, box = None, None
    if response is not None:
        env = response.envelope
        bw = env.bandwidth_rad_s.get("cross")
        box = np.array([min(abs(env.along_mps2[0]), env.along_mps2[1]), env.cross_mps2,
                        min(abs(env.vertical_mps2[0]), env.vertical_mps2[1])])
    return DesignProblem(loop, None if bw is None else float(bw), spread_m, spread_mps, box, couplings)


def write_designed_scenario(scenario, result: Design, path) -> None:
    """The scenario with the designed gains and weight scale, as TOML."""
    from pathlib import Path

    from cosim.scenario import scenario_from_dict
    from cosim.scenario_io import dump_scenario_toml

    data = scenario.to_toml_dict()
    data["control"] = {**data["control"], "alpha": result.alpha, "gamma": result.gamma}
    data["topology"] = {**data["topology"], "weight": data["topology"].get("weight", 1.0) * result.weight}
    data["name"] = f"{scenario.name}_designed"
    designed = scenario_from_dict(data, str(path))
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(dump_scenario_toml(designed))
