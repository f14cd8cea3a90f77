"""Exact constant-delay stability of ``x' = A0 x + A1 x(t - tau)`` (THEORY.md section 4).

Two independent methods:

* :func:`delay_crossings` / :func:`exact_margin` -- imaginary-axis crossings. A root ``s = jw`` exists
  for some delay iff ``(jw I - A0) v = z A1 v`` has a finite eigenvalue ``z`` with ``|z| = 1``; it
  occurs at the delays ``tau = ((-arg z) mod 2 pi + 2 pi k) / w``. With ``E = A0 + A1`` Hurwitz the
  system is stable for every constant delay below the smallest such ``tau`` (the margin), and for every
  constant delay when there is no crossing (margin ``math.inf``).
* :func:`rightmost_roots` -- spectral (pseudospectral collocation) discretisation of the infinitesimal
  generator on a Chebyshev grid of ``[-tau, 0]`` (Breda, Maset, Vermiglio, SIAM J. Sci. Comput. 2005),
  whose rightmost eigenvalues converge spectrally to the characteristic roots; each is then refined by
  Newton's method on ``det(s I - A0 - A1 exp(-s tau)) = 0``.

Frequencies in rad/s, delays in s, roots in 1/s.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.linalg
from scipy.optimize import minimize_scalar


@dataclass(frozen=True)
class Crossing:
    """One imaginary-axis crossing: root ``j * omega`` at delay ``tau_s`` (smallest of its branch)."""

    omega: float
    tau_s: float
    z: complex


def _finite(alpha: np.ndarray, beta: np.ndarray) -> np.ndarray:
    """Finite generalised eigenvalues ``alpha / beta`` (infinite ones dropped)."""
    keep = np.abs(beta) > 1e-11 * np.maximum(np.abs(alpha), 1.0)
    return alpha[keep] / beta[keep]


class Pencil:
    """The finite eigenvalues ``z`` of ``L(w) v = z R(w) v``, at one frequency or on a whole grid.

    Parameters
    ----------
    matrices : callable
        ``ws -> (L, R)`` for an array of ``k`` frequencies (rad/s): ``L`` of shape ``(k, m, m)``, ``R`` of shape
        ``(k, m, m)`` or ``(m, m)`` (the same at every frequency), complex.

    Notes
    -----
    At one frequency (``pencil(w)``, the refinements) the generalised eigenproblem is solved as it stands (QZ,
    infinite eigenvalues dropped by :func:`_finite`). On a grid (:meth:`on_grid`, the scan) it is solved as the
    standard problem ``L^-1 R v = nu v``, ``z = 1 / nu``, for all frequencies in one batched call: the scan is
    thousands of small problems, and scipy's per-call overhead was most of a margin's time. A grid on which some
    ``L(w)`` is singular falls back to the generalised form.
    """

    def __init__(self, matrices: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]):
        self.matrices = matrices

    def __call__(self, w: float) -> np.ndarray:
        left, right = self.matrices(np.array([float(w)]))
        right = right if right.ndim == 2 else right[0]
        al, be = scipy.linalg.eig(left[0], right, right=False, homogeneous_eigvals=True)
        return _finite(al, be)

    def on_grid(self, ws: np.ndarray) -> list[np.ndarray]:
        """The finite ``z`` at each frequency of ``ws`` (a list of arrays: their number can differ)."""
        left, right = self.matrices(np.asarray(ws, dtype=float))
        try:
            nu = np.linalg.eigvals(np.linalg.solve(left, np.broadcast_to(right, left.shape)))
        except np.linalg.LinAlgError:
            return [self(w) for w in ws]
        # nu = 0 is an infinite z (the scalar form's |beta| <= 1e-11 |alpha|)
        return [1.0 / v[np.abs(v) > 1e-11] for v in nu]


def _on_grid(zs: Callable[[float], np.ndarray], ws: np.ndarray) -> list[np.ndarray]:
    """``zs`` at every frequency of ``ws``: batched when ``zs`` can (:meth:`Pencil.on_grid`)."""
    batched = getattr(zs, "on_grid", None)
    return batched(ws) if batched is not None else [zs(w) for w in ws]


def generic_pencil(a0: np.ndarray, a1: np.ndarray) -> Pencil:
    """``w -> finite z`` with ``(jw I - A0) v = z A1 v`` (size ``m x m``)."""
    a0 = np.asarray(a0, dtype=float)
    a1 = np.asarray(a1, dtype=complex)
    eye = np.eye(a0.shape[0])
    return Pencil(lambda ws: (1j * ws[:, None, None] * eye - a0, a1))


class _RegularConsensus:
    """The consensus pencil of a regular graph: ``z = (k - mu(w)) / lambda`` for each nonzero eigenvalue
    ``lambda`` of A (:func:`consensus_pencil`)."""

    def __init__(self, lam: np.ndarray, kval: float, gamma: float):
        self.lam, self.kval, self.gamma = lam, kval, gamma

    def __call__(self, w: float) -> np.ndarray:
        return self.on_grid(np.array([float(w)]))[0]

    def on_grid(self, ws: np.ndarray) -> list[np.ndarray]:
        mu = ws * ws / (1.0 + 1j * self.gamma * ws)
        return list((self.kval - mu[:, None]) / self.lam[None, :])


def consensus_pencil(adjacency: np.ndarray, alpha: float, gamma: float) -> Pencil | _RegularConsensus:
    """The same ``z`` for the consensus error system from an ``n x n`` pencil instead of ``2n x 2n``.

    ``det(s^2 I + (1 + gamma s)(K - z A)) = 0`` with ``K = D + alpha I`` (Schur complement), so at
    ``s = jw``: ``(K - mu I) v = z A v`` with ``mu = w^2 / (1 + j gamma w)``.
    """
    adj = np.asarray(adjacency, dtype=float)
    degrees = adj.sum(axis=1)
    if np.allclose(degrees, degrees[0], rtol=0, atol=1e-12 * max(1.0, float(degrees[0]))):
        # a regular graph: K = k I, so z = (k - mu) / lambda for each nonzero eigenvalue lambda of A -- O(n) a
        # frequency instead of an n x n generalised eigenproblem (complete:200 took minutes)
        lam = np.linalg.eigvalsh(adj)
        lam = lam[np.abs(lam) > 1e-12 * max(1.0, float(np.max(np.abs(lam))))]
        return _RegularConsensus(lam, float(degrees[0]) + alpha, gamma)
    k = np.diag(degrees + alpha)
    eye = np.eye(adj.shape[0])
    adj_c = adj.astype(complex)

    def matrices(ws: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mu = ws * ws / (1.0 + 1j * gamma * ws)
        return k - mu[:, None, None] * eye, adj_c

    return Pencil(matrices)


def _count_inside(z: np.ndarray) -> int:
    return int(np.count_nonzero(np.abs(z) < 1.0))


def _on_circle(z: np.ndarray, tol: float = 1e-7) -> list[complex]:
    """Every eigenvalue on the unit circle at a crossing frequency: several may cross at the same w
    (e.g. ``z`` and ``-z`` for a bipartite graph), each with its own delay."""
    gap = np.abs(np.abs(z) - 1.0)
    hits = [complex(v) for v in z[gap <= tol]]
    return hits or [complex(z[np.argmin(gap)])]


def _gap(zs: Callable[[float], np.ndarray], w: float) -> float:
    z = zs(w)
    return float(np.min(np.abs(np.abs(z) - 1.0))) if z.size else math.inf


def _tau_of(w: float, z: complex) -> float:
    return float(np.mod(-np.angle(z), 2 * np.pi) / w)


def _crossings_from(zs: Callable[[float], np.ndarray], w_max: float, points: int) -> list[Crossing]:
    """Scan ``w`` on a log grid; locate changes of the number of ``|z| < 1`` (transversal crossings)
    and near-zero local minima of ``min | |z| - 1 |`` (tangential ones), then refine."""
    # down to 1e-5 rad/s whatever w_max: a stiff lag (a fast actuator) makes w_max large while the loop's
    # crossings stay near its own slow modes (measured: w_max 1e8, crossing at 1.8 rad/s, missed from 1e2 up)
    grid = np.geomspace(min(w_max * 1e-6, 1e-5), w_max, points)
    zlist = _on_grid(zs, grid)
    counts = np.array([_count_inside(z) for z in zlist])
    gaps = np.array([np.min(np.abs(np.abs(z) - 1.0)) if z.size else np.inf for z in zlist])
    found: list[tuple[float, complex]] = []
    for i in np.nonzero(counts[1:] != counts[:-1])[0]:
        lo, hi = grid[i], grid[i + 1]
        c_lo = counts[i]
        for _ in range(60):  # bisection on the count: robust, no eigenvalue tracking needed
            mid = 0.5 * (lo + hi)
            if _count_inside(zs(mid)) == c_lo:
                lo = mid
            else:
                hi = mid
            if hi - lo <= 1e-13 * hi:
                break
        w = 0.5 * (lo + hi)
        found += [(w, z) for z in _on_circle(zs(w))]
    for i in range(1, len(grid) - 1):
        if gaps[i] <= gaps[i - 1] and gaps[i] <= gaps[i + 1] and gaps[i] < 1e-2:
            res = minimize_scalar(
                lambda w: _gap(zs, w), bounds=(grid[i - 1], grid[i + 1]), method="bounded", options={"xatol": 1e-12}
            )
            if res.fun < 1e-7 and not any(abs(res.x - w0) < 1e-6 * w0 for w0, _ in found):
                found += [(float(res.x), z) for z in _on_circle(zs(res.x), max(1e-7, 10 * res.fun))]
    out = [Crossing(omega=w, tau_s=_tau_of(w, z), z=z) for w, z in found]
    return sorted(out, key=lambda c: c.tau_s)


def _w_max(a0: np.ndarray, a1: np.ndarray) -> float:
    # j w is an eigenvalue of A0 + z A1 with |z| = 1, hence w <= ||A0|| + ||A1||.
    return float(np.linalg.norm(a0, 2) + np.linalg.norm(a1, 2)) * 1.01 + 1e-9


def delay_crossings(a0: np.ndarray, a1: np.ndarray, points: int = 3000, pencil=None) -> list[Crossing]:
    """All imaginary-axis crossings ``(omega > 0, tau, z)`` of the characteristic roots, by increasing tau.

    Args:
        a0, a1: ``(m, m)`` system matrices.
        points: log-spaced frequency grid size on ``[min(1e-6 w_max, 1e-5), w_max]`` before refinement.
        pencil: optional faster ``w -> z`` map with the same eigenvalues (e.g. :func:`consensus_pencil`).
    """
    a0 = np.asarray(a0, dtype=float)
    a1 = np.asarray(a1, dtype=float)
    zs = pencil if pencil is not None else generic_pencil(a0, a1)
    return _crossings_from(zs, _w_max(a0, a1), points)


def exact_margin(a0: np.ndarray, a1: np.ndarray, points: int = 3000, pencil=None) -> float:
    """Exact constant-delay margin (s): stable for every constant ``tau`` in ``[0, margin)``.

    ``0.0`` when ``E = A0 + A1`` is not Hurwitz; ``math.inf`` when no root ever reaches the axis.
    """
    return first_crossing(a0, a1, points, pencil)[0]


def first_crossing(a0: np.ndarray, a1: np.ndarray, points: int = 3000, pencil=None) -> tuple[float, Crossing | None]:
    """:func:`exact_margin` and the crossing that sets it (None when the margin is 0 or infinite)."""
    a0 = np.asarray(a0, dtype=float)
    a1 = np.asarray(a1, dtype=float)
    if np.max(np.linalg.eigvals(a0 + a1).real) >= 0:
        return 0.0, None
    cr = delay_crossings(a0, a1, points=points, pencil=pencil)
    return (cr[0].tau_s, cr[0]) if cr else (math.inf, None)


def min_crossing_singular_value(a0: np.ndarray, a1: np.ndarray, w_points: int = 400, theta_points: int = 181):
    """``min over w >= 0, theta of sigma_min(j w I - A0 - A1 exp(-j theta))``: a positive value proves
    that no characteristic root crosses the imaginary axis for any constant delay (grid + local refinement).

    Returns ``(sigma_min, w, theta)``.
    """
    from scipy.optimize import minimize

    a0 = np.asarray(a0, dtype=float)
    a1 = np.asarray(a1, dtype=float)
    eye = np.eye(a0.shape[0])

    def smin(x: np.ndarray) -> float:
        w, th = x
        return float(np.linalg.svd(1j * w * eye - a0 - a1 * np.exp(-1j * th), compute_uv=False)[-1])

    ws = np.linspace(0.0, _w_max(a0, a1), w_points)
    ths = np.linspace(-np.pi, np.pi, theta_points)
    vals = np.array([[smin(np.array([w, t])) for t in ths] for w in ws])
    i, j = np.unravel_index(np.argmin(vals), vals.shape)
    res = minimize(smin, np.array([ws[i], ths[j]]), method="Nelder-Mead", options={"xatol": 1e-9, "fatol": 1e-12})
    best = min((res.fun, *res.x), (vals[i, j], ws[i], ths[j]))
    return float(best[0]), float(best[1]), float(best[2])


# ----- rightmost characteristic roots -------------------------------------------------------------


def _cheb(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Chebyshev points ``x_j = cos(j pi / n)`` and the differentiation matrix (Trefethen, Spectral
    Methods in MATLAB, 2000, programme cheb)."""
    x = np.cos(np.pi * np.arange(n + 1) / n)
    c = np.ones(n + 1)
    c[0] = c[-1] = 2.0
    c *= (-1.0) ** np.arange(n + 1)
    dx = x[:, None] - x[None, :]
    d = np.outer(c, 1.0 / c) / (dx + np.eye(n + 1))
    d -= np.diag(d.sum(axis=1))
    return x, d


def collocation_matrix(a0: np.ndarray, a1: np.ndarray, tau: float, degree: int) -> np.ndarray:
    """The ``m (N + 1)`` square discretised generator of ``x' = A0 x + A1 x(t - tau)``."""
    m = a0.shape[0]
    _x, d = _cheb(degree)
    d_theta = d * (2.0 / tau)  # theta = tau (x - 1) / 2 maps [-1, 1] to [-tau, 0]; theta_0 = 0, theta_N = -tau
    big = np.kron(d_theta, np.eye(m))
    big[:m, :] = 0.0
    big[:m, :m] = a0
    big[:m, -m:] = a1
    return big


def _newton(a0: np.ndarray, a1: np.ndarray, tau: float, s0: complex, iters: int = 30) -> tuple[complex, bool]:
    """Newton on ``det M(s) = 0``, ``M(s) = s I - A0 - A1 exp(-s tau)``: step ``-1 / tr(M^-1 M')``."""
    eye = np.eye(a0.shape[0])
    s = complex(s0)
    for _ in range(iters):
        e = np.exp(-s * tau)
        m = s * eye - a0 - a1 * e
        dm = eye + tau * a1 * e
        try:
            tr = np.trace(np.linalg.solve(m, dm))
        except np.linalg.LinAlgError:
            return s, True  # exactly singular: s is a root
        if tr == 0:
            return s, False
        step = -1.0 / tr
        s += step
        if abs(step) <= 1e-13 * max(1.0, abs(s)):
            return s, True
    return s, False


def rightmost_roots(a0: np.ndarray, a1: np.ndarray, tau: float, count: int = 5, degree: int | None = None):
    """The ``count`` rightmost characteristic roots (with ``Im >= 0``) for constant delay ``tau`` (s).

    Returns a list of dicts ``{"real", "imag", "refined"}`` sorted by decreasing real part; ``refined``
    says Newton converged (else the collocation value is returned). ``tau = 0``: eigenvalues of ``A0 + A1``.
    """
    a0 = np.asarray(a0, dtype=float)
    a1 = np.asarray(a1, dtype=float)
    if tau <= 0:
        ev = np.linalg.eigvals(a0 + a1)
        roots = [(complex(v), True) for v in ev]
    else:
        deg = degree if degree is not None else int(min(60, max(24, 6 * tau * np.abs(np.linalg.eigvals(a0)).max())))
        ev = np.linalg.eigvals(collocation_matrix(a0, a1, tau, deg))
        ev = ev[ev.imag >= -1e-9]
        ev = ev[np.argsort(-ev.real)][: max(3 * count, count + 4)]
        roots = []
        for v in ev:
            r, ok = _newton(a0, a1, tau, v)
            if not ok or abs(r - v) > 0.1 * max(1.0, abs(v)):
                r, ok = complex(v), False  # Newton wandered to another root: keep the spectral estimate
            roots.append((r, ok))
    uniq: list[tuple[complex, bool]] = []
    for r, ok in roots:
        r = complex(r.real, abs(r.imag)) if abs(r.imag) > 1e-9 else complex(r.real, 0.0)
        if not any(abs(r - u) < 1e-7 * max(1.0, abs(r)) for u, _ in uniq):
            uniq.append((r, ok))
    uniq.sort(key=lambda t: -t[0].real)
    return [{"real": float(r.real), "imag": float(r.imag), "refined": bool(ok)} for r, ok in uniq[:count]]


def spectral_abscissa(a0: np.ndarray, a1: np.ndarray, tau: float) -> float:
    """Real part of the rightmost characteristic root for constant delay ``tau`` (1/s)."""
    return rightmost_roots(a0, a1, tau, count=1)[0]["real"]
