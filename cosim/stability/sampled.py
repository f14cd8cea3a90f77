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

With the identified couplings between the axes (:func:`sampled_coupled_margin`) the three path axes are one
local model: z = (q, p, the lag states of each response and each coupling), every response and coupling a
path from one axis's held command with its own dead time (theta_p = l_p T + theta_f,p: the sum above runs over
the paths), the commands u_k in R^3 per agent. On complete:3 with alpha 0.2, gamma 0.3 and the Aerosonde's
responses at 20 Hz this is 0.239 s, where the axes alone give 0.376 s and the continuous-time law with the
couplings 0.329 s (:mod:`cosim.stability.coupled`).

The margin is the smallest d at which the spectral radius reaches 1: scanned in steps of T / 2 from 0, then
bisected (``ideal``; the radius is continuous in d); for packets d enters only through ceil(d / T), so the
margin is (m* - 1) T for the first unstable m*. The scan stops at :data:`DEFAULT_SCAN_S` (or the length asked
for), or where the lifted map would exceed :data:`MAX_LIFTED_SIZE` rows; the value is then a lower bound. Not
computed: per-link delays (no one delay to sweep), the ``velocity_predict`` law, packets broadcast at another
rate than the control rate (the lifted map would be periodic over several ticks).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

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
#: The scan's time budget is spent in predicted seconds, not measured ones, so that the same loop always gets the
#: same answer whatever the machine's load (a wall-clock deadline made two runs of one scenario disagree when the
#: machine was busy): eigenvalues of a dense n x n map take EIG_COST_S * (n / 100)^EIG_COST_POWER seconds
#: (fitted over n = 100 ... 1200, scipy + OpenBLAS, one core of the 2-core CI machine;
#: benchmarks/lifted_eig_cost.py measures it again).
EIG_COST_S = 4.7e-3
EIG_COST_POWER = 2.2


def predicted_eig_s(size: int) -> float:
    """Predicted time (s) of the eigenvalues of a dense ``size x size`` lifted map (:data:`EIG_COST_S`)."""
    return EIG_COST_S * (size / 100.0) ** EIG_COST_POWER


def sampled_margin(loop: LoopDescription, max_scan_s: float = DEFAULT_SCAN_S,
                   continuous: ExactMargin | None = None, budget_s: float | None = None) -> ExactMargin | None:
    """The exact constant-delay margin of ``loop`` with its law held ``loop.hold_s`` (module docstring); None
    when it is not computed (no hold, per-link delays, velocity_predict, packets at another rate).

    ``continuous``: the continuous-time law's margin (:func:`cosim.stability.margin.loop_margin`), when known:
    the scan of an axis then stops one period beyond it (sampling adds lag; should the loop still be stable
    there, the value is the lower bound "at least" that, as at ``max_scan_s``). ``budget_s``: the time the scan
    may take (s, predicted by :func:`predicted_eig_s`, shared equally by the axes; None: no limit); an axis whose
    share runs out has the lower bound "at least" the largest delay found stable (a fast law makes the lifted
    map large: the paper's loop at 120 Hz took over 10 minutes per axis)."""
    if not _computed(loop):
        return None
    models = {axis: axis_model(loop, axis) for axis in loop.axes}
    caps = {axis: _cap(continuous, axis, float(loop.hold_s), max_scan_s) for axis in loop.axes}
    per_axis, bounded_axes, timed_out = _scan_axes(loop, models, caps, budget_s)
    axis = min(per_axis, key=per_axis.get)
    return ExactMargin(per_axis[axis], axis in bounded_axes, _label(loop), _method(timed_out, budget_s),
                       {"axis": axis, "lower_bound_axes": bounded_axes}, per_axis if loop.lags is not None else None)


def sampled_coupled_margin(loop: LoopDescription, couplings: tuple, max_scan_s: float = DEFAULT_SCAN_S,
                           continuous: ExactMargin | None = None, budget_s: float | None = None
                           ) -> ExactMargin | None:
    """The exact constant-delay margin of the aircraft's loop held ``loop.hold_s``, with the identified
    ``couplings`` between its axes (:class:`cosim.pointmass.Coupling`): the loop as it is flown.

    The three path axes are one lifted map (:func:`coupled_model`): each response and each coupling is a path
    from one axis's held command, through its own lag and dead time, to one axis's acceleration. None where
    :func:`sampled_margin` is not computed, or the loop has no identified lags. ``continuous``: the
    continuous-time law's margin with the same couplings (:func:`cosim.stability.coupled.coupled_margin`); the
    scan stops one period beyond it. ``budget_s``: the time the scan may take (s, predicted as in
    :func:`sampled_margin`)."""
    if not _computed(loop) or loop.lags is None:
        return None
    cap = _cap(continuous, "coupled", float(loop.hold_s), max_scan_s)
    per_axis, bounded, timed_out = _scan_axes(loop, {"coupled": coupled_model(loop, couplings)}, {"coupled": cap},
                                              budget_s)
    label = (_label(loop) + "; the aircraft's identified responses and the couplings between the axes ("
             + ", ".join(f"{c.source}->{c.target}" for c in couplings) + ")")
    return ExactMargin(per_axis["coupled"], bool(bounded), label, _method(timed_out, budget_s),
                       {"axis": "coupled", "lower_bound_axes": bounded})


def _computed(loop: LoopDescription) -> bool:
    """Whether the sampled margin of ``loop`` is computed (module docstring)."""
    period = float(loop.hold_s)
    if period <= 0 or loop.per_link or loop.law == "velocity_predict":
        return False
    return loop.semantics != "packet" or math.isclose(float(loop.broadcast_period_s), period, rel_tol=1e-9)


def _label(loop: LoopDescription) -> str:
    how = ("packets every control period, none lost: the latest broadcast that has arrived"
           if loop.semantics == "packet" else "ideal network: the neighbours' state at exactly t - d")
    return f"shared constant delay, the law sampled and held {float(loop.hold_s):g} s ({how})"


def _method(timed_out: list[str], budget_s: float | None) -> str:
    method = "spectral radius of the lifted discrete-time loop (cosim.stability.sampled)"
    if timed_out:
        method += f"; the scan of {', '.join(timed_out)} stopped at the time budget ({budget_s:g} s, predicted)"
    return method


def _scan_axes(loop: LoopDescription, models: dict, caps: dict[str, float], budget_s: float | None
               ) -> tuple[dict[str, float], list[str], list[str]]:
    """Scan each local model's lifted map over the graph's invariant blocks: (margin per model, the models with
    a lower bound only, the models the time budget stopped)."""
    from cosim.stability.error_system import invariant_subspaces

    period = float(loop.hold_s)
    packets = loop.semantics == "packet"
    subs = invariant_subspaces(loop.topology, loop.alpha)
    per_axis: dict[str, float] = {}
    bounded_axes: list[str] = []
    timed_out: list[str] = []
    share = None if budget_s is None else float(budget_s) / len(models)
    for axis, model in models.items():
        blocks = [_BlockMap(model, sub.k, sub.a, period) for sub in subs]
        spent = [0.0]

        def radius(d: float, blocks=blocks, spent=spent) -> float:
            sizes = [b.size(d, packets) for b in blocks]
            if max(sizes) > MAX_LIFTED_SIZE:
                raise _TooLarge
            spent[0] += sum(predicted_eig_s(n) for n in sizes)
            if share is not None and spent[0] > share:
                raise _OutOfTime
            return max(b.spectral_radius(d, packets) for b in blocks)

        value, bounded, out_of_time = _first_loss(radius, period, packets, caps[axis])
        per_axis[axis] = value
        if not bounded:
            bounded_axes.append(axis)
        if out_of_time:
            timed_out.append(axis)
    return per_axis, bounded_axes, timed_out


@dataclass(frozen=True)
class Path:
    """One path from a held command to the agent's state: command ``source`` (an index into the local model's
    commands) enters through the column ``b`` ``(c,)`` after ``dead_time_s``."""

    source: int
    b: np.ndarray
    dead_time_s: float


@dataclass(frozen=True)
class LocalModel:
    """One agent's loop for the lifted map: z' = F z + sum over paths of b u_source(t - theta), commands
    u = -k f_own z + a f_nb z_delayed (one row of ``f_own``, ``f_nb`` ``(m, c)`` per command)."""

    f: np.ndarray
    paths: tuple[Path, ...]
    f_own: np.ndarray
    f_nb: np.ndarray


def axis_model(loop: LoopDescription, axis: str) -> LocalModel:
    """One path axis alone (:meth:`cosim.stability.loop.LoopDescription.local_model`)."""
    f, b, f_own, f_nb, theta = loop.local_model(axis)
    return LocalModel(f, (Path(0, b, theta),), f_own[None, :], f_nb[None, :])


def coupled_model(loop: LoopDescription, couplings: tuple) -> LocalModel:
    """The three path axes of the aircraft's loop with the couplings between them.

    State z = (q (3), p (3), the lag states of each axis's response, then of each coupling); the acceleration of
    axis i is the sum of the outputs of its response and of the couplings that target it, and the own state the
    law feeds back is q_i + (gamma + tau_L) p_i + gamma tau_L a_i, as for one axis."""
    from cosim.stability.coupled import AXES

    lags = [(AXES.index(axis), AXES.index(axis), loop.lags[axis]) for axis in AXES]
    lags += [(AXES.index(c.source), AXES.index(c.target), c.lag) for c in couplings]
    size = 6 + sum(lag.order for _, _, lag in lags)
    f = np.zeros((size, size))
    f[:3, 3:6] = np.eye(3)
    g, lead = float(loop.gamma), float(loop.lead_s)
    f_nb = np.zeros((3, size))
    f_nb[:, :3], f_nb[:, 3:6] = np.eye(3), g * np.eye(3)
    f_own = f_nb.copy()
    f_own[:, 3:6] = (g + lead) * np.eye(3)
    paths = []
    at = 6
    for source, target, lag in lags:
        block = slice(at, at + lag.order)
        f[block, block] = lag.a
        f[3 + target, block] += lag.c
        f_own[target, block] += g * lead * lag.c
        b = np.zeros(size)
        b[block] = lag.b
        paths.append(Path(source, b, lag.dead_time_s))
        at += lag.order
    return LocalModel(f, tuple(paths), f_own, f_nb)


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
    """One local model and invariant block of the sampled loop: its exact discretisation, and the lifted map at
    d. Each path keeps its own dead time theta = l T + theta_f (module docstring)."""

    def __init__(self, model: LocalModel, kmat: np.ndarray, adj: np.ndarray, period: float):
        nb = adj.shape[0]
        commands = model.f_own.shape[0]
        self.nb, self.nu, self.nx, self.period = nb, commands * nb, model.f.shape[0] * nb, period
        self.a = np.kron(model.f, np.eye(nb))
        self.k_own = np.kron(model.f_own, -kmat)
        self.k_nb = np.kron(model.f_nb, adj)
        self.paths = []  # (input matrix (nx, nu), l, theta_f)
        for path in model.paths:
            select = np.zeros(commands)
            select[path.source] = 1.0
            steps = math.floor(path.dead_time_s / period + 1e-12)
            self.paths.append((np.kron(np.outer(path.b, select), np.eye(nb)), steps,
                               max(path.dead_time_s - steps * period, 0.0)))
        self.lag_steps = max(steps for _, steps, _ in self.paths)
        self.phi_t = self._phi(period)
        self.h = [self._split_input(path, period) for path in self.paths]

    def _phi(self, s: float) -> np.ndarray:
        return scipy.linalg.expm(self.a * s)

    def _gamma(self, b: np.ndarray, s: float) -> np.ndarray:
        """int_0^s e^{F r} dr B (:func:`cosim.flight.lti_fit.held_input_map`)."""
        from cosim.flight.lti_fit import held_input_map

        return held_input_map(self.a, b, s)[1]

    def _split_input(self, path: tuple, s: float) -> tuple[np.ndarray, np.ndarray]:
        """Over [0, s) from a tick, the path sees the command of l + 1 ticks ago until theta_f, then that of
        l ticks ago: the matrices (of u_{-l}, of u_{-l-1}) of the state s after the tick."""
        b, _, theta_f = path
        tf = min(theta_f, s)
        early = self._phi(s - tf) @ self._gamma(b, tf)
        late = self._gamma(b, s - tf)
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
        return self.nx + (back + u) * self.nu

    def spectral_radius(self, d: float, packets: bool) -> float:
        """Largest |eigenvalue| of the lifted map at the constant delay ``d`` (s)."""
        big = self.lifted(d, packets)
        return float(np.max(np.abs(scipy.linalg.eigvals(big, overwrite_a=True, check_finite=False))))

    def lifted(self, d: float, packets: bool) -> np.ndarray:
        """The one-period map of [z_k, v_{k-1}, ..., v_{k-back}, u_{k-1}, ..., u_{k-U}].

        v_j = K_nb Phi(sigma) z_j is the neighbour term the state of tick j contributes (what the network will
        deliver ``back`` ticks later): kept instead of z_j, it makes the map nu instead of (2 + r) nb wide per
        period of delay, and its eigenvalues ~20 times cheaper.
        """
        nx, nu = self.nx, self.nu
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
            for path in self.paths:
                late, early = self._split_input(path, sigma)
                u_now[:, ucol(back + path[1])] += self.k_nb @ late
                u_now[:, ucol(back + path[1] + 1)] += self.k_nb @ early
        big = np.zeros((size, size))
        # z_{k+1} = Phi z_k + sum over paths of h_late u_{k-l} + h_early u_{k-l-1}
        big[z, z] = self.phi_t
        for (_, l, _), (h_late, h_early) in zip(self.paths, self.h, strict=True):
            if l == 0:
                big[z] += h_late @ u_now
            else:
                big[z, ucol(l)] += h_late
            big[z, ucol(l + 1)] += h_early
        if back:
            big[vcol(1), z] = v_now
            for i in range(2, back + 1):
                big[vcol(i), vcol(i - 1)] = np.eye(nu)
        big[ucol(1)] = u_now  # the new u_k becomes u_{(k+1)-1}
        for i in range(2, U + 1):
            big[ucol(i), ucol(i - 1)] = np.eye(nu)
        return big
