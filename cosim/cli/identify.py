"""``cosim identify AIRCRAFT``: the aircraft's response to acceleration commands and its envelope.

Flies the identification of :mod:`cosim.flight.identify` (or reads it from the cache) and prints one
line per axis and the envelope, or the JSON with ``--json``; ``--out DIR`` also writes
``identification.json`` and the figure ``identification.png``.
"""

from __future__ import annotations

import json
from pathlib import Path

import typer

from cosim.cli import app, options_named, path_option
from cosim.scenario import DEFAULT_FDM_RATE_HZ as FDM_RATE_HZ


def axis_line(axis) -> str:
    """One line: the selected model, its parameters, the phase delay at 3 rad/s and the VAF; a second for the
    surface authority where one was measured."""
    delay = float(axis.phase_delay_s(3.0))
    line = (f"{axis.axis:9s} {axis.describe()}; delay at 3 rad/s {delay:.3f} s; "
            f"VAF fit {axis.vaf_fit:.4f}, validation {axis.vaf_validation:.4f}")
    a = axis.authority
    if a is not None:
        verdict = "kept" if a["selected"] else "not kept"
        line += (f"\n{'':9s} surface authority: d {a['damping_per_s']:.2f} 1/s, L {a['limit']:.1f} (rate limit "
                 f"{a['limit'] / max(a['damping_per_s'], 1e-12):.1f}); reversals VAF {a['vaf_linear']:.3f} linear, "
                 f"{a['vaf_limited']:.3f} limited ({verdict}); measured at "
                 + ", ".join(f"{v:.1f}" for v in a["speeds_mps"]) + " m/s")
    return line


def envelope_lines(env) -> list[str]:
    """The envelope in three lines (box and realised accelerations, speeds, bandwidths)."""
    real = env.realised_mps2
    lines = [
        f"box      along [{env.along_mps2[0]:.2f}, {env.along_mps2[1]:.2f}], cross +-{env.cross_mps2:.2f}, "
        f"vertical [{env.vertical_mps2[0]:.2f}, {env.vertical_mps2[1]:.2f}] m/s^2; realised beyond it: "
        + ", ".join(f"{k} [{v[0]:.2f}, {v[1]:.2f}]" for k, v in real.items()),
        f"speed    floor {env.min_speed_mps:.2f} m/s, full-throttle top speed {env.max_speed_mps:.2f} m/s",
    ]
    top = env.bandwidth_search_rad_s[1]
    parts = [(f"{k} > {top:g} rad/s" if w is None else f"{k} {w:.2f} rad/s")
             + f" at {env.bandwidth_amplitude_mps2[k]:.2f} m/s^2" for k, w in env.bandwidth_rad_s.items()]
    lines.append("stops    surfaces reach a stop above: " + ", ".join(parts))
    return lines


#: The identification's parameters and the options that set them (for messages).
IDENTIFY_OPTIONS = {"aircraft": "AIRCRAFT", "speed_mps": "--speed", "altitude_m": "--altitude",
                    "fdm_rate_hz": "--fdm-rate"}


@app.command("identify")
def identify_cmd(
    aircraft: str = typer.Argument(..., help="Model folder under aircraft/ (e.g. aerosonde)."),
    speed: float = typer.Option(20.0, "--speed", help="Airspeed of straight level flight (m/s)."),
    altitude: float = typer.Option(300.0, "--altitude", help="Altitude (m above sea level)."),
    fdm_rate: float = typer.Option(FDM_RATE_HZ, "--fdm-rate", help="JSBSim rate (Hz); default the scenarios' "
                                   "default flight.fdm_rate_hz."),
    as_json: bool = typer.Option(False, "--json", help="Print the identification as JSON."),
    out: Path | None = typer.Option(None, "--out", "-o", parser=path_option,
                                     help="Write identification.json and .png here."),
    no_cache: bool = typer.Option(False, "--no-cache", help="Fly again; neither read nor write the cache."),
) -> None:
    """Identify how AIRCRAFT realises acceleration commands (per axis) and measure its envelope."""
    from cosim.flight.identify import identification

    if out is not None:
        from cosim.output import check_writable

        check_writable(out)  # before the flights: a file or an unwritable place is bad input, not a crash
    with options_named(IDENTIFY_OPTIONS):
        ident = identification(aircraft, speed, altitude, fdm_rate_hz=fdm_rate, cache=not no_cache,
                               records=out is not None)
    r = ident.response
    if out is not None:
        from cosim.report.identify_plots import identification_figure

        out.mkdir(parents=True, exist_ok=True)
        (out / "identification.json").write_text(json.dumps(r.to_dict(), indent=2, allow_nan=False) + "\n")
        identification_figure(ident).savefig(out / "identification.png", dpi=110)
    if as_json:
        typer.echo(json.dumps(r.to_dict(), indent=2, allow_nan=False))
        return
    typer.echo(f"{r.aircraft} at {r.speed_mps:g} m/s, {r.altitude_m:g} m (FDM {r.fdm_rate_hz:g} Hz): "
               "realised / commanded acceleration per axis")
    for name in r.axes:
        typer.echo(axis_line(r.axes[name]))
    for line in envelope_lines(r.envelope):
        typer.echo(line)
    if out is not None:
        typer.echo(f"wrote {out}/identification.json, identification.png")
