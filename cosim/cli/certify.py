"""``cosim certify`` and ``cosim margin``: certificates and the exact constant-delay margin.

Heavy modules (cvxpy, scipy) are imported inside the commands so that ``cosim --help`` stays fast.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import typer

from cosim.cli import app, options_named

#: Most rightmost roots per delay that ``cosim margin --count`` computes: the collocation (degree <= 60,
#: cosim.stability.spectrum) resolves the rightmost few dozen roots, not thousands.
MAX_ROOT_COUNT = 50
_CRITERIA_HELP = "Comma-separated subset of: paper, delay_independent, jensen, wirtinger, small_gain."


def _console():
    """A rich console; wide when not writing to a terminal so that piped tables are not truncated."""
    import sys

    from rich.console import Console

    return Console(width=None if sys.stdout.isatty() else 160)


def _fmt_bool(x: bool | None) -> str:
    return "-" if x is None else ("yes" if x else "no")


def _fmt_delay(entry: dict[str, Any]) -> str:
    """The d* cell from a criterion's typed bound."""
    b = entry.get("bound") or {}
    if b.get("kind") == "every":
        return "any d"
    if b.get("kind") in ("value", "at_least") and b.get("value_s") is not None:
        return (">= " if b["kind"] == "at_least" else "") + f"{b['value_s']:.4g}"
    return "-"


def _fmt_margin(m: float | None) -> str:
    return "infinite (no crossing)" if m is None else f"{m:.6g} s"


def _dump(obj: Any) -> str:
    from cosim.stability import json_default as _np_default

    return json.dumps(obj, indent=2, default=_np_default)


def _print_certificate(res: dict[str, Any], title: str) -> None:
    from rich.table import Table

    from cosim.stability.margin import describe_margin

    con = _console()
    d = res.get("d")
    loop = res.get("loop") or {}
    con.print(f"loop: {loop.get('summary', '')}", highlight=False, markup=False)
    table = Table(title=title)
    table.add_column("criterion")
    table.add_column("status")
    table.add_column("d* [s] (at the loop's rate class)")
    table.add_column("verified")
    table.add_column("decay at d [1/s]")
    table.add_column("why")
    for name, e in res["criteria"].items():
        rate = e.get("decay_rate_per_s")
        table.add_row(name, str(e.get("status", "")).replace("_", " "), _fmt_delay(e), _fmt_bool(e.get("verified")),
                      "-" if rate is None else f"{rate:.4g}", str(e.get("reason", "")))
    con.print(table)
    m = res.get("exact_margin") or {}
    con.print(f"exact constant-delay margin ({m.get('label', 'shared constant delay')}): "
              f"{_fmt_margin(res['exact_margin_s'])}",
              highlight=False, markup=False)
    held = res.get("exact_margin_sampled")
    if held:
        con.print(f"  as flown ({held['label']}): {describe_margin(held)}", highlight=False, markup=False)
    if res.get("crossing"):
        con.print(f"  first crossing at omega = {res['crossing']['omega_rad_s']:.6g} rad/s", highlight=False)
    for r in res.get("rightmost_root") or []:
        con.print(f"rightmost root at tau = {r['tau_s']:g} s: {r['real']:+.4g} {r['imag']:+.4g}j", highlight=False)
    lit = res.get("literal")
    if lit:
        if lit.get("constant_delay_offset_m") is not None:
            offs = ", ".join(f"{x:.2f}" for x in lit["constant_delay_offset_m"])
            con.print(f"literal law: steady along-track offset [{offs}] m", highlight=False, markup=False)
        bound = lit.get("bound_m")
        con.print("literal law: " + (f"along-track error bound [{', '.join(f'{x:.2f}' for x in bound)}] m"
                                     if bound else str(lit.get("bound_note", ""))), highlight=False, markup=False)
    if d is not None and res.get("reference"):
        ref = res["reference"]
        certified = [n for n, c in ref["criteria"].items() if c.get("status") == "certified"]
        con.print(f"reference run's loop ({ref['loop'].get('summary', '')}): certified by "
                  f"{', '.join(certified) or 'no criterion'}", highlight=False, markup=False)
    if res.get("aircraft"):
        craft = res["aircraft"]
        held = craft.get("exact_margin_sampled")
        con.print(f"aircraft's loop ({craft['loop'].get('summary', '')}): certified by "
                  f"{', '.join(craft.get('certified_by') or []) or 'no criterion'}; exact margin "
                  f"{describe_margin(craft.get('exact_margin'))}"
                  + (f"; with the law held at the control rate {describe_margin(held)}" if held else "")
                  + (f"; with the couplings between the axes (continuous-time law) "
                     f"{describe_margin(craft['exact_margin_coupled'])}" if craft.get("exact_margin_coupled") else "")
                  + (f"; with the couplings and the law held at the control rate (as flown) "
                     f"{describe_margin(craft['exact_margin_coupled_sampled'])}"
                     if craft.get("exact_margin_coupled_sampled") else ""),
                  highlight=False, markup=False)
        if craft.get("couplings_note"):
            con.print(f"  {craft['couplings_note']}", highlight=False, markup=False)
        if craft.get("refuted_by_couplings"):
            con.print(f"  withdrawn: the axes alone are certified by {', '.join(craft['certified_by_axes_alone'])}; "
                      f"{craft['refuted_by_couplings']}", highlight=False, markup=False)
    from cosim.stability.region import region_rows

    for label, line in region_rows(res.get("region") or {}):
        con.print(f"{label}: {line}", highlight=False, markup=False)
    from cosim.stability.report import describe_graph

    for g in res.get("graphs") or []:
        con.print(": ".join(describe_graph(g)), highlight=False, markup=False)
    if res.get("graphs_note"):
        con.print(res["graphs_note"], highlight=False, markup=False)
    if res.get("soundness_violations"):
        con.print(f"[bold red]SOUNDNESS VIOLATION[/] {res['soundness_violations']}")


def _parse_criteria(spec: str | None) -> list[str] | None:
    if spec is None:
        return None
    names = [c.strip() for c in spec.split(",") if c.strip()]
    if not names:
        from cosim.errors import InputError

        raise InputError("--criteria", spec, _CRITERIA_HELP.replace("Comma-separated subset", "name at least one"))
    return names


@app.command()
def certify(
    scenario: Path | None = typer.Argument(None, help="Scenario TOML file (or use --topology / --paper-table)."),
    topology: str | None = typer.Option(None, "--topology", "-t", help="paper, complete:N, path:N, ring:N, ..."),
    alpha: float = typer.Option(1.0, "--alpha", help="Pinning gain alpha (> 0)."),
    gamma: float = typer.Option(1.0, "--gamma", help="Velocity gain gamma (> 0)."),
    rho: float | None = typer.Option(None, "--rho", help="Delay-rate bound rho in [0, 1) (with --topology)."),
    d: float | None = typer.Option(None, "--d", help="Delay bound d (s, > 0): also report feasibility at d."),
    criteria: str | None = typer.Option(None, "--criteria", help=_CRITERIA_HELP),
    budget: float | None = typer.Option(
        None, "--budget",
        help="Per-criterion time budget (s); larger LMIs are skipped. Default: the scenario's certificate.budget_s "
             "(60 s). 0 = no limit.",
    ),
    max_delay: bool = typer.Option(True, "--max-delay/--no-max-delay", help="Compute d*(rho) by bisection."),
    paper_table_: bool = typer.Option(False, "--paper-table", help="The paper's Table 2 beside every criterion."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of a table."),
) -> None:
    """Certify the delayed formation loop: every LMI criterion, the small-gain certificate, the exact margin."""
    from cosim.errors import InputError
    from cosim.limits import check_range

    if budget is not None:
        check_range("--budget", budget, 0.0, math.inf, "s (0 = no limit)")
    modes = sum([scenario is not None, topology is not None, paper_table_])
    if modes != 1:
        raise InputError(
            "certify", f"{modes} of SCENARIO / --topology / --paper-table",
            "give exactly one: a scenario file, --topology with --rho, or --paper-table",
        )
    if paper_table_:
        _paper_table_cmd(as_json)
        return
    from cosim.stability import certify as certify_api
    from cosim.stability import certify_scenario
    from cosim.stability.criteria import DEFAULT_BUDGET_S

    limit = None if budget == 0 else budget
    if scenario is not None:
        from cosim.scenario import load_scenario

        sc = load_scenario(scenario)
        from cosim.runner import aircraft_model

        model, _error = aircraft_model(sc)  # the aircraft's loop too (its identified response, cached)
        res = certify_scenario(sc, budget_s=limit, max_delay=max_delay, lags=None if model is None else model.lags,
                               envelope=None if model is None else model.envelope,
                               couplings=() if model is None else model.couplings)
        title = f"{sc.name}: {res['topology']}, alpha = {res['alpha']:g}, gamma = {res['gamma']:g}"
    else:
        from cosim.network.topology import parse_topology
        from cosim.stability.error_system import check_gains
        from cosim.stability.report import check_delay_class

        top = parse_topology(topology)
        if rho is None:
            raise InputError("--rho", None, "required with --topology: the delay-rate bound in [0, 1)")
        alpha, gamma = check_gains(alpha, gamma, ("--alpha", "--gamma"))
        rho, d = check_delay_class(rho, d, ("--rho", "--d"))
        if d is None and not max_delay:
            raise InputError("--no-max-delay", None, "without --d the certificate is the search for d* itself; give "
                             "--d to certify one delay bound without the search")
        res = certify_api(top, alpha, gamma, rho, d, _parse_criteria(criteria),
                          budget_s=DEFAULT_BUDGET_S if budget is None else limit, max_delay=max_delay)
        title = f"{top.name}, alpha = {alpha:g}, gamma = {gamma:g}"
    if as_json:
        typer.echo(_dump(res))
    else:
        _print_certificate(res, title)


def _paper_table_cmd(as_json: bool) -> None:
    from rich.table import Table

    from cosim.stability import paper_table

    rows = paper_table()
    if as_json:
        typer.echo(_dump(rows))
        return
    names = list(rows[0]["criteria"])
    table = Table(title="The paper's Table 2 (its graph, alpha = gamma = 1): claim vs criteria (feasible / d*)")
    table.add_column("d [s]")
    table.add_column("rho")
    table.add_column("paper says")
    for n in names:
        table.add_column(n)
    table.add_column("exact margin")
    for r in rows:
        cells = []
        for n in names:
            e = r["criteria"][n]
            cells.append(f"{_fmt_bool(e['feasible'])} / {_fmt_delay(e)}")
        table.add_row(f"{r['d']:g}", f"{r['rho']:g}", _fmt_bool(r["paper_claim"]), *cells,
                      _fmt_margin(r["exact_margin_s"]))
    _console().print(table)


@app.command()
def margin(
    topology: str = typer.Option(..., "--topology", "-t", help="paper, complete:N, path:N, ring:N, ..."),
    alpha: float = typer.Option(1.0, "--alpha", help="Pinning gain alpha (> 0)."),
    gamma: float = typer.Option(1.0, "--gamma", help="Velocity gain gamma (> 0)."),
    tau: list[float] | None = typer.Option(None, "--tau", help="Constant delays (s) for the rightmost roots."),
    count: int = typer.Option(3, "--count", help="Rightmost roots per delay."),
    aircraft: str | None = typer.Option(None, "--aircraft", help="Also the margin of this aircraft's loop "
                                        "(its identified response; e.g. aerosonde)."),
    speed: float = typer.Option(20.0, "--speed", help="Airspeed of the aircraft's identification (m/s)."),
    altitude: float = typer.Option(300.0, "--altitude", help="Altitude of the identification (m)."),
    lead: float = typer.Option(0.1, "--lead", help="Lag compensation of the own state (s), as "
                               "flight.lag_compensation_s."),
    control_rate: float = typer.Option(20.0, "--control-rate", help="With --aircraft: the law's rate (Hz), as "
                                       "control.control_rate_hz, for the margin of the law as flown (sampled and "
                                       "held; 0: the continuous-time law only)."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of text."),
) -> None:
    """Exact constant-delay margin (imaginary-axis crossings) and the rightmost characteristic roots; with
    --aircraft, also the margin of the aircraft's loop (the identified lags per axis and the lead)."""
    from cosim.errors import InputError
    from cosim.limits import DELAY_MAX_S, RATE_MAX_HZ, check_range
    from cosim.network.topology import parse_topology
    from cosim.stability import consensus_margin, consensus_rightmost_roots
    from cosim.stability.error_system import check_gains, symmetry_blocks

    top = parse_topology(topology)
    alpha, gamma = check_gains(alpha, gamma, ("--alpha", "--gamma"))
    # the aircraft's options are checked with or without --aircraft: a bad value is refused, not ignored
    check_range("--lead", lead, 0.0, 1.0, "s")
    check_range("--control-rate", control_rate, 0.0, RATE_MAX_HZ, "Hz (0: the continuous-time law only)")
    if not 1 <= count <= MAX_ROOT_COUNT:
        raise InputError("--count", count, f"must be in [1, {MAX_ROOT_COUNT}] roots per delay")
    taus = [check_range("--tau", t, 0.0, DELAY_MAX_S, "s") for t in tau or []]
    res = consensus_margin(top, alpha, gamma)
    if not taus:
        m = res["exact_margin_s"]
        taus = [0.0, 1.0, 2.0, 5.0] if not m else [0.0, 0.5 * m, m, 1.5 * m]  # m = 0: unstable without delay
    blocks = symmetry_blocks(top, alpha, gamma)
    res = {"topology": top.name, "alpha": alpha, "gamma": gamma, **res}
    if tau or max(b.size for b in blocks) <= 10:
        res["rightmost_roots"] = [
            {"tau_s": t, "roots": consensus_rightmost_roots(top, alpha, gamma, t, count, blocks)} for t in taus
        ]
    else:  # the collocation eigenproblem takes ~1 min per delay at 30 agents without symmetry
        res["rightmost_roots"] = []
        res["rightmost_roots_skipped"] = "largest invariant block has more than 10 agents; pass --tau to compute"
    if aircraft is not None:
        res.update(aircraft_margin(top, alpha, gamma, aircraft, speed, altitude, lead, control_rate))
    if as_json:
        typer.echo(_dump(res))
        return
    con = _console()
    con.print(f"{top.name}, alpha = {alpha:g}, gamma = {gamma:g}", highlight=False)
    con.print(f"exact constant-delay margin: {_fmt_margin(res['exact_margin_s'])}", highlight=False)
    if aircraft is not None:
        axes = ", ".join(f"{k} {_fmt_margin(v)}" for k, v in (res["aircraft_margin"]["per_axis"] or {}).items())
        con.print(f"{aircraft}'s loop at {speed:g} m/s, lead {lead:g} s: {_fmt_margin(res['aircraft_margin_s'])} "
                  f"({axes})", highlight=False, markup=False)
        from cosim.stability.margin import describe_margin

        if res.get("aircraft_margin_sampled"):
            con.print(f"  with the law held at {control_rate:g} Hz: "
                      f"{describe_margin(res['aircraft_margin_sampled'])}", highlight=False, markup=False)
        if res.get("aircraft_margin_coupled"):
            con.print(f"  with the couplings between the axes (continuous-time law): "
                      f"{describe_margin(res['aircraft_margin_coupled'])}", highlight=False, markup=False)
        if res.get("aircraft_margin_coupled_sampled"):
            con.print(f"  with the couplings and the law held at {control_rate:g} Hz (as flown): "
                      f"{describe_margin(res['aircraft_margin_coupled_sampled'])}", highlight=False, markup=False)
    if res["crossing"]:
        con.print(f"  first crossing at omega = {res['crossing']['omega_rad_s']:.6g} rad/s", highlight=False)
    if res.get("rightmost_roots_skipped"):
        con.print(f"rightmost roots skipped: {res['rightmost_roots_skipped']}", highlight=False)
    for item in res["rightmost_roots"]:
        # a candidate the Newton refinement did not confirm is no root of the characteristic equation (a lone
        # agent has no delayed term: only -0.5 +- 0.866j are roots; the discretisation offers more)
        kept = [r for r in item["roots"] if r.get("refined", True)]
        roots = ", ".join(f"{r['real']:+.4g}{r['imag']:+.4g}j" for r in kept) or "none confirmed"
        dropped = len(item["roots"]) - len(kept)
        note = f" ({dropped} unconfirmed candidate(s) not shown; --json lists them)" if dropped else ""
        con.print(f"tau = {item['tau_s']:g} s: {roots}{note}", highlight=False)


def aircraft_margin(top, alpha: float, gamma: float, aircraft: str, speed_mps: float, altitude_m: float,
                    lead_s: float, control_rate_hz: float = 0.0) -> dict[str, Any]:
    """``aircraft_margin_s`` and its details: the exact constant-delay margin of the loop with the aircraft's
    identified response per axis (:mod:`cosim.flight.identify`, cached) and the lead ``lead_s``; with
    ``control_rate_hz`` > 0 also ``aircraft_margin_sampled_s``, that of the law sampled and held at that rate
    with an ideal network (:mod:`cosim.stability.sampled`); where the identification kept couplings between the
    axes, ``aircraft_margin_coupled_s``, the continuous-time law's margin with them
    (:mod:`cosim.stability.coupled`), and with a control rate ``aircraft_margin_coupled_sampled_s``, that of the
    law held at that rate with them (:func:`cosim.stability.sampled.sampled_coupled_margin`)."""
    from cosim.flight.identify import identify
    from cosim.limits import RATE_MAX_HZ, check_range
    from cosim.pointmass import aircraft_lags, coupling_lags
    from cosim.stability import LoopDescription, loop_margin
    from cosim.stability.coupled import coupled_margin
    from cosim.stability.criteria import DEFAULT_BUDGET_S
    from cosim.stability.sampled import sampled_coupled_margin, sampled_margin

    check_range("--lead", lead_s, 0.0, 1.0, "s")
    check_range("--control-rate", control_rate_hz, 0.0, RATE_MAX_HZ, "Hz (0: the continuous-time law only)")
    with options_named({"aircraft": "--aircraft", "speed_mps": "--speed", "altitude_m": "--altitude"}):
        resp = identify(aircraft, speed_mps, altitude_m)
    loop = LoopDescription(top, alpha, gamma, lags=aircraft_lags(resp), lead_s=lead_s,
                           label=f"{aircraft} at {speed_mps:g} m/s")
    m = loop_margin(loop)
    out = {"aircraft_margin_s": m.json_value, "aircraft_margin": m.to_dict(),
           "aircraft": {"name": aircraft, "speed_mps": speed_mps, "altitude_m": altitude_m, "lead_s": lead_s,
                        "axes": {k: v.describe() for k, v in resp.axes.items()}}}
    couplings = coupling_lags(resp)
    if couplings:
        coupled = coupled_margin(top, alpha, gamma, loop.lags, couplings, lead_s, m.value_s)
        out["aircraft_margin_coupled_s"] = coupled.json_value
        out["aircraft_margin_coupled"] = coupled.to_dict()
    if control_rate_hz > 0:
        held_loop = replace(loop, hold_s=1.0 / control_rate_hz)
        held = sampled_margin(held_loop, continuous=m, budget_s=DEFAULT_BUDGET_S)
        out["aircraft_margin_sampled_s"] = held.json_value
        out["aircraft_margin_sampled"] = held.to_dict()
        if couplings:
            both = sampled_coupled_margin(held_loop, couplings, continuous=coupled, budget_s=DEFAULT_BUDGET_S)
            out["aircraft_margin_coupled_sampled_s"] = both.json_value
            out["aircraft_margin_coupled_sampled"] = both.to_dict()
    return out
