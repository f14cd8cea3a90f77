r"""The consensus formation law with delayed neighbour data, vectorised over agents (and runs).

Receiver i knows its own state q_i(t), p_i(t) (m, m/s) and, from each neighbour j, the last message
received: a position \hat q_{ij}, a velocity \hat p_{ij} and the message's send time t_{ij}
(so the age is tau_{ij} = t - t_{ij}; for the ideal network \hat q_{ij} = q_j(t - tau_{ij}(t))).
With the formation offsets c_i and the reference q0(t), p0(t), u0(t) known to all agents, the
virtual acceleration (m/s^2) is

    u_i = sum_j a_ij [ (\tilde q_{ij} - c_j) - (q_i - c_i) + gamma (\tilde p_{ij} - p_i) ]
          + u0(t) - alpha [ (q_i - c_i) - q0(t) + gamma (p_i - p0(t)) ]

where the neighbour estimate (\tilde q_{ij}, \tilde p_{ij}) depends on the law variant:

* ``literal`` (the paper as printed): \tilde q = \hat q_{ij}, \tilde p = \hat p_{ij}. With a moving
  reference this leaves a steady error, -(L + alpha I)^{-1} D 1 p0 tau for constant tau and p0
  (THEORY.md 2.1).
* ``compensated`` (the default; THEORY.md 2.1): \tilde q = \hat q_{ij} + q0(t) - q0(t_{ij}),
  \tilde p = \hat p_{ij} + p0(t) - p0(t_{ij}). Then \tilde q - c_j - q0(t) = qbar_j(t_{ij}) and
  \tilde p - p0(t) = pbar_j(t_{ij}): the error system is exactly the paper's
  eps' = A0 eps + A1 eps(t - tau), per axis, whatever the reference motion.
* ``velocity_predict`` (the tempting wrong fix, for study): \tilde q = \hat q_{ij} + tau_{ij} \hat p_{ij},
  \tilde p = \hat p_{ij}. For straight flight it removes the steady error but changes the loop to
  eps' = A0 eps + [[0, 0], [A, (gamma + tau) A]] eps(t - tau) (unstable beyond tau = 0.9925 s on
  the paper's graph with alpha = gamma = 1).

The same object serves the ideal reference simulator and the JSBSim coordinator.

Faults (:mod:`cosim.network.faults`). :meth:`FormationLaw.control`, :meth:`~FormationLaw.coupling` and
:meth:`~FormationLaw.control_from_coupling` take an optional ``active`` ``(..., n, n)`` bool mask (the
channel's ``NeighbourView.active``) and optional ``adjacency`` weights ``(..., n, n)`` (the planned graph
after a topology switch; default the law's own): the sum runs over the active links of that graph and the
degree term uses their degree, deg_i = sum_j a_ij active_ij -- the law on the remaining graph. With
neither given, or an all-true mask, the arithmetic is the original one, bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal

import numpy as np

from cosim.errors import InputError

LawKind = Literal["compensated", "literal", "velocity_predict"]
LAWS: tuple[str, ...] = ("compensated", "literal", "velocity_predict")

RefState = tuple[np.ndarray, np.ndarray, np.ndarray]
#: ``reference(t) -> (q0, p0, u0)``, each ``t.shape + (3,)`` (m, m/s, m/s^2), e.g. ``Scenario.reference_state``.
ReferenceFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


class QuadraticReference:
    """q0(t) = q0(0) + p0 t + u0 t^2 / 2 (NED; m, m/s, m/s^2): the scenario's reference as a fast callable.

    Same arithmetic as :meth:`cosim.scenario.Scenario.reference_state` (which re-reads its lists on
    every call); returns ``(q0, p0, u0)``, each ``t.shape + (3,)``.
    """

    def __init__(self, position: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray):
        self.position = np.asarray(position, dtype=float).reshape(3)
        self.velocity = np.asarray(velocity, dtype=float).reshape(3)
        self.acceleration = np.asarray(acceleration, dtype=float).reshape(3)
        if not all(np.all(np.isfinite(v)) for v in (self.position, self.velocity, self.acceleration)):
            raise InputError("reference", "non-finite", "position, velocity and acceleration must be finite")

    def __call__(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)[..., None]
        u0 = self.acceleration
        q0 = self.position + self.velocity * t + 0.5 * u0 * t**2
        acc = np.empty_like(q0)
        acc[...] = u0  # (a broadcast copy; np.broadcast_to costs more here, this is called per RK stage)
        return q0, self.velocity + u0 * t, acc


class FormationLaw:
    """The formation law of the module docstring.

    Args:
        adjacency: ``(n, n)`` symmetric nonnegative weights a_ij (row i: receiver).
        alpha: pinning gain to the reference (> 0, 1/s^2 on positions).
        gamma: velocity weight (> 0, s).
        offsets: ``(n, 3)`` formation offsets c_i (m, NED).
        reference: ``reference(t) -> (q0, p0, u0)``; only the compensated law evaluates it at send times.
        law: ``compensated`` (default), ``literal`` or ``velocity_predict``.
    """

    def __init__(self, adjacency: np.ndarray, alpha: float, gamma: float, offsets: np.ndarray,
                 reference: ReferenceFn, law: LawKind = "compensated"):
        a = np.asarray(adjacency, dtype=float)
        if a.ndim != 2 or a.shape[0] != a.shape[1] or not np.all(np.isfinite(a)) or np.any(a < 0):
            raise InputError("formation.adjacency", a.shape, "must be a finite nonnegative (n, n) matrix")
        n = a.shape[0]
        c = np.asarray(offsets, dtype=float)
        if c.shape != (n, 3) or not np.all(np.isfinite(c)):
            raise InputError("formation.offsets", c.shape, f"must be a finite ({n}, 3) array (m)")
        for name, val in (("alpha", alpha), ("gamma", gamma)):
            if not (np.isfinite(val) and val > 0):
                raise InputError(f"control.{name}", val, "must be a finite number > 0")
        if law not in LAWS:
            raise InputError("control.law", law, f"allowed: {', '.join(LAWS)}")
        if not callable(reference):
            raise InputError("formation.reference", reference, "must be a function t -> (q0, p0, u0)")
        self.adjacency = a
        self.mask = a > 0
        self.degrees = a.sum(axis=1)
        self.alpha = float(alpha)
        self.gamma = float(gamma)
        self.offsets = c
        self.reference = reference
        self.law: LawKind = law
        self._ac = a @ c  # sum_j a_ij c_j, (n, 3)
        # Link list (receiver-major, as np.nonzero returns it) for the sparse form of the law.
        rows, cols = np.nonzero(self.mask)
        self.link_rows, self.link_cols = rows, cols
        self.link_weights = a[rows, cols]
        starts = np.flatnonzero(np.r_[True, rows[1:] != rows[:-1]]) if rows.size else np.zeros(0, dtype=np.intp)
        self._row_starts = starts
        self._row_ids = rows[starts]

    @classmethod
    def from_scenario(cls, scenario: Any, law: LawKind | None = None) -> FormationLaw:
        """The law of a :class:`cosim.scenario.Scenario` (its graph, gains, offsets, reference, variant)."""
        ref = scenario.reference
        reference = QuadraticReference(ref.position_m, ref.velocity_mps, ref.acceleration_mps2)
        return cls(scenario.build_topology().adjacency, scenario.control.alpha, scenario.control.gamma,
                   scenario.offsets, reference, law or scenario.control.law)

    @property
    def n(self) -> int:
        return self.adjacency.shape[0]

    def with_law(self, law: LawKind) -> FormationLaw:
        """The same gains and graph with another variant."""
        return FormationLaw(self.adjacency, self.alpha, self.gamma, self.offsets, self.reference, law)

    def weights(self, active: np.ndarray | None = None, adjacency: np.ndarray | None = None) -> np.ndarray | None:
        """The weights a_ij active_ij the law sums over, ``(..., n, n)``; None when they are the law's own
        (no ``adjacency`` and ``active`` None or true on every link)."""
        if adjacency is None:
            if active is None:
                return None
            active = np.asarray(active, dtype=bool)
            if np.all(active | ~self.mask):
                return None
            return np.where(active, self.adjacency, 0.0)
        a = np.asarray(adjacency, dtype=float)
        if a.shape[-2:] != self.adjacency.shape or not np.all(np.isfinite(a)) or np.any(a < 0):
            raise InputError("formation.adjacency", a.shape, f"must be finite nonnegative (..., {self.n}, {self.n})")
        return a if active is None else np.where(active, a, 0.0)

    def neighbour_estimates(self, t: np.ndarray | float, q_recv: np.ndarray, p_recv: np.ndarray,
                            t_send: np.ndarray, mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(\tilde q, \tilde p), each ``(..., n, n, 3)``: what receiver i uses for sender j at time t.

        Entries without a link (of ``mask``, ``(..., n, n)`` bool, default the law's graph) are set to 0
        (they may be NaN on input).
        """
        t = np.asarray(t, dtype=float)
        mask = self.mask if mask is None else mask
        link = mask[..., None]
        q_recv = np.where(link, q_recv, 0.0)
        p_recv = np.where(link, p_recv, 0.0)
        if self.law == "literal":
            return q_recv, p_recv
        t_send = np.where(mask, t_send, t[..., None, None])
        if self.law == "compensated":
            q0_now, p0_now, _ = self.reference(t)
            q0_s, p0_s, _ = self.reference(t_send)
            return (q_recv + (q0_now[..., None, None, :] - q0_s),
                    p_recv + (p0_now[..., None, None, :] - p0_s))
        age = (t[..., None, None] - t_send)[..., None]
        return q_recv + age * p_recv, p_recv

    def coupling(self, t: np.ndarray | float, q_recv: np.ndarray, p_recv: np.ndarray,
                 t_send: np.ndarray, active: np.ndarray | None = None,
                 adjacency: np.ndarray | None = None) -> np.ndarray:
        """The neighbour term w_i = sum_j a_ij [(\tilde q_ij - c_j) + gamma \tilde p_ij], ``(..., n, 3)``.

        It depends on the received data only, so a solver can compute it once per set of messages and
        reuse it across integration stages (:meth:`control_from_coupling`). Arguments as in :meth:`control`.
        """
        return self._coupling(t, q_recv, p_recv, t_send, self.weights(active, adjacency))

    def _coupling(self, t, q_recv, p_recv, t_send, w: np.ndarray | None) -> np.ndarray:
        if w is None:
            q_til, p_til = self.neighbour_estimates(t, q_recv, p_recv, t_send)
            # An explicit sum (not einsum/matmul, whose BLAS paths depend on the batch size) keeps a batch
            # of runs bit-for-bit equal to the runs done one by one.
            return (self.adjacency[:, :, None] * (q_til + self.gamma * p_til)).sum(axis=-2) - self._ac
        q_til, p_til = self.neighbour_estimates(t, q_recv, p_recv, t_send, w > 0)
        wc = w[..., None]
        return (wc * (q_til + self.gamma * p_til)).sum(axis=-2) - (wc * self.offsets).sum(axis=-2)

    def coupling_links(self, t: np.ndarray | float, q_recv: np.ndarray, p_recv: np.ndarray,
                       t_send: np.ndarray, now: RefState | None = None,
                       weights: np.ndarray | None = None) -> np.ndarray:
        """:meth:`coupling` with the messages given per link: cost O(links), not O(n^2).

        Args:
            q_recv, p_recv: ``(..., E, 3)``; entry e is sender ``link_cols[e]``'s position / velocity as
                received by ``link_rows[e]`` (E = number of directed links, receiver-major order).
            t_send: ``(..., E)`` their send times (s).
            now: ``reference(t)`` if the caller has it already (a solver precomputes it on its grid).
            weights: ``(E,)`` the links' weights now (None: the law's, ``link_weights``).
        Returns w, ``(..., n, 3)``.
        """
        t = np.asarray(t, dtype=float)
        if self.law == "literal":
            q_til, p_til = q_recv, p_recv
        elif self.law == "compensated":
            q0_now, p0_now, _ = self.reference(t) if now is None else now
            q0_s, p0_s, _ = self.reference(t_send)
            q_til = q_recv + (q0_now[..., None, :] - q0_s)
            p_til = p_recv + (p0_now[..., None, :] - p0_s)
        else:
            q_til = q_recv + (t[..., None] - t_send)[..., None] * p_recv
            p_til = p_recv
        lw = self.link_weights if weights is None else weights
        x = lw[:, None] * (q_til + self.gamma * p_til)
        ac = self._ac if weights is None else self._per_receiver(lw[:, None] * self.offsets[self.link_cols])
        return self._per_receiver(x) - ac

    def control_links(self, t: float, q: np.ndarray, p: np.ndarray, q_recv: np.ndarray, p_recv: np.ndarray,
                      t_send: np.ndarray, active: np.ndarray | None = None) -> np.ndarray:
        """:meth:`control` with the messages given per link of the law's graph (:meth:`coupling_links`; e.g.
        :meth:`cosim.network.channel.Channel.receive_links`): ``(n, 3)``. ``active`` ``(E,)`` bool: the links
        the law may use (None: all), as :meth:`control`'s ``active`` on those entries."""
        if active is None or active.all():
            return self._control_from(t, q, p, self.coupling_links(t, q_recv, p_recv, t_send), None, None)
        w = np.where(active, self.link_weights, 0.0)
        coupling = self.coupling_links(t, q_recv, p_recv, t_send, weights=w)
        return self._control_from(t, q, p, coupling, None, None, degrees=self._per_receiver(w[:, None])[:, 0])

    def _per_receiver(self, x: np.ndarray) -> np.ndarray:
        """Sums over each receiver's links of ``x`` ``(..., E, k)`` -> ``(..., n, k)`` (0 for a receiver without
        links). Sequential per-receiver sums (reduceat over receiver-major links, not einsum/matmul): deterministic
        and batch-independent."""
        out = np.zeros((*x.shape[:-2], self.n, x.shape[-1]))
        if x.shape[-2]:
            out[..., self._row_ids, :] = np.add.reduceat(x, self._row_starts, axis=-2)
        return out

    def control_from_coupling(self, t: np.ndarray | float, q: np.ndarray, p: np.ndarray,
                              coupling: np.ndarray, now: RefState | None = None, active: np.ndarray | None = None,
                              adjacency: np.ndarray | None = None) -> np.ndarray:
        """u from the own state and the neighbour term w (:meth:`coupling`), ``(..., n, 3)`` (m/s^2):
        u_i = w_i - deg_i [(q_i - c_i) + gamma p_i] + u0 - alpha [(q_i - c_i) - q0 + gamma (p_i - p0)].

        ``now``: ``reference(t)`` if already computed; ``active``, ``adjacency`` as in :meth:`control` (the
        same as given to :meth:`coupling`)."""
        return self._control_from(t, q, p, coupling, now, self.weights(active, adjacency))

    def _control_from(self, t, q, p, coupling, now, w: np.ndarray | None,
                      degrees: np.ndarray | None = None) -> np.ndarray:
        q0, p0, u0 = self.reference(np.asarray(t, dtype=float)) if now is None else now
        own = q - self.offsets
        if degrees is None:
            degrees = self.degrees if w is None else w.sum(axis=-1)
        u = coupling - degrees[..., None] * (own + self.gamma * p)
        return u + u0[..., None, :] - self.alpha * ((own - q0[..., None, :]) + self.gamma * (p - p0[..., None, :]))

    def control(self, t: np.ndarray | float, q: np.ndarray, p: np.ndarray, q_recv: np.ndarray,
                p_recv: np.ndarray, t_send: np.ndarray, active: np.ndarray | None = None,
                adjacency: np.ndarray | None = None) -> np.ndarray:
        """Virtual accelerations u, shape ``(..., n, 3)`` (m/s^2).

        Args:
            t: current time (s), scalar or an array broadcastable to the leading shape ``(...)``.
            q, p: own positions and velocities ``(..., n, 3)`` (m, m/s).
            q_recv, p_recv: ``(..., n, n, 3)``; ``[..., i, j, :]`` is sender j's position / velocity as
                received by i (its value at the send time).
            t_send: ``(..., n, n)`` send times of those messages (s); ignored where a_ij = 0.
            active: ``(..., n, n)`` bool, the links the law may use (``NeighbourView.active``); None: all.
            adjacency: ``(..., n, n)`` weights of the graph in force (``NeighbourView.adjacency``, after a
                topology switch); None: the law's own.
        """
        w = self.weights(active, adjacency)
        return self._control_from(t, q, p, self._coupling(t, q_recv, p_recv, t_send, w), None, w)
