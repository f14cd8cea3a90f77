r"""Low-order linear models with dead time, fitted to a sampled input/output record by least squares.

The records this module is built for come from a fixed-step simulation (:mod:`cosim.flight.identify`):
the input u[k] is held constant over the step [t_k, t_k + h) (the co-simulation evaluates the command
once per FDM step and holds it), and the output is the *step average*
y[k] = (v(t_k + h) - v(t_k)) / h of a signal whose derivative is the model output -- the realised
acceleration is the finite difference of the recorded velocity. Both are reproduced exactly here, so a
fitted dead time is not biased by half a step (4 ms at 120 Hz) and holds for any step size.

Models (continuous time; ``K`` static gain, ``theta`` dead time, s)::

    fopdt        a(s)/u(s) = K e^{-theta s} / (1 + T s)
    sopdt        a(s)/u(s) = K w^2 e^{-theta s} / (s^2 + 2 zeta w s + w^2)
    sopdt_zero   a(s)/u(s) = K (1 + T_z s) w^2 e^{-theta s} / (s^2 + 2 zeta w s + w^2)
    bandpass     a(s)/u(s) = K w^2 s e^{-theta s} / (s^2 + 2 zeta w s + w^2)   (one axis's command on another)

The zero lets the model follow a response whose gain changes inside the band -- a lag-lead, e.g. the
slow integrator of an inner loop correcting a feedforward error (T_z > 0, poles real for zeta >= 1) --
which neither lag can.

each with a state-space realisation x' = A x + B u(t - theta), y = C x (:meth:`ModelKind.realise`).

Exact discretisation with a fractional dead time. Write theta = (d + f) h with an integer d and
0 <= f < 1, and w[k] = u[k - d]. Over one step the delayed input equals w[k - 1] for the first f h and
w[k] for the rest, so with Gamma(tau) = int_0^tau e^{A s} ds B::

    x[k+1] = e^{A h} x[k] + e^{A (1 - f) h} Gamma(f h) w[k-1] + Gamma((1 - f) h) w[k]

(the modified z-transform). The state is augmented with the integral of the output, z' = C x, and the
step average is (z[k+1] - z[k]) / h. The recursion is turned into one rational filter in z^-1 and run
with :func:`scipy.signal.lfilter` (about 0.3 ms for 7000 samples), so a least-squares fit that
evaluates the model a few hundred times takes well under a second.

Fit. :func:`fit` minimises sum (y - y_model)^2 over the fit samples with
:func:`scipy.optimize.least_squares` (trust-region reflective, box bounds on every parameter, finite
differences), from a few starting points (the cost is not convex in the dead time and the poles); the
best local optimum is kept. The model is simulated from rest over the whole record (inputs are
deviations from the trim, zero before the excitation starts), so the validation samples are a pure
prediction from the input. The quality measure is the variance accounted for,
VAF = 1 - var(y - y_model) / var(y).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from cosim.errors import InputError

# scipy.signal, .linalg and .optimize are imported where they are used: together they take about a
# second to import, which a cached identification (``cosim identify`` reading its cache) never needs.

Realisation = tuple[np.ndarray, np.ndarray, np.ndarray]


@dataclass(frozen=True)
class ModelKind:
    """One model family: parameter names, bounds, starting points and the state-space realisation.

    Attributes
    ----------
    name:
        Short name (``fopdt``, ``sopdt``).
    params:
        Parameter names; ``gain`` and ``dead_time_s`` always come first.
    lower, upper:
        Box bounds of the parameters (same order as ``params``).
    starts:
        Starting points of the least-squares fit.
    realise:
        ``realise(params) -> (A, B, C)`` with shapes ``(n, n)``, ``(n, 1)``, ``(1, n)``; the dead time is
        not part of the realisation.
    caps:
        Parameters whose upper bound caps stiffness rather than marking the edge of what the data can tell: a
        fit that reaches it is still the model fitted (and validated), so it is not flagged ``at_bound``.
    """

    name: str
    params: tuple[str, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    starts: tuple[tuple[float, ...], ...]
    realise: Callable[[np.ndarray], Realisation]
    caps: tuple[str, ...] = ()


def _fopdt(p: np.ndarray) -> Realisation:
    k, _, tc = p
    return np.array([[-1.0 / tc]]), np.array([[k / tc]]), np.array([[1.0]])


def _sopdt(p: np.ndarray) -> Realisation:
    k, _, w, zeta = p
    return (np.array([[0.0, 1.0], [-w * w, -2.0 * zeta * w]]), np.array([[0.0], [k * w * w]]),
            np.array([[1.0, 0.0]]))


def _sopdt_zero(p: np.ndarray) -> Realisation:
    k, _, w, zeta, tz = p
    return (np.array([[0.0, 1.0], [-w * w, -2.0 * zeta * w]]), np.array([[0.0], [k * w * w]]),
            np.array([[1.0, tz]]))


#: Bounds: gains within a factor 5 of 1; dead times up to 1 s and lags from 2 ms to 3 s (the inner
#: loops of a small UAV answer in 0.1-0.5 s); natural frequencies 0.5-100 rad/s and damping 0.05-5, so
#: that two real poles are at most about a factor 100 apart and none is faster than about 1000 rad/s:
#: faster poles cannot be told from dead time in 120 Hz data (Nyquist 377 rad/s), and would make the
#: realisation needlessly stiff for whoever integrates it. The damping's upper bound is such a cap (``caps``):
#: at zeta = 5 the poles are real, 98 times apart, and the faster one trades with the dead time, so a fit
#: that reaches it is a well-defined model whose validation VAF says how good it is. It is how the data ask
#: for a first-order lag (``sopdt``; the selection then keeps the simpler ``fopdt`` unless the validation
#: gains clearly) or a first-order lag-lead with dead time (``sopdt_zero``: the Aerosonde's vertical axis,
#: whose slow pole near 1 rad/s and zero at 1.3 rad/s carry 0.05 s of phase delay in the formation band that
#: a first-order lag misses; :mod:`cosim.flight.identify`). Every other bound reached is flagged ``at_bound``.
FOPDT = ModelKind("fopdt", ("gain", "dead_time_s", "time_constant_s"), (0.2, 0.0, 0.002), (5.0, 1.0, 3.0),
                  ((1.0, 0.02, 0.05), (1.0, 0.1, 0.1), (1.0, 0.2, 0.3)), _fopdt)
SOPDT = ModelKind("sopdt", ("gain", "dead_time_s", "natural_frequency_rad_s", "damping"),
                  (0.2, 0.0, 0.5, 0.05), (5.0, 1.0, 100.0, 5.0),
                  ((1.0, 0.0, 10.0, 0.7), (1.0, 0.1, 10.0, 0.7), (1.0, 0.05, 20.0, 1.0), (1.0, 0.05, 4.0, 0.5)),
                  _sopdt, caps=("damping",))
#: The zero's time constant T_z in [-2, 5] s (negative: a non-minimum-phase zero).
SOPDT_ZERO = ModelKind("sopdt_zero", ("gain", "dead_time_s", "natural_frequency_rad_s", "damping", "zero_time_s"),
                       (0.2, 0.0, 0.5, 0.05, -2.0), (5.0, 1.0, 100.0, 5.0, 5.0),
                       ((1.0, 0.05, 10.0, 0.7, 0.0), (1.0, 0.05, 3.0, 1.0, 0.5), (1.0, 0.1, 2.0, 0.5, 0.3),
                        (1.0, 0.08, 3.0, 2.0, 1.0)), _sopdt_zero, caps=("damping",))
#: The families in order of complexity (the selection in :mod:`cosim.flight.identify` relies on it).
MODELS: dict[str, ModelKind] = {m.name: m for m in (FOPDT, SOPDT, SOPDT_ZERO)}


def _bandpass(p: np.ndarray) -> Realisation:
    k, _, w, zeta = p
    return (np.array([[0.0, 1.0], [-w * w, -2.0 * zeta * w]]), np.array([[0.0], [w * w]]),
            np.array([[0.0, k]]))


#: The response of one axis to another axis's command (:mod:`cosim.flight.identify`, couplings):
#: ``K w^2 s e^{-theta s} / (s^2 + 2 zeta w s + w^2)``, a band-pass of either sign (no static gain: in steady
#: flight guidance holds each axis to its own command); K (s) scales it, |H(j w)| = K w / (2 zeta).
BANDPASS = ModelKind("bandpass", ("gain", "dead_time_s", "natural_frequency_rad_s", "damping"),
                     (-5.0, 0.0, 0.2, 0.05), (5.0, 1.0, 100.0, 5.0),
                     tuple((sign * 0.1, 0.05, w, 0.8) for sign in (-1.0, 1.0) for w in (1.0, 5.0)), _bandpass,
                     caps=("damping",))
#: Every family by name.
KINDS: dict[str, ModelKind] = {**MODELS, BANDPASS.name: BANDPASS}


def held_input_map(a: np.ndarray, b: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """(e^{A tau}, int_0^tau e^{A s} ds B) from one matrix exponential of the block matrix [[A, B], [0, 0]]:
    x' = A x + B u over tau with u held; ``a`` ``(n, n)``, ``b`` ``(n, m)``."""
    import scipy.linalg

    n = a.shape[0]
    m = np.zeros((n + b.shape[1], n + b.shape[1]))
    m[:n, :n] = a
    m[:n, n:] = b
    e = scipy.linalg.expm(m * tau)
    return e[:n, :n], e[:n, n:]


def step_average_filter(a: np.ndarray, b: np.ndarray, c: np.ndarray, dead_time_s: float,
                        dt_s: float) -> tuple[np.ndarray, np.ndarray, int]:
    """The exact discrete filter from a held input to the step-averaged output (module docstring).

    Parameters
    ----------
    a, b, c:
        Realisation ``(n, n)``, ``(n, 1)``, ``(1, n)`` of the model without its dead time.
    dead_time_s:
        Dead time theta >= 0 (s).
    dt_s:
        Step h (s).

    Returns
    -------
    num, den:
        Filter coefficients in z^-1 for :func:`scipy.signal.lfilter`, applied to w[k] = u[k - d].
    d:
        Whole steps of the dead time.
    """
    import scipy.signal

    n = a.shape[0]
    aa = np.zeros((n + 1, n + 1))
    aa[:n, :n] = a
    aa[n, :n] = c[0]
    ba = np.zeros((n + 1, 1))
    ba[:n] = b
    d, f = _split_delay(dead_time_s, dt_s)
    ad, _ = held_input_map(aa, ba, dt_s)
    _, g_late = held_input_map(aa, ba, f * dt_s)
    e_rest, g_rest = held_input_map(aa, ba, (1.0 - f) * dt_s)
    b_prev, b_now = e_rest @ g_late, g_rest
    ca = np.zeros((1, n + 1))
    ca[0, n] = 1.0 / dt_s
    zero = np.zeros((1, 1))
    num_now, den = scipy.signal.ss2tf(ad, b_now, ca, zero)
    num_prev, _ = scipy.signal.ss2tf(ad, b_prev, ca, zero)
    num = np.zeros(den.size + 1)
    num[:-1] += num_now[0]
    num[1:] += num_prev[0]
    # y[k] = z[k] - z[k-1]: the step average over [t_{k-1}, t_k]
    return np.convolve(num, [1.0, -1.0]), den, d


def _split_delay(dead_time_s: float, dt_s: float) -> tuple[int, float]:
    """theta = (d + f) h: whole steps d and the fraction 0 <= f < 1."""
    steps = dead_time_s / dt_s
    d = int(np.floor(steps + 1e-12))
    return d, min(max(steps - d, 0.0), 1.0)


def _phi1(x: np.ndarray) -> np.ndarray:
    """(e^x - 1) / x, complex, with its series near 0."""
    small = np.abs(x) < 1e-4
    xs = np.where(small, 1.0, x)
    return np.where(small, 1.0 + x / 2.0 + x * x / 6.0, np.expm1(xs) / xs)


def _phi2(x: np.ndarray) -> np.ndarray:
    """(e^x - 1 - x) / x^2, complex, with its series near 0."""
    small = np.abs(x) < 1e-3
    xs = np.where(small, 1.0, x)
    return np.where(small, 0.5 + x / 6.0 + x * x / 24.0, (np.expm1(xs) - xs) / (xs * xs))


#: Above this condition number of A's eigenvector matrix the modal path gives way to the matrix exponential.
MODAL_COND_MAX = 1e8


def _poly(roots: np.ndarray) -> np.ndarray:
    """Coefficients of prod (1 - r z^-1) in powers of z^-1 (np.poly without its eigenvalue machinery)."""
    out = np.ones(1, dtype=complex)
    for r in roots:
        out = np.convolve(out, [1.0, -r])
    return out


def _simulate_modal(lam: np.ndarray, vecs: np.ndarray, b: np.ndarray, c: np.ndarray, f: float, w: np.ndarray,
                    dt_s: float) -> np.ndarray:
    """The exact step averages in modal coordinates (A = V diag(lam) V^-1).

    Mode i: xi' = lam xi + b_i w(t), with the delayed input w[k-1] for the first f h of step k and w[k]
    for the rest, so xi[k+1] = mu xi[k] + e^{lam (1-f) h} Gamma(f h) w[k-1] + Gamma((1-f) h) w[k]; the step
    average of c_i xi over step k is (J_x xi[k] + J_prev w[k-1] + J_now w[k]) / h, the integrals of
    e^{lam s} written through phi1 and phi2 (closed forms of the map the matrix-exponential path
    evaluates). The modes are summed over the common denominator prod (1 - mu_i z^-1) into one real
    filter."""
    import scipy.signal

    h, t1, t2 = dt_s, f * dt_s, (1.0 - f) * dt_s
    bm = np.linalg.solve(vecs, b[:, 0].astype(complex))
    cm = c[0] @ vecs
    g1, g2 = t1 * _phi1(lam * t1), t2 * _phi1(lam * t2)  # Gamma(f h) / b_i, Gamma((1 - f) h) / b_i
    mu = np.exp(lam * h)
    j_x = h * _phi1(lam * h)
    direct = np.array([np.sum(cm * t2 * t2 * _phi2(lam * t2) * bm),
                       np.sum(cm * (t1 * t1 * _phi2(lam * t1) + g2 * g1) * bm)])  # on w[k], w[k-1]
    den = _poly(mu)
    num = np.convolve(direct, den)
    for i in range(lam.size):
        modal = cm[i] * j_x[i] * bm[i] * np.array([0.0, g2[i], np.exp(lam[i] * t2) * g1[i]])
        num += np.convolve(modal, _poly(np.delete(mu, i)))
    return scipy.signal.lfilter(num.real, den.real, w) / h


def simulate(a: np.ndarray, b: np.ndarray, c: np.ndarray, dead_time_s: float, u: np.ndarray,
             dt_s: float) -> np.ndarray:
    """Step averages of the output of x' = A x + B u(t - theta), y = C x, from rest.

    Evaluated in modal coordinates (about 0.2 ms for 7000 samples; a fit calls this hundreds of times),
    or through :func:`step_average_filter` when A is defective or nearly so (repeated poles).

    Parameters
    ----------
    a, b, c:
        Realisation ``(n, n)``, ``(n, 1)``, ``(1, n)``.
    dead_time_s:
        Dead time theta (s).
    u:
        ``(N,)`` input, u[k] held over [k h, (k + 1) h); zero before k = 0.
    dt_s:
        Step h (s).

    Returns
    -------
    ``(N,)`` array: element k is the mean of y over [k h, (k + 1) h) -- the quantity
    (v[k + 1] - v[k]) / h of a recorded v with v' = y.
    """
    u = np.asarray(u, dtype=float)
    d, f = _split_delay(dead_time_s, dt_s)
    w = np.zeros(u.size + 1)  # w[k] = u[k - d]; one extra sample gives the average over the last step
    m = max(0, min(u.size, w.size - d))
    w[d:d + m] = u[:m]
    lam, vecs = np.linalg.eig(a)
    if np.linalg.cond(vecs) < MODAL_COND_MAX:
        return _simulate_modal(lam, vecs, b, c, f, w[:-1], dt_s)
    import scipy.signal

    num, den, _ = step_average_filter(a, b, c, dead_time_s, dt_s)
    return scipy.signal.lfilter(num, den, w)[1:]


#: A richer model is worth it when it leaves at most this share of the simpler one's unexplained variance.
UNEXPLAINED_SHARE = 0.75


def clearly_better(vaf_richer: float, vaf_simpler: float) -> bool:
    """Whether the richer model's VAF leaves at most :data:`UNEXPLAINED_SHARE` of what the simpler one leaves
    unexplained (the identification's selection rule, for the model kinds, the surface authority and the
    couplings, whose simpler model is none: VAF 0)."""
    return 1.0 - vaf_richer <= UNEXPLAINED_SHARE * (1.0 - vaf_simpler)


def vaf(measured: np.ndarray, predicted: np.ndarray) -> float:
    """Variance accounted for, 1 - var(measured - predicted) / var(measured) (1 is a perfect fit)."""
    measured = np.asarray(measured, dtype=float)
    spread = float(np.var(measured))
    if not spread > 0:
        raise InputError("measured", "a constant record", "a record with a non-zero variance")
    return 1.0 - float(np.var(measured - np.asarray(predicted, dtype=float))) / spread


@dataclass(frozen=True)
class Fit:
    """A fitted model: its family, the parameters by name, and the VAF on the fit samples."""

    kind: str
    params: dict[str, float]
    vaf_fit: float
    at_bound: bool

    def predict(self, u: np.ndarray, dt_s: float) -> np.ndarray:
        """The model's step-averaged response ``(N,)`` to the held input ``u`` ``(N,)`` (:func:`simulate`)."""
        kind = KINDS[self.kind]
        p = np.array([self.params[name] for name in kind.params])
        a, b, c = kind.realise(p)
        return simulate(a, b, c, self.params["dead_time_s"], u, dt_s)


def fit(kind: ModelKind | str, u: np.ndarray, y: np.ndarray, dt_s: float, mask: np.ndarray) -> Fit:
    """Least-squares fit of one model family to a record (module docstring).

    Parameters
    ----------
    kind:
        The family (:data:`MODELS` key or object).
    u:
        ``(N,)`` held input (deviation from the trim; zero before the excitation).
    y:
        ``(N,)`` measured step-averaged output, aligned with ``u`` (y[k] over [t_k, t_k + h)).
    dt_s:
        Step h (s).
    mask:
        ``(N,)`` bool, the samples the cost function uses.

    Returns
    -------
    :class:`Fit` with the best of the local optima from :attr:`ModelKind.starts`.
    """
    import scipy.optimize

    kind = MODELS[kind] if isinstance(kind, str) else kind
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    mask = np.asarray(mask, dtype=bool)
    if u.shape != y.shape or u.shape != mask.shape or u.ndim != 1:
        raise InputError("record", (u.shape, y.shape, mask.shape), "u, y and mask of one shape (N,)")
    if mask.sum() <= len(kind.params):
        raise InputError("mask", int(mask.sum()), f"more fit samples than the {len(kind.params)} parameters")
    lower, upper = np.array(kind.lower), np.array(kind.upper)
    y_fit = y[mask]

    def residual(p: np.ndarray) -> np.ndarray:
        a, b, c = kind.realise(p)
        return simulate(a, b, c, p[1], u, dt_s)[mask] - y_fit

    best = None
    for start in kind.starts:
        res = scipy.optimize.least_squares(residual, np.clip(start, lower, upper), bounds=(lower, upper),
                                           x_scale="jac", xtol=1e-10, ftol=1e-10)
        if best is None or res.cost < best.cost:
            best = res
    p = best.x
    tol = 1e-6 * (upper - lower)
    capped = np.array([name in kind.caps for name in kind.params])
    at_bound = bool(np.any(((p - lower < tol) | ((upper - p < tol) & ~capped))[2:]))
    params = {name: float(v) for name, v in zip(kind.params, p, strict=True)}
    return Fit(kind.name, params, vaf(y_fit, y_fit + residual(p)), at_bound)


def frequency_response(a: np.ndarray, b: np.ndarray, c: np.ndarray, dead_time_s: float,
                       omega_rad_s: np.ndarray) -> np.ndarray:
    """H(j w) = C (j w I - A)^-1 B e^{-j w theta} of a realisation, ``omega_rad_s.shape`` complex values."""
    omega = np.asarray(omega_rad_s, dtype=float)
    eye = np.eye(a.shape[0])
    flat = np.array([(c @ np.linalg.solve(1j * w * eye - a, b))[0, 0] for w in omega.ravel()])
    return (flat * np.exp(-1j * omega.ravel() * dead_time_s)).reshape(omega.shape)
