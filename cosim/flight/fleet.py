"""Fleet adapters: what the co-simulation loop steps, reads and commands, at the control rate.

The loop (:func:`cosim.coordinator.run_fleet`) sees a fleet only through four calls::

    fleet.advance(steps)    # every aircraft flies `steps` FDM steps (its inner loops run inside)
    fleet.read()            # -> FleetSample: state (truth), measurements, surface commands, acceleration
    fleet.command(targets)  # -> the inner loops' targets (held until the next call)
    fleet.close()

:class:`JsbsimFleet` flies JSBSim aircraft whose autopilot is the model's own JSBSim system
(:class:`cosim.flight.autopilot.JsbsimAutopilot`): Python touches the aircraft only at the control ticks
and the output samples. Its raw property I/O goes through a backend: :class:`LocalShard` (every aircraft
in this process) or :class:`cosim.flight.shards.ShardedBackend` (shards of aircraft in worker processes,
lockstep through shared memory). Either way the raw values reach one ``(n, W)`` array that this process
converts, so a fleet gives the same bits in one process or in shards.

:class:`PythonAutopilotFleet` flies any aircraft with ``state()``/``command()``/``step()`` (stand-ins in the
tests, or JSBSim aircraft) with per-agent Python autopilots that run once per FDM step, as the loop did
before the autopilot moved into JSBSim (:class:`cosim.flight.autopilot.Autopilot`, the reference).

The conversion (:func:`convert`) is :meth:`cosim.flight.aircraft.Aircraft.state` vectorised over the fleet
with fewer operations (positions and JSBSim's ECEF velocities rotated into the shared frame by one matrix,
the wind-axis bank in closed form): the same numbers to rounding (``tests/test_fleet_io.py``). A control
tick reads 14 numbers per aircraft, an output sample 32.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cosim.errors import InputError
from cosim.flight import Aircraft  # the package-level name: tests replace cosim.flight.aircraft.Aircraft
from cosim.flight.autopilot import TARGET_PROPERTIES
from cosim.flight.units import FT, G0, LBF, SLUG

#: Columns of :attr:`FleetSample.x`: position N, E, D (m, shared NED), velocity N, E, D (m/s), then the
#: :class:`~cosim.flight.aircraft.AircraftState` fields of the same names, then ``load_factor``.
COLUMNS = ("position_n_m", "position_e_m", "position_d_m", "velocity_n_mps", "velocity_e_mps", "velocity_d_mps",
           "airspeed_mps", "course_rad", "flight_path_rad", "bank_rad", "roll_rad", "pitch_rad", "heading_rad",
           "alpha_rad", "beta_rad", "lift_n", "drag_n", "thrust_n", "mass_kg", "load_factor")
#: Columns of :attr:`FleetSample.sensed`: what the autopilot measures (airspeed, air-flow angles) and its
#: drag estimate (N), the inputs guidance may use.
SENSED = ("airspeed_mps", "alpha_rad", "beta_rad", "drag_n")
#: Columns of :attr:`FleetSample.surfaces`: the normalised commands of the inner loops.
SURFACES = ("aileron", "elevator", "rudder", "throttle")

#: Properties read at every read, per aircraft: position and velocity (ECEF), the autopilot's measurement
#: layer and its normal-force estimate (what guidance may use); then three raw columns hold the ECEF
#: velocity one FDM step before the read (the acceleration). ``CONTROL_WIDTH`` columns in all.
CONTROL_PROPERTIES = (
    "position/ecef-x-ft", "position/ecef-y-ft", "position/ecef-z-ft",
    "velocities/ecef-x-fps", "velocities/ecef-y-fps", "velocities/ecef-z-fps",
    "ap/in/airspeed-mps", "ap/in/alpha-rad", "ap/in/beta-rad", "ap/in/qbar-pa", "ap/normal-force-n",
)
_PREVIOUS = ("velocities/ecef-x-fps", "velocities/ecef-y-fps", "velocities/ecef-z-fps")
CONTROL_WIDTH = len(CONTROL_PROPERTIES) + len(_PREVIOUS)
#: Properties read in addition at output samples (the recorded state, the surface commands).
SAMPLE_PROPERTIES = (
    "velocities/vt-fps", "attitude/phi-rad", "attitude/theta-rad", "attitude/psi-rad", "aero/alpha-rad",
    "aero/beta-rad", "forces/fwz-aero-lbs", "forces/fwx-aero-lbs", "propulsion/engine/thrust-lbs",
    "inertia/mass-slugs", "position/h-agl-ft",
    "fcs/aileron-cmd-norm", "fcs/elevator-cmd-norm", "fcs/rudder-cmd-norm", "fcs/throttle-cmd-norm",
    "atmosphere/total-wind-north-fps", "atmosphere/total-wind-east-fps", "atmosphere/total-wind-down-fps",
)
FULL_WIDTH = CONTROL_WIDTH + len(SAMPLE_PROPERTIES)


class FleetSample(NamedTuple):
    """One read of the fleet; every array has the agents on its first axis. A control read (``full`` false)
    leaves ``x``, ``surfaces`` and ``on_ground`` None."""

    q: np.ndarray  #: (n, 3) position, shared NED (m)
    p: np.ndarray  #: (n, 3) velocity, shared NED (m/s)
    acc: np.ndarray  #: (n, 3) NED acceleration over the last FDM step (m/s^2, differenced velocity)
    sensed: np.ndarray  #: (n, 4) :data:`SENSED`
    mass_kg: np.ndarray  #: (n,) the mass the autopilot is configured with
    x: np.ndarray | None = None  #: (n, 20) state in the order of :data:`COLUMNS` (the FDM's truth: records)
    surfaces: np.ndarray | None = None  #: (n, 4) :data:`SURFACES`
    on_ground: np.ndarray | None = None  #: (n,) bool, height above ground below 0.2 m
    #: (n, 3) the wind at the aircraft (m/s, NED: steady, gusts and turbulence; JSBSim's local NED, which
    #: differs from the shared frame by the meridian convergence, < 1e-4 rad within 10 km); None if unknown
    wind: np.ndarray | None = None


class Targets(NamedTuple):
    """The inner loops' targets from guidance, every field ``(n,)`` (SI, radians); the measurements that
    guidance used come along so that an adapter converts consistently."""

    bank_rad: np.ndarray
    lift_n: np.ndarray  #: aerodynamic lift
    thrust_n: np.ndarray
    airspeed_rate_mps2: np.ndarray  #: the along-track acceleration that thrust gives with the drag estimate
    full_throttle: np.ndarray  #: bool: the demand exceeds the full-throttle envelope
    alpha_rad: np.ndarray
    axial_airspeed_mps: np.ndarray  #: V cos(alpha) cos(beta), the propeller's inflow


class LocalShard:
    """Raw property I/O of started, autopilot-engaged :class:`Aircraft` in this process."""

    def __init__(self, aircraft: list[Aircraft]):
        if not aircraft or not all(isinstance(ac, Aircraft) for ac in aircraft):
            raise InputError("aircraft", f"{len(aircraft)} objects", "a non-empty list of started Aircraft")
        self.aircraft = list(aircraft)
        self.n = len(aircraft)
        pms = [ac.fdm.get_property_manager() for ac in aircraft]

        def getters(names):
            return [pm.get_node(name).get_double_value for pm in pms for name in names]

        self._runs = [ac.fdm.run for ac in aircraft]
        self._get = getters(CONTROL_PROPERTIES)
        self._get_prev_of = [[pm.get_node(name).get_double_value for name in _PREVIOUS] for pm in pms]
        self._get_sample = getters(SAMPLE_PROPERTIES)
        self._set = [pm.get_node(name).set_double_value for pm in pms for name in TARGET_PROPERTIES]
        self._prev = [g() for getters_of in self._get_prev_of for g in getters_of]

    def advance(self, steps: int) -> None:
        """``steps`` FDM steps of every aircraft; the velocities before the last one are kept.

        The aircraft meet only at the control rate (targets in, states out), so between two meetings each
        flies its steps in one go, the next aircraft after it: the same states, bit for bit, as stepping the
        fleet step by step, and each aircraft's working set stays in the CPU's caches for all its steps
        (2-2.5x faster at 30-100 aircraft on this machine, ``benchmarks/bench_cosim.py``'s
        ``bare_lockstep_s``)."""
        if steps <= 0:
            return
        prev = []
        for run, get_prev in zip(self._runs, self._get_prev_of, strict=True):
            for _ in range(steps - 1):
                run()
            prev.extend(g() for g in get_prev)
            run()
        self._prev = prev

    def raw(self, full: bool) -> np.ndarray:
        """``(n, CONTROL_WIDTH)`` or, if ``full``, ``(n, FULL_WIDTH)``: :data:`CONTROL_PROPERTIES`, the
        previous ECEF velocity (ft/s), then :data:`SAMPLE_PROPERTIES`."""
        n = self.n
        parts = [np.array([g() for g in self._get]).reshape(n, -1), np.array(self._prev).reshape(n, -1)]
        if full:
            parts.append(np.array([g() for g in self._get_sample]).reshape(n, -1))
        return np.concatenate(parts, axis=1)

    def write_targets(self, values: np.ndarray) -> None:
        """Write ``(n, 5)`` target values in the order of :data:`TARGET_PROPERTIES`."""
        for f, v in zip(self._set, np.asarray(values, dtype=float).ravel().tolist(), strict=True):
            f(v)

    def close(self) -> None:
        """Drop the property nodes and close the aircraft (nodes first, then the instances)."""
        self._get = self._get_prev_of = self._get_sample = self._set = self._runs = []
        for ac in self.aircraft:
            ac.close()


def wind_axis_bank_closed_form(alpha, beta, phi, theta) -> np.ndarray:
    """Wind-axis bank mu (rad) from the air-flow and Euler angles, any shape (heading-independent):
    ``sin(mu) cos(gamma) = st ca sb + sf ct cb - sa sb cf ct`` and ``cos(mu) cos(gamma) = st sa + ca cf ct``
    (the JSBSim autopilot computes the same; :func:`cosim.flight.aircraft.wind_axis_bank` builds the axes)."""
    ca, sa, cb, sb = np.cos(alpha), np.sin(alpha), np.cos(beta), np.sin(beta)
    cf, sf, ct, st = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    return np.arctan2(st * ca * sb + sf * ct * cb - sa * sb * cf * ct, st * sa + ca * cf * ct)


def convert(raw: np.ndarray, rotation: np.ndarray, origin: np.ndarray, dt_s: float) -> tuple:
    """``(q, p, acc, measured, x, surfaces, on_ground, wind)`` from raw reads (:meth:`LocalShard.raw`);
    ``measured`` holds airspeed, alpha, beta, dynamic pressure (Pa) and normal force (N) of the
    autopilot's layer; ``x``, ``surfaces``, ``on_ground``, ``wind`` are None for a control read."""
    r = rotation.reshape(3, 3)
    q = (raw[:, 0:3] * FT - origin) @ r.T
    p = (raw[:, 3:6] * FT) @ r.T
    acc = ((raw[:, 3:6] - raw[:, 11:14]) * (FT / dt_s)) @ r.T
    measured = raw[:, 6:11]
    if raw.shape[1] < FULL_WIDTH:
        return q, p, acc, measured, None, None, None, None
    (vt, phi, theta, psi, alpha, beta, lift, drag, thrust, mass, agl) = raw[:, CONTROL_WIDTH:CONTROL_WIDTH + 11].T
    x = np.empty((raw.shape[0], len(COLUMNS)))
    x[:, 0:3], x[:, 3:6] = q, p
    x[:, 6] = vt * FT
    x[:, 7] = np.arctan2(p[:, 1], p[:, 0])
    x[:, 8] = np.arctan2(-p[:, 2], np.hypot(p[:, 0], p[:, 1]))
    x[:, 9] = wind_axis_bank_closed_form(alpha, beta, phi, theta)
    x[:, 10], x[:, 11], x[:, 12], x[:, 13], x[:, 14] = phi, theta, psi, alpha, beta
    x[:, 15] = lift * LBF
    x[:, 16] = drag * LBF
    x[:, 17] = thrust * LBF
    x[:, 18] = mass * SLUG
    x[:, 19] = x[:, 15] / (x[:, 18] * G0)
    surfaces = raw[:, CONTROL_WIDTH + 11:CONTROL_WIDTH + 15].copy()
    return q, p, acc, measured, x, surfaces, agl * FT < 0.2, raw[:, CONTROL_WIDTH + 15:CONTROL_WIDTH + 18] * FT


class JsbsimFleet:
    """JSBSim aircraft flown by their JSBSim autopilot; Python at the control rate (module docstring).

    Parameters
    ----------
    backend:
        :class:`LocalShard` or a :class:`cosim.flight.shards.ShardedBackend` (same interface).
    rotation, origin:
        :func:`~cosim.flight.aircraft.frame_constants` of the shared frame.
    dt_s:
        FDM step (s).
    drag_polars, thrust_maps:
        A :class:`~cosim.flight.performance.FleetDragPolar` (guidance's drag estimate) and a
        :class:`~cosim.flight.performance.FleetThrustMap` (the speed loop's throttle feedforward).
    """

    @staticmethod
    def supports(aircraft) -> bool:
        """True when every element is an :class:`Aircraft` whose model carries the JSBSim autopilot."""
        from cosim.flight.autopilot import JsbsimAutopilot

        return all(type(ac) is Aircraft and JsbsimAutopilot.available(ac.fdm) for ac in aircraft)

    def __init__(self, backend, rotation: np.ndarray, origin: np.ndarray, dt_s: float, drag_polars, thrust_maps,
                 mass_kg: np.ndarray):
        self.backend = backend
        self.n = backend.n
        self.rotation, self.origin, self.dt_s = rotation, origin, float(dt_s)
        self.drag, self.maps = drag_polars, thrust_maps
        self.mass_kg = np.asarray(mass_kg, dtype=float)

    def advance(self, steps: int) -> None:
        """Every aircraft flies ``steps`` FDM steps (its JSBSim autopilot inside)."""
        self.backend.advance(steps)

    def read(self, full: bool = True) -> FleetSample:
        """The fleet now; ``full``: with the recorded state (an output sample), else what the law and
        guidance need (a control tick)."""
        q, p, acc, meas, x, surfaces, ground, wind = convert(self.backend.raw(full), self.rotation, self.origin,
                                                             self.dt_s)
        sensed = np.empty((self.n, len(SENSED)))
        sensed[:, :3] = meas[:, :3]
        sensed[:, 3] = self.drag(meas[:, 3], meas[:, 4])
        return FleetSample(q, p, acc, sensed, self.mass_kg, x, surfaces, ground, wind)

    def command(self, targets: Targets) -> None:
        """Targets of the JSBSim autopilot: the normal force it regulates is the lift plus the thrust's
        normal component, and the throttle feedforward comes from the measured thrust map."""
        values = np.empty((self.n, len(TARGET_PROPERTIES)))
        values[:, 0] = targets.bank_rad
        values[:, 1] = targets.lift_n + targets.thrust_n * np.sin(targets.alpha_rad)
        values[:, 2] = targets.airspeed_rate_mps2
        values[:, 3] = self.maps.throttle_for(targets.thrust_n, targets.axial_airspeed_mps)
        values[:, 4] = targets.full_throttle
        self.backend.write_targets(values)

    def close(self) -> None:
        """Release the backend (its aircraft, or its worker processes)."""
        self.backend.close()


class PythonAutopilotFleet:
    """Aircraft with per-agent Python autopilots updated every FDM step (stand-ins, the reference).

    ``aircraft`` need ``state()`` (an object with the :class:`~cosim.flight.aircraft.AircraftState` fields
    the loop uses), ``command(aileron, elevator, rudder, throttle)`` and ``step()``; ``autopilots`` need
    ``update(state, bank_rad, lift_n, thrust_n) -> 4 commands``. The drag estimate is the state's drag.
    """

    def __init__(self, aircraft: list, autopilots: list, dt_s: float):
        if not aircraft or len(aircraft) != len(autopilots):
            raise InputError("autopilots", f"{len(autopilots)} for {len(aircraft)} aircraft", "one per aircraft")
        self.aircraft, self.autopilots = list(aircraft), list(autopilots)
        self.n, self.dt_s = len(aircraft), float(dt_s)
        trims = [getattr(ac, "trim", None) for ac in aircraft]
        self._surf = np.array([(t.aileron, t.elevator, t.rudder, t.throttle) if t is not None else (0.0,) * 4
                               for t in trims])
        self._targets = None
        self._prev = np.array([ac.state().velocity_ned_mps for ac in aircraft])

    def advance(self, steps: int) -> None:
        if steps > 0 and self._targets is None:
            raise RuntimeError("PythonAutopilotFleet.advance before command()")
        for _ in range(steps):
            states = [ac.state() for ac in self.aircraft]
            self._prev = np.array([s.velocity_ned_mps for s in states])
            bank, lift, thrust, full = self._targets
            for i, (ac, ap, st) in enumerate(zip(self.aircraft, self.autopilots, states, strict=True)):
                self._surf[i] = ap.update(st, bank[i], lift[i], thrust[i])
                if full[i]:
                    self._surf[i, 3] = 1.0
                ac.command(*self._surf[i])
                ac.step()

    def read(self, full: bool = True) -> FleetSample:
        states = [ac.state() for ac in self.aircraft]
        x = np.array([(*s.position_ned_m, *s.velocity_ned_mps, s.airspeed_mps, s.course_rad, s.flight_path_rad,
                       s.bank_rad, s.roll_rad, s.pitch_rad, s.heading_rad, s.alpha_rad, s.beta_rad, s.lift_n,
                       s.drag_n, s.thrust_n, s.mass_kg, s.load_factor) for s in states])
        sensed = x[:, [6, 13, 14, 16]].copy()  # airspeed, alpha, beta, drag
        acc = (x[:, 3:6] - self._prev) / self.dt_s
        ground = np.array([bool(s.on_ground) for s in states])
        return FleetSample(x[:, 0:3], x[:, 3:6], acc, sensed, x[:, 18].copy(), x, self._surf.copy(), ground)

    def command(self, targets: Targets) -> None:
        self._targets = (np.asarray(targets.bank_rad).tolist(), np.asarray(targets.lift_n).tolist(),
                         np.asarray(targets.thrust_n).tolist(), np.asarray(targets.full_throttle).tolist())

    def close(self) -> None:
        for ac in self.aircraft:
            ac.close()
