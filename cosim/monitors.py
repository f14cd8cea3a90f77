"""In-flight monitors: every model a run flies is judged by the same tests, which emit events.

Each monitor reads a :class:`cosim.results.Trajectory` (positions, velocities and, for the flown models,
the flight channels) sampled on the run's output grid and returns :class:`cosim.outcomes.Event` objects
with the time, the agents and the figures. :class:`Guard` runs the tests that stop a flight (divergence,
stall, ground, the altitude floor, non-finite states, and a loss of separation when the scenario says so)
sample by sample while JSBSim flies; :func:`judge` runs every monitor on a finished trajectory and gives
the model's :class:`cosim.outcomes.Outcome`.

Definitions (parameters in the scenario's ``[monitors]`` section, :class:`MonitorsConfig`):

**Loss of separation.** The closest approach of every pair between consecutive samples, with both UAVs
moving straight at their sampled velocities over the interval (so a head-on pass between two samples is
not missed), below ``flight.safety_distance_m``. One event per pair and episode, from where the straight-line
motion crosses into the safety distance to where it leaves it, with the smallest distance and its time; a
flight that stopped is not extrapolated past its last sample, and the episode that stopped a flight
(``monitors.on_separation = "stop"``) is reported once, as its stop event. Severity ``safety`` for the flown
models; ``warning`` for the ideal reference (point masses pass through each other; the law is what a user
needs to see there).

**Divergence.** With e(t) the worst agent's formation error and E_k its maximum over the k-th window of
``divergence_window_s`` (W, 15 s), the run diverges at the end of window k when E_k exceeds
``divergence_factor`` (3) times max(e(0), the tolerance) and the envelope has kept growing: by at least
``divergence_growth`` (2x) in each of the last 2 windows (exponential growth of an unstable loop), or by at
least 5 % in each of the last ``divergence_windows`` (4) windows (the linear growth of an unstable loop whose
aircraft sit at their limits and fly away at constant speed). Why it cannot fire on a converging run with a
long transient: the envelope of a converging loop grows only while the acquisition lasts, and in the flown
models that growth is bounded by the geometry of a turn: a UAV ahead of its slot turns round (half a turn at
the bank limit takes pi V / (g tan mu_max), 9 s at 20 m/s and 35 deg) and then closes, so its envelope grows
for one or two windows, not four (60 s) in a row, and not to three times where it started; once acquired, a
converging loop's envelope only shrinks. The ideal reference converges or diverges exponentially, and the
fast test sees the growth well before its numerical blow-up. The run's last window counts when it is at
least half a window long (its maximum can only be lower than a whole window's, so it cannot fake growth);
a run shorter than 2.5 windows (37.5 s) cannot show a divergence, nor one shorter than 4.5 windows (67.5 s)
a steady growth, and ``cosim run`` warns before it flies (:func:`shortest_divergence_run_s`).

**Speed and altitude envelope.** Airspeed above ``max_speed_mps`` (default twice the fastest initial or
reference speed: full throttle in level flight gains some tens of per cent, twice is a dive) or altitude
above ``max_altitude_m`` (default 1000 m above the highest start) for the flown models: divergence.

**Sustained saturation.** The share of time each agent spends at a guidance limit (bank, load factor,
thrust, speed floor/ceiling: the ``sat_*`` channels) or with a control surface at its stop
(``stop_*`` channels, or a surface command at +-1), over the whole run and over the final window (the
last ``final_window_s`` or a quarter of the run, whichever is longer). An event (``degraded``) when a flag
is set for more than ``saturation_share`` of the final window: saturation during acquisition is expected,
saturation that persists at the end is a limit cycle or an unreachable formation. Not judged in a run shorter
than twice ``final_window_s`` (:func:`end_tests_apply`: its final window would hold the acquisition).

**Oscillation.** A limit cycle in an agent's bank angle, load factor or formation error over the final
window: the detrended signal's peak-to-peak amplitude is above ``oscillation_bank_deg`` (bank),
``oscillation_load_g`` (load factor L / (m g0), flown by JSBSim only) or the tolerance (formation error), it
crosses its mean at least 6 times (three periods), and the amplitude of the window's second half is at least
70 % of the first half's (not a decaying transient). The load factor must also be periodic: at least
``PERIODIC_SHARE`` of its detrended variance within +-20 % of its spectral peak. Turbulence moves the load
factor by tenths of a g with a broad spectrum (measured in moderate turbulence and gusts: 0.2-0.8 g peak to
peak, at most 0.35 of the variance near the peak), while a pitch limit cycle of the lift loop holds 0.98-0.99
of it at one frequency (2.0-2.3 Hz, 0.5 g peak to peak, on a complete graph of 5 with gamma 3 and the
paper's graph with gamma 3). The same test sees the formation loop's own vertical oscillation near its delay
margin (0.24-0.26 Hz, +-0.4 g, a star of 5 at a constant 1.4 s against a held-law margin of 1.47 s). An
event (``degraded``) with the frequency and amplitude.

**Stall, ground, floor, non-finite.** The JSBSim checks (:mod:`cosim.coordinator`) as events (``safety``).

Outcome of a model (:func:`outcome_of`): ``failed`` / ``interrupted`` from how the run ended;
``diverged`` when a divergence or a stop event occurred; ``converged`` when the worst formation error
settled below ``tolerance_m`` and stayed there for at least ``settle_dwell_s`` to the end (or the whole run);
``not_converged`` otherwise (the reason says when the error entered the band too late to count).
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np

from cosim.flight.units import G0
from cosim.outcomes import Event, Outcome
from cosim.results import Status, Trajectory

#: Flags whose persistence is "saturation" (guidance limits) and surface stops.
SATURATION_FLAGS = ("sat_bank", "sat_load", "sat_thrust", "sat_speed")
SURFACES = ("aileron", "elevator", "rudder", "throttle")
#: Divergence: the fast test needs the envelope to grow by ``divergence_growth`` in this many consecutive
#: windows; the slow test by this fraction in each of ``divergence_windows`` windows.
FAST_WINDOWS = 2
SLOW_GROWTH = 0.05
#: the run's last window counts when it is at least this share of a whole one
PARTIAL_WINDOW = 0.5

#: Default overspeed limit: this many times the fastest initial or reference speed. A propeller aircraft
#: chasing its slot at full throttle gains some tens of per cent over its cruise speed; twice it means a dive.
OVERSPEED_FACTOR = 2.0


def shortest_divergence_run_s(cfg) -> tuple[float, float]:
    """``(fast, slow)``: the shortest run (s) in which the fast and the slow divergence tests can fire."""
    w = float(cfg.divergence_window_s)
    return (FAST_WINDOWS + PARTIAL_WINDOW) * w, (cfg.divergence_windows + PARTIAL_WINDOW) * w
#: Stop events (the flight ends there) and their severity.
STOP_KINDS = ("non_finite", "ground", "altitude_floor", "stall", "divergence", "overspeed", "altitude")


def first_non_finite(*states: np.ndarray) -> int | None:
    """The first agent (0-based) whose row is not finite in any of ``states`` (each ``(n, k)``), or None."""
    finite = np.logical_and.reduce([np.isfinite(x).all(axis=1) for x in states])
    return None if finite.all() else int(np.nonzero(~finite)[0][0])


def _uav(i: int) -> str:
    return f"UAV {i + 1}"


def _worst(err: np.ndarray) -> np.ndarray:
    """``(T,)`` worst agent's error; NaN where every agent is NaN (after a stop)."""
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(err)
        return np.where(bad.all(axis=1), np.nan, np.max(np.where(bad, -np.inf, err), axis=1))


def _formation_error(traj: Trajectory, scenario) -> np.ndarray:
    from cosim.metrics import formation_error

    return formation_error(traj, scenario)


# ----- separation -----------------------------------------------------------------------------------------------


def closest_approach(q: np.ndarray, p: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per sample interval and pair, the smallest distance assuming straight flight over the interval.

    Parameters
    ----------
    q, p : ndarray
        ``(T, n, 3)`` positions (m) and velocities (m/s).
    t : ndarray
        ``(T,)`` sample times (s).

    Returns
    -------
    dist : ndarray
        ``(T, P)`` smallest distance of each pair (i < j, ``np.triu_indices(n, 1)`` order) over
        [t_k, t_{k+1}] (the last row: at the last sample). An interval whose end is not finite (a flight
        stopped at t_k) is not extrapolated: its row is the distance at t_k.
    when : ndarray
        ``(T, P)`` the time (s) of that smallest distance.
    pairs : ndarray
        ``(2, P)`` the pairs.
    """
    n = q.shape[1]
    iu, ju = np.triu_indices(n, 1)
    r = q[:, ju] - q[:, iu]  # (T, P, 3)
    v = p[:, ju] - p[:, iu]
    dist = np.linalg.norm(r, axis=-1)
    when = np.broadcast_to(np.asarray(t, dtype=float)[:, None], dist.shape).copy()
    if len(t) > 1:
        s = _closest_offset(r[:-1], v[:-1], np.diff(t)[:, None])
        mid = np.linalg.norm(r[:-1] + s[..., None] * v[:-1], axis=-1)
        ends = np.isfinite(dist[1:])
        at_end = ends & (dist[1:] < np.fmin(mid, dist[:-1]))
        inner = ends & ~at_end & (mid < dist[:-1])
        when[:-1] = np.where(at_end, t[1:, None], np.where(inner, t[:-1, None] + s, when[:-1]))
        dist[:-1] = np.where(at_end, dist[1:], np.where(inner, mid, dist[:-1]))
    return dist, when, np.vstack([iu, ju])


def _closest_offset(r0: np.ndarray, v0: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """Time into each interval (s, in [0, dt]) of the closest approach of relative motion r0 + s v0."""
    vv = np.einsum("...k,...k->...", v0, v0)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = np.clip(-np.einsum("...k,...k->...", r0, v0) / vv, 0.0, dt)
    return np.where(vv > 0, s, 0.0)


def _crossing(r0: np.ndarray, v0: np.ndarray, dt: float, radius: float, entry: bool) -> float | None:
    """Offset (s) in [0, dt] at which |r0 + s v0| crosses ``radius`` going in (``entry``) or out, else None."""
    a, b, c = float(v0 @ v0), float(r0 @ v0), float(r0 @ r0) - radius * radius
    if a <= 0.0 or b * b - a * c < 0.0:
        return None
    root = (-b - math.sqrt(b * b - a * c)) / a if entry else (-b + math.sqrt(b * b - a * c)) / a
    return root if 0.0 <= root <= dt else None


def separation_events(traj: Trajectory, safety_m: float, model: str) -> list[Event]:
    """Loss-of-separation episodes (module docstring): from the moment the pair comes within the safety
    distance to the moment it leaves it (or the last sample flown), with the closest approach and its time."""
    if safety_m <= 0 or traj.q.shape[1] < 2:
        return []
    t = traj.t
    dist, when, pairs = closest_approach(traj.q, traj.p, t)
    below = np.nan_to_num(dist, nan=np.inf) < safety_m  # (T, P)
    severity = "warning" if model == "reference" else "safety"
    events = []
    for k in np.nonzero(below.any(axis=0))[0]:
        i, j = (int(x) for x in pairs[:, k])
        edges = np.diff(np.r_[0, below[:, k].astype(int), 0])
        for s, e in zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0], strict=True):
            m = s + int(np.nanargmin(dist[s:e, k]))
            dmin, tmin = float(dist[m, k]), float(when[m, k])
            start, end = _episode_bounds(traj, s, e, i, j, safety_m)
            events.append(Event(
                "separation", model, start, severity, (i, j),
                f"{_uav(i)} and {_uav(j)} {dmin:.2f} m apart at {tmin:.2f} s (safety distance {safety_m:g} m)",
                end, {"min_distance_m": dmin, "min_time_s": tmin, "safety_distance_m": float(safety_m)}))
    return sorted(events, key=lambda ev: ev.time_s)


def _episode_bounds(traj: Trajectory, s: int, e: int, i: int, j: int, safety_m: float) -> tuple[float, float]:
    """Start and end (s) of the episode over intervals s .. e - 1: where the straight-line motion crosses the
    safety distance inside its first and last interval, else the samples that bound them."""
    t = traj.t

    def relative(k: int) -> tuple[np.ndarray, np.ndarray]:
        return traj.q[k, j] - traj.q[k, i], traj.p[k, j] - traj.p[k, i]

    start, end = float(t[s]), float(t[min(e, len(t) - 1)])
    if s + 1 < len(t):
        into = _crossing(*relative(s), float(t[s + 1] - t[s]), safety_m, entry=True)
        start = start + into if into is not None else start
    last = e - 1
    if last + 1 < len(t) and np.isfinite(relative(last + 1)[0]).all():
        out = _crossing(*relative(last), float(t[last + 1] - t[last]), safety_m, entry=False)
        end = float(t[last]) + out if out is not None else end
    else:
        end = float(t[last])  # the flight stopped here: nothing is known after it
    return start, end


# ----- divergence -------------------------------------------------------------------------------------------


def divergence_time(t: np.ndarray, error: np.ndarray, cfg, tolerance_m: float) -> tuple[float, float, str] | None:
    """``(time, envelope, which test)`` where the divergence test of the module docstring first fires, else None.

    Parameters
    ----------
    t : ndarray
        ``(T,)`` times (s).
    error : ndarray
        ``(T,)`` worst formation error (m); NaN samples (after a stop) are ignored.
    """
    w = float(cfg.divergence_window_s)
    if len(t) < 2 or t[-1] - t[0] < w:
        return None
    e0 = float(error[0]) if np.isfinite(error[0]) else 0.0
    floor = cfg.divergence_factor * max(e0, tolerance_m)
    edges = np.arange(t[0], t[-1] + 1e-9, w)
    idx = np.searchsorted(t, edges)
    if t[-1] - edges[-1] >= PARTIAL_WINDOW * w:  # the run's last, partial window: its maximum can only be lower
        edges, idx = np.append(edges, t[-1]), np.append(idx, len(t))  # than a whole one's, so growth is not faked
    env = []
    for a, b in itertools.pairwise(idx):
        seg = error[a:b]
        seg = seg[np.isfinite(seg)]
        env.append(float(seg.max()) if seg.size else math.nan)
    fast = slow = 0
    for k in range(1, len(env)):
        both = math.isfinite(env[k]) and math.isfinite(env[k - 1])
        fast = fast + 1 if both and env[k] >= cfg.divergence_growth * env[k - 1] else 0
        slow = slow + 1 if both and env[k] >= (1.0 + SLOW_GROWTH) * env[k - 1] else 0
        if (fast >= FAST_WINDOWS or slow >= cfg.divergence_windows) and env[k] > floor:
            how = (f"x{cfg.divergence_growth:g} in each of the last {FAST_WINDOWS} windows of {w:g} s"
                   if fast >= FAST_WINDOWS else
                   f"+{100 * SLOW_GROWTH:g} % or more in each of the last {cfg.divergence_windows} windows of {w:g} s")
            return float(edges[k + 1]) if k + 1 < len(edges) else float(t[-1]), env[k], how
    return None


def envelope_events(traj: Trajectory, scenario, model: str, cfg) -> list[Event]:
    """Divergence of the formation error, overspeed and altitude ceiling (module docstring)."""
    events = []
    err = _formation_error(traj, scenario)
    worst = _worst(err)
    tol = cfg.tolerance_m
    hit = divergence_time(traj.t, worst, cfg, tol)
    if hit is not None:
        k = int(np.searchsorted(traj.t, hit[0]))
        k = min(k, len(traj.t) - 1)
        agent = int(np.nanargmax(np.nan_to_num(err[k], nan=-1)))
        events.append(Event("divergence", model, hit[0], "divergence", (agent,),
                            f"formation error growing without bound: {hit[1]:.1f} m (worst {_uav(agent)}), "
                            f"{hit[2]}", figures={"envelope_m": hit[1]}))
    if model == "reference":
        return events
    speed = traj.channels.get("airspeed_mps")
    speed = np.linalg.norm(traj.p, axis=-1) if speed is None else speed
    limit = max_speed_mps(scenario, cfg)
    over = np.nan_to_num(speed, nan=0.0) > limit
    if over.any():
        k, i = np.argwhere(over)[0]
        events.append(Event("overspeed", model, float(traj.t[k]), "divergence", (int(i),),
                            _overspeed(int(i), float(speed[k, i]), limit),
                            figures={"speed_mps": float(speed[k, i]), "limit_mps": limit}))
    ceiling = max_altitude_m(scenario, cfg)
    high = np.nan_to_num(-traj.q[..., 2], nan=-np.inf) > ceiling
    if high.any():
        k, i = np.argwhere(high)[0]
        events.append(Event("altitude", model, float(traj.t[k]), "divergence", (int(i),),
                            f"{_uav(int(i))} at {-traj.q[k, i, 2]:.0f} m, above the ceiling {ceiling:.0f} m",
                            figures={"altitude_m": float(-traj.q[k, i, 2]), "ceiling_m": ceiling}))
    return events


def _overspeed(i: int, speed: float, limit: float) -> str:
    """The overspeed event's message: the first sample over the limit is often within a rounding of it, so the
    figures get the digits that tell them apart."""
    digits = 1
    while digits < 4 and f"{speed:.{digits}f}" == f"{limit:.{digits}f}":
        digits += 1
    return (f"{_uav(i)} at {speed:.{digits}f} m/s, above the overspeed limit of {limit:.{digits}f} m/s "
            "(monitors.max_speed_mps)")


def max_speed_mps(scenario, cfg) -> float:
    if cfg.max_speed_mps is not None:
        return float(cfg.max_speed_mps)
    _q, p = scenario.initial_state()
    fastest = max(float(np.max(np.linalg.norm(p, axis=1))), float(np.linalg.norm(scenario.reference.velocity_mps)))
    return OVERSPEED_FACTOR * fastest


def max_altitude_m(scenario, cfg) -> float:
    if cfg.max_altitude_m is not None:
        return float(cfg.max_altitude_m)
    q, _p = scenario.initial_state()
    return float(np.max(-q[:, 2])) + 1000.0


# ----- saturation and oscillation ---------------------------------------------------------------------------


def final_window(t: np.ndarray, cfg, valid: np.ndarray | None = None) -> np.ndarray:
    """Bool ``(T,)``: the samples of the final window (the last ``final_window_s`` or quarter of the run); with
    ``valid`` (a flight stopped early: NaN after the stop) the window ends at the last valid sample."""
    end = float(t[valid][-1]) if valid is not None and valid.any() else float(t[-1])
    span = max(float(cfg.final_window_s), 0.25 * (end - float(t[0])))
    inside = (t >= end - span) & (t <= end)
    return inside if valid is None else inside & valid


def saturation_shares(traj: Trajectory) -> dict[str, np.ndarray]:
    """Per flag, the ``(T, n)`` bool series: guidance limits and surfaces at their stops."""
    out = {}
    for name in SATURATION_FLAGS:
        if name in traj.channels:
            out[name] = np.nan_to_num(traj.channels[name], nan=0.0) > 0.5
    for s in SURFACES:
        stop = traj.channels.get(f"stop_{s}")
        if stop is not None:
            out[f"stop_{s}"] = np.nan_to_num(stop, nan=0.0) > 0.5
        elif s in traj.channels:
            lo = 0.0 if s == "throttle" else -1.0
            cmd = traj.channels[s]
            out[f"stop_{s}"] = np.isfinite(cmd) & ((cmd >= 1.0 - 1e-9) | (cmd <= lo + 1e-9))
    return out


def saturation_summary(traj: Trajectory, cfg) -> tuple[dict[str, Any], list[tuple[str, int, float]]]:
    """Shares of time per flag (whole run, final window) and the flags sustained at the end."""
    valid = traj.valid()
    fin = final_window(traj.t, cfg, valid)
    summary: dict[str, Any] = {}
    sustained = []
    for name, flags in saturation_shares(traj).items():
        whole = flags[valid].mean(axis=0) if valid.any() else np.zeros(flags.shape[1])
        end = flags[fin].mean(axis=0) if fin.any() else np.zeros(flags.shape[1])
        summary[name] = {"share": whole.tolist(), "share_final": end.tolist()}
        for i in np.nonzero(end > cfg.saturation_share)[0]:
            sustained.append((name, int(i), float(end[i])))
    return summary, sustained


def _oscillation(t: np.ndarray, x: np.ndarray, amplitude: float, periodic_share: float = 0.0
                 ) -> tuple[float, float] | None:
    """(frequency Hz, peak-to-peak) of a persistent oscillation of ``x`` over the window, else None; with
    ``periodic_share``, only if at least that share of its variance is near its peak (:func:`_periodic_share`)."""
    ok = np.isfinite(x)
    if ok.sum() < 20:
        return None
    t, x = t[ok], x[ok]
    trend = np.polyval(np.polyfit(t - t[0], x, 1), t - t[0])
    y = x - trend
    ptp = float(y.max() - y.min())
    if ptp <= amplitude:
        return None
    crossings = np.nonzero(np.diff(np.signbit(y)))[0]
    if crossings.size < 6:
        return None
    half = len(y) // 2
    first, second = np.ptp(y[:half]), np.ptp(y[half:])
    if second < 0.7 * first:
        return None
    if periodic_share > 0 and _periodic_share(t, y) < periodic_share:
        return None
    freq = (crossings.size / 2.0) / float(t[-1] - t[0])
    return freq, ptp


def _periodic_share(t: np.ndarray, y: np.ndarray) -> float:
    """Share of the (detrended) ``y``'s variance within +-20 % of its spectral peak (Hann-windowed periodogram
    on the uniform grid ``t``): near 1 for a limit cycle, small for a broadband response such as turbulence's."""
    power = np.abs(np.fft.rfft(y * np.hanning(y.size)))[1:] ** 2
    freq = np.fft.rfftfreq(y.size, float(t[1] - t[0]))[1:]
    peak = freq[np.argmax(power)]
    total = power.sum()
    return float(power[(freq > 0.8 * peak) & (freq < 1.2 * peak)].sum() / total) if total > 0 else 0.0


#: A load-factor oscillation is a limit cycle only if this share of its variance is near its peak frequency.
PERIODIC_SHARE = 0.5


def oscillation_events(traj: Trajectory, scenario, model: str, cfg) -> list[Event]:
    """Limit cycles of bank angle, load factor and formation error in the final window (module docstring)."""
    fin = final_window(traj.t, cfg)
    t = traj.t[fin]
    events = []
    bank = traj.channels.get("bank_rad")
    if bank is not None:
        for i in range(bank.shape[1]):
            hit = _oscillation(t, np.rad2deg(bank[fin, i]), cfg.oscillation_bank_deg)
            if hit:
                events.append(Event("oscillation", model, float(t[0]), "degraded", (i,),
                                    f"{_uav(i)} rocks {hit[1] / 2:.1f} deg of bank at {hit[0]:.2f} Hz to the end",
                                    float(t[-1]), {"signal": "bank", "frequency_hz": hit[0],
                                                   "amplitude_deg": hit[1] / 2}))
    lift, mass = traj.channels.get("lift_n"), traj.channels.get("mass_kg")
    if lift is not None and mass is not None:
        load = lift[fin] / (mass[fin] * G0)
        for i in range(load.shape[1]):
            hit = _oscillation(t, load[:, i], cfg.oscillation_load_g, PERIODIC_SHARE)
            if hit:
                events.append(Event("oscillation", model, float(t[0]), "degraded", (i,),
                                    f"{_uav(i)}'s load factor oscillates +-{hit[1] / 2:.2f} g at {hit[0]:.2f} Hz "
                                    "to the end", float(t[-1]),
                                    {"signal": "load_factor", "frequency_hz": hit[0], "amplitude_g": hit[1] / 2}))
    err = _formation_error(traj, scenario)[fin]
    for i in range(err.shape[1]):
        hit = _oscillation(t, err[:, i], cfg.tolerance_m)
        if hit:
            events.append(Event("oscillation", model, float(t[0]), "degraded", (i,),
                                f"{_uav(i)}'s formation error oscillates {hit[1]:.2f} m peak to peak at "
                                f"{hit[0]:.2f} Hz to the end", float(t[-1]),
                                {"signal": "formation_error", "frequency_hz": hit[0], "peak_to_peak_m": hit[1]}))
    return events


def end_tests_apply(scenario) -> bool:
    """Whether the run is long enough for the tests of its end (sustained saturation, oscillation): at least
    twice ``monitors.final_window_s``, so that the final window lies in the second half of the run, after an
    acquisition whose saturation is expected. A shorter run is judged without them (and warned about before it
    flies: :func:`cosim.runner.short_run_events`)."""
    return float(scenario.duration_s) >= 2.0 * float(scenario.monitors.final_window_s)


def saturation_events(traj: Trajectory, model: str, cfg) -> tuple[dict[str, Any], list[Event]]:
    summary, sustained = saturation_summary(traj, cfg)
    fin = final_window(traj.t, cfg, traj.valid())
    t0 = float(traj.t[fin][0]) if fin.any() else float(traj.t[0])
    t1 = float(traj.t[fin][-1]) if fin.any() else float(traj.t[-1])
    events = []
    for name, i, share in sustained:
        detail, figures = _thrust_side(traj, fin, i) if name == "sat_thrust" else ("", {})
        events.append(Event("saturation", model, t0, "degraded", (i,),
                            f"{_uav(i)} at {name.replace('sat_', '').replace('stop_', '')} "
                            f"{'stop' if name.startswith('stop_') else 'limit'} {100 * share:.0f} % of the final "
                            f"{t1 - t0:.0f} s flown{detail}", t1, {"flag": name, "share_final": share, **figures}))
    return summary, events


#: A vertical wind below this (m/s) is still air: the fleet's wind record carries round-off of the frame
#: rotations there (measured: 3e-15 m/s in still air), far below any air motion worth a word.
STILL_AIR_MPS = 1e-6


def _thrust_side(traj: Trajectory, window: np.ndarray, i: int) -> tuple[str, dict[str, float]]:
    """Which side of the thrust range UAV ``i`` sat at in ``window`` while flagged (from guidance's thrust target:
    zero thrust, the brake of last resort, or full thrust), and with a wind record that moves vertically the mean
    vertical wind over its zero-thrust samples: in rising air an aircraft holding its height glides down through
    the air, and the weight's share along its path can outweigh the drag, leaving it no way to slow down.
    ``("", {})`` without guidance's thrust target (the point masses)."""
    cmd = traj.channels.get("cmd_thrust_n")
    flag = traj.channels.get("sat_thrust")
    if cmd is None or flag is None:
        return "", {}
    on = window & (np.nan_to_num(flag[:, i], nan=0.0) > 0.5) & np.isfinite(cmd[:, i])
    if not on.any():
        return "", {}
    zero = on & (cmd[:, i] <= 0.0)
    share_zero = float(zero.sum() / on.sum())
    figures = {"zero_thrust_share": share_zero}
    text = f" (at zero thrust {100 * share_zero:.0f} % of it, full thrust {100 * (1 - share_zero):.0f} %"
    wind = traj.channels.get("wind_d_mps")
    if (wind is not None and zero.any() and np.isfinite(wind[zero, i]).all()
            and np.max(np.abs(wind[zero, i])) > STILL_AIR_MPS):
        up = -float(np.mean(wind[zero, i]))
        figures["mean_updraft_at_zero_thrust_mps"] = up
        text += f"; at zero thrust the air rose {up:.1f} m/s on average" if up > 0 else (
            f"; at zero thrust the air sank {-up:.1f} m/s on average")
    return text + ")", figures


# ----- a whole model ------------------------------------------------------------------------------------------


def judge(traj: Trajectory, scenario, model: str, status: Status,
          stop_event: Event | None = None) -> tuple[Outcome, list[Event], dict[str, Any]]:
    """Every monitor on a finished trajectory: the model's outcome, its events, and figures for the summary."""
    cfg = scenario.monitors
    events: list[Event] = [] if stop_event is None else [stop_event]
    events += _without_stopped_episode(separation_events(traj, scenario.flight.safety_distance_m, model),
                                       stop_event)
    events += [e for e in envelope_events(traj, scenario, model, cfg)
               if stop_event is None or e.kind != stop_event.kind]
    figures: dict[str, Any] = {}
    if model != "reference" and traj.valid().sum() > 1 and end_tests_apply(scenario):
        figures["saturation"], sat = saturation_events(traj, model, cfg)
        events += sat
        events += oscillation_events(traj, scenario, model, cfg)
    events.sort(key=lambda e: e.time_s)
    return outcome_of(traj, scenario, status, events), events, figures


def _without_stopped_episode(episodes: list[Event], stop_event: Event | None) -> list[Event]:
    """``episodes`` less the one the stop event of ``monitors.on_separation = 'stop'`` already reports: that
    pair's last episode begun by the stop (earlier episodes of the pair stay)."""
    if stop_event is None or stop_event.kind != "separation":
        return episodes
    same = [e for e in episodes if e.agents == stop_event.agents and e.time_s <= stop_event.time_s]
    if not same:
        return episodes
    stopped = max(same, key=lambda ev: ev.time_s)
    return [e for e in episodes if e is not stopped]


def outcome_of(traj: Trajectory, scenario, status: Status, events: list[Event]) -> Outcome:
    """The model's outcome (module docstring)."""
    from cosim.metrics import settling_time

    if status.kind in ("failed", "interrupted"):
        return Outcome(status.kind, status.reason, status.time_s, () if status.agent is None else (status.agent,),
                       status.advice)
    stops = [e for e in events if e.kind in STOP_KINDS]
    if status.kind == "diverged" or stops:
        first = stops[0] if stops else None
        reason = first.message if first is not None else status.reason
        when = first.time_s if first is not None else status.time_s
        agents = first.agents if first is not None else (() if status.agent is None else (status.agent,))
        return Outcome("diverged", reason, when, agents, status.advice or
                       "check the certificate of the loop flown (cosim certify) and the aircraft's margin")
    tol = scenario.monitors.tolerance_m
    err = _formation_error(traj, scenario)
    worst = _worst(err)
    dwell = float(scenario.monitors.settle_dwell_s)
    settled = settling_time(traj.t, worst, tol, dwell)
    if settled is not None and settled < traj.t[-1]:
        return Outcome("converged", f"formation error below {tol:g} m from {settled:.2f} s", settled)
    final = float(worst[-1]) if np.isfinite(worst[-1]) else math.nan
    agent = int(np.nanargmax(err[-1])) if np.isfinite(err[-1]).any() else None
    entered = settling_time(traj.t, worst, tol)
    if entered is not None and entered < traj.t[-1]:
        reason = (f"formation error below {tol:g} m only from {entered:.2f} s, {traj.t[-1] - entered:.2f} s "
                  f"before the end (monitors.settle_dwell_s = {dwell:g} s)")
    else:
        reason = f"formation error {final:.3g} m at the end, above {tol:g} m"
    return Outcome("not_converged", reason, float(traj.t[-1]), () if agent is None else (agent,),
                   "fly longer, or check the gains against the aircraft's margin (cosim certify)")


# ----- the online guard of a flight ------------------------------------------------------------------------


#: A stall (airspeed below the stall speed at the current load factor, or alpha beyond the stall
#: alpha) must last this long to end a run: gusts of a few FDM steps are not stalls.
STALL_PERSISTENCE_S = 0.5


def stall_samples(scenario) -> int:
    """:data:`STALL_PERSISTENCE_S` in output samples (at least one): how many a stall must last."""
    return max(1, round(STALL_PERSISTENCE_S * scenario.integration.output_rate_hz))


class Guard:
    """The stop tests of a flight, fed one recorded sample at a time (the coordinator's recording rate).

    Parameters
    ----------
    scenario : Scenario
    t_out : ndarray
        ``(T,)`` the output grid the samples come on.
    model : str
        The model's name for the events.
    stall_speed_mps : float, optional
        The 1-g stall speed of a model whose flight model does not check its own envelope (the point
        masses; JSBSim's run checks ground, floor and stall itself, :func:`cosim.coordinator._divergence`):
        the guard then stops it at ground contact, below ``flight.min_altitude_m``, or at an airspeed below
        that stall speed for :data:`STALL_PERSISTENCE_S`.
    """

    def __init__(self, scenario, t_out: np.ndarray, model: str = "jsbsim", stall_speed_mps: float | None = None):
        self.scenario = scenario
        self.stall_speed = None if stall_speed_mps is None else float(stall_speed_mps)
        self.stall_samples = stall_samples(scenario)
        self.slow = np.zeros(scenario.agents.count, dtype=int)  # samples in a row below the stall speed
        self.cfg = scenario.monitors
        self.model = model
        self.t = t_out
        self.error = np.full(len(t_out), np.nan)
        self.speed_limit = max_speed_mps(scenario, self.cfg)
        self.ceiling = max_altitude_m(scenario, self.cfg)
        q0, _p0, _u0 = scenario.reference_state(t_out)
        self.slots = q0[:, None, :] + scenario.offsets[None]
        self.next_check = float(self.cfg.divergence_window_s)
        self.stop_separation = self.cfg.on_separation == "stop"
        self.prev = None  # (sample, q, p) of the previous check, for the closest approach between samples

    def check(self, j: int, q: np.ndarray, p: np.ndarray, airspeed: np.ndarray | None = None) -> Event | None:
        """A stop event at sample ``j`` (state ``(n, 3)``), else None."""
        t = float(self.t[j])
        e = np.linalg.norm(q - self.slots[j], axis=1)
        self.error[j] = float(np.max(e))
        speed = np.linalg.norm(p, axis=1) if airspeed is None else airspeed
        envelope = self.model != "reference"  # ideal point masses have no flight envelope
        if envelope and np.any(speed > self.speed_limit):
            i = int(np.argmax(speed))
            return Event("overspeed", self.model, t, "divergence", (i,),
                         _overspeed(i, float(speed[i]), self.speed_limit),
                         figures={"speed_mps": float(speed[i]), "limit_mps": self.speed_limit})
        if envelope and np.any(-q[:, 2] > self.ceiling):
            i = int(np.argmax(-q[:, 2]))
            return Event("altitude", self.model, t, "divergence", (i,),
                         f"{_uav(i)} at {-q[i, 2]:.0f} m, above the ceiling {self.ceiling:.0f} m",
                         figures={"altitude_m": float(-q[i, 2]), "ceiling_m": self.ceiling})
        if self.stall_speed is not None:
            stop = self._envelope(j, q, speed)
            if stop is not None:
                return stop
        if self.stop_separation and q.shape[0] > 1:
            stop = self._separation(j, q, p)
            if stop is not None:
                return stop
        if t >= self.next_check:
            self.next_check += self.cfg.divergence_window_s
            hit = divergence_time(self.t[: j + 1], self.error[: j + 1], self.cfg, self.cfg.tolerance_m)
            if hit is not None:
                i = int(np.argmax(e))
                return Event("divergence", self.model, t, "divergence", (i,),
                             f"formation error growing without bound: {hit[1]:.1f} m (worst {_uav(i)}), {hit[2]}",
                             figures={"envelope_m": hit[1]})
        return None

    def _separation(self, j: int, q: np.ndarray, p: np.ndarray) -> Event | None:
        """A loss of separation by sample ``j``: the closest approach since the previous sample, as the
        separation events measure it (:func:`closest_approach`), so a pass between samples stops the flight."""
        prev, self.prev = self.prev, (j, np.array(q, dtype=float), np.array(p, dtype=float))
        if prev is None or prev[0] != j - 1:
            qs, ps, ts = q[None], p[None], self.t[j:j + 1]
        else:
            qs, ps, ts = np.stack([prev[1], q]), np.stack([prev[2], p]), self.t[j - 1:j + 1]
        dist, _when, pairs = closest_approach(qs, ps, ts)
        k = int(np.argmin(dist[0]))
        if not dist[0, k] < self.scenario.flight.safety_distance_m:
            return None
        a, b = int(pairs[0, k]), int(pairs[1, k])
        return Event("separation", self.model, float(self.t[j]), "safety", (a, b),
                     f"{_uav(a)} and {_uav(b)} {dist[0, k]:.2f} m apart (closest approach since the previous sample; "
                     "monitors.on_separation = 'stop')", figures={"min_distance_m": float(dist[0, k])})

    def _envelope(self, j: int, q: np.ndarray, speed: np.ndarray) -> Event | None:
        """Ground contact, the altitude floor and a lasting stall of a model without its own checks, at
        sample ``j``."""
        t = float(self.t[j])
        altitude = -q[:, 2]
        floor = float(self.scenario.flight.min_altitude_m)
        if np.any(altitude <= 0.0):
            i = int(np.argmin(altitude))
            return Event("ground", self.model, t, "safety", (i,), f"ground contact of {_uav(i)}",
                         figures={"altitude_m": float(altitude[i])})
        if np.any(altitude < floor):
            i = int(np.argmin(altitude))
            return Event("altitude_floor", self.model, t, "safety", (i,),
                         f"{_uav(i)} at {altitude[i]:.1f} m, below flight.min_altitude_m = {floor:g} m",
                         figures={"altitude_m": float(altitude[i])})
        self.slow = np.where(speed < self.stall_speed, self.slow + 1, 0)
        if np.any(self.slow >= self.stall_samples):
            i = int(np.argmax(self.slow))
            start = float(self.t[max(0, j - int(self.slow[i]) + 1)])
            return Event("stall", self.model, start, "safety", (i,),
                         f"stall of {_uav(i)}: airspeed {speed[i]:.1f} m/s below the stall speed "
                         f"{self.stall_speed:.1f} m/s since {start:.2f} s", figures={"airspeed_mps": float(speed[i])})
        return None


def judge_run(result, extra_events: list[Event] | None = None) -> None:
    """Judge every model of a :class:`cosim.results.RunResult` in place: ``result.outcomes``,
    ``result.events`` (time order; with ``extra_events``, e.g. pre-flight warnings, and the network's fault
    timeline), and the outcome and saturation figures in each model's summary block."""
    from cosim.network.faults import FaultTimeline

    sc = result.scenario
    events: list[Event] = list(extra_events or [])
    if sc.faults:
        events += FaultTimeline.from_scenario(sc).events()
    for model, traj in result.models.items():
        status = result.model_status.get(model, result.status if model != "reference" else Status("completed"))
        outcome, found, figures = judge(traj, sc, model, status, getattr(status, "event", None))
        result.outcomes[model] = outcome
        events += found
        block = result.summary.setdefault(model, {})
        block["outcome"] = outcome.to_dict()
        block.update(figures)
    events.sort(key=lambda e: (e.time_s, e.model))
    result.events = events
    counts: dict[str, int] = {}
    for e in events:
        counts[f"{e.model}.{e.kind}"] = counts.get(f"{e.model}.{e.kind}", 0) + 1
    result.summary["event_counts"] = counts
