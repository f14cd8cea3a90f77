"""The message channel: what agent i knows of agent j at time t.

Every agent broadcasts ``(t_send, q_j, p_j)`` at ``network.broadcast_rate_hz`` (the coordinator
calls :meth:`Channel.broadcast` with the whole fleet's state). Link delays come from a delay
process (:mod:`cosim.network.delay`) whose ``tau(t)`` has shape ``t.shape + (n, n)``, entry
``[i, j]`` the delay on the link sender j -> receiver i. Two semantics:

``ideal``
    The receiver sees the sender's state at exactly ``t - tau_ij(t)`` -- the delay differential
    equation of the paper. The state between broadcasts is the cubic Hermite interpolant of the
    broadcast positions and velocities (its derivative gives the velocity), so the error is
    O(h^4) in q for a broadcast interval h. A query newer than the last broadcast extrapolates
    linearly with the last velocity. Queries before the first broadcast (t_first) follow the history
    option, the same as the reference simulator's (:mod:`cosim.reference.simulator`), so that both runs
    see the same start-up; the view is labelled with the query time s:

    * ``history = "moving"`` (default): straight unaccelerated flight, q(t_first) + (s - t_first)
      p(t_first), p(t_first) -- the first broadcast seeds the ring with virtual broadcasts of that line
      at the earlier broadcast instants, so the Hermite interpolant is exact there;
    * ``history = "constant"``: the first broadcast itself, the DDE's constant initial function (with
      the compensated law it makes a neighbour look |p0| tau ahead until t > tau).
``packet``
    Discrete messages: the message sent at ``t_s`` reaches receiver i at ``t_s + tau_ij(t_s)`` unless lost
    (independently, probability ``network.loss_probability``, from a seeded generator; with
    ``network.max_consecutive_losses`` = k a link that has lost k in a row delivers the next, so the network
    is the one the certificates assume -- the draws stay the same, and the fault timeline's burst losses and
    outages are not capped). Each receiver holds the *latest-sent* message that has arrived: a message older
    than the one held is ignored when it arrives (reordering). Before t_first: with ``"moving"`` the virtual
    broadcasts above were "sent" at t_first - k h (straight-flight states, delay tau(t_first - k h), never
    lost), and a receiver holds the latest of them that has arrived; with ``"constant"`` a receiver holds the
    sender's initial broadcast until the first message arrives.

Memory is bounded: only broadcasts younger than ``d + margin`` are kept (a ring of fixed size; with
faults, younger than ``max(d, stale_timeout_s) + margin``).

Faults (:mod:`cosim.network.faults`). Given a :class:`~cosim.network.faults.FaultTimeline`, both semantics
apply its schedule: a lost UAV's messages stop (sent at or after its loss time; nothing reaches it from then
on), a link carries nothing that would be on it during a ``link_down`` window or while the planned graph
lacks it (a topology switch). Packet semantics also apply the Gilbert-Elliott burst losses and the jitter
(both from the timeline: functions of the seed, link and message index). Ideal semantics is the continuum
version of the same rule: the state that reaches receiver i at time t is the sender's at t - tau_ij(t); when
that delivery is blocked, i holds the last state delivered before the blocked interval began (for a lost
sender j at T, its state at T; for an outage from T0, its state at T0 - tau(T0)), so the age grows as it does
for packets. ``NeighbourView.active`` then says which links the law may use: in the planned graph, something
delivered, and no older than ``stale_timeout_s``.
"""

from __future__ import annotations

import math
from typing import NamedTuple, Protocol

import numpy as np

from cosim.errors import InputError
from cosim.network.faults import FaultTimeline, IdealDelivery, stale_timeout_s


class DelayProcess(Protocol):
    def tau(self, t: np.ndarray | float) -> np.ndarray: ...


class NeighbourView(NamedTuple):
    """What every receiver knows of every sender.

    Attributes:
        q: ``(n, n, 3)`` position of sender j as known by receiver i (m, NED).
        p: ``(n, n, 3)`` velocity (m/s, NED).
        send_time: ``(n, n)`` time the known state was sent / valid (s).
        active: ``(n, n)`` bool, the links the law may use now: in the planned graph, something delivered,
            and no older than the stale timeout (None: every link of the channel's graph).
        adjacency: ``(n, n)`` weights of the planned graph now, when a topology switch changes it (None: the
            channel's graph).
    """

    q: np.ndarray
    p: np.ndarray
    send_time: np.ndarray
    active: np.ndarray | None = None
    adjacency: np.ndarray | None = None


class Channel:
    """Broadcast history plus delivery semantics for ``n`` agents.

    Args:
        adjacency: ``(n, n)`` graph; only linked pairs (``a_ij > 0``) exchange messages.
        delay: a delay process with ``tau(t) -> t.shape + (n, n)``.
        max_delay_s: the bound d of the delay (s); sets how much history is kept.
        semantics: ``"ideal"`` or ``"packet"``.
        broadcast_rate_hz: broadcast rate (Hz), used to size the history.
        loss_probability: packet semantics: probability that a message is lost, in [0, 1).
        rng: generator for losses (``scenario.rng("network")``).
        margin_s: extra history kept beyond d (s).
        history: the senders' state before the first broadcast, ``"moving"`` or ``"constant"``
            (module docstring; the scenario's ``initial.history``).
        timeline: the fault timeline (None or one without faults: none).
        stale_timeout_s: a link whose newest message is older than this is not ``active`` (s; None: no limit).
            Without a limit a long outage's held state may age out of the ideal ring and be clamped.
        per_link: packet semantics kept per link (:meth:`receive_links`; the same deliveries, bit for bit)
            where there is no fault timeline and the delay process has a value on every link; False keeps
            the ``(n, n)`` layout everywhere.
        max_consecutive_losses: packet semantics: after this many random losses in a row a link delivers
            the next message (None: no cap).
    """

    def __init__(
        self,
        adjacency: np.ndarray,
        delay: DelayProcess,
        max_delay_s: float,
        semantics: str = "ideal",
        broadcast_rate_hz: float = 20.0,
        loss_probability: float = 0.0,
        rng: np.random.Generator | None = None,
        margin_s: float = 0.5,
        history: str = "moving",
        timeline: FaultTimeline | None = None,
        stale_timeout_s: float | None = None,
        per_link: bool = True,
        max_consecutive_losses: int | None = None,
    ):
        if history not in ("moving", "constant"):
            raise InputError("initial.history", history, "must be 'moving' or 'constant'")
        if semantics not in ("ideal", "packet"):
            raise InputError("network.semantics", semantics, "must be 'ideal' or 'packet'")
        if not 0 <= loss_probability < 1:
            raise InputError("network.loss_probability", loss_probability, "must be in [0, 1)")
        if not broadcast_rate_hz > 0:
            raise InputError("network.broadcast_rate_hz", broadcast_rate_hz, "must be > 0")
        if semantics == "ideal" and loss_probability > 0:
            raise InputError("network.loss_probability", loss_probability, "needs network.semantics = 'packet'")
        self.adjacency = np.asarray(adjacency, dtype=float)
        self.n = self.adjacency.shape[0]
        self.timeline = timeline if timeline is not None and timeline.has_faults else None
        self.stale_timeout_s = None if stale_timeout_s is None else float(stale_timeout_s)
        self.links = self.adjacency > 0
        if self.timeline is not None:
            self.links = self.links | self.timeline.union_links
        self.delay = delay
        self.semantics = semantics
        self.loss_probability = float(loss_probability)
        if max_consecutive_losses is not None and not (isinstance(max_consecutive_losses, int | np.integer)
                                                       and max_consecutive_losses >= 0):
            raise InputError("network.max_consecutive_losses", max_consecutive_losses, "an integer >= 0, or none")
        self.max_consecutive_losses = max_consecutive_losses
        self._loss_run = np.zeros((self.n, self.n), dtype=np.int64)  # random losses in a row, per link
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.history = history
        self.broadcast_interval_s = 1.0 / float(broadcast_rate_hz)
        kept_s = max(max_delay_s, self.stale_timeout_s or 0.0) if self.timeline is not None else max_delay_s
        self.capacity = math.ceil((kept_s + margin_s) * broadcast_rate_hz) + 3
        n, h = self.n, self.capacity
        # Ordered ring: the newest broadcast is the last row; ``count`` rows are valid.
        self._t = np.full(h, -np.inf)
        self._q = np.zeros((h, n, 3))
        self._p = np.zeros((h, n, 3))
        self._arrival = None  # packet semantics in the (n, n) layout: (H, n, n) arrival times, inf = never
        self.count = 0
        self._cols = np.broadcast_to(np.arange(n), (n, n))
        # the links the delay process has a value on: delays are evaluated there only (E of n^2 entries; the full
        # matrix of a 100-UAV ring's per-link process was a third of the parent's time in a sharded run)
        mask = getattr(delay, "mask", None)
        carried = self.links if mask is None else self.links & np.asarray(mask, dtype=bool)
        self._link_rows, self._link_cols = np.nonzero(carried)
        self.link_rows, self.link_cols = np.nonzero(self.links)  # the links of receive_links
        # the per-link form applies: no fault timeline, and a delay process with a value on every link
        self._per_link_delays = (self.timeline is None and hasattr(delay, "tau_links")
                                 and self._link_rows.size == self.link_rows.size)
        self._held = None  # packet semantics: NeighbourView held by the receivers
        self._faults = None if self.timeline is None else _FaultRules(self.timeline, self.links, delay, semantics)
        # packets are kept per link (O(links) per broadcast and receive) wherever the per-link form applies,
        # unless ``per_link`` is False (the (n, n) layout, the reference the per-link one is tested against)
        self._packets = None
        if semantics == "packet":
            if per_link and self._per_link_delays:
                self._packets = _PacketLinks(h, self.link_rows, self.link_cols)
            else:
                self._arrival = np.full((h, n, n), np.inf)

    @classmethod
    def from_scenario(cls, scenario, adjacency: np.ndarray, delay: DelayProcess,
                      timeline: FaultTimeline | None = None, per_link: bool = True) -> Channel:
        """The scenario's channel; ``timeline`` defaults to ``FaultTimeline.from_scenario(scenario)``, and the
        delay process must cover its :attr:`~cosim.network.faults.FaultTimeline.union_links`. ``per_link``: as
        for the constructor."""
        d = 0.0 if scenario.delay.kind == "none" else scenario.delay.max_delay_s
        net = scenario.network
        timeline = FaultTimeline.from_scenario(scenario) if timeline is None else timeline
        return cls(adjacency, delay, d, net.semantics, net.broadcast_rate_hz, net.loss_probability,
                   scenario.rng("network"), history=scenario.initial.history, timeline=timeline,
                   stale_timeout_s=stale_timeout_s(scenario), per_link=per_link,
                   max_consecutive_losses=getattr(net, "max_consecutive_losses", None))

    # ----- sending ---------------------------------------------------------------------
    def broadcast(self, t: float, q: np.ndarray, p: np.ndarray) -> None:
        """Every agent sends its state at time ``t`` (s); ``q``, ``p`` are ``(n, 3)``."""
        if self.count and t <= self._t[-1]:
            raise ValueError(f"broadcast at t = {t} s is not after the previous one at {self._t[-1]} s")
        if self.count == 0 and self.history == "moving":
            self._seed_straight_flight(t, np.asarray(q, dtype=float), np.asarray(p, dtype=float))
        for buf in (self._t, self._q, self._p) + ((self._arrival,) if self._arrival is not None else ()):
            buf[:-1] = buf[1:]
        self._t[-1] = t
        self._q[-1] = q
        self._p[-1] = p
        self.count = min(self.count + 1, self.capacity)
        if self._packets is not None:
            lost = self._random_losses()
            lost = None if lost is None else lost[self.link_rows, self.link_cols]  # the (n, n) layout's draws
            self._packets.sent(t, self.delay.tau_links(t, self.link_rows, self.link_cols), lost, q, p)
        elif self.semantics == "packet":
            tau = self._delays(t)
            arrival = np.where(self.links, t + tau, np.inf)
            lost = self._random_losses()
            if lost is not None:
                arrival[lost] = np.inf
            if self._faults is not None:
                arrival = self._faults.packet_arrival(t, arrival)
            self._arrival[-1] = arrival
            if self._held is None:  # constant history: the initial broadcast is known to all
                self._held = NeighbourView(
                    np.broadcast_to(q, (self.n, self.n, 3)).copy(),
                    np.broadcast_to(p, (self.n, self.n, 3)).copy(),
                    np.full((self.n, self.n), float(t)),
                )
                self._forget_blocked()

    def _random_losses(self) -> np.ndarray | None:
        """``(n, n)`` bool: the messages of this broadcast lost at random (None without losses), after the cap
        on consecutive losses; the counts of losses in a row are kept per link."""
        if self.loss_probability == 0:
            return None
        lost = self.rng.random((self.n, self.n)) < self.loss_probability
        if self.max_consecutive_losses is not None:
            lost &= self._loss_run < self.max_consecutive_losses
            self._loss_run = np.where(lost, self._loss_run + 1, 0)
        return lost

    def _seed_straight_flight(self, t: float, q: np.ndarray, p: np.ndarray) -> None:
        """Fill the ring (but its newest row, shifted in by the first broadcast) with virtual broadcasts
        at ``t - k h``, k = capacity - 1 .. 1, of straight flight through ``(q, p)`` at ``t``."""
        k = np.arange(self.capacity - 1, 0, -1, dtype=float)
        times = t - k * self.broadcast_interval_s
        self._t[1:] = times
        self._q[1:] = q[None] + (times - t)[:, None, None] * p[None]
        self._p[1:] = p[None]
        self.count = self.capacity - 1
        if self.semantics != "packet":
            return
        tau = np.nan_to_num(np.asarray(self.delay.tau(times), dtype=float), nan=0.0)  # (K, n, n)
        if self._packets is not None:
            self._packets.seed(times, tau[:, self.link_rows, self.link_cols], self._q[1], p)
        else:
            self._arrival[1:] = np.where(self.links, times[:, None, None] + tau, np.inf)
            if self._faults is not None:
                self._arrival[1:] = self._faults.blocked_arrival(times, self._arrival[1:])
            # before anything has arrived a receiver knows the oldest virtual message (it arrives by
            # t - margin: the ring spans more than d)
            self._held = NeighbourView(
                np.broadcast_to(self._q[1], (self.n, self.n, 3)).copy(),
                np.broadcast_to(p, (self.n, self.n, 3)).copy(),
                np.full((self.n, self.n), float(times[0])),
            )
            self._forget_blocked()

    def _forget_blocked(self) -> None:
        """Packet semantics: the initial held message was never delivered on links blocked when it was sent
        (absent from the first planned graph, a lost end): mark them as holding nothing (send time -inf)."""
        if self._faults is not None:
            t0 = self._held.send_time[0, 0]
            blocked = np.isinf(self._faults.blocked_arrival(np.array([t0]), np.full((1, self.n, self.n), t0))[0])
            self._held.send_time[blocked & self.links] = -np.inf

    def _delays(self, t: float) -> np.ndarray:
        """``(n, n)`` delays at ``t`` (s) on the links, 0 elsewhere: ``tau(t)`` with NaN as 0."""
        if not hasattr(self.delay, "tau_links"):  # a bare DelayProcess protocol object
            return np.nan_to_num(np.asarray(self.delay.tau(t), dtype=float), nan=0.0)
        tau = np.zeros((self.n, self.n))
        tau[self._link_rows, self._link_cols] = self.delay.tau_links(t, self._link_rows, self._link_cols)
        return tau

    # ----- receiving -------------------------------------------------------------------
    def receive(self, t: float) -> NeighbourView:
        """Every receiver's view of every sender at time ``t`` (s). Entries of unlinked pairs
        hold the sender's current (latest broadcast) state and are not used by the law."""
        if self.count == 0:
            raise ValueError("receive() before the first broadcast")
        if self.semantics == "ideal":
            tau = self._delays(t)
            view = self.state_at(np.where(self.links, t - tau, t))
            never = np.zeros((self.n, self.n), dtype=bool)
            if self._faults is not None:
                view, never = self._faults.ideal_view(self, t, view)
        elif self._packets is not None:
            view, never = self._dense(*self._packets.receive(t, self._t, self._q, self._p))
        else:
            view, never = self._receive_packets(t)
        return view._replace(active=self._active(t, view.send_time, never),
                             adjacency=None if self._faults is None else self._faults.weights(t))

    def receive_links(self, t: float) -> NeighbourView | None:
        """:meth:`receive` per link, at a cost O(links) instead of O(n^2): ``q``, ``p`` ``(E, 3)`` and
        ``send_time`` ``(E,)`` for the links ``link_rows[e] <- link_cols[e]`` (receiver-major, as
        ``np.nonzero(links)``), ``active`` ``(E,)`` bool or None when every link is, ``adjacency`` None. The
        same values as :meth:`receive` on those links, bit for bit. None when that view is not the whole
        story -- a fault timeline, a delay process that leaves links out, packets not kept per link
        (``per_link``), an ideal link past the stale timeout -- and the caller must use :meth:`receive`."""
        if self.count == 0:
            raise ValueError("receive() before the first broadcast")
        if self._packets is not None:
            view, never = self._packets.receive(t, self._t, self._q, self._p)
            active = ~never
            if self.stale_timeout_s is not None:
                active &= (t - view.send_time) <= self.stale_timeout_s
            return view._replace(active=None if active.all() else active)
        if self.semantics != "ideal" or not self._per_link_delays:
            return None
        rows, cols = self.link_rows, self.link_cols
        send = t - self.delay.tau_links(t, rows, cols)
        if self.stale_timeout_s is not None and np.any(t - send > self.stale_timeout_s):
            return None
        return self.state_at(send, cols)

    def _dense(self, view: NeighbourView, never: np.ndarray) -> tuple[NeighbourView, np.ndarray]:
        """A per-link view ``(E, ...)`` in the ``(n, n)`` layout of :meth:`receive`: unlinked pairs hold the
        latest broadcast."""
        rows, cols = self.link_rows, self.link_cols
        q = self._q[-1][self._cols].copy()
        p = self._p[-1][self._cols].copy()
        send = np.full((self.n, self.n), self._t[-1])
        q[rows, cols], p[rows, cols], send[rows, cols] = view.q, view.p, view.send_time
        dense_never = np.zeros((self.n, self.n), dtype=bool)
        dense_never[rows, cols] = never
        return NeighbourView(q, p, send), dense_never

    def _active(self, t: float, send_time: np.ndarray, never: np.ndarray) -> np.ndarray:
        """``(n, n)`` bool: links of the planned graph with something delivered, no older than the timeout."""
        active = self.links.copy() if self._faults is None else self.timeline.topology_adjacency(t) > 0
        active &= ~never
        if self.stale_timeout_s is not None:
            active &= (t - send_time) <= self.stale_timeout_s
        return active

    def state_at(self, s: np.ndarray, senders: np.ndarray | None = None) -> NeighbourView:
        """Sender j's interpolated state at times ``s[i, j]`` (s), shape ``(n, n)``, or, with ``senders``
        (the shape of ``s``), sender ``senders[k]``'s at ``s[k]``; the send times returned are ``s`` itself
        (ideal semantics)."""
        k0 = self.capacity - self.count
        times = self._t[k0:]
        q, p = self._q[k0:], self._p[k0:]
        s = np.asarray(s, dtype=float)
        cols = self._cols if senders is None else senders
        if self.count == 1:
            return self._extrapolate(q[0], p[0], times[0], s, cols)
        # clamp to the stored span; beyond the newest sample extrapolate linearly
        s_in = np.clip(s, times[0], times[-1])
        idx = np.clip(np.searchsorted(times, s_in, side="right") - 1, 0, self.count - 2)
        t0, t1 = times[idx], times[idx + 1]
        h = (t1 - t0)[..., None]
        x = ((s_in - t0)[..., None]) / h
        q0, q1, p0, p1 = q[idx, cols], q[idx + 1, cols], p[idx, cols], p[idx + 1, cols]
        x2, x3 = x * x, x * x * x
        qi = (2 * x3 - 3 * x2 + 1) * q0 + (x3 - 2 * x2 + x) * h * p0 + (3 * x2 - 2 * x3) * q1 + (x3 - x2) * h * p1
        pi = ((6 * x2 - 6 * x) * (q0 - q1)) / h + (3 * x2 - 4 * x + 1) * p0 + (3 * x2 - 2 * x) * p1
        behind = s < times[0]
        if behind.any() and self.history == "moving":  # straight flight before the oldest broadcast kept
            dt = np.where(behind, s - times[0], 0.0)[..., None]
            qi = np.where(behind[..., None], q[0, cols] + dt * p[0, cols], qi)
            pi = np.where(behind[..., None], p[0, cols], pi)
        ahead = s > times[-1]
        if ahead.any():
            dt = np.where(ahead, s - times[-1], 0.0)[..., None]
            qi = np.where(ahead[..., None], q[-1, cols] + dt * p[-1, cols], qi)
            pi = np.where(ahead[..., None], p[-1, cols], pi)
        return NeighbourView(qi, pi, s.copy())

    @staticmethod
    def _extrapolate(q, p, t0, s, cols) -> NeighbourView:
        dt = np.maximum(s - t0, 0.0)[..., None]
        return NeighbourView(q[cols] + dt * p[cols], p[cols], s.copy())

    def _receive_packets(self, t: float) -> NeighbourView:
        held = self._held
        arrived = self._arrival <= t  # (H, n, n)
        send = np.where(arrived, self._t[:, None, None], -np.inf)
        best = np.argmax(send, axis=0)  # latest-sent arrived message per (i, j)
        best_t = np.take_along_axis(send, best[None], axis=0)[0]
        newer = best_t > held.send_time
        if newer.any():
            i, j = np.nonzero(newer)
            k = best[i, j]
            held.q[i, j] = self._q[k, j]
            held.p[i, j] = self._p[k, j]
            held.send_time[i, j] = best_t[i, j]
        # unlinked pairs, and links with nothing delivered yet: the latest broadcast (unused by the law, but finite)
        out_q, out_p, out_t = held.q.copy(), held.p.copy(), held.send_time.copy()
        never = self.links & np.isneginf(held.send_time)
        nl = ~self.links | never
        out_q[nl] = self._q[-1][self._cols[nl]]
        out_p[nl] = self._p[-1][self._cols[nl]]
        out_t[nl] = self._t[-1]
        return NeighbourView(out_q, out_p, out_t), never


class _PacketLinks:
    """Packet semantics on the E links only (no fault timeline): the arrival ring ``(H, E)`` and what each
    receiver holds of each sender, the O(links) counterpart of the channel's ``(H, n, n)`` ring. The same
    arithmetic on the same entries, so the same messages are delivered, bit for bit.

    Args:
        capacity: rows H of the channel's ring.
        rows, cols: ``(E,)`` receiver and sender of each link.
    """

    def __init__(self, capacity: int, rows: np.ndarray, cols: np.ndarray):
        self.rows, self.cols = rows, cols
        self.arrival = np.full((capacity, rows.size), np.inf)
        self.held: NeighbourView | None = None

    def sent(self, t: float, tau: np.ndarray, lost: np.ndarray | None, q: np.ndarray, p: np.ndarray) -> None:
        """The broadcast at ``t`` (s), already in the channel's ring: its arrival ``t + tau`` per link ``(E,)``,
        never where ``lost``; the first one is what every receiver holds (constant history)."""
        self.arrival[:-1] = self.arrival[1:]
        arrival = t + tau
        self.arrival[-1] = arrival if lost is None else np.where(lost, np.inf, arrival)
        if self.held is None:
            self.held = NeighbourView(q[self.cols].copy(), p[self.cols].copy(), np.full(self.rows.size, float(t)))

    def seed(self, times: np.ndarray, tau: np.ndarray, q_oldest: np.ndarray, p: np.ndarray) -> None:
        """Moving history: the virtual broadcasts at ``times`` ``(K,)`` arrive after ``tau`` ``(K, E)``; the
        oldest (``q_oldest`` ``(n, 3)``, velocity ``p``) is what every receiver holds."""
        self.arrival[1:] = times[:, None] + tau
        self.held = NeighbourView(q_oldest[self.cols].copy(), p[self.cols].copy(),
                                  np.full(self.rows.size, float(times[0])))

    def receive(self, t: float, ring_t: np.ndarray, ring_q: np.ndarray, ring_p: np.ndarray
                ) -> tuple[NeighbourView, np.ndarray]:
        """The latest-sent message delivered by ``t`` per link, ``(E, 3)``, ``(E, 3)``, ``(E,)`` (the channel's
        newest broadcast where nothing has arrived yet), and ``never`` ``(E,)``: nothing delivered yet."""
        held, cols = self.held, self.cols
        send = np.where(self.arrival <= t, ring_t[:, None], -np.inf)  # (H, E)
        best = np.argmax(send, axis=0)
        best_t = send[best, np.arange(cols.size)]
        newer = best_t > held.send_time
        if newer.any():
            e = np.nonzero(newer)[0]
            k = best[e]
            held.q[e], held.p[e], held.send_time[e] = ring_q[k, cols[e]], ring_p[k, cols[e]], best_t[e]
        never = np.isneginf(held.send_time)
        out_q, out_p, out_t = held.q.copy(), held.p.copy(), held.send_time.copy()
        out_q[never], out_p[never], out_t[never] = ring_q[-1][cols[never]], ring_p[-1][cols[never]], ring_t[-1]
        return NeighbourView(out_q, out_p, out_t), never


class _FaultRules:
    """A :class:`~cosim.network.faults.FaultTimeline`'s rules as a channel applies them (module docstring).

    Args:
        timeline: the timeline (with faults).
        links: ``(n, n)`` bool, the channel's links (every planned graph's).
        delay: the delay process (ideal semantics: :class:`~cosim.network.faults.IdealDelivery`).
        semantics: ``"ideal"`` or ``"packet"``.
    """

    def __init__(self, timeline: FaultTimeline, links: np.ndarray, delay: DelayProcess, semantics: str):
        self.timeline = timeline
        self.n = links.shape[0]
        down = timeline.down_intervals()
        rows, cols, start, end = zip(*down, strict=True) if down else ((), (), (), ())
        self.rows, self.cols = np.array(rows, dtype=np.intp), np.array(cols, dtype=np.intp)
        self.start, self.end = np.array(start, dtype=float), np.array(end, dtype=float)
        self._switches = bool(timeline.topology_switch_times)
        self._frozen: dict[tuple[int, int, float], tuple[np.ndarray, np.ndarray]] = {}
        if semantics == "ideal":
            self._ideal = IdealDelivery(timeline, delay, links)

    def weights(self, t: float) -> np.ndarray | None:
        """The planned graph's weights at ``t`` when switches change it, else None."""
        return self.timeline.topology_adjacency(t) if self._switches else None

    # ----- packet semantics ------------------------------------------------------------------
    def blocked_arrival(self, t_send: np.ndarray, arrival: np.ndarray) -> np.ndarray:
        """``arrival`` ``(K, n, n)`` of messages sent at ``t_send`` ``(K,)``, with inf where the schedule
        blocks them: lost sender (sent at or after its loss), lost receiver (arriving at or after its loss),
        or on the link during one of its down intervals (arrival >= start and send < end)."""
        loss = self.timeline.loss_time_s
        lost = (t_send[:, None, None] >= loss[None, None, :]) | (arrival >= loss[None, :, None])
        if self.rows.size:
            on_link = arrival[:, self.rows, self.cols]  # (K, M)
            k, m = np.nonzero((self.start <= on_link) & (self.end > t_send[:, None]))
            lost[k, self.rows[m], self.cols[m]] = True
        return np.where(lost, np.inf, arrival)

    def packet_arrival(self, t: float, arrival: np.ndarray) -> np.ndarray:
        """Arrival times ``(n, n)`` of the messages sent at ``t`` after jitter, burst loss and the schedule."""
        tl = self.timeline
        if tl.has_random:
            arrival = np.where(tl.burst_lost(t), np.inf, arrival + tl.jitter_s(t))
        return self.blocked_arrival(np.array([float(t)]), arrival[None])[0]

    # ----- ideal semantics -------------------------------------------------------------------
    def ideal_view(self, channel: Channel, t: float, view: NeighbourView) -> tuple[NeighbourView, np.ndarray]:
        """The ideal view at ``t`` with blocked deliveries replaced by the state held
        (:class:`~cosim.network.faults.IdealDelivery`); also ``(n, n)`` bool: nothing delivered yet."""
        hold = self._ideal.hold(t)
        if not hold.held.any():
            return view, hold.never
        q, p, sent = view.q.copy(), view.p.copy(), view.send_time.copy()
        for r, s in zip(*np.nonzero(hold.held), strict=True):
            key = (int(r), int(s), float(hold.send_time[r, s]))
            if key not in self._frozen:  # read from the ring once, at the first query in the block
                state = channel.state_at(np.full((self.n, self.n), key[2]))
                self._frozen[key] = (state.q[r, s], state.p[r, s])
            q[r, s], p[r, s] = self._frozen[key]
            sent[r, s] = key[2]
        return NeighbourView(q, p, sent), hold.never
