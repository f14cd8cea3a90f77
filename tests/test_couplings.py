"""Couplings between the acceleration axes: the band-pass family, its fit from flights, the point masses."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.signal

from cosim.flight import lti_fit
from cosim.flight.excitation import AXES, FlightRecord, excitation_plan
from cosim.flight.identify import AxisResponse, fit_couplings
from cosim.pointmass import Coupling, _Lags
from cosim.stability.loop import AxisLag

DT = 1.0 / 120.0


def bandpass(gain: float, theta: float, w: float, zeta: float):
    return lti_fit.BANDPASS.realise(np.array([gain, theta, w, zeta]))


def test_the_bandpass_has_the_frequency_response_of_its_formula():
    """K w^2 s e^{-theta s} / (s^2 + 2 zeta w s + w^2), against scipy's transfer-function evaluation."""
    gain, theta, w, zeta = -0.17, 0.11, 5.9, 1.1
    a, b, c = bandpass(gain, theta, w, zeta)
    omega = np.array([0.2, 1.0, 3.0, 10.0])
    got = lti_fit.frequency_response(a, b, c, theta, omega)
    _, h = scipy.signal.freqs([gain * w * w, 0.0], [1.0, 2.0 * zeta * w, w * w], worN=omega)
    np.testing.assert_allclose(got, h * np.exp(-1j * omega * theta), rtol=1e-9)
    assert abs(lti_fit.frequency_response(a, b, c, theta, np.array([1e-6]))[0]) < 1e-5  # no static gain


def test_a_known_bandpass_is_recovered_from_a_noisy_record():
    plan = excitation_plan(DT)
    u = 0.3 * plan.signal[:-1]
    truth = (0.15, 0.03, 2.2, 0.95)
    a, b, c = bandpass(*truth)
    y = lti_fit.simulate(a, b, c, truth[1], u, DT) + 0.002 * np.random.default_rng(5).normal(size=u.size)
    mask = np.zeros(u.size, dtype=bool)
    mask[plan.fit] = True
    f = lti_fit.fit(lti_fit.BANDPASS, u, y, DT, mask)
    for name, value in zip(lti_fit.BANDPASS.params, truth, strict=True):
        assert f.params[name] == pytest.approx(value, rel=0.05, abs=0.005), name


def _linear(axis: str) -> AxisResponse:
    return AxisResponse(axis, "fopdt", 1.0, 0.05, 0.1, None, None, None, 1.0, 1.0)


def _flights(coupling: dict[tuple[str, str], tuple], noise: float = 0.001):
    """Synthetic identification flights: each axis excited, the others realising their own response to a
    weak command plus the given couplings from the excited axis, plus noise."""
    plan = excitation_plan(DT)
    rng = np.random.default_rng(11)
    axes = {axis: _linear(axis) for axis in AXES}
    flights = {}
    for i, source in enumerate(AXES):
        n = plan.signal.size - 1
        command = 0.01 * rng.normal(size=(n, 3))
        command[:, i] = 0.3 * plan.signal[:-1]
        realised = np.stack([axes[ax].predict(command[:, k], DT) for k, ax in enumerate(AXES)], axis=1)
        for (src, dst), params in coupling.items():
            if src == source:
                a, b, c = bandpass(*params)
                realised[:, AXES.index(dst)] += lti_fit.simulate(a, b, c, params[1], command[:, i], DT)
        realised += noise * rng.normal(size=realised.shape)
        flights[source] = FlightRecord(np.arange(n) * DT, command, realised, np.zeros(n, bool), np.zeros(n, bool))
    return flights, axes, plan


def test_fit_couplings_keeps_the_couplings_that_are_there_and_drops_the_rest():
    truth = {("along", "cross"): (-0.17, 0.11, 5.9, 1.1), ("vertical", "along"): (-0.1, 0.05, 2.0, 1.1)}
    flights, axes, plan = _flights(truth)
    fits = fit_couplings(flights, axes, plan, DT)
    assert {tuple(k.split("->")) for k, v in fits.items() if v["selected"]} == set(truth)
    cp = fits["along->cross"]
    assert cp["gain"] == pytest.approx(-0.17, rel=0.05) and cp["vaf_validation"] > 0.95
    assert fits["cross->along"]["share"] < 0.05


def test_a_point_mass_realises_the_coupling_of_an_along_track_command():
    """A command on one axis only: the other axis realises the coupling's response (lti_fit's exact step
    averages as the independent truth; the point masses sample the state at the steps)."""
    gain, theta, w, zeta = -0.17, 0.1, 5.9, 1.1
    a, b, c = bandpass(gain, theta, w, zeta)
    lag = AxisLag(a, np.ravel(b), np.ravel(c), theta)
    own = {axis: AxisLag(np.array([[-10.0]]), np.array([10.0]), np.array([1.0])) for axis in AXES}
    lags = _Lags(own, 2, DT, None, (Coupling("along", "cross", lag),))
    u = 0.5 * np.sin(3.0 * DT * np.arange(600))
    cross = []
    for uk in u:
        cross.append(lags.realised()[:, 1].copy())
        lags.step(np.array([[uk, 0.0, 0.0], [0.0, 0.0, 0.0]]), np.full(2, 20.0))
    cross = np.array(cross)
    expected = lti_fit.simulate(a, b, c, theta, u, DT)
    realised_mid = 0.5 * (cross[1:, 0] + cross[:-1, 0])  # the step averages of the sampled response
    assert np.max(np.abs(realised_mid - expected[:-1])) < 0.01 * np.max(np.abs(expected))
    assert np.all(cross[:, 1] == 0.0)  # the other agent had no command


@pytest.mark.jsbsim
def test_the_aerosonde_throttle_moves_it_across_track():
    """Identified through the real pipeline: the along-track command's coupling into the cross-track axis is kept
    and validates; the cross-track command's own couplings are too small to keep."""
    from cosim.flight.identify import identify

    r = identify("aerosonde", 20.0, 300.0)
    along_cross = r.couplings["along->cross"]
    assert along_cross["selected"] and along_cross["vaf_validation"] > 0.9 and along_cross["share"] > 0.1
    assert not r.couplings["cross->along"]["selected"]
    assert ("along", "cross") in r.coupling_lags()
