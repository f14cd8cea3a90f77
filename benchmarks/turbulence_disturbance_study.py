"""Turbulence as an acceleration disturbance of the point-mass model: measured in JSBSim, flown on point masses.

The point-mass model (``cosim/pointmass.py``) flies no turbulence. This study asks what it would predict if it
carried turbulence the simplest honest way, as an equivalent acceleration disturbance per path axis:

1. **Measure.** One aircraft flies straight and level through the scenario's turbulence for ``--measure-s``
   seconds with no command (the real guidance, autopilot and airframe; :class:`cosim.flight.excitation.Condition`),
   once per ``--measure-seeds`` (120 s by default: with no command nothing holds the speed once an updraft has
   closed the throttle, and over 300 s moderate turbulence took seed 1 past the 40 m/s overspeed limit at 282 s).
   Its realised path-frame acceleration is the disturbance; each axis is fitted by a
   first-order Gauss-Markov process: its standard deviation and its 1/e correlation time.
2. **Fly.** The scenario flies once in JSBSim; the point masses then fly from JSBSim's trimmed start, with its
   delay realisation, once per ``--noise-seeds``, with that Gauss-Markov disturbance added to their realised
   acceleration (``fly_pointmass(disturbance_mps2=...)``).

With ``--scenario-seeds`` step 2 is repeated for each scenario seed (initial states, delays and turbulence
all change with it): in turbulence one JSBSim flight cannot say what the model should predict, the outcome
rates over seeds can.

It prints JSON: the fitted disturbance, per scenario seed and model its outcome, convergence time,
formation-error RMS per NED axis after ``--late-s`` and the share of that time at the thrust limit, and the
share of flights that settled per model.

Usage: ``python benchmarks/turbulence_disturbance_study.py [--scenario scenarios/paper_wind.toml]
[--scenario-seeds 1 2 3] [--measure-s 120] [--measure-seeds 1 2] [--noise-seeds 1 2 3 7] [--late-s 60]``.
About 2 minutes a scenario seed.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from cosim import coordinator, metrics
from cosim import pointmass as pm
from cosim.flight.excitation import Condition
from cosim.flight.identify import PROJECT_ROOT, flight_dict
from cosim.scenario import load_scenario, scenario_from_dict


class TurbulentCondition(Condition):
    """A :class:`Condition` whose flights cross ``environment`` (a scenario's ``[environment]``) with ``seed``."""

    def __init__(self, *args, environment: dict, seed: int, **kwargs):
        super().__init__(*args, **kwargs)
        self.environment, self.seed = environment, seed

    def scenario(self, duration_s: float):
        data = super().scenario(duration_s).model_dump(mode="json")
        data.update(environment=self.environment, seed=self.seed)
        return scenario_from_dict(data, "turbulence measurement")


def measure(sc, duration_s: float, seeds: list[int]) -> dict[str, dict[str, float]]:
    """Standard deviation (m/s^2) and 1/e correlation time (s) of the uncommanded realised acceleration per
    path axis, averaged over ``seeds``; the first 10 s (the turbulence filters' start) are left out."""
    speed = float(np.linalg.norm(sc.reference.velocity_mps))
    environment = {"turbulence": sc.environment.turbulence, "turbulence_model": sc.environment.turbulence_model,
                   "windspeed_at_20ft_mps": sc.environment.windspeed_at_20ft_mps}
    fits = []
    for seed in seeds:
        cond = TurbulentCondition(sc.agents.aircraft, speed, -float(sc.reference.position_m[2]),
                                  flight_dict(sc.flight), sc.flight.fdm_rate_hz, PROJECT_ROOT,
                                  environment=environment, seed=seed)
        record = cond.fly("along", np.zeros(round(duration_s / cond.dt_s) + 1))
        a = record.realised[round(10.0 / cond.dt_s):]
        a = a - a.mean(axis=0)
        fit = []
        for k in range(3):
            x = a[:, k]
            ac = np.correlate(x, x, "full")[x.size - 1:] / (x @ x)
            fit.append((float(x.std()), float(np.argmax(ac < np.exp(-1)) * cond.dt_s)))
        fits.append(fit)
    mean = np.mean(np.array(fits), axis=0)
    return {axis: {"std_mps2": round(float(mean[k, 0]), 4), "correlation_s": round(float(mean[k, 1]), 4),
                   "per_seed": [[round(v, 4) for v in f[k]] for f in fits]} for k, axis in enumerate(pm.AXES)}


def gauss_markov(fit: dict, steps: int, n: int, dt: float, seed: int) -> np.ndarray:
    """``(steps + 1, n, 3)`` first-order Gauss-Markov accelerations with the fitted statistics, stationary."""
    std = np.array([fit[a]["std_mps2"] for a in pm.AXES])
    tau = np.array([fit[a]["correlation_s"] for a in pm.AXES])
    phi = np.exp(-dt / tau)
    rng = np.random.default_rng(seed)
    out = np.empty((steps + 1, n, 3))
    out[0] = std * rng.standard_normal((n, 3))
    for k in range(steps):
        out[k + 1] = phi * out[k] + std * np.sqrt(1.0 - phi**2) * rng.standard_normal((n, 3))
    return out


def describe(sc, traj, status, late_s: float) -> dict:
    q0, p0, _ = sc.reference_state(traj.t)
    m = metrics.trajectory_metrics(traj, sc.offsets, q0, p0, sc.monitors.tolerance_m)
    late = traj.t > late_s
    err = traj.q - q0[:, None, :] - sc.offsets[None]
    conv = m["convergence_time_s"]
    settled = conv is not None and sc.duration_s - conv >= sc.monitors.settle_dwell_s  # the monitors' dwell
    return {"status": status.kind, "reason": status.reason, "convergence_time_s": conv, "settled": settled,
            "late_rms_ned_m": np.sqrt((err[late] ** 2).mean(axis=0)).round(2).tolist() if late.any() else None,
            "late_thrust_limit_share": traj.channels["sat_thrust"][late].mean(axis=0).round(2).tolist()
            if late.any() else None}


def fly_seed(sc, fit: dict, noise_seeds: list[int], late_s: float) -> dict:
    """One scenario (one seed): JSBSim, then the point masses without and with each noise seed."""
    setup = coordinator.prepare(sc, PROJECT_ROOT)
    try:
        jsb, jsb_status = coordinator.run_fleet(setup, False)
    finally:
        setup.close()
    out = {"seed": sc.seed, "jsbsim": describe(sc, jsb, jsb_status, late_s), "pointmass": {}}
    model = pm.model_for(sc)
    rate = pm.integration_rate_hz(sc)
    steps = round(sc.duration_s * rate)
    for label, noise in [("none", None)] + [(f"seed {s}", s) for s in noise_seeds]:
        dist = None if noise is None else gauss_markov(fit, steps, sc.agents.count, 1.0 / rate, noise)
        traj, status = pm.fly_pointmass(sc, model, setup.q0, setup.p0, setup.delay, disturbance_mps2=dist)
        row = describe(sc, traj, status, late_s)
        row["rms_to_jsbsim_m"] = round(float(metrics.deviation(jsb, traj)["rms_m"]), 3)
        out["pointmass"][label] = row
    return out


def _share(flags: list[bool]) -> float | None:
    return round(sum(flags) / len(flags), 3) if flags else None


def rates(runs: list[dict]) -> dict:
    """Over the scenario seeds: the share of flights that settled, per model (noise seeds pooled)."""
    jsb = [r["jsbsim"]["settled"] for r in runs]
    none = [r["pointmass"]["none"]["settled"] for r in runs]
    noisy = [row["settled"] for r in runs for label, row in r["pointmass"].items() if label != "none"]
    agree = [r["jsbsim"]["settled"] == r["pointmass"]["none"]["settled"] for r in runs]
    return {"flights": len(runs), "jsbsim_settled": _share(jsb), "pointmass_settled": _share(none),
            "pointmass_with_disturbance_settled": _share(noisy), "pointmass_outcome_agrees": _share(agree)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", type=Path, default=PROJECT_ROOT / "scenarios" / "paper_wind.toml")
    ap.add_argument("--scenario-seeds", type=int, nargs="+", default=None,
                    help="fly the scenario with each of these seeds (default: its own)")
    ap.add_argument("--measure-s", type=float, default=120.0)
    ap.add_argument("--measure-seeds", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--noise-seeds", type=int, nargs="+", default=[1, 2, 3, 7])
    ap.add_argument("--late-s", type=float, default=60.0)
    args = ap.parse_args()
    sc = load_scenario(args.scenario)
    fit = measure(sc, args.measure_s, args.measure_seeds)
    seeds = args.scenario_seeds or [sc.seed]
    runs = [fly_seed(sc if seed == sc.seed else sc.model_copy(update={"seed": seed}), fit, args.noise_seeds,
                     args.late_s) for seed in seeds]
    out = {"scenario": sc.name, "disturbance": fit, "runs": runs, "rates": rates(runs)}
    print(json.dumps(out, indent=2, default=str))


if __name__ == "__main__":
    main()
