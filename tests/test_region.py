"""The certified region of attraction under saturation (cosim.stability.region), checked against independent
truth: a separate fixed-step simulation of the saturated delayed double integrators, numerical quadrature of
the functional, and the exact homogeneity of the problem in the box."""

import math

import numpy as np
import pytest

from cosim.network.topology import from_edges
from cosim.runner import region_events
from cosim.stability.loop import LoopDescription, ideal_loop
from cosim.stability.region import (
    FULL_SEARCH_SOLVES,
    _Problem,
    certify_region,
    describe_region,
    history_measure,
    saturated_axis,
    solve_region,
    symmetric_limit,
    verify_region,
)

D, RHO = 0.5, 0.3
X0 = np.array([4.0, -2.0, 0.5, 1.0])  # (qbar_1, qbar_2, pbar_1, pbar_2)


@pytest.fixture(scope="module")
def axis():
    return saturated_axis(ideal_loop(from_edges(2, [(0, 1)]), 1.0, 1.0, D, RHO))


@pytest.fixture(scope="module")
def unit(axis):
    res = solve_region(axis, 1.0, X0, "constant", split=0.5)  # the general inclusion (both samples)
    assert res.feasible
    return res


def simulate(axis, x0, u0, tau_of_t, t_end=40.0, dt=0.002):
    """Heun steps of q' = p, p' = clip(K0 x(t) + K1 x(t - tau(t)), -u0, u0) from a constant history x0
    (batch ``(b, m)``); the delayed state by linear interpolation of the stored steps. Written from the model,
    not from the certificate's matrices: K0, K1 are the law's gains. Returns the final states and whether the
    command ever saturated."""
    n = axis.n
    steps = round(t_end / dt)
    hist = np.empty((steps + 2, *x0.shape))
    hist[0] = x0
    saturated = np.zeros(x0.shape[0], dtype=bool)

    def delayed(t):
        s = (t - tau_of_t(t)) / dt
        if s <= 0:
            return x0
        k = math.floor(s + 1e-9)  # t is a multiple of dt up to rounding: never read the unwritten step k + 1
        w = s - k
        return hist[k] if w <= 1e-9 else (1 - w) * hist[k] + w * hist[min(k + 1, steps + 1)]

    def rhs(t, x, xd):
        v = x @ axis.k0.T + xd @ axis.k1.T
        nonlocal saturated
        saturated |= np.any(np.abs(v) > u0, axis=1)
        return np.concatenate([x[:, n:], np.clip(v, -u0, u0)], axis=1)

    x = x0.copy()
    for k in range(steps):
        t = k * dt
        f1 = rhs(t, x, delayed(t))
        xp = x + dt * f1
        hist[k + 1] = xp  # the predictor, so that a delay shorter than dt reads a value at t + dt
        f2 = rhs(t + dt, xp, delayed(t + dt))
        x = x + 0.5 * dt * (f1 + f2)
        hist[k + 1] = x
    return x, saturated


def test_simulator_matches_the_linear_solution(axis):
    """The test's simulator against the matrix exponential (no delay, no saturation)."""
    import scipy.linalg

    und = saturated_axis(ideal_loop(from_edges(2, [(0, 1)]), 1.0, 1.0, 0.0, 0.0))
    x, sat = simulate(und, X0[None, :], 1e9, lambda t: 0.0, t_end=3.0, dt=0.001)
    assert not sat.any()
    np.testing.assert_allclose(x[0], scipy.linalg.expm(3.0 * und.a) @ X0, atol=1e-5)


def test_verifier_accepts_and_rejects_perturbed(axis, unit):
    ok, worst = verify_region(axis, unit.values, 1.0)
    assert ok and worst > 0
    grown = {**unit.values, "P": 0.3 * unit.values["P"]}  # a larger ellipsoid leaves the sector region
    assert not verify_region(axis, grown, 1.0)[0]
    no_r = {**unit.values, "R": 0 * unit.values["R"], "X": 0 * unit.values["X"]}  # the delay term removed
    assert not verify_region(axis, no_r, 1.0)[0]
    assert not verify_region(axis, unit.values, 0.3)[0]  # the same ellipsoid does not fit a smaller box


def test_functional_closed_form_matches_quadrature(axis, unit):
    """V(phi) of the moving and constant histories, by quadrature of the functional's integrals."""
    v = unit.values
    s = np.linspace(-D, 0.0, 4001)
    for history, xs, xdot in (("constant", np.tile(X0, (s.size, 1)), np.zeros(4)),
                              ("moving", X0 + s[:, None] * (axis.kinematics @ X0), axis.kinematics @ X0)):
        integrand = np.einsum("si,ij,sj->s", xs, v["S"] + v["Q"], xs)
        value = X0 @ v["P"] @ X0 + np.trapezoid(integrand, s) + D * (D * D / 2) * xdot @ v["R"] @ xdot
        v_closed, peak = history_measure(axis, v, X0, history)
        assert v_closed == pytest.approx(value, rel=1e-6)
        assert peak == pytest.approx(max(xs[0] @ v["P"] @ xs[0], xs[-1] @ v["P"] @ xs[-1]), rel=1e-9)


@pytest.mark.parametrize("kind", ["constant", "sinusoidal"])
def test_states_inside_converge_under_saturation(axis, unit, kind):
    """Random constant histories on the certified boundary (V = 0.99) converge, at a constant delay d and at a
    sinusoidal delay in [0, d] with rate rho."""
    rng = np.random.default_rng(5)
    dirs = rng.normal(size=(24, 4))
    dirs[0] = X0
    v = unit.values
    scale = np.array([1 / math.sqrt(max(history_measure(axis, v, x, "constant"))) for x in dirs])
    x0 = 0.99 * scale[:, None] * dirs
    omega = 2 * RHO / D
    tau = (lambda t: D) if kind == "constant" else (lambda t: 0.5 * D * (1 + math.sin(omega * t)))
    x, sat = simulate(axis, x0, 1.0, tau)
    assert np.all(np.linalg.norm(x, axis=1) < 1e-3 * np.linalg.norm(x0, axis=1))
    assert sat.any()  # the runs do exercise the saturation
    if kind == "constant":  # the simulation can see a loss of attraction: far outside, some runs do not converge
        far, _ = simulate(axis, 30 * x0, 1.0, tau)
        assert np.any(np.linalg.norm(far, axis=1) > 1e-3 * np.linalg.norm(30 * x0, axis=1))


def test_fraction_scales_linearly_with_the_box(axis, unit):
    """Homogeneity: a box scaled by c scales the certified ellipsoid by c (so the fraction grows without bound
    with the limits, as the linear certificate covers everything), and a smaller box covers less. The solver
    works in units of the box, so this guards the units from the solve through the SI verification (which
    must accept every scaled certificate) to the covered fraction; the simulations are the physical check."""
    fractions = {}
    for c in (0.5, 3.0, 100.0):
        res = solve_region(axis, c, X0, "constant", split=0.5)
        assert res.feasible
        fractions[c] = res.fraction
        assert res.fraction / unit.fraction == pytest.approx(c, rel=2e-2)
    assert fractions[0.5] < unit.fraction < fractions[3.0] < fractions[100.0]


def test_scenario_block_and_warning(axis):
    loop = ideal_loop(from_edges(2, [(0, 1)]), 1.0, 1.0, D, RHO)
    errors = {"along": X0, "cross": 0.01 * X0}
    box = {"along": (-0.5, 2.0), "cross": (-3.0, 3.0)}
    out = certify_region(loop, box, errors, "moving")
    assert out["status"] == "certified"
    assert out["axes"]["along"]["limit_mps2"] == 0.5  # the symmetric inner box
    assert not out["axes"]["along"]["inside"] and out["axes"]["cross"]["inside"]
    assert out["covered_fraction"] == out["axes"]["along"]["covered_fraction"] < 1
    (event,) = region_events({"region": out})
    assert "outside the certified region of attraction" in event.message
    assert region_events({"region": {**out, "inside": True}}) == []
    held = LoopDescription(loop.topology, 1.0, 1.0, network_delay_s=D, delay_rate=RHO, hold_s=0.05)
    assert certify_region(held, box, errors)["status"] == "not_applicable"
    assert symmetric_limit(0.5, 2.0) is None


def test_search_finds_the_scan_optimum(axis):
    """The bracketed search of the sector multiplier against an exhaustive scan of log10(tau_s u0^2) over its
    range (every point a verified certificate of its own): the search covers as much as the scan's best point,
    with fewer solves; a search capped at one solve still gives a verified, smaller region."""
    for x0, history, split in ((X0, "moving", 1.0), (np.array([1.0, 3.0, -0.5, 0.2]), "constant", 0.5)):
        prob = _Problem(axis, x0, history, split)
        scan = []
        for lg in np.arange(-4.0, 4.01, 0.25):
            _val, vals = prob.solve(10.0 ** lg, 2.0)
            if vals and verify_region(axis, vals, 2.0)[0]:
                scan.append(1 / math.sqrt(max(history_measure(axis, vals, x0, history))))
        res = solve_region(axis, 2.0, x0, history, split)
        assert res.feasible and not res.truncated and res.solves < len(np.arange(-4.0, 4.01, 0.25))
        assert res.fraction >= 0.995 * max(scan)
        one = solve_region(axis, 2.0, x0, history, split, max_solves=1)
        assert one.solves == 1 and one.truncated and one.verified
        assert one.fraction <= res.fraction * (1 + 1e-9)


def test_budget_plans_the_search(axis):
    """The time budget plans the solves from the predicted cost: none fit -> skipped (with a warning that
    names the budget); a generous budget -> the full search, certified."""
    loop = ideal_loop(from_edges(2, [(0, 1)]), 1.0, 1.0, D, RHO)
    errors, box = {"along": X0, "cross": 0.01 * X0}, {"along": (-0.5, 2.0), "cross": (-3.0, 3.0)}
    out = certify_region(loop, box, errors, "moving", budget_s=1e-3)
    assert out["status"] == "skipped" and "axes" not in out
    assert out["search"]["solves_per_axis"] == 0 and "certificate.budget_s" in out["reason"]
    (event,) = region_events({"region": out})
    assert event.severity == "warning" and "budget" in event.message
    per_solve = out["search"]["predicted_solve_s"]
    tight = certify_region(loop, box, errors, "moving", budget_s=2.5 * 2 * per_solve)
    assert tight["search"]["solves_per_axis"] == 2
    assert all(a["solves"] <= 2 for a in tight["axes"].values())
    full = certify_region(loop, box, errors, "moving", budget_s=1e4)
    assert full["status"] == "certified" and full["search"]["solves_per_axis"] == FULL_SEARCH_SOLVES
    assert all(a["search_finished"] for a in full["axes"].values())
    assert full["covered_fraction"] >= (tight["covered_fraction"] or 0.0)
    assert "cut short" in describe_region(tight) and "cut short" not in describe_region(full)


def test_report_row():
    from cosim.report.html import certificate_view

    region = {"status": "certified", "inside": False, "v_initial": 44999.9, "covered_fraction": 0.0047}
    rows = {r[0]: r[1] for r in certificate_view({"loop": {}, "region": region})["other"].rows}
    assert rows["region of attraction under saturation"].startswith("initial state outside")
    assert "0.47 %" in rows["region of attraction under saturation"]


def test_bad_inputs(axis):
    from cosim.errors import InputError

    for kwargs in ({"u0": 0.0}, {"u0": 1.0, "split": 0.0}, {"u0": 1.0, "history": "frozen"},
                   {"u0": 1.0, "max_solves": 0}):
        with pytest.raises(InputError):
            solve_region(axis, x0=X0, **kwargs)
