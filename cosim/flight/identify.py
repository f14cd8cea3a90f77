r"""Identification of how the aircraft realises the formation law's acceleration commands.

The ideal reference model assumes q'' = u. In the co-simulation a command u passes through guidance
(u -> wind-axis bank, lift, thrust), the autopilot (-> surfaces and throttle) and the airframe before it
becomes an acceleration, and it is bounded by what the aircraft can do. This module measures both, at
one flight condition (aircraft, airspeed V, altitude H), so that a point-mass model and the
certificates can account for them.

Method. The real pipeline is flown through the coordinator (:func:`cosim.coordinator.prepare` and
:func:`cosim.coordinator.run_fleet`), not a copy of it: one UAV in straight level flight north at V and
H, no delay, the law evaluated and recorded at 120 Hz (or the FDM rate if lower; the fits hold the
command over each sample; the 20 Hz hold of a normal run is a separate, known element) and
``flight.lag_compensation_s = 0`` (the lead is not part of the aircraft; :mod:`cosim.flight.excitation`).
The formation law is replaced by
:class:`~cosim.flight.excitation.ExcitationLaw`, which returns the prescribed virtual acceleration on
one path axis of the aircraft's current velocity (:func:`cosim.control.guidance.path_axes`):
along-track t, cross-track e_chi, vertical e_gamma (guidance's e_gamma points up; "up" is positive
here). The excited axis is open loop, so its command is exactly the prescribed signal. The other two
axes get a weak slot-tracking feedback -w_f^2 e_q - 2 w_f e_p (w_f = 0.2 rad/s, critically damped, 25
times slower than the inner loops): nothing else holds them (guidance has no integrator), and without
it an along-track or vertical excitation left the aircraft with 0.3 m/s of cross-track velocity (a
course error of 1 deg and a growing position error); with it the drift stays below 0.08 m/s and the
non-excited commands at 0.002-0.012 m/s^2 rms, about 1 % of the excitation. The network carries
nothing for a lone UAV, so :class:`~cosim.flight.excitation.SilentChannel` stands in for it.

The realised acceleration is the finite difference of the recorded NED velocity (recorded at the FDM
rate), projected on the path axes of the mid-step velocity; the command is projected on the axes of
the velocity at which guidance received it. :mod:`cosim.flight.lti_fit` models the finite difference
exactly (a step average), so no half-step bias enters the dead times.

Excitation (per axis, one flight of 55 s): a 1 s quiet lead-in, then for the *fit* one period
(31.4 s) of a multisine of 15 log-spaced harmonics of 0.2 rad/s from 0.2 to 6 rad/s, equal amplitudes
and Schroeder phases (low crest factor), then 2 s of rest, then for the *validation* a different
signal: three 1-2-1 pulse patterns (+A for w, -A for 2 w, +A for w; w = 2, 1, 0.5 s; edges smoothed
over 0.25 s so that, like the multisine, they stay within about 6 rad/s) -- steps of the command.
Neither may drift the aircraft off its condition: a 1-2-1 pattern returns velocity and displacement to
zero, and the multisine is started at a zero of its acceleration (no jump at either end) where its
mean velocity is smallest (1.9 m of net displacement per m/s^2 of amplitude instead of 11.4 m from an
arbitrary start; a first trial with an acceleration multisine climbed 28 m). Amplitudes: 0.3 m/s^2
along-track, 0.5 m/s^2 across and vertically, each capped at 40 % of the smaller side of that axis's
acceleration box. At 1 m/s^2 the 2 m/s^2 command step of a pulse pattern drove the aileron to its stop,
and 2 m/s of sink exceeded the glide path (guidance then asks for negative thrust): a flight in which
any guidance saturation flag rises or any surface reaches a stop is flown again at half the amplitude
(at most three times), so the fit sees the linear range only.

Fit and selection (:func:`cosim.flight.lti_fit.fit`): per axis a first-order lag with dead time
(``fopdt``), a second-order lag with dead time (``sopdt``) and a second-order model with a zero
(``sopdt_zero``, a lag-lead), least squares on the multisine, VAF on the fit data and on the pulses.
Starting from the ``fopdt``, the next model is chosen only when it gains clearly on the *validation*
data, relative to what the current choice leaves unexplained (at most 3/4 of its unexplained variance), and
its fit did not end at a parameter bound (:data:`SELECTION_RULE`). Every fit is kept in
``AxisResponse.alternatives``.

Measured on the Aerosonde at 20 m/s, 300 m, on the 480 Hz FDM with the XML autopilot (tests/test_identify.py
checks the cross-track total lag, 0.15-0.25 s, and its phase delay):

* along-track ``sopdt_zero`` K 1.00, theta 0.001 s, w 2.04 rad/s, zeta 1.14, T_z 1.09 s (validation VAF
  0.9998; ``fopdt`` 0.9958: 26 times the unexplained variance). Until version 3 the rule also asked for an
  absolute gain of 0.01 VAF, which no model can show at 0.996, and kept the ``fopdt``; the lag-lead brings
  the point-mass model's RMS distance to JSBSim from 0.57 to 0.37 of the reference's on lowgain_k3_designed;
* cross-track ``sopdt`` K 1.02, theta 0.000 s, w 8.86 rad/s, zeta 0.78 (VAF 0.9979; ``fopdt`` 0.9933 with
  theta 0.088 s, T 0.098 s);
* vertical ``sopdt_zero`` K 1.03, theta 0.133 s, w 10.56 rad/s, zeta 5 (the cap: poles at 1.07 and 104 rad/s),
  T_z 0.77 s -- a first-order lag-lead with dead time (validation VAF 0.9968; ``fopdt`` K 0.96, theta 0.053 s,
  T 0.117 s: 0.9939, twice the unexplained variance). Until version 4 a fit at the damping cap was refused as
  a bound and the ``fopdt`` kept; sine bursts flown through the pipeline at 0.8-2.2 rad/s show 0.18-0.26 s of
  phase delay, which the lag-lead follows within 0.005 s and the ``fopdt`` (0.17 s) does not. On a star of
  5 (alpha 0.6, gamma 0.8) the held law's vertical margin falls from 1.63 to 1.38 s, and at a constant 1.4 s
  JSBSim's vertical oscillation grows, as the new margin says.

On the 120 Hz FDM with the Python autopilot the cross-track fit was ``sopdt`` (theta 0.030 s, w 9.6 rad/s,
zeta 0.65).

Envelope (:class:`Envelope`), at the condition: the acceleration box that guidance clips to (thrust
and drag along the heading from the trim and the measured full-throttle thrust, g tan(mu_max) across,
the load-factor range with the coordinator's stall margin vertically), the guidance speed floor, the
full-throttle level-flight top speed (the highest airspeed at which the model trims straight and level
below full throttle, by bisection), the accelerations actually realised when the command is three
times beyond the box (the box is not all reachable: at 20 m/s only 2.2 of the 3.75 m/s^2 upwards), and
per axis the frequency above which a sinusoidal command of half the box hits a surface stop (stepped
sines, octave scan from 2 rad/s then bisection to 10 %; cross-track 4.2 rad/s at 3.4 m/s^2 at 20 m/s).

Surface authority (:mod:`cosim.flight.authority`): on every axis whose surfaces reach a stop within half the
box (the bandwidth test; the Aerosonde's cross-track axis), square-wave reversals of the command at 0.3 and
0.9 of the box, 2 s a side, fit the limit of the aileron's share of the response (d, L) with the linear
response fixed, and faster reversals at 0.6 of the box validate it; it is kept when it passes the selection
rule there. At 20 m/s: d = 10.2 1/s, L = 204 m/s^4 (a rate limit of 20 m/s^3 of cross-track acceleration,
about 120 deg/s of bank), validation VAF 0.825 linear, 0.991 with the limit. The roll authority changes with
speed, so it is measured again at :data:`AUTHORITY_SPEEDS` airspeeds across the speed envelope (the
condition's linear response still fixed, as the point-mass model flies it at every speed) and scheduled on
airspeed.

Couplings (:func:`fit_couplings`): in each axis's flight the other two axes realise more than their own
response to their weak feedback; that remainder, fitted as a band-pass from the excited axis's command, is the
coupling between the axes (on the Aerosonde the propeller's torque: an along-track command moves it across
track by 30 % of it). The point-mass model adds the kept couplings to the realised accelerations.

Results are cached as JSON under ``$COSIM_CACHE_DIR/identify`` (default ``~/.cache/cosim``), keyed by a
hash of everything that changes them (:func:`cache_key`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cosim.errors import FlightSetupError, InputError
from cosim.flight import lti_fit
from cosim.flight.excitation import (
    AXES,
    AXIS_INDEX,
    BASE_RAD_S,
    FEEDBACK_RAD_S,
    PULSE_WIDTHS_S,
    Condition,
    ExcitationPlan,
    excitation_plan,
    multisine_harmonics,
    sine_burst,
)
from cosim.limits import SPEED_MAX_MPS, check_range
from cosim.scenario import DEFAULT_FDM_RATE_HZ as FDM_HZ
from cosim.scenario import MIN_FDM_RATE_HZ

#: Project root holding ``aircraft/`` (the coordinator's default; not imported from it: a cached
#: identification should not pay for importing the co-simulation).
PROJECT_ROOT = Path(__file__).resolve().parents[2]
#: Bump when the method changes (signals, fit, selection, envelope): cached results are then recomputed.
IDENTIFY_VERSION = 6  # 2: commands and records at 120 Hz on a faster FDM; 3: the selection rule below;
# 4: a damping at its cap is no longer refused as a bound (lti_fit.ModelKind.caps); 5: surface authority
# (cosim.flight.authority); 6: couplings between the axes (fit_couplings)

#: Nominal excitation amplitudes (m/s^2) and their cap as a fraction of the smaller side of the box.
AMPLITUDE_MPS2 = {"along": 0.3, "cross": 0.5, "vertical": 0.5}
AMPLITUDE_BOX_FRACTION = 0.4
MAX_ATTEMPTS = 3
SELECTION_RULE = ("start from fopdt; move to the next model (sopdt, then sopdt_zero) when its fit is not at a "
                  "parameter bound (the damping's cap excepted) and its validation data keep at most 3/4 of the "
                  "current choice's unexplained variance")
#: Bandwidth test: amplitude as a fraction of the smaller side of the box, frequency range, resolution.
BANDWIDTH_BOX_FRACTION = 0.5
BANDWIDTH_START_RAD_S, BANDWIDTH_MIN_RAD_S, BANDWIDTH_MAX_RAD_S = 2.0, 0.5, 32.0
BANDWIDTH_RESOLUTION = 1.1
#: Realised limits: command this multiple of the box for PULSE_S; average the last AVERAGE_S.
BEYOND_FACTOR, BEYOND_PULSE_S, BEYOND_AVERAGE_S = 3.0, 1.5, 0.5
TOP_SPEED_MAX_MPS, TOP_SPEED_RESOLUTION_MPS = 100.0, 0.05
#: Surface authority: measured at this many airspeeds spread over the speed envelope (this far inside its
#: ends), and at the condition's speed.
AUTHORITY_SPEEDS, AUTHORITY_SPEED_INSET_MPS = 3, 0.5


# ----------------------------------------------------------------------------------------------
# results
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class AxisResponse:
    """The fitted response of one acceleration axis, a(s)/u(s) (dimensionless).

    Attributes
    ----------
    axis:
        ``along``, ``cross`` or ``vertical`` (up positive).
    kind:
        The selected model: ``fopdt`` K e^{-theta s} / (1 + T s), ``sopdt``
        K w^2 e^{-theta s} / (s^2 + 2 zeta w s + w^2) or ``sopdt_zero``, the latter times (1 + T_z s).
    gain:
        Static gain K.
    dead_time_s:
        theta (s).
    time_constant_s:
        T (s) of a ``fopdt``, else None.
    natural_frequency_rad_s, damping:
        w (rad/s) and zeta of a ``sopdt`` or ``sopdt_zero``, else None.
    zero_time_s:
        T_z (s) of a ``sopdt_zero``, else None.
    vaf_fit, vaf_validation:
        Variance accounted for on the fit (multisine) and validation (pulse) data.
    alternatives:
        Every fitted model by kind: ``{"params": {...}, "vaf_fit", "vaf_validation", "at_bound"}``.
    authority:
        The surface authority measured on flown reversals (:mod:`cosim.flight.authority`;
        :meth:`cosim.flight.authority.AuthorityFit.to_dict`), or None where no surface reaches its stop within
        half the box (the bandwidth test) or the reversals could not be flown.
    """

    axis: str
    kind: str
    gain: float
    dead_time_s: float
    time_constant_s: float | None
    natural_frequency_rad_s: float | None
    damping: float | None
    zero_time_s: float | None
    vaf_fit: float
    vaf_validation: float
    alternatives: dict = field(default_factory=dict)
    authority: dict | None = None

    @property
    def surface_authority(self):
        """The :class:`cosim.flight.authority.SurfaceAuthority` the point-mass model flies, or None (none measured,
        or it did not pass the selection rule on the validation reversals)."""
        from cosim.flight.authority import SurfaceAuthority

        a = self.authority
        if not (a and a.get("selected")):
            return None
        return SurfaceAuthority(a["damping_per_s_at"], a["limit_at"], a["speeds_mps"])

    @property
    def condition_authority(self):
        """The authority fitted at the identification's own speed (kept or not), as its VAFs were measured; None
        where none was measured."""
        from cosim.flight.authority import SurfaceAuthority

        a = self.authority
        return None if not a else SurfaceAuthority(a["damping_per_s"], a["limit"])

    @property
    def params(self) -> dict[str, float]:
        """The selected model's parameters by the names of :data:`cosim.flight.lti_fit.MODELS`."""
        values = {"gain": self.gain, "dead_time_s": self.dead_time_s, "time_constant_s": self.time_constant_s,
                  "natural_frequency_rad_s": self.natural_frequency_rad_s, "damping": self.damping,
                  "zero_time_s": self.zero_time_s}
        return {name: float(values[name]) for name in lti_fit.MODELS[self.kind].params}

    @property
    def total_lag_s(self) -> float:
        """Mean delay (s), the first moment of the impulse response over its area -- the equivalent pure
        delay as w -> 0: theta + T, theta + 2 zeta / w, theta + 2 zeta / w - T_z (negative for a lead)."""
        if self.kind == "fopdt":
            return self.dead_time_s + self.time_constant_s
        lag = self.dead_time_s + 2.0 * self.damping / self.natural_frequency_rad_s
        return lag - (self.zero_time_s or 0.0)

    def frequency_response(self, omega_rad_s: np.ndarray) -> np.ndarray:
        """a(j w) / u(j w), complex, ``omega_rad_s.shape``."""
        a, b, c = self.state_space()
        return lti_fit.frequency_response(a, b, c, self.dead_time_s, omega_rad_s)

    def phase_delay_s(self, omega_rad_s: np.ndarray) -> np.ndarray:
        """Equivalent pure delay -arg H(j w) / w (s) at each frequency (rad/s, > 0)."""
        omega = np.asarray(omega_rad_s, dtype=float)
        return -np.unwrap(np.angle(np.atleast_1d(self.frequency_response(omega)))).reshape(omega.shape) / omega

    def describe(self) -> str:
        """One line: the model and its parameters (``K``, ``theta``, then ``T`` or ``w, zeta`` and ``T_z``)."""
        text = f"{self.kind}: K {self.gain:.3f}, theta {self.dead_time_s:.3f} s"
        if self.time_constant_s is not None:
            text += f", T {self.time_constant_s:.3f} s"
        if self.natural_frequency_rad_s is not None:
            text += f", w {self.natural_frequency_rad_s:.2f} rad/s, zeta {self.damping:.2f}"
        if self.zero_time_s is not None:
            text += f", T_z {self.zero_time_s:.3f} s"
        return text

    def alternative(self, kind: str) -> AxisResponse:
        """The fitted model ``kind`` of :attr:`alternatives` as an :class:`AxisResponse` (any kind fitted; without
        the authority, which is fitted with the selected model)."""
        if kind not in self.alternatives:
            raise InputError("kind", kind, f"one of the fitted models {sorted(self.alternatives)}")
        alt = self.alternatives[kind]
        p = alt["params"]
        return AxisResponse(self.axis, kind, p["gain"], p["dead_time_s"], p.get("time_constant_s"),
                            p.get("natural_frequency_rad_s"), p.get("damping"), p.get("zero_time_s"),
                            alt["vaf_fit"], alt["vaf_validation"], self.alternatives)

    def state_space(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C) with x' = A x + B u(t - dead_time_s), a = C x: shapes ``(n, n)``, ``(n, 1)``, ``(1, n)``."""
        kind = lti_fit.MODELS[self.kind]
        return kind.realise(np.array([self.params[name] for name in kind.params]))

    def predict(self, command_mps2: np.ndarray, dt_s: float) -> np.ndarray:
        """Step-averaged response ``(N,)`` (m/s^2) to a command ``(N,)`` held over steps of ``dt_s``."""
        a, b, c = self.state_space()
        return lti_fit.simulate(a, b, c, self.dead_time_s, command_mps2, dt_s)


@dataclass(frozen=True)
class Envelope:
    """What guidance and the airframe allow at the condition (SI; vertical up positive).

    Attributes
    ----------
    along_mps2:
        (min, max) along-track acceleration in level flight: (-D, T_max cos(alpha) - D) / m at the trim.
    cross_mps2:
        |cross-track| limit g tan(mu_max).
    vertical_mps2:
        (down, up) limits (-(1 - n_min) g, (n_max - 1) g), n_max including the stall margin.
    min_speed_mps, max_speed_mps:
        Guidance speed floor; full-throttle level-flight top speed (or the scenario's ceiling if lower).
    bandwidth_rad_s:
        Per axis, the frequency above which a sinusoidal command of amplitude
        ``bandwidth_amplitude_mps2[axis]`` drives a surface (aileron, elevator, rudder, throttle) to its
        stop; None when no stop is hit up to ``bandwidth_search_rad_s[1]``, the lower end of the search
        when it is hit there already.
    bandwidth_amplitude_mps2:
        The command amplitude of each bandwidth test (half the smaller side of the axis's box).
    bandwidth_search_rad_s:
        The searched range (rad/s); the result is resolved to a factor :data:`BANDWIDTH_RESOLUTION`.
    realised_mps2:
        Per axis, the (min, max) acceleration realised when the command is three times beyond the box
        (mean over the last 0.5 s of a 1.5 s command, from the trim).
    """

    along_mps2: tuple[float, float]
    cross_mps2: float
    vertical_mps2: tuple[float, float]
    min_speed_mps: float
    max_speed_mps: float
    bandwidth_rad_s: dict
    bandwidth_amplitude_mps2: dict
    bandwidth_search_rad_s: tuple[float, float]
    realised_mps2: dict

    def box(self, axis: str) -> tuple[float, float]:
        """(min, max) of the acceleration box on ``axis`` (m/s^2)."""
        if axis == "cross":
            return (-self.cross_mps2, self.cross_mps2)
        return self.along_mps2 if axis == "along" else self.vertical_mps2


@dataclass(frozen=True)
class AircraftResponse:
    """Identified response and envelope of one aircraft at one flight condition.

    ``excitation`` records how it was measured (amplitudes, band, selection rule, method version);
    ``couplings`` the response of each axis to the others' commands (:func:`fit_couplings`), keyed
    ``"source->target"``.
    """

    aircraft: str
    speed_mps: float
    altitude_m: float
    fdm_rate_hz: float
    axes: dict
    envelope: Envelope
    excitation: dict = field(default_factory=dict)
    couplings: dict = field(default_factory=dict)

    def coupling_lags(self) -> dict[tuple[str, str], tuple[np.ndarray, np.ndarray, np.ndarray, float]]:
        """The kept couplings as ``{(source, target): (A, B, C, dead_time_s)}``, each a
        :data:`cosim.flight.lti_fit.BANDPASS`."""
        out = {}
        for key, cp in self.couplings.items():
            if cp.get("selected"):
                source, target = key.split("->")
                kind = lti_fit.BANDPASS
                a, b, c = kind.realise(np.array([cp[name] for name in kind.params]))
                out[(source, target)] = (a, b, c, float(cp["dead_time_s"]))
        return out

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-ready data (tuples become lists); :meth:`from_dict` inverts it exactly."""
        return json.loads(json.dumps(dataclasses.asdict(self), allow_nan=False))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> AircraftResponse:
        """The response of :meth:`to_dict` (raises KeyError/TypeError/ValueError on malformed data)."""
        env = dict(data["envelope"])
        for key in ("along_mps2", "vertical_mps2", "bandwidth_search_rad_s"):
            env[key] = tuple(float(v) for v in env[key])
        env["realised_mps2"] = {k: tuple(float(x) for x in v) for k, v in env["realised_mps2"].items()}
        axes = {name: AxisResponse(**ax) for name, ax in data["axes"].items()}
        if set(axes) != set(AXES):
            raise ValueError(f"axes must be {AXES}, got {sorted(axes)}")
        return cls(data["aircraft"], float(data["speed_mps"]), float(data["altitude_m"]), float(data["fdm_rate_hz"]),
                   axes, Envelope(**env), dict(data.get("excitation", {})), dict(data.get("couplings", {})))


@dataclass(frozen=True)
class AxisRecord:
    """The flown excitation of one axis, for figures: ``(N,)`` arrays on steps of ``dt_s``.

    ``command_mps2[k]`` is held over [t_k, t_k + dt); ``realised_mps2[k]`` is the mean realised
    acceleration over that step; the windows are (start, end) times (s).
    """

    axis: str
    dt_s: float
    t_s: np.ndarray
    command_mps2: np.ndarray
    realised_mps2: np.ndarray
    fit_window_s: tuple[float, float]
    validation_window_s: tuple[float, float]


@dataclass(frozen=True)
class Identification:
    """An :class:`AircraftResponse`, the records it was fitted to (by axis) and, per axis with a surface
    authority, the validation reversals flown at the condition's speed (an :class:`AxisRecord` whose validation
    window is the whole record)."""

    response: AircraftResponse
    records: dict
    reversals: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------------------------
# fit
# ----------------------------------------------------------------------------------------------
def _mask(size: int, window: slice) -> np.ndarray:
    mask = np.zeros(size, dtype=bool)
    mask[window] = True
    return mask


def select_model(vaf_validation: dict[str, float], at_bound: dict[str, bool] | None = None) -> str:
    """The model :data:`SELECTION_RULE` picks from the validation VAF of each model (by name) and whether its
    fit ended at a parameter bound (a fit at a bound is a different model, not the one fitted: refused).

    The gain is judged relative to what the current choice leaves unexplained, not in absolute VAF: at VAF
    0.996 an absolute margin of 0.01 cannot be met, and the along-track lag-lead that leaves 1/26 of the
    first-order lag's residual (the Aerosonde at 20 m/s) was refused by one.
    """
    at_bound = at_bound or {}
    names = [name for name in lti_fit.MODELS if name in vaf_validation]
    choice = names[0]
    for name in names[1:]:
        v, v0 = vaf_validation[name], vaf_validation[choice]
        if not at_bound.get(name, False) and lti_fit.clearly_better(v, v0):
            choice = name
    return choice


def fit_axis(axis: str, command: np.ndarray, realised: np.ndarray, fit_window: slice, validation_window: slice,
             dt_s: float) -> AxisResponse:
    """Fit every model of :data:`cosim.flight.lti_fit.MODELS` to one axis's record and select one.

    Parameters
    ----------
    axis:
        The axis name.
    command, realised:
        ``(N,)`` held command and step-averaged realised acceleration (m/s^2), deviations from the trim.
    fit_window, validation_window:
        Sample slices used for the fit and for the validation VAF.
    dt_s:
        Step (s).
    """
    fit_mask = _mask(command.size, fit_window)
    fits, vaf_val, alternatives = {}, {}, {}
    for name, kind in lti_fit.MODELS.items():
        f = lti_fit.fit(kind, command, realised, dt_s, fit_mask)
        fits[name] = f
        vaf_val[name] = lti_fit.vaf(realised[validation_window], f.predict(command, dt_s)[validation_window])
        alternatives[name] = {"params": dict(f.params), "vaf_fit": f.vaf_fit, "vaf_validation": vaf_val[name],
                              "at_bound": f.at_bound}
    kind = select_model(vaf_val, {name: bool(f.at_bound) for name, f in fits.items()})
    p = fits[kind].params
    return AxisResponse(axis=axis, kind=kind, gain=p["gain"], dead_time_s=p["dead_time_s"],
                        time_constant_s=p.get("time_constant_s"),
                        natural_frequency_rad_s=p.get("natural_frequency_rad_s"), damping=p.get("damping"),
                        zero_time_s=p.get("zero_time_s"), vaf_fit=fits[kind].vaf_fit, vaf_validation=vaf_val[kind],
                        alternatives=alternatives)


#: A coupling is kept when the target's off-axis response is at least this share of the source command (RMS
#: over the fit window): a smaller one is within what the weak feedback and the turbulence-free residual leave.
COUPLING_MIN_SHARE = 0.05
COUPLING_RULE = (f"fit a band-pass from each axis's command to each other axis's realised acceleration less its own "
                 f"response; keep it when that off-axis response is at least {COUPLING_MIN_SHARE:g} of the command "
                 "(RMS) and the fit leaves at most 3/4 of its variance on the validation data")


def fit_couplings(flights: dict, axes: dict, plan: ExcitationPlan, dt_s: float) -> dict[str, dict]:
    """The response of each axis to the other axes' commands, from the identification flights.

    In the flight that excites ``source`` the other axes carry only their weak slot-tracking feedback; what they
    realise beyond their own identified response to it is the coupling, fitted as a band-pass
    (:data:`cosim.flight.lti_fit.BANDPASS`) on the multisine and validated on the pulses. On the Aerosonde at
    20 m/s an along-track command (the throttle) moves the aircraft across track by 30 % of it (RMS; the
    propeller's torque, which the roll loop answers; validation VAF 0.979) and vertically by 13 % (0.994), and a
    vertical command moves it along track by 7.7 % (0.995) and across by 7.4 % (0.986); the cross-track
    command's effects (0.3 % along, 3.6 % vertically, the latter the turn's lift, quadratic in the bank) are
    below :data:`COUPLING_MIN_SHARE` and dropped.

    Parameters
    ----------
    flights : dict
        Per source axis its :class:`~cosim.flight.excitation.FlightRecord` (all three axes).
    axes : dict
        The fitted :class:`AxisResponse` per axis.
    plan : ExcitationPlan
        The windows of the flights.
    dt_s : float
        Their step (s).
    """
    fit_mask = _mask(plan.signal.size - 1, plan.fit)
    out = {}
    for source, rec in flights.items():
        i = AXIS_INDEX[source]
        u = rec.command[:, i]
        size = float(np.sqrt(np.mean(u[plan.fit] ** 2)))
        for target in AXES:
            if target == source:
                continue
            j = AXIS_INDEX[target]
            y = rec.realised[:, j] - axes[target].predict(rec.command[:, j], dt_s)
            f = lti_fit.fit(lti_fit.BANDPASS, u, y, dt_s, fit_mask)
            val = lti_fit.vaf(y[plan.validation], f.predict(u, dt_s)[plan.validation])
            share = float(np.sqrt(np.mean(y[plan.fit] ** 2))) / size
            kept = share >= COUPLING_MIN_SHARE and lti_fit.clearly_better(val, 0.0)  # against no coupling
            out[f"{source}->{target}"] = {**f.params, "vaf_fit": f.vaf_fit, "vaf_validation": val, "share": share,
                                          "selected": bool(kept)}
    return out


def _identify_axis(cond: Condition, axis: str, plan: ExcitationPlan, amplitude: float) -> tuple:
    """Fly (halving the amplitude while anything saturates), fit; returns (response, record, amplitude, attempts,
    linear, the flight's :class:`~cosim.flight.excitation.FlightRecord` on all three axes)."""
    j = AXIS_INDEX[axis]
    window = slice(plan.fit.start, plan.validation.stop)
    for attempt in range(1, MAX_ATTEMPTS + 1):
        rec = cond.fly(axis, amplitude * plan.signal)
        linear = not (rec.stop[window].any() or rec.saturated[window].any())
        if linear or attempt == MAX_ATTEMPTS:
            break
        amplitude *= 0.5
    command, realised = rec.command[:, j], rec.realised[:, j]
    response = fit_axis(axis, command, realised, plan.fit, plan.validation, cond.dt_s)
    t = rec.t_s
    record = AxisRecord(axis, cond.dt_s, t, command, realised, (float(t[plan.fit.start]), float(t[plan.fit.stop - 1])),
                        (float(t[plan.validation.start]), float(t[plan.validation.stop - 1])))
    return response, record, amplitude, attempt, linear, rec


# ----------------------------------------------------------------------------------------------
# envelope
# ----------------------------------------------------------------------------------------------
def acceleration_box(cond: Condition) -> dict[str, tuple[float, float]]:
    """(min, max) acceleration per axis (m/s^2) that guidance allows at the trimmed condition."""
    from cosim.coordinator import LOAD_STALL_FACTOR

    cond.prepare()
    setup = cond.setup
    trim = setup.aircraft[0].trim
    lim = setup.guidance.limits
    g = lim.g_mps2
    cos_a = math.cos(trim.alpha_rad)
    t_max = min(float(setup.thrust_envelopes[0](trim.airspeed_mps * cos_a)), float(np.min(lim.max_thrust_n)))
    along = (-trim.drag_n / trim.mass_kg, (t_max * cos_a - trim.drag_n) / trim.mass_kg)
    cross = g * math.tan(lim.max_bank_rad)
    n_max = min(lim.max_load_factor, (cond.speed_mps / (LOAD_STALL_FACTOR * float(setup.stall_speed_mps[0]))) ** 2)
    vertical = (-(1.0 - lim.min_load_factor) * g, max(n_max - 1.0, 0.0) * g)
    return {"along": along, "cross": (-cross, cross), "vertical": vertical}


@contextmanager
def _quiet_stdout() -> Iterator[None]:
    """Silence file descriptor 1: JSBSim's trim reports a failure ("udot doesn't appear to be trimmable")
    on C++ stdout whatever its debug level, and the bisection below fails trims on purpose."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def top_speed_mps(cond: Condition) -> float:
    """Highest airspeed (m/s) at which the model trims straight and level below full throttle (bisection
    from the condition's speed, to :data:`TOP_SPEED_RESOLUTION_MPS`; at most :data:`TOP_SPEED_MAX_MPS`)."""
    from cosim.flight.aircraft import Aircraft
    from cosim.flight.frames import LocalFrame

    frame = LocalFrame(cond.flight["origin_latitude_deg"], cond.flight["origin_longitude_deg"], 0.0)

    def trims(v: float) -> bool:
        ac = Aircraft(cond.aircraft, frame, 1.0 / cond.flight["fdm_rate_hz"], cond.root)
        try:
            with _quiet_stdout():
                ac.start([0.0, 0.0, -cond.altitude_m], [v, 0.0, 0.0])
            return True
        except (FlightSetupError, InputError):
            return False
        finally:
            ac.close()

    lo, hi = cond.speed_mps, TOP_SPEED_MAX_MPS
    if trims(hi):
        return hi
    while hi - lo > TOP_SPEED_RESOLUTION_MPS:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if trims(mid) else (lo, mid)
    return lo


def realised_limits(cond: Condition, box: dict[str, tuple[float, float]]) -> dict[str, tuple[float, float]]:
    """(min, max) realised acceleration per axis (m/s^2) under a command :data:`BEYOND_FACTOR` times beyond
    each side of the box, held :data:`BEYOND_PULSE_S` from the trim; mean over the last
    :data:`BEYOND_AVERAGE_S`."""
    lead, pulse, avg = (round(s / cond.dt_s) for s in (0.5, BEYOND_PULSE_S, BEYOND_AVERAGE_S))
    out = {}
    for axis in AXES:
        values = []
        for side in box[axis]:
            signal = np.zeros(lead + pulse + 1)
            signal[lead:] = BEYOND_FACTOR * side
            rec = cond.fly(axis, signal)
            values.append(float(rec.realised[-avg:, AXIS_INDEX[axis]].mean()))
        out[axis] = (values[0], values[1])
    return out


def bandwidth_rad_s(cond: Condition, axis: str, amplitude_mps2: float) -> float | None:
    """Frequency (rad/s) above which a sinusoidal command of ``amplitude_mps2`` on ``axis`` drives a surface
    to its stop during the burst's full-amplitude cycles (:func:`sine_burst`).

    Octave scan from :data:`BANDWIDTH_START_RAD_S` (up, or down if that already hits), then bisection in
    log frequency to a bracket ratio of :data:`BANDWIDTH_RESOLUTION`; returns the bracket's geometric mean,
    None if nothing is hit up to :data:`BANDWIDTH_MAX_RAD_S`, :data:`BANDWIDTH_MIN_RAD_S` if hit there.
    """

    def hits(omega: float) -> bool:
        signal, full = sine_burst(omega, cond.dt_s)
        return bool(cond.fly(axis, amplitude_mps2 * signal).stop[full.start:].any())

    omega = BANDWIDTH_START_RAD_S
    if hits(omega):
        hi = omega
        while True:
            if hi / 2.0 < BANDWIDTH_MIN_RAD_S:
                return BANDWIDTH_MIN_RAD_S
            if not hits(hi / 2.0):
                lo = hi / 2.0
                break
            hi /= 2.0
    else:
        lo = omega
        while True:
            if lo * 2.0 > BANDWIDTH_MAX_RAD_S:
                return None
            if hits(lo * 2.0):
                hi = lo * 2.0
                break
            lo *= 2.0
    while hi / lo > BANDWIDTH_RESOLUTION:
        mid = math.sqrt(lo * hi)
        lo, hi = (lo, mid) if hits(mid) else (mid, hi)
    return math.sqrt(lo * hi)


def _authority_at(cond: Condition, response: AxisResponse) -> tuple[dict, AxisRecord] | None:
    """One speed of :func:`measure_authority`: reversals flown at :data:`cosim.flight.authority.FIT_FRACTIONS`
    of the smaller side of the axis's box at ``cond``, validated on faster ones, fitted with ``response``
    fixed; the fit and the validation record, or None when a flight fails (stall, floor)."""
    from cosim.flight import authority as auth

    lo, hi = acceleration_box(cond)[response.axis]
    side = min(-lo, hi)
    j = AXIS_INDEX[response.axis]
    try:
        records = [cond.fly(response.axis, f * side * auth.reversal_signal(auth.REVERSAL_HOLDS_S, cond.dt_s))
                   for f in auth.FIT_FRACTIONS]
        val = auth.VALIDATION_FRACTION * side
        check = cond.fly(response.axis, val * auth.reversal_signal(auth.VALIDATION_HOLDS_S, cond.dt_s))
    except (FlightSetupError, InputError):
        return None
    fit = auth.fit_authority(response, [(r.command[:, j], r.realised[:, j]) for r in records],
                             (check.command[:, j], check.realised[:, j]), cond.dt_s,
                             tuple(f * side for f in auth.FIT_FRACTIONS), val)
    t = check.t_s
    record = AxisRecord(response.axis, cond.dt_s, t, check.command[:, j], check.realised[:, j], (0.0, 0.0),
                        (float(t[0]), float(t[-1])))
    return fit.to_dict(), record


def measure_authority(cond: Condition, response: AxisResponse,
                      envelope: Envelope) -> tuple[dict | None, AxisRecord | None]:
    """The axis's surface authority (:mod:`cosim.flight.authority`) at the condition's speed and at
    :data:`AUTHORITY_SPEEDS` airspeeds across the speed envelope, each fitted with the condition's response
    fixed (the one the point-mass model flies at every speed), and the validation reversals at the condition's
    speed; (None, None) when it cannot be flown at the condition's speed. ``selected``: it passes the selection
    rule on the validation reversals at the condition's speed."""
    from cosim.flight import authority as auth

    speeds = np.linspace(envelope.min_speed_mps + AUTHORITY_SPEED_INSET_MPS,
                         envelope.max_speed_mps - AUTHORITY_SPEED_INSET_MPS, AUTHORITY_SPEEDS)
    speeds = np.unique(np.append(speeds[(speeds > 0) & (np.abs(speeds - cond.speed_mps) > 0.5)], cond.speed_mps))
    fits, records = {}, {}
    for v in speeds:
        at = cond if v == cond.speed_mps else Condition(cond.aircraft, float(v), cond.altitude_m, cond.flight,
                                                       cond.flight["fdm_rate_hz"], cond.root)
        measured = _authority_at(at, response)
        if measured is not None:
            fits[float(v)], records[float(v)] = measured
    here = fits.get(cond.speed_mps)
    if here is None:
        return None, None
    grid = sorted(fits)
    return {**here, "speeds_mps": grid, "damping_per_s_at": [fits[v]["damping_per_s"] for v in grid],
            "limit_at": [fits[v]["limit"] for v in grid], "vaf_linear_at": [fits[v]["vaf_linear"] for v in grid],
            "vaf_limited_at": [fits[v]["vaf_limited"] for v in grid],
            "reversal_holds_s": {"fit": list(auth.REVERSAL_HOLDS_S), "validation": list(auth.VALIDATION_HOLDS_S)}
            }, records[cond.speed_mps]


def measure_envelope(cond: Condition) -> Envelope:
    """The :class:`Envelope` at the condition (box, speeds, bandwidths, realised limits)."""
    box = acceleration_box(cond)
    setup = cond.setup
    ceiling = top_speed_mps(cond)
    if setup.max_speed_mps is not None:
        ceiling = min(ceiling, float(setup.max_speed_mps[0]))
    amplitude = {axis: BANDWIDTH_BOX_FRACTION * min(-box[axis][0], box[axis][1]) for axis in AXES}
    return Envelope(along_mps2=box["along"], cross_mps2=box["cross"][1], vertical_mps2=box["vertical"],
                    min_speed_mps=float(setup.min_speed_mps[0]), max_speed_mps=float(ceiling),
                    bandwidth_rad_s={axis: bandwidth_rad_s(cond, axis, amplitude[axis]) for axis in AXES},
                    bandwidth_amplitude_mps2=amplitude,
                    bandwidth_search_rad_s=(BANDWIDTH_MIN_RAD_S, BANDWIDTH_MAX_RAD_S),
                    realised_mps2=realised_limits(cond, box))


# ----------------------------------------------------------------------------------------------
# identification, cache
# ----------------------------------------------------------------------------------------------
def flight_dict(flight) -> dict[str, Any]:
    """The ``[flight]`` section as validated JSON-ready data (None: the defaults)."""
    from cosim.scenario import FlightConfig

    if flight is None:
        flight = FlightConfig()
    elif isinstance(flight, dict):
        from pydantic import ValidationError

        try:
            flight = FlightConfig.model_validate(flight)
        except ValidationError as exc:
            raise InputError("flight", flight, f"must be a valid [flight] section ({exc.errors()[0]['msg']})") from None
    return flight.model_dump(mode="json")


#: how far above the altitude floor an identification flies (m)
FLOOR_CLEARANCE_M = 30.0


def _check_inputs(aircraft: str, speed_mps: float, altitude_m: float, fdm_rate_hz: float, flight: dict,
                  root: Path) -> None:
    from cosim.flight.aircraft import available_aircraft

    known = available_aircraft(root)
    if aircraft not in known:
        raise InputError("aircraft", aircraft, f"must be a model folder under {root / 'aircraft'} (known: {known})")
    check_range("speed_mps", speed_mps, 0.0, SPEED_MAX_MPS, "m/s (an airspeed)", low_open=True)
    check_range("fdm_rate_hz", fdm_rate_hz, MIN_FDM_RATE_HZ, 2000.0, "Hz")
    floor = flight["min_altitude_m"] + FLOOR_CLEARANCE_M  # the excitation moves the aircraft up and down a little
    check_range("altitude_m", altitude_m, floor, 20000.0, f"m ({FLOOR_CLEARANCE_M:g} m above flight.min_altitude_m)")
    from cosim.flight.envelope import level_flight

    try:
        lf = level_flight(aircraft, root, altitude_m)
    except FlightSetupError as exc:
        raise InputError("altitude_m", altitude_m, f"must be an altitude where '{aircraft}' can fly straight and "
                         f"level; there {exc}") from None
    if not lf.min_speed_mps <= speed_mps <= lf.top_speed_mps:
        raise InputError("speed_mps", speed_mps, f"must be in '{aircraft}''s straight-and-level range at "
                         f"{altitude_m:g} m: {lf.min_speed_mps:.2f} (1.1 x stall) to {lf.top_speed_mps:.2f} m/s "
                         "(its top speed at full throttle)")


def run_identification(aircraft: str, speed_mps: float = 20.0, altitude_m: float = 300.0, *,
                       fdm_rate_hz: float = FDM_HZ, flight=None, root: Path | None = None) -> Identification:
    """Identify the three axes and measure the envelope (no cache; about 300 s of flight).

    Parameters as in :func:`identify`. Returns the :class:`Identification` (response and records).
    """
    root = Path(root) if root is not None else PROJECT_ROOT
    fl = flight_dict(flight)
    _check_inputs(aircraft, float(speed_mps), float(altitude_m), float(fdm_rate_hz), fl, root)
    cond = Condition(aircraft, speed_mps, altitude_m, fl, fdm_rate_hz, root)
    box = acceleration_box(cond)
    plan = excitation_plan(cond.dt_s)
    axes, records, flights = {}, {}, {}
    info = {"version": IDENTIFY_VERSION, "amplitude_mps2": {}, "attempts": {}, "linear": {},
            "fit_signal": f"multisine, harmonics {multisine_harmonics().tolist()} of {BASE_RAD_S} rad/s",
            "validation_signal": f"1-2-1 pulses, widths {list(PULSE_WIDTHS_S)} s",
            "feedback_rad_s": FEEDBACK_RAD_S, "selection_rule": SELECTION_RULE}
    for axis in AXES:
        lo, hi = box[axis]
        amplitude = min(AMPLITUDE_MPS2[axis], AMPLITUDE_BOX_FRACTION * min(-lo, hi))
        response, record, amplitude, attempts, linear, flights[axis] = _identify_axis(cond, axis, plan, amplitude)
        axes[axis], records[axis] = response, record
        info["amplitude_mps2"][axis] = amplitude
        info["attempts"][axis] = attempts
        info["linear"][axis] = linear
    envelope = measure_envelope(cond)
    reversals = {}
    for axis in AXES:  # where the bandwidth test found a surface stop within half the box
        if envelope.bandwidth_rad_s[axis] is not None:
            authority, reversal = measure_authority(cond, axes[axis], envelope)
            axes[axis] = dataclasses.replace(axes[axis], authority=authority)
            if reversal is not None:
                reversals[axis] = reversal
    couplings = fit_couplings(flights, axes, plan, cond.dt_s)
    info["coupling_rule"] = COUPLING_RULE
    response = AircraftResponse(aircraft, float(speed_mps), float(altitude_m), float(fdm_rate_hz), axes, envelope,
                                info, couplings)
    return Identification(response, records, reversals)


def cache_dir() -> Path:
    """``$COSIM_CACHE_DIR/identify`` (default ``~/.cache/cosim/identify``)."""
    base = os.environ.get("COSIM_CACHE_DIR")
    return (Path(base) if base else Path.home() / ".cache" / "cosim") / "identify"


def _source_files(aircraft: str, root: Path) -> list[Path]:
    """Every file whose content can change the answer: the aircraft folder (model, engine, propeller,
    systems), the project's ``systems/`` folder if any, and the code that flies it (``cosim/flight/``,
    guidance, the coordinator)."""
    package = Path(__file__).resolve().parents[1]
    files = [p for p in sorted((root / "aircraft" / aircraft).rglob("*"))
             if p.is_file() and "__pycache__" not in p.parts]
    if (root / "systems").is_dir():
        files += [p for p in sorted((root / "systems").rglob("*")) if p.is_file()]
    files += sorted((package / "flight").rglob("*.py"))
    files += [package / "control" / "guidance.py", package / "coordinator.py"]
    return files


def cache_key(aircraft: str, speed_mps: float, altitude_m: float, fdm_rate_hz: float = FDM_HZ, flight=None,
              root: Path | None = None) -> str:
    """SHA-256 (hex) of everything that changes the identification: the method version, the JSBSim version,
    the contents of :func:`_source_files`, the condition and the effective ``[flight]`` section (all of it but the
    altitude floor)."""
    from importlib.metadata import version

    root = Path(root) if root is not None else PROJECT_ROOT
    h = hashlib.sha256()
    # the altitude floor only decides whether the identification may fly (FLOOR_CLEARANCE_M above it), not what
    # it measures: scenarios with other floors share one identification
    section = {k: v for k, v in flight_dict(flight).items() if k != "min_altitude_m"}
    meta = {"version": IDENTIFY_VERSION, "jsbsim": version("jsbsim"), "aircraft": aircraft,
            "speed_mps": float(speed_mps), "altitude_m": float(altitude_m), "fdm_rate_hz": float(fdm_rate_hz),
            "flight": {**section, "fdm_rate_hz": float(fdm_rate_hz), "lag_compensation_s": 0.0}}
    h.update(json.dumps(meta, sort_keys=True).encode())
    for path in _source_files(aircraft, root):
        rel = path.relative_to(root) if path.is_relative_to(root) else path.name
        h.update(str(rel).encode() + b"\0" + hashlib.sha256(path.read_bytes()).digest())
    return h.hexdigest()


def _cache_paths(aircraft: str, speed_mps: float, altitude_m: float, key: str) -> tuple[Path, Path]:
    stem = f"{aircraft}_{speed_mps:g}mps_{altitude_m:g}m_{key[:16]}"
    d = cache_dir()
    return d / f"{stem}.json", d / f"{stem}.npz"


def _read_cache(path: Path, npz: Path, key: str, need_records: bool) -> Identification | None:
    """The cached identification, or None when missing, corrupt, stale or without the records needed."""
    try:
        data = json.loads(path.read_text())
        if data.get("key") != key:
            return None
        response = AircraftResponse.from_dict(data["response"])
        records, reversals = {}, {}
        if need_records:
            with np.load(npz, allow_pickle=False) as z:
                if str(z["key"]) != key:
                    return None
                for axis in AXES:
                    records[axis] = _cached_record(z, axis, "")
                    if f"reversal_{axis}_t" in z:
                        reversals[axis] = _cached_record(z, axis, "reversal_")
    except (OSError, ValueError, KeyError, TypeError, AttributeError):
        return None
    return Identification(response, records, reversals)


def _cached_record(z, axis: str, prefix: str) -> AxisRecord:
    fit, val = z[f"{prefix}{axis}_windows"]
    return AxisRecord(axis, float(z["dt_s"]), z[f"{prefix}{axis}_t"], z[f"{prefix}{axis}_command"],
                      z[f"{prefix}{axis}_realised"], (float(fit[0]), float(fit[1])), (float(val[0]), float(val[1])))


def _write_cache(path: Path, npz: Path, key: str, ident: Identification) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps({"key": key, "response": ident.response.to_dict()}, indent=1, allow_nan=False))
    arrays: dict[str, Any] = {"key": np.array(key), "dt_s": np.array(next(iter(ident.records.values())).dt_s)}
    for prefix, recs in (("", ident.records), ("reversal_", ident.reversals)):
        for axis, rec in recs.items():
            arrays.update({f"{prefix}{axis}_t": rec.t_s, f"{prefix}{axis}_command": rec.command_mps2,
                           f"{prefix}{axis}_realised": rec.realised_mps2,
                           f"{prefix}{axis}_windows": np.array([rec.fit_window_s, rec.validation_window_s])})
    tmp_npz = npz.with_name(npz.stem + ".tmp.npz")
    np.savez(tmp_npz, **arrays)
    os.replace(tmp_npz, npz)
    os.replace(tmp, path)


def identification(aircraft: str, speed_mps: float = 20.0, altitude_m: float = 300.0, *, fdm_rate_hz: float = FDM_HZ,
                   flight=None, cache: bool = True, root: Path | None = None,
                   records: bool = True) -> Identification:
    """:func:`run_identification` through the cache (:func:`cache_key`; corrupt or stale files are ignored and
    rewritten; one process flies a condition while the others that ask for it wait, :class:`filelock.FileLock`).
    ``records=False`` accepts a cached response without its records (``records`` then ``{}``)."""
    if not cache:
        return run_identification(aircraft, speed_mps, altitude_m, fdm_rate_hz=fdm_rate_hz, flight=flight, root=root)
    from filelock import FileLock

    key = cache_key(aircraft, speed_mps, altitude_m, fdm_rate_hz, flight, root)
    path, npz = _cache_paths(aircraft, float(speed_mps), float(altitude_m), key)
    hit = _read_cache(path, npz, key, records)
    if hit is not None:
        return hit
    path.parent.mkdir(parents=True, exist_ok=True)
    # processes that need the same identification at once (a sweep's workers, the suite's) fly it once: the
    # others wait for its result instead of flying it again
    with FileLock(path.with_suffix(".lock")):
        hit = _read_cache(path, npz, key, records)
        if hit is not None:
            return hit
        ident = run_identification(aircraft, speed_mps, altitude_m, fdm_rate_hz=fdm_rate_hz, flight=flight,
                                   root=root)
        _write_cache(path, npz, key, ident)
    return ident


def identify(aircraft: str, speed_mps: float = 20.0, altitude_m: float = 300.0, *, fdm_rate_hz: float = FDM_HZ,
             flight=None, cache: bool = True, root: Path | None = None) -> AircraftResponse:
    """The aircraft's identified response and envelope at (``speed_mps``, ``altitude_m``), cached.

    Parameters
    ----------
    aircraft:
        Model folder under ``root/aircraft`` (e.g. ``aerosonde``).
    speed_mps:
        Airspeed of straight level flight (m/s); must be above the stall speed and trimmable.
    altitude_m:
        Altitude (m above sea level).
    fdm_rate_hz:
        JSBSim rate (Hz); it replaces ``flight.fdm_rate_hz``.
    flight:
        The ``[flight]`` section (:class:`cosim.scenario.FlightConfig` or dict) whose limits guidance
        applies (bank, load factors, speed envelope); None: the defaults.
    cache:
        Read and write ``$COSIM_CACHE_DIR/identify`` (False: always fly, write nothing).
    root:
        Folder holding ``aircraft/`` (default: the project root).

    Returns
    -------
    :class:`AircraftResponse`.
    """
    return identification(aircraft, speed_mps, altitude_m, fdm_rate_hz=fdm_rate_hz, flight=flight, cache=cache,
                          root=root, records=False).response


def identify_for_scenario(scenario, cache: bool = True) -> AircraftResponse:
    """:func:`identify` at a scenario's condition: its aircraft, the reference speed |p0| and altitude -q0_z,
    its ``[flight]`` section (limits and FDM rate).

    The scenario's altitude floor is a limit of its formation flight, not a property of the aircraft: when it
    lies within :data:`FLOOR_CLEARANCE_M` of the reference altitude, the identification flies with the floor
    that far below (its excitation moves the aircraft up and down by a few metres), so that a scenario flown
    close to its floor still gets its point-mass model and the aircraft's certificate."""
    ref = scenario.reference
    speed = float(np.linalg.norm(ref.velocity_mps))
    altitude = -float(ref.position_m[2])
    fl = scenario.flight
    if fl.min_altitude_m > altitude - FLOOR_CLEARANCE_M:
        fl = fl.model_copy(update={"min_altitude_m": max(0.0, altitude - FLOOR_CLEARANCE_M)})
    return identify(scenario.agents.aircraft, speed, altitude, fdm_rate_hz=fl.fdm_rate_hz, flight=fl, cache=cache)
