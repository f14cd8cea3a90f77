"""The aircraft's point-mass model: the delayed consensus loop flown on agents with the identified response.

Between the ideal reference (double integrators) and JSBSim sits a third model that carries what the
aircraft adds, and nothing else (issue #9):

* the **envelope** guidance enforces, first as guidance's step 0 in the level frame of the track
  (:func:`clip_level`), then as its steps 1-4 in the path frame of each agent's velocity (t along the track,
  e_chi across it to the right, e_up normal to t and up; :func:`cosim.control.guidance.path_axes`;
  :func:`clip_to_envelope`): the speed envelope (V_min - V) / tau_v <= a_t <= (V_max - V) / tau_v
  (guidance's own rule, tau_v = 2 s; V_max is the overspeed limit: the full-throttle top speed or
  ``flight.max_speed_mps``), then the along-track acceleration thrust and drag give on the path,
  [(T_min - D) / m, (T_max - D) / m] - g sin(gamma), where D carries the induced drag of the load factor the
  agent realises (the parabolic polar fitted to the trims, :func:`fit_drag_polar`: within 0.9 % of JSBSim's
  own pull-up trims of the Aerosonde at 1.2 and 1.4 g, where level-flight drag is 5-20 % short); in the
  normal plane the bank limit keeping the vertical part and the load-factor range, which couples turning and
  height keeping near the stall margin; and the realised along-track acceleration never exceeds full thrust's
  (:func:`thrust_range`): the identified along response has a lead (guidance and the autopilot overdrive the
  throttle against the motor's lag), and at full throttle there is nothing left to overdrive. Commanded three
  times beyond the box for 1.5 s at 20 m/s, JSBSim's Aerosonde realises 2.70 m/s^2 over the last 0.5 s; the
  lagged command alone made 2.91 and rose up to 0.35 m/s^2 above full thrust. Nor does the acceleration reach
  that ceiling at once: at full throttle the thrust rises as the propeller spins up (a time constant of 0.41 s
  from the trim at 20 m/s, 0.30 s at 30 m/s, measured in a JSBSim wind tunnel:
  :func:`cosim.flight.envelope.thrust_rise_s`), so the point masses approach it from their last step's
  acceleration no faster. Over that pulse they miss JSBSim's realised acceleration by 0.10 m/s^2 RMS (0.45 capped
  at full thrust alone; the last 0.5 s: 2.71 m/s^2; ``tests/test_pointmass_thrust.py``);
* the **lag** of guidance + autopilot + airframe, per path axis, as identified from the real JSBSim pipeline
  (:mod:`cosim.flight.identify`): x' = A x + B a_cmd(t - theta), a = C x; and where a surface reaches its stop
  in large manoeuvres (the aileron in a bank reversal), its **authority** (:mod:`cosim.flight.authority`),
  which slows a reversal past the limit to the rate the aircraft achieves, scheduled on airspeed; and the
  identified **couplings** between the axes (:func:`cosim.flight.identify.fit_couplings`: a throttle change
  moves the Aerosonde across track by a third of its along-track acceleration);
* the law's **sample-and-hold** at ``control.control_rate_hz``, and guidance's: it runs at the control tick
  and its path-frame command is held until the next, as the JSBSim run's inner loops hold guidance's bank,
  lift and thrust targets (the full-thrust ceiling is the current airspeed's at every step); the **lag
  compensation** of the own state
  (``flight.lag_compensation_s``, fed with the realised acceleration), and the **same network**: the very
  channel semantics, the same delay realisation (one delay process object) and the same seeded losses and
  fault timeline as the JSBSim run (a :class:`cosim.network.channel.Channel` built the same way and fed at the
  same broadcast instants).

In a steady wind (``[environment]``) the envelope is air-relative: the path frame is that of p - W(h) and the
speed limits are on airspeed, as in guidance; the law and the network see ``[sensors.gnss]`` fixes as in the
JSBSim run. Not modelled: turbulence, gusts, the inner loops' sensors (see :func:`fly_pointmass`).

It is integrated at 120 Hz or a little more (:func:`integration_rate_hz`: the FDM rate divided down, every
event of the loop on a step): the lag states exactly (zero-order hold of the command over a step, matrix
exponentials precomputed), the dead time as a whole number of steps, and the kinematics p' = a, q' = p with
the trapezoid rule. Vectorised over agents; a 120 s flight of 3 UAVs (14,400 steps of Python) took 3.9 s at
stop 24, on a machine twice as slow as the one where it took 2.5 s before guidance was held at the tick.
:class:`PointMassModel` says what is modelled; :func:`variants` gives the models that split the gap between
the ideal reference and JSBSim into the envelope's share, the lag's share and the rest.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np

from cosim.control.guidance import clip_level_box, flight_angles, path_axes
from cosim.flight.authority import LINEAR, SurfaceAuthority
from cosim.flight.units import G0
from cosim.results import Status, Trajectory

AXES = ("along", "cross", "vertical")
#: Guidance's speed-envelope time constant tau_v (s), as in cosim.control.guidance.GuidanceLimits.
SPEED_TIME_CONSTANT_S = 2.0
#: Flags recorded, named as JSBSim's so that the monitors read both alike.
FLAG_OF_AXIS = {"along": "sat_thrust", "cross": "sat_bank", "vertical": "sat_load"}


class FlownLimits(NamedTuple):
    """:meth:`PointMassEnvelope.limits` at the agents' airspeeds, each ``(n,)`` (m/s^2): the level along-track
    box and the flown vertical range (down, up)."""

    along_lo: np.ndarray
    along_hi: np.ndarray
    down: np.ndarray
    up: np.ndarray


@dataclass(frozen=True)
class PointMassEnvelope:
    """The acceleration box (path frame, m/s^2) and speed envelope (m/s) of the point-mass model.

    Attributes
    ----------
    speeds_mps, along_min_mps2, along_max_mps2 : tuple of float
        The along-track box at a grid of airspeeds (straight and level: ``-D / m`` and
        ``(T_max - D) / m`` from JSBSim trims, :func:`cosim.flight.envelope.along_track_range`), interpolated
        in between and held beyond the ends.
    cross_mps2 : float
        |cross-track| limit in level flight (the realised one of the identification: g tan(mu_max) less what
        the roll loop gives up); :func:`clip_to_envelope` limits the bank to atan(cross_mps2 / g).
    vertical_mps2 : tuple of float
        (down, up) realised limits of the identification.
    stall_speed_mps : float
        1-g stall speed: the up limit never exceeds ((V / (1.05 V_s1))^2 - 1) g (guidance's stall margin).
    min_speed_mps, max_speed_mps : float
        Guidance's speed floor and the overspeed limit (full-throttle top speed).
    max_load_factor : float
        The scenario's load-factor limit.
    induced_drag_m3ps4 : float
        b of the 1-g induced drag per unit mass, ``D_i / m = b / V^2`` (m^3/s^4): the parabolic polar
        ``D / m = a V^2 + b / V^2`` fitted to the trims' drag on the speed grid (:func:`fit_drag_polar`). A load
        factor n adds ``(n^2 - 1) b / V^2`` of drag (:meth:`limits`): guidance asks thrust against the drag it
        measures, which includes the turn's. 0: no induced drag (the box is that of level flight).
    thrust_rise_s : tuple of float
        On the speed grid, the time constant (s) of the thrust's rise from the trim to full throttle
        (:func:`cosim.flight.envelope.thrust_rise_s`, a JSBSim wind tunnel): the realised along-track acceleration
        approaches the full-thrust one no faster (:func:`fly_pointmass`). Empty: no such limit.
    """

    speeds_mps: tuple[float, ...]
    along_min_mps2: tuple[float, ...]
    along_max_mps2: tuple[float, ...]
    cross_mps2: float
    vertical_mps2: tuple[float, float]
    stall_speed_mps: float
    min_speed_mps: float
    max_speed_mps: float
    max_load_factor: float
    induced_drag_m3ps4: float = 0.0
    thrust_rise_s: tuple[float, ...] = ()

    @classmethod
    def from_identification(cls, response, scenario, points: int = 12) -> PointMassEnvelope:
        """From :class:`cosim.flight.identify.AircraftResponse` and the scenario's aircraft (trims on a grid
        of ``points`` airspeeds between the speed floor and the top speed)."""
        from cosim.coordinator import MIN_SPEED_STALL_FACTOR, PROJECT_ROOT
        from cosim.flight.envelope import along_track_range, thrust_rise_s

        env = response.envelope
        alt = response.altitude_m
        lo_v, hi_v = float(env.min_speed_mps), float(env.max_speed_mps)
        speeds = np.linspace(lo_v, hi_v - 0.1, points)
        boxes = [along_track_range(scenario.agents.aircraft, PROJECT_ROOT, alt, float(v)) for v in speeds]
        realised = env.realised_mps2
        cross = min(abs(realised["cross"][0]), abs(realised["cross"][1]), env.cross_mps2)
        vertical = (max(realised["vertical"][0], env.vertical_mps2[0]), min(realised["vertical"][1],
                                                                           env.vertical_mps2[1]))
        fl = scenario.flight
        along_min = np.array([b[0] for b in boxes])
        _, induced, _ = fit_drag_polar(speeds, -along_min)
        rise = tuple(thrust_rise_s(scenario.agents.aircraft, PROJECT_ROOT, alt, float(v)) for v in speeds)
        return cls(tuple(speeds.tolist()), tuple(along_min.tolist()), tuple(b[1] for b in boxes), float(cross),
                   (float(vertical[0]), float(vertical[1])), lo_v / MIN_SPEED_STALL_FACTOR, lo_v, hi_v,
                   float(fl.max_load_factor), float(induced), rise)

    def thrust_rise(self, speed: np.ndarray) -> np.ndarray | None:
        """``(n,)`` time constant (s) of the thrust's rise at the airspeeds ``speed``, or None (no limit)."""
        return np.interp(speed, self.speeds_mps, self.thrust_rise_s) if self.thrust_rise_s else None

    def along(self, speed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(min, max) along-track acceleration at the airspeeds ``speed`` ``(n,)``."""
        return (np.interp(speed, self.speeds_mps, self.along_min_mps2),
                np.interp(speed, self.speeds_mps, self.along_max_mps2))

    def load_ceiling(self, speed: np.ndarray) -> np.ndarray:
        """n_max(V): the scenario's load-factor limit, lowered by guidance's stall margin (V / (1.05 V_s1))^2."""
        from cosim.coordinator import LOAD_STALL_FACTOR

        return np.minimum(self.max_load_factor, (speed / (LOAD_STALL_FACTOR * self.stall_speed_mps)) ** 2)

    def vertical(self, speed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(down, up) at ``speed``: the realised box, the up side capped by the stall margin -- what a sustained
        demand gets (the region of attraction's box, :func:`cosim.stability.region.envelope_box`)."""
        up = np.minimum(self.vertical_mps2[1], np.maximum((self.load_ceiling(speed) - 1.0) * G0, 0.0))
        return np.full_like(speed, self.vertical_mps2[0]), up

    def limits(self, speed: np.ndarray, load_factor: np.ndarray | None = None) -> FlownLimits:
        """The limits the point masses fly at ``speed`` ``(n,)`` and, if given, the load factor ``(n,)`` they
        realise (the along-track box less the extra induced drag ``(n^2 - 1) b / V^2``), evaluated once for
        :func:`clip_level` and :func:`clip_to_envelope`."""
        along_lo, along_hi = self.along(speed)
        if load_factor is not None and self.induced_drag_m3ps4 > 0:
            extra = (load_factor * load_factor - 1.0) * (self.induced_drag_m3ps4 / (speed * speed))
            along_lo, along_hi = along_lo - extra, along_hi - extra
        down, up = self.flown_vertical(speed)
        return FlownLimits(along_lo, along_hi, down, up)

    def flown_vertical(self, speed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(down, up) the point masses fly at ``speed``: the realised down side, and up to guidance's own
        ceiling at the current airspeed, ``(n_max(V) - 1) g`` with the stall margin.

        The identification's realised up limit (2.06 of 3.75 m/s^2 at 20 m/s) is that ceiling after the speed a
        1.5 s pull-up loses, which the point mass loses itself; in flight JSBSim's Aerosonde realises 96 % of
        the ceiling whenever guidance holds it there (paper.toml: 1.11 g at 17-20 m/s, 1.48 g at 20-24 m/s),
        well above the 1.21 g of the realised limit, which made the point masses sink in turns at 30 m/s
        that JSBSim's held level (RMS ratio to JSBSim over 23 flights 0.39 -> 0.35)."""
        return (np.full_like(speed, self.vertical_mps2[0]),
                np.maximum((self.load_ceiling(speed) - 1.0) * G0, 0.0))


def fit_drag_polar(speeds_mps: np.ndarray, drag_per_mass_mps2: np.ndarray) -> tuple[float, float, float]:
    """The parabolic polar of level flight at one density, ``D / m = a V^2 + b / V^2``, fitted by least squares
    to drags per unit mass ``(k,)`` (m/s^2) at airspeeds ``(k,)`` (m/s): ``(a, b, worst relative residual)``.
    ``b / V^2`` is the induced drag at 1 g (lift = weight: C_L^2 and so C_Di scale as 1 / V^4)."""
    v = np.asarray(speeds_mps, dtype=float)
    d = np.asarray(drag_per_mass_mps2, dtype=float)
    basis = np.stack([v * v, 1.0 / (v * v)], axis=1)
    (a, b), *_ = np.linalg.lstsq(basis, d, rcond=None)
    return float(a), float(max(b, 0.0)), float(np.max(np.abs(basis @ np.array([a, b]) - d) / np.abs(d)))


@dataclass(frozen=True)
class PointMassModel:
    """What the point-mass agents carry: per-axis lags (``None``: the command is realised at once), an
    envelope (``None``: no limit) and, per axis, the surface authority that limits a lag in large manoeuvres
    (:mod:`cosim.flight.authority`; ``None`` or a missing axis: linear); ``label`` names the variant."""

    lags: dict[str, Any] | None
    envelope: PointMassEnvelope | None
    label: str = "point mass"
    authority: dict[str, SurfaceAuthority] | None = None
    couplings: tuple[Coupling, ...] = ()

    @classmethod
    def from_identification(cls, response, scenario, lag: bool = True, envelope: bool = True) -> PointMassModel:
        """From a :class:`cosim.flight.identify.AircraftResponse` (and the scenario, for the trims of the
        along-track box)."""
        lags = aircraft_lags(response) if lag else None
        env = PointMassEnvelope.from_identification(response, scenario) if envelope else None
        authority = {axis: resp.surface_authority for axis, resp in response.axes.items()
                     if resp.surface_authority is not None} if lag else {}
        couplings = coupling_lags(response) if lag else ()
        parts = [p for p, on in (("envelope", envelope), ("lag", lag), ("surface authority", bool(authority)),
                                 ("couplings", bool(couplings))) if on]
        return cls(lags, env, "point mass with " + (", ".join(parts) if parts else "nothing"), authority or None,
                   couplings)


def aircraft_lags(response) -> dict[str, Any]:
    """Per path axis, the identified response as a :class:`cosim.stability.loop.AxisLag` (for the point-mass
    model and the aircraft's loop in the certificates)."""
    from cosim.stability.loop import AxisLag

    lags = {}
    for axis in AXES:
        resp = response.axes[axis]
        a, b, c = resp.state_space()
        lags[axis] = AxisLag(a, np.ravel(b), np.ravel(c), resp.dead_time_s, resp.describe())
    return lags


def coupling_lags(response) -> tuple[Coupling, ...]:
    """The identification's kept couplings between the axes (:func:`cosim.flight.identify.fit_couplings`)."""
    from cosim.stability.loop import AxisLag

    return tuple(Coupling(source, target, AxisLag(a, np.ravel(b), np.ravel(c), theta, f"{source}->{target}"))
                 for (source, target), (a, b, c, theta) in sorted(response.coupling_lags().items()))


def variants(model: PointMassModel) -> dict[str, PointMassModel]:
    """The models of the gap decomposition: envelope only, and the full one."""
    return {"envelope": replace(model, lags=None, label="point mass with the envelope only"), "full": model}


# ----- integration ----------------------------------------------------------------------------------------------


class _Lags:
    """The per-axis lag states of every agent, stepped exactly with the command held over a step.

    An axis with a surface authority (:class:`cosim.flight.authority.SurfaceAuthority`) is stepped in one of
    two modes per agent, chosen at each step's start: the identified response, or its last state driven at
    the surface's limit (:class:`cosim.flight.authority.LimitedStep`). A coupling (:class:`Coupling`) adds the
    response of one axis's command to another axis's realised acceleration.
    """

    def __init__(self, lags: dict[str, Any] | None, n: int, dt: float,
                 authority: dict[str, SurfaceAuthority] | None = None, couplings: tuple = ()):
        self.n = n
        self.own = [False] * 3
        self.blocks = []
        for k, axis in enumerate(AXES):
            lag = None if lags is None else lags[axis]
            if lag is None:
                continue
            limit = None if authority is None else authority.get(axis)
            self.blocks.append(self._block(lag, k, k, (limit or LINEAR).stepper(lag.a, lag.b, dt), n, dt))
            self.own[k] = True
        if lags is not None:
            for cp in couplings:
                lag = cp.lag
                self.blocks.append(self._block(lag, AXES.index(cp.source), AXES.index(cp.target),
                                               LINEAR.stepper(lag.a, lag.b, dt), n, dt))
        self.depth = 1 + max((b["delay"] for b in self.blocks), default=0)
        # commanded path-frame accelerations: a ring buffer, the newest at ``head``, the one d steps old at
        # (head + d) % depth (a roll of the whole queue every step cost a fifth of the flight)
        self.queue = np.zeros((self.depth, n, 3))
        self.head = 0

    @staticmethod
    def _block(lag, source: int, target: int, step, n: int, dt: float) -> dict:
        return {"src": source, "dst": target, "step": step, "c": lag.c, "x": np.zeros((n, lag.order)),
                "delay": round(lag.dead_time_s / dt)}

    def realised(self) -> np.ndarray:
        """``(n, 3)`` realised path-frame accelerations now."""
        out = self.queue[self.head].copy()
        for k in range(3):
            if self.own[k]:
                out[:, k] = 0.0
        for b in self.blocks:
            out[:, b["dst"]] += b["x"] @ b["c"]
        return out

    def step(self, command: np.ndarray, speed_mps: np.ndarray) -> None:
        """Advance one step with ``command`` ``(n, 3)`` held over it, at the airspeeds ``speed_mps`` ``(n,)`` (which
        schedule the surface authorities)."""
        self.head = (self.head - 1) % self.depth
        self.queue[self.head] = command
        for b in self.blocks:
            u = self.queue[(self.head + b["delay"]) % self.depth, :, b["src"]]
            b["x"] = b["step"](b["x"], u, speed_mps)


@dataclass(frozen=True)
class Coupling:
    """The response of the realised acceleration on ``target`` to the command on ``source`` (path axes), an
    :class:`cosim.stability.loop.AxisLag` ``lag`` (its output is added to the target axis's own response)."""

    source: str
    target: str
    lag: Any


def _path_frame(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Speed ``(n,)`` and the unit vectors t, e_chi, e_up ``(n, 3)`` (NED) of the velocities ``p``."""
    speed, chi, gam = flight_angles(p)
    t_hat, e_chi, e_gamma = path_axes(chi, gam)
    return speed, t_hat, e_chi, e_gamma  # e_gamma points up (normal to t, in the vertical plane)


def clip_to_envelope(a_path: np.ndarray, speed: np.ndarray, sin_gamma: np.ndarray, env: PointMassEnvelope | None,
                     thrust_stop: np.ndarray | None = None, limits: FlownLimits | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
    """The path-frame command ``a_path`` ``(n, 3)`` (along, cross, up; m/s^2) limited as guidance's steps 1-4
    limit it (:mod:`cosim.control.guidance`), and the ``(n, 4)`` flags (along, cross, vertical, speed).

    Parameters
    ----------
    a_path : ndarray
        ``(n, 3)`` command after guidance's step 0 (:func:`clip_level`).
    speed, sin_gamma : ndarray
        ``(n,)`` airspeed (m/s) and sine of the air-relative flight path angle.
    env : PointMassEnvelope or None
        None: no limit.
    thrust_stop : ndarray, optional
        ``(n,)`` sign of step 0's along-heading clip (:func:`clip_level`): +1 the law asked for more than
        full thrust gives, -1 for more braking than drag gives; guidance then sets full or no thrust.
    limits : FlownLimits, optional
        ``env.limits(speed)`` if already evaluated.

    Notes
    -----
    Along the path, the speed envelope ``(V_min - V) / tau_v <= a_t <= (V_max - V) / tau_v`` comes first;
    then thrust: guidance asks ``T = m (a_t + g sin gamma) + D``, so a thrust at a limit realises
    ``(T_lim - D) / m - g sin gamma``, the level box shifted by gravity's share along the path (a descent
    gains speed with the throttle closed). In the normal plane the required force per unit mass is
    ``(a_cross, a_up + g cos gamma)``; its bank is limited to ``atan(cross limit / g)`` keeping the vertical
    part, then its size to the load-factor range (``n_max(V)`` with the stall margin), which scales both
    parts. So a UAV at the speed floor cannot turn at full bank and hold its height: JSBSim's Aerosonde at
    18 m/s, with a 1.13 load ceiling, sinks 11 m in a 32 deg turn (paper.toml, UAV 1, 5-11 s). Clipped axis
    by axis, the point masses held their height there and turned at full rate; and without gravity's share
    along the path, a point mass sinking at the speed floor never regained speed.
    """
    flags = np.zeros((a_path.shape[0], 4), dtype=bool)
    if env is None:
        return a_path, flags
    lim = env.limits(speed) if limits is None else limits
    out = np.empty_like(a_path)
    sin_g = np.asarray(sin_gamma, dtype=float)
    cos_g = np.sqrt(np.maximum(1.0 - sin_g * sin_g, 0.0))
    out[:, 0], flags[:, 3] = _along(a_path[:, 0], speed, sin_g, env, lim, thrust_stop)
    out[:, 1], out[:, 2], flags[:, 1], flags[:, 2] = _normal(a_path[:, 1], a_path[:, 2], cos_g, env, lim)
    flags[:, 0] = out[:, 0] != a_path[:, 0]
    return out, flags


def _along(a_t: np.ndarray, speed: np.ndarray, sin_g: np.ndarray, env: PointMassEnvelope, lim: FlownLimits,
           thrust_stop: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Along-track: the speed envelope, then the thrust range less gravity's share; returns ``(n,)`` the
    acceleration and the speed-envelope flag."""
    floor = (env.min_speed_mps - speed) / SPEED_TIME_CONSTANT_S
    ceiling = (env.max_speed_mps - speed) / SPEED_TIME_CONSTANT_S
    sat_speed = (a_t < floor) | (a_t > ceiling)
    lo, hi = thrust_range(lim, sin_g)
    along = np.minimum(np.maximum(np.minimum(np.maximum(a_t, floor), ceiling), lo), hi)
    if thrust_stop is not None:  # step 0 clipped the law's demand: full thrust or none, unless the speed overrides
        along = np.where((thrust_stop > 0) & ~sat_speed, hi, np.where((thrust_stop < 0) & ~sat_speed, lo, along))
    return along, sat_speed


def thrust_range(lim: FlownLimits, sin_g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(n,)`` (low, high) along-path acceleration (m/s^2) of the thrust range ``lim`` flown on paths of sines
    ``sin_g``: no thrust and full thrust, less gravity's share ``g sin gamma``."""
    return lim.along_lo - G0 * sin_g, np.maximum(lim.along_hi, lim.along_lo) - G0 * sin_g


def _normal(a_cross: np.ndarray, a_up: np.ndarray, cos_g: np.ndarray, env: PointMassEnvelope, lim: FlownLimits
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The normal plane: the bank limit keeping the vertical part, then the load-factor range; returns ``(n,)``
    cross and up accelerations and the bank and load flags."""
    f_lo, f_hi = G0 + lim.down, G0 + lim.up  # the normal force's range per unit mass, n_min g and n_max(V) g
    required = a_up + G0 * cos_g  # the normal force's vertical part per unit mass
    low = required < f_lo
    vertical = np.maximum(required, f_lo)  # floored first: the bank must not flip in a push-over
    bank_max = np.arctan(env.cross_mps2 / G0)
    bank = np.arctan2(a_cross, vertical)
    sat_bank = np.abs(bank) > bank_max
    bank = np.minimum(np.maximum(bank, -bank_max), bank_max)
    force = np.where(sat_bank, vertical / np.cos(bank), np.hypot(a_cross, vertical))
    kept = np.minimum(np.maximum(force, f_lo), f_hi)
    return kept * np.sin(bank), kept * np.cos(bank) - G0 * cos_g, sat_bank, low | (kept != force)


def clip_level(u: np.ndarray, track: np.ndarray, speed: np.ndarray, env: PointMassEnvelope | None,
               limits: FlownLimits | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Guidance's step 0: the NED command ``u`` ``(n, 3)`` clipped to the box in the level frame of the track.

    The horizontal part along the heading of ``track`` (the ground velocity ``(n, 3)``) is held within the
    along-track box at the airspeed ``speed``, the horizontal part across it within the cross-track limit, the
    vertical part within the vertical box (:mod:`cosim.control.guidance`, step 0). Clipped in the path frame
    only, a braking demand far beyond drag projects onto the path normal of a descending agent and steepens
    the dive: ring5_vee's point masses fell from 300 m to 25 m while JSBSim's held 275 m and converged.
    Returns the clipped command, the ``(n, 3)`` flags (along, cross, vertical) and the ``(n,)`` sign of the
    along-heading clip (+1 above the box, -1 below it: the ``thrust_stop`` of :func:`clip_to_envelope`).
    ``limits``: ``env.limits(speed)`` if already evaluated.
    """
    if env is None:
        return u, np.zeros(u.shape, dtype=bool), np.zeros(u.shape[0])
    lim = env.limits(speed) if limits is None else limits
    out, along_excess, sat_cross, sat_up = clip_level_box(u, track, lim.along_lo, lim.along_hi, env.cross_mps2,
                                                          lim.down, lim.up)
    flags = np.empty(u.shape, dtype=bool)
    flags[:, 0], flags[:, 1], flags[:, 2] = along_excess != 0, sat_cross, sat_up
    return out, flags, np.sign(along_excess)


#: The point masses are integrated at no less than this rate (Hz): their lags are exact at any step (matrix
#: exponentials), and over the 23 cached flights of the shipped scenarios 120 Hz instead of 480 Hz moved the
#: RMS distance to JSBSim by at most 0.03 of the reference's (mean ratio 0.303 -> 0.295) and the convergence
#: times by at most 0.25 s, for 3.3x less CPU (2.5 s instead of 8.3 s for 120 s of 3 UAVs).
MIN_INTEGRATION_RATE_HZ = 120.0


def integration_rate_hz(scenario) -> float:
    """The point masses' step rate (Hz): the FDM rate divided by the largest whole k that keeps it at least
    :data:`MIN_INTEGRATION_RATE_HZ` and puts every event of the loop on a step, as in the JSBSim run
    (control, broadcast and output ticks, GNSS fixes and their latency); the FDM rate itself otherwise."""
    fdm = float(scenario.flight.fdm_rate_hz)
    periods = [1.0 / scenario.control.control_rate_hz, 1.0 / scenario.network.broadcast_rate_hz,
               1.0 / scenario.integration.output_rate_hz]
    gnss = scenario.sensors.gnss
    if gnss is not None:
        periods += [1.0 / gnss.rate_hz] + ([gnss.latency_s] if gnss.latency_s > 0 else [])

    def on_steps(rate: float) -> bool:
        return all(abs(x * rate - round(x * rate)) < 1e-9 for x in periods)

    if not on_steps(fdm):  # events between FDM steps: the point masses snap them as JSBSim does
        return fdm
    for k in range(int(fdm // MIN_INTEGRATION_RATE_HZ), 1, -1):
        if on_steps(fdm / k):
            return fdm / k
    return fdm


def fly_pointmass(scenario, model: PointMassModel, q_init: np.ndarray, p_init: np.ndarray, delay,
                  timeline=None, name: str = "pointmass", air: bool = True,
                  disturbance_mps2: np.ndarray | None = None, law=None) -> tuple[Trajectory, Status]:
    """Fly the scenario's loop on point-mass agents from ``(q_init, p_init)`` (``(n, 3)`` each, m and m/s).

    Parameters
    ----------
    scenario : Scenario
    model : PointMassModel
    q_init, p_init : ndarray
        The JSBSim run's trimmed initial state.
    delay : DelayProcess
        The JSBSim run's delay realisation (the same object).
    timeline : FaultTimeline, optional
        The network's fault timeline (built from the scenario when None).
    name : str
        The model's name in the monitors' events (``reference`` for the ideal model: no speed envelope).
    air : bool
        Fly the scenario's steady wind (``[environment]``: the envelope and the path frame are those of the
        air-relative velocity p - W(h), the speed limits on airspeed) and its GNSS (``[sensors.gnss]``: the law
        and the network see the same fixes, drawn in the same order, as in the JSBSim run). Turbulence, gusts
        and the inner loops' sensors are not modelled. False: still air and the truth (the ideal reference).
        The command is first clipped to the box in the level frame of the ground track (:func:`clip_level`,
        guidance's step 0), then in the air-relative path frame: clipped only across the heading, a large
        braking demand in a 14 deg crab becomes a full cross-track acceleration (paper_wind in steady wind:
        the point masses settled below 3 m at 88 s clipped in the air frame alone, at 61 s so; JSBSim at 45 s),
        and clipped only in the path frame it steepens a descent (:func:`clip_level`).
    disturbance_mps2 : ndarray, optional
        ``(steps + 1, n, 3)`` path-frame accelerations (along, cross, up; m/s^2) added to the realised ones at
        each integration step (:func:`integration_rate_hz`), for studies of what the model does not carry
        (``benchmarks/turbulence_disturbance_study.py``); None: none.
    law : optional
        The control law (``control(t, q, p, q_nb, p_nb, send_time, ...)`` as
        :class:`cosim.control.formation.FormationLaw`); None: the scenario's formation law. The identification's
        open-loop excitations (:class:`cosim.flight.excitation.ExcitationLaw`) fly the point masses as they fly
        JSBSim.

    Returns
    -------
    Trajectory
        On the output grid; channels ``airspeed_mps``, ``bank_rad`` (the wind-axis bank the realised
        acceleration implies, atan2(a_cross, g + a_up)), ``sat_bank``, ``sat_load``, ``sat_thrust``, ``sat_speed``.
    Status
        ``completed``, or ``diverged`` (non-finite state, a monitor's stop event), ``failed``, ``interrupted``.
    """
    from cosim.control.formation import FormationLaw
    from cosim.coordinator import _Navigation, _output_index, _ticks
    from cosim.flight.environment import MeanWind
    from cosim.monitors import Guard
    from cosim.network.channel import Channel
    from cosim.network.faults import FaultTimeline

    sc = scenario
    n = sc.agents.count
    fdm = integration_rate_hz(sc)
    dt = 1.0 / fdm
    steps = round(sc.duration_s * fdm)
    t_out = sc.integration.output_times(sc.duration_s)
    out_index = _output_index(t_out, fdm, steps)
    timeline = timeline if timeline is not None else FaultTimeline.from_scenario(sc)
    channel = Channel.from_scenario(sc, sc.build_topology().adjacency, delay, timeline=timeline)
    law = FormationLaw.from_scenario(sc) if law is None else law
    bcast = _ticks(sc.network.broadcast_rate_hz, fdm, steps).tolist()
    ctrl = _ticks(sc.control.control_rate_hz, fdm, steps).tolist()
    lead = float(sc.flight.lag_compensation_s)
    # the point masses have no flight model to check ground, floor and stall: the guard does (the reference too)
    stall = model.envelope.stall_speed_mps if (name != "reference" and model.envelope is not None) else None
    guard = Guard(sc, t_out, name, stall_speed_mps=stall)

    rec = _Recording(t_out, n)
    q = np.asarray(q_init, dtype=float).copy()
    p = np.asarray(p_init, dtype=float).copy()
    # at rest: trimmed straight flight realises no acceleration
    lags = _Lags(model.lags, n, dt, model.authority, model.couplings)
    realised = _Realised(lags, n, dt, disturbance_mps2)
    u = np.zeros((n, 3))
    status = Status("completed", time_s=float(sc.duration_s))
    wind = MeanWind(sc.environment) if air else None
    wind = None if wind is None or wind.still else wind
    nav = _Navigation(sc, q, p, fdm, steps) if air else None
    # guidance runs at the control tick and the inner loops hold its targets (bank, lift, thrust) until the next,
    # as in the JSBSim run: the path-frame command is held. The ideal reference holds the law's NED command.
    hold = model.envelope is not None

    k = 0
    a_next = realised(0)  # at rest
    try:
        for k in range(steps + 1):
            t = k * dt
            speed, t_hat, e_chi, e_up = _path_frame(p if wind is None else p - wind(-q[:, 2]))
            a_path = a_next  # the lags have not moved since the last step computed them
            acc = _ned(a_path, t_hat, e_chi, e_up)
            qm, pm = (q, p) if nav is None else nav.measure(k, t, q, p, bcast[k] or ctrl[k])  # what the law sees
            if bcast[k]:
                channel.broadcast(t, qm, pm)
            if ctrl[k]:
                view = channel.receive(t)
                _, p_ref, u_ref = sc.reference_state(t)
                qh, ph = (qm + lead * (pm - p_ref), pm + lead * (acc - u_ref)) if lead > 0 else (qm, pm)
                u = law.control(t, qh, ph, view.q, view.p, view.send_time, getattr(view, "active", None),
                                getattr(view, "adjacency", None))
            if ctrl[k] or not hold:  # step 0 is a control tick
                cmd, flags, limits = guidance_command(u, p, (speed, t_hat, e_chi, e_up), a_path, model.envelope)
            else:  # the command is held; the full-thrust ceiling of the realised acceleration is the current one
                limits = flown_limits(model.envelope, speed, a_path, t_hat)
            j = out_index[k]
            if j >= 0:
                rec.sample(j, q, p, u, speed, a_path, flags)
                stopped = _judge(guard, j, t, q, p, speed, name)
                if stopped is not None:
                    status = stopped
                    break
            if k == steps:
                break
            lags.step(cmd, speed)
            # trapezoid rule for p' = a with the realised acceleration after the step, in the current path frame
            a_next = realised(k + 1, None if limits is None else thrust_range(limits, -t_hat[:, 2])[1],
                              None if model.envelope is None else model.envelope.thrust_rise(speed))
            acc_next = _ned(a_next, t_hat, e_chi, e_up)
            q = q + dt * p + 0.5 * dt * dt * acc
            p = p + 0.5 * dt * (acc + acc_next)
    except KeyboardInterrupt:
        status = Status("interrupted", reason="interrupted by the user", time_s=float(k * dt),
                        advice="the data up to the interruption are kept")
    return rec.trajectory(), status


def _judge(guard, j: int, t: float, q: np.ndarray, p: np.ndarray, speed: np.ndarray, name: str) -> Status | None:
    """The status that stops the flight at output sample ``j`` (a non-finite state, a guard's stop event), or
    None."""
    from cosim.monitors import first_non_finite
    from cosim.outcomes import Event

    i = first_non_finite(q, p)
    if i is not None:
        reason = f"non-finite state of UAV {i + 1}"
        return Status("diverged", reason, t, i, event=Event("non_finite", name, t, "safety", (i,), reason))
    stop = guard.check(j, q, p, speed)
    if stop is None:
        return None
    return Status("diverged", stop.message, t, stop.agents[0] if stop.agents else None, event=stop)


class _Realised:
    """The point masses' realised path-frame accelerations at each integration step: the lags', along the path
    at most full thrust and approaching it from the last step's no faster than the thrust rises (the module
    docstring: the along response's lead has no throttle left there), and a study's disturbance."""

    def __init__(self, lags: _Lags, n: int, dt: float, disturbance_mps2: np.ndarray | None):
        self.lags, self.dt, self.disturbance = lags, dt, disturbance_mps2
        self.last_along = np.zeros(n)  # the realised along-track acceleration of the last step (at rest)

    def __call__(self, k: int, full_thrust: np.ndarray | None = None, rise_s: np.ndarray | None = None
                 ) -> np.ndarray:
        """``(n, 3)`` at step ``k``; ``full_thrust`` ``(n,)`` the ceiling along the path (m/s^2), ``rise_s``
        ``(n,)`` the thrust's rise time constant (s); None: no ceiling, no rise."""
        a = self.lags.realised()
        if full_thrust is not None:
            ceiling = full_thrust
            if rise_s is not None:
                last = self.last_along
                ceiling = np.minimum(full_thrust, np.maximum(last, last + (full_thrust - last) * (
                    -np.expm1(-self.dt / rise_s))))
            a[:, 0] = np.minimum(a[:, 0], ceiling)
            self.last_along = a[:, 0].copy()
        return a if self.disturbance is None else a + self.disturbance[k]


def flown_limits(envelope: PointMassEnvelope | None, speed: np.ndarray, a_path: np.ndarray, t_hat: np.ndarray
                 ) -> FlownLimits | None:
    """The limits flown at ``speed`` ``(n,)`` with the load factor of the realised path accelerations ``a_path``
    ``(n, 3)`` (:meth:`PointMassEnvelope.limits`); None without an envelope."""
    return None if envelope is None else envelope.limits(speed, _load_factor(a_path, t_hat))


def guidance_command(u: np.ndarray, p: np.ndarray, frame: tuple, a_path: np.ndarray,
                     envelope: PointMassEnvelope | None) -> tuple[np.ndarray, np.ndarray, FlownLimits | None]:
    """Guidance's limits on the law's NED command ``u`` ``(n, 3)``: step 0 (the level box along the ground track
    of ``p``), then steps 1-4 in the air-relative path frame ``frame`` = (airspeed, t, e_chi, e_up). The thrust
    guidance asks is against the drag of the lift the agent realises now (``a_path``, path frame). Returns the
    path-frame command ``(n, 3)``, the ``(n, 4)`` flags (along, cross, vertical, speed) and the limits flown
    (None without an envelope)."""
    speed, t_hat, e_chi, e_up = frame
    lim = flown_limits(envelope, speed, a_path, t_hat)
    boxed, level_flags, stop = clip_level(u, p, speed, envelope, lim)
    cmd, flags = clip_to_envelope(_path(boxed, t_hat, e_chi, e_up), speed, -t_hat[:, 2], envelope, stop, lim)
    flags[:, :3] |= level_flags
    return cmd, flags, lim


class _Recording:
    """The point masses' output: states, command and channels on the output grid ``t_out`` ``(T,)``."""

    CHANNELS = ("airspeed_mps", "bank_rad", "sat_bank", "sat_load", "sat_thrust", "sat_speed")

    def __init__(self, t_out: np.ndarray, n: int):
        self.t = t_out
        shape = (len(t_out), n)
        self.q, self.p, self.u = (np.full((*shape, 3), np.nan) for _ in range(3))
        self.channels = {name: np.full(shape, np.nan) for name in self.CHANNELS}

    def sample(self, j: int, q, p, u, speed, a_path, flags) -> None:
        """Output sample ``j``: the states, the law's command, the airspeed, the bank the realised acceleration
        implies (atan2(a_cross, g + a_up)) and the flags (along, cross, vertical, speed)."""
        self.q[j], self.p[j], self.u[j] = q, p, u
        ch = self.channels
        ch["airspeed_mps"][j] = speed
        ch["bank_rad"][j] = np.arctan2(a_path[:, 1], G0 + a_path[:, 2])
        for c, name in enumerate(("sat_thrust", "sat_bank", "sat_load", "sat_speed")):
            ch[name][j] = flags[:, c]

    def trajectory(self) -> Trajectory:
        return Trajectory(self.t, self.q, self.p, self.u, self.channels)


def _load_factor(a_path: np.ndarray, t_hat: np.ndarray) -> np.ndarray:
    """``(n,)`` load factor of the realised path accelerations ``(n, 3)`` (along, cross, up): the normal force
    per unit mass, ``|(a_cross, a_up + g cos gamma)|``, over g (sin gamma = -t_hat_down)."""
    cos_g = np.sqrt(np.maximum(1.0 - t_hat[:, 2] * t_hat[:, 2], 0.0))
    return np.hypot(a_path[:, 1], a_path[:, 2] + G0 * cos_g) / G0


def _path(u: np.ndarray, t_hat: np.ndarray, e_chi: np.ndarray, e_up: np.ndarray) -> np.ndarray:
    """NED accelerations ``(n, 3)`` to the path frame (along, cross, up) of the unit vectors given."""
    out = np.empty((u.shape[0], 3))
    for c, axis in enumerate((t_hat, e_chi, e_up)):
        out[:, c] = np.einsum("ij,ij->i", u, axis)
    return out


def _ned(a_path: np.ndarray, t_hat: np.ndarray, e_chi: np.ndarray, e_up: np.ndarray) -> np.ndarray:
    """Path-frame accelerations ``(n, 3)`` (along, cross, up) to NED."""
    return a_path[:, :1] * t_hat + a_path[:, 1:2] * e_chi + a_path[:, 2:3] * e_up


def model_for(scenario) -> PointMassModel:
    """The scenario's point-mass model from the identification of its aircraft at its reference condition."""
    from cosim.flight.identify import identify_for_scenario

    return PointMassModel.from_identification(identify_for_scenario(scenario), scenario)


#: the ideal model of a scenario with a fault timeline (no lag, no envelope)
IDEAL = PointMassModel(None, None, "ideal double integrators with the law sampled at the control rate")


def reference_with_faults(scenario, q_init: np.ndarray | None = None, p_init: np.ndarray | None = None,
                          delay=None):
    """The ideal reference of a scenario with a ``[[faults]]`` timeline, as a :class:`cosim.results.RunResult`.

    The delay-differential solver (:mod:`cosim.reference.simulator`) integrates one fixed graph with an ideal
    network; a fault timeline (lost UAVs, outages, bursts, switches) changes the graph the law uses in time. So
    the reference is flown here instead: double integrators (no lag, no envelope) behind the very channel and
    timeline the JSBSim and point-mass runs use, with the law held at the control rate.
    """
    from cosim.network.delay import make_delay
    from cosim.network.faults import FaultTimeline
    from cosim.results import RunResult

    timeline = FaultTimeline.from_scenario(scenario)
    if q_init is None:
        q_init, p_init = scenario.initial_state()
    if delay is None:
        delay = make_delay(scenario.delay, timeline.union_links, scenario.rng("delay"))
    traj, status = fly_pointmass(scenario, IDEAL, q_init, p_init, delay, timeline, name="reference", air=False)
    traj = Trajectory(traj.t, traj.q, traj.p, traj.u)  # the ideal model has no flight channels
    return RunResult(scenario=scenario, reference=traj, delays_s=np.asarray(delay.tau(traj.t)), status=status,
                     model_status={"reference": status})
