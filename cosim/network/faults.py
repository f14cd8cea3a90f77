r"""The network's fault timeline: UAV loss, link outages, burst loss, jitter and topology switches.

A scenario's ``[[faults]]`` entries (:mod:`cosim.scenario`) form one timeline that every model flown
sees alike. :class:`FaultTimeline` turns them into

* **deterministic schedule queries**, pure functions of time and vectorised over ``t``:
  :meth:`~FaultTimeline.topology_adjacency` (the *planned* graph: the base topology changed by the
  scheduled ``topology_switch`` entries, known to every agent), :meth:`~FaultTimeline.adjacency` (the
  graph *in force*: the planned one with lost UAVs and down links removed), :meth:`~FaultTimeline.link_up`,
  :meth:`~FaultTimeline.lost_agents`, :attr:`~FaultTimeline.switch_times` and
  :meth:`~FaultTimeline.graphs` (each distinct graph in force with its interval: what certificates
  certify, one graph at a time -- they do not cover the switching itself);
* **random realisations** of burst loss and jitter, each a pure function of (scenario seed, fault,
  directed link, message index): see *Randomness* below;
* :meth:`~FaultTimeline.events`: one :class:`cosim.outcomes.Event` per fault for ``summary.json`` and the
  report's timeline, saying whether the remaining graph is still connected;
* :class:`IdealDelivery`: the same rules in continuous time (ideal semantics), which sender time each
  receiver holds at t, for the channel and for a reference model that reads its own history;
* :func:`stale_timeout_s` and :func:`effective_delay_bound_s`: the timeout receivers use and the delay bound
  the certificates may assume (or None).

Conventions. Agents are 0-based as in ``[topology]``; a link ``[i, j]`` in a fault names both
directions unless ``directed = true`` (then sender i -> receiver j). Matrices follow the channel's
layout: entry ``[..., r, s]`` is the link sender s -> receiver r.

What each fault does to a message (sent at t_s, arriving at t_a = t_s + tau(t_s) + jitter):

``uav_loss`` (agent k at time T)
    k's radio is gone: nothing it sends at t_s >= T is delivered, and nothing reaches it at t_a >= T.
    Messages it sent before T are already in the network and still arrive (up to T + d). Its row and
    column leave :meth:`adjacency` from T on (a dead radio hears nothing either, and the graphs to
    certify stay undirected); how the flight models treat the aircraft is up to them (:meth:`lost_agents`).
``link_down`` over [T0, T1)
    a message is lost if it is on the link at any moment of the outage (t_a >= T0 and t_s < T1): nothing
    arrives during the outage, and delivery resumes with the first message sent at or after T1, at
    T1 + tau(T1).
``topology_switch`` at T
    the planned graph changes; a link of the new graph carries messages sent from T on (the same transit
    rule, with the link "down" wherever the planned graph lacks it); a link that leaves the graph leaves
    the law at once (the switch is scheduled, so receivers know it).
``burst_loss``, ``jitter`` (packet semantics only)
    messages whose nominal send time k / broadcast_rate lies in [time_s, end_s) (index k = round(t_s *
    rate)) are lost by the link's Gilbert-Elliott chain, or delayed by the link's jitter draw for k.

Receivers do not know of losses and outages: they find out by the age of what they hold. A receiver
drops a neighbour from its law while the newest message it holds from it is older than
``network.stale_timeout_s`` and takes it back when fresher ones arrive (:class:`cosim.network.channel.Channel`
builds the mask ``NeighbourView.active``); that is how the fleet re-forms on the remaining graph.

Randomness. Burst loss and jitter draw, for each fault f and directed link (r, s), from their own
generator ``SeedSequence(entropy of scenario.rng("faults"), spawn_key=(f, r, s))``, consumed in a fixed
order (the chain's uniforms, then its loss uniforms, one per message index of the fault's window), so a
realisation depends on (seed, f, r, s, k) only: the JSBSim run, the point-mass model and any other
consumer see the same losses and jitters whatever order they ask in, and links are independent. The
independent ``network.loss_probability`` keeps its own generator (``scenario.rng("network")``, one
``(n, n)`` draw per broadcast in broadcast order, unchanged), so it matches across consumers that
broadcast at the same instants.

Gilbert-Elliott chain (Gilbert 1960, Elliott 1963). Two states per link, moved once per message:
P(good -> bad) = p, P(bad -> good) = r = 1 / mean_burst_length; a message is lost with probability
``loss_in_bad`` in the bad state and ``loss_in_good`` in the good one. The chain starts in its stationary
law (bad with probability pi_B = p / (p + r)) at the fault's first message, so the loss rate is
stationary from the start: pi_B loss_in_bad + (1 - pi_B) loss_in_good. With the defaults (1, 0) the
bursts of consecutive losses are the bad sojourns, geometric with mean 1 / r.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from scipy.sparse.csgraph import connected_components

from cosim.errors import InputError
from cosim.outcomes import Event

#: Consecutive lost messages the default stale timeout tolerates before a receiver drops a link.
STALE_LOSSES_TOLERATED = 4
_OUTAGES = ("uav_loss", "link_down")


# ----------------------------------------------------------------------------------------------
# the delay bounds the faults imply
# ----------------------------------------------------------------------------------------------
def _delay_bound(scenario: Any) -> float:
    return 0.0 if scenario.delay.kind == "none" else float(scenario.delay.max_delay_s)


def max_jitter_s(scenario: Any) -> float:
    """The largest extra delay any ``jitter`` fault can add (s); 0 without jitter."""
    return max((f.max_s for f in scenario.faults if f.kind == "jitter"), default=0.0)


def loss_probability_bound(scenario: Any, start_s: float = 0.0, end_s: float = math.inf) -> float:
    """The largest probability that a message sent in [start_s, end_s) is lost: ``network.loss_probability``
    or the stationary loss rate of a ``burst_loss`` fault active then (the certificates' ``loss_probability``:
    above 0 without ``network.max_consecutive_losses``, the delay has no deterministic bound)."""
    rates = [f.stationary_loss_rate for f in scenario.faults if f.kind == "burst_loss"
             and f.time_s < end_s and (f.end_s is None or f.end_s > start_s)]
    return float(max([scenario.network.loss_probability, *rates]))


def stale_timeout_s(scenario: Any) -> float:
    """The age (s) beyond which a receiver drops a neighbour from its law.

    ``network.stale_timeout_s`` when set; else d + J + (k + 1) / broadcast_rate_hz with d the delay bound,
    J the largest jitter and k = max(``network.max_consecutive_losses``, :data:`STALE_LOSSES_TOLERATED`).
    Why: in normal operation the newest message a receiver holds is at most d + J + 1/rate old (just before
    the next one arrives), and k more for k consecutive losses. A timeout above the age the certificates
    assume (:func:`effective_delay_bound_s`) never drops a link they count on; four tolerated losses make a
    drop rare under independent loss (probability p^5 per message: 3e-7 at p = 5 %) while a lost UAV
    still leaves its neighbours' laws 0.25 s after its last message has arrived (at 20 Hz).
    """
    net = scenario.network
    if net.stale_timeout_s is not None:
        return float(net.stale_timeout_s)
    k = max(net.max_consecutive_losses or 0, STALE_LOSSES_TOLERATED)
    return _delay_bound(scenario) + max_jitter_s(scenario) + (k + 1) / net.broadcast_rate_hz


def _tick_slack(rate_hz: float, fdm_rate_hz: float) -> float:
    """How much later than its period a tick can fall after rounding to FDM steps (s): 0 when the FDM
    rate is a multiple of the tick rate, else one FDM step."""
    ratio = fdm_rate_hz / rate_hz
    return 0.0 if abs(ratio - round(ratio)) < 1e-9 else 1.0 / fdm_rate_hz


def effective_delay_bound_s(scenario: Any) -> float | None:
    """The largest age (s) of the neighbour data the flown law acts on, or None when there is none.

    Assumes: the delay bound d of ``[delay]``; the largest jitter J of the ``jitter`` faults; at most
    k = ``network.max_consecutive_losses`` consecutive lost messages per link (k = 0 when nothing can be
    lost); broadcast period h_b and control period h_c (the law's zero-order hold), each plus one FDM
    step when the FDM rate is not a multiple of its rate (ticks fall on FDM steps).

    * packet semantics: d + J + (k + 1) h_b + h_c (THEORY.md section 6: a sawtooth with no rate bound);
      None when messages can be lost (``loss_probability`` > 0 or a ``burst_loss`` fault) and k is not
      given -- unbounded consecutive losses give no deterministic bound. (Receivers drop a link whose data
      are older than ``stale_timeout_s``, so the data used are never older than that plus h_c; but that
      bound comes with switching of the graph, which the certificates do not cover.)
    * ideal semantics: d + h_c (the exact delayed state, sampled at the control ticks and held).
    * With ``uav_loss`` or ``link_down`` faults a link's data age until the receiver drops it, so the
      bound is at least :func:`stale_timeout_s` + h_c.
    """
    net, fl = scenario.network, scenario.flight
    h_c = 1.0 / scenario.control.control_rate_hz + _tick_slack(scenario.control.control_rate_hz, fl.fdm_rate_hz)
    h_b = 1.0 / net.broadcast_rate_hz
    b_slack = _tick_slack(net.broadcast_rate_hz, fl.fdm_rate_hz)
    d = _delay_bound(scenario)
    if net.semantics == "ideal":
        bound = d + h_c
    else:
        lossy = net.loss_probability > 0 or any(f.kind == "burst_loss" for f in scenario.faults)
        k = net.max_consecutive_losses
        if k is None and lossy:
            return None
        bound = d + max_jitter_s(scenario) + ((k or 0) + 1) * h_b + b_slack + h_c
    if any(f.kind in _OUTAGES for f in scenario.faults):
        bound = max(bound, stale_timeout_s(scenario) + h_c)
    return bound


# ----------------------------------------------------------------------------------------------
# validation
# ----------------------------------------------------------------------------------------------
def check_faults(scenario: Any) -> None:
    """Validate ``scenario.faults`` against the rest of the scenario (raises :class:`InputError`).

    Checks what a single entry cannot: agents and links in range and present in the planned graph during
    the fault, end after start, start within the run, one UAV lost once, no two switches at once, no two
    burst-loss or jitter faults on one link at a time, burst loss and jitter only with packet semantics,
    and a ``network.stale_timeout_s`` above the age of messages in normal operation.
    """
    FaultTimeline.from_scenario(scenario)
    timeout = scenario.network.stale_timeout_s
    if timeout is not None:
        floor = _delay_bound(scenario) + max_jitter_s(scenario) + 1.0 / scenario.network.broadcast_rate_hz
        if timeout <= floor:
            raise InputError("network.stale_timeout_s", timeout,
                             f"must exceed d + max jitter + 1/broadcast_rate_hz = {floor:g} s (the age of the "
                             "newest message in normal operation), else receivers drop links that work")


def _check_window(where: str, fault: Any, duration_s: float) -> tuple[float, float]:
    start = float(fault.time_s)
    if not start < duration_s:
        raise InputError(f"{where}.time_s", start, f"must be before the end of the run (duration_s = {duration_s})")
    end = getattr(fault, "end_s", None)
    end = math.inf if end is None else float(end)
    if not end > start:
        raise InputError(f"{where}.end_s", end, f"must be after {where}.time_s = {start}")
    return start, end


def _link_mask(where: str, links: list | None, directed: bool, n: int, allowed: np.ndarray) -> np.ndarray:
    """``(n, n)`` bool, entry [receiver, sender], of the links a fault names (``None``: all ``allowed``).
    ``allowed``: the links of the planned graph during the fault."""
    if links is None:
        return allowed.copy()
    mask = np.zeros((n, n), dtype=bool)
    present = ", ".join(f"{s}->{r}" for r, s in zip(*np.nonzero(allowed), strict=True)) or "none"
    for link in links:
        i, j = (int(v) for v in link)
        if not (0 <= i < n and 0 <= j < n) or i == j:
            raise InputError(where, [i, j], f"a link joins two different agents in 0..{n - 1}")
        pairs = [(j, i)] if directed else [(j, i), (i, j)]
        for r, s in pairs:
            if not allowed[r, s]:
                raise InputError(where, [i, j], f"link {s}->{r} is not in the graph while the fault lasts "
                                 f"(links then, sender->receiver: {present})")
            mask[r, s] = True
    return mask


# ----------------------------------------------------------------------------------------------
# the timeline
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class GraphInterval:
    """One graph in force (:meth:`FaultTimeline.graphs`).

    Attributes
    ----------
    start_s, end_s : float
        The interval [start_s, end_s) it is in force (s); the last one ends at the run's end.
    adjacency : numpy.ndarray
        ``(n, n)`` weights in force (lost UAVs' rows and columns and down links zeroed).
    lost : tuple of int
        UAVs lost by then (0-based).
    components : tuple of tuple of int
        Strongly connected components of the remaining UAVs (0-based).
    symmetric : bool
        False when a one-way outage makes the graph directed (undirected-graph certificates do not apply).
    """

    start_s: float
    end_s: float
    adjacency: np.ndarray
    lost: tuple[int, ...]
    components: tuple[tuple[int, ...], ...]
    symmetric: bool

    @property
    def connected(self) -> bool:
        return len(self.components) <= 1


@dataclass
class _Random:
    """A burst-loss or jitter fault: its links, message-index window and (lazily) its realisation."""

    index: int
    config: Any
    rows: np.ndarray  # (E,) receivers
    cols: np.ndarray  # (E,) senders
    k0: int  # first message index
    k1: int  # one past the last
    values: np.ndarray | None = None  # (E, k1 - k0): lost (bool) or extra delay (s)


class FaultTimeline:
    """The fault timeline of a scenario (module docstring). Build with :meth:`from_scenario`.

    Parameters
    ----------
    faults : list
        The scenario's ``faults`` entries (:data:`cosim.scenario.FaultConfig`).
    base_adjacency : numpy.ndarray
        ``(n, n)`` the ``[topology]`` graph, in force before the first switch.
    switch_adjacency : list of numpy.ndarray
        The graph of each ``topology_switch`` entry, in the order of ``faults`` (``(n, n)`` each).
    duration_s : float
        Length of the run (s).
    broadcast_rate_hz : float
        Message rate (Hz): message k is sent at k / rate.
    seed_sequence : numpy.random.SeedSequence
        Root of the burst-loss and jitter draws (``scenario.rng("faults").bit_generator.seed_seq``).
    alpha : float
        The pinning gain (for the events' wording).
    packet : bool
        Whether the network has packet semantics (burst loss and jitter need it).
    """

    def __init__(self, faults: list, base_adjacency: np.ndarray, switch_adjacency: list[np.ndarray],
                 duration_s: float, broadcast_rate_hz: float, seed_sequence: np.random.SeedSequence,
                 alpha: float = 1.0, packet: bool = True):
        self.faults = list(faults)
        self.base_adjacency = np.asarray(base_adjacency, dtype=float)
        self.n = n = self.base_adjacency.shape[0]
        self.duration_s = float(duration_s)
        self.broadcast_rate_hz = float(broadcast_rate_hz)
        self.alpha = float(alpha)
        self._root = seed_sequence
        self._build_schedule(switch_adjacency)
        self.loss_time_s = np.full(n, np.inf)
        self._down: list[tuple[float, float, np.ndarray]] = []  # link_down: (start, end, (n, n) mask)
        self._random: dict[str, list[_Random]] = {"burst_loss": [], "jitter": []}
        for k, fault in enumerate(self.faults):
            where = f"faults[{k}]"
            start, end = _check_window(where, fault, self.duration_s)
            if fault.kind == "uav_loss":
                self._add_loss(where, fault)
            elif fault.kind == "link_down":
                mask = _link_mask(f"{where}.link", [fault.link], fault.directed, n, self._planned_links(start, end))
                self._down.append((start, end, mask))
            elif fault.kind in self._random:
                if not packet:
                    raise InputError(f"{where}.kind", fault.kind, "needs network.semantics = 'packet'")
                mask = _link_mask(f"{where}.links", fault.links, fault.directed, n, self._planned_links(start, end))
                self._add_random(where, k, fault, mask, start, end)

    @classmethod
    def from_scenario(cls, scenario: Any) -> FaultTimeline:
        """The timeline of a :class:`cosim.scenario.Scenario` (validated against it: :func:`check_faults`)."""
        n = scenario.agents.count
        switches = []
        for k, fault in enumerate(scenario.faults):
            if fault.kind == "topology_switch":
                try:
                    switches.append(fault.topology.build(n).adjacency)
                except InputError as exc:
                    raise InputError(f"faults[{k}].{exc.field}", exc.value, exc.allowed) from None
        return cls(scenario.faults, scenario.build_topology().adjacency, switches, scenario.duration_s,
                   scenario.network.broadcast_rate_hz, scenario.rng("faults").bit_generator.seed_seq,
                   scenario.control.alpha, scenario.network.semantics == "packet")

    # ----- construction --------------------------------------------------------------------
    def _build_schedule(self, switch_adjacency: list[np.ndarray]) -> None:
        entries = [(float(f.time_s), k) for k, f in enumerate(self.faults) if f.kind == "topology_switch"]
        seen: dict[float, int] = {}
        for time_s, k in entries:
            if time_s in seen:
                raise InputError(f"faults[{k}].time_s", time_s,
                                 f"faults[{seen[time_s]}] switches the topology at the same time; one switch at a time")
            seen[time_s] = k
        order = sorted(range(len(entries)), key=lambda m: entries[m][0])
        #: Times of the scheduled topology switches (s), sorted.
        self.topology_switch_times = tuple(entries[m][0] for m in order)
        self._graphs = np.stack([self.base_adjacency, *(np.asarray(switch_adjacency[m], float) for m in order)])
        #: ``(n, n)`` bool: links of any planned graph (the links a delay process and a channel must carry).
        self.union_links = (self._graphs > 0).any(axis=0)

    def _planned_links(self, start: float, end: float) -> np.ndarray:
        """Links present in the planned graph at some time in [start, end)."""
        times = [start, *(t for t in self.topology_switch_times if start < t < end)]
        return (self.topology_adjacency(np.asarray(times)) > 0).any(axis=0)

    def _add_loss(self, where: str, fault: Any) -> None:
        agent = int(fault.agent)
        if agent >= self.n:
            raise InputError(f"{where}.agent", agent, f"agents are 0-based: 0..{self.n - 1}")
        if np.isfinite(self.loss_time_s[agent]):
            raise InputError(f"{where}.agent", agent, f"UAV {agent + 1} is already lost at "
                             f"{self.loss_time_s[agent]:g} s; a UAV is lost once")
        self.loss_time_s[agent] = float(fault.time_s)

    def _add_random(self, where: str, index: int, fault: Any, mask: np.ndarray, start: float, end: float) -> None:
        rate = self.broadcast_rate_hz
        k0 = math.ceil(start * rate - 1e-9)
        k1 = math.ceil(min(end, self.duration_s + 1.0 / rate) * rate - 1e-9)
        for other in self._random[fault.kind]:
            overlap = mask[other.rows, other.cols]
            if overlap.any() and k0 < other.k1 and other.k0 < k1:
                r, s = other.rows[overlap][0], other.cols[overlap][0]
                raise InputError(where, fault.kind, f"overlaps faults[{other.index}] on link {s}->{r}; one "
                                 f"{fault.kind} fault per link at a time")
        rows, cols = np.nonzero(mask)
        self._random[fault.kind].append(_Random(index, fault, rows, cols, k0, max(k1, k0)))

    # ----- deterministic schedule ----------------------------------------------------------
    def _graph_index(self, t: np.ndarray) -> np.ndarray:
        return np.searchsorted(np.asarray(self.topology_switch_times), t, side="right")

    def topology_adjacency(self, t: np.ndarray | float) -> np.ndarray:
        """The planned graph (base topology after the scheduled switches), ``t.shape + (n, n)``."""
        t = np.asarray(t, dtype=float)
        return np.take(self._graphs, self._graph_index(t), axis=0)  # a copy, also for a scalar t

    def lost_agents(self, t: np.ndarray | float) -> np.ndarray:
        """``t.shape + (n,)`` bool: the UAVs lost at or before ``t``."""
        return np.asarray(t, dtype=float)[..., None] >= self.loss_time_s

    def down_links(self, t: np.ndarray | float) -> np.ndarray:
        """``t.shape + (n, n)`` bool: links inside a ``link_down`` window at ``t`` ([receiver, sender])."""
        t = np.asarray(t, dtype=float)[..., None, None]
        down = np.zeros((*t.shape[:-2], self.n, self.n), dtype=bool)
        for start, end, mask in self._down:
            down |= (t >= start) & (t < end) & mask
        return down

    def adjacency(self, t: np.ndarray | float) -> np.ndarray:
        """The graph in force, ``t.shape + (n, n)``: the planned graph without lost UAVs (their rows and
        columns) and without down links."""
        a = self.topology_adjacency(t)
        lost = self.lost_agents(t)
        gone = lost[..., :, None] | lost[..., None, :] | self.down_links(t)
        return np.where(gone, 0.0, a)

    def link_up(self, t: np.ndarray | float) -> np.ndarray:
        """``t.shape + (n, n)`` bool: links that carry messages at ``t`` ([receiver, sender])."""
        return self.adjacency(t) > 0

    @property
    def has_faults(self) -> bool:
        return bool(self.faults)

    @property
    def switch_times(self) -> tuple[float, ...]:
        """Every time the graph in force changes (s, sorted, within the run): switches, losses, outages."""
        return tuple(g.start_s for g in self.graphs()[1:])

    def graphs(self) -> list[GraphInterval]:
        """Each distinct graph in force, in time order, with its interval (consecutive equal ones merged).

        The certificates certify each of these graphs; none covers the switching between them. Near a
        change the law's graph lags the one in force: a dropped link stays in the law until its data are
        older than ``network.stale_timeout_s``, and a new link enters it with its first message.
        """
        cuts = {0.0, *self.topology_switch_times, *self.loss_time_s[np.isfinite(self.loss_time_s)].tolist()}
        for start, end, _ in self._down:
            cuts |= {start, end}
        cuts = sorted(c for c in cuts if 0.0 <= c < self.duration_s)
        adj = self.adjacency(np.asarray(cuts))
        out: list[GraphInterval] = []
        for m, start in enumerate(cuts):
            if out and np.array_equal(adj[m], out[-1].adjacency):
                continue
            if out:
                out[-1] = _replace_end(out[-1], start)
            out.append(self._interval(start, self.duration_s, adj[m]))
        return out

    def _interval(self, start: float, end: float, a: np.ndarray) -> GraphInterval:
        lost = tuple(np.nonzero(self.lost_agents(start))[0].tolist())
        return GraphInterval(start, end, a, lost, self.components(a, lost), bool(np.array_equal(a, a.T)))

    @staticmethod
    def components(adjacency: np.ndarray, lost: tuple[int, ...] = (), connection: str = "strong"
                   ) -> tuple[tuple[int, ...], ...]:
        """Strongly (or, with ``connection="weak"``, weakly) connected components of the UAVs not in ``lost``
        (0-based, each sorted)."""
        keep = np.setdiff1d(np.arange(adjacency.shape[0]), lost)
        if keep.size == 0:
            return ()
        _, labels = connected_components(adjacency[np.ix_(keep, keep)] > 0, directed=True, connection=connection)
        groups = [tuple(keep[labels == c].tolist()) for c in range(labels.max() + 1)]
        return tuple(sorted(groups))

    def down_intervals(self) -> list[tuple[int, int, float, float]]:
        """Per directed link ``(receiver, sender, start, end)``: when it carries nothing (merged, sorted).

        The planned graph's gaps (``start = -inf`` for a link absent at first, ``end = inf`` for one never
        planned again) and the ``link_down`` windows, on the links of :attr:`union_links`. UAV losses are
        apart (:attr:`loss_time_s`): they cut messages by send or arrival time, not by transit.
        """
        edges = [-np.inf, *self.topology_switch_times, np.inf]
        out = []
        for r, s in zip(*np.nonzero(self.union_links), strict=True):
            spans = [(edges[m], edges[m + 1]) for m in range(len(self._graphs)) if self._graphs[m, r, s] <= 0]
            spans += [(start, end) for start, end, mask in self._down if mask[r, s]]
            out += [(int(r), int(s), a, b) for a, b in _merge(spans)]
        return out

    # ----- random realisations -------------------------------------------------------------
    def message_index(self, t_send: float) -> int:
        """Index k of the message sent at ``t_send`` (s): round(t_send * broadcast_rate_hz)."""
        return round(float(t_send) * self.broadcast_rate_hz)

    def burst_lost(self, t_send: float) -> np.ndarray:
        """``(n, n)`` bool: messages sent at ``t_send`` that the Gilbert-Elliott chains lose."""
        out = np.zeros((self.n, self.n), dtype=bool)
        for fault in self._active("burst_loss", t_send):
            out[fault.rows, fault.cols] |= self._values(fault)[:, self.message_index(t_send) - fault.k0]
        return out

    def jitter_s(self, t_send: float) -> np.ndarray:
        """``(n, n)`` extra delay (s) of the messages sent at ``t_send`` (0 outside jitter faults)."""
        out = np.zeros((self.n, self.n))
        for fault in self._active("jitter", t_send):
            out[fault.rows, fault.cols] += self._values(fault)[:, self.message_index(t_send) - fault.k0]
        return out

    @property
    def has_random(self) -> bool:
        return any(self._random.values())

    def _active(self, kind: str, t_send: float) -> list[_Random]:
        k = self.message_index(t_send)
        return [f for f in self._random[kind] if f.k0 <= k < f.k1]

    def _values(self, fault: _Random) -> np.ndarray:
        if fault.values is None:
            u, v = self._uniforms(fault)
            fault.values = _ge_losses(fault.config, u, v) if fault.config.kind == "burst_loss" else (
                _jitter_values(fault.config, u))
        return fault.values

    def _uniforms(self, fault: _Random) -> tuple[np.ndarray, np.ndarray]:
        """Two ``(E, m)`` arrays of uniforms, row e from link e's own generator (module docstring)."""
        m = fault.k1 - fault.k0
        u, v = np.empty((fault.rows.size, m)), np.empty((fault.rows.size, m))
        root = self._root
        for e, (r, s) in enumerate(zip(fault.rows.tolist(), fault.cols.tolist(), strict=True)):
            seq = np.random.SeedSequence(root.entropy, spawn_key=(*root.spawn_key, fault.index, r, s))
            rng = np.random.default_rng(seq)
            u[e] = rng.random(m)
            v[e] = rng.random(m)
        return u, v

    # ----- events --------------------------------------------------------------------------
    def events(self) -> list[Event]:
        """One ``Event(kind="fault", model="network", severity="info")`` per fault, in time order."""
        order = sorted(range(len(self.faults)), key=lambda k: (self.faults[k].time_s, k))
        return [self._event(k) for k in order]

    def _event(self, k: int) -> Event:
        f = self.faults[k]
        t = float(f.time_s)
        end = getattr(f, "end_s", None)
        figures: dict[str, Any] = {"fault": f.kind, "index": k}
        if f.kind == "uav_loss":
            agents: tuple[int, ...] = (f.agent,)
            head = f"UAV {f.agent + 1} lost at {t:g} s"
        elif f.kind == "link_down":
            agents = tuple(f.link)
            arrow = "->" if f.directed else "<->"
            head = f"link UAV {f.link[0] + 1} {arrow} UAV {f.link[1] + 1} down from {t:g} s to {end:g} s"
            figures["directed"] = f.directed
        elif f.kind == "topology_switch":
            agents = ()
            head = f"topology switched to '{f.topology.kind}' at {t:g} s"
            rows, cols = np.nonzero(np.triu(self.topology_adjacency(t)))
            figures["edges"] = [[i, j] for i, j in zip(rows.tolist(), cols.tolist(), strict=True)]
        else:
            return self._random_event(k, f, t, end, figures)
        a = self.adjacency(t)
        lost = tuple(np.nonzero(self.lost_agents(t))[0].tolist())
        parts = self.components(a, lost)
        apart = self.components(a, lost, "weak")
        figures.update(connected=len(parts) <= 1, components=[list(p) for p in parts],
                       weakly_connected=len(apart) <= 1)
        graph = "new" if f.kind == "topology_switch" else "remaining"
        message = f"{head}: {self._connectivity(parts, apart, graph)}"
        return Event("fault", "network", t, "info", agents, message, end, figures)

    def _connectivity(self, parts: tuple[tuple[int, ...], ...], apart: tuple[tuple[int, ...], ...],
                      graph: str = "remaining") -> str:
        """What the graph's strongly connected ``parts`` and weakly connected ``apart`` components mean."""
        if len(parts) <= 1:
            return f"the UAVs stay connected and re-form on the {graph} graph"

        def groups(components):
            return ", ".join("{" + ", ".join(str(i + 1) for i in p) + "}" for p in components)

        pinned = (f"each stays pinned to the reference (alpha = {self.alpha:g} > 0), so every part still converges "
                  "to its slots")
        if len(apart) <= 1:  # a directed cut: the parts still hear each other one way
            return (f"the {graph} graph is connected one way only: UAVs {groups(parts)} each hear one another, and "
                    f"between these parts messages flow in one direction; {pinned}")
        return f"the {graph} graph splits into UAVs {groups(apart)}, which no longer hear each other; {pinned}"

    def _random_event(self, k: int, f: Any, t: float, end: float | None, figures: dict) -> Event:
        span = f"from {t:g} s " + ("to the end" if end is None else f"to {end:g} s")
        where = "on every link" if f.links is None else "on links " + ", ".join(
            f"{i + 1}{'->' if f.directed else '<->'}{j + 1}" for i, j in f.links)
        if f.kind == "burst_loss":
            figures.update(loss_rate=f.stationary_loss_rate, mean_burst_length=f.mean_burst_length,
                           p_good_to_bad=f.good_to_bad, p_bad_to_good=f.p_bad_to_good,
                           loss_in_bad=f.loss_in_bad, loss_in_good=f.loss_in_good)
            what = (f"burst loss (Gilbert-Elliott: loss rate {f.stationary_loss_rate:.3g}, mean burst "
                    f"{f.mean_burst_length:g} messages)")
        else:
            figures.update(distribution=f.distribution, min_s=f.min_s, max_s=f.max_s, mean_s=f.mean_s, std_s=f.std_s)
            what = f"jitter ({f.distribution}, {f.min_s:g} to {f.max_s:g} s extra delay)"
        agents = tuple(sorted({i for link in (f.links or []) for i in link}))
        return Event("fault", "network", t, "info", agents, f"{what} {span} {where}", end, figures)


# ----------------------------------------------------------------------------------------------
# ideal (DDE) semantics of the timeline
# ----------------------------------------------------------------------------------------------
class IdealHold(NamedTuple):
    """What each receiver holds under ideal semantics (:meth:`IdealDelivery.hold`), each ``t.shape + (n, n)``.

    Attributes
    ----------
    send_time : numpy.ndarray
        The sender time of the state held (s): t - tau(t), or where ``held`` the time of the last state
        delivered before the blocked interval began.
    held : numpy.ndarray
        bool: the delivery at t is blocked and an older state is held.
    never : numpy.ndarray
        bool: nothing has been delivered on the link yet (``send_time`` is then t - tau(t), not to be used).
    """

    send_time: np.ndarray
    held: np.ndarray
    never: np.ndarray


class IdealDelivery:
    """The timeline's rules in continuous time, for ideal semantics (the channel's, the reference model's).

    The state that reaches receiver r from sender s at time t is the one sent at t - tau_rs(t) (increasing in t
    since tau' < 1). That delivery is blocked while the link is down during the transit [t - tau, t] (a
    down interval [a, b) of :meth:`FaultTimeline.down_intervals` blocks arrivals in [a, R(b)), R(b) the
    arrival time of the state sent at b), from the arrival of the state sent at a lost sender's loss time T
    on ([R(T), inf)), and from a lost receiver's T on. In a blocked interval [A, B) the receiver holds the last
    state delivered before it: the one sent at A - tau(A). Pure function of time, vectorised over t.

    Parameters
    ----------
    timeline : FaultTimeline
    delay : object
        The delay process (``tau(t) -> t.shape + (n, n)``; NaN off its links is read as 0).
    links : numpy.ndarray, optional
        ``(n, n)`` bool, the links carried (default the timeline's :attr:`~FaultTimeline.union_links`).
    """

    def __init__(self, timeline: FaultTimeline, delay: Any, links: np.ndarray | None = None):
        self.delay = delay
        self.n = timeline.n
        links = timeline.union_links if links is None else np.asarray(links, dtype=bool)
        spans: dict[tuple[int, int], list[tuple[float, float]]] = {}
        for r, s, a, b in timeline.down_intervals():
            spans.setdefault((r, s), []).append((a, self.arrival_of(b, r, s)))
        loss = timeline.loss_time_s
        for k in np.nonzero(np.isfinite(loss))[0].tolist():
            for r in np.nonzero(links[:, k])[0].tolist():  # k sends: blocked from the arrival of its state at T
                spans.setdefault((r, k), []).append((self.arrival_of(loss[k], r, k), np.inf))
            for s in np.nonzero(links[k])[0].tolist():  # k receives: blocked from T
                spans.setdefault((k, s), []).append((loss[k], np.inf))
        blocks = [(r, s, a, b) for (r, s), items in spans.items() for a, b in _merge(items)]
        r, s, a, b = zip(*blocks, strict=True) if blocks else ((), (), (), ())
        self.rows, self.cols = np.array(r, dtype=np.intp), np.array(s, dtype=np.intp)
        self.start, self.end = np.array(a, dtype=float), np.array(b, dtype=float)
        #: send time of the state held in each block (-inf: nothing delivered before it)
        self.held_send = np.array([x - self.tau(x, i, j) if np.isfinite(x) else -np.inf
                                   for i, j, x in zip(r, s, a, strict=True)], dtype=float)

    def tau(self, t: float, r: int, s: int) -> float:
        """tau_rs(t) (s), 0 off the delay process's links."""
        return float(np.nan_to_num(np.asarray(self.delay.tau(t), dtype=float), nan=0.0)[r, s])

    def arrival_of(self, send_s: float, r: int, s: int) -> float:
        """When the state sent at ``send_s`` reaches r from s: the root of t - tau_rs(t) = send_s (Brent)."""
        from scipy.optimize import brentq

        if not np.isfinite(send_s):
            return send_s

        def late(t: float) -> float:
            return t - self.tau(t, r, s) - send_s

        if late(send_s) >= 0:
            return send_s
        hi = send_s + 1.0
        while late(hi) < 0:
            hi = send_s + 2.0 * (hi - send_s)
        return brentq(late, send_s, hi, xtol=1e-12, rtol=4 * np.finfo(float).eps)

    def hold(self, t: np.ndarray | float) -> IdealHold:
        """What every receiver holds at ``t`` (any shape): :class:`IdealHold`, each ``t.shape + (n, n)``."""
        t = np.asarray(t, dtype=float)
        tau = np.nan_to_num(np.asarray(self.delay.tau(t), dtype=float), nan=0.0)
        send = t[..., None, None] - tau
        held = np.zeros(send.shape, dtype=bool)
        never = np.zeros(send.shape, dtype=bool)
        inside = (self.start <= t[..., None]) & (t[..., None] < self.end)  # (..., M)
        for m in np.nonzero(inside.reshape(-1, self.rows.size).any(axis=0))[0].tolist():
            r, s, hit = self.rows[m], self.cols[m], inside[..., m]
            if np.isfinite(self.held_send[m]):
                send[..., r, s] = np.where(hit, self.held_send[m], send[..., r, s])
                held[..., r, s] |= hit
            else:
                never[..., r, s] |= hit
        return IdealHold(send, held, never)


# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------
def _replace_end(g: GraphInterval, end: float) -> GraphInterval:
    return GraphInterval(g.start_s, end, g.adjacency, g.lost, g.components, g.symmetric)


def _merge(spans: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Union of half-open intervals [a, b), sorted and merged."""
    out: list[tuple[float, float]] = []
    for a, b in sorted(spans):
        if out and a <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], b))
        else:
            out.append((a, b))
    return out


def _ge_losses(config: Any, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Losses ``(E, m)`` of Gilbert-Elliott chains driven by uniforms ``u`` (states) and ``v`` (losses)."""
    p, r = config.good_to_bad, config.p_bad_to_good
    bad = np.empty(u.shape, dtype=bool)
    if u.shape[1]:
        bad[:, 0] = u[:, 0] < config.bad_fraction  # the stationary law
    for k in range(1, u.shape[1]):
        bad[:, k] = np.where(bad[:, k - 1], u[:, k] >= r, u[:, k] < p)
    return v < np.where(bad, config.loss_in_bad, config.loss_in_good)


def _jitter_values(config: Any, u: np.ndarray) -> np.ndarray:
    """Extra delays (s) by inversion of the jitter distribution's CDF at the uniforms ``u``."""
    lo, hi = config.min_s, config.max_s
    if config.distribution == "uniform":
        return lo + (hi - lo) * u
    from scipy.stats import truncnorm

    a, b = (lo - config.mean_s) / config.std_s, (hi - config.mean_s) / config.std_s
    return np.clip(truncnorm.ppf(u, a, b, loc=config.mean_s, scale=config.std_s), lo, hi)
