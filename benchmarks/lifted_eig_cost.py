"""The cost model of the sampled-data margin's time budget against the eigenvalue times measured here.

:func:`cosim.stability.sampled.sampled_margin` spends its budget in predicted seconds
(:func:`cosim.stability.sampled.predicted_eig_s`), so that a loop gets the same margin on a busy machine as on an
idle one. This measures the eigenvalues of dense random ``n x n`` maps (scipy, as the scan calls them) at the
sizes the scan builds, and prints each beside its prediction: a ratio far from 1 on the machine that runs the
scans says the constants need refitting (a ratio of 2 halves or doubles the reach of a budget, nothing else).

Output: JSON on stdout and in ``--out`` (default ``benchmarks/results/lifted_eig_cost.json``).
Usage: ``python benchmarks/lifted_eig_cost.py [--sizes 50 100 200 400 800 1200] [--repeat 3]``.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import scipy.linalg
from _output import emit

from cosim.stability.sampled import EIG_COST_POWER, EIG_COST_S, predicted_eig_s

RESULTS = Path(__file__).resolve().parent / "results"


def measure(size: int, repeat: int, rng: np.random.Generator) -> float:
    """Median time (s) of the eigenvalues of a dense random ``size x size`` matrix."""
    times = []
    for _ in range(repeat):
        a = rng.normal(size=(size, size))
        t0 = time.perf_counter()
        scipy.linalg.eigvals(a, overwrite_a=True, check_finite=False)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[50, 100, 200, 400, 800, 1200])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", type=Path, default=RESULTS / "lifted_eig_cost.json")
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    rows = []
    for n in args.sizes:
        measured = measure(n, args.repeat, rng)
        rows.append({"size": n, "measured_s": measured, "predicted_s": predicted_eig_s(n),
                     "measured_over_predicted": measured / predicted_eig_s(n)})
    emit({"machine": platform.platform(), "processor": platform.processor(),
          "model": {"EIG_COST_S": EIG_COST_S, "EIG_COST_POWER": EIG_COST_POWER}, "sizes": rows}, args.out)


if __name__ == "__main__":
    main()
