"""What the aircraft measure: GNSS-like position and velocity for the law and the network, and the inner loops'
airspeed, attitude, rates, air-flow angles and accelerometers (``[sensors]`` of a scenario).

Two layers, because the two consumers run at different rates:

* **Inner loops** (inside JSBSim, every FDM step): the model's autopilot reads the aircraft only through its
  ``ap/in/*`` measurement layer; its ``AP sensors`` channel (``aircraft/aerosonde/generate_autopilot.py``,
  ``sensor_channel``) replaces each entry x by ``x + b + sigma n`` with a per-aircraft constant bias b (drawn
  once from N(0, bias_std^2)), a fresh standard normal n every step from a JSBSim ``<sensor>`` (seeded by its
  own ``randomseed``), and, for the airspeed, a first-order pitot lag; the dynamic pressure follows the
  measured airspeed. Noise is white at the FDM rate: ``noise_std`` is the standard deviation of one sample.
  Guidance reads the same layer (airspeed, alpha, beta, dynamic pressure). Units by group: ``airspeed`` m/s,
  ``attitude`` rad (roll, pitch), ``rates`` rad/s (p, q, r), ``flow_angles`` rad (alpha, beta),
  ``accelerometers`` g (Nx, Nz). :class:`InnerSensors` holds one aircraft's draw; :func:`inner_sensor_specs`
  makes them for a fleet.
* **GNSS** (:class:`Gnss`, in Python): fixes at ``rate_hz`` on the FDM grid, each ``q + b_q + e_q``,
  ``p + b_p + e_p`` with per-UAV constant biases b (N(0, bias^2) per axis, drawn once) and white errors e
  (N(0, noise^2) per axis and fix), usable ``latency_s`` after the fix's time. The navigation solution at
  time t is the newest usable fix, propagated to t with its own velocity (``extrapolate``, the default; a
  minimal navigation filter: without it a latency L puts every UAV |p| L behind where it thinks it is) or
  held as it is. Before the first fix's latency has passed the receivers hold a fix of t = 0 (the aircraft
  were flying before the start). The formation law and the network see this solution (the channel
  broadcasts it, the law uses it as the own state); the recorded states, the metrics and the monitors keep
  the truth. The draws come from ``scenario.rng("gnss")`` in a fixed order (biases, then per fix the
  position and the velocity errors), so the JSBSim and point-mass runs of a scenario see the same errors.

What is not modelled: GNSS outages, multipath, correlated (coloured) errors beyond the constant bias, the
IMU's own drift (the law's lag compensation differences the FDM's velocity: an accelerometer without error).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from cosim.flight.units import FT

#: The measurement layer's quantities by group (``aircraft/aerosonde/generate_autopilot.SENSOR_GROUPS``; a
#: test checks that they agree).
INNER_GROUPS = {
    "airspeed": ("airspeed-mps",),
    "attitude": ("phi-rad", "theta-rad"),
    "rates": ("p-radps", "q-radps", "r-radps"),
    "flow_angles": ("alpha-rad", "beta-rad"),
    "accelerometers": ("nx", "nz"),
}
#: Every noisy quantity, in the order of their seeds.
INNER_QUANTITIES = tuple(x for names in INNER_GROUPS.values() for x in names)
#: Integrator and differencing states of the autopilot re-initialised once the sensors are on.
_AP_STATES = ("ap/state/i-mu", "ap/state/i-cl", "ap/state/i-beta", "ap/state/i-vdot")


@dataclass(frozen=True)
class InnerSensors:
    """One aircraft's sensor layer: per quantity (:data:`INNER_QUANTITIES`) the noise standard deviation,
    the bias drawn for this aircraft and the noise seed; the airspeed's lag time constant (s, 0: none)."""

    noise_std: tuple[float, ...]
    bias: tuple[float, ...]
    seeds: tuple[int, ...]
    airspeed_lag_s: float = 0.0

    def apply(self, fdm) -> None:
        """Switch the sensor layer on in an engaged JSBSim autopilot (``fdm``), before the first flying step.

        The flight control system is evaluated once more with every other model off (the airframe does not
        move), so that the measurement layer, the lag filter and the airspeed-rate state start from measured
        values; the autopilot's integrators, which that evaluation moved on the step from true to measured
        values, are reset to zero.
        """
        from cosim.errors import FlightSetupError
        from cosim.flight.autopilot import JsbsimAutopilot

        if not fdm.get_property_manager().hasNode("ap/sensors/enabled"):
            raise FlightSetupError("the aircraft's autopilot has no sensor layer (ap/sensors/*): [sensors] for "
                                   "the inner loops needs the generated autopilot of aircraft/aerosonde")
        for x, sigma, bias, seed in zip(INNER_QUANTITIES, self.noise_std, self.bias, self.seeds, strict=True):
            fdm[f"ap/sensor/{x}/noise-std"] = sigma
            fdm[f"ap/sensor/{x}/bias"] = bias
            fdm[f"ap/noise/{x}/randomseed"] = int(seed)
        lag = self.airspeed_lag_s
        fdm["ap/sensor/airspeed-mps/lag-gain"] = -np.expm1(-fdm["simulation/dt"] / lag) if lag > 0 else 0.0
        # the lag's state starts at the biased truth (noise enters from the first step)
        fdm["ap/sensor/airspeed-mps-measured"] = fdm["velocities/vt-fps"] * FT + self.bias[0]
        fdm["ap/sensors/enabled"] = 1
        JsbsimAutopilot._evaluate_fcs_only(fdm)
        for name in _AP_STATES:
            fdm[name] = 0.0
        fdm["ap/state/airspeed-est-mps"] = fdm["ap/in/airspeed-mps"]


def inner_sensor_specs(scenario) -> list[InnerSensors | None]:
    """Per aircraft the :class:`InnerSensors` of ``scenario.sensors`` (biases from ``scenario.rng("sensors")``,
    seeds from :func:`cosim.flight.environment.aircraft_seeds`), or None for each when every inner sensor is
    perfect."""
    from cosim.flight.environment import BASE_SEEDS, aircraft_seeds

    cfg = scenario.sensors
    n = scenario.agents.count
    groups = {g: getattr(cfg, g) for g in INNER_GROUPS}
    if all(c is None or (c.noise_std == 0 and c.bias_std == 0 and getattr(c, "lag_s", 0) == 0)
           for c in groups.values()):
        return [None] * n
    noise = [groups[g].noise_std if groups[g] is not None else 0.0 for g, names in INNER_GROUPS.items()
             for _ in names]
    bias_std = np.array([groups[g].bias_std if groups[g] is not None else 0.0 for g, names in INNER_GROUPS.items()
                         for _ in names])
    biases = scenario.rng("sensors").normal(0.0, 1.0, size=(n, len(INNER_QUANTITIES))) * bias_std
    seeds = aircraft_seeds(scenario.seed, n, len(INNER_QUANTITIES))[:, BASE_SEEDS:]
    lag = cfg.airspeed.lag_s if cfg.airspeed is not None else 0.0
    return [InnerSensors(tuple(float(s) for s in noise), tuple(float(b) for b in biases[i]),
                         tuple(int(s) for s in seeds[i]), float(lag)) for i in range(n)]


class Gnss:
    """GNSS-like fixes of a fleet's positions and velocities, and the navigation solution they give.

    Parameters
    ----------
    config : GnssConfig
        ``scenario.sensors.gnss`` (rate, noise, bias, latency, extrapolation).
    n : int
        Number of UAVs.
    rng : numpy.random.Generator
        The draws (``scenario.rng("gnss")``).

    Call :meth:`start` with the state at t = 0, :meth:`fix` at every fix time (:meth:`fix_steps`), and
    :meth:`solution` whenever the law or the network needs the measured state.
    """

    def __init__(self, config, n: int, rng: np.random.Generator):
        self.config, self.n, self.rng = config, int(n), rng
        c = config
        self.bias_q = rng.normal(0.0, 1.0, (self.n, 3)) * c.position_bias_m
        self.bias_p = rng.normal(0.0, 1.0, (self.n, 3)) * c.velocity_bias_mps
        self._pending: deque = deque()
        self._current: tuple[float, np.ndarray, np.ndarray] | None = None

    @classmethod
    def from_scenario(cls, scenario) -> Gnss | None:
        """The scenario's GNSS, or None when ``[sensors.gnss]`` is absent (the law sees the truth)."""
        cfg = scenario.sensors.gnss
        return None if cfg is None else cls(cfg, scenario.agents.count, scenario.rng("gnss"))

    def fix_steps(self, fdm_rate_hz: float, n_steps: int) -> np.ndarray:
        """``(n_steps + 1,)`` bool: the FDM steps with a fix (the nearest step to each multiple of the period;
        step 0 is :meth:`start`'s)."""
        from cosim.coordinator import _ticks

        mask = _ticks(self.config.rate_hz, fdm_rate_hz, n_steps)
        mask[0] = False
        return mask

    def _measure(self, t: float, q: np.ndarray, p: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        c = self.config
        eq = self.rng.normal(0.0, 1.0, (self.n, 3)) * c.position_noise_m
        ep = self.rng.normal(0.0, 1.0, (self.n, 3)) * c.velocity_noise_mps
        return float(t), q + self.bias_q + eq, p + self.bias_p + ep

    def start(self, q: np.ndarray, p: np.ndarray) -> None:
        """The receivers' fix of t = 0, usable at once (the aircraft were flying before the start)."""
        self._pending.clear()
        self._current = self._measure(0.0, q, p)

    def fix(self, t: float, q: np.ndarray, p: np.ndarray) -> None:
        """A fix of the true state ``(q, p)`` ``(n, 3)`` at time ``t`` (s); usable from ``t + latency_s`` on."""
        self._pending.append((t + self.config.latency_s, *self._measure(t, q, p)))

    def solution(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """The navigation solution ``(q, p)``, each ``(n, 3)`` (m, m/s, shared NED), at time ``t`` (s)."""
        pending = self._pending
        while pending and pending[0][0] <= t + 1e-9:
            self._current = pending.popleft()[1:]
        t_fix, q, p = self._current
        if self.config.extrapolate and t > t_fix:
            return q + p * (t - t_fix), p
        return q, p

    @property
    def fix_time_s(self) -> float:
        """Time (s) of the fix behind the last :meth:`solution`."""
        return self._current[0]
