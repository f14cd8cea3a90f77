"""``cosim design``: gains that hold in flight (:mod:`cosim.design`)."""

from __future__ import annotations

import json
from pathlib import Path

import typer

from cosim.cli import app, options_named, path_option


@app.command()
def design(
    scenario: Path | None = typer.Argument(None, help="Scenario TOML file (or use --topology, --d, --rho)."),
    topology: str | None = typer.Option(None, "--topology", "-t", help="paper, complete:N, path:N, ring:N, ..."),
    d: float | None = typer.Option(None, "--d", help="Delay bound d (s, > 0), with --topology."),
    rho: float = typer.Option(0.0, "--rho", help="Delay-rate bound rho in [0, 1), with --topology."),
    aircraft: str | None = typer.Option(None, "--aircraft", help="Design for this aircraft's loop (identified "
                                        "lags, bandwidth and envelope), with --topology."),
    control_rate: float = typer.Option(20.0, "--control-rate", help="The law's rate (Hz), with --topology."),
    write: Path | None = typer.Option(None, "--write", parser=path_option,
                                       help="Write the scenario with the designed gains here."),
    as_json: bool = typer.Option(False, "--json", help="Print JSON instead of text."),
) -> None:
    """Design alpha, gamma and an edge-weight scale: the largest guaranteed decay rate of the loop that will
    be flown, certified at the delay class, within the bandwidth and the envelope."""
    from cosim.design import design as run_design
    from cosim.design import problem_from_scenario, write_designed_scenario
    from cosim.errors import InputError

    if (scenario is None) == (topology is None):
        raise InputError("design", "SCENARIO and --topology" if scenario else "neither",
                         "give a scenario file, or --topology with --d")
    if write is not None:
        if scenario is None:
            raise InputError("--write", str(write), "needs a scenario to write a variant of")
        from cosim.output import check_writable_file

        check_writable_file(write, "--write")  # before the design's minutes of LMIs, not after them
    if scenario is not None:
        from cosim.flight.identify import identify_for_scenario
        from cosim.runner import aircraft_model
        from cosim.scenario import load_scenario

        sc = load_scenario(scenario)
        model, _err = aircraft_model(sc)
        response = identify_for_scenario(sc) if model is not None else None
        problem = problem_from_scenario(sc, model, response)
    else:
        problem = _topology_problem(topology, d, rho, aircraft, control_rate)
    result = run_design(problem)
    if write is not None:
        write_designed_scenario(sc, result, write)
    if as_json:
        from cosim.stability import json_default

        typer.echo(json.dumps(result.to_dict(), indent=2, default=json_default))
        return
    cert = result.certificate
    typer.echo(f"loop: {problem.loop.summary()}")
    typer.echo(f"alpha = {result.alpha:g}, gamma = {result.gamma:g}, edge weight x {result.weight:g}: guaranteed "
               f"decay rate {result.decay_rate_per_s:.4g} 1/s (small gain, any delay signal), bandwidth "
               f"{result.bandwidth_rad_s:.3g} rad/s" + (f" (limit {problem.bandwidth_rad_s:.3g})"
                                                        if problem.bandwidth_rad_s else ""))
    margin = cert["exact_margin_s"]
    typer.echo("certified by " + (", ".join(cert.get("certified_by") or []) or "no criterion")
               + f"; exact constant-delay margin {'infinite' if margin is None else format(margin, '.4g') + ' s'}")
    if result.demand_ratio is not None:
        typer.echo("initial demand / box (along, cross, vertical): "
                   + ", ".join(f"{x:.3g}" for x in result.demand_ratio))
    for note in result.notes:
        typer.echo(f"note: {note}")
    if write is not None:
        typer.echo(f"wrote {write}")


def _topology_problem(topology: str, d: float | None, rho: float, aircraft: str | None, control_rate: float):
    from cosim.design import DesignProblem
    from cosim.errors import InputError
    from cosim.limits import RATE_MAX_HZ, check_range
    from cosim.network.topology import parse_topology
    from cosim.stability import LoopDescription
    from cosim.stability.report import check_delay_class

    if d is None:
        raise InputError("--d", d, "required with --topology: the delay bound (s, > 0)")
    rho, d = check_delay_class(rho, d, ("--rho", "--d"))
    control_rate = check_range("--control-rate", control_rate, 0.0, RATE_MAX_HZ, "Hz", low_open=True)
    top = parse_topology(topology)
    lags, bw, box, couplings = None, None, None, ()
    if aircraft is not None:
        import numpy as np

        from cosim.flight.identify import identify
        from cosim.pointmass import aircraft_lags, coupling_lags

        with options_named({"aircraft": "--aircraft"}):
            resp = identify(aircraft)
        lags, env = aircraft_lags(resp), resp.envelope
        couplings = coupling_lags(resp)
        bw = env.bandwidth_rad_s.get("cross")
        box = np.array([min(abs(env.along_mps2[0]), env.along_mps2[1]), env.cross_mps2,
                        min(abs(env.vertical_mps2[0]), env.vertical_mps2[1])])
    loop = LoopDescription(top, 1.0, 1.0, network_delay_s=d, delay_rate=rho, hold_s=1.0 / control_rate, lags=lags,
                           lead_s=0.1 if lags is not None else 0.0, label="design")
    return DesignProblem(loop, bw, box_mps2=box, couplings=couplings)
