"""What a real autopilot knows of its aircraft: measured thrust and drag models, no FDM truth in flight.

An autopilot cannot read its propeller's thrust or its airframe's drag; it carries models measured once,
before flight, and evaluates them on what it measures (airspeed, dynamic pressure, accelerations). This
module measures them on the JSBSim model, the way one would on a real aircraft:

* :func:`full_throttle_thrust` and :func:`thrust_map`: a wind tunnel (the airframe held fixed with
  ``forces/hold-down``, a headwind giving the axial airspeed V) measures the steady thrust T(throttle, V)
  of the model's own motor and propeller; guidance clips its thrust demand to T(1, V) and the autopilot's
  speed loop turns a thrust demand into a throttle feedforward through the inverse of T(., V);
* :func:`drag_polar`: trimmed straight and level flights across the speed range (a flight test) give the
  drag coefficient against the lift coefficient the accelerometers measure,
  CD = c0 + c1 CL + c2 CL^2, with CL = m g0 (Nz cos(alpha) + Nx sin(alpha)) / (qbar S) (lift plus the
  thrust's normal component) and the elevator each trim needed (its drag is in the fit); guidance
  estimates the drag from it in flight instead of reading the FDM's drag force.

Each measurement is cached per process and per altitude bin (:data:`ENVELOPE_ALTITUDE_STEP_M`); a fleet's
models evaluate as one vectorised look-up (:class:`FleetThrustEnvelope`, :class:`FleetThrustMap`,
:class:`FleetDragPolar`), every control tick.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from cosim.errors import FlightSetupError, InputError
from cosim.flight.units import FT, G0, LBF, PROJECT_ROOT, PSF, SLUG, SLUG_FT3

#: FDM step of the measurements (s). They are steady states (a settled propeller, a trim), which do not
#: depend on the integration step, so one step serves every flight's FDM rate.
MEASUREMENT_DT_S = 1.0 / 120.0

#: Axial airspeeds (m/s) at which :func:`full_throttle_thrust` measures the envelope: from a static test to
#: beyond the level-flight top speed (the Aerosonde's thrust reaches zero near 39 m/s).
ENVELOPE_AIRSPEEDS_MPS = tuple(float(v) for v in np.arange(0.0, 50.01, 2.5))
#: Altitude bin (m) of the envelope cache: density changes by ~0.3 % over 25 m, the thrust about as much.
ENVELOPE_ALTITUDE_STEP_M = 25.0


@dataclass(frozen=True)
class ThrustEnvelope:
    """Full-throttle (maximum) thrust of a model as a function of the propeller's axial airspeed.

    Measured by :func:`full_throttle_thrust`. Between the grid points the thrust is interpolated
    linearly; beyond the grid it is extrapolated linearly from the end segments, and never below 0.

    Attributes:
        model: the aircraft model.
        altitude_m: altitude of the measurement (m above sea level, ISA standard day).
        airspeeds_mps: ``(G,)`` axial airspeeds V cos(alpha) of the measurement (m/s), increasing.
        thrust_n: ``(G,)`` steady full-throttle thrust (N).
        rpm: ``(G,)`` steady propeller speed (rev/min).
        density_kgpm3: air density of the measurement (kg/m^3).
    """

    model: str
    altitude_m: float
    airspeeds_mps: tuple[float, ...]
    thrust_n: tuple[float, ...]
    rpm: tuple[float, ...]
    density_kgpm3: float

    def __call__(self, airspeed_mps: np.ndarray | float) -> np.ndarray:
        """Maximum thrust (N) at axial airspeeds ``airspeed_mps`` (m/s), any shape."""
        return evaluate_envelopes([self], np.asarray(airspeed_mps, dtype=float)[..., None])[..., 0]


class FleetThrustEnvelope:
    """The envelopes of a fleet as one table: ``fleet(v)`` gives agent i's maximum thrust (N) at
    ``v[..., i]`` (m/s), shape ``(..., n)``, in one vectorised look-up (this runs every FDM step).

    Args:
        envelopes: one :class:`ThrustEnvelope` per agent, all on one airspeed grid (those of
            :func:`full_throttle_thrust` are).
    """

    def __init__(self, envelopes: list[ThrustEnvelope]):
        if not envelopes or any(env.airspeeds_mps != envelopes[0].airspeeds_mps for env in envelopes):
            raise InputError("envelopes", f"{len(envelopes)} envelopes",
                             "at least one thrust envelope, all sharing one airspeed grid")
        self.envelopes = list(envelopes)
        self.grid = np.asarray(envelopes[0].airspeeds_mps, dtype=float)
        self.table = np.array([env.thrust_n for env in envelopes], dtype=float)  # (n, G)
        self.rows = np.arange(len(envelopes))
        # per-step look-up without fancy 2-D indexing or np.clip (the same numbers, fewer numpy calls)
        self._flat = self.table.ravel()
        self._row0 = self.rows * self.grid.size  # flat index of (agent, 0)
        self._dgrid = self.grid[1:] - self.grid[:-1]
        self._kmax = self.grid.size - 2

    def __call__(self, airspeed_mps: np.ndarray) -> np.ndarray:
        grid = self.grid
        v = np.asarray(airspeed_mps, dtype=float)
        if v.shape != self.rows.shape:  # any other shape: the general broadcasting look-up
            k = np.clip(np.searchsorted(grid, v, side="right") - 1, 0, grid.size - 2)
            w = (v - grid[k]) / (grid[k + 1] - grid[k])  # outside the grid: linear extrapolation
            return np.maximum(self.table[self.rows, k] * (1.0 - w) + self.table[self.rows, k + 1] * w, 0.0)
        k = np.minimum(np.maximum(np.searchsorted(grid, v, side="right") - 1, 0), self._kmax)
        w = (v - grid[k]) / self._dgrid[k]
        i = self._row0 + k  # flat index of (agent, k)
        flat = self._flat
        return np.maximum(flat[i] * (1.0 - w) + flat[i + 1] * w, 0.0)


def evaluate_envelopes(envelopes: list[ThrustEnvelope], airspeed_mps: np.ndarray) -> np.ndarray:
    """Maximum thrust (N) of agent i's envelope at ``airspeed_mps[..., i]`` (m/s), shape ``(..., n)``
    (a one-off :class:`FleetThrustEnvelope`)."""
    return FleetThrustEnvelope(envelopes)(airspeed_mps)


def full_throttle_thrust(model: str, root: Path | str | None = None, altitude_m: float = 0.0,
                         airspeeds_mps: tuple[float, ...] = ENVELOPE_AIRSPEEDS_MPS,
                         dt_s: float = MEASUREMENT_DT_S) -> ThrustEnvelope:
    """Measure the model's maximum thrust T_max(V) in JSBSim, cached per process.

    Method (a wind tunnel in JSBSim): a throwaway instance at ``altitude_m`` (rounded to
    :data:`ENVELOPE_ALTITUDE_STEP_M`), the airframe held fixed (``forces/hold-down``) with its body axis
    level, a headwind of V giving the airspeed V along the propeller axis, throttle 1; at every V the
    thrust is read once the throttle has reached 1 and the propeller speed is steady (relative change
    < 1e-6 per 0.1 s): the motor/propeller torque balance of the model's own engine and propeller tables.
    The aircraft's attitude and aerodynamics do not enter (the thrust depends on the axial airspeed, the
    air density and the throttle only), so no trim is needed and any V can be measured.

    Args:
        model: folder name under ``root/aircraft``.
        root: folder holding ``aircraft/`` (default: the project root).
        altitude_m: altitude (m above sea level) of the measurement.
        airspeeds_mps: axial airspeeds (m/s), increasing, at least two.
        dt_s: JSBSim step (s).
    """
    root = _model_root(model, root)
    grid = tuple(float(v) for v in airspeeds_mps)
    if len(grid) < 2 or np.any(np.diff(grid) <= 0) or grid[0] < 0:
        raise InputError("airspeeds_mps", airspeeds_mps, "at least two increasing airspeeds >= 0 (m/s)")
    return _measure_envelope(model, str(root.resolve()), _altitude_bin(altitude_m), grid, float(dt_s))


@lru_cache(maxsize=64)
def _measure_envelope(model: str, root: str, altitude_m: float, airspeeds: tuple[float, ...],
                      dt_s: float) -> ThrustEnvelope:
    thrust, rpm, rho = _wind_tunnel(model, root, altitude_m, airspeeds, (1.0,), dt_s)
    return ThrustEnvelope(model, altitude_m, airspeeds, tuple(thrust[0].tolist()), tuple(rpm[0].tolist()), rho)


@lru_cache(maxsize=64)
def thrust_rise_time_constant(model: str, root: str, altitude_m: float, airspeed_mps: float, throttle_from: float,
                              dt_s: float = MEASUREMENT_DT_S) -> float:
    """Time constant (s) of the thrust's rise when the throttle is pushed to full: in the wind tunnel of
    :func:`full_throttle_thrust` at ``airspeed_mps`` (axial), the propeller settled at ``throttle_from``, then
    throttle 1; the time the thrust takes to cover 1 - 1/e of its rise (the propeller spinning up against its
    own inertia, and the throttle's own travel). The Aerosonde at 20 m/s from its level-flight trim: 0.41 s."""
    fdm = _tunnel(model, root, altitude_m, dt_s)
    fdm["atmosphere/wind-north-fps"] = -airspeed_mps / FT
    fdm["fcs/throttle-cmd-norm"] = float(throttle_from)
    for _ in range(round(10.0 / dt_s)):  # settle
        fdm.run()
    start = fdm["propulsion/engine/thrust-lbs"] * LBF
    fdm["fcs/throttle-cmd-norm"] = 1.0
    series = []
    for _ in range(round(5.0 / dt_s)):
        fdm.run()
        series.append(fdm["propulsion/engine/thrust-lbs"] * LBF)
    thrust = np.asarray(series)
    target = start + (1.0 - math.exp(-1.0)) * (thrust[-1] - start)
    k = int(np.argmax(thrust >= target))
    return float((k + 1) * dt_s)


#: Throttle settings of :func:`thrust_map`. Thrust grows about like throttle^2 (the motor voltage scales
#: with the throttle, the thrust with the square of the propeller speed): linear interpolation between
#: steps of 0.05 is within about 0.2 % of the thrust at cruise.
MAP_THROTTLES = tuple(round(float(x), 2) for x in np.arange(0.0, 1.0 + 1e-9, 0.05))


def _model_root(model: str, root: Path | str | None) -> Path:
    from cosim.flight.aircraft import available_aircraft

    root = Path(root) if root is not None else PROJECT_ROOT
    if model not in available_aircraft(root):
        raise InputError("agents.aircraft", model, f"must be a model folder under {root / 'aircraft'}")
    return root


def _altitude_bin(altitude_m: float) -> float:
    if not (np.isfinite(altitude_m) and -500.0 <= altitude_m <= 20000.0):
        raise InputError("altitude_m", altitude_m, "an altitude in [-500, 20000] m")
    return float(round(altitude_m / ENVELOPE_ALTITUDE_STEP_M) * ENVELOPE_ALTITUDE_STEP_M)


def _tunnel(model: str, root: str, altitude_m: float, dt_s: float):
    """A throwaway JSBSim instance of ``model`` at ``altitude_m``, its engine running and the airframe held fixed
    with its body axis level (``forces/hold-down``): a headwind of V then gives the axial airspeed V."""
    import jsbsim

    from cosim.flight.aircraft import _jsbsim_said, jsbsim_output

    os.environ.setdefault("JSBSIM_DEBUG", "0")
    jsbsim.FGJSBBase().debug_lvl = 0
    with jsbsim_output() as said:
        fdm = jsbsim.FGFDMExec(root)
        fdm.set_debug_level(0)
        fdm.disable_output()
        loaded = fdm.load_model(model)
    if not loaded:
        raise FlightSetupError(f"JSBSim could not load aircraft '{model}' from {Path(root) / 'aircraft'}"
                               f"{_jsbsim_said(said)}")
    fdm.set_dt(dt_s)
    fdm["ic/h-sl-ft"] = altitude_m / FT
    fdm["ic/vt-fps"] = 0.0
    fdm["ic/theta-rad"] = 0.0  # body axis (the thrust line) level: the airflow is axial
    fdm["ic/psi-true-rad"] = 0.0
    if not fdm.run_ic():
        raise FlightSetupError(f"JSBSim rejected the wind-tunnel test conditions of '{model}'")
    fdm.get_propulsion().init_running(-1)
    fdm["forces/hold-down"] = 1
    return fdm


def _wind_tunnel(model: str, root: str, altitude_m: float, airspeeds: tuple[float, ...],
                 throttles: tuple[float, ...], dt_s: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Steady thrust (N) and propeller speed (rpm), each ``(len(throttles), len(airspeeds))``, and the air
    density (kg/m^3): one throwaway instance, the airframe held fixed with its body axis level (axial
    airflow), each throttle in turn swept over the airspeeds. A point is read once the throttle position has
    reached its command and the propeller speed is steady (relative change < 1e-6 per 0.1 s)."""
    fdm = _tunnel(model, root, altitude_m, dt_s)
    steps = max(1, round(0.1 / dt_s))
    thrust = np.empty((len(throttles), len(airspeeds)))
    rpm = np.empty_like(thrust)
    for i, throttle in enumerate(throttles):
        fdm["fcs/throttle-cmd-norm"] = throttle
        for j, v in enumerate(airspeeds):
            fdm["atmosphere/wind-north-fps"] = -v / FT
            last = -1.0
            for _ in range(200):  # at most 20 s per point; the RPM settles in ~1 s
                for _ in range(steps):
                    fdm.run()
                now = fdm["propulsion/engine/propeller-rpm"]
                if abs(fdm["fcs/throttle-pos-norm"] - throttle) < 1e-12 and abs(now - last) < 1e-6 * max(now, 1.0):
                    break
                last = now
            else:
                raise FlightSetupError(f"'{model}': the propeller speed did not settle at throttle {throttle}, {v} m/s")
            if abs(fdm["velocities/vt-fps"] * FT - v) > 1e-6 * max(v, 1.0):
                raise FlightSetupError(f"'{model}': the wind-tunnel test did not hold the airspeed at {v} m/s")
            thrust[i, j] = fdm["propulsion/engine/thrust-lbs"] * LBF
            rpm[i, j] = now
    return thrust, rpm, fdm["atmosphere/rho-slugs_ft3"] * SLUG_FT3


@dataclass(frozen=True)
class ThrustMap:
    """Steady thrust T(throttle, V) of a model's motor and propeller at one altitude (:func:`thrust_map`).

    Attributes:
        model: the aircraft model.
        altitude_m: altitude of the measurement (m above sea level, ISA standard day).
        throttles: ``(D,)`` throttle settings, increasing from 0 to 1.
        airspeeds_mps: ``(G,)`` axial airspeeds (m/s), increasing.
        thrust_n: ``(D, G)`` steady thrust (N). At low throttle a propeller brakes (windmills, negative
            thrust) before it stops at throttle 0, so the thrust grows with the throttle only above its
            minimum; :class:`FleetThrustMap` inverts that branch.
        density_kgpm3: air density of the measurement (kg/m^3).
    """

    model: str
    altitude_m: float
    throttles: tuple[float, ...]
    airspeeds_mps: tuple[float, ...]
    thrust_n: tuple[tuple[float, ...], ...]
    density_kgpm3: float


@lru_cache(maxsize=64)
def _measure_map(model: str, root: str, altitude_m: float, airspeeds: tuple[float, ...], dt_s: float) -> ThrustMap:
    thrust, _, rho = _wind_tunnel(model, root, altitude_m, airspeeds, MAP_THROTTLES, dt_s)
    return ThrustMap(model, altitude_m, MAP_THROTTLES, airspeeds, tuple(map(tuple, thrust.tolist())), rho)


def thrust_map(model: str, root: Path | str | None = None, altitude_m: float = 0.0,
               airspeeds_mps: tuple[float, ...] = ENVELOPE_AIRSPEEDS_MPS, dt_s: float = MEASUREMENT_DT_S) -> ThrustMap:
    """Measure the model's steady thrust at every throttle of :data:`MAP_THROTTLES` and every axial airspeed,
    in the wind tunnel of :func:`full_throttle_thrust`; cached per process and altitude bin."""
    root = _model_root(model, root)
    grid = tuple(float(v) for v in airspeeds_mps)
    if len(grid) < 2 or np.any(np.diff(grid) <= 0) or grid[0] < 0:
        raise InputError("airspeeds_mps", airspeeds_mps, "at least two increasing airspeeds >= 0 (m/s)")
    return _measure_map(model, str(root.resolve()), _altitude_bin(altitude_m), grid, float(dt_s))


class FleetThrustMap:
    """The thrust maps of a fleet (one per agent, on one grid) as one vectorised inverse look-up."""

    def __init__(self, maps: list[ThrustMap]):
        if not maps or any((m.throttles, m.airspeeds_mps) != (maps[0].throttles, maps[0].airspeeds_mps)
                           for m in maps):
            raise InputError("thrust maps", f"{len(maps)} maps", "at least one thrust map, all on one grid")
        self.throttles = np.asarray(maps[0].throttles, dtype=float)
        self.grid = np.asarray(maps[0].airspeeds_mps, dtype=float)
        self.table = np.array([m.thrust_n for m in maps], dtype=float)  # (n, D, G)
        self.rows = np.arange(len(maps))
        # per agent and airspeed, the thrust curve over the throttle replaced by its lower envelope from full
        # throttle down (non-decreasing: the growing branch), laid out (n, G, D) for the per-tick look-up
        mono = np.minimum.accumulate(self.table[:, ::-1, :], axis=1)[:, ::-1, :]
        self._curves = np.ascontiguousarray(mono.transpose(0, 2, 1))
        self._dgrid = self.grid[1:] - self.grid[:-1]

    def throttle_for(self, thrust_n: np.ndarray, airspeed_mps: np.ndarray) -> np.ndarray:
        """Throttle ``(n,)`` in [0, 1] giving the steady thrust ``thrust_n`` ``(n,)`` (N) at the axial
        airspeeds ``airspeed_mps`` ``(n,)`` (m/s): linear in the airspeed (extrapolated beyond the grid),
        then the inverse of the piecewise-linear thrust curve in the throttle, taken on its growing branch
        (at each airspeed of the grid the curve is replaced by its lower envelope from full throttle down,
        which is non-decreasing; a thrust below the curve's minimum gives the throttle of that minimum)."""
        grid, thr, rows = self.grid, self.throttles, self.rows
        v = np.asarray(airspeed_mps, dtype=float)
        k = np.minimum(np.maximum(np.searchsorted(grid, v, side="right") - 1, 0), grid.size - 2)
        w = ((v - grid[k]) / self._dgrid[k])[:, None]
        c0 = self._curves[rows, k]  # (n, D), each non-decreasing, so their blend is too
        curve = c0 + w * (self._curves[rows, k + 1] - c0)
        t = np.asarray(thrust_n, dtype=float)
        j = np.minimum(np.maximum((curve < t[:, None]).sum(axis=1) - 1, 0), thr.size - 2)
        lo, hi = curve[rows, j], curve[rows, j + 1]
        frac = np.where(hi > lo, (t - lo) / np.where(hi > lo, hi - lo, 1.0), 1.0)
        return np.clip(thr[j] + frac * (thr[j + 1] - thr[j]), 0.0, 1.0)


@dataclass(frozen=True)
class DragPolar:
    """Drag estimate of a model, fitted to trimmed flights (:func:`drag_polar`).

    ``CD = c0 + c1 CL + c2 CL^2`` with CL the measured normal-force coefficient (lift plus the thrust's
    normal component, what the accelerometers give). ``rms_residual`` is the fit's RMS error in CD over
    ``cl_range``, the CL range of the trims (beyond it the polar is extrapolated).
    """

    model: str
    altitude_m: float
    coefficients: tuple[float, float, float]
    wing_area_m2: float
    cl_range: tuple[float, float]
    rms_residual: float

    def __call__(self, qbar_pa, normal_force_n) -> np.ndarray:
        """Drag (N) at dynamic pressure ``qbar_pa`` (Pa) and measured normal force ``normal_force_n`` (N)."""
        return FleetDragPolar([self])(np.atleast_1d(qbar_pa), np.atleast_1d(normal_force_n))


#: Trim speeds of :func:`drag_polar`, as multiples of the 1-g stall speed; speeds that do not trim (beyond
#: the top speed, elevator-limited near the stall) are skipped.
POLAR_SPEED_FACTORS = tuple(round(float(x), 2) for x in np.arange(1.05, 2.21, 0.05))


@lru_cache(maxsize=64)
def _measure_polar(model: str, root: str, altitude_m: float, dt_s: float) -> DragPolar:
    from cosim.flight.aircraft import Aircraft
    from cosim.flight.frames import LocalFrame

    probe = Aircraft(model, LocalFrame(0.0, 0.0, 0.0), dt_s, root)
    v_stall = probe.stall_speed_mps(1.0, probe._isa_density(altitude_m))
    cl, cd, area = [], [], None
    for factor in POLAR_SPEED_FACTORS:
        ac = Aircraft(model, LocalFrame(0.0, 0.0, 0.0), dt_s, root)
        try:
            ac.start([0.0, 0.0, -altitude_m], [factor * v_stall, 0.0, 0.0])
        except (FlightSetupError, InputError):
            continue  # not trimmable at this speed
        f = ac.fdm
        qbar = f["aero/qbar-psf"] * PSF
        area = f["metrics/Sw-sqft"] * FT**2
        alpha = f["aero/alpha-rad"]
        normal = f["inertia/mass-slugs"] * SLUG * G0 * (f["accelerations/Nz"] * math.cos(alpha)
                                                        + f["accelerations/Nx"] * math.sin(alpha))
        cl.append(normal / (qbar * area))
        cd.append(f["forces/fwx-aero-lbs"] * LBF / (qbar * area))
        ac.close()
    if len(cl) < 4:
        raise FlightSetupError(f"'{model}' trimmed at only {len(cl)} speeds at {altitude_m:.0f} m: no drag polar")
    x, y = np.asarray(cl), np.asarray(cd)
    coef = np.polynomial.polynomial.polyfit(x, y, 2)
    rms = float(np.sqrt(np.mean((np.polynomial.polynomial.polyval(x, coef) - y) ** 2)))
    return DragPolar(model, altitude_m, tuple(float(c) for c in coef), float(area),
                     (float(x.min()), float(x.max())), rms)


def drag_polar(model: str, root: Path | str | None = None, altitude_m: float = 0.0,
               dt_s: float = MEASUREMENT_DT_S) -> DragPolar:
    """Fit the model's drag polar to trimmed straight and level flights at ``altitude_m`` (a flight test):
    speeds :data:`POLAR_SPEED_FACTORS` times the 1-g stall speed, CL and CD measured as the module
    docstring says, a least-squares quadratic in CL. Cached per process and altitude bin."""
    root = _model_root(model, root)
    return _measure_polar(model, str(root.resolve()), _altitude_bin(altitude_m), float(dt_s))


class FleetDragPolar:
    """The drag polars of a fleet as one vectorised evaluation: ``fleet(qbar, normal)`` -> drag ``(n,)`` (N)."""

    def __init__(self, polars: list[DragPolar]):
        if not polars:
            raise InputError("drag polars", "[]", "at least one drag polar")
        c = np.array([p.coefficients for p in polars], dtype=float)
        self.c0, self.c1, self.c2 = c[:, 0], c[:, 1], c[:, 2]
        self.area = np.array([p.wing_area_m2 for p in polars], dtype=float)

    def __call__(self, qbar_pa: np.ndarray, normal_force_n: np.ndarray) -> np.ndarray:
        qs = np.maximum(np.asarray(qbar_pa, dtype=float), 1e-3) * self.area
        cl = np.asarray(normal_force_n, dtype=float) / qs
        return qs * (self.c0 + cl * (self.c1 + cl * self.c2))
