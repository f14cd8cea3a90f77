r"""A certified region of attraction of the delayed consensus loop under acceleration saturation.

The aircraft cannot realise any virtual acceleration: the point-mass envelope clips each agent's command
to a box per path axis (:class:`cosim.pointmass.PointMassEnvelope`). With the saturation the loop is no longer
globally stable in any provable sense, and what a user needs to know before flying is whether the
scenario's initial formation error lies in a region from which convergence is guaranteed (THEORY.md 6).

Loop. Per axis the ideal double-integrator loop (continuous law, ideal network, one shared delay,
compensated law: :meth:`cosim.stability.loop.LoopDescription.systems`) is ``x' = A_f x + B u`` with
x = (qbar, pbar) ``(2n,)``, ``A_f = [[0, I], [0, 0]]``, ``B = [0; I]``, and the law
``v = K0 x(t) + K1 x(t - tau(t))`` (K0 the own terms, K1 the neighbour terms). The realised command is
``u = sat(v) = v - psi(v)`` with the dead zone psi, clipped per agent to [-u0, u0]; so

    x' = A x + Ad x(t - tau) - B psi(v),   A = A_f + B K0,   Ad = B K1.

An asymmetric box [lo, hi] (lo < 0 < hi) is replaced by its symmetric inner box u0 = min(-lo, hi): a
command inside the inner box is never clipped by the real one, so every bound below holds (sound, and the
price is the asymmetry).

Generalised sector condition (Tarbouriech, Garcia, Gomes da Silva, Queinnec, *Stability and Stabilization
of Linear Systems with Saturating Actuators*, Springer 2011, Lemma 1.6): for any w with
``|v_i - w_i| <= u0`` and any diagonal T > 0, ``psi(v)' T (psi(v) - w) <= 0``. With ``w = G0 x + G1 x(t - tau)``
the condition holds wherever ``|(K0 - G0)_i x + (K1 - G1)_i x(t - tau)| <= u0``.

Functional (Jensen + reciprocally convex; Park, Ko, Jeong, Automatica 2011; Fridman 2014), delay in [0, d]
with tau' <= rho (the Q term only then; without a rate bound Q = 0 and nothing depends on tau')::

    V = x'Px + int_{t-d}^t x'Sx + int_{t-tau}^t x'Qx + d int_{-d}^0 int_{t+s}^t x''Rx'.

With zeta = (x, x(t - tau), x(t - d), psi), ``V' - 2 psi'T(psi - w) <= zeta' Phi zeta``; the certificate is
``Phi <= -eps diag(P, P, P, T)``, P > 0, S, Q, R > 0, ``[[R, X], [X', R]] >= 0`` and the inclusion: every x
with x'Px <= 1 and every y with y'Py <= 1 give ``|(K0 - G0)_i x + (K1 - G1)_i y| <= u0``. By the triangle and
Cauchy-Schwarz inequalities it suffices that ``c0'P^-1 c0 / f + c1'P^-1 c1 / (1 - f) <= u0^2`` (c0, c1 the
rows of K0 - G0, K1 - G1; the split f in (0, 1]; f = 1 forces G1 = K1), one LMI per agent:
``[[f P, 0, c0'], [0, (1 - f) P, c1'], [c0, c1, u0^2]] >= 0``. The default f = 1 (the sector condition on
the current state alone) covered the most on the shipped scenarios' along-track axis: 0.57 % vs 0.47 / 0.36 %
for f = 0.5 / 0.25 (paper.toml), 20.4 % vs 16.9 / 13.2 % (lowgain_k3_designed.toml).

Why it is a region of attraction: if V(0) <= 1 and every history point satisfies x(s)'Px(s) <= 1, then while
the sector condition holds V decreases, so x(t)'Px(t) <= V(t) <= 1 and the delayed sample is either a history
point or an earlier state, both in the ellipsoid: the sector condition keeps holding, V' < 0 for every t and
x -> 0. So the initial history phi is covered when ``max(V(phi), max_s phi(s)'P phi(s)) <= 1``.

Initial history (``initial.history``): ``constant`` (x(s) = x0) or ``moving`` (straight flight,
x(s) = (I + s A_f) x0, x'(s) = A_f x0). Both give V(phi) = x0' N x0 in closed form (:func:`history_form`),
linear in the decision variables, so the LMI minimises it directly: the objective maximises the fraction
of the scenario's initial error that is certified (the largest s with s x0 covered is ``1 / sqrt(V)``,
V being homogeneous of degree 2 in the history).

The sector multiplier T = tau_s I times the gain G is bilinear; with Z = T G the LMI is linear for a fixed
tau_s, which is searched in unit steps of its logarithm and refined (golden section); every point of the
search is a certificate on its own, so a search cut short by the time budget gives a smaller region, never a
wrong one (:func:`certify_region` plans the solves from their predicted cost). The problem is homogeneous:
a box scaled by c gives every matrix / c^2 (the ellipsoid scaled by c), and V is quadratic in x0, so it is
solved once in units of the box and of |x0| (the solver's absolute tolerances then mean the same for every
box) and its values are scaled back before the verification, which works in SI units.

Not covered (``not_applicable`` with the reason): per-link delays, the velocity-predict and literal laws,
an accelerating reference, and the law's hold, packets and the aircraft's lags -- the region is that of the
reference's loop with the aircraft's acceleration box, clipped in the reference's path frame (the agents
fly near it); the speed envelope is not modelled. A solver status is never a certificate: the values are
re-checked by :func:`verify_region`, written separately (explicit selection matrices, and the inclusion
checked as the exact support-function bound, not the LMI).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cosim import interrupts
from cosim.errors import InputError
from cosim.stability.loop import LoopDescription

#: strictness of the derivative bound relative to the functional's own blocks
EPS_DECAY = 1e-4
#: strictness of P > 0, S, Q, R > 0 relative to trace(P) / m
EPS_POS = 1e-7
#: the inclusion LMI is imposed with this share of u0^2 (the verifier checks the exact bound with u0)
INCLUSION_SHRINK = 1.0 - 1e-6
#: log10 of tau_s u0^2 (the sector multiplier in units of the box): where the search starts, its unit step
#: and its range. On the shipped scenarios the best value sits just above the smallest feasible one, between
#: -1.2 and 0.03, and the objective grows about linearly in tau_s above it.
TAU_START = 0.0
TAU_STEP = 1.0
TAU_RANGE = (-4.0, 4.0)
#: width of the final bracket of log10(tau_s u0^2)
TAU_TOL = 0.05
#: solves per axis that a full search never exceeds (bracket, then golden section down to TAU_TOL: 10-14)
FULL_SEARCH_SOLVES = 20


@dataclass(frozen=True)
class SaturatedAxis:
    """One axis of the saturated loop: ``x' = A x + Ad x(t - tau) - B psi(K0 x + K1 x(t - tau))``.

    Attributes
    ----------
    a, ad : ndarray
        ``(m, m)``, m = 2n (Ad = 0 and ``delay_s = 0`` for an undelayed loop).
    b : ndarray
        ``(m, n)`` input matrix of the realised accelerations.
    k0, k1 : ndarray
        ``(n, m)`` the law's own and neighbour gains.
    kinematics : ndarray
        ``(m, m)`` A_f, the free motion (straight flight: x' = A_f x).
    delay_s : float
        d, the delay bound (s).
    rate : float or None
        rho (tau' <= rho < 1), or ``None`` without a rate bound.
    """

    a: np.ndarray
    ad: np.ndarray
    b: np.ndarray
    k0: np.ndarray
    k1: np.ndarray
    kinematics: np.ndarray
    delay_s: float
    rate: float | None

    @property
    def m(self) -> int:
        return self.a.shape[0]

    @property
    def n(self) -> int:
        return self.b.shape[1]

    @property
    def delayed(self) -> bool:
        return self.delay_s > 0


def applicability(loop: LoopDescription) -> str | None:
    """Why the region certificate cannot describe ``loop`` (``None`` when it can)."""
    if loop.lags is not None:
        return "the aircraft's lags are not modelled (double-integrator loop only)"
    if loop.law != "compensated":
        return f"the {loop.law} law is not covered (compensated law only)"
    if loop.per_link:
        return "per-link delays are not covered (one shared delay only)"
    if loop.semantics != "ideal" or loop.hold_s > 0 or loop.jitter_s > 0:
        return "packets, jitter and the law's hold are not covered (ideal network, continuous law only)"
    return None


def saturated_axis(loop: LoopDescription) -> SaturatedAxis:
    """The per-axis saturated system of a double-integrator loop (the axes are identical)."""
    system = loop.systems()[0]
    n = loop.n
    m = 2 * n
    a = np.asarray(system.a, dtype=float)
    kin = np.zeros((m, m))
    kin[:n, n:] = np.eye(n)
    b = np.vstack([np.zeros((n, n)), np.eye(n)])
    if not np.allclose(a[:n], kin[:n]):
        raise ValueError("not a double-integrator loop: the position rows are not q' = p")
    k0 = a[n:]  # the p' rows: the law's undelayed part (the free motion adds nothing there)
    if not system.channels:
        return SaturatedAxis(a, np.zeros((m, m)), b, k0, np.zeros((n, m)), kin, 0.0, 0.0)
    if len(system.channels) != 1 or len(system.channels[0].b_vertices) != 1:
        raise ValueError("one delay channel with a fixed matrix expected")
    ch = system.channels[0]
    ad = ch.matrices[0]
    # a constant delay or one in [h_min, h_max] lies in the class [0, h_max] (with its rate bound): sound
    return SaturatedAxis(a, ad, b, k0, ad[n:], kin, float(ch.h_max), ch.rate)


# ----- the initial history in the functional -------------------------------------------------------------------


def history_form(axis: SaturatedAxis, values: dict[str, np.ndarray], history: str):
    """``(N, H)``: V(phi) = x0' N x0 and the history's farthest point x(-d) = H x0 (see the module docstring).

    Parameters
    ----------
    axis : SaturatedAxis
    values : dict
        ``P, S, Q, R`` (numpy arrays or cvxpy expressions).
    history : str
        ``moving`` or ``constant``.
    """
    d = axis.delay_s
    e = axis.kinematics if history == "moving" else np.zeros((axis.m, axis.m))
    n_mat = values["P"]
    if axis.delayed:
        sq = values["S"] + values["Q"]
        # int_{-d}^0 (I + s E)' M (I + s E) ds, then d int_{-d}^0 int_th^0 (E x0)' R (E x0) = d^3 / 2 x0'E'REx0
        n_mat = n_mat + d * sq - d * d / 2 * (e.T @ sq + sq @ e) + d ** 3 / 3 * (e.T @ sq @ e)
        n_mat = n_mat + d ** 3 / 2 * (e.T @ values["R"] @ e)
    return n_mat, np.eye(axis.m) - d * e


def history_measure(axis: SaturatedAxis, values: dict[str, np.ndarray], x0: np.ndarray,
                    history: str) -> tuple[float, float]:
    """``(V(phi), max_s phi(s)' P phi(s))`` of the initial history from x0 ``(m,)``; the history is covered
    when both are <= 1 (x'Px along the history is convex in s, so its ends bound it)."""
    n_mat, h = history_form(axis, values, history)
    x0 = np.asarray(x0, dtype=float)
    p = values["P"]
    far = h @ x0
    return float(x0 @ n_mat @ x0), float(max(x0 @ p @ x0, far @ p @ far))


def covered_fraction(v_initial: float, peak: float) -> float:
    """The largest s such that s x0 is covered: ``1 / sqrt(max(V, peak))`` (inf for a zero error)."""
    worst = max(v_initial, peak)
    return math.inf if worst <= 0 else 1.0 / math.sqrt(worst)


# ----- the LMI (cvxpy + Clarabel) -----------------------------------------------------------------------------


@dataclass
class RegionResult:
    """One axis' certificate: ``feasible`` only when the solve succeeded and :func:`verify_region` passed."""

    feasible: bool
    verified: bool
    worst: float
    u0: float
    split: float
    values: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    v_initial: float = math.nan
    peak: float = math.nan
    fraction: float = 0.0
    solves: int = 0
    status: str = ""
    truncated: bool = False


def _phi(axis: SaturatedAxis, v: dict, tau) -> Any:
    """Phi of the module docstring as a cvxpy block matrix over zeta = (x, x(t - tau), x(t - d), psi)
    (blocks derived by hand; the verifier assembles the same bound from selection matrices)."""
    import cvxpy as cp

    a, ad, b, d = axis.a, axis.ad, axis.b, axis.delay_s
    m, n = axis.m, axis.n
    p, z0 = v["P"], v["Z0"]
    if not axis.delayed:
        p00 = p @ a + a.T @ p
        p03 = -p @ b + z0.T
        return cp.bmat([[p00, p03], [p03.T, -2 * tau * np.eye(n)]])
    s, q, r, x = v["S"], v["Q"], v["R"], v["X"]
    rho = 0.0 if axis.rate is None else axis.rate
    d2 = d * d
    blocks = {
        (0, 0): p @ a + a.T @ p + s + q - r + d2 * a.T @ r @ a,
        (0, 1): p @ ad + r - x + d2 * a.T @ r @ ad,
        (0, 2): x,
        (0, 3): -p @ b - d2 * a.T @ r @ b + z0.T,
        (1, 1): -(1 - rho) * q - 2 * r + x + x.T + d2 * ad.T @ r @ ad,
        (1, 2): r - x,
        (1, 3): -d2 * ad.T @ r @ b + v["Z1"].T,
        (2, 2): -s - r,
        (2, 3): np.zeros((m, n)),
        (3, 3): -2 * tau * np.eye(n) + d2 * b.T @ r @ b,
    }
    return cp.bmat([[blocks[(i, j)] if i <= j else blocks[(j, i)].T for j in range(4)] for i in range(4)])


class _Problem:
    """The LMI for one axis and the direction of the initial error, in units of the box (u0 = 1) and of |x0|,
    with tau_s (and 1 / tau_s) as parameters: built once, solved along the search of tau_s. The problem is
    homogeneous, so the box's own values follow exactly (:meth:`solve`); solving in these units keeps the
    solver's absolute tolerances meaningful whatever the box (1e-2 or 1e2 m/s^2)."""

    def __init__(self, axis: SaturatedAxis, x0: np.ndarray, history: str, split: float):
        import cvxpy as cp

        m, n = axis.m, axis.n
        self.tau = cp.Parameter(nonneg=True, name="tau")
        self.inv_tau = cp.Parameter(nonneg=True, name="inv_tau")
        v = {"P": cp.Variable((m, m), symmetric=True, name="P"), "Z0": cp.Variable((n, m), name="Z0")}
        if axis.delayed:
            v["Z1"] = cp.Variable((n, m), name="Z1")
            for k in ("S", "Q", "R"):
                v[k] = cp.Variable((m, m), symmetric=True, name=k)
            v["X"] = cp.Variable((m, m), name="X")
        self.v = v
        pos = EPS_POS * cp.trace(v["P"]) / m * np.eye(m)
        cons = [v["P"] >> pos]
        blocks = [v["P"]]
        if axis.delayed:
            rc = cp.bmat([[v["R"], v["X"]], [v["X"].T, v["R"]]])
            cons += [v["S"] >> pos, v["R"] >> pos, 0.5 * (rc + rc.T) >> EPS_POS * cp.trace(v["P"]) / m * np.eye(2 * m)]
            cons += [v["Q"] >> pos] if axis.rate is not None else [v["Q"] == 0]
            blocks = [v["P"]] * 3
        phi = _phi(axis, v, self.tau)
        strict = cp.bmat([[blocks[i] if i == j else np.zeros((m, m)) for j in range(len(blocks))]
                          + [np.zeros((m, n))] for i in range(len(blocks))]
                         + [[np.zeros((n, m))] * len(blocks) + [self.tau * np.eye(n)]])
        cons.append(0.5 * (phi + phi.T) + EPS_DECAY * strict << 0)
        cons += self._inclusion(axis, split)
        x0 = np.asarray(x0, dtype=float)
        x0 = x0 / max(np.linalg.norm(x0), 1e-300)
        r = cp.Variable(name="r")
        if np.linalg.norm(x0) == 0:  # nothing to cover: the largest ellipsoid on average
            objective = cp.trace(v["P"])
        else:
            n_mat, h = history_form(axis, v, history)
            far = h @ x0
            cons += [r >= x0 @ n_mat @ x0, r >= x0 @ v["P"] @ x0, r >= far @ v["P"] @ far]
            objective = r
        self.problem = cp.Problem(cp.Minimize(objective), cons)

    def _inclusion(self, axis: SaturatedAxis, split: float) -> list:
        import cvxpy as cp

        v, k0, k1 = self.v, axis.k0, axis.k1
        bound = np.array([[INCLUSION_SHRINK]])
        if not axis.delayed or split >= 1.0:  # G1 = K1: the condition is on x(t) alone
            cons = [] if not axis.delayed else [v["Z1"] == self.tau * k1]
            c0 = k0 - self.inv_tau * v["Z0"]
            return cons + [cp.bmat([[v["P"], c0[i:i + 1].T], [c0[i:i + 1], bound]]) >> 0 for i in range(axis.n)]
        c0 = k0 - self.inv_tau * v["Z0"]
        c1 = k1 - self.inv_tau * v["Z1"]
        zero = np.zeros((axis.m, axis.m))
        return [cp.bmat([[split * v["P"], zero, c0[i:i + 1].T], [zero, (1 - split) * v["P"], c1[i:i + 1].T],
                         [c0[i:i + 1], c1[i:i + 1], bound]]) >> 0 for i in range(axis.n)]

    def solve(self, tau: float, u0: float) -> tuple[float, dict[str, np.ndarray]]:
        """Solve at the unit box with tau_s = ``tau``; the values for the box [-u0, u0]: every matrix / u0^2."""
        import cvxpy as cp

        self.tau.value, self.inv_tau.value = tau, 1.0 / tau
        try:
            with warnings.catch_warnings():  # inaccurate solutions are judged by the verification
                warnings.simplefilter("ignore")
                self.problem.solve(solver=cp.CLARABEL)
        except cp.error.SolverError:
            interrupts.check()  # a Ctrl-C Clarabel swallowed (cosim.interrupts)
            return math.inf, {}
        interrupts.check()
        if self.problem.status not in ("optimal", "optimal_inaccurate") or self.problem.value is None:
            return math.inf, {}
        if any(var.value is None for var in self.v.values()):
            return math.inf, {}
        scale = 1.0 / (u0 * u0)
        values = {k: scale * np.array(var.value, dtype=float) for k, var in self.v.items()}
        values["T"] = scale * tau * np.eye(self.v["Z0"].shape[0])
        return float(self.problem.value), values


class _OutOfSolves(Exception):
    """The search has used every solve it was allowed."""


def _search_tau(evaluate, max_solves: int) -> bool:
    """Minimise ``evaluate(lg)`` over lg = log10(tau_s u0^2) in :data:`TAU_RANGE` with at most ``max_solves``
    calls; ``True`` when the search finished, ``False`` when the cap stopped it (the best value so far stands:
    every evaluated point is a certificate on its own).

    From :data:`TAU_START`, outward in unit steps (above first: a larger multiplier is the easier problem)
    to the first feasible point; then downhill in unit steps while the value improves; then a golden section
    between the best unit point's neighbours down to :data:`TAU_TOL`. It assumes the value is unimodal over the
    unit grid, as it is on every scenario measured (the module's constants).
    """
    calls = 0
    values: dict[float, float] = {}

    def f(lg: float) -> float:
        nonlocal calls
        if lg not in values:
            if calls >= max_solves:
                raise _OutOfSolves
            calls += 1
            values[lg] = evaluate(lg)
        return values[lg]

    lo_end, hi_end = TAU_RANGE
    units = np.arange(lo_end, hi_end + 0.5 * TAU_STEP, TAU_STEP)
    try:
        best = next((float(g) for g in sorted(units, key=lambda g: (abs(g - TAU_START), -g))
                     if math.isfinite(f(g))), None)
    except _OutOfSolves:
        return False
    if best is None:  # every unit point was solved and none is feasible
        return True
    try:
        for step in (-TAU_STEP, TAU_STEP):
            moved = False
            while lo_end <= best + step <= hi_end and f(best + step) < f(best):
                best, moved = best + step, True
            if moved:  # the other side is the point just left: worse
                break
        _golden(f, max(best - TAU_STEP, lo_end), min(best + TAU_STEP, hi_end))
    except _OutOfSolves:
        return False
    return True


def _golden(f, lo: float, hi: float) -> None:
    """Golden-section search of ``f`` on [lo, hi] down to a bracket of :data:`TAU_TOL`."""
    g = (math.sqrt(5) - 1) / 2
    c, e = hi - g * (hi - lo), lo + g * (hi - lo)
    vc, ve = f(c), f(e)
    while hi - lo > TAU_TOL:
        if vc <= ve:
            hi, e, ve = e, c, vc
            c = hi - g * (hi - lo)
            vc = f(c)
        else:
            lo, c, vc = c, e, ve
            e = lo + g * (hi - lo)
            ve = f(e)


def predicted_region_solve_s(axis: SaturatedAxis) -> float:
    """Predicted wall time (s) of one solve of an axis' LMI: the dense model of
    :func:`cosim.stability.criteria.predicted_solve_s` at the size of Phi (3m + n delayed, m + n undelayed).
    Measured: 0.09-0.15 s at n = 3 (predicted 0.23 s), 5-16 s at n = 8 (predicted 14 s)."""
    from cosim.stability.criteria import predicted_solve_s

    m, n = axis.m, axis.n
    return predicted_solve_s(3 * m + n if axis.delayed else m + n)


def solve_region(axis: SaturatedAxis, u0: float, x0: np.ndarray, history: str = "moving",
                 split: float = 1.0, max_solves: int = FULL_SEARCH_SOLVES) -> RegionResult:
    """Certify a region of attraction for the box [-u0, u0] that covers as much of x0 as it can.

    Parameters
    ----------
    axis : SaturatedAxis
    u0 : float
        Symmetric acceleration limit (m/s^2), > 0.
    x0 : ndarray
        ``(m,)`` the initial error (qbar then pbar per agent; m, m/s).
    history : str
        ``moving`` or ``constant``.
    split : float
        f in (0, 1] of the inclusion (module docstring).
    max_solves : int
        LMI solves the search of the sector multiplier may use (>= 1); fewer than a full search needs give
        a smaller region, never a wrong one.

    Returns
    -------
    RegionResult
        With the verified values, V(initial history), its peak in P and the covered fraction; ``truncated``
        when the cap stopped the search.
    """
    if not (math.isfinite(u0) and u0 > 0):
        raise InputError("u0", u0, "the acceleration limit must be finite and > 0 (m/s^2)")
    if not 0 < split <= 1:
        raise InputError("split", split, "the inclusion's split must be in (0, 1]")
    if history not in ("moving", "constant"):
        raise InputError("initial.history", history, "'moving' or 'constant'")
    if not (isinstance(max_solves, int | np.integer) and max_solves >= 1):
        raise InputError("max_solves", max_solves, "an integer >= 1 (LMI solves)")
    prob = _Problem(axis, x0, history, split)
    found: dict[float, tuple[float, dict]] = {}

    def evaluate(lg: float) -> float:
        val, vals = prob.solve(10.0 ** lg, u0)
        if not (vals and verify_region(axis, vals, u0)[0]):
            val = math.inf
        found[lg] = (val, vals)
        return val

    finished = _search_tau(evaluate, int(max_solves))
    best = min(found, key=lambda lg: found[lg][0])
    best_vals = found[best][1] if math.isfinite(found[best][0]) else {}
    solves = len(found)
    if not best_vals:
        return RegionResult(False, False, -math.inf, u0, split, solves=solves, truncated=not finished,
                            status="no verified certificate")
    ok, worst = verify_region(axis, best_vals, u0)
    v_init, peak = history_measure(axis, best_vals, x0, history)
    return RegionResult(ok, ok, worst, u0, split, best_vals, v_init, peak, covered_fraction(v_init, peak),
                        solves, "certified", truncated=not finished)


# ----- independent verification (numpy) ----------------------------------------------------------------------

#: eigenvalue margin relative to |matrix| (the problem is homogeneous: a scale-free margin, far above the
#: rounding error of the eigenvalues, ~1e-16 |matrix|)
VERIFY_MARGIN = 1e-9


def region_matrices(axis: SaturatedAxis, values: dict[str, np.ndarray]):
    """``(positive, negative)`` matrices of the certificate, assembled from the definition: V' plus the sector
    term written as ``sum L' M L`` over selection matrices L of zeta = (x, x(t - tau), x(t - d), psi)."""
    m, n, d = axis.m, axis.n, axis.delay_s
    sizes = [m, m, m, n] if axis.delayed else [m, n]
    total = sum(sizes)
    offs = np.cumsum([0, *sizes[:-1]])
    sel = [np.eye(total)[o:o + s] for o, s in zip(offs, sizes, strict=True)]
    ex, ep = sel[0], sel[-1]
    p, t = values["P"], values["T"]
    et = sel[1] if axis.delayed else np.zeros((m, total))
    g0 = np.linalg.solve(t, values["Z0"])
    g1 = np.linalg.solve(t, values["Z1"]) if axis.delayed else np.zeros((n, m))
    xdot = axis.a @ ex + axis.ad @ et - axis.b @ ep
    v_law = g0 @ ex + g1 @ et  # w of the sector condition
    phi = ex.T @ p @ xdot + xdot.T @ p @ ex
    phi -= 2 * ep.T @ t @ (ep - v_law)  # -2 psi' T (psi - w) >= 0 on the sector region
    positive = [p]
    if axis.delayed:
        s, r, x = values["S"], values["R"], values["X"]
        q = values["Q"] if axis.rate is not None else np.zeros((m, m))  # no Q term without a rate bound
        ed = sel[2]
        rho = 0.0 if axis.rate is None else axis.rate
        phi += ex.T @ (s + q) @ ex - (1 - rho) * et.T @ q @ et - ed.T @ s @ ed + d * d * xdot.T @ r @ xdot
        w = np.vstack([ex - et, et - ed])
        phi -= w.T @ np.block([[r, x], [x.T, r]]) @ w
        positive += [s, r, np.block([[r, x], [x.T, r]])] + ([q] if axis.rate is not None else [])
    return positive, [phi]


def inclusion_slack(axis: SaturatedAxis, values: dict[str, np.ndarray], u0: float) -> np.ndarray:
    """Per agent ``u0 - max |(K0 - G0)_i x + (K1 - G1)_i y|`` over x, y in {z'Pz <= 1} (the exact support
    function ``|c0|_{P^-1} + |c1|_{P^-1}``); >= 0 means the sector condition holds on the ellipsoid."""
    p_inv = np.linalg.inv(values["P"])
    t = values["T"]
    c0 = axis.k0 - np.linalg.solve(t, values["Z0"])
    c1 = axis.k1 - np.linalg.solve(t, values["Z1"]) if axis.delayed else np.zeros_like(c0)
    reach = np.sqrt(np.einsum("ij,jk,ik->i", c0, p_inv, c0)) + np.sqrt(np.einsum("ij,jk,ik->i", c1, p_inv, c1))
    return u0 - reach


def verify_region(axis: SaturatedAxis, values: dict[str, np.ndarray], u0: float) -> tuple[bool, float]:
    """Check a region certificate in numpy: ``(ok, worst slack)``; the inclusion is checked exactly (no split)."""
    need = ("P", "T", "Z0") + (("Z1", "S", "Q", "R", "X") if axis.delayed else ())
    if any(k not in values or not np.all(np.isfinite(values[k])) for k in need):
        return False, -math.inf
    vals = {k: (0.5 * (values[k] + values[k].T) if k in ("P", "S", "Q", "R", "T") else values[k]) for k in need}
    t = np.diag(vals["T"])
    if np.any(t <= 0) or np.max(np.abs(vals["T"] - np.diag(t))) > 0:
        return False, -math.inf  # the multiplier must be diagonal positive
    ok, worst = True, math.inf
    positive, negative = region_matrices(axis, vals)
    for sign, mats in ((1.0, positive), (-1.0, negative)):
        for mat in mats:
            mat = 0.5 * (mat + mat.T)
            slack = float(np.min(sign * np.linalg.eigvalsh(mat)))
            ok &= slack > VERIFY_MARGIN * float(np.max(np.abs(mat)))
            worst = min(worst, slack)
    if ok:
        inc = float(np.min(inclusion_slack(axis, vals, u0)))
        ok &= inc >= 0
        worst = min(worst, inc)
    return bool(ok), worst


# ----- a scenario's region: the box, the initial error, the verdict per axis ------------------------------------


def envelope_box(envelope, speed_mps: float) -> dict[str, tuple[float, float]]:
    """The acceleration box per path axis (m/s^2; along, cross, vertical up) of a
    :class:`cosim.pointmass.PointMassEnvelope` at the airspeed ``speed_mps``."""
    v = np.array([float(speed_mps)])
    lo, hi = envelope.along(v)
    down, up = envelope.vertical(v)
    c = float(envelope.cross_mps2)
    return {"along": (float(lo[0]), float(hi[0])), "cross": (-c, c), "vertical": (float(down[0]), float(up[0]))}


def symmetric_limit(lo: float, hi: float) -> float | None:
    """The symmetric inner box min(-lo, hi) of [lo, hi] (m/s^2), or ``None`` when 0 is not inside it."""
    return min(-lo, hi) if lo < 0 < hi else None


def initial_errors(scenario) -> dict[str, np.ndarray]:
    """The scenario's initial error per path axis of the reference (along, cross, up): x0 = (qbar, pbar)
    ``(2n,)`` with qbar_i = q_i - c_i - q0(0), pbar_i = p_i - p0 (m, m/s)."""
    from cosim.control.guidance import path_axes

    q, p = scenario.initial_state()
    q0, p0, _u0 = scenario.reference_state(0.0)
    eq, ep = q - scenario.offsets - q0, p - p0
    chi = np.arctan2(p0[1], p0[0])
    climb = np.arctan2(-p0[2], np.hypot(p0[0], p0[1]))
    frame = [v[0] for v in path_axes(np.array([chi]), np.array([climb]))]
    return {axis: np.concatenate([eq @ e, ep @ e]) for axis, e in zip(("along", "cross", "vertical"), frame,
                                                                       strict=True)}


def certify_region(loop: LoopDescription, box: dict[str, tuple[float, float]], errors: dict[str, np.ndarray],
                   history: str = "moving", split: float = 1.0, budget_s: float | None = None) -> dict[str, Any]:
    """The region of attraction of ``loop`` under the box, and whether the initial errors lie inside: a
    JSON-ready dict (``status`` certified / not_certified / skipped / not_applicable, ``reason``, ``axes``,
    ``search``).

    Parameters
    ----------
    loop : LoopDescription
        A double-integrator loop with a continuous law and an ideal network (else ``not_applicable``).
    box : dict
        Axis -> (lo, hi) acceleration limits (m/s^2).
    errors : dict
        Axis -> initial error x0 ``(2n,)`` (:func:`initial_errors`).
    history : str
        ``moving`` or ``constant`` (the scenario's ``initial.history``).
    split : float
        The inclusion's split f (module docstring).
    budget_s : float or None
        Time budget (s) of the whole block, as of one criterion (``certificate.budget_s``); the solves per
        axis are planned from :func:`predicted_region_solve_s` (predictions only: the same scenario gets the
        same answer on any machine). ``skipped`` when not even one solve per axis fits; a search cut short
        gives a smaller region, and an axis it leaves without one is ``skipped``, not "not certified".
        ``None``: no limit.
    """
    why = applicability(loop)
    out: dict[str, Any] = {"loop": loop.summary(), "history": history, "split": split,
                           "method": "Jensen + reciprocally convex functional, generalised sector condition"}
    if why is not None:
        return {**out, "status": "not_applicable", "reason": why}
    axis_sys = saturated_axis(loop)
    limits = {name: symmetric_limit(lo, hi) for name, (lo, hi) in box.items()}
    plan = _search_plan(axis_sys, sum(u0 is not None for u0 in limits.values()), budget_s)
    out["search"] = plan
    if plan["solves_per_axis"] < 1:
        return {**out, "status": "skipped", "reason": plan["note"]}
    axes = {name: _axis_entry(axis_sys, box[name], u0, errors[name], history, split, plan["solves_per_axis"])
            for name, u0 in limits.items()}
    statuses = {a["status"] for a in axes.values()}
    status = "not_certified" if "not_certified" in statuses else "skipped" if "skipped" in statuses else "certified"
    fractions = [math.inf if a["covered_fraction"] is None else a["covered_fraction"] for a in axes.values()]
    worst = min(fractions, default=math.inf)
    certified = status == "certified"
    out.update(status=status, axes=axes, inside=bool(certified and all(a["inside"] for a in axes.values())),
               covered_fraction=None if math.isinf(worst) else worst,
               v_initial=max((a["v_initial"] for a in axes.values()), default=0.0) if certified else None)
    lacking = ", ".join(k for k, a in axes.items() if a["status"] == status)
    out["reason"] = {"certified": "every axis has a verified region",
                     "not_certified": f"no verified region on {lacking} (the linear loop's Jensen certificate is "
                                      "a prerequisite)",
                     "skipped": f"no verified region on {lacking} within the {plan['solves_per_axis']} solves "
                                f"per axis the budget allows ({plan['note']})"}[status]
    return out


def _search_plan(axis: SaturatedAxis, axes: int, budget_s: float | None) -> dict[str, Any]:
    """Solves per axis that fit ``budget_s`` for ``axes`` axes to solve, with the prediction behind them."""
    per_solve = predicted_region_solve_s(axis)
    full = FULL_SEARCH_SOLVES
    affordable = full if budget_s is None or axes == 0 else min(full, int(budget_s // (axes * per_solve)))
    if budget_s is None:
        note = "no time budget"
    elif affordable < 1:
        note = (f"one solve per axis is predicted at {per_solve:.3g} s, {axes * per_solve:.3g} s for {axes} axes, "
                f"over the budget of {budget_s:g} s (certificate.budget_s)")
    else:
        note = (f"{affordable} of up to {full} solves per axis, predicted at {per_solve:.3g} s each, fit the budget "
                f"of {budget_s:g} s (certificate.budget_s)")
    return {"predicted_solve_s": per_solve, "solves_per_axis": affordable, "full_search_solves": full,
            "budget_s": budget_s, "note": note}


def _axis_entry(axis: SaturatedAxis, box: tuple[float, float], u0: float | None, x0: np.ndarray, history: str,
                split: float, max_solves: int) -> dict[str, Any]:
    """One axis of :func:`certify_region`'s ``axes``."""
    entry: dict[str, Any] = {"box_mps2": list(box), "limit_mps2": u0}
    if u0 is None:
        return {**entry, "status": "not_certified", "inside": False, "covered_fraction": 0.0,
                "reason": "the box does not contain zero acceleration"}
    res = solve_region(axis, u0, x0, history, split, max_solves)
    frac = res.fraction if res.feasible else 0.0
    status = "certified" if res.feasible else ("skipped" if res.truncated else "not_certified")
    return {**entry, "status": status, "verified": res.verified, "worst_slack": res.worst if res.feasible else None,
            "v_initial": res.v_initial if res.feasible else None,
            "history_peak": res.peak if res.feasible else None,
            "covered_fraction": None if math.isinf(frac) else frac,
            "inside": bool(res.feasible and frac >= 1.0), "solves": res.solves, "search_finished": not res.truncated}


def scenario_region(scenario, envelope=None, budget_s: float | None = None) -> dict[str, Any]:
    """The ``region`` block of a scenario's certificate: the reference's loop
    (:func:`cosim.stability.loop.loop_from_scenario` with ``model="reference"``) under the point-mass
    envelope's box at the reference speed, within ``budget_s`` (:func:`certify_region`); ``not_applicable``
    without an envelope."""
    from cosim.stability.loop import loop_from_scenario

    if envelope is None:
        return {"status": "not_applicable", "reason": "no acceleration box (the aircraft's envelope comes from its "
                                                      "identification; reference-only runs have none)"}
    speed = float(np.linalg.norm(scenario.reference.velocity_mps))
    if speed == 0 or np.any(np.asarray(scenario.reference.acceleration_mps2) != 0):
        return {"status": "not_applicable", "reason": "needs a reference in straight unaccelerated flight"}
    loop = loop_from_scenario(scenario, "reference")
    return certify_region(loop, envelope_box(envelope, speed), initial_errors(scenario), scenario.initial.history,
                          budget_s=budget_s)


def describe_region(region: dict[str, Any]) -> str:
    """One line of a ``region`` block (:func:`scenario_region`): its status, whether the initial state is
    inside and the share of the initial error the certificate covers (for the report and the CLI)."""
    if region.get("status") != "certified":
        return f"{region.get('status')}: {region.get('reason', '')}"
    frac, v = region.get("covered_fraction"), region.get("v_initial")
    share = "all" if frac is None else f"{100 * frac:.3g} %"
    search = region.get("search") or {}
    cut = any(not a.get("search_finished", True) for a in (region.get("axes") or {}).values())
    return (("initial state inside" if region.get("inside") else "initial state outside")
            + f" (V = {'-' if v is None else format(v, '.4g')}; the certificate covers {share} of the initial error"
            + (f"; the search was cut short by the budget: {search['note']})" if cut else ")"))
