r"""A certified region of attraction of the delayed consensus loop under acceleration saturation, for a
scenario: the box, the initial error, the search and the verdict per axis.

The aircraft cannot realise any virtual acceleration: the point-mass envelope clips each agent's command
to a box per path axis (:class:`cosim.pointmass.PointMassEnvelope`). With the saturation the loop is no longer
globally stable in any provable sense, and what a user needs to know before flying is whether the
scenario's initial formation error lies in a region from which convergence is guaranteed (THEORY.md 6).
:mod:`cosim.stability.saturation` writes the saturated loop and its LMI; this module searches the sector
multiplier, plans the solves within the time budget and judges the scenario's initial state.

The loop certified is the aircraft's when its identified lags are known (:func:`scenario_region` with
``lags``: the network, the law's hold, the lags and dead times, the lead compensation -- the loop that is
flown), and the reference's (ideal network, continuous law) otherwise; with lags the reference's region is
given too, for comparison. Both use the aircraft's acceleration box, clipped in the reference's path frame
(the agents fly near it).

An asymmetric box [lo, hi] (lo < 0 < hi) is replaced by its symmetric inner box u0 = min(-lo, hi): a
command inside the inner box is never clipped by the real one, so every bound holds (sound, and the price is
the asymmetry).

The sector multiplier tau_s (the LMI is linear for a fixed one) is searched in unit steps of its logarithm
and refined (golden section); every point of the search is a certificate on its own, so a search cut short
by the time budget gives a smaller region, never a wrong one (:func:`certify_region` plans the solves from
their predicted cost).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cosim.errors import InputError
from cosim.stability.loop import LoopDescription
from cosim.stability.saturation import (
    RegionProblem,
    SaturatedAxis,
    applicability,
    covered_fraction,
    describe_axis,
    history_measure,
    pad_error,
    saturated_axes,
    verify_region,
)

#: log10 of tau_s u0^2 (the sector multiplier in units of the box): where the search starts, its unit step
#: and its range. On the shipped scenarios the best value sits just above the smallest feasible one, between
#: -1.2 and 0.03, and the objective grows about linearly in tau_s above it.
TAU_START = 0.0
TAU_STEP = 1.0
TAU_RANGE = (-4.0, 4.0)
#: width of the final bracket of log10(tau_s u0^2)
TAU_TOL = 0.05
#: solves per axis that a full search never exceeds (bracket, then golden section down to TAU_TOL: 10-14)
FULL_SEARCH_SOLVES = 20


@dataclass
class RegionResult:
    """One axis' certificate: ``feasible`` only when the solve succeeded and :func:`verify_region` passed."""

    feasible: bool
    verified: bool
    worst: float
    u0: float
    values: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    v_initial: float = math.nan
    peak: float = math.nan
    fraction: float = 0.0
    solves: int = 0
    status: str = ""
    truncated: bool = False


class _OutOfSolves(Exception):
    """The search has used every solve it was allowed."""


def _search_tau(evaluate, max_solves: int) -> bool:
    """Minimise ``evaluate(lg)`` over lg = log10(tau_s u0^2) in :data:`TAU_RANGE` with at most ``max_solves``
    calls; ``True`` when the search finished, ``False`` when the cap stopped it (the best value so far stands:
    every evaluated point is a certificate on its own).

    From :data:`TAU_START`, outward in unit steps (above first: a larger multiplier is the easier problem)
    to the first feasible point; then downhill in unit steps while the value improves; then a golden section
    between the best unit point's neighbours down to :data:`TAU_TOL`. It assumes the value is unimodal over the
    unit grid, as it is on every scenario measured (the module's constants).
    """
    calls = 0
    values: dict[float, float] = {}

    def f(lg: float) -> float:
        nonlocal calls
        if lg not in values:
            if calls >= max_solves:
                raise _OutOfSolves
            calls += 1
            values[lg] = evaluate(lg)
        return values[lg]

    lo_end, hi_end = TAU_RANGE
    units = np.arange(lo_end, hi_end + 0.5 * TAU_STEP, TAU_STEP)
    try:
        best = next((float(g) for g in sorted(units, key=lambda g: (abs(g - TAU_START), -g))
                     if math.isfinite(f(g))), None)
    except _OutOfSolves:
        return False
    if best is None:  # every unit point was solved and none is feasible
        return True
    try:
        for step in (-TAU_STEP, TAU_STEP):
            moved = False
            while lo_end <= best + step <= hi_end and f(best + step) < f(best):
                best, moved = best + step, True
            if moved:  # the other side is the point just left: worse
                break
        _golden(f, max(best - TAU_STEP, lo_end), min(best + TAU_STEP, hi_end))
    except _OutOfSolves:
        return False
    return True


def _golden(f, lo: float, hi: float) -> None:
    """Golden-section search of ``f`` on [lo, hi] down to a bracket of :data:`TAU_TOL`."""
    g = (math.sqrt(5) - 1) / 2
    c, e = hi - g * (hi - lo), lo + g * (hi - lo)
    vc, ve = f(c), f(e)
    while hi - lo > TAU_TOL:
        if vc <= ve:
            hi, e, ve = e, c, vc
            c = hi - g * (hi - lo)
            vc = f(c)
        else:
            lo, c, vc = c, e, ve
            e = lo + g * (hi - lo)
            ve = f(e)


def predicted_region_solve_s(axis: SaturatedAxis) -> float:
    """Predicted wall time (s) of one solve of an axis' LMI: the dense model of
    :func:`cosim.stability.criteria.predicted_solve_s` at the size of Phi (the samples and psi)."""
    from cosim.stability.criteria import predicted_solve_s

    return predicted_solve_s(describe_axis(axis)["lmi_dimension"])


def solve_region(axis: SaturatedAxis, u0: float, x0: np.ndarray, history: str = "moving",
                 max_solves: int = FULL_SEARCH_SOLVES) -> RegionResult:
    """Certify a region of attraction for the box [-u0, u0] that covers as much of x0 as it can.

    Parameters
    ----------
    axis : SaturatedAxis
    u0 : float
        Symmetric acceleration limit (m/s^2), > 0.
    x0 : ndarray
        ``(m,)`` the initial error in the axis state (:func:`cosim.stability.saturation.pad_error`).
    history : str
        ``moving`` or ``constant``.
    max_solves : int
        LMI solves the search of the sector multiplier may use (>= 1); fewer than a full search needs give
        a smaller region, never a wrong one.

    Returns
    -------
    RegionResult
        With the verified values, V(initial history), its peak in P and the covered fraction; ``truncated``
        when the cap stopped the search.
    """
    if not (math.isfinite(u0) and u0 > 0):
        raise InputError("u0", u0, "the acceleration limit must be finite and > 0 (m/s^2)")
    if history not in ("moving", "constant"):
        raise InputError("initial.history", history, "'moving' or 'constant'")
    if not (isinstance(max_solves, int | np.integer) and max_solves >= 1):
        raise InputError("max_solves", max_solves, "an integer >= 1 (LMI solves)")
    x0 = np.asarray(x0, dtype=float)
    prob = RegionProblem(axis, x0, history)
    found: dict[float, tuple[float, dict]] = {}

    def evaluate(lg: float) -> float:
        val, vals = prob.solve(10.0 ** lg, u0)
        if not (vals and verify_region(axis, vals, u0)[0]):
            val = math.inf
        found[lg] = (val, vals)
        return val

    finished = _search_tau(evaluate, int(max_solves))
    best = min(found, key=lambda lg: found[lg][0])
    best_vals = found[best][1] if math.isfinite(found[best][0]) else {}
    solves = len(found)
    if not best_vals:
        return RegionResult(False, False, -math.inf, u0, solves=solves, truncated=not finished,
                            status="no verified certificate")
    ok, worst = verify_region(axis, best_vals, u0)
    v_init, peak = history_measure(axis, best_vals, x0, history)
    return RegionResult(ok, ok, worst, u0, best_vals, v_init, peak, covered_fraction(v_init, peak),
                        solves, "certified", truncated=not finished)


# ----- a scenario's region: the box, the initial error, the verdict per axis ------------------------------------


def envelope_box(envelope, speed_mps: float) -> dict[str, tuple[float, float]]:
    """The acceleration box per path axis (m/s^2; along, cross, vertical up) of a
    :class:`cosim.pointmass.PointMassEnvelope` at the airspeed ``speed_mps``."""
    v = np.array([float(speed_mps)])
    lo, hi = envelope.along(v)
    down, up = envelope.vertical(v)
    c = float(envelope.cross_mps2)
    return {"along": (float(lo[0]), float(hi[0])), "cross": (-c, c), "vertical": (float(down[0]), float(up[0]))}


def symmetric_limit(lo: float, hi: float) -> float | None:
    """The symmetric inner box min(-lo, hi) of [lo, hi] (m/s^2), or ``None`` when 0 is not inside it."""
    return min(-lo, hi) if lo < 0 < hi else None


def initial_errors(scenario) -> dict[str, np.ndarray]:
    """The scenario's initial error per path axis of the reference (along, cross, up): x0 = (qbar, pbar)
    ``(2n,)`` with qbar_i = q_i - c_i - q0(0), pbar_i = p_i - p0 (m, m/s)."""
    from cosim.control.guidance import path_axes

    q, p = scenario.initial_state()
    q0, p0, _u0 = scenario.reference_state(0.0)
    eq, ep = q - scenario.offsets - q0, p - p0
    chi = np.arctan2(p0[1], p0[0])
    climb = np.arctan2(-p0[2], np.hypot(p0[0], p0[1]))
    frame = [v[0] for v in path_axes(np.array([chi]), np.array([climb]))]
    return {axis: np.concatenate([eq @ e, ep @ e]) for axis, e in zip(("along", "cross", "vertical"), frame,
                                                                       strict=True)}


def certify_region(loop: LoopDescription, box: dict[str, tuple[float, float]], errors: dict[str, np.ndarray],
                   history: str = "moving", budget_s: float | None = None) -> dict[str, Any]:
    """The region of attraction of ``loop`` under the box, and whether the initial errors lie inside: a
    JSON-ready dict (``status`` certified / not_certified / skipped / not_applicable, ``reason``, ``axes``,
    ``search``).

    Parameters
    ----------
    loop : LoopDescription
        The loop (:func:`cosim.stability.saturation.applicability` says which are covered).
    box : dict
        Axis -> (lo, hi) acceleration limits (m/s^2).
    errors : dict
        Axis -> initial error x0 ``(2n,)`` (:func:`initial_errors`).
    history : str
        ``moving`` or ``constant`` (the scenario's ``initial.history``).
    budget_s : float or None
        Time budget (s) of the whole block, as of one criterion (``certificate.budget_s``); the solves per
        axis are planned from :func:`predicted_region_solve_s` (predictions only: the same scenario gets the
        same answer on any machine). ``skipped`` when not even one solve per axis fits; a search cut short
        gives a smaller region, and an axis it leaves without one is ``skipped``, not "not certified".
        ``None``: no limit.
    """
    why = applicability(loop)
    out: dict[str, Any] = {"loop": loop.summary(), "history": history,
                           "method": "Jensen + reciprocally convex functional, generalised sector condition"}
    if why is not None:
        return {**out, "status": "not_applicable", "reason": why}
    systems = {a.name: a for a in saturated_axes(loop)}
    axis_of = {name: systems.get(name, next(iter(systems.values()))) for name in box}  # identical axes: one
    limits = {name: symmetric_limit(lo, hi) for name, (lo, hi) in box.items()}
    plan = _search_plan([axis_of[k] for k, u0 in limits.items() if u0 is not None], budget_s)
    out["search"] = plan
    if plan["solves_per_axis"] < 1:
        return {**out, "status": "skipped", "reason": plan["note"]}
    axes = {name: _axis_entry(axis_of[name], box[name], u0, errors[name], history, plan["solves_per_axis"])
            for name, u0 in limits.items()}
    statuses = {a["status"] for a in axes.values()}
    status = "not_certified" if "not_certified" in statuses else "skipped" if "skipped" in statuses else "certified"
    fractions = [math.inf if a["covered_fraction"] is None else a["covered_fraction"] for a in axes.values()]
    worst = min(fractions, default=math.inf)
    certified = status == "certified"
    out.update(status=status, axes=axes, inside=bool(certified and all(a["inside"] for a in axes.values())),
               covered_fraction=None if math.isinf(worst) else worst,
               v_initial=max((a["v_initial"] for a in axes.values()), default=0.0) if certified else None)
    lacking = ", ".join(k for k, a in axes.items() if a["status"] == status)
    out["reason"] = {"certified": "every axis has a verified region",
                     "not_certified": f"no verified region on {lacking}: the LMI is infeasible at every sector "
                                      "multiplier tried (it holds the linear loop's Jensen certificate, which "
                                      "must exist first)",
                     "skipped": f"no verified region on {lacking} within the {plan['solves_per_axis']} solves "
                                f"per axis the budget allows ({plan['note']})"}[status]
    return out


def _search_plan(axes: list[SaturatedAxis], budget_s: float | None) -> dict[str, Any]:
    """Solves per axis that fit ``budget_s`` for the ``axes`` to solve, with the prediction behind them."""
    per_solve = [predicted_region_solve_s(a) for a in axes]
    round_s = sum(per_solve)  # one solve on every axis
    full = FULL_SEARCH_SOLVES
    affordable = full if budget_s is None or not axes else min(full, int(budget_s // round_s))
    if budget_s is None:
        note = "no time budget"
    elif affordable < 1:
        note = (f"one solve per axis is predicted at {round_s:.3g} s for {len(axes)} axes, over the budget of "
                f"{budget_s:g} s (certificate.budget_s)")
    else:
        note = (f"{affordable} of up to {full} solves per axis, predicted at {round_s:.3g} s for one on each of "
                f"{len(axes)} axes, fit the budget of {budget_s:g} s (certificate.budget_s)")
    return {"predicted_solve_s": per_solve, "solves_per_axis": affordable, "full_search_solves": full,
            "budget_s": budget_s, "note": note, "lmi": [describe_axis(a) for a in axes]}


def _axis_entry(axis: SaturatedAxis, box: tuple[float, float], u0: float | None, x0: np.ndarray, history: str,
                max_solves: int) -> dict[str, Any]:
    """One axis of :func:`certify_region`'s ``axes``."""
    entry: dict[str, Any] = {"box_mps2": list(box), "limit_mps2": u0}
    if u0 is None:
        return {**entry, "status": "not_certified", "inside": False, "covered_fraction": 0.0,
                "reason": "the box does not contain zero acceleration"}
    res = solve_region(axis, u0, pad_error(axis, x0), history, max_solves)
    frac = res.fraction if res.feasible else 0.0
    status = "certified" if res.feasible else ("skipped" if res.truncated else "not_certified")
    return {**entry, "status": status, "verified": res.verified, "worst_slack": res.worst if res.feasible else None,
            "v_initial": res.v_initial if res.feasible else None,
            "history_peak": res.peak if res.feasible else None,
            "covered_fraction": None if math.isinf(frac) else frac,
            "inside": bool(res.feasible and frac >= 1.0), "solves": res.solves, "search_finished": not res.truncated}


def scenario_region(scenario, envelope=None, budget_s: float | None = None, lags: dict | None = None
                    ) -> dict[str, Any]:
    """The ``region`` block of a scenario's certificate under the point-mass envelope's box at the reference
    speed, within ``budget_s`` (:func:`certify_region`); ``not_applicable`` without an envelope.

    With the aircraft's identified ``lags`` (:func:`cosim.pointmass.aircraft_lags`) the loop is the
    aircraft's (:func:`cosim.stability.loop.loop_from_scenario` ``("flown", lags=...)``), and the reference's
    region is added under ``"reference"`` for comparison (each within ``budget_s``); without, the reference's.
    """
    from cosim.stability.loop import loop_from_scenario

    if envelope is None:
        return {"status": "not_applicable", "reason": "no acceleration box (the aircraft's envelope comes from its "
                                                      "identification; reference-only runs have none)"}
    speed = float(np.linalg.norm(scenario.reference.velocity_mps))
    if speed == 0 or np.any(np.asarray(scenario.reference.acceleration_mps2) != 0):
        return {"status": "not_applicable", "reason": "needs a reference in straight unaccelerated flight"}
    box, errors = envelope_box(envelope, speed), initial_errors(scenario)
    history = scenario.initial.history

    def region_of(loop: LoopDescription) -> dict[str, Any]:
        return certify_region(loop, box, errors, history, budget_s=budget_s)

    reference = region_of(loop_from_scenario(scenario, "reference"))
    if lags is None:
        return reference
    return {**region_of(loop_from_scenario(scenario, "flown", lags=lags)), "reference": reference}


def describe_region(region: dict[str, Any]) -> str:
    """One line of a ``region`` block (:func:`scenario_region`): its status, whether the initial state is
    inside and the share of the initial error the certificate covers (for the report and the CLI)."""
    if region.get("status") != "certified":
        return f"{region.get('status')}: {region.get('reason', '')}"
    frac, v = region.get("covered_fraction"), region.get("v_initial")
    share = "all" if frac is None else f"{100 * frac:.3g} %"
    search = region.get("search") or {}
    cut = any(not a.get("search_finished", True) for a in (region.get("axes") or {}).values())
    return (("initial state inside" if region.get("inside") else "initial state outside")
            + f" (V = {'-' if v is None else format(v, '.4g')}; the certificate covers {share} of the initial error"
            + (f"; the search was cut short by the budget: {search['note']})" if cut else ")"))


def region_rows(region: dict[str, Any]) -> list[tuple[str, str]]:
    """``(label, line)`` per loop of a ``region`` block: the aircraft's and, when given, the reference's
    (for the report and the CLI); none when the block has no status."""
    if not region.get("status"):
        return []
    title = "region of attraction under saturation"
    ref = region.get("reference")
    if not ref:
        return [(title, describe_region(region))]
    return [(f"{title} (aircraft's loop)", describe_region(region)),
            (f"{title} (reference's loop)", describe_region(ref))]
