r"""The aircraft's loop with the identified couplings between its axes: the exact constant-delay margin.

:func:`cosim.stability.margin.loop_margin` takes the aircraft's loop axis by axis, each path axis with its own
identified response. The identification also finds couplings (:func:`cosim.flight.identify.fit_couplings`): on
the Aerosonde at 20 m/s a throttle change moves it vertically by 13 % of the command and a vertical command
moves it along track by 8 %. Two axes whose loops cross the imaginary axis at nearly the same frequency are
split by even such a small cycle: on complete:3 with alpha 0.2, gamma 0.3 and the 0.1 s lead, the along-track
and vertical loops cross at 1.88 and 1.70 rad/s, and with the couplings the continuous-time law's margin is
0.329 s where the axes alone give 0.477 s (``tests/test_coupled_margin.py``).

Method (frequency domain, continuous-time law, a shared constant delay on an ideal network). With the realised
accelerations a = G(s) u -- ``(3, 3)``: the identified responses on the diagonal (dead times included), each
coupling at (target, source) -- the error system of the n agents is

    s^2 Q = (G(s) kron M(s)) Q,   M(s) = -K c_own(s) + e^{-s tau} c_nb(s) A,

with K = diag(deg + alpha), A the weighted adjacency, c_nb = 1 + gamma s and c_own = 1 + (gamma + tau_L) s +
gamma tau_L s^2: the own state predicted ahead by the lead tau_L with the realised acceleration a = s^2 q, as in
:meth:`cosim.stability.loop.LoopDescription.local_model`. On the imaginary axis s = j w the delay enters only
through z = e^{-j w tau}, an eigenvalue of the pencil (s^2 I + c_own G kron K) v = z c_nb (G kron A) v; a root
crosses the axis where |z| = 1, at tau = -arg(z) / w (mod 2 pi / w), found by the crossing search of
:mod:`cosim.stability.spectrum`. The margin is the smallest such delay, provided the loop is stable without
network delay: the axes alone must be (their margins > 0), and the couplings must move no root across the axis
on the way, i.e. (s^2 I - (D + eps C) kron M_0(s)) v = 0 (D the diagonal of G, C the couplings, M_0 at
tau = 0) has no real eps in [0, 1] for any w (:func:`zero_delay_crossing`).

The sample-and-hold of the law is not included (:mod:`cosim.stability.sampled` lifts one axis at a time).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.linalg
from scipy.optimize import minimize_scalar

from cosim.stability.margin import ExactMargin
from cosim.stability.spectrum import Pencil, _crossings_from, _finite

AXES = ("along", "cross", "vertical")
#: Points of the frequency grid of the crossing searches.
GRID_POINTS = 1500
#: An eps within this of [0, 1] on the real line counts as a crossing at zero delay.
EPS_TOLERANCE = 1e-7


def transfer(lag, s):
    """``c (sI - a)^-1 b e^{-theta s}`` of a :class:`cosim.stability.loop.AxisLag` at the complex ``s`` (a
    scalar, or an array of shape ``(k,)``: the same shape out)."""
    s_arr = np.atleast_1d(np.asarray(s, dtype=complex))
    n = lag.a.shape[0]
    x = np.linalg.solve(s_arr[:, None, None] * np.eye(n) - lag.a, np.broadcast_to(lag.b[:, None], (len(s_arr), n, 1)))
    out = (x[:, :, 0] @ lag.c) * np.exp(-s_arr * lag.dead_time_s)
    return complex(out[0]) if np.ndim(s) == 0 else out


def response_matrix(lags: dict, couplings: tuple, s):
    """``(D, C)`` at ``s``, each ``(3, 3)`` (``(k, 3, 3)`` for an array of ``k`` values of ``s``): the axes' own
    responses (diagonal) and the couplings (a :class:`cosim.pointmass.Coupling` at (target, source)); G = D + C."""
    s_arr = np.atleast_1d(np.asarray(s, dtype=complex))
    d = np.zeros((len(s_arr), 3, 3), dtype=complex)
    c = np.zeros_like(d)
    for i, axis in enumerate(AXES):
        d[:, i, i] = transfer(lags[axis], s_arr)
    for cp in couplings:
        c[:, AXES.index(cp.target), AXES.index(cp.source)] += transfer(cp.lag, s_arr)
    return (d[0], c[0]) if np.ndim(s) == 0 else (d, c)


def _kron(g: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``kron(g[k], m)`` for each ``k``: ``(k, 3, 3)`` and ``(n, n)`` to ``(k, 3 n, 3 n)``."""
    k, p = g.shape[0], g.shape[1] * m.shape[0]
    return np.einsum("kij,ab->kiajb", g, m).reshape(k, p, p)


def _kron_each(g: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``kron(g[k], m[k])`` for each ``k``: ``(k, 3, 3)`` and ``(k, n, n)`` to ``(k, 3 n, 3 n)``."""
    k, p = g.shape[0], g.shape[1] * m.shape[1]
    return np.einsum("kij,kab->kiajb", g, m).reshape(k, p, p)


class CoupledLoop:
    """One invariant block of the aircraft's loop (module docstring): the block's ``kmat`` and ``adj``
    (:func:`cosim.stability.error_system.invariant_subspaces`; the whole graph's K and A are one block), the
    gain ``gamma``, the per-axis ``lags``, the ``couplings`` and the lead ``lead_s``."""

    def __init__(self, kmat: np.ndarray, adj: np.ndarray, gamma: float, lags: dict, couplings: tuple,
                 lead_s: float):
        self.kmat, self.adj = np.asarray(kmat, dtype=float), np.asarray(adj, dtype=float)
        self.gamma, self.lead, self.lags, self.couplings = float(gamma), float(lead_s), lags, tuple(couplings)

    def _terms(self, ws: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``s = j w``, ``D`` and ``C`` (``(k, 3, 3)``), ``c_own`` and ``c_nb`` at the ``k`` frequencies ``ws``."""
        s = 1j * np.asarray(ws, dtype=float)
        d, c = response_matrix(self.lags, self.couplings, s)
        c_own = 1 + (self.gamma + self.lead) * s + self.gamma * self.lead * s * s
        return s, d, c, c_own, 1 + self.gamma * s

    def delay_pencil(self) -> Pencil:
        """The pencil in z of the module docstring, at every s = j w."""
        eye = np.eye(3 * self.adj.shape[0])

        def matrices(ws: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            s, d, c, c_own, c_nb = self._terms(ws)
            g = d + c
            left = (s * s)[:, None, None] * eye + c_own[:, None, None] * _kron(g, self.kmat)
            return left, c_nb[:, None, None] * _kron(g, self.adj)

        return Pencil(matrices)

    def coupling_pencil(self) -> Pencil:
        """The finite eps with (s^2 I - (D + eps C) kron M_0) v = 0 at s = j w, tau = 0."""
        eye = np.eye(3 * self.adj.shape[0])

        def matrices(ws: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            s, d, c, c_own, c_nb = self._terms(ws)
            m0 = -c_own[:, None, None] * self.kmat + c_nb[:, None, None] * self.adj
            return (s * s)[:, None, None] * eye - _kron_each(d, m0), _kron_each(c, m0)

        return Pencil(matrices)

    def w_max(self) -> float:
        """A frequency beyond which no root of the loop lies on the imaginary axis for any delay: a root there
        needs w^2 <= ||G(jw)|| (||K|| |c_own| + ||A|| |c_nb|), and G rolls off. Doubled from the last grid
        frequency that fails the bound (up to 1e6 rad/s)."""
        nk, na = np.linalg.norm(self.kmat, 2), np.linalg.norm(self.adj, 2)
        ws = np.geomspace(1e-3, 1e6, 400)
        _, d, c, c_own, c_nb = self._terms(ws)
        fails = ws * ws <= np.linalg.norm(d + c, 2, axis=(1, 2)) * (nk * np.abs(c_own) + na * np.abs(c_nb))
        return 2.0 * float(ws[fails][-1]) if fails.any() else 2.0


def zero_delay_crossing(loop: CoupledLoop, w_max: float, points: int = GRID_POINTS) -> float | None:
    """A frequency (rad/s) at which turning the couplings on (eps from 0 to 1) puts a root of the loop without
    network delay on the imaginary axis, or None: a real eps in [0, 1] at some w, located by the local minima of
    its distance to the segment over a log grid, refined; and at w = 0, where a root passes through the origin
    when D(0) + eps C(0) is singular (M_0(0) = A - K is not: the pinning alpha > 0)."""

    pencil = loop.coupling_pencil()

    def to_segment(eps: np.ndarray) -> float:
        return float(np.min(np.abs(eps - np.clip(eps.real, 0.0, 1.0)))) if eps.size else math.inf

    def distance(w: float) -> float:
        return to_segment(pencil(w))

    d0, c0 = response_matrix(loop.lags, loop.couplings, 0.0)
    al, be = scipy.linalg.eig(d0, -c0, right=False, homogeneous_eigvals=True)
    eps0 = _finite(al, be)
    if np.any((np.abs(eps0.imag) < EPS_TOLERANCE) & (eps0.real >= -EPS_TOLERANCE) & (eps0.real <= 1 + EPS_TOLERANCE)):
        return 0.0
    grid = np.geomspace(1e-5, w_max, points)
    dist = np.array([to_segment(eps) for eps in pencil.on_grid(grid)])
    for i in range(1, len(grid) - 1):
        if dist[i] <= dist[i - 1] and dist[i] <= dist[i + 1]:
            res = minimize_scalar(distance, bounds=(grid[i - 1], grid[i + 1]), method="bounded",
                                  options={"xatol": 1e-12})
            if res.fun < EPS_TOLERANCE:
                return float(res.x)
    return None


def coupled_margin(topology, alpha: float, gamma: float, lags: dict, couplings: tuple, lead_s: float,
                   axes_margin_s: float) -> ExactMargin:
    """The exact constant-delay margin of the aircraft's loop with ``couplings`` (module docstring).

    Parameters
    ----------
    topology : Topology
    alpha, gamma : float
    lags : dict
        Axis name -> :class:`cosim.stability.loop.AxisLag`, the identified responses.
    couplings : tuple of cosim.pointmass.Coupling
    lead_s : float
        The lag compensation tau_L (s).
    axes_margin_s : float
        The margin of the same loop without the couplings (:func:`cosim.stability.margin.loop_margin`, s; inf:
        none): 0 says an axis is unstable without delay, anything else that the axes alone are stable there,
        the starting point of the zero-delay check.
    """
    label = ("shared constant delay; continuous-time law; the aircraft's identified responses and the couplings "
             "between the axes (" + ", ".join(f"{c.source}->{c.target}" for c in couplings) + ")")
    method = "crossing frequencies of the three-axis frequency-dependent pencil (cosim.stability.coupled)"
    from cosim.stability.error_system import invariant_subspaces

    if axes_margin_s == 0.0:
        return ExactMargin(0.0, False, label, "an axis is unstable without network delay")
    best, where = math.inf, None
    for sub in invariant_subspaces(topology, alpha):
        block = CoupledLoop(sub.k, sub.a, gamma, lags, couplings, lead_s)
        w_max = block.w_max()
        w0 = zero_delay_crossing(block, w_max) if couplings else None
        if w0 is not None:
            return ExactMargin(0.0, False, label, "the couplings put a root on the imaginary axis without network "
                                                   "delay", {"omega_rad_s": w0, "axis": "coupled"})
        for cr in _crossings_from(block.delay_pencil(), w_max, GRID_POINTS):
            if cr.tau_s < best:
                best, where = cr.tau_s, {"omega_rad_s": float(cr.omega), "axis": "coupled"}
    return ExactMargin(best, False, label, method, where)
