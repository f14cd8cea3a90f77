"""The HTML report of a run: one self-contained file (figures as base64 PNG, CSS inline, no URLs).

:func:`write_report` renders ``report.html`` from a :class:`~cosim.results.RunResult` and writes the
Tacview recording ``flight.acmi`` next to it. The page holds, in order: a banner with each model's
outcome, the blocking events and the exit code (coloured by the worst finding), the run's status (a
prominent box when it diverged or failed), what the paper claims against what this run shows, the
events (a table and a timeline figure, so that they read without JavaScript), the animated replay
(:mod:`cosim.report.replay`, plotly with its library inlined; ``replay=False`` leaves it out), the
scenario's key parameters, the stability certificate, the summary metrics and the figures of
:mod:`cosim.report.plots`.

A Content-Security-Policy in the page's head lets it load nothing from anywhere (images only as data
URIs, scripts and styles only inline): the report is self-contained by construction, and a browser
refuses, and reports, any attempt of a script to fetch something.
"""

from __future__ import annotations

import base64
import io
import json
import math
import sys
import warnings
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
from jinja2 import Environment, PackageLoader, StrictUndefined, select_autoescape
from markupsafe import Markup

from cosim import outcomes
from cosim.metrics import pairwise_distances, settling_time
from cosim.report import plots
from cosim.results import RunResult, to_jsonable
from cosim.stability.margin import describe_margin
from cosim.stability.region import region_rows
from cosim.stability.report import describe_graph

#: Resolution of the embedded figures (dots per inch).
DPI = 90

# ----- what the paper states (formation-consensus-delays.txt), for the claims-vs-run notes --------
PAPER_OFFSETS_M = np.array([[0.0, 50.0, 0.0], [0.0, -50.0, 0.0], [50.0, 0.0, 0.0]])
PAPER_SPACING_M = 50.0
#: "The convergence time for the drone formation is approximately 30 seconds" (its V-shape graph).
PAPER_CONVERGENCE_S = 30.0
#: Table 3, average convergence time (s) by topology (3 UAVs, same delay bounds).
PAPER_TABLE3_S = {"complete": 15.0, "path": 40.0, "paper": 30.0, "star": 25.0}
#: Table 2, LMI feasibility at (d, rho).
PAPER_TABLE2 = {(0.5, 0.3): True, (0.7, 0.5): True, (1.0, 0.6): False, (1.2, 0.7): False}

CRITERIA_LABELS = {
    "paper": "Paper's LMI, as printed",
    "delay_independent": "Delay-independent (Lyapunov-Krasovskii)",
    "jensen": "Jensen + reciprocally convex",
    "wirtinger": "Wirtinger + reciprocally convex",
    "small_gain": "Vector small gain (any delay rate)",
}

METRIC_LABELS = {
    "final_time_s": "final time (s)",
    "final_formation_error_m": "final formation error |q_i - c_i - q0| (m)",
    "final_speed_error_mps": "final speed error |p_i - p0| (m/s)",
    "final_along_track_error_m": "final along-track error (m)",
    "max_formation_error_m": "largest formation error (m)",
    "convergence_time_s": "convergence time to the tolerance (s)",
    "convergence_time_1pct_s": "1 % convergence time of the error vector (s)",
    "final_rms_formation_error_m": "RMS formation error over the last 30 s (m)",
}
DEVIATION_LABELS = {
    "max_m": "largest |q_JSBSim - q_ref| (m)",
    "rms_m": "RMS |q_JSBSim - q_ref| (m)",
    "max_time_s": "time of the largest deviation (s)",
    "max_agent": "UAV with the largest deviation",
    "per_agent_max_m": "largest deviation per UAV (m)",
    "window_s": "compared from - to (s)",
}


# ----- formatting -------------------------------------------------------------------------------
def fmt(value: Any, none: str = "—") -> str:
    """A value for a table cell: 4 significant digits, lists joined, None as ``none``."""
    if value is None:
        return none
    if isinstance(value, bool | np.bool_):
        return "yes" if value else "no"
    if isinstance(value, int | np.integer):
        return str(int(value))
    if isinstance(value, float | np.floating):
        v = float(value)
        if not np.isfinite(v):
            return "unbounded" if v > 0 else ("NaN" if np.isnan(v) else "-inf")
        return f"{v:.4g}"
    if isinstance(value, list | tuple | np.ndarray):
        items = list(np.asarray(value, dtype=object).ravel()) if isinstance(value, np.ndarray) else list(value)
        if not items:
            return "none"
        if len(items) > 12:
            return f"{len(items)} values: " + ", ".join(fmt(v) for v in items[:6]) + ", …"
        return ", ".join(fmt(v) for v in items)
    if isinstance(value, dict):
        return "; ".join(f"{k}: {fmt(v)}" for k, v in value.items())
    return str(value)


def fmt_per_agent(values: Any) -> str:
    """Per-UAV list: every value for a few UAVs, else max (which UAV) and median."""
    if not isinstance(values, list | tuple | np.ndarray) or len(values) == 0:
        return fmt(values)
    arr = np.asarray(values, dtype=float)
    if len(arr) <= 6:
        return ", ".join(f"UAV {i + 1}: {fmt(v)}" for i, v in enumerate(arr))
    if not np.isfinite(arr).any():
        return "NaN for every UAV"
    k = int(np.nanargmax(np.abs(arr)))
    return f"largest {fmt(arr[k])} (UAV {k + 1}), median {fmt(float(np.nanmedian(arr)))}"


def figure_to_data_uri(fig) -> str:
    """PNG data URI of ``fig``; the figure is closed (cleared, and dropped by pyplot if it knew it)."""
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=DPI, metadata={"Software": None})
    finally:
        if "matplotlib.pyplot" in sys.modules:
            sys.modules["matplotlib.pyplot"].close(fig)
        fig.clf()
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


# ----- page content -----------------------------------------------------------------------------
@dataclass
class Note:
    """One "paper claims vs this run" item; ``verdict`` is 'holds', 'does not hold' or 'see text'."""

    topic: str
    claim: str
    run: str
    verdict: str


@dataclass
class FigureView:
    title: str
    caption: str
    src: str | None = None
    error: str | None = None
    wide: bool = True


@dataclass
class Table:
    header: list[str]
    rows: list[list[str]] = field(default_factory=list)
    title: str = ""


def status_view(result: RunResult) -> dict[str, Any]:
    st = result.status
    n = result.reference.n_agents
    head = st.kind.upper()
    if st.time_s is not None:
        head += f" at t = {st.time_s:.2f} s" if not st.ok else f" (t = {st.time_s:.2f} s)"
    if st.agent is not None:
        head += " — " + (f"UAV {st.agent + 1} (agent index {st.agent})" if 0 <= st.agent < n else f"agent {st.agent}")
    return {"ok": st.ok, "kind": st.kind, "headline": head, "reason": st.reason, "advice": st.advice}


def scenario_table(result: RunResult) -> Table:
    sc = result.scenario
    topo = sc.build_topology()
    deg = topo.degrees
    d = sc.delay
    rows = [
        ("name", sc.name), ("description", sc.description or "—"), ("seed", sc.seed),
        ("model", sc.model + ("" if result.jsbsim is not None else " (no JSBSim run in this result)")),
        ("duration (s)", sc.duration_s),
        ("UAVs", f"{sc.agents.count} × {sc.agents.aircraft}"),
        ("topology", f"{sc.topology.kind} ({len(topo.edges)} edges, degrees {fmt(deg.min())}–{fmt(deg.max())})"),
        ("gains alpha, gamma", f"{fmt(sc.control.alpha)}, {fmt(sc.control.gamma)}"),
        ("formation law", sc.control.law),
        ("control rate (Hz)", sc.control.control_rate_hz),
        ("reference q0(0) (m, NED)", sc.reference.position_m),
        ("reference velocity p0 (m/s, NED)", sc.reference.velocity_mps),
        ("reference acceleration u0 (m/s², NED)", sc.reference.acceleration_mps2),
        ("delay", f"{d.kind}" + (", per link" if d.per_link else ", shared by all links")
         + (f", value {fmt(d.constant_value_s)} s" if d.kind == "constant" else "")),
        ("delay bound d (s), rate bound rho", f"{fmt(d.max_delay_s)}, {fmt(d.max_rate)}"),
        ("initial states", f"{sc.initial.kind}, relative to {sc.initial.relative_to}"),
        ("network", f"{sc.network.semantics}, broadcast {fmt(sc.network.broadcast_rate_hz)} Hz, "
                    f"loss {fmt(sc.network.loss_probability)}"),
        ("FDM rate (Hz)", sc.flight.fdm_rate_hz),
        ("frame origin (lat, lon deg)", f"{fmt(sc.flight.origin_latitude_deg)}, {fmt(sc.flight.origin_longitude_deg)}"),
        ("limits", f"bank ≤ {fmt(sc.flight.max_bank_deg)}°, load factor {fmt(sc.flight.min_load_factor)}–"
                   f"{fmt(sc.flight.max_load_factor)}, altitude ≥ {fmt(sc.flight.min_altitude_m)} m, "
                   f"separation ≥ {fmt(sc.flight.safety_distance_m)} m"),
        ("reference step, output rate", f"{fmt(sc.integration.dt_s)} s, {fmt(sc.integration.output_rate_hz)} Hz"),
    ]
    if _air_moves(sc):
        rows.append(("wind", _wind_text(sc.environment)))
    return Table(["parameter", "value"], [[k, fmt(v)] for k, v in rows])


def _air_moves(sc) -> bool:
    """Whether the scenario's air moves (steady wind, turbulence or gusts); still air adds no row or figure."""
    env = getattr(sc, "environment", None)
    return env is not None and not env.still


def _wind_text(env) -> str:
    """The scenario table's wind row: steady wind (and shear), turbulence, gusts."""
    parts = [f"{fmt(math.hypot(*env.wind_ned_mps))} m/s towards NED ({fmt(env.wind_ned_mps)})"]
    if env.shear.kind != "none":
        parts.append(f"{env.shear.kind} shear, reference height {fmt(env.shear.reference_height_m)} m")
    if env.turbulence_w20_mps > 0:
        parts.append(f"{env.turbulence_class} turbulence ({env.turbulence_model}, W20 "
                     f"{fmt(env.turbulence_w20_mps)} m/s = {fmt(env.turbulence_w20_mps * 3600 / 1852)} kt)")
    if env.gusts:
        parts.append(f"{len(env.gusts)} 1-cosine gust(s)")
    return "; ".join(parts)


def offsets_table(result: RunResult, limit: int = 12) -> Table:
    c = result.scenario.offsets
    rows = [[f"UAV {i + 1}", *(fmt(x) for x in c[i])] for i in range(min(len(c), limit))]
    if len(c) > limit:
        rows.append([f"… {len(c) - limit} more", "", "", ""])
    return Table(["", "north (m)", "east (m)", "down (m)"], rows, "Formation offsets c_i")


def _as_dict(info: Any) -> dict[str, Any]:
    """A criterion's entry as a dict (None -> empty; a bare value -> ``{"value": ...}``)."""
    if info is None:
        return {}
    return dict(info) if isinstance(info, dict) else {"value": info}


def _bound_text(info: dict[str, Any]) -> str:
    """The d* cell from a criterion's typed bound."""
    b = info.get("bound") or {}
    kind, value = b.get("kind"), b.get("value_s")
    if kind == "every":
        return "every d"
    if kind in ("value", "at_least") and value is not None:
        return (">= " if kind == "at_least" else "") + fmt(value)
    return "—"


def _criteria_table(criteria: dict[str, Any], title: str) -> Table:
    rows = []
    for name, info in criteria.items():
        info = _as_dict(info)
        rows.append([CRITERIA_LABELS.get(name, name), str(info.get("status", "—")).replace("_", " "),
                     _bound_text(info), fmt(info.get("decay_rate_per_s")), fmt(info.get("verified")),
                     str(info.get("reason", ""))])
    return Table(["criterion", "status", "d* (s)", "guaranteed decay at d (1/s)", "verified", "why"], rows, title)


def _margin_rows(cert: dict[str, Any]) -> list[list[str]]:
    m = cert.get("exact_margin") or {}
    if not m:
        return []
    rows = [["exact constant-delay margin", describe_margin(m)], ["  which delay", str(m.get("label", ""))]]
    held = cert.get("exact_margin_sampled")
    if held:
        rows += [["exact margin as flown", describe_margin(held)], ["  which delay", str(held.get("label", ""))]]
    return rows


def certificate_view(cert: dict[str, Any] | None) -> dict[str, Any] | None:
    """The certificate section: the loop certified, each criterion's status, bound and reason, the exact
    margin with what it covers, the literal law's offsets; the raw JSON stays available on the page."""
    if cert is None:
        return None
    if "error" in cert:
        return {"criteria": Table(["", ""], [["certificate failed", str(cert["error"])]]),
                "other": Table(["", ""], []), "raw": json.dumps(to_jsonable(cert), indent=1), "reference": None,
                "aircraft": None}
    loop = cert.get("loop") or {}
    other = [["loop certified", str(loop.get("summary", ""))],
             ["delay bound the law's neighbour terms see (s)", fmt(loop.get("effective_max_delay_s"))
              if loop.get("effective_max_delay_s") is not None else "none (losses without a bound)"],
             ["rate-bounded", fmt(loop.get("rate_bounded"))],
             ["certified by", ", ".join(cert.get("certified_by") or []) or "no criterion"]]
    other += _margin_rows(cert)
    lit = cert.get("literal")
    if lit:
        if lit.get("constant_delay_offset_m") is not None:
            other.append(["literal law: steady along-track offset (m)", fmt_per_agent(lit["constant_delay_offset_m"])])
        other.append(["literal law: bound on the along-track error (m)",
                      fmt_per_agent(lit["bound_m"]) if lit.get("bound_m") else str(lit.get("bound_note", ""))])
    if cert.get("soundness_violations"):
        other.append(["soundness violations (a bug)", ", ".join(cert["soundness_violations"])])
    ref = cert.get("reference")
    reference = None
    if ref:
        reference = _criteria_table(ref.get("criteria") or {}, "Reference run's loop: "
                                    + str((ref.get("loop") or {}).get("summary", "")))
    craft = cert.get("aircraft")
    aircraft = None
    if craft:
        aircraft = _criteria_table(craft.get("criteria") or {}, "Aircraft's loop (identified response): "
                                   + str((craft.get("loop") or {}).get("summary", "")))
        other.append(["aircraft's loop: exact margin", describe_margin(
            craft.get("exact_margin"), "not computed (velocity_predict with the aircraft's lags)")])
        if craft.get("exact_margin_sampled"):
            other.append(["aircraft's loop: exact margin with the law held at the control rate",
                          describe_margin(craft["exact_margin_sampled"])])
        if craft.get("exact_margin_coupled"):
            other.append(["aircraft's loop: exact margin with the couplings between the axes (continuous-time law)",
                          describe_margin(craft["exact_margin_coupled"])])
        if craft.get("exact_margin_coupled_sampled"):
            other.append(["aircraft's loop as flown: exact margin with the couplings and the law held at the "
                          "control rate", describe_margin(craft["exact_margin_coupled_sampled"])])
        other.append(["aircraft's loop certified by", ", ".join(craft.get("certified_by") or []) or "no criterion"])
        if craft.get("couplings_note"):
            other.append(["aircraft's loop: what the certificate covers", str(craft["couplings_note"])])
        if craft.get("refuted_by_couplings"):
            other.append(["aircraft's axes alone certified by (withdrawn)",
                          f"{', '.join(craft.get('certified_by_axes_alone') or [])}: {craft['refuted_by_couplings']}"])
    other += [list(describe_graph(g)) for g in cert.get("graphs") or []]
    if cert.get("graphs_note"):
        other.append(["graphs in force: not covered", str(cert["graphs_note"])])
    other += [list(row) for row in region_rows(cert.get("region") or {})]
    try:
        raw = json.dumps(to_jsonable(cert), indent=1)
    except (TypeError, ValueError):
        raw = repr(cert)
    return {"criteria": _criteria_table(cert.get("criteria") or {}, "Flown loop"), "other": Table(["", ""], other),
            "raw": raw, "reference": reference, "aircraft": aircraft}


def summary_tables(result: RunResult) -> list[Table]:
    s = dict(result.summary or {})
    tables = []
    models = [m for m in ("reference", "pointmass", "jsbsim") if isinstance(s.get(m), dict)]
    if models:
        keys: list[str] = []
        for m in models:
            keys += [k for k in s[m] if k not in keys]
        rows = []
        for k in keys:
            cells = [METRIC_LABELS.get(k, k)]
            for m in models:
                v = s[m].get(k)
                if k.startswith("convergence") and k in s[m] and v is None:
                    cells.append("not reached")
                elif isinstance(v, list):
                    cells.append(fmt_per_agent(v))
                else:
                    cells.append(fmt(v))
            rows.append(cells)
        tables.append(Table(["metric", *(MODEL_NAMES[m] for m in models)], rows, "Formation metrics"))
    for key, title in (("deviation", "JSBSim against the reference"),
                       ("deviation_pointmass", "JSBSim against the point-mass model")):
        dev = s.get(key)
        if isinstance(dev, dict):
            tables.append(Table([title, ""], _deviation_rows(dev),
                                "Deviation of " + title.replace(" against", " from")))
    gap = gap_table(s.get("gap"))
    if gap is not None:
        tables.append(gap)
    labels = {"n_agents": "UAVs", "tolerance_m": "convergence tolerance (m)"}
    rest = [[labels.get(k, k), fmt(v)] for k, v in s.items()
            if k not in ("reference", "pointmass", "jsbsim", "deviation", "deviation_pointmass", "gap",
                         "formation_distances_m", "event_counts")]
    if rest:
        tables.append(Table(["", ""], rest, "Run"))
    return tables


#: Column names of the models.
MODEL_NAMES = {"reference": "ideal reference", "pointmass": "point mass", "jsbsim": "JSBSim"}


def _deviation_rows(dev: dict[str, Any]) -> list[list[str]]:
    rows = []
    for k, v in dev.items():
        if k == "max_agent" and v is not None:
            text = f"UAV {int(v) + 1}"
        elif k == "window_s" and v is not None:
            text = _span(v)
        elif isinstance(v, list):
            text = fmt_per_agent(v)
        else:
            text = fmt(v)
        rows.append([DEVIATION_LABELS.get(k, k), text])
    return rows


def _span(window: list[float]) -> str:
    """A compared window ``[start, end]`` (s) as text."""
    return f"{fmt(window[0])} - {fmt(window[1])}"


def gap_table(gap: dict[str, Any] | None) -> Table | None:
    """Where the ideal reference and JSBSim part (:func:`cosim.metrics.gap_decomposition`)."""
    if not isinstance(gap, dict):
        return None
    rows = [["ideal reference to JSBSim", fmt(gap.get("ideal_to_jsbsim_rms_m"))],
            ["ideal -> point mass with the envelope: what the envelope explains",
             fmt(gap.get("envelope_explains_rms_m"))],
            ["-> point mass with the envelope and the identified response (lags, roll authority, couplings): what "
             "the response explains", fmt(gap.get("lag_explains_rms_m"))],
            ["-> JSBSim: the rest (what the point-mass model leaves out)", fmt(gap.get("rest_rms_m"))]]
    if gap.get("window_s"):  # every link over the samples all four models flew
        rows.append(["compared from - to (s)", _span(gap["window_s"])])
    return Table(["RMS distance between successive models (m)", ""], rows,
                 "The gap between the ideal model and the aircraft, step by step")


def distances_table(result: RunResult, limit: int = 15) -> Table | None:
    """Demanded distances |c_i - c_j| and the final distances of each model."""
    n = result.reference.n_agents
    if n < 2:
        return None
    target = pairwise_distances(result.scenario.offsets)
    finals = []
    for label, traj in (("JSBSim", result.jsbsim), ("reference", result.reference)):
        if traj is None:
            continue
        valid = traj.valid()
        k = int(np.nonzero(valid)[0][-1]) if valid.any() else 0
        finals.append((f"{label} at t = {traj.t[k]:.1f} s", pairwise_distances(traj.q[k])))
    iu, ju = np.triu_indices(n, k=1)
    rows = []
    for i, j in list(zip(iu, ju, strict=True))[:limit]:
        rows.append([f"UAV {i + 1}–{j + 1}", fmt(target[i, j]), *(fmt(d[i, j]) for _, d in finals)])
    if len(iu) > limit:
        rows.append([f"… {len(iu) - limit} more pairs", "", *("" for _ in finals)])
    return Table(["pair", "demanded by offsets (m)", *(name for name, _ in finals)], rows,
                 "Inter-UAV distances (m)")


def _is_paper_geometry(sc) -> bool:
    return sc.agents.count == 3 and np.allclose(sc.offsets, PAPER_OFFSETS_M)


def _final(traj) -> int:
    valid = traj.valid()
    return int(np.nonzero(valid)[0][-1]) if valid.any() else 0


def literal_law_steady_error(result: RunResult) -> np.ndarray | None:
    """Along-track steady error (m) ``(n,)`` the law *as printed* leaves with a moving reference.

    Independent of the simulation: with q0 moving at p0, the printed law adds
    ``w_i = -|p0| sum_j a_ij tau_ij`` to agent i (THEORY.md 2.1); velocity errors vanish in steady
    state, so ``(L + alpha I) qbar = w``. ``tau_ij`` is the mean applied delay of each link (exact for
    constant delays; time-varying delays oscillate about this value). None when it does not apply.
    """
    sc = result.scenario
    speed = float(np.linalg.norm(sc.reference.velocity_mps))
    if speed == 0 or sc.delay.kind == "none" or np.any(np.asarray(sc.reference.acceleration_mps2) != 0):
        return None
    a = sc.build_topology().adjacency
    if result.delays_s is not None and np.isfinite(result.delays_s).any():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            tau = np.nan_to_num(np.nanmean(np.asarray(result.delays_s, dtype=float), axis=0))
    elif sc.delay.kind == "constant":
        tau = np.full_like(a, sc.delay.constant_value_s)
    else:
        return None
    lap = np.diag(a.sum(axis=1)) - a
    w = -speed * (a * tau).sum(axis=1)
    return np.linalg.solve(lap + sc.control.alpha * np.eye(len(a)), w)


def paper_notes(result: RunResult) -> list[Note]:
    """What the paper claims against what this run shows, where the scenario makes it relevant."""
    sc = result.scenario
    s = result.summary or {}
    notes: list[Note] = []
    n = sc.agents.count
    models = [(lab, tr) for lab, tr in (("JSBSim", result.jsbsim), ("reference", result.reference)) if tr is not None]

    # 1. Geometry: the paper's offsets do not give 50 m spacing.
    if _is_paper_geometry(sc):
        target = pairwise_distances(sc.offsets)
        demanded = ", ".join(f"{target[i, j]:.1f} m (UAV {i + 1}–{j + 1})" for i, j in ((0, 1), (0, 2), (1, 2)))
        finals = "; ".join(
            f"{lab}: " + ", ".join(f"{pairwise_distances(tr.q[_final(tr)])[i, j]:.1f}" for i, j in
                                   ((0, 1), (0, 2), (1, 2))) + " m"
            for lab, tr in models)
        holds = bool(np.any(np.abs(target[np.triu_indices(3, 1)] - PAPER_SPACING_M) < 1.0))
        settle = []
        for lab, tr in models:
            d13 = np.linalg.norm(tr.q[:, 0] - tr.q[:, 2], axis=-1)
            ts = settling_time(tr.t, np.abs(d13 - target[0, 2]), 1.0)
            settle.append(f"{lab} {'never' if ts is None else f'after {ts:.1f} s'}")
        notes.append(Note(
            "Formation spacing",
            "A V-shape “with 50-meter spacing”; the distance between UAV 1 and UAV 3 “stabilizes at 50 meters "
            "after about 20 seconds”.",
            f"The paper's own offsets c1 = [0, 50, 0], c2 = [0, -50, 0], c3 = [50, 0, 0] demand {demanded}. "
            f"Final distances (1–2, 1–3, 2–3): {finals}. The UAV 1–3 distance stays within 1 m of "
            f"{target[0, 2]:.1f} m {', '.join(settle)}.",
            "holds" if holds else "does not hold: no pair is 50 m apart"))

    # 1b. Initial speeds: the paper's [0, 10] m/s cannot be flown by a fixed-wing aircraft.
    if _is_paper_geometry(sc) and result.jsbsim is not None:
        speed0 = np.linalg.norm(result.jsbsim.p[0], axis=-1)
        notes.append(Note(
            "Initial velocities",
            "Initial velocities “randomized within [0, 10] m/s”.",
            f"A fixed-wing aircraft cannot fly that slowly; both models start here from flyable states "
            f"(initial speeds {', '.join(f'{v:.1f}' for v in speed0)} m/s).",
            "does not hold for fixed-wing UAVs (replaced by flyable states)"))

    # 2. Convergence time.
    if n == 3 and sc.topology.kind in PAPER_TABLE3_S:
        claim_s = PAPER_TABLE3_S[sc.topology.kind]
        claim = (f"Convergence in “approximately 30 seconds”; Table 3 gives {claim_s:g} s for the "
                 f"{sc.topology.kind} topology.")
        if sc.topology.kind in ("paper", "path", "star"):
            claim += (" (On 3 UAVs the “V-shape”, “line” and “star” graphs are the same path graph, yet Table 3 "
                      "gives them 30, 40 and 25 s.)")
        measured = []
        verdicts = []
        for lab, key in (("reference", "reference"), ("JSBSim", "jsbsim")):
            m = s.get(key)
            if not isinstance(m, dict) or "convergence_time_1pct_s" not in m:
                continue
            c1 = m.get("convergence_time_1pct_s")
            ct = m.get("convergence_time_s")
            tol = s.get("tolerance_m")
            stopped = (not result.status.ok) and (key == "jsbsim" or result.jsbsim is None)

            def when(x, stopped=stopped):
                if x is not None:
                    return f"after {fmt(x)} s"
                return "not reached before the run stopped" if stopped else "never (within the run)"

            measured.append(f"{lab}: 1 % of the initial error {when(c1)}"
                            + (f", within {fmt(tol)} m {when(ct)}" if tol is not None else ""))
            # The 1 % criterion of THEORY.md 2.4 is the measure compared with the claim.
            verdicts.append((lab, c1 is not None and abs(c1 - claim_s) <= 0.25 * claim_s,
                             "never" if c1 is None else f"{c1:.1f} s"))
        if verdicts:
            if all(ok for _, ok, _ in verdicts):
                verdict = "holds (within 25 %)"
            else:
                verdict = ("does not hold: " + ", ".join(f"{lab} {txt}" for lab, _, txt in verdicts)
                           + f" vs {claim_s:g} s claimed")
            notes.append(Note("Convergence time", claim, "; ".join(measured) + ".", verdict))

    # 3. The printed law with a moving reference.
    steady = literal_law_steady_error(result)
    if steady is not None:
        along = [(lab, s[key].get("final_along_track_error_m")) for lab, key in
                 (("reference", "reference"), ("JSBSim", "jsbsim")) if isinstance(s.get(key), dict)]
        pred = ", ".join(f"{v:.1f}" for v in steady) if n <= 6 else f"{steady.min():.1f} to {steady.max():.1f}"
        varying = sc.delay.kind != "constant"
        if sc.control.law == "literal":
            meas = "; ".join(f"{lab}: {fmt_per_agent(v)} m" for lab, v in along if v is not None)
            notes.append(Note(
                "Law as printed, moving reference",
                "The formation converges (errors go to zero) with the law as printed.",
                f"With q0 moving and delayed neighbour positions, the printed law leaves a steady along-track error "
                f"of -(L + αI)⁻¹ deg·|p0|·τ = {pred} m per UAV (computed from the graph and the mean applied delay"
                + ("; a time-varying delay makes it oscillate about this value" if varying else "")
                + f"). Final along-track errors in this run: {meas or 'not in the summary'}.",
                "does not hold: the formation settles with an offset" if float(np.max(np.abs(steady))) > 0.5
                else "see text"))
        elif sc.control.law == "compensated":
            notes.append(Note(
                "Law as printed, moving reference",
                "The law as printed converges with delays.",
                "This run uses timestamped compensation (receivers add q0(t) - q0(t_send)). With the law as printed "
                "the same delays would leave "
                + (f"an along-track error oscillating about {pred} m per UAV (mean delay)" if varying else
                   f"a steady along-track error of {pred} m per UAV") + ".",
                "does not hold for the printed law (this run uses the compensated one)"))

    # 4. Table 2 (LMI feasibility) and the "unstable without adjustments" row.
    cert = result.certificate or {}
    # Table 2 is about the paper's loop: the reference run's (continuous law, ideal network) when the flown
    # loop differs from it (a JSBSim run holds the law at the control rate)
    paper_loop = cert.get("reference") or cert
    crit = {k: _as_dict(v) for k, v in (paper_loop.get("criteria") or {}).items()}
    # The (d, rho) the certificate was computed at (a constant delay is certified at rho = 0).
    rho_c = ((paper_loop.get("loop") or {}).get("rate") if "loop" in paper_loop else
             paper_loop.get("rho", sc.delay.max_rate))
    d_c = cert.get("d", sc.delay.max_delay_s)
    key = (round(float(d_c), 6), round(float(rho_c), 6)) if d_c is not None and rho_c is not None else None
    if "paper" in crit and key in PAPER_TABLE2:
        claimed = PAPER_TABLE2[key]
        got = crit["paper"].get("feasible")
        others = ", ".join(f"{CRITERIA_LABELS.get(k, k)}: {'feasible' if v.get('feasible') else 'infeasible'}"
                           for k, v in crit.items() if k != "paper")
        if got is not None:
            notes.append(Note(
                "LMI feasibility (Table 2)",
                f"At d = {key[0]:g} s, rho = {key[1]:g} the paper's LMI is {'feasible' if claimed else 'infeasible'}.",
                f"The paper's LMI as printed is {'feasible' if got else 'infeasible'} here (solved and verified "
                f"independently). Other criteria: {others or 'not computed'}.",
                "holds" if bool(got) == claimed else "does not hold"))
    if "exact_margin_s" in cert and sc.topology.kind == "paper" and sc.control.alpha == 1 and sc.control.gamma == 1:
        margin = cert["exact_margin_s"]
        notes.append(Note(
            "Delay margin",
            "Table 2: at d = 1.2 s the formation is “unstable without adjustments”.",
            "Exact constant-delay margin of these gains on this graph: "
            + ("unbounded — no constant delay destabilises the loop." if margin is None else f"{fmt(margin)} s."),
            "does not hold" if margin is None or margin > 1.2 else "holds"))
    return notes


def figures(result: RunResult) -> list[FigureView]:
    """Render every figure of the report (errors become visible boxes, never a missing page)."""
    flown = result.jsbsim is not None
    styles = "Solid: JSBSim; dashed: ideal reference" if flown else "Ideal reference model"
    specs = [
        ("trajectories", "Paths from above",
         f"East to the right, north up. {styles}; dotted: formation centre q0. "
         "o start, x end, + the formation slots q0 + c_i at the end.", False),
        ("trajectories_3d", "Paths in 3-D", "Altitude up" + ("; same line styles." if flown else "."), False),
        ("distances", "Inter-UAV distances",
         "Distance of every pair against the distance the offsets c_i demand (dotted), and the closest pair "
         "against the safety distance.", True),
        ("formation_error", "Formation error", "|q_i - c_i - q0(t)| per UAV on a log scale.", True),
        ("velocity", "Velocity", "Velocity components of every UAV against the reference velocity p0.", True),
        ("delays", "Delays actually applied",
         "Delay of each link (receiver ← sender) as used by the run, with the bound d, and their distribution.", True),
    ]
    if flown:
        specs += [
            ("commands", "Guidance commands",
             "Wind-axis bank, lift and thrust commanded by the guidance layer; shaded where a limit was active "
             "for some UAV (sat_bank, sat_load, sat_thrust), with one strip per UAV along the top showing which.",
             True),
            ("surfaces", "Control surfaces and throttle",
             "Autopilot outputs (normalised); shaded where the matching guidance limit was active.", True),
            ("deviation", "JSBSim minus reference",
             "How far each JSBSim aircraft is from its ideal double-integrator twin.", True),
        ]
    if flown and _air_moves(result.scenario):
        specs.append(("air_ground_speed", "Air and ground speed",
                      "Each UAV's airspeed (what the inner loops hold and the envelope limits) and ground speed (what "
                      "the formation sees), and the wind at each UAV as JSBSim applied it (steady wind, shear, "
                      "turbulence, gusts).", True))
    out = []
    for kind, title, caption, wide in specs:
        fig_obj = FigureView(title, caption, wide=wide)
        try:
            fig_obj.src = figure_to_data_uri(plots.plot(result, kind))
        except Exception as exc:  # a broken figure must not lose the rest of the report
            fig_obj.error = f"{type(exc).__name__}: {exc}"
            warnings.warn(f"report figure {kind!r} failed: {fig_obj.error}", RuntimeWarning, stacklevel=2)
        out.append(fig_obj)
    return out


# ----- outcomes, events and the replay ----------------------------------------------------------
#: What each exit code of ``cosim run`` means (:mod:`cosim.outcomes`), for the banner.
EXIT_MEANINGS = {
    outcomes.EXIT_OK: "every model flown converged, no safety, divergence or degraded-flight event",
    outcomes.EXIT_INTERNAL_ERROR: "internal error",
    outcomes.EXIT_NOT_CONVERGED: "a model did not converge",
    outcomes.EXIT_SAFETY: "a safety event (loss of separation, stall, ...) or a degraded flight",
    outcomes.EXIT_DIVERGED: "a model diverged",
    outcomes.EXIT_FAILED: "a model failed mid-run",
    outcomes.EXIT_INTERRUPTED: "interrupted by the user",
}
#: The page's Content-Security-Policy: nothing is loaded from anywhere (module docstring).
CONTENT_SECURITY_POLICY = ("default-src 'none'; img-src data:; font-src data:; style-src 'unsafe-inline'; "
                           "script-src 'unsafe-inline'")
#: Events listed in the report's table (all of them are in summary.json).
MAX_EVENT_ROWS = 200


def uav_numbers(agents: Any) -> str:
    """Agents (0-based) as people number them: ``(0, 2)`` -> ``"1, 3"``; none -> ``"—"``."""
    return ", ".join(str(int(a) + 1) for a in agents) if len(agents) else "—"


def _banner_level(code: int | None, events: list[Any]) -> str:
    """The banner's colour from the worst finding: ``ok`` (exit 0), ``warn`` (not converged, degraded flight
    only, interrupted, not judged) or ``bad`` (safety, divergence, failure)."""
    if code == outcomes.EXIT_OK:
        return "ok"
    safety = any(e.severity == "safety" for e in events)
    if code is None or code in (outcomes.EXIT_NOT_CONVERGED, outcomes.EXIT_INTERRUPTED) or (
            code == outcomes.EXIT_SAFETY and not safety):
        return "warn"
    return "bad"


def banner_view(result: RunResult) -> dict[str, Any]:
    """The banner: each model's outcome (status, time, UAVs, reason, advice), the blocking events counted
    by severity, the exit code and what it means, and the colour of the worst finding."""
    events = list(result.events or [])
    rows = []
    for model in plots.model_order(result.outcomes):
        o = result.outcomes[model]
        rows.append({"model": plots.model_label(model), "status": o.status.replace("_", " "),
                     "ok": o.status == "converged", "time": "—" if o.time_s is None else f"{o.time_s:.2f} s",
                     "uavs": uav_numbers(o.agents), "reason": o.reason, "advice": o.advice})
    counts = {sev: sum(e.severity == sev for e in events) for sev in outcomes.SEVERITIES
              if sev in outcomes.BLOCKING_SEVERITIES}
    judged = bool(result.outcomes)
    code = result.exit_code() if judged else None
    if judged:
        headline = f"exit code {code}: {EXIT_MEANINGS.get(code, 'unknown code')}"
    else:
        headline = "not judged: this result carries no per-model outcome (cosim.monitors.judge_run was not run)"
    return {"level": _banner_level(code, events), "headline": headline, "code": code, "models": rows,
            "blocking": sum(counts.values()), "counts": counts, "events": len(events)}


def _event_kind(e: Any) -> str:
    return f"fault: {e.figures.get('fault', '?')}" if e.kind == "fault" else e.kind


def events_table(result: RunResult, limit: int = MAX_EVENT_ROWS) -> Table:
    """Every event in time order (the first ``limit``): time (s, with the end of lasting ones), model, kind,
    severity, UAVs numbered from 1, message."""
    events = sorted(result.events or [], key=lambda e: (e.time_s, e.model))
    rows = []
    for e in events[:limit]:
        when = f"{e.time_s:.2f}" + ("" if e.end_time_s is None else f"–{e.end_time_s:.2f}")
        rows.append([when, plots.model_label(e.model), _event_kind(e), e.severity, uav_numbers(e.agents), e.message])
    title = f"{len(events)} events" + (f" (the first {limit}; all of them are in summary.json)"
                                       if len(events) > limit else "")
    return Table(["time (s)", "model", "kind", "severity", "UAVs", "message"], rows, title)


def timeline_figure(result: RunResult) -> FigureView | None:
    """The events' timeline (:func:`cosim.report.plots.timeline`), or None when there is no event."""
    if not result.events:
        return None
    view = FigureView("Event timeline", "One row per model (network: faults every model sees); a marker where "
                      "an event starts, a bar while it lasts, coloured by severity; a red line where the run stopped.")
    try:
        view.src = figure_to_data_uri(plots.plot(result, "timeline"))
    except Exception as exc:  # the table still lists the events
        view.error = f"{type(exc).__name__}: {exc}"
        warnings.warn(f"report figure 'timeline' failed: {view.error}", RuntimeWarning, stacklevel=2)
    return view


def replay_view(result: RunResult) -> dict[str, Any]:
    """The replay section: the plotly fragment (:func:`cosim.report.replay.replay_html`) and its caption,
    or the error that stopped it (the rest of the report does not depend on it)."""
    from cosim.report import replay

    try:
        fig = replay.replay_figure(result)
        fig_html = replay.figure_html(fig)
    except Exception as exc:
        error = f"{type(exc).__name__}: {exc}"
        warnings.warn(f"report replay failed: {error}", RuntimeWarning, stacklevel=2)
        return {"html": None, "error": error, "caption": ""}
    meta = fig["layout"]["meta"]
    caption = (f"{len(fig['frames'])} frames, one every {meta['frame_dt_s']:.2g} s of the run; ▶ plays them at "
               f"{meta['speedup']:.2g}× real time, and the slider moves in time. "
               f"Trails: the last {replay.TRAIL_S:g} s. Hollow circles: the formation slots q0 + c_i. Rings: the "
               f"UAVs an event involves, in its severity's colour; a cross: a lost UAV; a dashed line: a link "
               f"that is down. Both views follow the fleet (the figures below show the whole paths); the 3-D view "
               f"needs WebGL.")
    return {"html": Markup(fig_html), "error": None, "caption": caption}


def _env() -> Environment:
    return Environment(loader=PackageLoader("cosim.report", "templates"), autoescape=select_autoescape(["html"]),
                       undefined=StrictUndefined, trim_blocks=True, lstrip_blocks=True)


def render_report(result: RunResult, acmi: bool = True, replay: bool = True) -> str:
    """The report page as an HTML string (``acmi``: mention the flight.acmi written next to it; ``replay``:
    include the animated replay, which inlines plotly.js, about 4.8 MB)."""
    from cosim.scenario_io import dump_scenario_toml

    try:
        version = metadata.version("cosim")
    except metadata.PackageNotFoundError:
        version = "unknown"
    try:
        toml_text = dump_scenario_toml(result.scenario)
    except Exception as exc:  # the table above still shows the parameters
        toml_text = f"(could not write the scenario as TOML: {exc})"
    return _env().get_template("report.html").render(
        title=f"cosim report: {result.scenario.name}",
        scenario=result.scenario,
        status=status_view(result),
        csp=Markup(CONTENT_SECURITY_POLICY),
        banner=banner_view(result),
        events=events_table(result),
        timeline=timeline_figure(result),
        replay=replay_view(result) if replay else None,
        notes=paper_notes(result),
        scenario_table=scenario_table(result),
        offsets=offsets_table(result),
        distances=distances_table(result),
        certificate=certificate_view(result.certificate),
        summary=summary_tables(result),
        figures=figures(result),
        flown=result.jsbsim is not None,
        toml=toml_text,
        version=version,
        acmi=acmi,
    )


def write_report(result: RunResult, out_dir: str | Path, acmi: bool = True, replay: bool = True) -> Path:
    """Write ``out_dir/report.html`` (and ``out_dir/flight.acmi`` when ``acmi``); returns the HTML path.
    ``replay=False`` leaves the animated replay (and plotly.js) out of the page."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    path = out / "report.html"
    path.write_text(render_report(result, acmi=acmi, replay=replay), encoding="utf-8")
    if acmi:
        from cosim.export import write_acmi

        write_acmi(result, out / "flight.acmi")
    return path
