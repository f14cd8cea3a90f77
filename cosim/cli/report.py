"""``cosim report RUN_DIR``: rebuild ``report.html`` (and ``flight.acmi``) from a saved run."""

from __future__ import annotations

from pathlib import Path

import typer

from cosim.cli import app, err_console, path_option


@app.command()
def report(
    run_dir: Path = typer.Argument(..., help="A run folder written by `cosim run` (holds summary.json, ...)."),
    out: Path | None = typer.Option(None, "--out", "-o", parser=path_option,
                                     help="Where to write report.html (default: RUN_DIR)."),
    acmi: bool = typer.Option(True, "--acmi/--no-acmi", help="Also write the Tacview recording flight.acmi."),
    overwrite: bool = typer.Option(False, "--overwrite",
                                   help="Write into an --out folder that holds another run's files (its report.html "
                                        "and flight.acmi are replaced)."),
) -> None:
    """Rebuild the HTML report (and the Tacview flight.acmi) of a saved run."""
    from cosim.errors import InputError
    from cosim.output import check_writable, cosim_entries
    from cosim.report import write_report
    from cosim.results import RunResult

    if not run_dir.is_dir():
        raise InputError("RUN_DIR", str(run_dir), "must be an existing folder written by `cosim run`")
    check_writable(out or run_dir)  # before the (slow) load
    if out is not None and out.is_dir() and out.resolve() != run_dir.resolve() and not overwrite:
        theirs = cosim_entries(out)
        if theirs:
            raise InputError("--out", str(out), f"holds another run's or sweep's files ({theirs[0].name}, ...): the "
                             "report would sit beside them; choose a new folder or the run's own, or pass --overwrite")
    try:
        result = RunResult.load(run_dir)  # InputError when the folder holds no run
    except InputError:
        raise
    except (ValueError, KeyError, TypeError, OSError) as exc:  # files there, but not as cosim wrote them
        raise InputError("RUN_DIR", str(run_dir), f"must hold a run as `cosim run` wrote it; reading it failed "
                         f"({type(exc).__name__}: {exc})") from None
    path = write_report(result, out or run_dir, acmi=acmi)
    err_console.print(f"wrote {path}", highlight=False)
