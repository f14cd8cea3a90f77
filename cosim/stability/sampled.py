"""The exact constant-delay margin of the loop as it is flown: the law sampled and held at the control rate.

:func:`cosim.stability.margin.loop_margin` gives the margin of the continuous-time law. The law that flies is
computed at the control ticks t_k = k T and held over [t_k, t_k + T) (``control.control_rate_hz``), and at 20 Hz
that costs far more than the hold's T / 2 suggests: on complete:3 with alpha 0.2, gamma 0.3 and the Aerosonde's
identified lags, the continuous-time margin across track is 0.560 s, while the point-mass model flying the same
lags at 20 Hz already grows at 0.5 s (and decays at 0.45 s); at 480 Hz its crossing is 0.55 s.

The sampled loop is linear and time-invariant at the control ticks, so its stability is exactly the spectral
radius of one period's map. Per path axis and invariant block of the graph (agent state z = (q, p, lag states),
:meth:`cosim.stability.loop.LoopDescription.local_model`):

* plant: z' = F z + b u(t - theta), with u the held command and theta the identified dead time
  (theta = l T + theta_f, 0 <= theta_f < T): over a period the plant sees u_{k-l-1} then u_{k-l}, so
  z_{k+1} = Phi(T) z_k + Phi(T - theta_f) Gamma(theta_f) u_{k-l-1} + Gamma(T - theta_f) u_{k-l}, with
  Phi(s) = e^{F s} and Gamma(s) = int_0^s e^{F r} dr b (exact for the piecewise-constant command);
* law at t_k: u_k = -K (f_own . z_k) + A (f_nb . z_j(t_k - d)), the own state now (with the lead) and the
  neighbours' as the network delivers them after the constant delay d:
  - ``ideal`` semantics: the state at exactly t_k - d (the channel interpolates between broadcasts), written
    d = (m + 1) T - sigma with 0 <= sigma < T: the state sigma after tick k - m - 1, i.e. Phi(sigma) z_{k-m-1}
    plus what the held commands did over [0, sigma) (the same two-piece integral as above);
  - ``packet`` semantics (lossless, broadcast at the control rate): the latest broadcast that has arrived,
    z_{k - ceil(d / T)};
* the state of the lifted map stacks z_k, the neighbour terms of the last ticks and u_{k-1} ... u_{k-U}; it is
  stable iff every eigenvalue lies inside the unit circle.

The margin is the smallest d at which the spectral radius reaches 1: scanned in steps of T / 2 from 0, then
bisected (``ideal``; the radius is continuous in d); for packets d enters only through ceil(d / T), so the
margin is (m* - 1) T for the first unstable m*. The scan stops at :data:`DEFAULT_SCAN_S` (or the length asked
for), or where the lifted map would exceed :data:`MAX_LIFTED_SIZE` rows; the value is then a lower bound. Not
computed: per-link delays (no one delay to sweep), the ``velocity_predict`` law, packets broadcast at another
rate than the control rate (the lifted map would be periodic over several ticks).
"""

from __future__ import annotations

import math
import time

import numpy as np
import scipy.linalg

from cosim.stability.loop import LoopDescription
from cosim.stability.margin import ExactMargin

#: Largest delay scanned by default (s): beyond it the margin is reported as a lower bound. A loop stable at
#: every constant delay of the continuous-time law (the paper's) would otherwise be scanned to the size limit:
#: 7 minutes for the paper's three loops.
DEFAULT_SCAN_S = 3.0
#: Bisection stops at this width (s).
BISECTION_TOL_S = 1e-4
#: Largest lifted map (rows) the scan builds: beyond it the margin found so far is a lower bound (a block of
#: 100 agents with a second-order lag is 400 states a period; the eigenvalues of 1200 x 1200 take about 1 s).
MAX_LIFTED_SIZE = 1200


def sampled_margin(loop: LoopDescription, max_scan_s: float = DEFAULT_SCAN_S,
                   continuous: ExactMargin | None = None, budget_s: float | None = None) -> ExactMargin | None:
    """The exact constant-delay margin of ``loop`` with its law held ``loop.hold_s`` (module docstring); None
    when it is not computed (no hold, per-link delays, velocity_predict, packets at another rate).

    ``continuous``: the continuous-time law's margin (:func:`cosim.stability.margin.loop_margin`), when known:
    the scan of an axis then stops one period beyond it (sampling adds lag; should the loop still be stable
    there, the value is the lower bound "at least" that, as at ``max_scan_s``). ``budget_s``: the wall time the
    scan may take (s, shared equally by the axes; None: no limit); an axis whose share runs out has the lower
    bound "at least" the largest delay found stable (a fast law makes the lifted map large: the paper's loop at
    120 Hz took over 10 minutes per axis)."""
    period = float(loop.hold_s)
    if period <= 0 or loop.per_link or loop.law == "velocity_predict":
        return None
    packets = loop.semantics == "packet"
    if packets and not math.isclose(float(loop.broadcast_period_s), period, rel_tol=1e-9):
        return None
    from cosim.stability.error_system import invariant_subspaces

    subs = invariant_subspaces(loop.topology, loop.alpha)
    per_axis: dict[str, float] = {}
    bounded_axes: list[str] = []
    timed_out: list[str] = []
    share = None if budget_s is None else float(budget_s) / len(loop.axes)
    for axis in loop.axes:
        blocks = [_BlockMap(loop, axis, sub.k, sub.a, period) for sub in subs]
        deadline = math.inf if share is None else time.perf_counter() + share

        def radius(d: float, blocks=blocks, deadline=deadline) -> float:
            if max(b.size(d, packets) for b in blocks) > MAX_LIFTED_SIZE:
                raise _TooLarge
            if time.perf_counter() > deadline:
                raise _OutOfTime
            return max(b.spectral_radius(d, packets) for b in blocks)

        value, bounded, out_of_time = _first_loss(radius, period, packets,
                                                  _cap(continuous, axis, period, max_scan_s))
        per_axis[axis] = value
        if not bounded:
            bounded_axes.append(axis)
        if out_of_time:
            timed_out.append(axis)
    axis = min(per_axis, key=per_axis.get)
    how = ("packets every control period, none lost: the latest broadcast that has arrived" if packets else
           "ideal network: the neighbours' state at exactly t - d")
    method = "spectral radius of the lifted discrete-time loop (cosim.stability.sampled)"
    if timed_out:
        method += f"; the scan of {', '.join(timed_out)} stopped at the time budget ({budget_s:g} s)"
    return ExactMargin(per_axis[axis], axis in bounded_axes,
                       f"shared constant delay, the law sampled and held {period:g} s ({how})", method,
                       {"axis": axis, "lower_bound_axes": bounded_axes}, per_axis if loop.lags is not None else None)


def _cap(continuous: ExactMargin | None, axis: str, period: float, max_scan_s: float) -> float:
    """Where the scan of ``axis`` stops (s)."""
    if continuous is None:
        return max_scan_s
    value = (continuous.per_axis or {}).get(axis, continuous.value_s)
    return min(max_scan_s, value + period) if math.isfinite(value) else max_scan_s


class _TooLarge(Exception):
    """The lifted map at this delay exceeds :data:`MAX_LIFTED_SIZE`."""


class _OutOfTime(Exception):
    """The axis's share of the time budget is spent."""


def _first_loss(radius, period: float, packets: bool, max_scan_s: float) -> tuple[float, bool, bool]:
    """(margin, whether a loss was found within ``max_scan_s``, the size limit and the time budget, whether the
    budget stopped the scan)."""
    reached = [0.0]

    def checked(d: float) -> float:
        r = radius(d)
        if r < 1.0:
            reached[0] = max(reached[0], d)
        return r

    try:
        return (*_scan(checked, period, packets, max_scan_s), False)
    except _TooLarge:
        return reached[0], False, False
    except _OutOfTime:
        return reached[0], False, True


def _scan(radius, period: float, packets: bool, max_scan_s: float) -> tuple[float, bool]:
    if packets:
        for m in range(math.floor(max_scan_s / period) + 1):
            if radius(m * period) >= 1.0:
                return max(m - 1, 0) * period, True
        return max_scan_s, False
    step = period / 2
    lo = 0.0
    if radius(lo) >= 1.0:
        return 0.0, True
    while lo < max_scan_s:
        hi = min(lo + step, max_scan_s)
        if radius(hi) >= 1.0:
            while hi - lo > BISECTION_TOL_S:
                mid = 0.5 * (lo + hi)
                lo, hi = (lo, mid) if radius(mid) >= 1.0 else (mid, hi)
            return lo, True
        lo = hi
    return max_scan_s, False


class _BlockMap:
    """One axis and invariant block of the sampled loop: its exact discretisation, and the lifted map at d."""

    def __init__(self, loop: LoopDescription, axis: str, kmat: np.ndarray, adj: np.ndarray, period: float):
        f, b, f_own, f_nb, theta = loop.local_model(axis)
        nb = adj.shape[0]
        self.nb, self.nx, self.period = nb, f.shape[0] * nb, period
        self.a = np.kron(f, np.eye(nb))
        self.b = np.kron(b[:, None], np.eye(nb))
        self.k_own = np.kron(f_own[None, :], -kmat)
        self.k_nb = np.kron(f_nb[None, :], adj)
        self.lag_steps = math.floor(theta / period + 1e-12)
        self.theta_f = max(theta - self.lag_steps * period, 0.0)
        self.phi_t = self._phi(period)
        self.h_late, self.h_early = self._split_input(period)

    def _phi(self, s: float) -> np.ndarray:
        return scipy.linalg.expm(self.a * s)

    def _gamma(self, s: float) -> np.ndarray:
        """int_0^s e^{F r} dr B (:func:`cosim.flight.lti_fit.held_input_map`)."""
        from cosim.flight.lti_fit import held_input_map

        return held_input_map(self.a, self.b, s)[1]

    def _split_input(self, s: float) -> tuple[np.ndarray, np.ndarray]:
        """Over [0, s) from a tick, the plant sees the command of l + 1 ticks ago until theta_f, then that of
        l ticks ago: the matrices (of u_{-l}, of u_{-l-1}) of the state s after the tick."""
        tf = min(self.theta_f, s)
        early = self._phi(s - tf) @ self._gamma(tf)
        late = self._gamma(s - tf)
        return late, early

    def _layout(self, d: float, packets: bool) -> tuple[int, float, int]:
        """(back, sigma, U): the neighbours' sample is sigma after tick k - back; u_{k-1} ... u_{k-U} are kept."""
        T, l = self.period, self.lag_steps
        if packets:
            back, sigma = math.ceil(d / T - 1e-9), 0.0  # the latest broadcast: tick k - back
        else:
            m = math.ceil(d / T - 1e-9) - 1
            back, sigma = m + 1, max((m + 1) * T - d, 0.0)
            if sigma >= T - 1e-12:  # d a whole number of periods
                back, sigma = back - 1, 0.0
        return back, sigma, (max(l + 1, back + l + 1) if sigma > 0 else l + 1)

    def size(self, d: float, packets: bool) -> int:
        """Rows of the lifted map at ``d``."""
        back, _, u = self._layout(d, packets)
        return self.nx + (back + u) * self.nb

    def spectral_radius(self, d: float, packets: bool) -> float:
        """Largest |eigenvalue| of the lifted map at the constant delay ``d`` (s)."""
        big = self.lifted(d, packets)
        return float(np.max(np.abs(scipy.linalg.eigvals(big, overwrite_a=True, check_finite=False))))

    def lifted(self, d: float, packets: bool) -> np.ndarray:
        """The one-period map of [z_k, v_{k-1}, ..., v_{k-back}, u_{k-1}, ..., u_{k-U}].

        v_j = K_nb Phi(sigma) z_j is the neighbour term the state of tick j contributes (what the network will
        deliver ``back`` ticks later): kept instead of z_j, it makes the map nb instead of (2 + r) nb wide per
        period of delay, and its eigenvalues ~20 times cheaper.
        """
        l, nx, nu = self.lag_steps, self.nx, self.nb
        back, sigma, U = self._layout(d, packets)
        size = nx + (back + U) * nu
        z = slice(0, nx)

        def vcol(i: int) -> slice:  # v_{k-i}, 1 <= i <= back
            return slice(nx + (i - 1) * nu, nx + i * nu)

        def ucol(i: int) -> slice:  # u_{k-i}, i >= 1
            return slice(nx + (back + i - 1) * nu, nx + (back + i) * nu)

        v_now = self.k_nb @ (self._phi(sigma) if sigma > 0 else np.eye(nx))  # v_k from z_k
        # u_k as a row block over the lifted state
        u_now = np.zeros((nu, size))
        u_now[:, z] += self.k_own
        if back == 0:
            u_now[:, z] += v_now
        else:
            u_now[:, vcol(back)] += np.eye(nu)
        if sigma > 0:  # what the held commands did over [0, sigma) after tick k - back
            late, early = self._split_input(sigma)
            u_now[:, ucol(back + l)] += self.k_nb @ late
            u_now[:, ucol(back + l + 1)] += self.k_nb @ early
        big = np.zeros((size, size))
        # z_{k+1} = Phi z_k + h_late u_{k-l} + h_early u_{k-l-1}
        big[z, z] = self.phi_t
        if l == 0:
            big[z] += self.h_late @ u_now
        else:
            big[z, ucol(l)] += self.h_late
        big[z, ucol(l + 1)] += self.h_early
        if back:
            big[vcol(1), z] = v_now
            for i in range(2, back + 1):
                big[vcol(i), vcol(i - 1)] = np.eye(nu)
        big[ucol(1)] = u_now  # the new u_k becomes u_{(k+1)-1}
        for i in range(2, U + 1):
            big[ucol(i), ucol(i - 1)] = np.eye(nu)
        return big
