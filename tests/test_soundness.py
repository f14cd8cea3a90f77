"""Soundness of every certificate against independent truth, on random graphs, gains and loops.

A certificate says "stable for every delay signal of the loop's class up to d". Each case below puts d just
beyond a delay at which the loop is *known* to be unstable and checks that no criterion certifies it:

* compensated law, one shared delay (rate-bounded): a constant delay at the exact margin of the
  characteristic equation (consensus pencil) is in the class;
* per-link delays: one constant delay shared by every link is a particular per-link realisation;
* velocity_predict: its own exact margin (the delay in the matrix too; a sweep of the rightmost roots);
* the law held at the control rate (JSBSim's loop): the exact truth of a sampled-data loop with a constant
  delay of m control periods is the spectral radius of its lifted discrete-time model, written here from
  scratch (the plant's exact discretisation and a companion matrix), independently of the certificates.

Non-vacuity: at half of the same delay, most cases must be certified by some criterion (else the check
would pass with certificates that never certify anything).

The suite runs ``COSIM_SOUNDNESS_CASES`` cases (default 36, about 60 s, so that the whole suite stays within
its 10 minutes); the full sweep of the closing note (240 cases) is
``COSIM_SOUNDNESS_CASES=240 python -m pytest tests/test_soundness.py``.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pytest
import scipy.linalg

from cosim.network.topology import Topology
from cosim.stability import ideal_loop, loop_margin
from cosim.stability.criteria import Options, by_name

FAST = Options(budget_s=None, max_delay=False, decay=False)
#: cases per run of the suite (three quarters on graphs, shared and per-link and velocity_predict; a quarter held)
CASES = int(os.environ.get("COSIM_SOUNDNESS_CASES", "36"))


def random_graph(rng: np.random.Generator, n: int) -> Topology:
    while True:
        a = np.triu((rng.random((n, n)) < 0.6) * rng.uniform(0.5, 1.5, (n, n)), 1)
        a = a + a.T
        top = Topology(a, "random")
        if top.is_connected():
            return top


def cases(count: int, seed: int):
    """Graphs and gains with a finite exact margin in [0.2, 8] s (weakly pinned loops)."""
    rng = np.random.default_rng(np.random.SeedSequence([20261216, seed]))
    out = []
    while len(out) < count:
        top = random_graph(rng, int(rng.integers(2, 4)))
        alpha, gamma = float(rng.uniform(0.05, 0.6)), float(rng.uniform(0.1, 0.8))
        m = loop_margin(ideal_loop(top, alpha, gamma, 1.0, 0.0)).value_s
        if 0.2 <= m <= 8.0:
            out.append((top, alpha, gamma, m))
    return out


def certified(loop, names=None) -> list[str]:
    """The criteria that certify ``loop``, each asked directly (what certify_loop adds -- the exact margins, the
    soundness guard -- is not what is checked here, and the margins are computed independently above)."""
    return [c.name for c in by_name(names) if c.certify(loop, FAST).certified]


def sampled_margin(top: Topology, alpha: float, gamma: float, h: float, m_max: int = 400) -> float:
    """Smallest constant delay m h at which the sampled loop is unstable (independent lifted model).

    Per axis, agent i: q'' = u_i held over [t_k, t_k + h); u_k = -k_i (q_i + gamma p_i)(t_k)
    + sum_j a_ij (q_j + gamma p_j)(t_k - m h). State X_k = [x_k, x_{k-1}, ..., x_{k-m}], x = (q, p) of all agents.
    """
    n = top.n
    adj = top.adjacency
    k = np.diag(top.degrees + alpha)
    phi = np.block([[np.eye(n), h * np.eye(n)], [np.zeros((n, n)), np.eye(n)]])
    gam = np.vstack([0.5 * h * h * np.eye(n), h * np.eye(n)])
    own = -k @ np.hstack([np.eye(n), gamma * np.eye(n)])
    nbr = adj @ np.hstack([np.eye(n), gamma * np.eye(n)])
    for m in range(0, m_max + 1):
        size = 2 * n * (m + 1)
        big = np.zeros((size, size))
        big[: 2 * n, : 2 * n] = phi + gam @ own
        big[: 2 * n, 2 * n * m: 2 * n * (m + 1)] += gam @ nbr
        if m:
            big[2 * n:, : 2 * n * m] = np.eye(2 * n * m)
        if np.max(np.abs(scipy.linalg.eigvals(big))) >= 1.0:
            return m * h
    return math.inf


@pytest.mark.slow
def test_no_criterion_certifies_beyond_the_exact_margin_shared_per_link_and_velocity_predict():
    found, total, nonvacuous, probed = [], 0, 0, 0
    variants = ((0.0, False), (0.3, False), (0.3, True))
    for c, (top, alpha, gamma, m) in enumerate(cases(CASES // 4, 1)):
        rho, per_link = variants[c % 3]
        beyond = ideal_loop(top, alpha, gamma, 1.02 * m, rho, per_link=per_link)
        bad = certified(beyond)
        total += 1
        if bad:
            found.append((top.adjacency.tolist(), alpha, gamma, m, rho, per_link, bad))
        probed += 1
        if certified(ideal_loop(top, alpha, gamma, 0.5 * m, rho, per_link=per_link)):
            nonvacuous += 1
    for top, alpha, gamma, _m in cases(CASES // 4, 2):
        vp = ideal_loop(top, alpha, gamma, 1.0, 0.0, law="velocity_predict", constant=True)
        margin = loop_margin(vp)
        if margin.lower_bound or margin.value_s <= 0.05:
            continue
        total += 1
        bad = certified(vp.with_network_delay(1.02 * margin.value_s))
        if bad:
            found.append((top.adjacency.tolist(), alpha, gamma, margin.value_s, "velocity_predict", bad))
        probed += 1
        if certified(vp.with_network_delay(0.5 * margin.value_s)):
            nonvacuous += 1
    assert not found, found
    assert total >= CASES // 2 - 3
    assert nonvacuous >= 0.6 * probed, (nonvacuous, probed)


@pytest.mark.slow
def test_no_criterion_certifies_the_held_law_beyond_its_sampled_data_margin():
    """The law held at the control rate (h = 0.05 s), ideal network and packets every control period: a
    constant delay of m periods is in both loops' classes (the neighbour delay is the interval
    [d, d + sawtooth], the own state's a sawtooth in [0, h]).

    Non-vacuity is weaker than for continuous laws, and says so: only rate-free criteria apply to a held
    law, and they treat the sawtooth as an arbitrary delay in its interval. On these weakly pinned loops
    (damping ratios down to 0.04) they certify the hold alone (d = 0) in about 60 % of the cases and
    0.1 x the sampled-data margin in about 20 % (measured on the default 15 cases: 9 and 3); the
    assertions ask for 40 % and one case.
    """
    from dataclasses import replace

    h = 0.05
    found, total, at_zero, at_tenth = [], 0, 0, 0
    for c, (top, alpha, gamma, _m) in enumerate(cases(CASES // 4, 3)):
        truth = sampled_margin(top, alpha, gamma, h)
        if not math.isfinite(truth) or truth < 2 * h:
            continue
        packet = c % 2 == 1
        base = replace(ideal_loop(top, alpha, gamma, truth, 0.0, constant=True), hold_s=h)
        if packet:  # the packet age adds one broadcast period to the certified class: compare at truth - h
            base = replace(base, semantics="packet", broadcast_period_s=h).with_network_delay(truth - h)
        total += 1
        bad = certified(base, ["jensen", "small_gain"])
        if bad:
            found.append((top.adjacency.tolist(), alpha, gamma, truth, packet, bad))
        at_zero += bool(certified(base.with_network_delay(0.0), ["jensen", "small_gain"]))
        at_tenth += bool(certified(base.with_network_delay(0.1 * truth), ["jensen", "small_gain"]))
    assert not found, found
    assert total >= CASES // 4 - 3
    assert at_zero >= 0.4 * total and at_tenth >= 1, (at_zero, at_tenth, total)
