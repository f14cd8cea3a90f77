"""The identification across the aircraft's speed range: does it fly and fit to the same standard everywhere?

``tests/test_identify.py`` checks the identification at 20 m/s (every test run) and near the speed floor (18 m/s,
17.8 m/s is the floor); this study flies it at every speed of ``--speeds`` (the default adds 25 m/s and the
top of the range, 30 m/s against the 32.3 m/s ceiling, which the suite flew until stop 24) and checks each
against the suite's standard:

* every axis validates on fresh data (variance accounted for > 0.95) with a gain within 0.8-1.2 (guidance
  inverts the point-mass model: K near 1);
* the cross-track surface authority's bank reversals fly, and its limited model explains them better than the
  linear one (``vaf_limited > vaf_linear``).

Each identification flies without the cache (about 40-60 s each on the 2-core machine). Output: JSON on stdout
and in ``--out`` (default ``benchmarks/results/identify_speed_range.json``), one row per speed with the figures
and ``meets_standard``.

Usage: ``python benchmarks/identify_speed_range.py [--aircraft aerosonde] [--speeds 18 20 25 30]``.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

from _output import emit

from cosim.flight.identify import run_identification

RESULTS = Path(__file__).resolve().parent / "results"


def judge(response) -> dict:
    """The suite's standard on one identification (module docstring), with the figures it reads."""
    axes = {name: {"vaf_validation": ax.vaf_validation, "gain": ax.gain, "kind": ax.kind}
            for name, ax in response.axes.items()}
    cross = response.axes["cross"].authority
    authority = None if cross is None else {k: cross[k] for k in ("selected", "vaf_limited", "vaf_linear")}
    fits = all(a["vaf_validation"] > 0.95 and 0.8 < a["gain"] < 1.2 for a in axes.values())
    explained = authority is not None and bool(authority["selected"]) and (
        authority["vaf_limited"] > authority["vaf_linear"])
    return {"axes": axes, "cross_authority": authority, "meets_standard": bool(fits and explained)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--aircraft", default="aerosonde")
    ap.add_argument("--speeds", type=float, nargs="+", default=[18.0, 20.0, 25.0, 30.0])
    ap.add_argument("--altitude", type=float, default=300.0)
    ap.add_argument("--out", type=Path, default=RESULTS / "identify_speed_range.json")
    args = ap.parse_args()
    rows = []
    for speed in args.speeds:
        t0 = time.perf_counter()
        try:
            row = judge(run_identification(args.aircraft, speed, args.altitude).response)
        except Exception as exc:  # a speed that cannot be identified is a finding, not a crash of the study
            row = {"error": f"{type(exc).__name__}: {exc}", "meets_standard": False}
        rows.append({"speed_mps": speed, **row, "time_s": round(time.perf_counter() - t0, 1)})
    emit({"machine": platform.platform(), "aircraft": args.aircraft, "altitude_m": args.altitude,
          "speeds": rows, "all_meet_standard": all(r["meets_standard"] for r in rows)}, args.out)


if __name__ == "__main__":
    main()
