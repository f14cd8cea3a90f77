"""The network's fault timeline: Gilbert-Elliott statistics against the chain's parameters, the timing of a
lost UAV and of link outages as a neighbour sees them, jitter, topology switches, the masked law against
the law built on the reduced graph, schema errors, and seeding."""

from __future__ import annotations

import copy
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy import stats
from scipy.special import ndtr
from test_channel import signal  # agent j's analytic position and velocity (tests/ is on the path under pytest)

from cosim.control.formation import FormationLaw, QuadraticReference
from cosim.errors import InputError
from cosim.network.channel import Channel
from cosim.network.delay import make_delay
from cosim.network.faults import FaultTimeline, IdealDelivery, effective_delay_bound_s, stale_timeout_s
from cosim.scenario import load_scenario, scenario_from_dict
from cosim.scenario_io import dump_scenario_toml

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
RATE = 20.0  # broadcast and control rate (Hz)
TAU = 0.33  # constant delay (s); off the 20 Hz grid, so no arrival coincides with a tick
PAPER = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [1.0, 1.0, 0.0]])  # UAV 3 (index 2) linked to 1 and 2

BASE = {
    "name": "faults",
    "seed": 7,
    "duration_s": 20.0,
    "model": "reference",
    "agents": {"count": 3, "offsets_m": [[0.0, 50.0, 0.0], [0.0, -50.0, 0.0], [50.0, 0.0, 0.0]]},
    "topology": {"kind": "paper"},
    "delay": {"kind": "constant", "max_delay_s": TAU},
    "network": {"semantics": "packet", "broadcast_rate_hz": RATE},
}


def scenario(faults=(), **sections):
    data = copy.deepcopy(BASE)
    for key, value in sections.items():
        if isinstance(value, dict):
            data.setdefault(key, {}).update(value)
        else:
            data[key] = value
    data["faults"] = list(faults)
    return scenario_from_dict(data)


def fleet(t, n=3):
    qs, ps = zip(*(signal(t, j) for j in range(n)), strict=True)
    return np.stack(qs), np.stack(ps)


def channel_of(sc):
    timeline = FaultTimeline.from_scenario(sc)
    delay = make_delay(sc.delay, timeline.union_links, sc.rng("delay"))
    return Channel.from_scenario(sc, sc.build_topology().adjacency, delay, timeline)


def fly_channel(ch, t_end, n=3):
    """Broadcast the analytic fleet at k / RATE and receive right after (as the coordinator does):
    the tick times and the views, one per tick."""
    ticks = np.arange(round(t_end * RATE) + 1) / RATE
    views = []
    for t in ticks:
        ch.broadcast(t, *fleet(t, n))
        views.append(ch.receive(t))
    return ticks, views


def grid_floor(x):
    """The newest broadcast instant k / RATE at or before x."""
    return np.floor(np.asarray(x) * RATE + 1e-9) / RATE


# ----- Gilbert-Elliott burst loss ---------------------------------------------------------------
def burst_sequences(sc):
    """Per directed link, the chain's loss indicator of every message of the run: ``(E, K)`` bool."""
    tl = FaultTimeline.from_scenario(sc)
    k_all = np.arange(round(sc.duration_s * RATE))
    lost = np.stack([tl.burst_lost(k / RATE) for k in k_all])  # (K, n, n)
    rows, cols = np.nonzero(sc.build_topology().adjacency)
    return lost[:, rows, cols].T


def runs(x, value):
    """Lengths of the maximal runs of ``value`` in the 1-d bool array x that end before its last entry
    (the last run may be cut by the end of the window)."""
    padded = np.r_[False, x == value, False].astype(np.int8)
    edges = np.diff(padded)
    starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
    keep = ends < x.size
    return ends[keep] - starts[keep]


GE = {"kind": "burst_loss", "time_s": 0.0, "mean_burst_length": 5.0, "p_good_to_bad": 0.05}


def test_gilbert_elliott_statistics_match_the_chain_parameters():
    """Loss rate, transition rates, mean burst and gap lengths and the geometric burst-length law of the
    realised chains (12 links x 20000 messages), each within bounds computed from the parameters."""
    p, r = 0.05, 0.2
    sc = scenario([GE], duration_s=1000.0, agents={"count": 4, "offsets_m": [[0, 0, 0], [0, 50, 0], [50, 0, 0],
                                                                              [50, 50, 0]]},
                  topology={"kind": "complete"})
    x = burst_sequences(sc)
    n_links, k = x.shape
    pi_b, lam = p / (p + r), 1 - p - r  # stationary P(bad); the chain's second eigenvalue
    # (1) stationary loss rate: CLT for a two-state chain, variance pi (1 - pi) (1 + lam) / (1 - lam) per message
    sigma = np.sqrt(pi_b * (1 - pi_b) * (1 + lam) / (1 - lam) / x.size)
    assert abs(x.mean() - pi_b) < 4 * sigma, (x.mean(), pi_b, sigma)
    # (2) transition frequencies: binomial given the number of visits
    prev, nxt = x[:, :-1].ravel(), x[:, 1:].ravel()
    n_good, n_bad = (~prev).sum(), prev.sum()
    assert abs(nxt[~prev].mean() - p) < 4 * np.sqrt(p * (1 - p) / n_good)
    assert abs((~nxt[prev]).mean() - r) < 4 * np.sqrt(r * (1 - r) / n_bad)
    # (3) burst (bad) and gap (good) lengths: geometric with means 1 / r and 1 / p
    bursts = np.concatenate([runs(row, True) for row in x])
    gaps = np.concatenate([runs(row, False) for row in x])
    assert abs(bursts.mean() - 1 / r) < 4 * np.sqrt((1 - r) / r**2 / bursts.size)
    assert abs(gaps.mean() - 1 / p) < 4 * np.sqrt((1 - p) / p**2 / gaps.size)
    # (4) the burst-length distribution: chi-square against r (1 - r)^(l - 1), lengths 1..15 and a tail bin
    lengths = np.arange(1, 16)
    pmf = r * (1 - r) ** (lengths - 1)
    observed = np.r_[[(bursts == m).sum() for m in lengths], (bursts > lengths[-1]).sum()]
    expected = bursts.size * np.r_[pmf, 1 - pmf.sum()]
    assert stats.chisquare(observed, expected).pvalue > 1e-3
    # (5) links are independent chains: sample correlations within Bartlett's bound for two AR(1)-like series
    corr = np.corrcoef(x.astype(float))[np.triu_indices(n_links, 1)]
    assert np.abs(corr).max() < 4 * np.sqrt((1 + lam**2) / (1 - lam**2) / k)


def test_gilbert_elliott_loss_rate_with_partial_losses_in_both_states():
    """Parametrised by the stationary loss rate, with losses in both states: the realised rate matches
    within the CLT bound of the hidden chain (variance l (1 - l) + 2 (kB - kG)^2 pi_B pi_G lam / (1 - lam))."""
    kb, kg, rate, mean_burst = 0.8, 0.02, 0.1, 4.0
    fault = {"kind": "burst_loss", "time_s": 0.0, "mean_burst_length": mean_burst, "loss_rate": rate,
             "loss_in_bad": kb, "loss_in_good": kg}
    x = burst_sequences(scenario([fault], duration_s=2000.0))
    pi_b = (rate - kg) / (kb - kg)
    r = 1 / mean_burst
    p = r * pi_b / (1 - pi_b)
    lam = 1 - p - r
    var = rate * (1 - rate) + 2 * (kb - kg) ** 2 * pi_b * (1 - pi_b) * lam / (1 - lam)
    assert abs(x.mean() - rate) < 4 * np.sqrt(var / x.size), x.mean()


def test_gilbert_elliott_chain_starts_in_its_stationary_law():
    """The first message of the fault window is lost with probability pi_B = p / (p + r) (binomial bound over
    132 links x 8 seeds), so the loss rate is stationary from the start."""
    p, r = 0.05, 0.2
    first = []
    for seed in range(8):
        sc = scenario([{**GE, "time_s": 3.0}], seed=seed, agents={"count": 12, "formation": "line"},
                      topology={"kind": "complete"})
        first.append(FaultTimeline.from_scenario(sc).burst_lost(3.0)[~np.eye(12, dtype=bool)])
    first = np.concatenate(first)
    pi_b = p / (p + r)
    assert abs(first.mean() - pi_b) < 4 * np.sqrt(pi_b * (1 - pi_b) / first.size), first.mean()


def test_burst_loss_acts_only_inside_its_window_and_on_its_links():
    fault = {**GE, "time_s": 5.0, "end_s": 10.0, "links": [[0, 2]], "directed": True, "p_good_to_bad": 0.5}
    x = np.stack([FaultTimeline.from_scenario(scenario([fault])).burst_lost(k / RATE) for k in range(400)])
    inside = (np.arange(400) >= 100) & (np.arange(400) < 200)
    assert x[inside, 2, 0].any() and not x[~inside].any()
    x[:, 2, 0] = False  # only sender 0 -> receiver 2
    assert not x.any()


def test_same_seed_same_realisation_in_any_order_and_another_seed_another():
    faults = [{**GE, "p_good_to_bad": 0.3}, {"kind": "jitter", "time_s": 0.0, "max_s": 0.1}]
    sc = scenario(faults)
    a, b = FaultTimeline.from_scenario(sc), FaultTimeline.from_scenario(sc)
    ks = np.arange(300)
    lost_a = np.stack([a.burst_lost(k / RATE) for k in ks])
    lost_b = np.stack([b.burst_lost(k / RATE) for k in ks[::-1]])[::-1]  # asked backwards
    np.testing.assert_array_equal(lost_a, lost_b)
    np.testing.assert_array_equal(np.stack([a.jitter_s(k / RATE) for k in ks]),
                                  np.stack([b.jitter_s(k / RATE) for k in ks[::-1]])[::-1])
    other = FaultTimeline.from_scenario(scenario(faults, seed=8))
    assert not np.array_equal(lost_a, np.stack([other.burst_lost(k / RATE) for k in ks]))
    assert lost_a.any() and not lost_a.all()


def test_channel_delivers_exactly_what_the_chains_spare():
    """Packet semantics with burst loss only: the held message is the newest one the chain spared
    (recomputed here from the timeline's draws), and two channels built alike agree bit for bit."""
    sc = scenario([{**GE, "time_s": 1.0, "p_good_to_bad": 0.2}])
    tl = FaultTimeline.from_scenario(sc)
    sends = np.arange(round(10.0 * RATE) + 1) / RATE
    lost = np.stack([tl.burst_lost(s) for s in sends])  # (K, n, n)
    ticks, views = fly_channel(channel_of(sc), 10.0)
    _, again = fly_channel(channel_of(sc), 10.0)
    for t, view, view2 in zip(ticks, views, again, strict=True):
        np.testing.assert_array_equal(view.send_time, view2.send_time)
        if t < 1.0:
            continue
        for r, c in zip(*np.nonzero(PAPER), strict=True):
            ok = (sends + TAU <= t + 1e-9) & ~lost[:, r, c]
            assert view.send_time[r, c] == pytest.approx(sends[ok].max(), abs=1e-12)


# ----- a lost UAV -----------------------------------------------------------------------------------
@pytest.mark.parametrize("semantics", ["packet", "ideal"])
def test_lost_uav_neighbours_hold_its_last_message_and_drop_it_after_the_timeout(semantics):
    """UAV 3 (index 2) lost at T: its neighbours' last message from it was sent just before T (packet: the
    last broadcast before T; ideal: its state at T itself), arrives by T + tau, and they drop the link at
    the first control tick after (last send + stale_timeout). It hears nothing arriving at or after T."""
    loss_t, timeout = 5.01, 0.62
    sc = scenario([{"kind": "uav_loss", "time_s": loss_t, "agent": 2}],
                  network={"semantics": semantics, "stale_timeout_s": timeout})
    ticks, views = fly_channel(channel_of(sc), 8.0)
    send_q = np.array([v.send_time[0, 2] for v in views])
    last_send = grid_floor(loss_t - 1e-9) if semantics == "packet" else loss_t  # 5.0 s or 5.01 s
    normal = grid_floor(ticks - TAU) if semantics == "packet" else ticks - TAU
    np.testing.assert_allclose(send_q, np.minimum(normal, last_send), atol=1e-9)
    np.testing.assert_allclose([v.send_time[1, 2] for v in views], send_q, atol=1e-12)
    assert np.all(send_q[ticks >= loss_t + TAU] == pytest.approx(last_send, abs=1e-9))
    q_true, _ = signal(last_send, 2)
    np.testing.assert_allclose(views[-1].q[0, 2], q_true, atol=1e-5)  # (Hermite error ~1e-6 for ideal)
    active = np.array([v.active[0, 2] for v in views])
    drop = ticks[np.argmax(ticks > last_send + timeout)]  # first tick after last send + timeout
    assert drop == pytest.approx(5.65)
    np.testing.assert_array_equal(active, ticks < drop - 1e-9)
    np.testing.assert_array_equal([v.active[1, 2] for v in views], active)
    # the lost UAV's own receptions stop at T (arrival): the last message it got arrived before T
    last_in = grid_floor(loss_t - TAU - 1e-9) if semantics == "packet" else loss_t - TAU
    assert views[-1].send_time[2, 0] == pytest.approx(last_in, abs=1e-9)
    assert not views[-1].active[2].any()


def test_lost_uav_timeline_and_event_say_the_graph_splits():
    sc = scenario([{"kind": "uav_loss", "time_s": 12.0, "agent": 2}])
    tl = FaultTimeline.from_scenario(sc)
    np.testing.assert_array_equal(tl.lost_agents(np.array([11.99, 12.0])), [[0, 0, 0], [0, 0, 1]])
    np.testing.assert_array_equal(tl.adjacency(11.99), PAPER)
    np.testing.assert_array_equal(tl.adjacency(12.0), np.zeros((3, 3)))  # the paper's graph is a star on UAV 3
    (event,) = tl.events()
    assert (event.kind, event.model, event.severity, event.time_s, event.agents) == ("fault", "network", "info",
                                                                                     12.0, (2,))
    assert event.figures["fault"] == "uav_loss" and event.figures["connected"] is False
    assert event.figures["components"] == [[0], [1]]
    assert "UAV 3 lost at 12 s" in event.message and "{1}, {2}" in event.message and "pinned" in event.message
    graphs = tl.graphs()
    assert [(g.start_s, g.end_s, g.connected, g.lost) for g in graphs] == [(0.0, 12.0, True, ()),
                                                                           (12.0, 20.0, False, (2,))]
    assert tl.switch_times == (12.0,)


@pytest.mark.parametrize("directed", [False, True])
def test_a_directed_outage_leaves_the_graph_connected_one_way(directed):
    """On the paper's star (UAV 3 the hub), link 3 -> 1 down: UAV 1 no longer hears UAV 3, but UAV 3 still
    hears UAV 1 -- one-way connected, not split; both directions down: UAV 1 is cut off."""
    sc = scenario([{"kind": "link_down", "time_s": 5.0, "end_s": 9.0, "link": [2, 0], "directed": directed}])
    (event,) = FaultTimeline.from_scenario(sc).events()
    assert event.figures["connected"] is False and event.figures["weakly_connected"] is directed
    if directed:
        assert "connected one way only" in event.message and "no longer hear" not in event.message
    else:
        assert "splits into UAVs {1}, {2, 3}" in event.message


# ----- link outages -----------------------------------------------------------------------------
def expected_packet_hold(ticks, lost_send):
    """Held send time per tick for a link whose messages sent at s are lost where lost_send(s)."""
    sends = np.arange(round(ticks[-1] * RATE) + 1) / RATE
    ok = ~lost_send(sends)
    return np.array([sends[ok & (sends + TAU <= t + 1e-9)].max(initial=-np.inf) for t in ticks])


@pytest.mark.parametrize("directed", [False, True])
def test_link_down_delivers_nothing_inside_and_resumes_after_end_plus_delay_packet(directed):
    start, end = 10.01, 12.02
    sc = scenario([{"kind": "link_down", "time_s": start, "end_s": end, "link": [0, 2], "directed": directed}],
                  duration_s=16.0)
    timeout = stale_timeout_s(sc)
    assert timeout == pytest.approx(TAU + 5 / RATE)  # the documented default
    ticks, views = fly_channel(channel_of(sc), 16.0)
    # on the link during the outage: arrival s + tau >= start and send s < end
    held = expected_packet_hold(ticks, lambda s: (s + TAU >= start) & (s < end))
    free = expected_packet_hold(ticks, lambda s: np.zeros_like(s, dtype=bool))
    got = np.array([v.send_time[2, 0] for v in views])  # sender 0 -> receiver 2
    np.testing.assert_allclose(got[ticks >= 1.0], held[ticks >= 1.0], atol=1e-9)
    inside = (ticks >= start) & (ticks < end)
    assert np.all(got[inside] == pytest.approx(9.65))  # nothing arrived inside the outage (9.7 s arrives at 10.03)
    resume = 12.05 + TAU  # the first message sent after the end arrives tau later
    assert got[np.argmax(ticks >= resume)] == pytest.approx(12.05)
    back = np.array([v.send_time[0, 2] for v in views])
    np.testing.assert_allclose(back[ticks >= 1.0], (free if directed else held)[ticks >= 1.0], atol=1e-9)
    np.testing.assert_allclose([v.send_time[2, 1] for v in views][20:], free[20:], atol=1e-9)  # other link
    active = np.array([v.active[2, 0] for v in views])
    np.testing.assert_array_equal(active, ticks - got <= timeout + 1e-9)
    assert not active[(ticks > 9.65 + timeout + 1e-9) & (ticks < resume)].any() and active[ticks >= resume].all()


def test_link_down_ideal_semantics_freezes_the_view_at_the_outage_start():
    start, end = 10.01, 12.02
    sc = scenario([{"kind": "link_down", "time_s": start, "end_s": end, "link": [0, 2]}], duration_s=16.0,
                  network={"semantics": "ideal"})
    ticks, views = fly_channel(channel_of(sc), 16.0)
    got = np.array([v.send_time[2, 0] for v in views])
    blocked = (ticks >= start) & (ticks - TAU < end)  # the transit [t - tau, t] meets [start, end)
    np.testing.assert_allclose(got, np.where(blocked, start - TAU, ticks - TAU), atol=1e-9)
    q_true, _ = signal(start - TAU, 0)
    np.testing.assert_allclose(views[np.argmax(blocked)].q[2, 0], q_true, atol=1e-5)
    np.testing.assert_allclose([v.send_time[2, 1] for v in views], ticks - TAU, atol=1e-9)


def test_ideal_delivery_with_a_time_varying_delay_vectorised():
    """IdealDelivery under a sinusoidal delay: the held send time is min(t - tau(t), T) for a sender lost at T,
    and T0 - tau(T0) while the transit [t - tau(t), t] meets an outage [T0, T1) -- both written from the
    definitions, with no root finding -- and one call on a time grid equals the calls one by one."""
    faults = [{"kind": "uav_loss", "time_s": 5.0, "agent": 1},
              {"kind": "link_down", "time_s": 8.0, "end_s": 9.0, "link": [0, 2]}]
    sc = scenario(faults, network={"semantics": "ideal"},
                  delay={"kind": "sinusoidal", "max_delay_s": 0.6, "max_rate": 0.5})
    tl = FaultTimeline.from_scenario(sc)
    delay = make_delay(sc.delay, tl.union_links, sc.rng("delay"))
    hold = IdealDelivery(tl, delay).hold
    t = np.linspace(0.0, 12.0, 2401)
    tau = delay.tau(t, fill=0.0)
    got = hold(t)
    np.testing.assert_allclose(got.send_time[:, 2, 1], np.minimum(t - tau[:, 2, 1], 5.0), atol=1e-9)
    blocked = (t >= 8.0) & (t - tau[:, 2, 0] < 9.0)
    t0_held = 8.0 - delay.tau(8.0)[2, 0]
    np.testing.assert_allclose(got.send_time[:, 2, 0], np.where(blocked, t0_held, t - tau[:, 2, 0]), atol=1e-9)
    np.testing.assert_array_equal(got.held[:, 2, 0], blocked)
    one_by_one = np.stack([hold(x).send_time for x in t[::97]])
    np.testing.assert_array_equal(got.send_time[::97], one_by_one)


# ----- jitter -----------------------------------------------------------------------------------
@pytest.mark.parametrize("dist", ["uniform", "truncated_normal"])
def test_jitter_draws_stay_in_bounds_and_follow_the_stated_law(dist):
    lo, hi, mean, std = 0.02, 0.2, 0.05, 0.06
    extra = {"mean_s": mean, "std_s": std} if dist == "truncated_normal" else {}
    fault = {"kind": "jitter", "time_s": 0.0, "min_s": lo, "max_s": hi, "distribution": dist, **extra}
    tl = FaultTimeline.from_scenario(scenario([fault], duration_s=500.0))
    j = np.stack([tl.jitter_s(k / RATE) for k in range(10000)])[:, *np.nonzero(PAPER)].ravel()
    assert j.min() >= lo and j.max() <= hi
    if dist == "uniform":
        cdf = stats.uniform(lo, hi - lo).cdf
    else:  # written out from the normal CDF, not scipy's truncnorm
        def cdf(x):
            lo_cdf, hi_cdf = ndtr((lo - mean) / std), ndtr((hi - mean) / std)
            return (ndtr((x - mean) / std) - lo_cdf) / (hi_cdf - lo_cdf)
    assert stats.kstest(j, cdf).pvalue > 1e-3


def test_channel_applies_the_jitter_and_keeps_the_newest_sent():
    """Each message arrives at s + tau + J(s) with J the timeline's draw; the receiver holds the newest
    sent among those arrived (reordering), and every delay lies in [tau, tau + max_s]."""
    hi = 0.25  # > 1 / RATE: messages overtake each other
    sc = scenario([{"kind": "jitter", "time_s": 2.0, "max_s": hi}], duration_s=10.0)
    tl = FaultTimeline.from_scenario(sc)
    sends = np.arange(round(10.0 * RATE) + 1) / RATE
    arrive = sends[:, None, None] + TAU + np.stack([tl.jitter_s(s) for s in sends])
    delay = arrive - sends[:, None, None]
    assert np.all((delay >= TAU - 1e-12) & (delay <= TAU + hi + 1e-12)) and delay.max() > TAU + 0.9 * hi
    ticks, views = fly_channel(channel_of(sc), 10.0)
    for t, view in zip(ticks[20:], views[20:], strict=True):
        for r, c in zip(*np.nonzero(PAPER), strict=True):
            assert view.send_time[r, c] == pytest.approx(sends[arrive[:, r, c] <= t + 1e-12].max(), abs=1e-12)


# ----- topology switches ----------------------------------------------------------------------------
NEW = np.array([[0.0, 2.0, 0.0], [2.0, 0.0, 0.5], [0.0, 0.5, 0.0]])  # edges 0-1 (weight 2) and 1-2 (0.5)
SWITCH = {"kind": "topology_switch", "time_s": 3.0,
          "topology": {"kind": "edges", "edges": [[0, 1], [1, 2]], "weights": [2.0, 0.5]}}


@pytest.mark.parametrize("semantics", ["ideal", "packet"])
def test_topology_switch_the_law_uses_the_new_graph_from_the_switch(semantics):
    """Before 3 s the paper's graph; from 3 s the new weights, the removed link 0-2 out at once, the new
    link 0-1 in when its first message (sent at 3 s) arrives at 3 s + tau. The law on the channel's view
    equals a law built on that graph by hand."""
    sc = scenario([SWITCH], network={"semantics": semantics})
    tl = FaultTimeline.from_scenario(sc)
    np.testing.assert_array_equal(tl.adjacency(np.array([2.999, 3.0])), np.stack([PAPER, NEW]))
    np.testing.assert_array_equal(tl.topology_adjacency(7.0), NEW)
    ref = QuadraticReference([0.0, 0.0, -300.0], [20.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    law = FormationLaw(PAPER, 1.0, 1.0, sc.offsets, ref)
    only_12 = NEW * np.array([[0, 0, 0], [0, 0, 1], [0, 1, 0]])
    ticks, views = fly_channel(channel_of(sc), 5.0)
    for t, view in zip(ticks, views, strict=True):
        if t < 1.0:
            continue
        graph = PAPER if t < 3.0 else (only_12 if t < 3.0 + TAU - 1e-9 else NEW)
        np.testing.assert_array_equal(view.active, graph > 0)
        q, p = fleet(t)
        got = law.control(t, q, p, view.q, view.p, view.send_time, view.active, view.adjacency)
        want = FormationLaw(graph, 1.0, 1.0, sc.offsets, ref).control(t, q, p, view.q, view.p, view.send_time)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)


# ----- the masked law -----------------------------------------------------------------------------
def _law_case(seed=3, batch=(4,)):
    rng = np.random.default_rng(seed)
    n = 4
    a = np.triu(rng.uniform(0.2, 2.0, (n, n)) * (rng.random((n, n)) < 0.8), 1)
    a = a + a.T
    offsets = rng.uniform(-50, 50, (n, 3))
    ref = QuadraticReference([10.0, -5.0, -300.0], [20.0, 1.0, 0.0], [0.1, 0.0, 0.0])
    t = 4.2 + rng.uniform(0, 1, batch)
    data = (rng.uniform(-100, 100, (*batch, n, 3)), rng.uniform(10, 30, (*batch, n, 3)),
            rng.uniform(-100, 100, (*batch, n, n, 3)), rng.uniform(10, 30, (*batch, n, n, 3)),
            t[..., None, None] - rng.uniform(0, 0.7, (*batch, n, n)))
    return a, offsets, ref, t, data


@pytest.mark.parametrize("law_kind", ["compensated", "literal", "velocity_predict"])
def test_law_with_all_true_mask_is_bit_identical_and_with_a_mask_equals_the_reduced_graph(law_kind):
    a, offsets, ref, t, (q, p, qr, pr, ts) = _law_case()
    law = FormationLaw(a, 0.7, 1.4, offsets, ref, law_kind)
    plain = law.control(t, q, p, qr, pr, ts)
    np.testing.assert_array_equal(law.control(t, q, p, qr, pr, ts, active=np.ones((4, 4), bool)), plain)
    mask = np.random.default_rng(9).random((4, 4, 4)) < 0.6  # one mask per batch entry, possibly one-way
    got = law.control(t, q, p, qr, pr, ts, active=mask)
    for b in range(4):
        reduced = FormationLaw(a * mask[b], 0.7, 1.4, offsets, ref, law_kind)
        want = reduced.control(t[b], q[b], p[b], qr[b], pr[b], ts[b])
        np.testing.assert_allclose(got[b], want, rtol=1e-12, atol=1e-9)
    # coupling + control_from_coupling with the same mask give control's result
    w = law.coupling(t, qr, pr, ts, active=mask)
    np.testing.assert_allclose(law.control_from_coupling(t, q, p, w, active=mask), got, rtol=1e-13)


def test_law_with_no_active_link_is_pure_pinning():
    a, offsets, ref, t, (q, p, qr, pr, ts) = _law_case(batch=())
    qr[0] = np.nan  # whatever an inactive link holds, it is not read
    law = FormationLaw(a, 0.7, 1.4, offsets, ref)
    mask = np.ones((4, 4), bool)
    mask[0] = False
    u = law.control(t, q, p, qr, pr, ts, active=mask)
    q0, p0, u0 = ref(t)
    np.testing.assert_allclose(u[0], u0 - 0.7 * ((q[0] - offsets[0] - q0) + 1.4 * (p[0] - p0)), rtol=1e-12)
    assert np.all(np.isfinite(u))


# ----- schema ---------------------------------------------------------------------------------------
BAD = [
    ({"kind": "uav_loss", "time_s": 5.0, "agent": 5}, r"faults\[0\]\.agent"),
    ({"kind": "link_down", "time_s": 5.0, "end_s": 6.0, "link": [0, 1]}, r"faults\[0\]\.link.*not in the graph"),
    ({"kind": "link_down", "time_s": 5.0, "end_s": 4.0, "link": [0, 2]}, r"faults\[0\]\.end_s"),
    ({"kind": "link_down", "time_s": 25.0, "end_s": 26.0, "link": [0, 2]}, r"faults\[0\]\.time_s.*duration_s"),
    ({"kind": "link_down", "time_s": 5.0, "end_s": 6.0, "link": [1, 1]}, r"faults\[0\]\.link.*two different"),
    ({**GE, "links": [[0, 7]]}, r"faults\[0\]\.links"),
    ({**GE, "loss_rate": 0.1}, r"exactly one of loss_rate and p_good_to_bad"),
    ({"kind": "burst_loss", "time_s": 0.0, "mean_burst_length": 2.0, "loss_rate": 0.9}, r"loss_rate.*at most"),
    ({"kind": "burst_loss", "time_s": 0.0, "mean_burst_length": 0.5, "loss_rate": 0.1}, r"mean_burst_length"),
    ({"kind": "jitter", "time_s": 0.0, "max_s": 0.1, "distribution": "truncated_normal"}, r"mean_s and std_s"),
    ({"kind": "jitter", "time_s": 0.0, "max_s": 0.1, "min_s": 0.2}, r"jitter\.min_s"),
    ({"kind": "topology_switch", "time_s": 2.0, "topology": {"kind": "ring", "seed": 1}}, None),
    ({"kind": "topology_switch", "time_s": 2.0, "topology": {"kind": "edges"}}, r"faults\[0\]\.topology\.edges"),
    ({"kind": "uav_loss", "time_s": 5.0, "agent": 1, "end_s": 6.0}, r"unknown key"),
    ({"kind": "meteor", "time_s": 5.0}, r"faults\.0"),
]


@pytest.mark.parametrize(("fault", "match"), BAD)
def test_bad_faults_are_input_errors_naming_the_field(fault, match):
    if match is None:  # a valid entry (ring of 3) for contrast
        scenario([fault])
        return
    with pytest.raises(InputError, match=match):
        scenario([fault])


def test_timeline_consistency_errors():
    loss = {"kind": "uav_loss", "time_s": 5.0, "agent": 1}
    with pytest.raises(InputError, match=r"faults\[1\]\.agent.*already lost"):
        scenario([loss, {**loss, "time_s": 8.0}])
    with pytest.raises(InputError, match=r"faults\[1\]\.time_s.*same time"):
        scenario([SWITCH, SWITCH])
    with pytest.raises(InputError, match=r"faults\[1\].*overlaps faults\[0\] on link"):
        scenario([{**GE, "end_s": 10.0}, {**GE, "time_s": 9.0, "links": [[2, 1]]}])
    scenario([{**GE, "end_s": 10.0}, {**GE, "time_s": 10.0}])  # back to back is fine
    with pytest.raises(InputError, match=r"faults\[0\]\.kind.*packet"):
        scenario([GE], network={"semantics": "ideal"})
    with pytest.raises(InputError, match=r"network\.stale_timeout_s"):
        scenario(network={"stale_timeout_s": 0.35})  # not above d + 1/rate = 0.38 s
    # a link that only exists after a switch may be named in a fault that spans the switch
    scenario([SWITCH, {"kind": "link_down", "time_s": 2.0, "end_s": 4.0, "link": [0, 1]}])
    with pytest.raises(InputError, match=r"faults\[1\]\.link"):
        scenario([SWITCH, {"kind": "link_down", "time_s": 1.0, "end_s": 2.5, "link": [0, 1]}])


def test_scenario_with_faults_round_trips_through_toml():
    sc = load_scenario(SCENARIOS / "paper_faults.toml")
    assert scenario_from_dict(tomllib.loads(dump_scenario_toml(sc))) == sc


# ----- the bounds the certificates are told -----------------------------------------------------------
def test_effective_delay_bound_and_stale_timeout_by_hand():
    h = 1 / RATE  # 20 Hz broadcast and control, a multiple FDM rate (no tick slack)
    assert effective_delay_bound_s(scenario()) == pytest.approx(TAU + h + h)  # nothing lost
    assert effective_delay_bound_s(scenario(network={"loss_probability": 0.1})) is None
    sc = scenario([{"kind": "jitter", "time_s": 1.0, "max_s": 0.1}],
                  network={"loss_probability": 0.1, "max_consecutive_losses": 2})
    assert effective_delay_bound_s(sc) == pytest.approx(TAU + 0.1 + 3 * h + h)
    assert stale_timeout_s(sc) == pytest.approx(TAU + 0.1 + 5 * h)  # k = max(2, 4) = 4 tolerated
    assert stale_timeout_s(scenario(network={"max_consecutive_losses": 6})) == pytest.approx(TAU + 7 * h)
    assert effective_delay_bound_s(scenario(network={"semantics": "ideal"})) == pytest.approx(TAU + h)
    lost = scenario([{"kind": "uav_loss", "time_s": 5.0, "agent": 0}], network={"stale_timeout_s": 1.0})
    assert effective_delay_bound_s(lost) == pytest.approx(1.0 + h)  # the data age until the link is dropped
    odd = scenario(control={"control_rate_hz": 7.0})  # fdm / 7 is not whole: ticks may fall one step late
    assert effective_delay_bound_s(odd) == pytest.approx(TAU + h + 1 / 7 + 1 / odd.flight.fdm_rate_hz)


# ----- no faults: nothing changes --------------------------------------------------------------------
def test_without_faults_the_channel_is_the_old_one():
    """Channel.from_scenario with no faults (and its stale timeout) against the constructor as it was
    called before faults existed: the same views on a lossy packet network; all links active."""
    sc = scenario(network={"loss_probability": 0.1})
    delay = make_delay(sc.delay, PAPER, sc.rng("delay"))
    old = Channel(PAPER, delay, TAU, "packet", RATE, 0.1, sc.rng("network"), history=sc.initial.history)
    _, views_old = fly_channel(old, 10.0)
    _, views_new = fly_channel(Channel.from_scenario(sc, PAPER, delay), 10.0)
    for a, b in zip(views_old, views_new, strict=True):
        for name in ("q", "p", "send_time"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        assert b.adjacency is None and np.array_equal(b.active, PAPER > 0)


def test_paper_faults_scenario_events():
    sc = load_scenario(SCENARIOS / "paper_faults.toml")
    events = FaultTimeline.from_scenario(sc).events()
    assert [e.figures["fault"] for e in events] == ["link_down", "burst_loss", "uav_loss"]
    assert all(e.kind == "fault" and e.model == "network" and e.severity == "info" for e in events)
    loss = events[-1]
    assert loss.time_s == 60.0 and loss.agents == (2,) and not loss.figures["connected"]
    assert effective_delay_bound_s(sc) is None  # burst loss with no assumed limit on consecutive losses


@pytest.mark.jsbsim
def test_coordinator_drops_a_lost_uav_from_its_neighbours_law(monkeypatch):
    """Point-mass stand-ins (tests/test_coordinator.py) fly two UAVs; UAV 2 is lost at 3 s. From the first
    control tick after its last message + the stale timeout, UAV 1's command is pure pinning to the
    reference (its law on the remaining graph), and not before."""
    from test_coordinator import BASE as COORD
    from test_coordinator import _PassThrough, _PointMass

    from cosim.coordinator import fly
    from cosim.flight import aircraft as ac_mod
    from cosim.flight import autopilot as ap_mod

    monkeypatch.setattr(ac_mod, "Aircraft", _PointMass)
    monkeypatch.setattr(ap_mod, "Autopilot", _PassThrough)
    data = copy.deepcopy(COORD)
    data.update(duration_s=5.0, faults=[{"kind": "uav_loss", "time_s": 3.01, "agent": 1}])
    data["flight"] = {**data["flight"], "lag_compensation_s": 0.0}
    data["initial"] = {**data["initial"], "positions_m": [[5.0, -3.0, 1.0], [-4.0, 2.0, 0.0]]}
    sc = scenario_from_dict(data)
    r = fly(sc)
    assert r.status.kind == "completed", r.status
    t, q, p, u = r.jsbsim.t, r.jsbsim.q[:, 0], r.jsbsim.p[:, 0], r.jsbsim.u[:, 0]
    q0, p0, _ = sc.reference_state(t)
    pinning = -sc.control.alpha * ((q - sc.offsets[0] - q0) + sc.control.gamma * (p - p0))
    drop = 3.0 + stale_timeout_s(sc)  # last broadcast before 3.01 s at 3.0 s (20 Hz)
    after = t > drop + 1e-9
    np.testing.assert_allclose(u[after], pinning[after], rtol=1e-9, atol=1e-9)
    assert np.abs(u[~after] - pinning[~after]).max(axis=-1)[t[~after] > 0.5].min() > 1e-6


def test_certificates_cover_each_graph_in_force_and_say_what_they_do_not():
    """Independent truth: after the star's centre is lost the two UAVs left hear no one, so their loop has no
    delayed term at all (e'' = -alpha (e + gamma e')): stable for every delay, an infinite exact margin. A
    one-way outage leaves a directed graph, which the undirected criteria must decline."""
    from cosim.stability import certify_scenario

    faults = [{"kind": "link_down", "time_s": 4.0, "end_s": 6.0, "link": [0, 2], "directed": True},
              {"kind": "link_down", "time_s": 8.0, "end_s": 10.0, "link": [1, 2]},
              {"kind": "uav_loss", "time_s": 12.0, "agent": 2}]
    sc = scenario(faults, control={"alpha": 0.5, "gamma": 0.5})
    cert = certify_scenario(sc, max_delay=False)
    rows = {g["start_s"]: g for g in cert["graphs"]}
    assert sorted(rows) == [0.0, 4.0, 6.0, 8.0, 10.0, 12.0]
    assert rows[4.0]["status"] == "not_applicable" and "directed" in rows[4.0]["reason"]
    assert rows[8.0]["components"] == [[0, 2], [1]]
    after = rows[12.0]
    assert after["agents"] == [0, 1] and after["lost"] == [2] and after["components"] == [[0], [1]]
    assert after["exact_margin_s"] is None and after["status"] == "certified"
    assert rows[0.0]["exact_margin_s"] == cert["exact_margin_s"]  # the planned graph is the scenario's
    assert "switching" in cert["graphs_note"]
    assert "graphs" not in certify_scenario(scenario([{"kind": "jitter", "time_s": 1.0, "max_s": 0.01}]),
                                            max_delay=False)


def test_the_reference_behind_a_fault_timeline_is_certified_as_it_flies():
    """With [[faults]] the reference flies behind the packet network and the law held at the control rate
    (cosim.pointmass.reference_with_faults), not the continuous law on an ideal network: the loop its
    certificate describes is that one, and a jitter fault's bound adds to its delay bound."""
    from cosim.stability.loop import loop_from_scenario

    root = Path(__file__).resolve().parent.parent / "scenarios"
    sc = load_scenario(root / "paper_faults.toml", {"model": "reference"})
    jittered = sc.model_copy(update={"faults": [*sc.faults, *load_scenario(
        root / "paper_faults.toml", {"faults": [{"kind": "jitter", "time_s": 1.0, "max_s": 5.0}]}).faults]})
    for scenario, jitter in ((sc, max((f.max_s for f in sc.faults if f.kind == "jitter"), default=0.0)),
                             (jittered, 5.0)):
        for model in ("flown", "reference"):
            loop = loop_from_scenario(scenario, model)
            assert loop.semantics == "packet" and loop.hold_s == pytest.approx(1.0 / sc.control.control_rate_hz)
            assert loop.jitter_s == jitter and loop.lags is None
    plain = sc.model_copy(update={"faults": []})
    loop = loop_from_scenario(plain, "reference")
    assert loop.semantics == "ideal" and loop.hold_s == 0.0
