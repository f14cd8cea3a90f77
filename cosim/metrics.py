"""Metrics of a run: formation error, convergence time, deviation of JSBSim from the reference.

Definitions (used in summaries, reports and sweeps):

* formation error of agent i: ``e_i(t) = |q_i(t) - c_i - q0(t)|`` (m);
* speed error of agent i: ``|p_i(t) - p0(t)|`` (m/s);
* convergence time to a tolerance: the first time after which the worst agent's formation error
  stays below ``tolerance_m`` until the end of the run (``None`` if it never does);
* 1 % convergence time: the first time after which the norm of the whole error vector
  ``eps = [qbar; pbar]`` (all agents and axes) stays below 1 % of its initial value;
* deviation: ``|q_i^JSBSim(t) - q_i^ref(t)|``, its maximum (with time and agent) and RMS.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cosim.results import RunResult, Trajectory


def errors(traj: Trajectory, offsets: np.ndarray, q0: np.ndarray, p0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position and velocity errors ``qbar, pbar``, each ``(T, n, 3)``; q0, p0 are ``(T, 3)``."""
    return traj.q - offsets[None] - q0[:, None, :], traj.p - p0[:, None, :]


def formation_error(traj: Trajectory, scenario: Any) -> np.ndarray:
    """``(T, n)`` formation error ``|q_i - c_i - q0|`` (m) of one trajectory of ``scenario``."""
    q0, p0, _ = scenario.reference_state(traj.t)
    return np.linalg.norm(errors(traj, scenario.offsets, q0, p0)[0], axis=-1)


def settling_time(t: np.ndarray, signal: np.ndarray, threshold: float, dwell_s: float = 0.0) -> float | None:
    """First time after which ``signal`` (shape ``(T,)``) stays ``<= threshold`` to the end, if it stays there
    for at least ``dwell_s`` seconds (the evidence that it settled rather than passed through) or was there
    from the start; else None.

    NaN samples (a diverged run) count as outside the threshold.
    """
    outside = ~(signal <= threshold)
    if outside[-1]:
        return None
    if not outside.any():
        return float(t[0])
    settled = float(t[np.nonzero(outside)[0][-1] + 1])
    return settled if float(t[-1]) - settled >= dwell_s else None


def trajectory_metrics(
    traj: Trajectory, offsets: np.ndarray, q0: np.ndarray, p0: np.ndarray, tolerance_m: float,
    dwell_s: float = 0.0,
) -> dict[str, Any]:
    qbar, pbar = errors(traj, offsets, q0, p0)
    form = np.linalg.norm(qbar, axis=-1)  # (T, n)
    speed = np.linalg.norm(pbar, axis=-1)
    eps = np.sqrt((qbar**2).sum(axis=(1, 2)) + (pbar**2).sum(axis=(1, 2)))
    valid = np.isfinite(eps)
    last = int(np.nonzero(valid)[0][-1]) if valid.any() else 0
    return {
        "final_time_s": float(traj.t[last]),
        "final_formation_error_m": form[last].tolist(),
        "final_speed_error_mps": speed[last].tolist(),
        "final_along_track_error_m": _along_track(qbar[last], p0[last]).tolist(),
        "max_formation_error_m": float(np.nanmax(form)) if np.isfinite(form).any() else None,
        "convergence_time_s": settling_time(traj.t, form.max(axis=1), tolerance_m, dwell_s),
        "convergence_time_1pct_s": settling_time(traj.t, eps, 0.01 * eps[0]),
        "final_rms_formation_error_m": final_rms(traj.t, form),
    }


#: Window (s) of :func:`final_rms`: long against the turbulence's correlation times (L / V ~ 15 s at 300 m).
FINAL_RMS_WINDOW_S = 30.0


def final_rms(t: np.ndarray, form: np.ndarray, window_s: float = FINAL_RMS_WINDOW_S) -> float | None:
    """RMS (m) of every agent's formation error ``form`` ``(T, n)`` over the run's last ``window_s`` seconds of
    finite samples (the level a formation settles to in turbulence); None when there are none."""
    ok = np.isfinite(form).all(axis=1)
    if not ok.any():
        return None
    t_end = float(t[ok][-1])
    sel = ok & (t >= t_end - window_s)
    return float(np.sqrt(np.mean(form[sel] ** 2)))


def _along_track(qbar: np.ndarray, p0: np.ndarray) -> np.ndarray:
    """Component of each agent's position error along the reference velocity (m), shape ``(n,)``."""
    speed = np.linalg.norm(p0)
    if speed == 0:
        return np.zeros(qbar.shape[0])
    return qbar @ (p0 / speed)


def deviation(jsb: Trajectory, ref: Trajectory, compared: np.ndarray | None = None) -> dict[str, Any]:
    """Worst and RMS distance between the JSBSim and the reference positions, over the samples where both are
    finite (a model stopped by a monitor has none after its stop) and, if given, ``compared`` ``(T,)`` bool.
    ``window_s`` is the first and last time compared: two deviations are comparable only over one window."""
    dist = np.linalg.norm(jsb.q - ref.q, axis=-1)  # (T, n)
    valid = np.isfinite(dist).all(axis=1)
    if compared is not None:
        valid &= compared
    if not valid.any():
        return {"max_m": None, "rms_m": None, "max_time_s": None, "max_agent": None, "per_agent_max_m": None,
                "window_s": None}
    d = dist[valid]
    k, i = np.unravel_index(np.argmax(d), d.shape)
    t = jsb.t[valid]
    return {
        "max_m": float(d[k, i]),
        "rms_m": float(np.sqrt(np.mean(d**2))),
        "max_time_s": float(t[k]),
        "max_agent": int(i),
        "per_agent_max_m": d.max(axis=0).tolist(),
        "window_s": [float(t[0]), float(t[-1])],
    }


def pairwise_distances(q: np.ndarray) -> np.ndarray:
    """``(..., n, n)`` distances between agents from positions ``(..., n, 3)``."""
    return np.linalg.norm(q[..., :, None, :] - q[..., None, :, :], axis=-1)


def summarize(result: RunResult, tolerance_m: float = 1.0, dwell_s: float = 0.0) -> dict[str, Any]:
    """The summary stored in ``summary.json`` (besides status and certificate); ``convergence_time_s`` counts
    only a settling that lasted ``dwell_s`` (s) before the end (``monitors.settle_dwell_s``)."""
    sc = result.scenario
    q0, p0, _ = sc.reference_state(result.t)
    offsets = sc.offsets
    out: dict[str, Any] = {
        "scenario": sc.name,
        "seed": sc.seed,
        "n_agents": sc.agents.count,
        "tolerance_m": tolerance_m,
        "formation_distances_m": _upper(pairwise_distances(offsets)),
        "reference": trajectory_metrics(result.reference, offsets, q0, p0, tolerance_m, dwell_s),
    }
    if result.jsbsim is not None:
        out["jsbsim"] = trajectory_metrics(result.jsbsim, offsets, q0, p0, tolerance_m, dwell_s)
        out["deviation"] = deviation(result.jsbsim, result.reference)
    if result.pointmass is not None:
        out["pointmass"] = trajectory_metrics(result.pointmass, offsets, q0, p0, tolerance_m, dwell_s)
        if result.jsbsim is not None:
            out["deviation_pointmass"] = deviation(result.jsbsim, result.pointmass)
            out["gap"] = gap_decomposition(result)
    return out


def gap_decomposition(result: RunResult) -> dict[str, Any]:
    """Where the ideal reference and JSBSim part: RMS distances (m) along the chain ideal -> point mass with the
    envelope only -> point mass with the envelope and the identified response (its lags, and where identified the
    surface authority and the couplings between the axes) -> JSBSim. The first link is what the envelope
    explains, the second what the response explains (``lag_explains_rms_m``), the last the rest (everything the
    point-mass model leaves out).

    Every link is measured over one window, the samples where every model of the chain is finite (``window_s``):
    a model that a monitor stopped early would otherwise be compared over a shorter flight than the others."""
    env = result.extra_trajectories.get("pointmass_envelope")
    chain = [("ideal", result.reference), ("envelope", env), ("lag", result.pointmass), ("jsbsim", result.jsbsim)]
    flown = [traj for _, traj in chain if traj is not None]
    common = np.logical_and.reduce([np.isfinite(traj.q).all(axis=(1, 2)) for traj in flown])
    whole = deviation(result.jsbsim, result.reference, common)
    out: dict[str, Any] = {"ideal_to_jsbsim_rms_m": whole["rms_m"], "window_s": whole["window_s"]}
    names = {"envelope": "envelope_explains_rms_m", "lag": "lag_explains_rms_m", "jsbsim": "rest_rms_m"}
    prev = result.reference
    for name, traj in chain[1:]:
        if traj is None:
            out[names[name]] = None
            continue
        out[names[name]] = deviation(traj, prev, common)["rms_m"]
        prev = traj
    return out


def _upper(dist: np.ndarray) -> dict[str, float]:
    n = dist.shape[0]
    return {f"{i}-{j}": float(dist[i, j]) for i in range(n) for j in range(i + 1, n)}
