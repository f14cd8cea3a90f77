"""The surface authority (cosim.flight.authority): the limited response against independent solutions."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.integrate
import scipy.linalg
import scipy.signal

from cosim.errors import InputError
from cosim.flight.authority import (
    SurfaceAuthority,
    fit_authority,
    reversal_signal,
    simulate,
)
from cosim.flight.identify import AxisResponse

DT = 1.0 / 120.0
#: A cross-track-like second-order response (K, w, zeta): not the Aerosonde's fit, any companion form will do.
K, W, ZETA = 1.02, 8.9, 0.78


def sopdt(dead_time_s: float = 0.0) -> AxisResponse:
    return AxisResponse("cross", "sopdt", K, dead_time_s, None, W, ZETA, None, 1.0, 1.0)


def realisation():
    a, b, c = sopdt().state_space()
    return a, np.ravel(b), np.ravel(c)


def test_far_below_the_limit_the_response_is_the_identified_one():
    """Against scipy's own simulation of the linear system (a zero-order hold of the command)."""
    a, b, c = realisation()
    u = 2.0 * reversal_signal((0.5, 1.0, 1.0, 1.0, 1.0), DT)
    limited = simulate(a, b, c, 0.0, u, DT, SurfaceAuthority(5.0, 1e6))
    t = np.arange(u.size + 1) * DT
    _, y, _ = scipy.signal.dlsim(scipy.signal.cont2discrete((a, b[:, None], c[None, :], 0.0), DT, "zoh"),
                                 np.append(u, 0.0), t)
    reference = 0.5 * (y[:-1, 0] + y[1:, 0])
    assert np.max(np.abs(limited - reference)) < 1e-9


@pytest.mark.parametrize("damping", [0.0, 1e-9, 0.3, 8.0, 150.0])
def test_the_held_mode_is_the_matrix_exponential_of_the_held_system(damping):
    """The closed form (used because d differs per agent) against expm of x0' = x1, x1' = -d x1 + v."""
    a, b, _ = realisation()
    auth = SurfaceAuthority(damping, 50.0)
    step = auth.stepper(a, b, DT)
    rng = np.random.default_rng(3)
    x = rng.normal(size=(6, 2)) * [1.0, 10.0]
    v = rng.choice([-50.0, 50.0], size=6)
    held = np.array([[0.0, 1.0, 0.0], [0.0, -damping, 1.0], [0.0, 0.0, 0.0]])
    e = scipy.linalg.expm(held * DT)
    expected = x @ e[:2, :2].T + v[:, None] * e[:2, 2][None, :]
    got = step._held(x, np.full(6, damping), v)
    np.testing.assert_allclose(got, expected, rtol=1e-9, atol=1e-12)


def test_a_reversal_at_the_stop_accelerates_at_the_limit_and_settles_at_its_rate():
    """From rest under a command far beyond what the limit lets through, the rate of the realised acceleration
    follows (L / d)(1 - e^{-d t}) -- analytic -- and never passes L / d."""
    a, b, _ = realisation()
    d, lim = 6.0, 120.0
    step = SurfaceAuthority(d, lim).stepper(a, b, DT)
    x = np.zeros((1, 2))
    rates = []
    for _ in range(60):  # 0.5 s: v stays beyond the limit (w^2 K u is 8000 m/s^4)
        x = step(x, np.array([100.0]))
        rates.append(x[0, 1])
    t = DT * np.arange(1, 61)
    np.testing.assert_allclose(rates, lim / d * (1.0 - np.exp(-d * t)), rtol=1e-9)
    assert max(rates) < lim / d


def test_the_stepped_model_converges_to_the_switching_ode():
    """The mode is chosen at each step's start; integrated by scipy with the switch in continuous time
    (an independent solver), the two agree to 0.2 % of the signal on a full reversal at the stop (measured:
    0.01 %; the linear response misses by 37 %, a limit 17 % lower by 9 %)."""
    a, b, c = realisation()
    d, lim = 8.0, 180.0
    u = 6.0 * reversal_signal((0.5, 2.0, 2.0, 2.0, 1.0), DT)

    def rhs(t, x):
        uk = u[min(int(t / DT), u.size - 1)]
        v = a[1] @ x + d * x[1] + b[1] * uk
        return [x[1], -d * x[1] + np.clip(v, -lim, lim)]

    t = np.arange(u.size + 1) * DT
    ode = scipy.integrate.solve_ivp(rhs, (0.0, t[-1]), [0.0, 0.0], t_eval=t, max_step=DT / 8, rtol=1e-9, atol=1e-9)
    y_ode = c @ ode.y
    reference = 0.5 * (y_ode[:-1] + y_ode[1:])
    stepped = simulate(a, b, c, 0.0, u, DT, SurfaceAuthority(d, lim))
    assert np.sqrt(np.mean((stepped - reference) ** 2)) < 0.002 * np.sqrt(np.mean(reference ** 2))


def _records(auth, amplitudes, holds, noise, seed):
    a, b, c = realisation()
    rng = np.random.default_rng(seed)
    out = []
    for amp in amplitudes:
        u = amp * reversal_signal(holds, DT)
        out.append((u, simulate(a, b, c, 0.0, u, DT, auth) + noise * rng.normal(size=u.size)))
    return out


def test_the_fit_recovers_a_known_authority():
    truth = SurfaceAuthority(7.0, 160.0)
    fit_data = _records(truth, (2.0, 6.0), (0.5, 2.0, 2.0, 2.0, 2.0), 0.02, 1)
    (val,) = _records(truth, (4.0,), (0.5, 1.0, 1.0, 1.0, 1.0, 1.0, 2.0), 0.02, 2)
    fit = fit_authority(sopdt(), fit_data, val, DT, (2.0, 6.0), 4.0)
    assert fit.authority.damping_per_s[0] == pytest.approx(7.0, rel=0.05)
    assert fit.authority.limit[0] == pytest.approx(160.0, rel=0.05)
    assert fit.selected and fit.vaf_limited > fit.vaf_linear


def test_the_selection_refuses_an_authority_the_data_do_not_need():
    """A linear truth: whatever limit the fit finds, it explains no more of the validation reversals."""
    truth = SurfaceAuthority(5.0, 1e6)
    fit_data = _records(truth, (2.0, 6.0), (0.5, 2.0, 2.0, 2.0, 2.0), 0.05, 3)
    (val,) = _records(truth, (4.0,), (0.5, 1.0, 1.0, 1.0, 1.0, 1.0, 2.0), 0.05, 4)
    fit = fit_authority(sopdt(), fit_data, val, DT, (2.0, 6.0), 4.0)
    assert not fit.selected


def test_the_schedule_interpolates_and_holds_beyond_its_ends():
    auth = SurfaceAuthority((10.0, 20.0), (100.0, 300.0), (20.0, 30.0))
    d, lim = auth.at(np.array([15.0, 20.0, 25.0, 40.0]))
    np.testing.assert_allclose(d, [10.0, 10.0, 15.0, 20.0])
    np.testing.assert_allclose(lim, [100.0, 100.0, 200.0, 300.0])


@pytest.mark.parametrize("kwargs, field", [
    ({"damping_per_s": -1.0, "limit": 1.0}, "authority.damping_per_s"),
    ({"damping_per_s": 1.0, "limit": 0.0}, "authority.limit"),
    ({"damping_per_s": (1.0, 2.0), "limit": (1.0, 2.0), "speeds_mps": (20.0, 20.0)}, "authority.speeds_mps"),
    ({"damping_per_s": (1.0, 2.0), "limit": (1.0,), "speeds_mps": (20.0, 25.0)}, "authority"),
])
def test_bad_authorities_are_refused(kwargs, field):
    with pytest.raises(InputError) as err:
        SurfaceAuthority(**kwargs)
    assert err.value.field == field


def test_a_response_not_in_companion_form_is_refused():
    a = np.array([[-1.0, 0.5], [0.0, -2.0]])
    with pytest.raises(InputError, match="companion"):
        SurfaceAuthority(1.0, 1.0).stepper(a, np.array([1.0, 1.0]), DT)


@pytest.fixture(scope="module")
def aerosonde20():
    from cosim.flight.identify import identification

    return identification("aerosonde", 20.0, 300.0)


@pytest.mark.jsbsim
def test_the_aerosonde_cross_track_authority_explains_its_bank_reversals(aerosonde20):
    """Identified on reversals flown through the real pipeline: the limit is kept on the cross-track axis only
    (the one whose surfaces reach a stop within half the box), it explains the validation reversals the linear
    response misses -- recomputed here from the recorded reversals, not read from the fit -- and its rate limit
    is a bank rate a small UAV achieves (JSBSim's Aerosonde rolls at 100-200 deg/s in the formation flights'
    reversals)."""
    from cosim.flight.lti_fit import vaf

    response = aerosonde20.response
    cross = response.axes["cross"]
    a = cross.authority
    assert a is not None and a["selected"]
    rec = aerosonde20.reversals["cross"]
    lin = cross.state_space()
    explained = {name: vaf(rec.realised_mps2, simulate(*lin, cross.dead_time_s, rec.command_mps2, rec.dt_s, auth))
                 for name, auth in (("linear", None), ("limited", SurfaceAuthority(a["damping_per_s"], a["limit"])))}
    assert explained["limited"] == pytest.approx(a["vaf_limited"], abs=1e-9)
    assert 1.0 - explained["limited"] <= 0.25 * (1.0 - explained["linear"])
    bank_rate_deg_s = np.degrees(a["limit"] / a["damping_per_s"] / 9.81)
    assert 60.0 < bank_rate_deg_s < 300.0
    for axis in ("along", "vertical"):
        assert response.axes[axis].authority is None
    speeds = cross.surface_authority.speeds_mps
    assert speeds[0] < 20.0 < speeds[-1]


@pytest.mark.parametrize("order", [1, 2])
def test_the_fits_scalar_recursion_is_the_point_masses_step(order):
    """simulate()'s scalar recursion (the authority fit's) against the vectorised LimitedStep the point-mass model
    flies, step by step, on random commands that drive the limit often (first and second order)."""
    from cosim.flight.authority import LimitedStep

    rng = np.random.default_rng(order)
    if order == 1:
        a, b, c = np.array([[-8.0]]), np.array([8.0]), np.array([1.0])
    else:
        a, b, c = realisation()
    auth = SurfaceAuthority(4.0, 6.0)
    u = rng.uniform(-3.0, 3.0, size=(3, 600))
    ours = simulate(a, b, c, 0.05, u, DT, auth)
    step = LimitedStep(a, b, DT, auth)
    delay = round(0.05 / DT)
    x, y, held = np.zeros((3, a.shape[0])), [np.zeros(3)], 0
    for k in range(u.shape[1]):
        w = u[:, k - delay] if k >= delay else np.zeros(3)
        v = x @ a[-1] + auth.damping_per_s[0] * x[:, -1] + b[-1] * w
        held += int(np.sum(np.abs(v) > auth.limit[0]))
        x = step(x, w)
        y.append(x @ c)
    y = np.array(y).T
    assert held > 0.2 * u.size  # the limit is met often
    np.testing.assert_allclose(ours, 0.5 * (y[:, :-1] + y[:, 1:]), rtol=1e-12, atol=1e-12)
