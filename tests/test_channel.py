"""The message channel: ideal (DDE) semantics against analytic signals, packet latency, loss, ordering."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.errors import InputError
from cosim.network.channel import Channel

RING3 = np.array([[0.0, 1, 1], [1, 0, 1], [1, 1, 0]])
PATH3 = np.array([[0.0, 1, 0], [1, 0, 1], [0, 1, 0]])


class WavyDelay:
    """Per-link tau_ij(t) = 0.3 + 0.2 sin(0.7 t + i + 2 j) (s), a pure function of t."""

    def tau(self, t):
        t = np.asarray(t, dtype=float)[..., None, None]
        i, j = np.meshgrid(np.arange(3), np.arange(3), indexing="ij")
        return 0.3 + 0.2 * np.sin(0.7 * t + i + 2 * j)


class ConstantDelay:
    def __init__(self, value, n=3):
        self.value, self.n = value, n

    def tau(self, t):
        return np.full((*np.shape(t), self.n, self.n), self.value)


class StepDelay:
    """0.5 s before t = 1 s, 0.1 s after: a newer message overtakes older ones."""

    def tau(self, t):
        return np.where(np.asarray(t, dtype=float)[..., None, None] < 1.0, 0.5, 0.1) * np.ones((3, 3))


def signal(t, j):
    """Agent j's analytic position and velocity at times t (any shape) -> t.shape + (3,)."""
    t = np.asarray(t, dtype=float)
    w = 1.0 + 0.5 * j
    q = np.stack([20 * t + 3 * np.sin(w * t), 5 * np.cos(2 * t + j), 0.05 * t**2], axis=-1)
    p = np.stack([20 + 3 * w * np.cos(w * t), -10 * np.sin(2 * t + j), 0.1 * t], axis=-1)
    return q, p


def fleet(t):
    qs, ps = zip(*(signal(t, j) for j in range(3)), strict=True)
    return np.stack(qs), np.stack(ps)


def test_ideal_semantics_reproduces_the_signal_at_t_minus_tau():
    rate = 20.0
    ch = Channel(RING3, WavyDelay(), max_delay_s=0.5, semantics="ideal", broadcast_rate_hz=rate)
    delay = WavyDelay()
    worst_q = worst_p = 0.0
    for k in range(400):
        t = k / rate
        ch.broadcast(t, *fleet(t))
        if t < 1.0:
            continue
        for frac in (0.0, 0.013, 0.37):  # queries between broadcasts too (zero-order of nothing)
            tq = t + frac / rate
            view = ch.receive(tq)
            s = tq - delay.tau(tq)
            for i in range(3):
                for j in range(3):
                    if i == j:
                        continue
                    q_true, p_true = signal(s[i, j], j)
                    worst_q = max(worst_q, np.abs(view.q[i, j] - q_true).max())
                    worst_p = max(worst_p, np.abs(view.p[i, j] - p_true).max())
                    assert view.send_time[i, j] == pytest.approx(s[i, j], abs=1e-12)
    # cubic Hermite, h = 0.05 s: |q - H| <= h^4/384 max|q''''| (max|q''''| = 3 w^4 <= 48 + 10*16)
    h = 1 / rate
    assert worst_q < h**4 / 384 * (3 * 2.0**4 + 5 * 16) * 1.01
    # derivative of the interpolant: O(h^3) with a constant below max|q''''| / 24 (loose, not tuned)
    assert worst_p < h**3 * (3 * 2.0**4 + 5 * 16) / 24
    assert worst_q > 0  # the check measured an interpolation, not the samples themselves


def test_ideal_history_memory_is_bounded_and_still_covers_d():
    ch = Channel(RING3, ConstantDelay(0.7), max_delay_s=0.7, semantics="ideal", broadcast_rate_hz=50)
    for k in range(5000):
        ch.broadcast(k / 50, *fleet(k / 50))
    assert ch._q.shape[0] == ch.capacity < 70  # (0.7 + 0.5) * 50 + 3
    view = ch.receive(4999 / 50)
    q_true, _ = signal(4999 / 50 - 0.7, 1)
    np.testing.assert_allclose(view.q[0, 1], q_true, atol=1e-6)


def test_packet_latency_is_the_delay_rounded_up_to_a_broadcast():
    rate, tau = 20.0, 0.33
    ch = Channel(PATH3, ConstantDelay(tau), max_delay_s=tau, semantics="packet", broadcast_rate_hz=rate)
    ages = []
    for k in range(600):
        t = k / rate
        ch.broadcast(t, *fleet(t))
        for tq in (t, t + 0.021):
            if tq < 1.0:
                continue
            view = ch.receive(tq)
            # the held message is the newest one sent at or before tq - tau (exactly, no loss)
            expected = np.floor((tq - tau) * rate + 1e-9) / rate
            assert view.send_time[0, 1] == pytest.approx(expected)
            assert view.send_time[2, 1] == pytest.approx(expected)
            q_true, p_true = signal(view.send_time[0, 1], 1)
            np.testing.assert_allclose(view.q[0, 1], q_true, atol=1e-12)
            np.testing.assert_allclose(view.p[0, 1], p_true, atol=1e-12)
            ages.append(tq - view.send_time[0, 1])
    ages = np.array(ages)
    assert ages.min() >= tau - 1e-9 and ages.max() < tau + 1 / rate


def test_packet_loss_rate_matches_the_probability():
    rate, loss = 20.0, 0.3
    rng = np.random.default_rng(11)
    ch = Channel(RING3, ConstantDelay(0.1), 0.1, "packet", rate, loss_probability=loss, rng=rng)
    seen = {(i, j): set() for i in range(3) for j in range(3) if i != j}
    n_msgs = 3000
    for k in range(n_msgs):
        t = k / rate
        ch.broadcast(t, *fleet(t))
        view = ch.receive(t + 0.1 + 1e-9)  # every message sent at t has arrived (or is lost)
        for i, j in seen:
            seen[i, j].add(round(view.send_time[i, j] * rate))
    received = np.array([len(s) - 1 for s in seen.values()])  # minus the initial broadcast
    frac = received.sum() / (len(seen) * (n_msgs - 1))
    sigma = np.sqrt(loss * (1 - loss) / (len(seen) * n_msgs))
    assert abs(frac - (1 - loss)) < 4 * sigma
    # same seed -> same losses
    ch2 = Channel(RING3, ConstantDelay(0.1), 0.1, "packet", rate, loss_probability=loss,
                  rng=np.random.default_rng(11))
    ch3 = Channel(RING3, ConstantDelay(0.1), 0.1, "packet", rate, loss_probability=loss,
                  rng=np.random.default_rng(11))
    for k in range(200):
        ch2.broadcast(k / rate, *fleet(k / rate))
        ch3.broadcast(k / rate, *fleet(k / rate))
        np.testing.assert_array_equal(ch2.receive(k / rate + 0.05).send_time, ch3.receive(k / rate + 0.05).send_time)


def test_an_older_message_arriving_after_a_newer_one_is_ignored():
    rate = 20.0
    ch = Channel(RING3, StepDelay(), max_delay_s=0.5, semantics="packet", broadcast_rate_hz=rate)
    held = []
    for k in range(60):  # up to 2.95 s
        t = k / rate
        ch.broadcast(t, *fleet(t))
        held.append(ch.receive(t + 0.001).send_time[0, 1])
    held = np.array(held)
    # the message sent at 0.95 s arrives at 1.45 s, after the one sent at 1.0 s (arrives 1.1 s):
    # the receiver must keep the newer one and never step back in send time
    assert np.all(np.diff(held) >= 0)
    k_145 = round(1.45 * rate)
    assert held[k_145] == pytest.approx(1.35)  # newest sent with arrival <= 1.451 s (1.35 + 0.1)
    assert held[round(1.2 * rate)] == pytest.approx(1.1)
    # and no 0.5 s message younger than 0.95 s was ever delivered after the switch
    assert not np.any(np.isclose(held[round(1.0 * rate):], 0.95))


@pytest.mark.parametrize("per_link", [True, False])
def test_max_consecutive_losses_caps_the_random_losses(per_link):
    """With 60 % loss and k = 2, no link misses more than 2 messages in a row over 2000 broadcasts (the
    network the certificates assume), in both packet layouts; without the cap runs of 3 and more occur."""
    rate, k = 20.0, 2

    def longest_run(cap):
        ch = Channel(RING3, ConstantDelay(0.1), 0.1, "packet", rate, loss_probability=0.6,
                     rng=np.random.default_rng(3), max_consecutive_losses=cap, per_link=per_link)
        worst = 0
        for step in range(2000):
            t = step / rate
            ch.broadcast(t, *fleet(t))
            view = ch.receive(t + 0.1 + 1e-9)  # the message sent at t has arrived unless lost
            missed = np.rint((t - view.send_time) * rate)[~np.eye(3, dtype=bool)]
            worst = max(worst, int(missed.max()))
        return worst

    assert longest_run(k) == k
    assert longest_run(None) > k


def test_bad_semantics_and_loss_raise_input_error():
    with pytest.raises(InputError, match="semantics"):
        Channel(RING3, ConstantDelay(0.1), 0.1, semantics="magic")
    with pytest.raises(InputError, match="loss_probability"):
        Channel(RING3, ConstantDelay(0.1), 0.1, semantics="ideal", loss_probability=0.1)


def test_ideal_history_before_the_first_broadcast_is_constant_and_labelled_with_the_query_time():
    # the DDE's constant initial function (the reference simulator's convention)
    ch = Channel(RING3, ConstantDelay(0.4), max_delay_s=0.4, semantics="ideal", broadcast_rate_hz=20.0,
                 history="constant")
    q, p = fleet(0.0)
    ch.broadcast(0.0, q, p)
    ch.broadcast(0.05, *fleet(0.05))
    view = ch.receive(0.1)  # asks for s = -0.3 s
    np.testing.assert_allclose(view.send_time[0, 1], -0.3)
    np.testing.assert_allclose(view.q[0, 1], q[1])
    np.testing.assert_allclose(view.p[0, 1], p[1])


# ----- the history before the first broadcast ---------------------------------------------------------
def test_ideal_moving_history_is_straight_flight_labelled_with_the_query_time():
    ch = Channel(RING3, WavyDelay(), max_delay_s=0.5, semantics="ideal", broadcast_rate_hz=20.0)
    assert ch.history == "moving"  # the default
    q, p = fleet(0.0)
    ch.broadcast(0.0, q, p)
    for t in (0.0, 0.03):  # one broadcast (and a query between broadcasts)
        view = ch.receive(t)
        s = np.where(RING3 > 0, t - WavyDelay().tau(t), t)  # unlinked pairs: the current state
        assert (s < 0).any()
        np.testing.assert_allclose(view.send_time, s)
        # s <= 0: the straight line; s > 0: the linear extrapolation of the newest broadcast (the same line)
        np.testing.assert_allclose(view.q, q[None] + s[..., None] * p[None], rtol=1e-13)
        np.testing.assert_allclose(view.p, np.broadcast_to(p, (3, 3, 3)), rtol=1e-13)
    # long before the first broadcast (beyond the seeded ring): still the same straight line
    far = ch.state_at(np.full((3, 3), -5.0))
    np.testing.assert_allclose(far.q, np.broadcast_to(q - 5.0 * p, (3, 3, 3)), rtol=1e-12)


def test_packet_moving_history_holds_virtual_straight_flight_messages():
    """Before the first real message arrives, a receiver holds the latest virtual message "sent" at
    -k h (k >= 1) that has arrived by t: send time -k h with -k h + tau <= t, state q(0) - k h p(0)."""
    rate, tau = 20.0, 0.32
    ch = Channel(RING3, ConstantDelay(tau), max_delay_s=0.5, semantics="packet", broadcast_rate_hz=rate)
    q, p = fleet(0.0)
    ch.broadcast(0.0, q, p)
    for t in (0.0, 0.01, 0.2):
        view = ch.receive(t)
        sent = np.floor((t - tau) * rate + 1e-9) / rate  # newest broadcast instant arrived by t
        np.testing.assert_allclose(view.send_time[RING3 > 0], sent, atol=1e-12)
        np.testing.assert_allclose(view.q, q[None] + view.send_time[..., None] * p[None], rtol=1e-13)
        np.testing.assert_allclose(view.p, np.broadcast_to(p, (3, 3, 3)), rtol=1e-13)
    # constant history: the initial broadcast, labelled t = 0, until real messages arrive
    ch = Channel(RING3, ConstantDelay(tau), max_delay_s=0.5, semantics="packet", broadcast_rate_hz=rate,
                 history="constant")
    ch.broadcast(0.0, q, p)
    view = ch.receive(0.2)
    np.testing.assert_array_equal(view.send_time, 0.0)
    np.testing.assert_allclose(view.q, np.broadcast_to(q, (3, 3, 3)))


def test_bad_history_is_an_input_error():
    with pytest.raises(InputError, match=r"initial\.history"):
        Channel(RING3, ConstantDelay(0.1), 0.1, history="linear")


@pytest.mark.parametrize("history", ["moving", "constant"])
def test_channel_and_reference_simulator_give_the_same_views_on_0_d(history):
    """The reference simulator's u on [0, d] (every delayed time <= 0: pure history) against the law
    evaluated on what the channel delivers when fed the simulator's own states: the same information."""
    from cosim.control.formation import FormationLaw, QuadraticReference
    from cosim.network import delay as dl
    from cosim.network import topology as topo
    from cosim.reference import simulate

    a = topo.paper().adjacency
    offsets = np.array([[0.0, 50.0, 0.0], [0.0, -50.0, 0.0], [50.0, 0.0, 0.0]])
    ref = QuadraticReference([100.0, 100.0, -300.0], [20.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    law = FormationLaw(a, 1.0, 1.0, offsets, ref, "compensated")
    d = 0.5
    delay = dl.ConstantDelay(a > 0, d)
    rng = np.random.default_rng(5)
    q, p = ref(np.zeros(()))[0] + offsets + rng.uniform(-20, 20, (3, 3)), rng.uniform(15, 25, (3, 3))
    t = np.arange(0, 101) * 0.01  # the integration nodes
    sim = simulate(law, delay, q, p, 1.0, 0.01, t, history=history)
    ch = Channel(a, delay, max_delay_s=d, semantics="ideal", broadcast_rate_hz=100.0, history=history)
    for k in range(round(d / 0.01) + 1):
        ch.broadcast(t[k], sim.q[k], sim.p[k])
        view = ch.receive(t[k])
        u = law.control(t[k], sim.q[k], sim.p[k], view.q, view.p, view.send_time)
        np.testing.assert_allclose(u, sim.u[k], rtol=1e-10, atol=1e-9)
    # and the two options really differ there
    other = simulate(law, delay, q, p, 1.0, 0.01, t, history="constant" if history == "moving" else "moving")
    assert np.abs(other.u[0] - sim.u[0]).max() > 1.0


@pytest.mark.parametrize("history", ["constant", "moving"])
def test_the_per_link_view_and_law_equal_the_dense_ones(history):
    """On a random graph with per-link random delays, Channel.receive_links gives exactly (bit for bit) what
    receive gives on the links, and FormationLaw.control_links what control gives, to rounding (the O(links)
    path the co-simulation flies)."""
    from types import SimpleNamespace

    from cosim.control.formation import FormationLaw, QuadraticReference
    from cosim.network.delay import make_delay

    rng = np.random.default_rng(7)
    n = 12
    upper = np.triu(rng.random((n, n)) < 0.3, 1)
    adj = (upper | upper.T).astype(float) * rng.uniform(0.5, 2.0, (n, n))
    adj = np.triu(adj, 1) + np.triu(adj, 1).T
    cfg = SimpleNamespace(kind="random", max_delay_s=0.6, max_rate=0.4, per_link=True, correlation_time_s=2.0)
    delay = make_delay(cfg, adj, np.random.default_rng(3))
    ch = Channel(adj, delay, max_delay_s=0.6, semantics="ideal", broadcast_rate_hz=20.0, history=history)
    ref = QuadraticReference(np.zeros(3), np.array([20.0, 0, 0]), np.array([0.0, 0.1, 0]))
    law = FormationLaw(adj, 0.7, 1.3, rng.normal(0, 30, (n, 3)), ref)
    assert np.array_equal(ch.link_rows, law.link_rows) and np.array_equal(ch.link_cols, law.link_cols)
    rows, cols = ch.link_rows, ch.link_cols
    q0, p0 = rng.normal(0, 50, (n, 3)), rng.normal(0, 3, (n, 3)) + np.array([20.0, 0, 0])
    checked = 0
    for k in range(60):
        t = k / 20.0
        ch.broadcast(t, q0 + t * p0 + np.sin(t + np.arange(n))[:, None], p0 + np.cos(t)[None])
        for t_rx in (t, t + 0.02):  # at a broadcast, and between two (extrapolated past the newest)
            links, dense = ch.receive_links(t_rx), ch.receive(t_rx)
            assert links is not None
            for got, want in ((links.q, dense.q[rows, cols]), (links.p, dense.p[rows, cols]),
                              (links.send_time, dense.send_time[rows, cols])):
                assert np.array_equal(got, want)
            q, p = rng.normal(0, 50, (n, 3)), rng.normal(20, 3, (n, 3))
            u_links = law.control_links(t_rx, q, p, links.q, links.p, links.send_time)
            u_dense = law.control(t_rx, q, p, dense.q, dense.p, dense.send_time, dense.active, dense.adjacency)
            # the law's sums run over E links instead of n entries per receiver: equal up to rounding
            np.testing.assert_allclose(u_links, u_dense, rtol=0, atol=1e-12 * np.abs(u_dense).max())
            checked += 1
    assert checked == 120
    packets = Channel(adj, delay, max_delay_s=0.6, semantics="packet", broadcast_rate_hz=20.0, per_link=False)
    packets.broadcast(0.0, q0, p0)
    assert packets.receive_links(0.0) is None  # packets in the (n, n) layout: the dense path only


@pytest.mark.parametrize("history", ["constant", "moving"])
def test_packets_kept_per_link_deliver_what_the_dense_channel_delivers(history):
    """Two channels with the same seed, one with ``per_link=False``: on a random weighted graph with per-link random
    delays, 30 % loss and a stale timeout that some links pass, the per-link view equals the dense view on
    every link bit for bit (messages, send times, which links are active), its dense layout equals the dense
    channel's, and the law on it equals the law on the dense view to rounding."""
    from types import SimpleNamespace

    from cosim.control.formation import FormationLaw, QuadraticReference
    from cosim.network.delay import make_delay

    rng = np.random.default_rng(11)
    n = 10
    upper = np.triu(rng.random((n, n)) < 0.35, 1)
    adj = np.triu((upper | upper.T) * rng.uniform(0.5, 2.0, (n, n)), 1)
    adj = adj + adj.T
    cfg = SimpleNamespace(kind="random", max_delay_s=0.4, max_rate=0.4, per_link=True, correlation_time_s=2.0)
    delay = make_delay(cfg, adj, np.random.default_rng(5))
    common = dict(max_delay_s=0.4, semantics="packet", broadcast_rate_hz=20.0, loss_probability=0.3,
                  history=history, stale_timeout_s=0.2, max_consecutive_losses=3)
    dense = Channel(adj, delay, rng=np.random.default_rng(9), per_link=False, **common)
    links = Channel(adj, delay, rng=np.random.default_rng(9), **common)
    twin = Channel(adj, delay, rng=np.random.default_rng(9), **common)
    assert links._packets is not None and dense._packets is None  # per link by default, (n, n) on request
    ref = QuadraticReference(np.zeros(3), np.array([20.0, 0, 0]), np.zeros(3))
    law = FormationLaw(adj, 0.7, 1.3, rng.normal(0, 30, (n, 3)), ref)
    rows, cols = links.link_rows, links.link_cols
    q0, p0 = rng.normal(0, 50, (n, 3)), rng.normal(0, 3, (n, 3)) + np.array([20.0, 0, 0])
    some_inactive = 0
    for k in range(80):
        t = k / 20.0
        q, p = q0 + t * p0 + np.sin(t + np.arange(n))[:, None], p0 + np.cos(t)[None]
        for ch in (dense, links, twin):
            ch.broadcast(t, q, p)
        t_rx = t + 0.01
        want, got, got_dense = dense.receive(t_rx), links.receive_links(t_rx), twin.receive(t_rx)
        assert dense.receive_links(t_rx) is None  # the (n, n) packet layout has no per-link view
        active = np.ones(rows.size, dtype=bool) if got.active is None else got.active
        assert np.array_equal(active, want.active[rows, cols])
        for a, b in ((got.q, want.q[rows, cols]), (got.p, want.p[rows, cols]),
                     (got.send_time, want.send_time[rows, cols])):
            assert np.array_equal(a, b)
        for field in ("q", "p", "send_time", "active"):
            assert np.array_equal(getattr(got_dense, field), getattr(want, field))
        some_inactive += int(not active.all())
        qs, ps = rng.normal(0, 50, (n, 3)), rng.normal(20, 3, (n, 3))
        u_links = law.control_links(t_rx, qs, ps, got.q, got.p, got.send_time, got.active)
        u_dense = law.control(t_rx, qs, ps, want.q, want.p, want.send_time, want.active, want.adjacency)
        np.testing.assert_allclose(u_links, u_dense, rtol=0, atol=1e-12 * np.abs(u_dense).max())
    assert some_inactive > 10  # loss and the timeout did switch links off
