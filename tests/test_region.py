"""The certified region of attraction under saturation (cosim.stability.saturation, cosim.stability.region),
checked against independent truth: separate fixed-step simulations of the saturated delayed loops written
from the law (double integrators with a delay; agents with a first-order lag, a dead time, the law's hold and
the lead compensation), numerical quadrature of the functional, the exact homogeneity of the problem in the
box, an exhaustive scan of the sector multiplier, and the linear Jensen certificate it must imply."""

import math

import numpy as np
import pytest

from cosim.network.topology import from_edges
from cosim.runner import region_events
from cosim.stability.jensen import solve_jensen
from cosim.stability.loop import AXES, AxisLag, LoopDescription, ideal_loop
from cosim.stability.region import (
    FULL_SEARCH_SOLVES,
    certify_region,
    describe_region,
    solve_region,
    symmetric_limit,
)
from cosim.stability.saturation import (
    RegionProblem,
    history_measure,
    pad_error,
    saturated_axes,
    verify_region,
)

D, RHO = 0.5, 0.3
X0 = np.array([4.0, -2.0, 0.5, 1.0])  # (qbar_1, qbar_2, pbar_1, pbar_2)
PAIR = from_edges(2, [(0, 1)])
#: the aircraft-like loop: first-order lag T with dead time, the law held at 20 Hz, the lead compensation
LAG_T, DEAD_S, HOLD_S, LEAD_S, D_LAG = 0.15, 0.03, 0.05, 0.1, 0.2


@pytest.fixture(scope="module")
def axis():
    return saturated_axes(ideal_loop(PAIR, 1.0, 1.0, D, RHO))[0]


@pytest.fixture(scope="module")
def unit(axis):
    res = solve_region(axis, 1.0, X0, "constant")
    assert res.feasible
    return res


def lag_loop(d=D_LAG):
    lags = {a: AxisLag.first_order(LAG_T, DEAD_S) for a in AXES}
    return LoopDescription(PAIR, 1.0, 1.0, network_delay_s=d, delay_rate=RHO, hold_s=HOLD_S, lags=lags,
                           lead_s=LEAD_S)


def simulate(adj, x0, u0, tau_of_t, alpha=1.0, gamma=1.0, lag_s=None, dead_s=0.0, hold_s=0.0, lead_s=0.0,
             t_end=40.0, dt=0.001):
    """Euler steps of the saturated formation loop, written from the law (cosim/coordinator.py), not from the
    certificate's matrices: q' = p, p' = a, with a = u (double integrators) or a' = (u(t - theta) - a) / T;
    u = clip(v held over hold_s, -u0, u0) and v_i = -(deg_i + alpha)(q_i + (gamma + tau_L) p_i + gamma tau_L a_i)
    + sum_j a_ij (q_j + gamma p_j)(t - tau(t)). A constant history x0 ``(b, 2n)`` (q, p; a = 0). Returns the final
    (q, p) and whether the command ever saturated."""
    n = adj.shape[0]
    k = adj.sum(axis=1) + alpha
    steps = round(t_end / dt)
    q, p = x0[:, :n].copy(), x0[:, n:].copy()
    a = np.zeros_like(q)
    hist = np.empty((steps + 1, x0.shape[0], 2 * n))
    hist[0] = x0
    lead = lead_s if lag_s is not None else 0.0

    def law(step):
        s = step - tau_of_t(step * dt) / dt
        if s <= 0:
            nb = x0
        else:
            j = math.floor(s + 1e-9)
            w = s - j
            nb = hist[j] if w <= 1e-9 else (1 - w) * hist[j] + w * hist[min(j + 1, step)]
        own = q + (gamma + lead) * p + gamma * lead * a
        return -k * own + (nb[:, :n] + gamma * nb[:, n:]) @ adj.T

    dead = round(dead_s / dt)
    every = max(1, round(hold_s / dt))
    held = law(0)
    commands = [np.clip(held, -u0, u0)] * (dead + 1)  # the history's commands (the law at x0) for t < theta
    saturated = np.abs(held).max(axis=1) > u0
    for step in range(steps):
        if step % every == 0:
            held = law(step)
            saturated |= np.abs(held).max(axis=1) > u0
        commands.append(np.clip(held, -u0, u0))
        u = commands.pop(0)
        acc = u if lag_s is None else a
        if lag_s is not None:
            a = a + dt * (u - a) / lag_s
        q, p = q + dt * p, p + dt * acc
        hist[step + 1, :, :n], hist[step + 1, :, n:] = q, p
    return np.concatenate([q, p], axis=1), saturated


def boundary_states(axis, values, history, count, seed):
    """Initial errors (q, p) at 0.99 of the certified boundary, in random directions (the first is X0)."""
    dirs = np.random.default_rng(seed).normal(size=(count, 4))
    dirs[0] = X0
    scale = np.array([1 / math.sqrt(max(history_measure(axis, values, pad_error(axis, x), history)))
                      for x in dirs])
    return 0.99 * scale[:, None] * dirs


def test_simulator_matches_the_linear_solution():
    """The test's simulator against the matrix exponential (no delay, no saturation)."""
    import scipy.linalg

    und = saturated_axes(ideal_loop(PAIR, 1.0, 1.0, 0.0, 0.0))[0]
    x, sat = simulate(PAIR.adjacency, X0[None, :], 1e9, lambda t: 0.0, t_end=3.0, dt=1e-5)
    assert not sat.any()
    np.testing.assert_allclose(x[0], scipy.linalg.expm(3.0 * und.system.a) @ X0, atol=1e-3)


def test_verifier_accepts_and_rejects_perturbed(axis, unit):
    ok, worst = verify_region(axis, unit.values, 1.0)
    assert ok and worst > 0
    grown = {**unit.values, "P": 0.3 * unit.values["P"]}  # a larger ellipsoid leaves the sector region
    assert not verify_region(axis, grown, 1.0)[0]
    no_r = {**unit.values, "R1_0": 0 * unit.values["R1_0"], "X_0": 0 * unit.values["X_0"]}  # the delay term
    assert not verify_region(axis, no_r, 1.0)[0]
    assert not verify_region(axis, unit.values, 0.3)[0]  # the same ellipsoid does not fit a smaller box


def test_functional_closed_form_matches_quadrature(axis, unit):
    """V(phi) of the moving and constant histories, by quadrature of the functional's integrals."""
    v, c = unit.values, axis.system.channels[0].c
    s = np.linspace(-D, 0.0, 4001)
    for history, xs, xdot in (("constant", np.tile(X0, (s.size, 1)), np.zeros(4)),
                              ("moving", X0 + s[:, None] * (axis.kinematics @ X0), axis.kinematics @ X0)):
        ys, ydot = xs @ c.T, c @ xdot
        integrand = np.einsum("si,ij,sj->s", ys, v["S1_0"] + v["Q_0"], ys)
        value = X0 @ v["P"] @ X0 + np.trapezoid(integrand, s) + D * (D * D / 2) * ydot @ v["R1_0"] @ ydot
        v_closed, peak = history_measure(axis, v, X0, history)
        assert v_closed == pytest.approx(value, rel=1e-6)
        assert peak == pytest.approx(max(xs[0] @ v["P"] @ xs[0], xs[-1] @ v["P"] @ xs[-1]), rel=1e-9)


def test_interval_channels_closed_form_matches_quadrature():
    """V(phi) of a moving history for the lagged, held loop, whose channels have delays in [h_min, h_max]
    with h_min > 0 (S0, R0 on [t - h_min, t]; S1, R1 on [t - h_max, t - h_min]): every term of the functional
    by quadrature over the history, from its definition."""
    lag_axis = saturated_axes(lag_loop())[0]
    x0 = pad_error(lag_axis, X0)
    res = solve_region(lag_axis, 1.0, x0, "moving")
    v = res.values
    value = x0 @ v["P"] @ x0
    for k, ch in enumerate(lag_axis.system.channels):
        e = ch.c @ (lag_axis.kinematics @ x0)  # y' along the straight-flight history

        def integral(mat, lo, hi, y0=ch.c @ x0, e=e):
            s = np.linspace(-hi, -lo, 4001)
            ys = y0[None, :] + s[:, None] * e[None, :]
            return np.trapezoid(np.einsum("si,ij,sj->s", ys, mat, ys), s)

        def double(mat, lo, hi, e=e):  # int_{-hi}^{-lo} int_s^0 y'' M y' dtheta ds
            s = np.linspace(-hi, -lo, 4001)
            return np.trapezoid(-s, s) * (e @ mat @ e)

        assert ch.h_min > 0 and not ch.constant
        value += integral(v[f"S0_{k}"], 0.0, ch.h_min) + ch.h_min * double(v[f"R0_{k}"], 0.0, ch.h_min)
        value += integral(v[f"S1_{k}"], ch.h_min, ch.h_max)
        value += (ch.h_max - ch.h_min) * double(v[f"R1_{k}"], ch.h_min, ch.h_max)
    assert history_measure(lag_axis, v, x0, "moving")[0] == pytest.approx(value, rel=1e-6)


@pytest.mark.parametrize("kind", ["constant", "sinusoidal"])
def test_states_inside_converge_under_saturation(axis, unit, kind):
    """Random constant histories on the certified boundary (V = 0.99) converge, at a constant delay d and at a
    sinusoidal delay in [0, d] with rate rho."""
    x0 = boundary_states(axis, unit.values, "constant", 24, 5)
    omega = 2 * RHO / D
    tau = (lambda t: D) if kind == "constant" else (lambda t: 0.5 * D * (1 + math.sin(omega * t)))
    x, sat = simulate(PAIR.adjacency, x0, 1.0, tau)
    assert np.all(np.linalg.norm(x, axis=1) < 1e-3 * np.linalg.norm(x0, axis=1))
    assert sat.any()  # the runs do exercise the saturation
    if kind == "constant":  # the simulation can see a loss of attraction: far outside, some runs do not converge
        far, _ = simulate(PAIR.adjacency, 30 * x0, 1.0, tau)
        assert np.any(np.linalg.norm(far, axis=1) > 1e-3 * np.linalg.norm(30 * x0, axis=1))


@pytest.mark.parametrize("kind", ["constant", "sawtooth"])
def test_aircraft_loop_states_inside_converge(kind):
    """The loop with a first-order lag, a dead time, the law held at 20 Hz and the lead: constant histories on
    its certified boundary converge in the simulation written from the law, at a constant delay and at a
    sawtooth one in [0, d] (packet-like: no rate bound); the region is smaller than the double integrators'."""
    lag_axis = saturated_axes(lag_loop())[0]
    res = solve_region(lag_axis, 1.0, pad_error(lag_axis, X0), "constant")
    assert res.feasible and lag_axis.sector >= 0  # the held law has no undelayed term
    x0 = boundary_states(lag_axis, res.values, "constant", 16, 7)
    tau = (lambda t: D_LAG) if kind == "constant" else (lambda t: D_LAG * ((t / 0.37) % 1.0))
    common = dict(lag_s=LAG_T, dead_s=DEAD_S, hold_s=HOLD_S, lead_s=LEAD_S)
    x, sat = simulate(PAIR.adjacency, x0, 1.0, tau, **common)
    assert np.all(np.linalg.norm(x, axis=1) < 1e-3 * np.linalg.norm(x0, axis=1))
    assert sat.any()
    ideal = saturated_axes(ideal_loop(PAIR, 1.0, 1.0, D_LAG, RHO))[0]
    assert res.fraction < solve_region(ideal, 1.0, X0, "constant").fraction


def test_region_implies_the_linear_certificate():
    """The region LMI holds Phi of the linear Jensen certificate as a block (psi = 0): no region where the
    linear loop has no Jensen certificate. At a delay beyond the lagged loop's Jensen d*, neither exists."""
    for d, expect in ((D_LAG, True), (1.5, False)):
        lag_axis = saturated_axes(lag_loop(d))[0]
        linear = solve_jensen(lag_axis.system).feasible
        region = solve_region(lag_axis, 1.0, pad_error(lag_axis, X0), "constant").feasible
        assert (linear, region) == (expect, expect)


def test_fraction_scales_linearly_with_the_box(axis, unit):
    """Homogeneity: a box scaled by c scales the certified ellipsoid by c (so the fraction grows without bound
    with the limits, as the linear certificate covers everything), and a smaller box covers less. The solver
    works in units of the box, so this guards the units from the solve through the SI verification (which
    must accept every scaled certificate) to the covered fraction; the simulations are the physical check."""
    fractions = {}
    for c in (0.5, 3.0, 100.0):
        res = solve_region(axis, c, X0, "constant")
        assert res.feasible
        fractions[c] = res.fraction
        assert res.fraction / unit.fraction == pytest.approx(c, rel=2e-2)
    assert fractions[0.5] < unit.fraction < fractions[3.0] < fractions[100.0]


def test_scenario_block_and_warning():
    loop = ideal_loop(PAIR, 1.0, 1.0, D, RHO)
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
    literal = LoopDescription(loop.topology, 1.0, 1.0, law="literal", network_delay_s=D, delay_rate=RHO)
    assert certify_region(literal, box, errors)["status"] == "not_applicable"
    lagged = certify_region(lag_loop(), box, errors, "moving")  # three axes of their own, lags and all
    assert lagged["status"] == "certified" and "aircraft response" in lagged["loop"]
    assert all(a["sector_term"].startswith("own state") for a in lagged["search"]["lmi"])
    assert symmetric_limit(0.5, 2.0) is None


def test_search_finds_the_scan_optimum(axis):
    """The bracketed search of the sector multiplier against an exhaustive scan of log10(tau_s u0^2) over its
    range (every point a verified certificate of its own): the search covers as much as the scan's best point,
    with fewer solves; a search capped at one solve still gives a verified, smaller region."""
    for x0, history in ((X0, "moving"), (np.array([1.0, 3.0, -0.5, 0.2]), "constant")):
        prob = RegionProblem(axis, x0, history)
        scan = []
        for lg in np.arange(-4.0, 4.01, 0.25):
            _val, vals = prob.solve(10.0 ** lg, 2.0)
            if vals and verify_region(axis, vals, 2.0)[0]:
                scan.append(1 / math.sqrt(max(history_measure(axis, vals, x0, history))))
        res = solve_region(axis, 2.0, x0, history)
        assert res.feasible and not res.truncated and res.solves < len(np.arange(-4.0, 4.01, 0.25))
        assert res.fraction >= 0.995 * max(scan)
        one = solve_region(axis, 2.0, x0, history, max_solves=1)
        assert one.solves == 1 and one.truncated and one.verified
        assert one.fraction <= res.fraction * (1 + 1e-9)


def test_budget_plans_the_search():
    """The time budget plans the solves from the predicted cost: none fit -> skipped (with a warning that
    names the budget); a generous budget -> the full search, certified."""
    loop = ideal_loop(PAIR, 1.0, 1.0, D, RHO)
    errors, box = {"along": X0, "cross": 0.01 * X0}, {"along": (-0.5, 2.0), "cross": (-3.0, 3.0)}
    out = certify_region(loop, box, errors, "moving", budget_s=1e-3)
    assert out["status"] == "skipped" and "axes" not in out
    assert out["search"]["solves_per_axis"] == 0 and "certificate.budget_s" in out["reason"]
    (event,) = region_events({"region": out})
    assert event.severity == "warning" and "budget" in event.message
    per_round = sum(out["search"]["predicted_solve_s"])
    tight = certify_region(loop, box, errors, "moving", budget_s=2.5 * per_round)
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

    for kwargs in ({"u0": 0.0}, {"u0": 1.0, "history": "frozen"}, {"u0": 1.0, "max_solves": 0}):
        with pytest.raises(InputError):
            solve_region(axis, x0=X0, **kwargs)
