"""Certify a loop with every criterion: the :class:`CertificateReport` a run, ``cosim certify`` and a sweep share.

:func:`certify_loop` runs each criterion on a :class:`~cosim.stability.loop.LoopDescription`, the exact
constant-delay margin of its characteristic equation, and, for the literal law, the steady offset it leaves
(THEORY.md 6): the homogeneous part of the literal loop is the compensated one (every certificate is of
that part), and the moving reference adds the bounded input -p0 sum_j a_ij tau_ij(t) to agent i:

* constant shared delay tau, continuous law: the offset is the equilibrium of the error system,
  (L + alpha I) qbar = -D 1 |p0| tau along the track (one number per agent);
* any delay signal: the vector small-gain bound |qbar_i| <= N_i ((I - M)^-1 F)_i with F_i = deg_i |p0| age_max
  (the largest message age), an ultimate bound on the along-track error, when the small-gain radius is < 1.

Soundness guard: a certificate of a loop with a continuous law covers the constant shared delays in its
bound, so no criterion may certify beyond the exact margin; a violation is listed (and would be a bug).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cosim.stability.certificate import Certificate
from cosim.stability.criteria import CRITERIA, Criterion, Options, SmallGain
from cosim.stability.loop import LoopDescription
from cosim.stability.margin import ExactMargin, loop_margin
from cosim.stability.sampled import sampled_margin
from cosim.stability.smallgain import spectral_radius


@dataclass(frozen=True)
class CertificateReport:
    """Every criterion's certificate of one loop, its exact margin, and the literal law's offsets.

    Attributes
    ----------
    loop : LoopDescription
    certificates : dict
        Criterion name -> :class:`Certificate`.
    margin : ExactMargin or None
    literal : dict or None
        The literal law's offsets (module docstring), else None.
    soundness_violations : list of str
    time_s : float
    """

    loop: LoopDescription
    certificates: dict[str, Certificate]
    margin: ExactMargin | None
    literal: dict[str, Any] | None = None
    soundness_violations: list[str] = field(default_factory=list)
    time_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)
    #: the margin of the law as flown, sampled and held (:mod:`cosim.stability.sampled`); None: not computed
    sampled_margin: ExactMargin | None = None

    @property
    def certified_by(self) -> list[str]:
        return [n for n, c in self.certificates.items() if c.certified]

    @property
    def verdict(self) -> str:
        """``certified`` when some criterion certifies the loop, else ``not certified`` (with why)."""
        return "certified" if self.certified_by else "not certified"

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready; keeps the legacy keys (``criteria.<name>.feasible``, ``max_delay_s``, ``exact_margin_s``)."""
        lp = self.loop
        m = self.margin
        out: dict[str, Any] = {
            "loop": lp.describe(),
            "topology": lp.topology.name, "n": lp.n, "alpha": lp.alpha, "gamma": lp.gamma,
            "d": lp.network_delay_s, "rho": lp.rate if lp.rate is not None else None,
            "criteria": {name: c.to_dict() for name, c in self.certificates.items()},
            "certified_by": self.certified_by,
            "exact_margin_s": None if m is None else m.json_value,
            "exact_margin": None if m is None else m.to_dict(),
            "exact_margin_sampled_s": None if self.sampled_margin is None else self.sampled_margin.json_value,
            "exact_margin_sampled": None if self.sampled_margin is None else self.sampled_margin.to_dict(),
            "soundness_violations": list(self.soundness_violations),
            "literal": self.literal,
            "time_s": round(self.time_s, 3),
        }
        if lp.constant_delay_s is not None and m is not None:
            out["constant_delay_s"] = lp.constant_delay_s
            out["constant_delay_stable"] = bool(lp.constant_delay_s < m.value_s) if not m.lower_bound else None
        out.update(self.extra)
        return out


def certify_loop(loop: LoopDescription, criteria: tuple[Criterion, ...] = CRITERIA,
                 options: Options = Options()) -> CertificateReport:
    """Run every criterion on the loop, its exact margin and the literal law's offsets."""
    t0 = time.perf_counter()
    certs = {c.name: c.certify(loop, options) for c in criteria}
    margin = loop_margin(loop)
    held = sampled_margin(loop, _scan_length_s(loop), margin, options.budget_s)
    violations = _soundness(loop, certs, held if loop.hold_s > 0 else margin)
    literal = literal_offsets(loop) if loop.law == "literal" else None
    return CertificateReport(loop, certs, margin, literal, violations, time.perf_counter() - t0, sampled_margin=held)


def _scan_length_s(loop: LoopDescription) -> float:
    """How far the held law's margins are scanned (s): twice the loop's delay bound, 1 s at least -- what a
    scenario needs to know is whether it has room."""
    return max(1.0, 2.0 * (loop.effective_max_delay_s or 0.0))


def _delay_on_top_s(loop: LoopDescription) -> float:
    """What the loop adds to the network delay before a constant-delay margin applies (s): nothing for a held
    law (its sampled margin has the hold and the packet age in it), else its jitter and packet age."""
    return 0.0 if loop.hold_s > 0 else (loop.effective_delay_s(0.0) or 0.0)


def _soundness(loop: LoopDescription, certs: dict[str, Certificate], margin: ExactMargin | None) -> list[str]:
    """The criteria whose certified bound exceeds the exact margin of the loop (the sampled one for a held law:
    a constant delay is one signal of every class the criteria certify)."""
    if margin is None or margin.lower_bound or math.isinf(margin.value_s):
        return []
    # the certified network delay bound must not exceed the shared constant-delay margin (minus the delays the
    # loop adds on top of the network's)
    extra = _delay_on_top_s(loop)
    out = []
    for name, c in certs.items():
        claimed = c.bound.as_seconds() if c.bound.kind in ("value", "every", "at_least") else 0.0
        if c.certified:
            claimed = max(claimed, loop.network_delay_s)
        if claimed + extra > margin.value_s * (1 + 1e-3):
            out.append(name)
    return out


def literal_offsets(loop: LoopDescription) -> dict[str, Any]:
    """The literal law's steady along-track offsets (module docstring)."""
    top = loop.topology
    speed = loop.reference_speed_mps
    deg = top.degrees
    out: dict[str, Any] = {"reference_speed_mps": speed}
    tau = loop.constant_delay_s
    if tau is not None and loop.hold_s == 0 and loop.semantics == "ideal":
        lap = top.laplacian + loop.alpha * np.eye(top.n)
        out["constant_delay_offset_m"] = (-np.linalg.solve(lap, deg * speed * tau)).tolist()
        out["constant_delay_s"] = tau
    age = (loop.effective_max_delay_s or 0.0) - loop.hold_s
    out["bound_m"], out["bound_note"] = None, "no bound: the small-gain radius of the loop is not below 1"
    try:
        m, verified, n_y = SmallGain().gains(loop)[0]  # the along-track axis
    except ValueError:  # no deterministic delay bound
        out["bound_note"] = "no bound: the loop has no deterministic delay bound"
        return out
    if verified and spectral_radius(m) < 1:
        w = np.linalg.solve(np.eye(top.n) - m, deg * speed * age)  # input magnitudes W <= M W + F
        out["bound_m"] = (n_y * w).tolist()
        out["bound_note"] = ("ultimate bound on |along-track error| for any delay signal up to the largest message "
                             f"age {age:.4g} s (vector small gain)")
    return out


# ----- entry points: a scenario, a topology and gains, the paper's Table 2 ------------------------------------

_CACHE: dict[tuple, CertificateReport] = {}


def _cached(loop: LoopDescription, criteria: tuple[Criterion, ...], options: Options) -> CertificateReport:
    """Sweeps certify the same loop once per seed: keep the reports of this process (the loop is hashable
    through its description)."""
    import json

    described = {k: v for k, v in loop.describe().items() if k not in ("topology", "label", "summary")}
    key = (json.dumps(described, sort_keys=True, default=str), loop.topology.adjacency.tobytes(),
           tuple(c.name for c in criteria), options)
    if key not in _CACHE:
        if len(_CACHE) >= 256:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = certify_loop(loop, criteria, options)
    return _CACHE[key]


def certify_scenario(scenario, budget_s: float | None = None, max_delay: bool | None = None,
                     rel_tol: float = 1e-2, criteria: list[str] | None = None,
                     lags: dict | None = None, envelope=None, couplings: tuple = ()) -> dict[str, Any]:
    """The certificate of the loop a scenario flies (:func:`cosim.stability.loop.loop_from_scenario`), as a
    JSON-ready dict; with ``model = "both"`` also the reference run's loop under ``"reference"``, and with the
    aircraft's identified response per axis (``lags``, :func:`cosim.pointmass.aircraft_lags`) the aircraft's
    loop under ``"aircraft"`` (the same network and hold, the lags and dead times, the lead compensation).
    With the point-mass envelope (``envelope``, :class:`cosim.pointmass.PointMassEnvelope`) the ``"region"``
    block is the certified region of attraction under its acceleration box and whether the initial state lies
    inside (:func:`cosim.stability.region.scenario_region`; ``not_applicable`` without an envelope). With the
    identified couplings between the axes (``couplings``, :func:`cosim.pointmass.coupling_lags`) the aircraft
    block also has ``exact_margin_coupled``, the continuous-time law's margin with them
    (:mod:`cosim.stability.coupled`), and ``exact_margin_coupled_sampled``, that of the law held at the control
    rate with them (:func:`cosim.stability.sampled.sampled_coupled_margin`: the loop as flown); the certificate
    ``aircraft_margin_coupled_s`` and ``aircraft_margin_coupled_sampled_s``.

    The budget, criteria and search come from the scenario's ``[certificate]`` section unless given.
    """
    from cosim.stability.criteria import by_name
    from cosim.stability.loop import loop_from_scenario

    cfg = scenario.certificate
    options = Options(cfg.budget_s if budget_s is None else budget_s,
                      cfg.max_delay if max_delay is None else max_delay, rel_tol=rel_tol)
    chosen = by_name(criteria if criteria is not None else cfg.criteria)
    flown = loop_from_scenario(scenario, "flown")
    out = _cached(flown, chosen, options).to_dict()
    out["topology"] = out["loop"]["topology"] = flown.topology.name  # one graph may be spelt several ways
    out["delay_kind"] = scenario.delay.kind
    out["budget_s"] = options.budget_s
    keys = ("loop", "criteria", "certified_by", "exact_margin_s", "exact_margin", "exact_margin_sampled_s",
            "exact_margin_sampled", "literal")
    if scenario.model == "both":
        ref = _cached(loop_from_scenario(scenario, "reference"), chosen, options).to_dict()
        out["reference"] = {k: ref[k] for k in keys}
    if lags is not None:
        out.update(_aircraft(loop_from_scenario(scenario, "flown", lags=lags), couplings, chosen, options, keys))
    if any(f.kind in GRAPH_FAULTS for f in scenario.faults):
        out["graphs"] = graphs_in_force(scenario, flown, chosen, options)
        out["graphs_note"] = GRAPHS_NOTE
    out["region"] = _region(scenario, envelope, options.budget_s, lags)
    refuted = (out.get("aircraft") or {}).get("refuted_by_couplings")
    if refuted and out["region"].get("status") not in (None, "not_applicable", "error"):
        # the region holds the per-axis loop's Jensen certificate: with the couplings that loop is not the one flown
        out["region"] = {"status": "not_applicable", "reason": refuted, "reference": out["region"].get("reference")}
    return out


def _aircraft(craft_loop: LoopDescription, couplings: tuple, chosen, options: Options, keys: tuple[str, ...]
              ) -> dict[str, Any]:
    """The aircraft's block of :func:`certify_scenario` and its top-level margins. With couplings, a certificate
    of the axes alone that a constant delay inside its bound refutes (the three-axis loop's exact margin is
    below it) is withdrawn: ``certified_by`` is emptied, the criteria that certified the axes alone are kept
    under ``certified_by_axes_alone`` and ``refuted_by_couplings`` says why; one that stands has
    ``couplings_note`` (:data:`COUPLINGS_NOTE`)."""
    craft = _cached(craft_loop, chosen, options).to_dict()
    block = {k: craft[k] for k in keys}
    out: dict[str, Any] = {"aircraft": block, "aircraft_margin_s": craft["exact_margin_s"],
                           "aircraft_margin_sampled_s": craft["exact_margin_sampled_s"]}
    if not couplings:
        return out
    coupled, held = _coupled(craft_loop, couplings, craft["exact_margin"], options.budget_s)
    block["exact_margin_coupled"], block["exact_margin_coupled_sampled"] = coupled, held
    out["aircraft_margin_coupled_s"] = None if coupled is None else coupled["value_s"]
    out["aircraft_margin_coupled_sampled_s"] = None if held is None else held["value_s"]
    reason = _refutation(craft_loop, coupled, held)
    if reason and block["certified_by"]:
        block["certified_by_axes_alone"], block["certified_by"] = block["certified_by"], []
        block["refuted_by_couplings"] = reason
    elif block["certified_by"]:
        block["couplings_note"] = COUPLINGS_NOTE
    return out


#: what a per-axis certificate of the aircraft's loop with couplings does not cover
COUPLINGS_NOTE = ("the criteria certify each axis alone; the identified couplings between the axes are covered by "
                  "the exact constant-delay margin of the three axes only (exact_margin_coupled_sampled, "
                  "exact_margin_coupled), not for time-varying delays")


def _refutation(loop: LoopDescription, coupled: dict[str, Any] | None, held: dict[str, Any] | None) -> str | None:
    """Why no certificate of the aircraft's loop with its couplings can exist at the loop's delay bound, or None:
    its exact constant-delay margin (the held law's for a held loop, where its scan was not cut short) lies
    inside the bound, and a constant delay is one signal of every class the criteria certify."""
    exact, how = (held, "with the law held at the control rate") if loop.hold_s > 0 else (
        coupled, "(continuous-time law)")
    if exact is None or exact["lower_bound"] or exact["infinite"]:
        return None
    margin = exact["value_s"]
    if loop.network_delay_s + _delay_on_top_s(loop) <= margin * (1 + 1e-3):
        return None
    return (f"the criteria certify the axes alone: with the identified couplings between them the aircraft's loop "
            f"{how} loses stability at a constant delay of {margin:.3g} s, inside the delay bound "
            f"{loop.network_delay_s:g} s, so no certificate of the loop as flown exists there")


def _coupled(craft: LoopDescription, couplings: tuple, per_axis: dict[str, Any] | None, budget_s: float
             ) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    """The margins of the aircraft's loop ``craft`` with the ``couplings`` between its axes, as dicts: the
    continuous-time law's (:func:`cosim.stability.coupled.coupled_margin`) and the law's held at the control
    rate, as flown (:func:`cosim.stability.sampled.sampled_coupled_margin`; None where it is not computed).
    Both None where the per-axis margin is not computed."""
    from cosim.stability.coupled import coupled_margin
    from cosim.stability.sampled import sampled_coupled_margin

    if not per_axis:
        return None, None
    axes = math.inf if per_axis["infinite"] else float(per_axis["value_s"])
    continuous = coupled_margin(craft.topology, craft.alpha, craft.gamma, craft.lags, couplings, float(craft.lead_s),
                                axes)
    held = sampled_coupled_margin(craft, couplings, _scan_length_s(craft), continuous, budget_s)
    return continuous.to_dict(), None if held is None else held.to_dict()


#: fault kinds that change the graph the law runs on
GRAPH_FAULTS = ("uav_loss", "link_down", "topology_switch")
GRAPHS_NOTE = ("the fault timeline changes the graph: each graph in force is certified on its own (the UAVs "
               "left, the links up); no certificate covers the switching between graphs, nor the transient "
               "after a change while receivers still hold data up to network.stale_timeout_s old")


def describe_graph(row: dict[str, Any]) -> tuple[str, str]:
    """(which graph, verdict) of one row of :func:`graphs_in_force`, for the CLI and the report; UAVs from 1."""
    uavs = ", ".join(str(i + 1) for i in row.get("agents", [])) or "none"
    which = f"graph in force {row['start_s']:g}-{row['end_s']:g} s (UAVs {uavs})"
    if row.get("status") == "certified":
        return which, "certified by " + ", ".join(row.get("certified_by") or [])
    verdict = row.get("reason") or "certified by no criterion"
    return which, verdict + (f" ({row['loop']})" if row.get("loop") else "")


def graphs_in_force(scenario, flown: LoopDescription, criteria: tuple[Criterion, ...],
                    options: Options) -> list[dict[str, Any]]:
    """The certificate of each graph the fault timeline puts in force (:meth:`FaultTimeline.graphs`).

    Each is the flown loop on the UAVs not lost, with the links up in that interval; the pinning keeps
    the law's k_i = deg_i + alpha of the graph in force (the law uses the neighbours it hears). A directed
    graph (a one-way outage) is reported ``not_applicable``: every criterion here is written for
    undirected graphs.
    """
    from dataclasses import replace

    from cosim.network.faults import FaultTimeline, loss_probability_bound
    from cosim.network.topology import Topology

    rows = []
    for g in FaultTimeline.from_scenario(scenario).graphs():
        keep = [i for i in range(flown.n) if i not in g.lost]
        row: dict[str, Any] = {"start_s": g.start_s, "end_s": g.end_s, "agents": keep, "lost": list(g.lost),
                               "components": [list(c) for c in g.components]}
        if not keep:
            rows.append({**row, "status": "not_applicable", "reason": "no UAV left"})
            continue
        if not g.symmetric:
            rows.append({**row, "status": "not_applicable",
                         "reason": "a one-way outage makes the graph directed; the criteria need undirected graphs"})
            continue
        adj = g.adjacency[np.ix_(keep, keep)]
        loop = replace(flown, topology=Topology(adj, f"{flown.topology.name} in force from {g.start_s:g} s"),
                       loss_probability=loss_probability_bound(scenario, g.start_s, g.end_s)
                       if flown.semantics == "packet" else 0.0)
        rep = _cached(loop, criteria, options).to_dict()
        status = "certified" if rep["certified_by"] else "not_certified"
        rows.append({**row, "status": status, "certified_by": rep["certified_by"],
                     "exact_margin_s": rep["exact_margin_s"], "loop": rep["loop"]["summary"]})
    return rows


def _region(scenario, envelope, budget_s: float | None, lags: dict | None) -> dict[str, Any]:
    """The region block; a failure of its solver costs this block only."""
    from cosim.stability.region import scenario_region

    try:
        return _clean(scenario_region(scenario, envelope, budget_s, lags))
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:  # a bug: the run exits 1 (results.py)
        return {"status": "error", "reason": f"the region's computation failed: {type(exc).__name__}: {exc}"}


#: the loop's delay when ``certify_topology`` is asked for d* only (s)
NOMINAL_DELAY_S = 0.5


def certify_topology(topology, alpha: float, gamma: float, rho: float, d: float | None = None,
                     criteria: list[str] | tuple[str, ...] | None = None, *, budget_s: float | None = None,
                     max_delay: bool = True, rel_tol: float = 2e-3, roots: bool = True, law: str = "compensated",
                     per_link: bool = False) -> dict[str, Any]:
    """Certificates of the ideal loop (double integrators, ideal network, continuous law) on ``topology``
    with gains ``alpha, gamma`` and delays ``0 <= tau <= d``, ``tau' <= rho``: a JSON-ready dict.

    Without ``d`` each criterion is asked for its d* only (``feasible`` is then ``None``).
    """
    from cosim.errors import InputError
    from cosim.stability.criteria import by_name
    from cosim.stability.error_system import check_gains, symmetry_blocks
    from cosim.stability.loop import ideal_loop
    from cosim.stability.margin import consensus_rightmost_roots

    alpha, gamma = check_gains(alpha, gamma)
    rho, d = check_delay_class(rho, d)
    if not hasattr(topology, "adjacency"):
        raise InputError("topology", type(topology).__name__, "must be a cosim.network.topology.Topology")
    # without d: the loop at a nominal 0.5 s, from which each criterion's search for d* starts
    loop = ideal_loop(topology, alpha, gamma, d if d is not None else NOMINAL_DELAY_S, rho, law=law,
                      per_link=per_link)
    report = certify_loop(loop, by_name(criteria), Options(budget_s, max_delay or d is None, rel_tol=rel_tol))
    out = report.to_dict()
    out["regular"] = topology.is_regular()
    out["rho"] = rho
    out["d"] = d
    if d is None:  # the question is d* alone: nothing of the nominal loop the search starts from is reported
        for entry in out["criteria"].values():
            if entry["status"] in ("certified", "not_certified"):
                bound = entry["bound"]
                some = bound["kind"] == "every" or (bound["value_s"] or 0.0) > 0
                entry["status"] = "certified" if some else "not_certified"
                entry["reason"] = (f"d* search at rate <= {rho:g}: " + (
                    "every delay bound" if bound["kind"] == "every" else
                    f"every d up to at least {bound['value_s']:.4g} s (where the search stops)"
                    if bound["kind"] == "at_least" else
                    f"every d below {bound['value_s']:.4g} s" if some else "no delay bound > 0"))
            entry["feasible"], entry["delay_s"], entry["decay_rate_per_s"] = None, None, None
            entry["verified"] = None  # the numpy re-check was of the nominal loop, not of d*
        out["loop"]["summary"] = out["loop"]["summary"].split("; delay in")[0] + (
            f"; delay bound searched (d*), rate <= {rho:g}")
    if d is not None and report.margin is not None:
        out["constant_delay_d_stable"] = bool(d < report.margin.value_s)
    if roots:
        blocks = symmetry_blocks(topology, alpha, gamma)
        taus = [0.0] + ([d] if d is not None else [])
        out["rightmost_root"] = [
            {"tau_s": tau, **consensus_rightmost_roots(topology, alpha, gamma, tau, 1, blocks)[0]} for tau in taus
        ] if max(b.size for b in blocks) <= 6 and law != "velocity_predict" else None
    return _clean(out)


def check_delay_class(rho, d, fields: tuple[str, str] = ("rho", "d")):
    """``(rho, d)`` validated: rho in [0, 1), d (if given) in (0, DELAY_MAX_S] (:mod:`cosim.limits`)."""
    from cosim.limits import DELAY_MAX_S, check_range

    rho = check_range(fields[0], rho, 0.0, 1.0, "(the delay-rate bound)", high_open=True)
    if d is not None:
        d = check_range(fields[1], d, 0.0, DELAY_MAX_S, "s (the delay bound)", low_open=True)
    return rho, d


def _clean(obj: Any) -> Any:
    """JSON-safe copy: numpy scalars to Python, non-finite floats to ``None``."""
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def json_default(o: Any) -> Any:
    """``json.dumps(default=...)`` helper for numpy scalars."""
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(type(o).__name__)


#: (d, rho, the paper's "LMI feasible?") from its Table 2.
PAPER_TABLE_ROWS = ((0.5, 0.3, True), (0.7, 0.5, True), (1.0, 0.6, False), (1.2, 0.7, False))


TABLE_KEYS = ("status", "feasible", "max_delay_s", "unbounded", "bound", "verified")


def paper_table(rel_tol: float = 5e-3) -> list[dict[str, Any]]:
    """The paper's Table 2 (its graph, alpha = gamma = 1, the ideal loop) beside each criterion's verdict at
    ``(d, rho)`` and ``d*(rho)``; every row also carries the exact constant-delay margin."""
    from cosim.network.topology import paper

    top = paper()
    rows = []
    for d, rho, claim in PAPER_TABLE_ROWS:
        res = certify_topology(top, 1.0, 1.0, rho, d, rel_tol=rel_tol, roots=False, budget_s=None)
        rows.append({
            "d": d, "rho": rho, "paper_claim": claim,
            "criteria": {c: {k: e.get(k) for k in TABLE_KEYS} for c, e in res["criteria"].items()},
            "exact_margin_s": res["exact_margin_s"],
            "soundness_violations": res["soundness_violations"],
        })
    return rows
