"""``cosim run SCENARIO``: run a scenario, write its outputs and print its key figures."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer

from cosim.cli import app, err_console, interruption_reported, on_interrupt, path_option
from cosim.outcomes import EXIT_INTERRUPTED, EXIT_OK


def default_out_dir(scenario_name: str) -> Path:
    return Path("reports") / scenario_name


def _fmt(values: Any, unit: str, digits: int = 2) -> str:
    if values is None:
        return "never"
    if isinstance(values, list):
        if len(values) > 6:  # a swarm: worst and mean instead of every agent
            vals = [v for v in values if v is not None]
            if not vals:
                return "-"
            worst = max(vals, key=abs)
            return f"worst {worst:.{digits}f}, mean {sum(vals) / len(vals):.{digits}f} {unit} over {len(values)} UAVs"
        return ", ".join("-" if v is None else f"{v:.{digits}f}" for v in values) + f" {unit}"
    return f"{values:.{digits}f} {unit}"


def summary_lines(summary: dict[str, Any]) -> list[str]:
    """Human-readable key figures of a run's summary (see :func:`cosim.metrics.summarize`)."""
    lines = []
    tol = summary.get("tolerance_m", 1.0)
    for key, label in (("reference", "reference"), ("jsbsim", "JSBSim")):
        m = summary.get(key)
        if not m:
            continue
        lines.append(
            f"{label:9s} final formation error [{_fmt(m['final_formation_error_m'], 'm')}], "
            f"speed error [{_fmt(m['final_speed_error_mps'], 'm/s')}], "
            f"along-track [{_fmt(m['final_along_track_error_m'], 'm')}]"
        )
        lines.append(
            f"{'':9s} converged (< {tol:g} m) at {_fmt(m['convergence_time_s'], 's')}, "
            f"1 % of the initial error at {_fmt(m['convergence_time_1pct_s'], 's')}, "
            f"max error {_fmt(m['max_formation_error_m'], 'm', 1)}"
        )
    dev = summary.get("deviation")
    if dev and dev.get("max_m") is not None:
        lines.append(
            f"deviation JSBSim - reference: max {dev['max_m']:.2f} m (UAV {dev['max_agent'] + 1} at "
            f"{dev['max_time_s']:.2f} s), RMS {dev['rms_m']:.2f} m"
        )
    return lines


def certificate_line(cert: dict[str, Any] | None) -> str | None:
    """One line: the loop certified and each criterion's status (:mod:`cosim.stability.certificate`)."""
    if not cert:
        return None
    if "error" in cert:
        return f"certificate failed (an internal error, exit code 1; the flight's data are kept): {cert['error']}"
    by_status: dict[str, list[str]] = {}
    for name, c in (cert.get("criteria") or {}).items():
        by_status.setdefault(c.get("status", "?"), []).append(name)
    loop = (cert.get("loop") or {}).get("summary", "")
    text = f"certificate of the flown loop ({loop}): "
    # with nothing certified, the criteria that failed follow as "not certified: ..." (said once, not twice)
    text += f"certified by {', '.join(by_status['certified'])}" if by_status.get("certified") else "certified by none"
    for status in ("not_certified", "not_applicable", "skipped"):
        if by_status.get(status):
            text += f"; {status.replace('_', ' ')}: {', '.join(by_status[status])}"
    return text


def outcome_lines(result: Any) -> list[tuple[bool, str]]:
    """``(ok, line)`` per model flown (its outcome, when, which UAVs, why), then one per blocking event."""
    lines = []
    for model, o in result.outcomes.items():
        when = "" if o.time_s is None else f" at t = {o.time_s:.2f} s"
        who = f" (UAV {', '.join(str(a + 1) for a in o.agents)})" if o.agents else ""
        lines.append((o.status == "converged", f"{model:9s} {o.status}{when}{who} {o.reason}".rstrip()))
    blocking = [e for e in result.events if e.blocking]
    for e in blocking[:MAX_EVENT_LINES]:
        lines.append((False, f"  {e.model} {e.kind} at {e.time_s:.2f} s: {e.message}"))
    if len(blocking) > MAX_EVENT_LINES:
        lines.append((False, f"  ... and {len(blocking) - MAX_EVENT_LINES} more events (summary.json)"))
    return lines


#: Blocking events printed by ``cosim run`` (the rest are in summary.json and the report).
MAX_EVENT_LINES = 8


def warning_lines(result: Any) -> list[str]:
    """One line per warning event: the pre-flight ones (the aircraft's margin below the delay bound, the
    initial state outside the certified region, ...) and those of the ideal reference (a loss of separation of
    the double integrators): they do not change the exit code, but the user should read them."""
    return [f"warning: {e.message}" if e.kind == "preflight" else
            f"warning: {e.model} {e.kind} at {e.time_s:.2f} s: {e.message}"
            for e in result.events if e.severity == "warning"]


@app.command()
def run(
    scenario: Path = typer.Argument(..., help="Scenario TOML file."),
    out: Path | None = typer.Option(None, "--out", "-o", parser=path_option,
                                     help="Output folder (default reports/<name>)."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace cosim's output already in the folder."),
    no_report: bool = typer.Option(False, "--no-report", help="Skip the HTML report."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
) -> None:
    """Run a scenario (reference and JSBSim) and write time series, summary and report.

    Exit code: 0 every model converged, 3 one did not converge, 4 a safety or degraded-flight event,
    5 a model diverged, 6 a model failed, 130 interrupted, 2 bad input, 1 internal error.
    """
    from cosim.api import run as run_api
    from cosim.output import prepare_output_dir
    from cosim.scenario import load_scenario

    sc = load_scenario(scenario)
    out_dir = prepare_output_dir(out or default_out_dir(sc.name), overwrite)
    on_interrupt(f"nothing was written to {out_dir}/")
    result = run_api(sc, out=out_dir, progress=progress, report=not no_report)
    for ok, line in outcome_lines(result):
        err_console.print(line, style="green" if ok else "red", markup=False, highlight=False)
    st = result.status
    if st.advice and not st.ok:
        err_console.print(f"  advice: {st.advice}", markup=False, highlight=False)
    for line in summary_lines(result.summary):
        err_console.print(line, markup=False, highlight=False)
    cert = certificate_line(result.certificate)
    if cert:
        err_console.print(cert, markup=False, highlight=False)
    for line in warning_lines(result):
        err_console.print(line, style="yellow", markup=False, highlight=False)
    code = result.exit_code()
    kept = " (the data up to the interruption)" if code == EXIT_INTERRUPTED else ""
    err_console.print(f"wrote {out_dir}/{kept}", markup=False, highlight=False)
    if code == EXIT_INTERRUPTED:
        interruption_reported()
    if code != EXIT_OK:
        raise typer.Exit(code)
