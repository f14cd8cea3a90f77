r"""The delayed loop a scenario really flies, described once, and its per-axis delay systems.

A certificate is only worth something if it describes the loop that is flown (THEORY.md section 6).
:class:`LoopDescription` collects everything that changes the error dynamics:

* the law variant: ``compensated`` (the paper's error system), ``velocity_predict`` (its delayed matrix
  depends on the message age), ``literal`` (the compensated homogeneous loop plus a bounded input);
* the delays: one signal shared by every link, or one per directed link (``per_link``); their bound d,
  and their rate bound rho -- which exists only for the ideal network with a continuous law;
* the network: ``ideal`` (neighbour states at exactly t - tau) or ``packet`` (held messages whose age
  is a sawtooth: it grows at rate 1 between arrivals); the broadcast period h_b and the assumed bound k
  on consecutive losses;
* the law's zero-order hold of period h_c (JSBSim and point-mass runs evaluate the law at the control
  rate); the reference run's law is continuous (h_c = 0);
* the aircraft's identified response per axis (first-order lag with dead time, or second order), and
  the lag compensation lead tau_L, for the aircraft's loop (issue #9; ``lags=None``: double integrators).

Per axis the error dynamics are the linear delay system (component-major state: all agents' first
local state, then all agents' second, ...)::

    x' = A x + B_own u_own(t - s(t) - theta) + sum_c B_c y_c(t - tau_c(t))

written by :meth:`LoopDescription.systems` as a :class:`DelaySystem`: an undelayed matrix and a list of
:class:`DelayChannel` (the own-state channel when the law is held or the aircraft has a dead time; one
neighbour channel for a shared delay, or one per directed link). Each channel carries its delay
interval [h_min, h_max], its rate bound (or none), and its matrix as the vertices of a polytope when it
varies in time (``velocity_predict``: the coefficient gamma + age, with age anywhere in [0, d_msg]).

Per agent and axis the local model has c states z = (q, p, lag states) with q' = p, p' = a (the realised
acceleration, ``a = p'`` for double integrators) and the law's input u entering through ``b``; the law is

    u_i = -k_i f_own . z_i(t - s - theta) + sum_j a_ij f_nb . z_j(t - tau_ij - s - theta),  k_i = deg_i + alpha

with f_nb = (1, gamma, 0...), f_own = f_nb for the plain law and f_own = (1, gamma + tau_L, gamma tau_L C)
with the lead tau_L (the own state predicted ahead: qbar + tau_L pbar, pbar + tau_L a; see
cosim/coordinator.py). With the Kronecker products (component x agent) the system matrices are
``A = F (x) I_n``, the own channel ``(b f_own') (x) (-K)`` and the shared neighbour channel
``(b f_nb') (x) A_adj``.

Effective neighbour delay (THEORY.md 6): d + jitter + (k + 1) h_b (packets) + h_c; own-state delay: h_c;
a dead time theta of the aircraft adds to both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from cosim.errors import InputError
from cosim.network.topology import Topology
from cosim.stability.error_system import check_gains

LawKind = Literal["compensated", "literal", "velocity_predict"]
LAWS = ("compensated", "literal", "velocity_predict")
AXES = ("along", "cross", "vertical")


# ----- the axis response of the aircraft (identified) -----------------------------------------------------------


#: dead times below this are round-off and taken as 0 (s): a thousandth of the shortest FDM step cosim accepts
MIN_DEAD_TIME_S = 1e-6


@dataclass(frozen=True)
class AxisLag:
    """The realised acceleration's response to the commanded one on one axis: ``a = C x``,
    ``x' = A x + B u(t - dead_time_s)`` (SI; static gain ``-C A^-1 B``).

    Parameters
    ----------
    a, b, c : ndarray
        ``(r, r)``, ``(r,)``, ``(r,)``; r >= 1 lag states.
    dead_time_s : float
        Pure delay theta (s), >= 0.
    label : str
        Where it comes from (e.g. ``"fopdt K=0.98 T=0.12 s theta=0.06 s"``).
    """

    a: np.ndarray
    b: np.ndarray
    c: np.ndarray
    dead_time_s: float = 0.0
    label: str = ""

    def __post_init__(self) -> None:
        a = np.atleast_2d(np.asarray(self.a, dtype=float))
        b = np.asarray(self.b, dtype=float).reshape(-1)
        c = np.asarray(self.c, dtype=float).reshape(-1)
        r = a.shape[0]
        if a.shape != (r, r) or b.shape != (r,) or c.shape != (r,):
            raise InputError("lag", (a.shape, b.shape, c.shape), "needs A (r, r), B (r,), C (r,)")
        if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b)) and np.all(np.isfinite(c))):
            raise InputError("lag", "non-finite", "the lag model must be finite")
        if np.max(np.linalg.eigvals(a).real) >= 0:
            raise InputError("lag", np.linalg.eigvals(a).tolist(), "the lag model must be stable (Hurwitz A)")
        if not (math.isfinite(self.dead_time_s) and self.dead_time_s >= 0):
            raise InputError("lag.dead_time_s", self.dead_time_s, "must be finite and >= 0 (s)")
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)
        object.__setattr__(self, "c", c)
        if self.dead_time_s < MIN_DEAD_TIME_S:
            # a fit at its lower bound leaves round-off (measured: 2.5e-22 s); as a delay it is no delay, but a
            # pseudospectral root search or a Jensen term (R ~ 1/theta^2) over it is ill-posed
            object.__setattr__(self, "dead_time_s", 0.0)

    @classmethod
    def first_order(cls, time_constant_s: float, dead_time_s: float = 0.0, gain: float = 1.0) -> AxisLag:
        """``K e^{-theta s} / (1 + T s)``."""
        if not time_constant_s > 0:
            raise InputError("lag.time_constant_s", time_constant_s, "must be > 0 (s)")
        t = float(time_constant_s)
        return cls(np.array([[-1.0 / t]]), np.array([gain / t]), np.array([1.0]), dead_time_s,
                   f"first order T = {t:g} s, theta = {dead_time_s:g} s, K = {gain:g}")

    @property
    def order(self) -> int:
        return self.a.shape[0]

    @property
    def gain(self) -> float:
        return float(-self.c @ np.linalg.solve(self.a, self.b))

    def to_dict(self) -> dict[str, Any]:
        return {"a": self.a.tolist(), "b": self.b.tolist(), "c": self.c.tolist(), "dead_time_s": self.dead_time_s,
                "label": self.label}


# ----- delay systems --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DelayChannel:
    """One delayed term ``B y(t - tau(t))`` with ``y = C x``, ``h_min <= tau(t) <= h_max``.

    Attributes
    ----------
    b_vertices : tuple of ndarray
        ``(m, r)`` input matrices; at every time B is a convex combination of them (one vertex: fixed B).
    c : ndarray
        ``(r, m)`` output matrix (``I`` for a full-state channel).
    h_min, h_max : float
        Delay interval (s); ``h_min == h_max`` is a constant delay.
    rate : float or None
        ``tau' <= rate < 1``, or ``None`` when the delay is not rate-bounded (sawtooth, jumps).
    name : str
        ``"neighbours"``, ``"own state"``, ``"link 2->1"`` ...
    """

    b_vertices: tuple[np.ndarray, ...]
    c: np.ndarray
    h_min: float
    h_max: float
    rate: float | None
    name: str

    @property
    def constant(self) -> bool:
        return self.h_max == self.h_min

    @property
    def matrices(self) -> list[np.ndarray]:
        """``B C`` at each vertex, ``(m, m)``."""
        return [b @ self.c for b in self.b_vertices]


@dataclass(frozen=True)
class DelaySystem:
    """``x' = a x + sum_c B_c y_c(t - tau_c)`` on one axis (or one invariant block of it)."""

    a: np.ndarray
    channels: tuple[DelayChannel, ...]
    label: str = ""

    @property
    def size(self) -> int:
        return self.a.shape[0]

    def with_channels(self, channels: tuple[DelayChannel, ...]) -> DelaySystem:
        return DelaySystem(self.a, channels, self.label)


# ----- the loop ----------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class LoopDescription:
    """Everything about the flown loop that a certificate depends on (module docstring).

    Parameters
    ----------
    topology : Topology
        The graph (weights a_ij).
    alpha, gamma : float
        Gains (> 0).
    law : str
        ``compensated``, ``literal`` or ``velocity_predict``.
    network_delay_s : float
        d, the bound of the network delay process (s); 0 for no delay.
    delay_rate : float or None
        rho, the bound on the network delay's rate; ``None`` when the process has no rate bound.
    per_link : bool
        Each directed link has its own delay signal (else one shared signal).
    constant_delay_s : float or None
        The value of a constant shared delay (for the exact margin and the literal law's offsets).
    semantics : str
        ``ideal`` or ``packet``.
    broadcast_period_s : float or None
        Packets: the broadcast period h_b (s).
    loss_probability : float
        Packets: independent loss probability.
    max_consecutive_losses : int or None
        Packets: assumed bound k on consecutive losses on any link (``None``: none assumed).
    jitter_s : float
        Bound of extra per-message delay (s).
    hold_s : float
        The law's zero-order hold period h_c (s); 0 for a continuous law.
    lags : dict or None
        Axis name -> :class:`AxisLag` of the aircraft's response (``None``: double integrators).
    lead_s : float
        Lag compensation tau_L (s) of the own state (used only with ``lags``).
    reference_speed_mps : float
        |p0| (the literal law's offset scales with it).
    label : str
        What this loop is (``"flown: JSBSim network, 20 Hz law"`` ...).
    """

    topology: Topology
    alpha: float
    gamma: float
    law: LawKind = "compensated"
    network_delay_s: float = 0.0
    delay_rate: float | None = 0.0
    per_link: bool = False
    constant_delay_s: float | None = None
    semantics: Literal["ideal", "packet"] = "ideal"
    broadcast_period_s: float | None = None
    loss_probability: float = 0.0
    max_consecutive_losses: int | None = None
    jitter_s: float = 0.0
    hold_s: float = 0.0
    lags: dict[str, AxisLag] | None = None
    lead_s: float = 0.0
    reference_speed_mps: float = 0.0
    label: str = ""
    notes: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        check_gains(self.alpha, self.gamma)
        if self.law not in LAWS:
            raise InputError("control.law", self.law, f"allowed: {', '.join(LAWS)}")
        for name in ("network_delay_s", "jitter_s", "hold_s", "lead_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise InputError(name, v, "must be finite and >= 0 (s)")
        if self.delay_rate is not None and not 0 <= self.delay_rate < 1:
            raise InputError("delay.max_rate", self.delay_rate, "must be in [0, 1)")
        if self.semantics == "packet" and not (self.broadcast_period_s and self.broadcast_period_s > 0):
            raise InputError("network.broadcast_rate_hz", self.broadcast_period_s, "packets need a broadcast rate > 0")
        if self.lags is not None and set(self.lags) != set(AXES):
            raise InputError("lags", sorted(self.lags), f"needs one response per axis: {', '.join(AXES)}")

    # ----- the delay class ------------------------------------------------------------------------------
    @property
    def n(self) -> int:
        return self.topology.n

    @property
    def packet_age_s(self) -> float | None:
        """Bound of the age of a held packet beyond the network delay, (k + 1) h_b (s); ``None`` when losses
        are possible and no bound on consecutive losses is assumed; 0 for the ideal network."""
        if self.semantics != "packet":
            return 0.0
        k = self.max_consecutive_losses
        if k is None:
            if self.loss_probability > 0:
                return None
            k = 0
        return (k + 1) * float(self.broadcast_period_s)

    def effective_delay_s(self, network_delay_s: float | None = None) -> float | None:
        """The bound of the delay the law's neighbour terms see: d + jitter + (k + 1) h_b + h_c (s), for the
        loop's d or the given one; ``None`` when there is no deterministic bound (losses, no k)."""
        age = self.packet_age_s
        if age is None:
            return None
        d = self.network_delay_s if network_delay_s is None else network_delay_s
        return d + self.jitter_s + age + self.hold_s

    @property
    def effective_max_delay_s(self) -> float | None:
        return self.effective_delay_s()

    @property
    def rate_bounded(self) -> bool:
        """Whether the neighbour delay has a rate bound rho < 1: only an ideal network feeding a continuous
        law (packets and sample-and-hold make the delay a sawtooth of slope 1)."""
        return (self.semantics == "ideal" and self.hold_s == 0 and self.jitter_s == 0
                and self.delay_rate is not None)

    @property
    def rate(self) -> float | None:
        return self.delay_rate if self.rate_bounded else None

    @property
    def own_delay_s(self) -> tuple[float, float]:
        """Interval of the own-state delay: (theta, theta + h_c) with theta the dead time (0 without lags);
        the same on every axis unless the lags differ (:meth:`systems` uses each axis' own)."""
        return 0.0, self.hold_s

    @property
    def identical_axes(self) -> bool:
        """Double-integrator loops have three identical, decoupled axes: certify one."""
        return self.lags is None

    @property
    def shared_delay(self) -> bool:
        """One delay signal for every link (the modal / symmetry splitting is exact only then)."""
        return not self.per_link

    @property
    def max_message_age_s(self) -> float | None:
        """Largest age of a message when the law uses it (velocity_predict multiplies p_j by it)."""
        eff = self.effective_delay_s()
        return None if eff is None else eff - self.hold_s

    def with_network_delay(self, d: float) -> LoopDescription:
        """The same loop with another network delay bound (for the bisection of d*)."""
        from dataclasses import replace

        const = d if self.constant_delay_s is not None else None
        return replace(self, network_delay_s=float(d), constant_delay_s=const)

    # ----- per-axis systems -------------------------------------------------------------------------------
    def local_model(self, axis: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float]:
        """One agent's axis model: ``(F, b, f_own, f_nb, theta)``; state ``z = (q, p, lag states)``."""
        g = self.gamma
        if self.lags is None:
            f = np.array([[0.0, 1.0], [0.0, 0.0]])
            return f, np.array([0.0, 1.0]), np.array([1.0, g]), np.array([1.0, g]), 0.0
        lag = self.lags[axis]
        r = lag.order
        c = 2 + r
        f = np.zeros((c, c))
        f[0, 1] = 1.0
        f[1, 2:] = lag.c
        f[2:, 2:] = lag.a
        b = np.zeros(c)
        b[2:] = lag.b
        f_nb = np.zeros(c)
        f_nb[:2] = 1.0, g
        tl = self.lead_s
        f_own = f_nb.copy()
        f_own[1] = g + tl
        f_own[2:] = g * tl * lag.c  # pbar + tau_L a, with a = C x_lag
        return f, b, f_own, f_nb, lag.dead_time_s

    def systems(self, network_delay_s: float | None = None) -> list[DelaySystem]:
        """The delay system of each axis (one when the axes are identical) for the loop's network delay
        bound d, or the one given. Raises :class:`ValueError` when the delay has no deterministic bound."""
        eff = self._effective_or_raise(network_delay_s)
        kmat = np.diag(self.topology.degrees + self.alpha)
        adj = np.asarray(self.topology.adjacency, dtype=float)
        return [self._axis_system(axis, eff, network_delay_s, kmat, adj) for axis in self.axes]

    @property
    def axes(self) -> tuple[str, ...]:
        return ("along",) if self.identical_axes else AXES

    def block_systems(self, network_delay_s: float | None = None) -> list[list[tuple[DelaySystem, tuple]]]:
        """Per axis, the exact splitting of its system into invariant blocks (shared delay only): a list of
        ``(block system, bases)`` with one orthonormal agent basis V ``(n, n_b)`` per copy of the block (the
        block's state is ``kron(I_c, V)' x``). A per-link loop is one block (the splitting needs one shared
        delay signal)."""
        from cosim.stability.error_system import invariant_subspaces

        eff = self._effective_or_raise(network_delay_s)
        if not self.shared_delay:
            return [[(sys_, (np.eye(self.n),))] for sys_ in self.systems(network_delay_s)]
        subs = invariant_subspaces(self.topology, self.alpha)
        return [[(self._axis_system(axis, eff, network_delay_s, sub.k, sub.a), sub.bases) for sub in subs]
                for axis in self.axes]

    def _effective_or_raise(self, network_delay_s: float | None) -> float:
        eff = self.effective_delay_s(network_delay_s)
        if eff is None:
            raise ValueError("no deterministic delay bound (packet loss with no bound on consecutive losses)")
        return eff

    def _axis_system(self, axis: str, eff: float, network_delay_s: float | None, kmat: np.ndarray,
                     adj: np.ndarray) -> DelaySystem:
        f, b, f_own, f_nb, theta = self.local_model(axis)
        nb = adj.shape[0]
        a = np.kron(f, np.eye(nb))
        channels: list[DelayChannel] = []
        own_lo, own_hi = theta, theta + self.hold_s
        if own_hi > 0:
            what = [f"sample-and-hold {self.hold_s:g} s" if self.hold_s else "",
                    f"dead time {theta:g} s" if theta else ""]
            if self.lags is None:  # full-state channel (the functional on x, as the single-delay criteria)
                own_b, own_c = (np.kron(np.outer(b, f_own), -kmat),), np.eye(a.shape[0])
            else:  # the delayed signal is the own term o_i = f_own . z_i alone: smaller LMIs for lag models
                own_b, own_c = (np.kron(b[:, None], -kmat),), np.kron(f_own[None, :], np.eye(nb))
            channels.append(DelayChannel(own_b, own_c, own_lo, own_hi, None if self.hold_s else 0.0,
                                         "own state (" + ", ".join(x for x in what if x) + ")"))
        else:
            a = a + np.kron(np.outer(b, f_own), -kmat)
        lo, hi = theta, theta + eff
        const = self.constant_delay_s if network_delay_s is None else (
            network_delay_s if self.constant_delay_s is not None else None)
        rate = self.rate
        ages = (0.0, eff - self.hold_s)
        if const is not None and self.rate_bounded and self.shared_delay:
            lo = hi = theta + const
            rate = 0.0
            ages = (const, const)  # the message age is the delay itself
        elif const is not None:
            # a constant network delay under packets, jitter or the hold: the sawtooth rides on top of it, so the
            # delay never drops below it (an interval delay, far less conservative than [0, eff])
            lo = theta + const
            ages = (const, eff - self.hold_s)
        for name, bs, c in self._neighbour_terms(b, f_nb, adj, ages):
            if hi == 0:  # no delay at all: the term is part of the undelayed matrix
                a = a + bs[0] @ c
                continue
            channels.append(DelayChannel(bs, c, lo, hi, rate, name))
        return DelaySystem(a, tuple(channels), axis)

    def _neighbour_terms(self, b: np.ndarray, f_nb: np.ndarray, adj: np.ndarray, ages: tuple[float, float]):
        """(name, B vertices, C) of the neighbour channel(s); ``ages``: the range of the message age that
        velocity_predict multiplies p_j by (the vertices of its coefficient gamma + age)."""
        n, c = adj.shape[0], b.size
        coeffs = [f_nb]
        if self.law == "velocity_predict":  # p_j weighted by gamma + age, age in [ages[0], ages[1]]
            coeffs = []
            for age in sorted(set(ages)):
                v = f_nb.copy()
                v[1] += age
                coeffs.append(v)
        if self.shared_delay:
            # the delayed signal is what the neighbours send: their (q, p) (the whole state of a double integrator)
            sel = np.eye(c)[:2]
            bs = tuple(np.kron(np.outer(b, fv[:2]), adj) for fv in coeffs)
            yield "neighbours", bs, np.kron(sel, np.eye(n))
            return
        # one channel per directed link j -> i; the delayed signal is the sender's (q_j, p_j)
        sel = np.zeros((2, c))
        sel[0, 0] = sel[1, 1] = 1.0
        for i, j in zip(*np.nonzero(adj > 0), strict=True):
            e_i, e_j = np.eye(n)[i], np.eye(n)[j]
            cm = np.kron(sel, e_j[None, :])  # (2, c n)
            bs = tuple(np.kron(b[:, None] * fv[None, :2], (adj[i, j] * e_i)[:, None]) for fv in coeffs)
            yield f"link {j + 1}->{i + 1}", bs, cm

    # ----- description ------------------------------------------------------------------------------------
    def describe(self) -> dict[str, Any]:
        """JSON-ready summary (the ``loop`` object of a certificate)."""
        eff = self.effective_max_delay_s
        out = {
            "label": self.label,
            "law": self.law,
            "per_link": bool(self.per_link),
            "semantics": self.semantics,
            "network_delay_s": self.network_delay_s,
            "constant_delay_s": self.constant_delay_s,
            "effective_max_delay_s": eff,
            "rate_bounded": bool(self.rate_bounded),
            "rate": self.rate,
            "hold_s": self.hold_s,
            "broadcast_period_s": self.broadcast_period_s,
            "loss_probability": self.loss_probability,
            "max_consecutive_losses": self.max_consecutive_losses,
            "jitter_s": self.jitter_s,
            "aircraft_lags": None if self.lags is None else {k: v.to_dict() for k, v in self.lags.items()},
            "lead_s": self.lead_s if self.lags is not None else 0.0,
            "topology": self.topology.name,
            "n": self.n,
            "alpha": self.alpha,
            "gamma": self.gamma,
        }
        out["summary"] = self.summary()
        return out

    def summary(self) -> str:
        """One line: what loop this is."""
        parts = [f"{self.law} law", "per-link delays" if self.per_link else "one shared delay"]
        if self.semantics == "packet":
            k = self.max_consecutive_losses
            parts.append(f"packets every {self.broadcast_period_s:g} s"
                         + (f", loss {self.loss_probability:g}" if self.loss_probability else "")
                         + (f", at most {k} consecutive losses" if k is not None else ""))
        else:
            parts.append("ideal network")
        if self.hold_s:
            parts.append(f"law held {self.hold_s:g} s")
        if self.lags is not None:
            parts.append("aircraft response " + "; ".join(f"{a}: {lag.label}" for a, lag in self.lags.items()))
        eff = self.effective_max_delay_s
        low = self.constant_delay_s if self.constant_delay_s is not None else 0.0
        bound = "no deterministic delay bound" if eff is None else f"delay in [{low:.4g}, {eff:.4g}] s"
        rate = f", rate <= {self.rate:g}" if self.rate_bounded else ", not rate-bounded"
        return ", ".join(parts) + f"; {bound}{rate if eff is not None else ''}"


# ----- from a scenario -----------------------------------------------------------------------------------------


def ideal_loop(topology: Topology, alpha: float, gamma: float, d: float | None, rho: float | None, *,
               law: LawKind = "compensated", per_link: bool = False, constant: bool = False,
               label: str = "") -> LoopDescription:
    """The paper's loop: double integrators, ideal network, continuous law, delay in [0, d] with rate rho."""
    d = 0.0 if d is None else float(d)
    return LoopDescription(topology, float(alpha), float(gamma), law, d, None if rho is None else float(rho),
                           per_link, d if constant else None, label=label or "ideal delayed double integrators")


def _fault_terms(scenario) -> tuple[float, float]:
    """(largest jitter (s), loss probability) of a packet network with the scenario's fault timeline: the
    ``jitter`` faults add to the delay bound, ``burst_loss`` faults make messages lossy."""
    from cosim.network.faults import loss_probability_bound, max_jitter_s

    return float(max_jitter_s(scenario)), loss_probability_bound(scenario)


def loop_from_scenario(scenario, model: Literal["flown", "reference"] = "flown",
                       lags: dict[str, AxisLag] | None = None) -> LoopDescription:
    """The loop a scenario flies.

    Parameters
    ----------
    scenario : Scenario
        The validated scenario.
    model : str
        ``flown``: the loop of the scenario's flight (JSBSim/point-mass: its network and the law's hold at
        ``control.control_rate_hz``; for ``model = "reference"`` scenarios the reference loop);
        ``reference``: the ideal reference run (continuous law, ideal network) -- unless the scenario has a
        ``[[faults]]`` timeline: its reference then flies behind the flown network and timeline with the law
        held (:func:`cosim.pointmass.reference_with_faults`), and that loop (without lags) is the one described.
    lags : dict, optional
        The aircraft's identified response per axis: gives the aircraft's loop (with the lead
        ``flight.lag_compensation_s``).
    """
    dl, net = scenario.delay, scenario.network
    d = 0.0 if dl.kind == "none" else float(dl.max_delay_s)
    rho = 0.0 if dl.kind in ("constant", "none") else float(dl.max_rate)
    constant = dl.constant_value_s if dl.kind == "constant" else (0.0 if dl.kind == "none" else None)
    per_link = bool(dl.per_link) and dl.kind in ("sinusoidal", "random")
    base = dict(topology=scenario.build_topology(), alpha=scenario.control.alpha, gamma=scenario.control.gamma,
                law=scenario.control.law, network_delay_s=d, delay_rate=rho, per_link=per_link,
                constant_delay_s=constant, reference_speed_mps=float(np.linalg.norm(scenario.reference.velocity_mps)))
    reference = model == "reference" or scenario.model == "reference"
    if reference and not scenario.faults:
        return LoopDescription(**base, label="reference: ideal network, continuous law")
    if reference:
        lags = None
    packet = net.semantics == "packet"
    k = getattr(net, "max_consecutive_losses", None)
    jitter, loss = _fault_terms(scenario) if packet else (0.0, 0.0)
    hold = 1.0 / float(scenario.control.control_rate_hz)
    label = ("aircraft" if lags is not None else "reference behind the fault timeline" if reference else "flown") + (
        f": packets at {net.broadcast_rate_hz:g} Hz" if packet else ": ideal network") + (
        f", law held at {scenario.control.control_rate_hz:g} Hz")
    return LoopDescription(**base, semantics="packet" if packet else "ideal",
                           broadcast_period_s=1.0 / float(net.broadcast_rate_hz) if packet else None,
                           loss_probability=loss,
                           max_consecutive_losses=k, jitter_s=jitter, hold_s=hold, lags=lags,
                           lead_s=float(scenario.flight.lag_compensation_s) if lags is not None else 0.0,
                           label=label)
