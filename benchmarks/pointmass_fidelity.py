"""How well does the point-mass model predict JSBSim? The shipped scenarios and other seeds of them.

Each flight is a full ``cosim run`` without the certificate (:func:`cosim.api.run`): the reference, the
point-mass model and JSBSim from one initial state and one delay realisation. Per flight it records each
model's outcome and convergence time, the RMS distance of the point masses and of the reference to JSBSim
over the window all models flew (summary.json's ``gap`` block; until stop 24 the reference's distance was over
JSBSim's whole flight, the point masses' over their own), and their ratio (issue #9 asks at most a third).
The summary gives, over all flights, the mean and median ratio, on how many the point masses' outcome is
JSBSim's, and on how many of those that converge in both the convergence time is within 25 %.

The default set is the one the README reports: every shipped scenario with a JSBSim fleet but
``paper_ideal`` (no JSBSim), plus 21 flights of them with other seeds (``DEFAULT_SEEDS``; a seed changes the
initial states and the delays, and the turbulence where there is one). About 3 minutes on 2 workers.

Usage: ``python benchmarks/pointmass_fidelity.py [--flights paper:1,2 swarm10:10] [--workers 2] [--out FILE]``.
JSON on stdout and in ``--out``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from _output import emit  # noqa: E402  (benchmarks/, the script's own folder)

SHIPPED = ("paper", "paper_tracking", "lowgain_k3", "lowgain_k3_designed", "ring5_vee", "ring5_vee_designed",
           "paper_faults", "paper_wind", "swarm10", "swarm30")
#: Other seeds flown besides each scenario's own (the README's 31 flights).
DEFAULT_SEEDS = {"paper": (2, 3, 4, 5), "paper_tracking": (3, 4, 5), "paper_faults": (2, 3),
                 "lowgain_k3_designed": (2, 3, 4), "ring5_vee": (2, 4, 5, 6, 8), "ring5_vee_designed": (2,),
                 "swarm10": (11, 12, 13)}


def fly(name: str, seed: int | None) -> dict:
    """One flight of ``scenarios/<name>.toml`` (its own seed when None): outcomes, times, distances."""
    from cosim.api import run
    from cosim.scenario import load_scenario

    sc = load_scenario(ROOT / "scenarios" / f"{name}.toml")
    if seed is not None and seed != sc.seed:
        sc = sc.model_copy(update={"seed": seed})
    began = time.perf_counter()
    result = run(sc, certificate=False)
    s = result.summary
    row = {"scenario": name, "seed": sc.seed, "wall_s": round(time.perf_counter() - began, 1)}
    for model in ("reference", "pointmass", "jsbsim"):
        out = result.outcomes.get(model)
        row[model] = {"outcome": None if out is None else out.status,
                      "convergence_time_s": (s.get(model) or {}).get("convergence_time_s")}
    # over the window every model flew (summary.json's gap block): a model stopped early is not compared with
    # the other's distance over a longer (or shorter) flight
    gap = s.get("gap") or {}
    row["rms_reference_m"], row["rms_pointmass_m"] = gap.get("ideal_to_jsbsim_rms_m"), gap.get("rest_rms_m")
    row["window_s"] = gap.get("window_s")
    row["ratio"] = (row["rms_pointmass_m"] / row["rms_reference_m"]
                    if row["rms_reference_m"] and row["rms_pointmass_m"] is not None else None)
    return row


def summarise(rows: list[dict]) -> dict:
    """Mean and median ratio; outcome agreement; convergence times within 25 % where both converge."""
    ratios = [r["ratio"] for r in rows if r["ratio"] is not None]
    agree = [r["pointmass"]["outcome"] == r["jsbsim"]["outcome"] for r in rows]
    both = [r for r in rows if r["pointmass"]["outcome"] == r["jsbsim"]["outcome"] == "converged"
            and r["jsbsim"]["convergence_time_s"]]
    within = [abs(r["pointmass"]["convergence_time_s"] - r["jsbsim"]["convergence_time_s"])
              <= 0.25 * r["jsbsim"]["convergence_time_s"] for r in both]
    return {"flights": len(rows), "ratio_mean": statistics.mean(ratios) if ratios else None,
            "ratio_median": statistics.median(ratios) if ratios else None,
            "ratio_at_most_a_third": sum(x <= 1 / 3 for x in ratios),
            "outcome_agrees": sum(agree), "converged_in_both": len(both),
            "convergence_time_within_25_percent": sum(within)}


def parse_flights(specs: list[str] | None) -> list[tuple[str, int | None]]:
    """``name:seed,seed`` items (a bare name: its own seed) or, when None, the default set."""
    if specs is None:
        own = [(name, None) for name in SHIPPED]
        return own + [(name, seed) for name, seeds in DEFAULT_SEEDS.items() for seed in seeds]
    out = []
    for spec in specs:
        name, _, seeds = spec.partition(":")
        out += [(name, int(s)) for s in seeds.split(",")] if seeds else [(name, None)]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--flights", nargs="+", default=None, help="name[:seed,seed] (default: the README's 31)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "pointmass_fidelity.json")
    args = ap.parse_args(argv)
    flights = parse_flights(args.flights)
    began = time.perf_counter()
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        rows = list(pool.map(fly, *zip(*flights, strict=True)))
    out = {"summary": summarise(rows), "flights": rows, "wall_time_s": round(time.perf_counter() - began, 1)}
    emit(out, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
