"""The Jensen d* bisection with its problem reused (delays as cvxpy parameters) against a rebuild per solve.

A d* search (``Jensen().certify`` with ``max_delay``) solves one LMI structure at a dozen or more delay bounds.
:func:`cosim.stability.jensen.solve_jensen` keeps the built problems (``PROBLEM_CACHE_SIZE``) with the delay
scalars as DPP parameters, so cvxpy compiles each structure once. This study runs every case twice in one
process, first with the cache off (size 0: every solve builds and compiles its problem, as before stop 25), then
on; it reports both wall times, their ratio, the solve counts and both d*, which must be equal (the same
problem, only compiled once).

Cases: the double-integrator consensus loop on complete:3, ring:6 and a random 10-agent graph (rate-free and
rate-bounded), and the aircraft's loop of scenarios/paper.toml as flown (identified responses, 20 Hz hold; three
axes, its invariant blocks).

Usage: ``python benchmarks/bench_dstar_reuse.py [--out FILE]``. About 2 minutes.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from _output import emit  # noqa: E402  (benchmarks/, the script's own folder)

from cosim.network.topology import parse_topology  # noqa: E402
from cosim.stability import jensen  # noqa: E402
from cosim.stability.criteria import Jensen, Options  # noqa: E402
from cosim.stability.loop import LoopDescription  # noqa: E402


def cases() -> dict[str, LoopDescription]:
    from cosim import runner
    from cosim.scenario import load_scenario
    from cosim.stability.loop import loop_from_scenario

    out = {}
    for spec, rate in (("complete:3", 0.5), ("ring:6", None), ("random:10:0.3:1", 0.3)):
        out[f"{spec} rho={rate}"] = LoopDescription(parse_topology(spec), 1.0, 1.0, network_delay_s=0.2,
                                                    delay_rate=rate)
    sc = load_scenario(ROOT / "scenarios" / "paper.toml")
    model, _ = runner.aircraft_model(sc)
    out["paper.toml aircraft loop, as flown"] = loop_from_scenario(sc, "flown", lags=model.lags)
    return out


def run(loop: LoopDescription, cache_size: int) -> dict:
    jensen.PROBLEM_CACHE_SIZE = cache_size
    jensen._PROBLEMS.clear()
    t0 = time.perf_counter()
    cert = Jensen().certify(loop, Options(budget_s=None, max_delay=True, decay=False))
    wall = time.perf_counter() - t0
    d = cert.to_dict()
    return {"wall_s": round(wall, 3), "status": d["status"], "d_star_s": d["bound"].get("value_s"),
            "solves": d.get("solves")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "bench_dstar_reuse.json")
    args = ap.parse_args()
    default = jensen.PROBLEM_CACHE_SIZE
    rows = {}
    for name, loop in cases().items():
        rebuilt = run(loop, 0)
        reused = run(loop, default)
        rows[name] = {"rebuild_per_solve": rebuilt, "reused": reused,
                      "speedup": round(rebuilt["wall_s"] / reused["wall_s"], 2) if reused["wall_s"] else None,
                      "same_d_star": rebuilt["d_star_s"] == reused["d_star_s"]}
    jensen.PROBLEM_CACHE_SIZE = default
    emit({"cases": rows, "all_same_d_star": all(r["same_d_star"] for r in rows.values())}, args.out)


if __name__ == "__main__":
    main()
