"""What an aircraft model can fly, measured once per model and altitude: the straight-and-level speed
range and the acceleration box of the guidance. Used before a JSBSim run to refuse a reference
(``reference.velocity_mps``, ``reference.acceleration_mps2``) that the fleet cannot follow.

Speed range at altitude h (ISA standard day; airspeeds: in a steady wind the reference and the initial
states are judged by ``|p - wind|``):

* floor: ``1.1 V_s1``, the guidance's speed floor (:data:`cosim.coordinator.MIN_SPEED_STALL_FACTOR`), with
  the 1-g stall speed ``V_s1 = sqrt(2 m g / (rho S CL_max))`` of the model's data
  (:meth:`cosim.flight.aircraft.Aircraft.stall_speed_mps`; no JSBSim instance);
* ceiling: the top speed, the fastest airspeed at which JSBSim trims straight and level without a
  saturated control (throttle below 1). Found by bisection between the floor (trimmable) and the airspeed
  where the measured full-throttle thrust (:func:`cosim.flight.aircraft.full_throttle_thrust`) reaches
  zero (no level flight possible beyond it), to :data:`TOP_SPEED_TOLERANCE_MPS`; about ten trims of
  10-20 ms each, cached per process. Why trims and not a drag polar: the trim is JSBSim's own force
  balance (propeller, drag, the thrust's share of lift), with nothing re-modelled here.

Acceleration box at airspeed V, in the level frame of the heading (the guidance's feasible set, step 0
of :mod:`cosim.control.guidance`): along the heading ``[-D / m, (T_max(V cos alpha) - D) / m]`` with the
trim drag D and mass m; across it ``|a| <= g tan(mu_max)``; vertically ``[-(1 - n_min) g, (n_max - 1) g]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from cosim.errors import FlightSetupError, InputError
from cosim.flight.units import G0

#: Resolution of the top-speed bisection (m/s).
TOP_SPEED_TOLERANCE_MPS = 0.05
#: Altitude bin (m) of the cache: the stall speed changes by 0.15 % over 25 m.
ALTITUDE_STEP_M = 25.0


@dataclass(frozen=True)
class LevelFlight:
    """Straight-and-level flight of a model at one altitude.

    Attributes
    ----------
    altitude_m : float
        Altitude of the figures (m above sea level, binned to :data:`ALTITUDE_STEP_M`).
    stall_speed_mps : float
        1-g stall speed (m/s).
    min_speed_mps : float
        The guidance's speed floor, ``factor x stall_speed_mps`` (m/s).
    top_speed_mps : float
        Fastest trimmable airspeed (m/s).
    """

    altitude_m: float
    stall_speed_mps: float
    min_speed_mps: float
    top_speed_mps: float


def _aircraft(model: str, root: Path, dt_s: float = 1.0 / 120.0):
    # The package-level name: tests replace ``cosim.flight.aircraft.Aircraft`` with stand-ins, and the
    # envelope of the real model is wanted here whatever flies.
    from cosim.flight import Aircraft

    return Aircraft(model, dt_s=dt_s, root=root)


def _bin(altitude_m: float) -> float:
    # at least one bin up: the wrapper starts aircraft in the air only (the ground is checked elsewhere)
    return float(max(1, round(altitude_m / ALTITUDE_STEP_M)) * ALTITUDE_STEP_M)


@lru_cache(maxsize=64)
def _level_flight(model: str, root: str, altitude_m: float, floor_factor: float) -> LevelFlight:
    ac = _aircraft(model, Path(root))
    vs = ac.stall_speed_mps(1.0, ac._isa_density(altitude_m))
    lo = floor_factor * vs
    if not _trims(ac, altitude_m, lo):
        raise FlightSetupError(f"'{model}' cannot be trimmed straight and level at its speed floor {lo:.2f} m/s "
                               f"(1.1 x stall) at {altitude_m:.0f} m")
    from cosim.flight.aircraft import full_throttle_thrust

    env = full_throttle_thrust(model, root, altitude_m)
    grid, thrust = np.asarray(env.airspeeds_mps), np.asarray(env.thrust_n)
    beyond = grid[(grid > lo) & (thrust <= 0.0)]
    hi = float(beyond[0]) if beyond.size else 2.0 * float(grid[-1])
    while hi - lo > TOP_SPEED_TOLERANCE_MPS:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if _trims(ac, altitude_m, mid) else (lo, mid)
    ac.close()
    return LevelFlight(altitude_m, vs, floor_factor * vs, lo)


def _trims(ac, altitude_m: float, speed_mps: float) -> bool:
    try:
        ac.start([0.0, 0.0, -altitude_m], [speed_mps, 0.0, 0.0])
    except (FlightSetupError, InputError):
        return False
    return True


def level_flight(model: str, root: Path | str, altitude_m: float, floor_factor: float = 1.1) -> LevelFlight:
    """The straight-and-level speed range of ``model`` at ``altitude_m`` (cached per process).

    Parameters
    ----------
    model : str
        Folder name under ``root/aircraft``.
    root : path
        Folder holding ``aircraft/``.
    altitude_m : float
        Altitude (m above sea level), binned to :data:`ALTITUDE_STEP_M`.
    floor_factor : float
        The speed floor as a multiple of the 1-g stall speed.
    """
    return _level_flight(model, str(Path(root).resolve()), _bin(altitude_m), float(floor_factor))


@lru_cache(maxsize=256)
def _trim_point(model: str, root: str, altitude_m: float, speed_mps: float):
    ac = _aircraft(model, Path(root))
    ac.start([0.0, 0.0, -altitude_m], [speed_mps, 0.0, 0.0])
    trim = ac.trim
    ac.close()
    return trim


def _trim_forces(model: str, root: str, altitude_m: float, speed_mps: float) -> tuple[float, float, float]:
    trim = _trim_point(model, root, altitude_m, speed_mps)
    return trim.drag_n, trim.mass_kg, trim.alpha_rad


def thrust_rise_s(model: str, root: Path | str, altitude_m: float, speed_mps: float) -> float:
    """Time constant (s) of the thrust's rise from the level-flight trim at ``speed_mps`` to full throttle
    (:func:`cosim.flight.performance.thrust_rise_time_constant`, axial airspeed V cos alpha)."""
    from cosim.flight.performance import thrust_rise_time_constant

    root = str(Path(root).resolve())
    alt = _bin(altitude_m)
    trim = _trim_point(model, root, alt, round(float(speed_mps), 2))
    return thrust_rise_time_constant(model, root, alt, round(float(speed_mps) * math.cos(trim.alpha_rad), 2),
                                     round(float(trim.throttle), 4))


def along_track_range(model: str, root: Path | str, altitude_m: float, speed_mps: float) -> tuple[float, float]:
    """``(min, max)`` acceleration (m/s^2) along the heading in level flight at ``speed_mps``:
    ``(-D / m, (T_max(V cos alpha) - D) / m)`` from the trim's drag D, mass m and alpha and the measured
    full-throttle thrust T_max (module docstring). The speed must be trimmable (:func:`level_flight`)."""
    from cosim.flight.aircraft import full_throttle_thrust

    root = str(Path(root).resolve())
    alt = _bin(altitude_m)
    drag, mass, alpha = _trim_forces(model, root, alt, round(float(speed_mps), 2))
    t_max = float(full_throttle_thrust(model, root, alt)(speed_mps * math.cos(alpha)))
    return -drag / mass, (t_max - drag) / mass


def _reference_times(p0: np.ndarray, u0: np.ndarray, duration_s: float) -> list[float]:
    """Where the reference's speed and altitude take their extremes on [0, duration]: the ends, the
    slowest instant (``|p0 + u0 t|`` is convex in t) and the top or bottom of its vertical parabola."""
    times = [0.0, float(duration_s)]
    uu = float(u0 @ u0)
    if uu > 0:
        times.append(-float(p0 @ u0) / uu)
    if u0[2] != 0:
        times.append(-float(p0[2]) / float(u0[2]))
    return sorted({t for t in times if 0.0 <= t <= duration_s})


def check_reference_envelope(scenario, root: Path | str) -> None:
    """Refuse a reference the scenario's aircraft cannot fly (:class:`InputError`), before any flight.

    Over the whole run (at the instants of :func:`_reference_times`) the airspeed ``|p0(t) - wind|`` of the reference
    q0(t) = q0(0) + p0 t + u0 t^2 / 2 must stay within the straight-and-level range at its altitude
    (:func:`level_flight`; ``flight.min_speed_mps`` / ``max_speed_mps`` narrow it), and at the start and the
    end its acceleration within the guidance's box (module docstring). A climbing or descending reference
    must also be a path the aircraft can hold its speed on (:func:`_check_path_angle`), and one that descends
    through ``flight.min_altitude_m`` is flyable: the run's altitude monitor stops it there. Cost: a few
    trims, cached per process.
    """
    fl, ref, model = scenario.flight, scenario.reference, scenario.agents.aircraft
    q00, p00, u0 = (np.asarray(v, dtype=float) for v in (ref.position_m, ref.velocity_mps, ref.acceleration_mps2))
    accel_field = "reference.acceleration_mps2"
    wind = _mean_wind(scenario)
    for t in _reference_times(p00, u0, scenario.duration_s):
        q, p = q00 + p00 * t + 0.5 * u0 * t * t, p00 + u0 * t
        field = "reference.velocity_mps" if t == 0.0 else accel_field
        where = "" if t == 0.0 else f" at t = {t:.4g} s"
        altitude = -float(q[2])
        w = wind(altitude)[0]
        speed = float(np.linalg.norm(p - w))  # the envelope is air-relative
        lf = level_flight(model, root, altitude)
        low, why_low = lf.min_speed_mps, f"1.1 x its stall speed {lf.stall_speed_mps:.2f} m/s"
        if fl.min_speed_mps is not None:
            if fl.min_speed_mps <= lf.stall_speed_mps:  # the guidance would let the law slow it into a stall
                raise InputError("flight.min_speed_mps", fl.min_speed_mps,
                                 f"must exceed the 1 g stall speed {lf.stall_speed_mps:.2f} m/s of '{model}' at "
                                 f"{altitude:.0f} m{where} (unset, the floor is 1.1 x the stall speed)")
            low, why_low = fl.min_speed_mps, "flight.min_speed_mps"
        high, why_high = lf.top_speed_mps, "its top speed at full throttle"
        if fl.max_speed_mps is not None and fl.max_speed_mps < high:
            high, why_high = fl.max_speed_mps, "flight.max_speed_mps"
        if not low <= speed <= high:
            what = f"speed |p0| = {speed:.2f} m/s" if wind.still else (
                f"airspeed |p0 - wind| = {speed:.2f} m/s in the wind {np.round(w, 2).tolist()} m/s")
            raise InputError(field, f"{what}{where}",
                             f"'{model}' can follow a reference at {altitude:.0f} m between {low:.2f} m/s ({why_low}) "
                             f"and {high:.2f} m/s ({why_high})")
        _check_path_angle(model, root, altitude, p - w, field, where)
    if not np.any(u0):
        return
    for t in (0.0, float(scenario.duration_s)):
        _check_acceleration(scenario, root, q00 + p00 * t + 0.5 * u0 * t * t, p00 + u0 * t, u0, t)


def _check_path_angle(model: str, root, altitude_m: float, p_air: np.ndarray, field: str, where: str) -> None:
    """A climb or descent the aircraft cannot hold its airspeed on: gravity's share along the path g sin(gamma)
    must lie within the along-track range of level flight at that airspeed, [-D / m (throttle idle),
    (T_max - D) / m (full throttle)] (a steeper climb loses speed at full throttle, a steeper descent gains it
    with the throttle closed: no airbrakes)."""
    speed = float(np.linalg.norm(p_air))
    sin_gamma = -float(p_air[2]) / speed
    if sin_gamma == 0.0:
        return
    lo, hi = along_track_range(model, root, altitude_m, speed)
    if lo <= G0 * sin_gamma <= hi:
        return
    limits = (math.degrees(math.asin(max(-1.0, lo / G0))), math.degrees(math.asin(min(1.0, max(hi, 0.0) / G0))))
    raise InputError(field, f"a path of {math.degrees(math.asin(sin_gamma)):+.1f} deg at {speed:.2f} m/s{where}",
                     f"'{model}' holds its airspeed there on paths from {limits[0]:.1f} deg (a descent with the "
                     f"throttle closed) to {limits[1]:+.1f} deg (a climb at full throttle)")


def _check_acceleration(scenario, root, q: np.ndarray, p: np.ndarray, u0: np.ndarray, t: float) -> None:
    """The reference acceleration ``u0`` against the guidance's box at the state ``(q, p)`` of time t."""
    fl, model = scenario.flight, scenario.agents.aircraft
    p = p - _mean_wind(scenario)(-float(q[2]))[0]  # guidance's box is in the air-relative heading frame
    speed = float(np.linalg.norm(p))
    chi = math.atan2(p[1], p[0])
    along = float(u0[0] * math.cos(chi) + u0[1] * math.sin(chi))
    cross = float(-u0[0] * math.sin(chi) + u0[1] * math.cos(chi))
    up = -float(u0[2])
    lo, hi = along_track_range(model, root, -float(q[2]), speed)
    bank = G0 * math.tan(math.radians(fl.max_bank_deg))
    v_lo, v_hi = -(1.0 - fl.min_load_factor) * G0, (fl.max_load_factor - 1.0) * G0
    value = f"{u0.tolist()} m/s^2 at t = {t:.4g} s ({speed:.2f} m/s)"
    if not lo <= along <= hi:
        raise InputError("reference.acceleration_mps2", value,
                         f"asks {along:.3g} m/s^2 along the heading; '{model}' can give "
                         f"{lo:.3g} (drag, throttle idle) to {hi:.3g} m/s^2 (full throttle) there")
    if abs(cross) > bank:
        raise InputError("reference.acceleration_mps2", value,
                         f"asks {abs(cross):.3g} m/s^2 across the heading; at most g tan(flight.max_bank_deg) = "
                         f"{bank:.3g} m/s^2")
    if not v_lo <= up <= v_hi:
        raise InputError("reference.acceleration_mps2", value,
                         f"asks {up:.3g} m/s^2 upwards; the load factors allow {v_lo:.3g} to {v_hi:.3g} m/s^2 "
                         "(flight.min_load_factor, flight.max_load_factor)")


def _mean_wind(scenario):
    """The scenario's steady wind model (:class:`cosim.flight.environment.MeanWind`)."""
    from cosim.flight.environment import MeanWind

    return MeanWind(scenario.environment)


def check_initial_speeds(scenario, root: Path | str, q: np.ndarray, p: np.ndarray) -> None:
    """Refuse initial states ``(n, 3)`` whose airspeed (``|p - wind|`` in a steady wind) is at or below the
    1-g stall speed or above the top speed at their altitude (:func:`level_flight`):
    :meth:`cosim.flight.aircraft.Aircraft.start` would refuse or fail to trim them, but only after the
    certificate; this finds them before anything runs."""
    model = scenario.agents.aircraft
    wind = _mean_wind(scenario)
    for i, (position, velocity) in enumerate(zip(q, p, strict=True)):
        altitude = -float(position[2])
        speed = float(np.linalg.norm(velocity - wind(altitude)[0]))  # the airspeed
        lf = level_flight(model, root, altitude)
        if not lf.stall_speed_mps < speed <= lf.top_speed_mps:
            air = "" if wind.still else " airspeed"
            raise InputError("initial", f"UAV {i + 1} starts at{air} {speed:.2f} m/s at {altitude:.0f} m",
                             f"must be a trimmable flight state: '{model}' flies straight and level above its 1 g "
                             f"stall speed {lf.stall_speed_mps:.2f} m/s and up to its top speed "
                             f"{lf.top_speed_mps:.2f} m/s there")
