"""Identification of the aircraft's response to acceleration commands (cosim.flight.identify, lti_fit).

Synthetic tests check the simulation and the fit against an independent integration (scipy's lsim on a
grid 100 times finer, the velocity integrated by the trapezoid rule) and against known parameters. The
JSBSim tests identify the Aerosonde once per session (about 10-20 s) and check the result against the
README's and the issue's measurements, the scenario's limits and physical bounds.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
import scipy.signal
from scipy.integrate import cumulative_trapezoid

from cosim.control.formation import QuadraticReference
from cosim.control.guidance import flight_angles, path_axes
from cosim.coordinator import PROJECT_ROOT
from cosim.errors import InputError
from cosim.flight import excitation as exc_mod
from cosim.flight import identify as ident_mod
from cosim.flight import lti_fit
from cosim.flight.excitation import (
    AXES,
    Condition,
    ExcitationLaw,
    excitation_plan,
    multisine,
    multisine_harmonics,
    pulses,
    sine_burst,
)
from cosim.flight.identify import (
    AircraftResponse,
    AxisResponse,
    Envelope,
    cache_key,
    identification,
    identify,
    select_model,
)

DT = 1.0 / 120.0
FINE = 100  # lsim sub-steps per FDM step


def reference_response(kind: str, params: list[float], u: np.ndarray, fine: int = FINE) -> np.ndarray:
    """Step averages of the model's response to the held input ``u``, by an independent route: lsim on a
    grid ``fine`` times finer (the dead time a whole number of fine steps), the output integrated with
    the trapezoid rule and differenced per FDM step."""
    a, b, c = lti_fit.MODELS[kind].realise(np.array(params))
    t = np.arange(u.size * fine + 1) * (DT / fine)
    shift = round(params[1] / (DT / fine))
    assert shift == pytest.approx(params[1] / (DT / fine), abs=1e-9)
    k = (np.arange(t.size) - shift) // fine
    held = np.where(k >= 0, u[np.clip(k, 0, u.size - 1)], 0.0)
    _, y, _ = scipy.signal.lsim(scipy.signal.StateSpace(a, b, c, 0.0), held, t, interp=False)
    v = cumulative_trapezoid(y, t, initial=0.0)[::fine]
    return np.diff(v) / DT


# ----------------------------------------------------------------------------------------------
# simulation and fit (no JSBSim)
# ----------------------------------------------------------------------------------------------
CASES = [("fopdt", [1.1, 0.1375, 0.09]), ("sopdt", [0.9, 0.0625, 7.0, 0.45]),
         ("sopdt_zero", [0.87, 0.0075, 2.2, 1.08, 1.14])]


@pytest.mark.parametrize("kind, params", CASES)
def test_simulate_matches_a_fine_independent_integration(kind, params):
    rng = np.random.default_rng(1)
    u = np.repeat(rng.normal(size=60), 10)  # steps every 10 FDM steps
    a, b, c = lti_fit.MODELS[kind].realise(np.array(params))
    y = lti_fit.simulate(a, b, c, params[1], u, DT)
    ref = reference_response(kind, params, u)
    # the trapezoid rule on the fine grid is accurate to ~1e-7 of the signal
    assert np.max(np.abs(y - ref)) < 1e-5 * np.max(np.abs(ref))


def test_modal_and_matrix_exponential_paths_agree_and_handle_repeated_poles():
    rng = np.random.default_rng(2)
    u = rng.normal(size=500)
    # zeta = 1 exactly: a defective A (repeated pole), simulated through the matrix exponential
    a, b, c = lti_fit.SOPDT.realise(np.array([1.0, 0.05, 8.0, 1.0]))
    assert np.linalg.cond(np.linalg.eig(a)[1]) > lti_fit.MODAL_COND_MAX
    y_defective = lti_fit.simulate(a, b, c, 0.05, u, DT)
    a2, b2, c2 = lti_fit.SOPDT.realise(np.array([1.0, 0.05, 8.0, 1.0 + 1e-6]))
    y_near = lti_fit.simulate(a2, b2, c2, 0.05, u, DT)  # modal path
    assert np.max(np.abs(y_defective - y_near)) < 1e-5
    num, den, d = lti_fit.step_average_filter(a2, b2, c2, 0.05, DT)  # the matrix-exponential filter
    w = np.zeros(u.size + 1)
    w[d:] = u[: u.size + 1 - d]
    assert np.max(np.abs(scipy.signal.lfilter(num, den, w)[1:] - y_near)) < 1e-9


@pytest.mark.parametrize("kind, params", CASES)
def test_fit_recovers_known_parameters_from_noisy_data(kind, params):
    """The identification's own excitation drives a known model (independent simulation), with white
    noise of 3 % of the response's rms; the fit must recover every parameter."""
    plan = excitation_plan(DT)
    u = 0.5 * plan.signal[:-1]
    clean = reference_response(kind, params, u, fine=20)  # trapezoid error ~1e-5 of the signal << noise
    noise = np.random.default_rng(3).normal(scale=0.03 * np.std(clean), size=u.size)
    mask = np.zeros(u.size, dtype=bool)
    mask[plan.fit] = True
    f = lti_fit.fit(kind, u, clean + noise, DT, mask)
    got = [f.params[name] for name in lti_fit.MODELS[kind].params]
    # 3 % noise over ~4000 samples: the gain to 1 %, the dead time to 3 ms (a third of a step), the
    # dynamic parameters to 5 % of their value (or 5 ms / 0.05 for small ones)
    assert got[0] == pytest.approx(params[0], rel=0.01)
    assert got[1] == pytest.approx(params[1], abs=0.003)
    for g, p in zip(got[2:], params[2:], strict=True):
        assert g == pytest.approx(p, rel=0.05, abs=0.005)
    # the VAF of the fit is that of the truth: 1 - var(noise) / var(signal), ~ 1 - 0.03^2
    assert f.vaf_fit == pytest.approx(1.0 - np.var(noise[mask]) / np.var((clean + noise)[mask]), abs=2e-4)


def test_vaf_and_selection_rule():
    rng = np.random.default_rng(4)
    y = rng.normal(size=1000)
    assert lti_fit.vaf(y, y) == 1.0
    assert lti_fit.vaf(y, np.zeros_like(y)) == pytest.approx(0.0)
    assert lti_fit.vaf(y, 0.5 * y) == pytest.approx(0.75)
    with pytest.raises(InputError):
        lti_fit.vaf(np.ones(10), np.zeros(10))
    # the simpler model unless the next one removes a quarter of the residual, and never a fit at a bound
    assert select_model({"fopdt": 0.95, "sopdt": 0.955, "sopdt_zero": 0.956}) == "fopdt"
    assert select_model({"fopdt": 0.92, "sopdt": 0.96, "sopdt_zero": 0.962}) == "sopdt"
    assert select_model({"fopdt": 0.98, "sopdt": 0.983, "sopdt_zero": 0.9995}) == "sopdt_zero"
    # near VAF 1 the gain is relative: 0.006 -> 0.0025 of residual is a better model, not noise
    assert select_model({"fopdt": 0.994, "sopdt": 0.994, "sopdt_zero": 0.9975}) == "sopdt_zero"
    assert select_model({"fopdt": 0.994, "sopdt": 0.994, "sopdt_zero": 0.9975},
                        {"sopdt": True, "sopdt_zero": True}) == "fopdt"
    assert select_model({"fopdt": 0.92, "sopdt": 0.96, "sopdt_zero": 0.99}, {"sopdt": True}) == "sopdt_zero"


def test_a_fit_at_the_damping_cap_is_kept_and_other_bounds_are_flagged():
    """A first-order lag-lead with dead time, K e^{-theta s} (1 + T_z s) / ((1 + T_1 s)(1 + T_2 s)) with a fast
    pole T_2 = 2 ms (the poles 470 times apart: zeta 11 > the cap 5), is what the Aerosonde's vertical axis
    looks like. The sopdt_zero fit reaches the damping cap, moves the fast pole and the dead time, and keeps the
    response in the band the formation loop lives in; that is not flagged as a bound. A gain beyond its bound
    still is."""
    k, theta, t1, t2, tz = 1.03, 0.125, 0.94, 0.002, 0.77
    w, zeta = 1.0 / math.sqrt(t1 * t2), (t1 + t2) / (2.0 * math.sqrt(t1 * t2))
    truth = [k, theta, w, zeta, tz]
    plan = excitation_plan(DT)
    u = 0.5 * plan.signal[:-1]
    y = reference_response("sopdt_zero", truth, u, fine=20)
    mask = np.zeros(u.size, dtype=bool)
    mask[plan.fit] = True
    f = lti_fit.fit("sopdt_zero", u, y, DT, mask)
    assert f.params["damping"] == pytest.approx(lti_fit.SOPDT_ZERO.upper[3])
    assert not f.at_bound
    omega = np.array([0.5, 1.0, 1.5, 2.0, 3.0])

    def response(kind: str, params: dict[str, float]) -> np.ndarray:
        a, b, c = lti_fit.MODELS[kind].realise(np.array([params[n] for n in lti_fit.MODELS[kind].params]))
        return lti_fit.frequency_response(a, b, c, params["dead_time_s"], omega)

    exact = response("sopdt_zero", dict(zip(lti_fit.SOPDT_ZERO.params, truth, strict=True)))
    got = response("sopdt_zero", f.params)
    np.testing.assert_allclose(np.abs(got), np.abs(exact), rtol=0.005)
    np.testing.assert_allclose(np.angle(got / exact), 0.0, atol=np.radians(0.3))
    # the first-order lag cannot carry the slow pole-zero pair: it misses the phase by degrees in the band
    fo = lti_fit.fit("fopdt", u, y, DT, mask)
    assert np.max(np.abs(np.angle(response("fopdt", fo.params) / exact))) > np.radians(2.0)
    # a bound that is not a cap: a gain of 6 fitted within gains up to 5
    too_large = lti_fit.fit("fopdt", u, 6.0 * y, DT, mask)
    assert too_large.params["gain"] == pytest.approx(lti_fit.FOPDT.upper[0]) and too_large.at_bound


@pytest.mark.parametrize("kind, params", CASES)
def test_state_space_realises_the_transfer_function(kind, params):
    names = lti_fit.MODELS[kind].params
    p = dict(zip(names, params, strict=True))
    ax = AxisResponse("cross", kind, p["gain"], p["dead_time_s"], p.get("time_constant_s"),
                      p.get("natural_frequency_rad_s"), p.get("damping"), p.get("zero_time_s"), 0.9, 0.9)
    s = 1j * np.array([0.1, 1.0, 3.0, 10.0])
    if kind == "fopdt":
        h = p["gain"] / (1 + s * p["time_constant_s"])
    else:
        w, z = p["natural_frequency_rad_s"], p["damping"]
        h = p["gain"] * w * w * (1 + s * p.get("zero_time_s", 0.0)) / (s * s + 2 * z * w * s + w * w)
    h = h * np.exp(-s * p["dead_time_s"])
    np.testing.assert_allclose(ax.frequency_response(s.imag), h, rtol=1e-12)
    a, b, c = ax.state_space()
    assert (c @ np.linalg.solve(-a, b))[0, 0] == pytest.approx(p["gain"], rel=1e-12)  # static gain


# ----------------------------------------------------------------------------------------------
# excitation signals and the stand-in law (no JSBSim)
# ----------------------------------------------------------------------------------------------
def _velocity_and_displacement(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = np.cumsum(a) * DT
    return v, np.cumsum(v) * DT


def test_signals_return_velocity_and_displacement_to_zero():
    ms, pl = multisine(DT), pulses(DT)
    for sig in (ms, pl):
        assert np.abs(sig).max() == pytest.approx(1.0, abs=1e-9)
        assert abs(sig[0]) < 0.02 and abs(sig[-1]) < 0.02  # no jump at either end
    v, x = _velocity_and_displacement(pl)
    assert abs(v[-1]) < 1e-9 and abs(x[-1]) < 1e-9
    v, x = _velocity_and_displacement(ms)
    # per m/s^2 of amplitude; the same multisine started at tau = 0 leaves 11.4 m
    assert abs(v[-1]) < 1e-3 and abs(x[-1]) < 2.0
    a, full = sine_burst(1.0, DT)
    v, _ = _velocity_and_displacement(a)
    assert np.abs(a[full]).max() == pytest.approx(1.0, abs=1e-3)
    assert abs(v[full].mean()) < 0.1  # a sine started at rest would oscillate about A / w = 1 m/s


def test_multisine_covers_the_band_with_its_harmonics():
    sig = multisine(DT)
    spectrum = np.abs(np.fft.rfft(sig))
    omega = 2 * np.pi * np.fft.rfftfreq(sig.size, DT)
    lines = exc_mod.BASE_RAD_S * multisine_harmonics()
    assert lines.min() == pytest.approx(0.2) and lines.max() == pytest.approx(6.0)
    on = np.isin(np.round(omega / exc_mod.BASE_RAD_S), multisine_harmonics()) & (omega < 6.1)
    # every harmonic carries comparable power; the rest of the band below 6 rad/s is (taper) leakage
    assert spectrum[on].min() > 0.4 * spectrum[on].max()
    assert spectrum[~on & (omega < 6.1)].max() < 0.2 * spectrum[on].max()


def test_excitation_law_puts_the_command_on_one_path_axis():
    ref = QuadraticReference([0.0, 0.0, -300.0], [20.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    rng = np.random.default_rng(5)
    q = rng.normal(size=(2, 3)) * 10 + np.array([0.0, 0.0, -300.0])
    p = rng.normal(size=(2, 3)) + np.array([20.0, 1.0, 0.5])
    q0, p0, _ = ref(0.0)
    for j, axis in enumerate(AXES):
        u = ExcitationLaw(axis, np.array([0.7]), DT, ref).control(0.0, q, p, None, None, None)
        _, chi, gamma = flight_angles(p)
        for k, e in enumerate(path_axes(chi, gamma)):
            comp = np.einsum("ij,ij->i", u, e)
            want = 0.7 if k == j else (-0.04 * np.einsum("ij,ij->i", q - q0, e)
                                       - 0.4 * np.einsum("ij,ij->i", p - p0, e))
            np.testing.assert_allclose(comp, want, atol=1e-12)


# ----------------------------------------------------------------------------------------------
# data model and cache (no JSBSim: a synthetic response)
# ----------------------------------------------------------------------------------------------
def synthetic_response(speed=20.0) -> AircraftResponse:
    axes = {}
    for name in AXES:
        alt = {"fopdt": {"params": {"gain": 1.0, "dead_time_s": 0.1, "time_constant_s": 0.08},
                         "vaf_fit": 0.99, "vaf_validation": 0.98, "at_bound": False}}
        axes[name] = AxisResponse(name, "fopdt", 1.0, 0.1, 0.08, None, None, None, 0.99, 0.98, alt)
    env = Envelope((-0.76, 3.5), 6.87, (-6.86, 3.75), 17.8, 32.3, {"along": None, "cross": 4.2, "vertical": None},
                   {"along": 0.38, "cross": 3.43, "vertical": 1.88}, (0.5, 32.0),
                   {name: (-1.0, 1.0) for name in AXES})
    return AircraftResponse("aerosonde", speed, 300.0, 120.0, axes, env, {"version": 1})


def test_response_round_trips_through_json():
    r = synthetic_response()
    back = AircraftResponse.from_dict(json.loads(json.dumps(r.to_dict())))
    assert back == r
    assert isinstance(back.envelope.along_mps2, tuple)
    with pytest.raises(KeyError):
        AircraftResponse.from_dict({k: v for k, v in r.to_dict().items() if k != "envelope"})


@pytest.fixture
def fake_flights(monkeypatch, tmp_path):
    """run_identification replaced by a counter returning a synthetic identification; a temporary cache."""
    monkeypatch.setenv("COSIM_CACHE_DIR", str(tmp_path / "cache"))
    calls = []

    def fake(aircraft, speed_mps=20.0, altitude_m=300.0, **kwargs):
        calls.append((aircraft, speed_mps, kwargs.get("flight")))
        t = np.arange(10) * DT
        rec = ident_mod.AxisRecord("x", DT, t, np.sin(t), np.cos(t), (0.0, 0.04), (0.05, 0.075))
        return ident_mod.Identification(synthetic_response(speed_mps), {a: rec for a in AXES})

    monkeypatch.setattr(ident_mod, "run_identification", fake)
    return calls


def test_cache_returns_the_same_response_and_is_keyed_by_its_inputs(fake_flights, tmp_path):
    first = identify("aerosonde", 20.0, 300.0)
    again = identify("aerosonde", 20.0, 300.0)
    assert again == first and len(fake_flights) == 1
    full = identification("aerosonde", 20.0, 300.0)  # records come from the cache too
    assert len(fake_flights) == 1
    np.testing.assert_array_equal(full.records["cross"].command_mps2, np.sin(np.arange(10) * DT))
    identify("aerosonde", 25.0, 300.0)
    identify("aerosonde", 20.0, 300.0, flight={"max_bank_deg": 30.0})
    assert len(fake_flights) == 3
    identify("aerosonde", 20.0, 300.0, cache=False)
    assert len(fake_flights) == 4
    # corrupt and stale files are ignored and rewritten
    files = sorted((tmp_path / "cache" / "identify").glob("aerosonde_20mps_300m_*.json"))
    assert len(files) == 2
    for path in files:
        path.write_text("{not json")
    assert identify("aerosonde", 20.0, 300.0) == first and len(fake_flights) == 5
    path, _ = ident_mod._cache_paths("aerosonde", 20.0, 300.0, cache_key("aerosonde", 20.0, 300.0))
    data = json.loads(path.read_text())  # rewritten
    data["key"] = "0" * 64
    path.write_text(json.dumps(data))
    identify("aerosonde", 20.0, 300.0)
    assert len(fake_flights) == 6


def test_callers_that_ask_for_one_condition_at_once_fly_it_once(fake_flights, monkeypatch):
    """A sweep's workers (or the suite's) that need the same identification at the same time: one flies, the
    others wait on the cache's lock and read its result."""
    import threading
    import time

    fake = ident_mod.run_identification

    def slow(*args, **kwargs):
        time.sleep(0.3)  # long enough for every caller to find the cache empty
        return fake(*args, **kwargs)

    monkeypatch.setattr(ident_mod, "run_identification", slow)
    results = []
    callers = [threading.Thread(target=lambda: results.append(identify("aerosonde", 20.0, 300.0))) for _ in range(3)]
    for c in callers:
        c.start()
    for c in callers:
        c.join()
    assert len(fake_flights) == 1 and len(results) == 3 and results[0] == results[1] == results[2]


def test_cache_key_changes_with_every_input(tmp_path):
    root = tmp_path / "root"
    shutil.copytree(PROJECT_ROOT / "aircraft" / "aerosonde", root / "aircraft" / "aerosonde")
    base = cache_key("aerosonde", 20.0, 300.0, 120.0, None, root)
    assert cache_key("aerosonde", 20.0, 300.0, 120.0, None, root) == base
    # a default section given explicitly is the same condition, and so is another altitude floor (it only
    # decides whether the identification may fly)
    assert cache_key("aerosonde", 20.0, 300.0, 120.0, {"max_bank_deg": 35.0}, root) == base
    assert cache_key("aerosonde", 20.0, 300.0, 120.0, {"min_altitude_m": 100.0}, root) == base
    changed = [cache_key("aerosonde", 20.5, 300.0, 120.0, None, root),
               cache_key("aerosonde", 20.0, 310.0, 120.0, None, root),
               cache_key("aerosonde", 20.0, 300.0, 240.0, None, root),
               cache_key("aerosonde", 20.0, 300.0, 120.0, {"max_load_factor": 2.5}, root),
               cache_key("aerosonde", 20.0, 300.0, 120.0, {"min_speed_mps": 18.0}, root)]
    prop = root / "aircraft" / "aerosonde" / "Engines" / "aerosonde_prop.xml"
    prop.write_text(prop.read_text() + "\n<!-- edited -->\n")
    changed.append(cache_key("aerosonde", 20.0, 300.0, 120.0, None, root))
    assert len(set(changed) | {base}) == len(changed) + 1


def test_bad_inputs_are_input_errors():
    with pytest.raises(InputError, match="aircraft"):
        ident_mod.run_identification("concorde")
    with pytest.raises(InputError, match="speed_mps"):
        ident_mod.run_identification("aerosonde", float("nan"))
    with pytest.raises(InputError, match="altitude_m"):
        ident_mod.run_identification("aerosonde", 20.0, 60.0)
    with pytest.raises(InputError, match="flight"):
        ident_mod.run_identification("aerosonde", 20.0, 300.0, flight={"max_bank_dge": 30})


@pytest.mark.jsbsim
def test_speed_below_stall_is_an_input_error():
    with pytest.raises(InputError, match=r"speed_mps.*stall"):
        ident_mod.run_identification("aerosonde", 14.0, 300.0)


# ----------------------------------------------------------------------------------------------
# the CLI
# ----------------------------------------------------------------------------------------------
def test_cli_json_and_out(fake_flights, tmp_path, capsys):
    from cosim.cli import main

    assert main(["identify", "aerosonde", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert set(data) >= {"aircraft", "speed_mps", "altitude_m", "fdm_rate_hz", "axes", "envelope"}
    assert set(data["axes"]) == set(AXES)
    assert {"kind", "gain", "dead_time_s", "vaf_fit", "vaf_validation"} <= set(data["axes"]["cross"])
    assert {"along_mps2", "cross_mps2", "vertical_mps2", "min_speed_mps", "max_speed_mps",
            "bandwidth_rad_s"} <= set(data["envelope"])
    out = tmp_path / "out"
    assert main(["identify", "aerosonde", "--speed", "22", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "cross" in text and "VAF" in text and "top speed" in text
    assert json.loads((out / "identification.json").read_text())["speed_mps"] == 22.0
    assert (out / "identification.png").stat().st_size > 10_000


@pytest.mark.jsbsim
@pytest.mark.parametrize("args, option", [(["concorde"], "AIRCRAFT"), (["aerosonde", "--speed", "14"], "--speed"),
                                          (["aerosonde", "--altitude", "15000", "--speed", "45"], "--altitude")])
def test_cli_bad_aircraft_speed_or_altitude_exit_2_naming_the_option(args, option, monkeypatch, tmp_path, capsys):
    """The message names the option to change: at 15000 m the Aerosonde cannot fly straight and level at any
    speed (its 1.1 x stall floor, 42.3 m/s, does not trim), so it is the altitude, not the speed."""
    from cosim.cli import main

    monkeypatch.setenv("COSIM_CACHE_DIR", str(tmp_path))
    assert main(["identify", *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {option}") and "Traceback" not in err


# ----------------------------------------------------------------------------------------------
# the Aerosonde at 20 m/s, 300 m (JSBSim)
# ----------------------------------------------------------------------------------------------
@pytest.fixture(scope="session")
def aerosonde20():
    # through the cache: the same identification other test files use (a cold cache flies it once per worker)
    return ident_mod.identification("aerosonde", 20.0, 300.0)


@pytest.mark.jsbsim
def test_every_axis_is_fitted_in_the_linear_range_and_validates(aerosonde20):
    r = aerosonde20.response
    assert all(r.excitation["linear"].values())
    for name, ax in r.axes.items():
        # a model that leaves more than 5 % of the variance of fresh data unexplained misses the
        # response by over 22 % rms: not a substitute for the aircraft in a point-mass model
        assert ax.vaf_validation > 0.95, name
        assert ax.vaf_fit > 0.98, name
        assert 0.8 < ax.gain < 1.2, name  # guidance inverts the point-mass model: K near 1


@pytest.mark.jsbsim
@pytest.mark.slow  # about 40-60 s (the surface authority flies reversals at four airspeeds)
def test_identification_near_the_speed_floor():
    """Near the speed floor (17.8 m/s) the identification flies and fits to the same standard as at 20 m/s. (Its
    open-loop drift used to trip the formation-divergence monitor there and at the top speed: 'diverged at
    t = 45 s', so `cosim run` at 18 or 30 m/s had no point-mass model.) The whole speed range, the top included,
    is benchmarks/identify_speed_range.py: one identification more would cost the suite a minute."""
    r = ident_mod.run_identification("aerosonde", 18.0, 300.0).response
    for name, ax in r.axes.items():
        assert ax.vaf_validation > 0.95, name
        assert 0.8 < ax.gain < 1.2, name
    # the bank reversals of the surface authority fly there too, and the limit explains them
    cross = r.axes["cross"].authority
    assert cross is not None and cross["selected"] and cross["vaf_limited"] > cross["vaf_linear"]


@pytest.mark.jsbsim
def test_cross_track_lag_matches_the_autopilot_and_the_issue(aerosonde20):
    cross = aerosonde20.response.axes["cross"]
    fo = cross.alternative("fopdt")
    # issue #9: cross-track 0.177 s, the range 0.15-0.25 s. On the 480 Hz FDM with the XML autopilot the lag
    # splits about evenly between dead time and time constant, so only the total and the phase delay are checked
    assert 0.15 <= fo.dead_time_s + fo.time_constant_s <= 0.25
    assert np.all((cross.phase_delay_s(np.array([1.0, 2.0, 3.0, 4.0])) > 0.15)
                  & (cross.phase_delay_s(np.array([1.0, 2.0, 3.0, 4.0])) < 0.25))
    # the cross-track acceleration is g tan(mu): its step response reaches 90 % about when the bank
    # does (README: bank rise 0.25 s for 30 deg steps, shorter for small steps)
    step = cross.predict(np.ones(240), DT)
    t90 = np.argmax(step >= 0.9 * cross.gain) * DT
    assert 0.15 <= t90 <= 0.35


@pytest.mark.jsbsim
@pytest.mark.parametrize("axis", AXES)
def test_selected_model_matches_sine_bursts_in_the_formation_band(aerosonde20, axis):
    """Sinusoids flown through the real pipeline at 0.8 and 1.6 rad/s -- the band of the formation loop's slow
    modes, where a delay margin is decided -- against the selected model: another signal than the multisine
    the model was fitted to. The vertical first-order lag of identification version 3 missed the phase there
    by 3.4-4.0 deg (0.05 s of phase delay: the star of 5 of the closing note of stop 19, held-law margin 1.63 s
    predicted, JSBSim's vertical oscillation growing at 1.4 s); the lag-lead it is now misses by 0.3 deg."""
    model = aerosonde20.response.axes[axis]
    cond = Condition("aerosonde", 20.0, 300.0, {}, ident_mod.FDM_HZ, PROJECT_ROOT)
    j = exc_mod.AXIS_INDEX[axis]
    amplitude = ident_mod.AMPLITUDE_MPS2[axis]
    for omega in (0.8, 1.6):
        signal, full = sine_burst(omega, cond.dt_s, full_cycles=4)
        rec = cond.fly(axis, amplitude * signal)
        assert not (rec.stop[full].any() or rec.saturated[full].any())
        turn = np.exp(-1j * omega * rec.t_s[full])
        measured = np.sum(rec.realised[full, j] * turn) / np.sum(rec.command[full, j] * turn)
        predicted = model.frequency_response(np.array([omega]))[0]
        assert abs(measured) == pytest.approx(abs(predicted), rel=0.03), omega
        assert abs(np.degrees(np.angle(measured / predicted))) < 1.5, omega


@pytest.mark.jsbsim
def test_envelope_matches_the_limits_and_the_model(aerosonde20):
    from cosim.flight.aircraft import Aircraft

    env = aerosonde20.response.envelope
    assert env.cross_mps2 == pytest.approx(9.80665 * math.tan(math.radians(35.0)), rel=1e-12)
    assert env.vertical_mps2[0] == pytest.approx(-(1 - 0.3) * 9.80665, rel=1e-12)
    stall = Aircraft("aerosonde").stall_speed_mps(1.0, 1.1901)  # ISA density at 300 m
    assert env.min_speed_mps > stall
    assert env.min_speed_mps == pytest.approx(1.1 * stall, rel=0.01)
    # README trim at 20 m/s: drag 8.42 N (hand calculation), mass 11 kg -> coasting -0.765 m/s^2
    assert env.along_mps2[0] == pytest.approx(-8.42 / 11.0, rel=0.02)
    # README: trims at 30 m/s at throttle 0.93; the coordinator's tests: untrimmable at 45 m/s
    assert 30.0 < env.max_speed_mps < 40.0
    # guidance clips to the box: nothing realised lies beyond it
    for name in AXES:
        lo, hi = env.box(name)
        r_lo, r_hi = env.realised_mps2[name]
        assert lo * 1.02 <= r_lo < 0 < r_hi <= hi * 1.02, name
    assert env.realised_mps2["cross"][1] > 0.9 * env.cross_mps2  # the bank limit is reached in 1.5 s


@pytest.mark.jsbsim
def test_cross_bandwidth_brackets_a_stop(aerosonde20):
    """Independent flights at 25 % either side of the reported frequency: below it no surface reaches a
    stop, above it one does."""
    r = aerosonde20.response
    omega = r.envelope.bandwidth_rad_s["cross"]
    assert omega is not None and r.envelope.bandwidth_search_rad_s[0] < omega < r.envelope.bandwidth_search_rad_s[1]
    cond = Condition("aerosonde", 20.0, 300.0, ident_mod.flight_dict(None), r.fdm_rate_hz, PROJECT_ROOT)
    amplitude = r.envelope.bandwidth_amplitude_mps2["cross"]
    hits = []
    for w in (omega / 1.25, omega * 1.25):
        sig, full = sine_burst(w, DT)
        hits.append(bool(cond.fly("cross", amplitude * sig).stop[full.start:].any()))
    assert hits == [False, True]


@pytest.mark.jsbsim
def test_identification_of_an_axis_is_deterministic(aerosonde20):
    cond = Condition("aerosonde", 20.0, 300.0, ident_mod.flight_dict(None), aerosonde20.response.fdm_rate_hz,
                     PROJECT_ROOT)
    plan = excitation_plan(DT)
    amplitude = aerosonde20.response.excitation["amplitude_mps2"]["vertical"]
    again = ident_mod._identify_axis(cond, "vertical", plan, amplitude)
    assert again[0] == aerosonde20.response.axes["vertical"]
    np.testing.assert_array_equal(again[1].realised_mps2, aerosonde20.records["vertical"].realised_mps2)


def test_identify_for_scenario_uses_the_scenario_condition(monkeypatch):
    from cosim.scenario import scenario_from_dict

    sc = scenario_from_dict({"agents": {"count": 1, "offsets_m": [[0.0, 0.0, 0.0]]}, "topology": {"kind": "complete"},
                             "reference": {"position_m": [0.0, 0.0, -250.0], "velocity_mps": [15.0, 20.0, 0.0]},
                             "flight": {"max_bank_deg": 30.0, "fdm_rate_hz": 240.0}})
    seen = {}
    monkeypatch.setattr(ident_mod, "identify", lambda *args, **kwargs: seen.update(args=args, kwargs=kwargs))
    ident_mod.identify_for_scenario(sc)
    assert seen["args"] == ("aerosonde", 25.0, 250.0)
    assert seen["kwargs"]["fdm_rate_hz"] == 240.0 and seen["kwargs"]["flight"].max_bank_deg == 30.0


def test_a_scenario_flown_near_its_floor_is_identified_clear_of_it(monkeypatch):
    """The floor is the formation flight's limit, not the aircraft's: a reference 15 m above it identifies
    with the floor 30 m below (a run there used to lose its point-mass model, exit 6, hiding JSBSim's
    verdict); a floor far below is passed on unchanged."""
    from cosim.scenario import load_scenario

    seen = {}
    monkeypatch.setattr(ident_mod, "identify", lambda *a, **k: seen.update(a=a, k=k))
    paper = Path(__file__).resolve().parent.parent / "scenarios" / "paper.toml"
    ident_mod.identify_for_scenario(load_scenario(paper, {"flight.min_altitude_m": 285.0}))
    assert seen["a"][2] == 300.0 and seen["k"]["flight"].min_altitude_m == 300.0 - ident_mod.FLOOR_CLEARANCE_M
    ident_mod.identify_for_scenario(load_scenario(paper))
    assert seen["k"]["flight"].min_altitude_m == load_scenario(paper).flight.min_altitude_m
