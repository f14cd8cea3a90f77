"""``cosim sweep SWEEP.toml``: a parameter sweep on local processes or a Dask cluster."""

from __future__ import annotations

from pathlib import Path

import typer

from cosim.cli import app, err_console, on_interrupt, path_option


@app.command()
def sweep(
    sweep_file: Path = typer.Argument(..., help="Sweep TOML file (see cosim.campaign)."),
    workers: int | None = typer.Option(None, "--workers", "-j", help="Local worker processes (default: CPU count)."),
    dask: str | None = typer.Option(None, "--dask", help="Dask scheduler address, e.g. tcp://host:8786."),
    out: Path | None = typer.Option(None, "--out", "-o", parser=path_option,
                                     help="Sweep folder (default reports/sweeps/<name>)."),
    overwrite: bool = typer.Option(False, "--overwrite",
                                   help="Delete cosim's output in the folder first (default: resume this sweep)."),
    no_report: bool = typer.Option(False, "--no-report", help="Skip report.html."),
    retry_failed: bool = typer.Option(False, "--retry-failed", help="Run again the runs recorded as failed."),
    progress: bool = typer.Option(True, "--progress/--no-progress", help="Show a progress bar."),
) -> None:
    """Run (or resume) a sweep: one folder per run, table.parquet/.csv and an aggregated report.html."""
    from cosim.campaign import default_sweep_dir, load_sweep_spec, run_sweep
    from cosim.errors import InputError

    if workers is not None and dask is not None:
        raise InputError("--workers", workers, "cannot be combined with --dask (the cluster sets the workers)")
    if workers is not None and workers < 1:
        raise InputError("--workers", workers, "needs at least 1 worker (default: the CPU count)")
    where = out or default_sweep_dir(load_sweep_spec(sweep_file).name)
    on_interrupt(f"the runs finished so far are kept in {where}/runs; run the same command again to resume")
    res = run_sweep(sweep_file, workers=workers, dask_address=dask, out=out, progress=progress,
                    report=not no_report, retry_failed=retry_failed, overwrite=overwrite)
    t = res.timing
    colour = "green" if t["failed"] == 0 else "yellow"
    err_console.print(
        f"[{colour}]{t['runs']} runs[/]: {t['computed']} computed, {t['skipped']} already done, "
        f"{t['failed']} failed; {t['wall_s']:.1f} s on {t['executor']}",
        highlight=False,
    )
    if t.get("batch_errors"):
        err_console.print(f"warning: {t['batch_errors']} reference runs were integrated one by one because their "
                          "batch failed (see batch_error in their record.json)", markup=False, highlight=False)
    for glob in t.get("unmatched_metrics") or []:
        err_console.print(f"warning: metrics = {glob!r} matches no column of the table (the sweep file's metrics "
                          "globs pick columns such as 'ref.convergence_time_s' or 'cert.*')", markup=False,
                          highlight=False)
    err_console.print(f"wrote {res.out}/ (table.parquet, table.csv{', report.html' if res.report else ''})",
                      markup=False, highlight=False)
