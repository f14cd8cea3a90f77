r"""The surface authority of an axis: how far its identified linear response holds in large manoeuvres.

The identification (:mod:`cosim.flight.identify`) fits each axis's response in its linear range, where no
surface reaches a stop. The formation law does not stay there: in an acquisition it reverses the bank from
one limit to the other, and the aileron then sits at its stop for tenths of a second. Flown through the
real pipeline (the Aerosonde at 20 m/s, a square wave of the cross-track command, 2 s per side), the realised
acceleration crosses zero 0.18, 0.21, 0.29 and 0.36 s after a reversal of +-1, 2, 4 and 6 m/s^2, where the
identified response crosses at 0.17 s at every amplitude; at +-6 m/s^2 it misses the realised acceleration
by 1.8 m/s^2 RMS (the signal's RMS is 4.6).

Model. In the companion form of the identified response (:mod:`cosim.flight.lti_fit`: the command drives
the last state only) write the last state's derivative as

    x_r' = -d x_r + v,   |v| <= L:

below the limit L it is the identified response, unchanged; at the limit the state is driven at L against
its own damping d. On the cross-track axis x_r is the rate of the realised acceleration (m/s^3), v the part
the aileron drives and d the airframe's own damping of it: a reversal at the stop accelerates at L and its
rate settles at L / d -- a roll-acceleration and a roll-rate limit. The Aerosonde at 20 m/s, fitted to
reversals at 0.3 and 0.9 of the box (:func:`cosim.flight.identify.measure_authority`): d = 10.2 1/s,
L = 204 m/s^4 (21 rad/s^2 of bank acceleration, a rate limit of 20 m/s^3 of cross-track acceleration, about
120 deg/s of bank); on the validation reversals at 0.6 of the box, 1 s a side, the variance accounted for
goes from 0.825 (linear) to 0.991.

:class:`SurfaceAuthority` holds (d, L); :func:`fit_authority` fits them to flown reversals with the linear
response fixed; :class:`LimitedStep` steps the two modes exactly (the point-mass model and the fit use the
same stepping).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.optimize

from cosim.errors import InputError
from cosim.flight.lti_fit import clearly_better, held_input_map

#: Reversal signal: rest, +1, -1, +1, rest (s each); the fit flies it at these fractions of the box.
REVERSAL_HOLDS_S = (0.5, 2.0, 2.0, 2.0, 2.0)
FIT_FRACTIONS = (0.3, 0.9)
#: Validation: faster reversals (1 s per side) at an amplitude between the fit's.
VALIDATION_HOLDS_S = (0.5, 1.0, 1.0, 1.0, 1.0, 1.0, 2.0)
VALIDATION_FRACTION = 0.6
#: Search box of the fit: damping (1/s) and limit (units of x_r').
DAMPING_BOUNDS_PER_S = (0.0, 200.0)
LIMIT_BOUNDS = (1e-3, 1e6)


def exact_step(a: np.ndarray, b: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`cosim.flight.lti_fit.held_input_map` of one input: ``(e^{A dt}, int_0^dt e^{A s} ds b)``, ``a``
    ``(r, r)``, ``b`` and the second result ``(r,)``."""
    phi, gam = held_input_map(a, np.reshape(b, (-1, 1)), dt)
    return phi, gam[:, 0]


@dataclass(frozen=True)
class SurfaceAuthority:
    """The limit ``|v| <= limit`` of ``x_r' = -damping x_r + v`` (module docstring), scheduled on airspeed.

    Attributes
    ----------
    damping_per_s : tuple of float
        d >= 0 (1/s) at each speed of ``speeds_mps``.
    limit : tuple of float
        L > 0 at each speed, in the units of x_r' (m/s^4 for a second-order response of an acceleration).
    speeds_mps : tuple of float
        Increasing airspeeds (m/s) at which (d, L) were measured; interpolated linearly between them and held
        beyond the ends. One speed: constant.
    """

    damping_per_s: tuple[float, ...]
    limit: tuple[float, ...]
    speeds_mps: tuple[float, ...] = (0.0,)

    def __post_init__(self) -> None:
        for name in ("damping_per_s", "limit", "speeds_mps"):
            object.__setattr__(self, name, tuple(float(v) for v in np.atleast_1d(getattr(self, name))))
        d, lim, v = (np.array(x) for x in (self.damping_per_s, self.limit, self.speeds_mps))
        if not (d.size == lim.size == v.size >= 1):
            raise InputError("authority", (d.size, lim.size, v.size), "one damping and one limit per speed")
        if not (np.all(np.isfinite(d)) and np.all(d >= 0)):
            raise InputError("authority.damping_per_s", self.damping_per_s, "finite and >= 0 (1/s)")
        if not (np.all(np.isfinite(lim)) and np.all(lim > 0)):
            raise InputError("authority.limit", self.limit, "finite and > 0")
        if np.any(np.diff(v) <= 0):
            raise InputError("authority.speeds_mps", self.speeds_mps, "increasing airspeeds (m/s)")

    def at(self, speed_mps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(d, L) ``speed_mps.shape`` at the airspeeds ``speed_mps`` (m/s)."""
        speed = np.asarray(speed_mps, dtype=float)
        if len(self.speeds_mps) == 1:
            return np.full(speed.shape, self.damping_per_s[0]), np.full(speed.shape, self.limit[0])
        return (np.interp(speed, self.speeds_mps, self.damping_per_s), np.interp(speed, self.speeds_mps, self.limit))

    def stepper(self, a: np.ndarray, b: np.ndarray, dt: float) -> LimitedStep:
        """The step map of the response ``x' = a x + b u`` (``(r, r)``, ``(r,)``) at step ``dt`` with this limit."""
        return LimitedStep(a, b, dt, self)


class LimitedStep:
    """One step of a response with a surface authority, vectorised over agents.

    The mode is chosen per agent at the step's start: the identified linear map where ``|v|`` is within the
    limit at the agent's airspeed, else the last state driven at ``sign(v) L`` against its damping; both exact
    with the command held over the step. The held mode is written in closed form for the companion forms of
    :mod:`cosim.flight.lti_fit` (one state, or two with x_0' = x_1), so that d may differ per agent.
    """

    def __init__(self, a: np.ndarray, b: np.ndarray, dt: float, authority: SurfaceAuthority):
        a, b = np.asarray(a, dtype=float), np.ravel(np.asarray(b, dtype=float))
        r = b.size
        companion = r == 1 or (r == 2 and np.array_equal(a[0], [0.0, 1.0]))
        if np.any(b[:-1] != 0.0) or b[-1] == 0.0 or not companion:
            raise InputError("authority", a.tolist(), "a companion-form response of order 1 or 2 (x_0' = x_1, the "
                                                      "command driving the last state only)")
        self.phi, self.gam = exact_step(a, b, dt)
        self.row, self.gain, self.dt, self.authority = a[-1].copy(), float(b[-1]), float(dt), authority

    def __call__(self, x: np.ndarray, u: np.ndarray, speed_mps: np.ndarray | None = None) -> np.ndarray:
        """The next states ``(n, r)`` from ``x`` ``(n, r)`` under the commands ``u`` ``(n,)`` at the airspeeds
        ``speed_mps`` ``(n,)``; None only for an authority measured at one speed (a schedule needs them)."""
        linear = x @ self.phi.T + u[:, None] * self.gam[None, :]
        if speed_mps is None:
            if len(self.authority.speeds_mps) > 1:
                raise ValueError("an authority scheduled on airspeed needs the airspeeds")
            speed_mps = np.full(u.shape, self.authority.speeds_mps[0])
        d, lim = self.authority.at(speed_mps)
        v = x @ self.row + d * x[:, -1] + self.gain * u
        over = np.abs(v) > lim
        if not over.any():
            return linear
        return np.where(over[:, None], self._held(x, d, np.sign(v) * lim), linear)

    def _held(self, x: np.ndarray, d: np.ndarray, v: np.ndarray) -> np.ndarray:
        """x_r' = -d x_r + v (and x_0' = x_1 for two states) over one step, exactly."""
        h = self.dt
        dh = d * h
        small = dh < 1e-6
        safe = np.where(small, 1.0, d)
        e1 = np.where(small, h * (1.0 - 0.5 * dh), -np.expm1(-dh) / safe)  # (1 - e^{-d h}) / d
        e2 = np.where(small, h * h * (0.5 - dh / 6.0), (h - e1) / safe)  # (h - (1 - e^{-d h}) / d) / d
        out = np.empty_like(x)
        last = x[:, -1]
        out[:, -1] = last * np.exp(-dh) + v * e1
        if x.shape[1] == 2:
            out[:, 0] = x[:, 0] + last * e1 + v * e2
        return out


def simulate(a: np.ndarray, b: np.ndarray, c: np.ndarray, dead_time_s: float, u: np.ndarray, dt_s: float,
             authority: SurfaceAuthority | None) -> np.ndarray:
    """Step averages of the response to ``u`` (``(N,)`` or ``(m, N)``, held over steps of ``dt_s``) from rest,
    with the authority's limit (None: linear), same shape as ``u``; the dead time in whole steps and the
    average over a step as the mean of its end points, as the point-mass model steps it."""
    a = np.asarray(a, dtype=float)
    b, c = np.ravel(np.asarray(b, dtype=float)), np.ravel(np.asarray(c, dtype=float))
    u = np.asarray(u, dtype=float)
    rows = np.atleast_2d(u)
    delay = round(dead_time_s / dt_s)
    w = np.concatenate([np.zeros((rows.shape[0], delay)), rows], axis=1)[:, :rows.shape[1]]
    if authority is not None and len(authority.speeds_mps) == 1:
        y = _limited_rows(LimitedStep(a, b, dt_s, authority), c, w)
    else:
        step = (authority or LINEAR).stepper(a, b, dt_s)
        x = np.zeros((rows.shape[0], a.shape[0]))
        y = np.zeros((rows.shape[0], rows.shape[1] + 1))
        for k in range(rows.shape[1]):
            x = step(x, w[:, k])
            y[:, k + 1] = x @ c
    out = 0.5 * (y[:, :-1] + y[:, 1:])
    return out.reshape(u.shape)


def _limited_rows(step: LimitedStep, c: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The outputs ``(m, N + 1)`` (from rest) of :class:`LimitedStep` with a constant (d, L) driven by the rows
    of ``w`` ``(m, N)``, one scalar recursion per row: the same arithmetic as ``step``'s, without its per-step
    array overhead (the authority fit simulates some 800 000 steps of two states; 40 s of an identification
    through ``step``, a tenth of it so)."""
    d, lim = step.authority.damping_per_s[0], step.authority.limit[0]
    h = step.dt
    dh = d * h
    if dh < 1e-6:
        e1, e2 = h * (1.0 - 0.5 * dh), h * h * (0.5 - dh / 6.0)
    else:
        e1 = -math.expm1(-dh) / d
        e2 = (h - e1) / d
    decay = math.exp(-dh)
    two = step.phi.shape[0] == 2

    def padded(values) -> list[float]:  # one state: the second is never used
        return [*np.ravel(values).tolist(), 0.0][:2]

    (p00, p01), (p10, p11) = step.phi.tolist() if two else (padded(step.phi), [0.0, 0.0])
    g0, g1 = padded(step.gam)
    r0, r1 = padded(step.row)
    c0, c1 = padded(c)
    gain = step.gain
    out = np.zeros((w.shape[0], w.shape[1] + 1))
    for i, row in enumerate(w.tolist()):
        x0 = x1 = 0.0
        ys = [0.0]
        for u in row:
            last = x1 if two else x0
            v = (x0 * r0 + x1 * r1 if two else x0 * r0) + d * last + gain * u
            if abs(v) > lim:
                drive = math.copysign(lim, v)
                if two:
                    x0, x1 = x0 + last * e1 + drive * e2, last * decay + drive * e1
                else:
                    x0 = last * decay + drive * e1
            elif two:
                x0, x1 = x0 * p00 + x1 * p01 + u * g0, x0 * p10 + x1 * p11 + u * g1
            else:
                x0 = x0 * p00 + u * g0
            ys.append(x0 * c0 + x1 * c1 if two else x0 * c0)
        out[i] = ys
    return out


class Linear:
    """No authority: the linear step map, as a :class:`SurfaceAuthority` gives its limited one."""

    def stepper(self, a: np.ndarray, b: np.ndarray, dt: float):
        phi, gam = exact_step(a, b, dt)
        return lambda x, u, speed_mps=None: x @ phi.T + u[:, None] * gam[None, :]


#: The linear step map's source (no surface limit).
LINEAR = Linear()


def reversal_signal(holds_s: tuple[float, ...], dt_s: float) -> np.ndarray:
    """Peak-1 square wave on steps of ``dt_s``: rest for ``holds_s[0]``, then +1, -1, +1, ... for the middle
    holds, rest for the last."""
    parts = [np.zeros(round(holds_s[0] / dt_s))]
    sign = 1.0
    for hold in holds_s[1:-1]:
        parts.append(np.full(round(hold / dt_s), sign))
        sign = -sign
    parts.append(np.zeros(round(holds_s[-1] / dt_s) + 1))
    return np.concatenate(parts)


@dataclass(frozen=True)
class AuthorityFit:
    """:func:`fit_authority`'s result: the authority and how much of the reversals it explains.

    ``vaf_linear`` and ``vaf_limited``: variance accounted for on the validation reversals by the linear
    response and with the authority; ``selected``: the authority leaves at most 3/4 of the linear response's
    unexplained variance there (the identification's selection rule).
    """

    authority: SurfaceAuthority
    vaf_linear: float
    vaf_limited: float
    amplitudes_mps2: tuple[float, ...]
    validation_amplitude_mps2: float

    @property
    def selected(self) -> bool:
        return clearly_better(self.vaf_limited, self.vaf_linear)

    def to_dict(self) -> dict:
        """Plain data: d, L, both VAFs, whether selected and the amplitudes flown."""
        return {"damping_per_s": self.authority.damping_per_s[0], "limit": self.authority.limit[0],
                "vaf_linear": self.vaf_linear, "vaf_limited": self.vaf_limited, "selected": self.selected,
                "fit_amplitudes_mps2": list(self.amplitudes_mps2),
                "validation_amplitude_mps2": self.validation_amplitude_mps2}


def fit_authority(response, fit_records: list[tuple[np.ndarray, np.ndarray]],
                  validation: tuple[np.ndarray, np.ndarray], dt_s: float, amplitudes_mps2: tuple[float, ...],
                  validation_amplitude_mps2: float) -> AuthorityFit:
    """Fit (d, L) by least squares to flown reversals, the identified linear response fixed.

    Parameters
    ----------
    response : cosim.flight.identify.AxisResponse
        The axis's identified response (companion form).
    fit_records, validation : list of (command, realised), (command, realised)
        ``(N,)`` held commands and step-averaged realised accelerations (m/s^2) of the reversal flights.
    dt_s : float
        Their step (s).
    amplitudes_mps2, validation_amplitude_mps2 : tuple of float, float
        The flights' amplitudes (recorded with the result).
    """
    from cosim.flight.lti_fit import vaf

    a, b, c = response.state_space()
    theta = response.dead_time_s

    u_fit, y_fit = (np.stack(_padded([r[i] for r in fit_records])) for i in (0, 1))

    def residual(params: np.ndarray) -> np.ndarray:
        auth = SurfaceAuthority(params[0], params[1])
        return (simulate(a, b, c, theta, u_fit, dt_s, auth) - y_fit).ravel()

    # start from the largest |v| the linear response asks on the biggest flight, and a fraction of it
    u_big = max(fit_records, key=lambda r: float(np.max(np.abs(r[0]))))[0]
    peak = abs(float(np.ravel(b)[-1])) * float(np.max(np.abs(u_big)))
    bounds = ([DAMPING_BOUNDS_PER_S[0], LIMIT_BOUNDS[0]], [DAMPING_BOUNDS_PER_S[1], LIMIT_BOUNDS[1]])
    best = None
    for damping in (1.0, 10.0):
        for share in (0.1, 0.4):
            start = np.clip([damping, share * peak], *bounds)
            res = scipy.optimize.least_squares(residual, start, bounds=bounds, x_scale=[1.0, max(peak, 1.0) * 0.1])
            if best is None or res.cost < best.cost:
                best = res
    auth = SurfaceAuthority(best.x[0], best.x[1])
    u_val, y_val = validation
    return AuthorityFit(auth, vaf(y_val, simulate(a, b, c, theta, u_val, dt_s, None)),
                        vaf(y_val, simulate(a, b, c, theta, u_val, dt_s, auth)), tuple(amplitudes_mps2),
                        float(validation_amplitude_mps2))


def _padded(records: list[np.ndarray]) -> list[np.ndarray]:
    """Records of different lengths padded with zeros at the end (the flights end at rest), to fit together."""
    size = max(r.size for r in records)
    return [np.concatenate([r, np.zeros(size - r.size)]) for r in records]
