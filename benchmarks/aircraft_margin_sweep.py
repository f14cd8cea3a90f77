"""Does the aircraft's delay margin hold in flight? A constant-delay sweep per axis, JSBSim against the models.

``cosim margin -t complete:3 --alpha 0.2 --gamma 0.3 --aircraft aerosonde`` predicts, per path axis, the
constant delay at which the loop with the identified lags loses stability, for the continuous-time law and for
the law held at the control rate as it is flown (:mod:`cosim.stability.sampled`). This study measures the same
margins by flying: ``scenarios/lowgain_k3.toml`` (complete:3, alpha 0.2, gamma 0.3, ideal network, law held
at 20 Hz) started at the slots, at the reference velocity, with a differential offset of ``--offset`` metres
on one axis (UAV 1 +offset, UAV 2 -offset, UAV 3 at its slot), at a grid of constant delays. Each model --
the ideal reference, the point-mass model (identified lags and envelope) and JSBSim -- gives the growth rate
of its formation error: the least-squares slope of log(peak error) over windows of ``--window`` s after the
first ``--skip`` s (1/s; > 0 grows). The measured margin of a model is where its growth rate crosses zero,
linearly interpolated between the bracketing delays (None if it does not cross in the grid).

The offset is small so that no limit is reached (the linear margin is what is checked); near the margin the
motion is a slow oscillation, so the flights are long (``--duration``).

Run: ``python benchmarks/aircraft_margin_sweep.py [--delays 0.3:0.8:0.05] [--out benchmarks/results/...]``
(about 5 s per delay and axis). JSON on stdout and in ``--out``.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from _output import emit  # noqa: E402  (benchmarks/, the script's own folder)

AXIS_INDEX = {"along": 0, "cross": 1, "vertical": 2}  # NED components of the path axes at course 0
MODELS = ("reference", "pointmass", "jsbsim")


def sweep_scenario(axis: str, delay_s: float, offset_m: float, duration_s: float):
    """lowgain_k3 at a constant ``delay_s``, started at the slots with the differential offset on ``axis``."""
    from cosim.scenario import load_scenario, read_toml, scenario_from_dict

    base = read_toml(ROOT / "scenarios" / "lowgain_k3.toml", "scenario")
    sc = load_scenario(ROOT / "scenarios" / "lowgain_k3.toml")
    k = AXIS_INDEX[axis]
    positions = np.zeros((3, 3))
    positions[0, k], positions[1, k] = offset_m, -offset_m
    velocity = list(map(float, sc.reference.velocity_mps))
    base.update(name=f"margin_{axis}_{delay_s:.3f}", duration_s=duration_s)
    base["delay"] = {"kind": "constant", "max_delay_s": float(delay_s)}
    base["initial"] = {"kind": "explicit", "relative_to": "slot", "positions_m": positions.tolist(),
                       "velocities_mps": [velocity] * 3}
    return scenario_from_dict(base, f"margin sweep {axis} {delay_s}")


def growth_rate(t: np.ndarray, error: np.ndarray, skip_s: float, window_s: float) -> float | None:
    """Slope of log(peak of ``error`` ``(T,)`` per window) after ``skip_s`` (1/s); None if not finite."""
    edges = np.arange(skip_s, t[-1] + 1e-9, window_s)
    peaks, mids = [], []
    for lo, hi in itertools.pairwise(edges):
        sel = (t >= lo) & (t < hi)
        if not sel.any() or not np.all(np.isfinite(error[sel])):
            break
        peaks.append(max(float(error[sel].max()), 1e-12))
        mids.append(0.5 * (lo + hi))
    if len(peaks) < 2:
        return None
    return float(np.polyfit(mids, np.log(peaks), 1)[0])


def crossing(delays: list[float], rates: list[float | None]) -> float | None:
    """The first delay where the growth rate turns from <= 0 to > 0 (linear interpolation), or None."""
    for (d0, r0), (d1, r1) in itertools.pairwise(zip(delays, rates, strict=True)):
        if r0 is None or r1 is None:
            continue
        if r0 <= 0 < r1:
            return float(d0 + (d1 - d0) * (-r0) / (r1 - r0))
    return None


def fly(axis: str, delay_s: float, args) -> dict[str, float | None]:
    """Growth rates of the three models at one delay on one axis."""
    from cosim import api

    sc = sweep_scenario(axis, delay_s, args.offset, args.duration)
    result = api.run(sc, certificate=False)
    rates = {}
    for name in MODELS:
        traj = getattr(result, name, None)
        rates[name] = None if traj is None else growth_rate(traj.t, differential(traj, sc, axis), args.skip,
                                                           args.window)
    return rates


def differential(traj, scenario, axis: str) -> np.ndarray:
    """``(T,)`` |(q_1 - q_2) - (c_1 - c_2)| on ``axis`` (m): the mode the offset excites. The formation error's
    norm would mix in the other axes and the common along-track offset JSBSim keeps behind the reference."""
    k = AXIS_INDEX[axis]
    slots = np.asarray(scenario.offsets)
    return np.abs(traj.q[:, 0, k] - traj.q[:, 1, k] - (slots[0, k] - slots[1, k]))


def predicted_margins() -> dict[str, float | None]:
    """The aircraft's margin per axis, as ``cosim margin --aircraft`` gives it."""
    from cosim.cli.certify import aircraft_margin
    from cosim.scenario import load_scenario

    sc = load_scenario(ROOT / "scenarios" / "lowgain_k3.toml")
    speed = float(np.linalg.norm(sc.reference.velocity_mps))
    res = aircraft_margin(sc.build_topology(), sc.control.alpha, sc.control.gamma, sc.agents.aircraft, speed,
                          -float(sc.reference.position_m[2]), float(sc.flight.lag_compensation_s),
                          float(sc.control.control_rate_hz))
    return {"continuous_law": res["aircraft_margin"]["per_axis"],
            "law_held_at_control_rate": res["aircraft_margin_sampled"]["per_axis"]}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--delays", default="0.3:0.8:0.05", help="start:stop:step (s), stop included")
    parser.add_argument("--axes", default="along,cross,vertical")
    parser.add_argument("--offset", type=float, default=1.0, help="differential offset (m)")
    parser.add_argument("--duration", type=float, default=90.0)
    parser.add_argument("--skip", type=float, default=15.0)
    parser.add_argument("--window", type=float, default=15.0)
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "aircraft_margin_sweep.json")
    args = parser.parse_args(argv)
    start, stop, step = (float(x) for x in args.delays.split(":"))
    delays = [round(d, 6) for d in np.arange(start, stop + step / 2, step)]
    began = time.perf_counter()
    out = {"delays_s": delays, "offset_m": args.offset, "duration_s": args.duration, "axes": {}}
    try:
        out["predicted_margin_s"] = predicted_margins()
    except Exception as exc:  # the study stands without the prediction
        out["predicted_margin_s"] = {"error": str(exc)}
    for axis in args.axes.split(","):
        rates = {name: [] for name in MODELS}
        for d in delays:
            for name, rate in fly(axis, d, args).items():
                rates[name].append(rate)
            print(f"{axis} d={d:.3f}: " + ", ".join(f"{m} {r[-1]}" for m, r in rates.items()), file=sys.stderr)
        out["axes"][axis] = {"growth_rate_per_s": rates,
                             "measured_margin_s": {m: crossing(delays, r) for m, r in rates.items()}}
    out["wall_time_s"] = time.perf_counter() - began
    emit(out, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
