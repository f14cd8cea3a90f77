"""Exact constant-delay margin and rightmost roots (THEORY.md 3-4), checked against literature values,
the Lambert W function, a Gershgorin theorem, an independent method-of-steps integrator and each other;
and the soundness invariant of every LMI criterion (certified d never above the exact margin)."""

import itertools
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.special import lambertw

from cosim.network import topology as topo
from cosim.stability import lmi
from cosim.stability.error_system import error_system
from cosim.stability.spectrum import (
    consensus_pencil,
    delay_crossings,
    exact_margin,
    min_crossing_singular_value,
    rightmost_roots,
)

BENCH_A = np.array([[-2.0, 0.0], [0.0, -0.9]])
BENCH_AD = np.array([[-1.0, 0.0], [-1.0, -1.0]])


def test_benchmark_margin_literature():
    # Fridman (2014), Gu-Kharitonov-Chen (2003): tau* = 6.1725 at w = 0.4359 rad/s
    cr = delay_crossings(BENCH_A, BENCH_AD)
    assert cr[0].tau_s == pytest.approx(6.1725, abs=2e-4)
    assert cr[0].omega == pytest.approx(0.4359, abs=1e-4)
    assert abs(abs(cr[0].z) - 1) < 1e-8
    m = exact_margin(BENCH_A, BENCH_AD)
    # the second method: at the margin the rightmost root is on the axis, left before, right after
    at = rightmost_roots(BENCH_A, BENCH_AD, m, 1)[0]
    assert abs(at["real"]) < 1e-8 and at["imag"] == pytest.approx(cr[0].omega, rel=1e-8)
    assert rightmost_roots(BENCH_A, BENCH_AD, 0.95 * m, 1)[0]["real"] < 0
    assert rightmost_roots(BENCH_A, BENCH_AD, 1.05 * m, 1)[0]["real"] > 0


@pytest.mark.parametrize("tau", [0.3, 1.0, 2.5])
def test_scalar_roots_match_lambert_w(tau):
    # x' = -x(t - tau): the roots are s = W_k(-tau) / tau over all branches k of Lambert's W
    roots = rightmost_roots(np.array([[0.0]]), np.array([[-1.0]]), tau, 3)
    w = {complex(round(z.real, 12), round(abs(z.imag), 12)) for z in (lambertw(-tau, k) / tau for k in range(-6, 7))}
    expected = sorted(w, key=lambda z: -z.real)[:3]
    for r, e in zip(roots, expected, strict=True):
        assert complex(r["real"], r["imag"]) == pytest.approx(e, abs=1e-9)
    assert exact_margin(np.array([[0.0]]), np.array([[-1.0]])) == pytest.approx(math.pi / 2, rel=1e-9)


def test_paper_graph_no_crossing_and_rightmost_roots():
    a0, a1 = error_system(topo.paper(), 1.0, 1.0)
    assert exact_margin(a0, a1) == math.inf
    assert exact_margin(a0, a1, pencil=consensus_pencil(topo.paper().adjacency, 1.0, 1.0)) == math.inf
    smin, _w, _th = min_crossing_singular_value(a0, a1, w_points=80, theta_points=41)
    assert smin == pytest.approx(0.37, abs=0.01)  # THEORY.md 2.3
    for tau, re in [(0.0, -0.50), (1.0, -0.41), (2.0, -0.13), (5.0, -0.06)]:
        assert rightmost_roots(a0, a1, tau, 1)[0]["real"] == pytest.approx(re, abs=0.006)


@pytest.mark.parametrize("graph, alpha, gamma", [(topo.complete(3), 0.2, 0.3), (topo.complete(2), 0.1, 0.2),
                                                 (topo.star(4), 0.1, 0.3)])
def test_finite_margin_two_methods_agree(graph, alpha, gamma):
    a0, a1 = error_system(graph, alpha, gamma)
    m_full = exact_margin(a0, a1)
    m_small = exact_margin(a0, a1, pencil=consensus_pencil(graph.adjacency, alpha, gamma))
    assert 0 < m_full < math.inf
    assert m_small == pytest.approx(m_full, rel=1e-9)
    assert abs(rightmost_roots(a0, a1, m_full, 1)[0]["real"]) < 1e-7
    assert rightmost_roots(a0, a1, 0.97 * m_full, 1)[0]["real"] < 0
    assert rightmost_roots(a0, a1, 1.03 * m_full, 1)[0]["real"] > 0


def test_gershgorin_no_crossing_when_alpha_gamma2_ge_1():
    # THEORY.md 2.3: alpha gamma^2 >= 1 => no root ever crosses, for every graph
    rng = np.random.default_rng(np.random.SeedSequence(5))
    for seed in range(8):
        g = topo.random_connected(int(rng.integers(3, 8)), 0.5, seed)
        gamma = rng.uniform(0.3, 2.0)
        alpha = rng.uniform(1.0, 3.0) / gamma**2
        a0, a1 = error_system(g, alpha, gamma)
        assert exact_margin(a0, a1, points=1500, pencil=consensus_pencil(g.adjacency, alpha, gamma)) == math.inf


def simulate_constant_delay(a0, a1, tau, x0, t_end):
    """Independent method-of-steps integrator: one ``solve_ivp`` per delay interval, the history read
    from the previous interval's dense output; constant initial history ``x0``. Returns ``(t, x)``."""
    segs = []

    def hist(s):
        if s <= 0:
            return x0
        return segs[min(int(s / tau), len(segs) - 1)].sol(s)

    ts, xs = [], []
    t, x = 0.0, np.asarray(x0, float)
    while t < t_end:
        sol = solve_ivp(lambda s, y: a0 @ y + a1 @ hist(s - tau), (t, t + tau), x, method="DOP853",
                        rtol=1e-9, atol=1e-12, dense_output=True)
        segs.append(sol)
        grid = np.linspace(t, t + tau, 9)[:-1]
        ts.append(grid)
        xs.append(sol.sol(grid).T)
        t, x = t + tau, sol.y[:, -1]
    return np.concatenate(ts), np.vstack(xs)


def envelope_slope(t, x, t0):
    """Least-squares slope of log max|x| over windows of 10 s after ``t0`` (1/s)."""
    norm = np.linalg.norm(x, axis=1)
    edges = np.arange(t0, t[-1], 10.0)
    centres, peaks = [], []
    for lo, hi in itertools.pairwise(edges):
        sel = (t >= lo) & (t < hi)
        centres.append(t[sel][np.argmax(norm[sel])])
        peaks.append(np.log(norm[sel].max()))
    return np.polyfit(centres, peaks, 1)[0]


def test_simulation_decays_below_and_grows_above_margin():
    graph, alpha, gamma = topo.complete(3), 0.2, 0.3
    a0, a1 = error_system(graph, alpha, gamma)
    m = exact_margin(a0, a1)
    x0 = np.array([1.0, -0.5, 0.2, 0.0, 0.3, -0.1])
    for factor in (0.95, 1.05):
        tau = factor * m
        t, x = simulate_constant_delay(a0, a1, tau, x0, 260.0)
        slope = envelope_slope(t, x, 80.0)
        re = rightmost_roots(a0, a1, tau, 1)[0]["real"]
        assert np.sign(slope) == np.sign(re) == (1 if factor > 1 else -1)
        assert slope == pytest.approx(re, abs=0.003)


def _random_systems(count, size, seed):
    """Random (A, Ad) with A + Ad Hurwitz and a finite constant-delay margin in (0.05, 20) s."""
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    out = []
    while len(out) < count:
        a = rng.normal(size=(size, size)) - 1.5 * np.eye(size)
        ad = rng.normal(size=(size, size))
        if np.max(np.linalg.eigvals(a + ad).real) > -0.05:
            continue
        m = exact_margin(a, ad, points=600)
        if 0.05 < m < 20:
            out.append((a, ad, m))
    return out


SOUNDNESS_SYSTEMS = _random_systems(24, 2, 2024)


def test_random_systems_margin_two_methods():
    for a, ad, m in SOUNDNESS_SYSTEMS:
        assert rightmost_roots(a, ad, 0.98 * m, 1)[0]["real"] < 0
        assert rightmost_roots(a, ad, 1.02 * m, 1)[0]["real"] > 0


def test_soundness_no_criterion_certifies_beyond_margin():
    """Every criterion (time-varying, at rho = 0 and, for a third of the systems, 0.3; and the
    constant-delay versions) must be infeasible at 1.02 x the exact margin, where the system is unstable
    for that constant delay."""
    certified_below = 0
    for k, (a, ad, m) in enumerate(SOUNDNESS_SYSTEMS):
        for crit in lmi.CRITERIA:
            for rho in (0.0, 0.3) if k % 3 == 0 else (0.0,):
                assert not lmi.solve(crit, a, ad, 1.02 * m, rho).feasible, (crit, rho, m)
        for crit in ("jensen", "wirtinger"):
            assert not lmi.solve(crit, a, ad, 1.02 * m, 0.0, constant_delay=True).feasible, (crit, m)
        certified_below += lmi.solve("wirtinger", a, ad, 0.5 * m, 0.0, constant_delay=True).feasible
    assert certified_below >= len(SOUNDNESS_SYSTEMS) // 3  # the test is not vacuous


def test_soundness_max_delay_below_margin():
    for a, ad, m in SOUNDNESS_SYSTEMS[:3]:
        for crit, const in (("wirtinger", True), ("wirtinger", False), ("jensen", False), ("paper", False)):
            d_star = lmi.max_certified_delay(crit, a, ad, 0.0, constant_delay=const, rel_tol=2e-2).max_delay_s
            assert d_star is not None and d_star <= m, (crit, const, d_star, m)


@pytest.mark.parametrize("spec", ["ring:6", "complete:5", "random:8:0.5:3"])
def test_the_regular_graph_shortcut_gives_the_pencils_eigenvalues(spec):
    """On a regular graph K = k I and the pencil (K - mu I) v = z A v has z = (k - mu) / lambda for the
    eigenvalues lambda of A: the shortcut must give the generalised eigenvalues of the pencil itself (computed
    here with scipy), and a graph that is not regular takes the pencil (the random one here)."""
    import scipy.linalg

    from cosim.network.topology import parse_topology
    from cosim.stability.spectrum import consensus_pencil

    adj = np.asarray(parse_topology(spec).adjacency, dtype=float)
    alpha, gamma = 0.3, 0.4
    zs = consensus_pencil(adj, alpha, gamma)
    k = np.diag(adj.sum(axis=1) + alpha)
    for w in (0.05, 0.7, 3.0, 40.0):
        mu = w * w / (1.0 + 1j * gamma * w)
        al, be = scipy.linalg.eig(k - mu * np.eye(len(adj)), adj.astype(complex), right=False,
                                  homogeneous_eigvals=True)
        truth = al[np.abs(be) > 1e-9] / be[np.abs(be) > 1e-9]
        ours = zs(w)
        assert len(ours) == len(truth)
        np.testing.assert_allclose(np.sort_complex(ours), np.sort_complex(truth), rtol=1e-8, atol=1e-10)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_batched_scan_of_a_pencil_gives_its_generalised_eigenvalues(seed):
    """The scan solves L^-1 R v = nu v for all frequencies at once (z = 1 / nu); the refinements solve the
    generalised problem L v = z R v one frequency at a time with QZ (scipy). Both must give the same finite z,
    with a singular R (infinite eigenvalues to drop) and an L that depends on the frequency."""
    from cosim.stability.spectrum import Pencil

    rng = np.random.default_rng(seed)
    m = 5
    a0, own = rng.normal(size=(m, m)), rng.normal(size=(m, m))
    r = rng.normal(size=(m, m))
    r[:, 0] = r[:, 1]  # rank m - 1: one infinite eigenvalue
    pencil = Pencil(lambda ws: (1j * ws[:, None, None] * np.eye(m) - a0 - own * np.exp(-0.3j * ws)[:, None, None],
                                r.astype(complex)))
    ws = np.geomspace(1e-3, 1e2, 40)
    for w, batched in zip(ws, pencil.on_grid(ws), strict=True):
        scalar = pencil(w)
        assert len(batched) == len(scalar) == m - 1
        np.testing.assert_allclose(np.sort_complex(batched), np.sort_complex(scalar), rtol=1e-8, atol=1e-10)
