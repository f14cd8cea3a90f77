"""The air a fleet flies through: steady wind with shear, MIL-F-8785C turbulence and 1-cosine gusts, per aircraft.

Everything is JSBSim's own atmosphere model (``FGWinds``), set up once per aircraft before it flies and then
run inside ``FGFDMExec.run()`` every FDM step; Python never touches the air in flight:

* **steady wind** ``environment.wind_ned_mps`` (NED, m/s; the direction the air moves *towards*): FGWinds'
  ``atmosphere/wind-*-fps``. With ``[environment.shear]`` the horizontal wind varies with the height above
  ground h: the power law ``W(h) = W (h / h_ref)^p`` (Hellmann; p = 1/7 over open terrain) or the
  logarithmic profile ``W(h) = W ln(h / z0) / ln(h_ref / z0)`` (roughness z0), W the given wind at the
  reference height h_ref. The model's environment system (``aircraft/<model>/Systems/<model>_environment.xml``)
  writes the wind at the aircraft's height every step.
* **turbulence** ``environment.turbulence``: JSBSim's MIL-F-8785C Dryden forms, ``dryden`` (FGWinds' Milspec,
  turb-type 3: the MIL-STD-1797A discretisation) or ``tustin`` (turb-type 4: the Tustin discretisation).
  ``light`` / ``moderate`` / ``severe`` are the specification's wind speeds at 20 ft, W20 = 15 / 30 / 45 kt,
  which set the low-altitude intensities (h < 1000 ft: sigma_w = 0.1 W20, sigma_u = sigma_v =
  sigma_w / (0.177 + 0.000823 h[ft])^0.4, scale lengths L_w = h, L_u = L_v = h / (0.177 + 0.000823 h)^1.2), and
  the probability-of-exceedance curves 10^-2 / 10^-3 / 10^-5 (FGWinds' severity 3 / 4 / 6) that set them above
  2000 ft (interpolated in between). ``environment.windspeed_at_20ft_mps`` replaces the class's W20. FGWinds
  takes the height above sea level for the height above ground (the project's ground is at sea level) and
  turns the longitudinal axis u towards the steady wind's direction only when the wind has a north component
  (otherwise u points north); its intensities do not depend on that axis.
* **gusts** ``[[environment.gusts]]``: FGWinds' 1-cosine gust in the local NED frame, ``A (1 - cos(2 pi t / D))
  / 2`` over its duration D from ``time_s`` on the chosen UAVs (``duration_s``, or ``length_m`` / airspeed:
  a gust frozen in the air is crossed at the airspeed, taken as ``|p0 - wind|`` of the reference), started by
  the environment system at the FDM step nearest ``time_s``.

Seeding. JSBSim gives every instance the same random seed, so an unseeded fleet flies through identical
turbulence. :func:`aircraft_seeds` derives, from ``numpy.random.SeedSequence([scenario.seed, 0xA1C])``, one
child per aircraft and from it ``simulation/randomseed``, ``atmosphere/randomseed`` (FGWinds' own generator)
and one seed per noisy measurement of the autopilot's sensor layer (:mod:`cosim.flight.sensors`): the same
scenario and seed fly the same air, and no two aircraft share a gust history. JSBSim stores seeds as a C
``int``: seeds are drawn below 2^31 (larger values all collapse to one seed).

Trim in wind. The aircraft is trimmed in still air at the air-relative state it must fly (airspeed and heading
of ``p - w``), then re-initialised with the same attitude and rates, its ground velocity ``p`` and the wind
(:meth:`cosim.flight.aircraft.Aircraft.start`): a uniform steady wind changes nothing air-relative, so the
aircraft starts trimmed. Turbulence and gusts start after the trim.

:func:`environment_specs` turns a scenario into one picklable :class:`AircraftEnvironment` per aircraft (what a
fleet worker process needs), :meth:`AircraftEnvironment.apply` configures a started aircraft, and
:class:`MeanWind` gives the steady wind (shear included, no turbulence, no gusts) that guidance and the
point-mass model use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from cosim.errors import FlightSetupError
from cosim.flight.units import FT, G0

#: Knots in m/s.
KT = 0.514444
#: MIL-F-8785C turbulence classes: (W20 in kt, FGWinds' probability-of-exceedance index of the class's
#: high-altitude curve: 10^-2 light, 10^-3 moderate, 10^-5 severe).
SEVERITY = {"light": (15.0, 3), "moderate": (30.0, 4), "severe": (45.0, 6)}
#: ``atmosphere/turb-type`` of each model.
TURBULENCE_TYPE = {"dryden": 3, "tustin": 4}
#: ``env/shear/kind`` of each profile.
SHEAR_KIND = {"power": 0, "log": 1}
#: Lowest height (m) at which a shear profile is evaluated (the profiles vanish or diverge at the ground).
MIN_SHEAR_HEIGHT_M = 0.5
#: Seeds per aircraft before the sensor seeds: simulation/randomseed, atmosphere/randomseed.
BASE_SEEDS = 2
#: Gust slots of the environment system (``generate_environment.GUST_SLOTS``).
GUST_SLOTS = 4


def severity_class(w20_mps: float) -> str:
    """The MIL-F-8785C class nearest a wind speed at 20 ft (m/s): its high-altitude exceedance curve is used
    when only W20 is given."""
    kt = w20_mps / KT
    return min(SEVERITY, key=lambda name: abs(SEVERITY[name][0] - kt))


def milspec_low_altitude(w20_mps: float, height_m: float) -> dict[str, float]:
    """MIL-F-8785C low-altitude (h < 1000 ft) Dryden intensities and scale lengths at ``height_m``.

    Returns
    -------
    dict
        ``sigma_u_mps`` (= sigma_v), ``sigma_w_mps``, ``L_u_m`` (= L_v), ``L_w_m``.
    """
    h_ft = max(height_m / FT, 10.0)
    base = 0.177 + 0.000823 * h_ft
    sigma_w = 0.1 * w20_mps
    return {"sigma_u_mps": sigma_w / base**0.4, "sigma_w_mps": sigma_w, "L_u_m": h_ft / base**1.2 * FT,
            "L_w_m": h_ft * FT}


#: MIL-F-8785C Fig. 7 (p. 49), the high-altitude intensity sigma (ft/s) against altitude (ft), one row per
#: probability-of-exceedance curve 1-7, as FGWinds holds it (linear in altitude, held beyond the ends).
POE_ALTITUDES_FT = (500.0, 1750.0, 3750.0, 7500.0, 15000.0, 25000.0, 35000.0, 45000.0, 55000.0, 65000.0, 75000.0,
                    80000.0)
POE_SIGMA_FTPS = {
    1: (3.2, 2.2, 1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    2: (4.2, 3.6, 3.3, 1.6, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    3: (6.6, 6.9, 7.4, 6.7, 4.6, 2.7, 0.4, 0.0, 0.0, 0.0, 0.0, 0.0),
    4: (8.6, 9.6, 10.6, 10.1, 8.0, 6.6, 5.0, 4.2, 2.7, 0.0, 0.0, 0.0),
    5: (11.8, 13.0, 16.0, 15.1, 11.6, 9.7, 8.1, 8.2, 7.9, 4.9, 3.2, 2.1),
    6: (15.6, 17.6, 23.0, 23.6, 22.1, 20.0, 16.0, 15.1, 12.1, 7.9, 6.2, 5.1),
    7: (18.7, 21.5, 28.4, 30.2, 30.7, 31.0, 25.2, 23.1, 17.5, 10.7, 8.4, 7.2),
}


def milspec_vertical(w20_mps: float, poe_index: int, height_m: float) -> tuple[float, float]:
    """``(sigma_w, L_w)`` (m/s, m) of MIL-F-8785C's vertical gust at ``height_m`` as JSBSim's FGWinds computes them:
    the low-altitude model up to 1000 ft (:func:`milspec_low_altitude`), the exceedance curve ``poe_index`` of
    :data:`POE_SIGMA_FTPS` with L_w = 1750 ft above 2000 ft, and in between both interpolated linearly in height
    (L_w from 1000 to 1750 ft, sigma_w from 0.1 W20 to the curve's value at that height)."""
    h_ft = max(height_m / FT, 10.0)
    if h_ft <= 1000.0:
        low = milspec_low_altitude(w20_mps, height_m)
        return low["sigma_w_mps"], low["L_w_m"]
    curve = float(np.interp(h_ft, POE_ALTITUDES_FT, POE_SIGMA_FTPS[int(poe_index)])) * FT
    if h_ft <= 2000.0:
        share = (h_ft - 1000.0) / 1000.0
        return 0.1 * w20_mps + share * (curve - 0.1 * w20_mps), (1000.0 + share * 750.0) * FT
    return curve, 1750.0 * FT


def aircraft_seeds(seed: int, n: int, extra: int = 0) -> np.ndarray:
    """``(n, BASE_SEEDS + extra)`` JSBSim seeds in [0, 2^31): per aircraft simulation/randomseed,
    atmosphere/randomseed, then ``extra`` more (the sensors'), each aircraft from its own SeedSequence child."""
    children = np.random.SeedSequence([int(seed), 0xA1C]).spawn(n)
    return np.array([c.generate_state(BASE_SEEDS + extra) & 0x7FFFFFFF for c in children], dtype=np.int64)


class MeanWind:
    """The steady wind of a scenario's ``[environment]`` (shear included; no turbulence, no gusts).

    ``MeanWind(env)(altitude_m)`` gives the wind ``(n, 3)`` (m/s, NED) at altitudes ``(n,)`` (m; the height
    above the sea-level ground). :attr:`still` is True when there is no steady wind.
    """

    def __init__(self, env):
        self.wind = np.asarray(env.wind_ned_mps, dtype=float)
        self.shear = env.shear
        self.still = not np.any(self.wind)

    def factor(self, height_m: np.ndarray) -> np.ndarray:
        """W(h) / W(h_ref) of the shear profile (1 without shear)."""
        h = np.maximum(np.asarray(height_m, dtype=float), max(MIN_SHEAR_HEIGHT_M, 1.01 * self.shear.roughness_m))
        sh = self.shear
        if sh.kind == "none":
            return np.ones_like(h)
        if sh.kind == "power":
            return (h / sh.reference_height_m) ** sh.exponent
        return np.log(h / sh.roughness_m) / math.log(sh.reference_height_m / sh.roughness_m)

    def __call__(self, altitude_m) -> np.ndarray:
        alt = np.atleast_1d(np.asarray(altitude_m, dtype=float))
        out = np.broadcast_to(self.wind, (alt.shape[0], 3)).copy()
        out[:, :2] *= self.factor(alt)[:, None]
        return out


@dataclass(frozen=True)
class AircraftEnvironment:
    """What one aircraft's atmosphere needs, picklable (a fleet worker applies it in its own process).

    Attributes
    ----------
    wind_ref_ned_mps : tuple
        Steady wind at the shear's reference height (everywhere without shear), m/s NED.
    shear : tuple or None
        ``(kind, reference_height_m, exponent, roughness_m)``, kind as :data:`SHEAR_KIND`; None: uniform wind.
    turbulence : tuple or None
        ``(turb-type, W20 in m/s, probability-of-exceedance index)``; None: no turbulence.
    gusts : tuple
        ``(start_s, duration_s, (A_n, A_e, A_d) m/s)`` per gust, in time order, at most :data:`GUST_SLOTS`.
    atmosphere_seed : int
        FGWinds' own seed (``atmosphere/randomseed``).
    sensors : object or None
        The autopilot's sensor layer (:class:`cosim.flight.sensors.InnerSensors`), applied after engagement.
    """

    wind_ref_ned_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    shear: tuple[int, float, float, float] | None = None
    turbulence: tuple[int, float, int] | None = None
    gusts: tuple = ()
    atmosphere_seed: int = 0
    sensors: object | None = field(default=None)

    @property
    def air_moves(self) -> bool:
        """True when FGWinds has anything to do (wind, turbulence or gusts)."""
        return bool(any(self.wind_ref_ned_mps) or self.turbulence or self.gusts)

    def apply(self, fdm) -> None:
        """Configure FGWinds and the model's environment system of a trimmed, started aircraft (``fdm``, a
        ``jsbsim.FGFDMExec``) before its first flying step. The steady wind at the start is already set by
        the trim (:meth:`cosim.flight.aircraft.Aircraft.start`)."""
        if not self.air_moves:
            return
        pm = fdm.get_property_manager()
        fdm["atmosphere/randomseed"] = int(self.atmosphere_seed)
        if self.shear is not None or self.gusts:
            if not pm.hasNode("env/shear/engaged"):
                raise FlightSetupError("the aircraft model has no environment system (env/*): wind shear and "
                                       "gusts need Systems/<model>_environment.xml (aircraft/aerosonde has one)")
        if self.shear is not None:
            kind, h_ref, exponent, z0 = self.shear
            fdm["env/shear/kind"] = kind
            fdm["env/shear/wind-north-ref-fps"] = self.wind_ref_ned_mps[0] / FT
            fdm["env/shear/wind-east-ref-fps"] = self.wind_ref_ned_mps[1] / FT
            fdm["env/shear/reference-height-ft"] = h_ref / FT
            fdm["env/shear/exponent"] = exponent
            fdm["env/shear/roughness-ft"] = z0 / FT
            fdm["env/shear/min-height-ft"] = max(MIN_SHEAR_HEIGHT_M, 1.01 * z0) / FT
            fdm["env/shear/engaged"] = 1
        for k, (start, duration, amplitude) in enumerate(self.gusts, start=1):
            mag = float(np.linalg.norm(amplitude))
            g = f"env/gust-{k}/"
            fdm[g + "start-time-s"] = start
            fdm[g + "half-duration-s"] = 0.5 * duration
            fdm[g + "magnitude-fps"] = mag / FT
            for axis, value in zip(("north", "east", "down"), amplitude, strict=True):
                fdm[g + axis] = value / mag
            fdm[g + "armed"] = 1
        if self.turbulence is not None:
            kind, w20, severity = self.turbulence
            fdm["atmosphere/turb-type"] = kind
            fdm["atmosphere/turbulence/milspec/windspeed_at_20ft_AGL-fps"] = w20 / FT
            fdm["atmosphere/turbulence/milspec/severity"] = severity
        else:
            fdm["atmosphere/turb-type"] = 0


def gust_duration_s(gust, airspeed_mps: float) -> float:
    """A gust's duration (s): ``duration_s``, or its ``length_m`` crossed at ``airspeed_mps``."""
    return float(gust.duration_s) if gust.duration_s is not None else float(gust.length_m) / airspeed_mps


def environment_specs(scenario) -> list[AircraftEnvironment | None]:
    """One :class:`AircraftEnvironment` per aircraft of ``scenario`` (None for an aircraft in still air with
    perfect sensors: nothing to configure, the flight is the still-air one bit for bit)."""
    from cosim.flight.sensors import inner_sensor_specs

    env = scenario.environment
    n = scenario.agents.count
    sensors = inner_sensor_specs(scenario)
    seeds = aircraft_seeds(scenario.seed, n)
    shear = None
    if env.shear.kind != "none":
        sh = env.shear
        shear = (SHEAR_KIND[sh.kind], float(sh.reference_height_m), float(sh.exponent), float(sh.roughness_m))
    turbulence = None
    if env.turbulence_w20_mps > 0:
        turbulence = (TURBULENCE_TYPE[env.turbulence_model], env.turbulence_w20_mps, SEVERITY[env.turbulence_class][1])
    airspeed = reference_airspeed_mps(scenario)
    per_agent: list[list] = [[] for _ in range(n)]
    for gust in env.gusts:
        item = (float(gust.time_s), gust_duration_s(gust, airspeed), tuple(float(a) for a in gust.amplitude_ned_mps))
        for i in gust.agents if gust.agents is not None else range(n):
            per_agent[i].append(item)
    specs: list[AircraftEnvironment | None] = []
    for i in range(n):
        spec = AircraftEnvironment(tuple(float(w) for w in env.wind_ned_mps), shear, turbulence,
                                   tuple(sorted(per_agent[i])), int(seeds[i, 1]), sensors[i])
        specs.append(spec if spec.air_moves or spec.sensors is not None else None)
    return specs


def reference_airspeed_mps(scenario) -> float:
    """The reference's airspeed at its start, ``|p0 - W(h0)|`` (m/s)."""
    ref = scenario.reference
    wind = MeanWind(scenario.environment)(-float(ref.position_m[2]))[0]
    return float(np.linalg.norm(np.asarray(ref.velocity_mps, dtype=float) - wind))


#: Runs and seed of the Monte Carlo estimate of :func:`run_updraft` (deterministic: the same scenario gives the
#: same warning).
UPDRAFT_RUNS, UPDRAFT_SEED = 400, 20261217


def run_updraft(scenario) -> dict[str, float] | None:
    """The sustained updraft a run through the scenario's turbulence meets with even odds, and what it costs to hold
    height in it; None without turbulence.

    The vertical gust w of MIL-F-8785C's Dryden form has intensity sigma_w and scale L_w at the reference's
    starting height (:func:`milspec_vertical`, as JSBSim computes them), and at the airspeed V the spectrum
    ``sigma_w^2 (L_w / (pi V)) (1 + 3 (L_w w / V)^2) / (1 + (L_w w / V)^2)^2``, whose integral time scale is
    L_w / (2 V). "Sustained" is w averaged over that time scale; its largest value over a run of the scenario's
    duration is a random number whose median this returns, estimated over :data:`UPDRAFT_RUNS` runs
    synthesised from the spectrum (:func:`median_sustained_updraft`). An aircraft that holds its height in an
    updraft w glides down through the air at w / V, and the weight's component along its path gives it g w / V of
    acceleration, which only drag can take away once the thrust is zero (the caller compares it with the braking
    limit).

    Returns
    -------
    dict
        ``sigma_w_mps``, ``L_w_m``, ``height_m``, ``airspeed_mps``, ``sustained_s`` (L_w / (2 V)),
        ``updraft_mps`` (the median sustained maximum) and ``along_gain_mps2`` (g w / V).
    """
    env = scenario.environment
    w20 = env.turbulence_w20_mps
    height = -float(scenario.reference.position_m[2])
    if w20 <= 0 or height <= 0:
        return None
    sigma_w, length = milspec_vertical(w20, SEVERITY[env.turbulence_class][1], height)
    v = reference_airspeed_mps(scenario)
    w = median_sustained_updraft(sigma_w, length, v, float(scenario.duration_s))
    return {"sigma_w_mps": sigma_w, "L_w_m": length, "height_m": height, "airspeed_mps": v,
            "sustained_s": length / (2.0 * v), "updraft_mps": w, "along_gain_mps2": G0 * w / v}


def median_sustained_updraft(sigma_w: float, length_m: float, airspeed_mps: float, duration_s: float,
                             runs: int = UPDRAFT_RUNS, seed: int = UPDRAFT_SEED) -> float:
    """Median over ``runs`` synthetic runs of duration ``duration_s`` (s) of the largest Dryden vertical gust (m/s)
    averaged over its integral time scale L_w / (2 V): each run is drawn in the frequency domain from the spectrum
    of :func:`run_updraft` on a record four times longer (no wrap-around), scaled to ``sigma_w``."""
    tau = length_m / (2.0 * airspeed_mps)
    dt = min(0.05, tau / 20.0)
    n = max(2, math.ceil(duration_s / dt))
    total = 4 * n
    omega = 2.0 * math.pi * np.fft.rfftfreq(total, dt)
    x = length_m * omega / airspeed_mps
    amplitude = np.sqrt((1.0 + 3.0 * x * x) / (1.0 + x * x) ** 2)
    rng = np.random.default_rng(seed)
    spectrum = (rng.standard_normal((runs, omega.size)) + 1j * rng.standard_normal((runs, omega.size))) * amplitude
    w = np.fft.irfft(spectrum, n=total, axis=1)
    w *= sigma_w / w.std()
    m = max(1, round(tau / dt))
    csum = np.cumsum(w[:, :n], axis=1)
    csum = np.concatenate([np.zeros((runs, 1)), csum], axis=1)
    averaged = (csum[:, m:] - csum[:, :-m]) / m if n > m else w[:, :n].mean(axis=1, keepdims=True)
    return float(np.median(averaged.max(axis=1)))


def configure(aircraft, spec: AircraftEnvironment, jsbsim_autopilot: bool = True) -> None:
    """Configure a started aircraft whose autopilot is engaged: its air (:meth:`AircraftEnvironment.apply`),
    then the JSBSim autopilot's sensor layer (:meth:`cosim.flight.sensors.InnerSensors.apply`). Raises
    :class:`FlightSetupError` for an aircraft that is not a JSBSim one, or inner-loop sensors without the
    JSBSim autopilot (the Python reference autopilot reads the truth)."""
    fdm = getattr(aircraft, "fdm", None)
    if fdm is None or not hasattr(fdm, "get_property_manager"):
        raise FlightSetupError("[environment] and [sensors] need JSBSim aircraft (a stand-in has no atmosphere)")
    spec.apply(fdm)
    if spec.sensors is not None:
        if not jsbsim_autopilot:
            raise FlightSetupError("[sensors] for the inner loops need the JSBSim autopilot (the Python reference "
                                   "autopilot reads the FDM's truth)")
        spec.sensors.apply(fdm)
