"""The air (cosim.flight.environment) against independent truth: the wind triangle, the MIL-F-8785C turbulence
intensities, the 1-cosine gust and shear profiles, per-aircraft seeding, and the scenario's [environment] checks.

Truth used here, written out in the tests (never taken from the code under test):

* wind triangle: ground velocity = airspeed along the heading + wind, for an aircraft flying wings level with
  no sideslip (its air velocity then points along its heading);
* MIL-F-8785C (section 3.7.2.3, low altitude, h < 1000 ft): sigma_w = 0.1 W20, sigma_u = sigma_v =
  sigma_w / (0.177 + 0.000823 h)^0.4, scale lengths L_w = h, L_u = L_v = h / (0.177 + 0.000823 h)^1.2 (h in ft);
  W20 = 15, 30, 45 kt for light, moderate, severe;
* the 1-cosine gust A (1 - cos(2 pi (t - t0) / D)) / 2 and the power law W (h / h_ref)^p.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from cosim.errors import InputError
from cosim.scenario import load_scenario, scenario_from_dict

ROOT = Path(__file__).resolve().parent.parent
FT = 0.3048
KT = 1852.0 / 3600.0


def _flying(position, velocity, wind, rate_hz=480.0):
    """An Aerosonde trimmed in ``wind`` with its JSBSim autopilot engaged on the trim's targets (wings level)."""
    from cosim.flight.aircraft import Aircraft
    from cosim.flight.autopilot import JsbsimAutopilot
    from cosim.flight.frames import LocalFrame

    ac = Aircraft("aerosonde", LocalFrame(47.0, 8.0, 0.0), 1.0 / rate_hz)
    ac.start(position, velocity, wind)
    JsbsimAutopilot().engage(ac)
    return ac


# ----- the wind triangle -----------------------------------------------------------------------------------------
@pytest.mark.jsbsim
@pytest.mark.parametrize("wind, ground", [
    ([0.0, 5.0, 0.0], [20.0, 0.0, 0.0]),    # crosswind from the west: 14 deg of crab
    ([-5.0, 0.0, 0.0], [15.0, 0.0, 0.0]),   # headwind
    ([4.0, -3.0, 0.0], [24.0, 0.0, 0.0]),   # tailwind with a crosswind from the east
    ([3.0, 3.0, 0.0], [0.0, 22.0, 0.0]),    # flying east
])
def test_ground_track_and_speed_follow_the_wind_triangle(wind, ground):
    """Started over the ground at ``ground`` in a steady ``wind``, the aircraft flies the air-relative state
    ``ground - wind`` (crabbed); over 60 s, each 10 s leg's ground track and speed (from positions) equal the
    triangle of the measured airspeed and heading with the wind.

    Tolerances: wings level and coordinated, the air velocity's horizontal direction is the heading to within the
    sideslip (checked < 0.01 deg) and its magnitude the airspeed to within 1 - cos(gamma) (|gamma| < 0.2 deg:
    6e-6); the heading drifts slowly (no heading loop), so a leg's mean heading (of its ends) is good to its
    curvature over 10 s, hundredths of a degree measured. Hence 0.05 deg on the track and 0.01 m/s on the speed,
    against a crab of up to 14 deg and a wind of 5 m/s.
    """
    wind = np.asarray(wind, dtype=float)
    ac = _flying([0.0, 0.0, -300.0], ground, wind)
    s0 = ac.state()
    assert np.allclose(s0.velocity_ned_mps, ground, atol=0.01)
    air = np.asarray(ground) - wind
    assert s0.airspeed_mps == pytest.approx(np.linalg.norm(air), abs=0.01)
    assert math.degrees(s0.heading_rad) % 360 == pytest.approx(math.degrees(math.atan2(air[1], air[0])) % 360, abs=0.05)
    rows = []
    for _ in range(7):
        s = ac.state()
        rows.append((s.time_s, s.position_ned_m.copy(), s.airspeed_mps, s.heading_rad, s.beta_rad, s.flight_path_rad))
        ac.step(4800)
    t, q, speed, psi, beta, gamma = (np.array([r[k] for r in rows]) for k in range(6))
    assert np.degrees(np.abs(beta)).max() < 0.01 and np.degrees(np.abs(gamma)).max() < 0.2
    leg = np.diff(q, axis=0) / np.diff(t)[:, None]
    track = np.arctan2(leg[:, 1], leg[:, 0])
    heading = np.angle(np.exp(1j * psi[1:]) + np.exp(1j * psi[:-1]))  # the mean of each leg's ends, wrap-safe
    v_air = 0.5 * (speed[1:] + speed[:-1])
    triangle = np.stack([v_air * np.cos(heading) + wind[0], v_air * np.sin(heading) + wind[1]], axis=1)
    track_err = np.degrees(np.angle(np.exp(1j * (track - np.arctan2(triangle[:, 1], triangle[:, 0])))))
    assert np.abs(track_err).max() < 0.05, track_err
    assert np.abs(np.hypot(leg[:, 0], leg[:, 1]) - np.hypot(*triangle.T)).max() < 0.01
    ac.close()


# ----- turbulence statistics ---------------------------------------------------------------------------------------
def _wind_tunnel(height_m: float, airspeed_mps: float, rate_hz: float):
    """A JSBSim Aerosonde held fixed (``forces/hold-down``) at ``height_m`` facing north in a headwind of
    ``airspeed_mps``: the turbulence model sees a constant altitude and airspeed."""
    import jsbsim

    from cosim.flight.units import PROJECT_ROOT

    fdm = jsbsim.FGFDMExec(str(PROJECT_ROOT))
    fdm.set_debug_level(0)
    fdm.disable_output()
    fdm.load_model("aerosonde")
    fdm.set_dt(1.0 / rate_hz)
    fdm["ic/lat-geod-rad"], fdm["ic/long-gc-rad"] = math.radians(47.0), math.radians(8.0)
    fdm["ic/h-sl-ft"] = height_m / FT
    fdm["ic/psi-true-rad"] = 0.0
    fdm["ic/vt-fps"] = 0.0
    fdm.run_ic()
    fdm["forces/hold-down"] = 1
    fdm["atmosphere/wind-north-fps"] = -airspeed_mps / FT
    return fdm


def _milspec_low_altitude(w20_mps: float, height_m: float) -> tuple[float, float, float, float]:
    """(sigma_u, sigma_w, L_u, L_w) of MIL-F-8785C below 1000 ft, in m/s and m (module docstring)."""
    h = height_m / FT
    base = 0.177 + 0.000823 * h
    sigma_w = 0.1 * w20_mps
    return sigma_w / base**0.4, sigma_w, h / base**1.2 * FT, h * FT


@pytest.mark.jsbsim
@pytest.mark.parametrize("severity, w20_kt, model, height_m", [
    ("moderate", 30.0, "dryden", 100.0),
    ("light", 15.0, "tustin", 250.0),
    ("moderate", 30.0, "dryden", 600.0),
])
def test_turbulence_intensities_match_mil_f_8785c(severity, w20_kt, model, height_m):
    """The standard deviations of JSBSim's turbulence velocities for a scenario's class, model and height equal the
    MIL-F-8785C intensities (sigma_u for north and east, sigma_w for down). Below 1000 ft they are the
    specification's low-altitude formulas; at 600 m (1969 ft), between the low- and high-altitude models, the
    intensity and scale of cosim.flight.environment.milspec_vertical (the exceedance curve, interpolated as
    FGWinds does; sigma_u = sigma_w and L_u = L_w there), which JSBSim's measured turbulence checks.

    Sample: 8 aircraft (each seeded from the scenario as a fleet is) x 300 s at 120 Hz in a 20 m/s wind tunnel,
    sampled at 10 Hz. For a process with correlation time tau the relative standard error of a sample standard
    deviation over a total time T is sqrt(tau / (2 T)); JSBSim's discretisation gives the north component (the u
    axis, turned by the wind's direction) the correlation time L_u / V, the east one (v) L_u / (2 V), the
    vertical one L_w / (2 V). The bound is 4 standard errors (about 20 % for north, 14 % east, 10-12 % down,
    from 15 s, 7.5 s and 2.6-6.5 s of correlation over 2400 s); the classes differ by a factor 2, the heights
    by up to 40 % in sigma_u / sigma_w.
    """
    from cosim.flight.environment import environment_specs

    sc = load_scenario(ROOT / "scenarios" / "paper.toml", {
        "agents": {"count": 8, "formation": "line", "spacing_m": 50.0},
        "topology": {"kind": "ring"},
        "environment": {"turbulence": severity, "turbulence_model": model}})
    specs = environment_specs(sc)
    v, rate, duration = 20.0, 120.0, 300.0
    tunnels = [_wind_tunnel(height_m, v, rate) for _ in specs]
    for fdm, spec in zip(tunnels, specs, strict=True):
        spec.apply(fdm)
    samples = np.empty((len(tunnels), int(duration * 10), 3))
    for i in range(samples.shape[1]):
        for k, fdm in enumerate(tunnels):
            for _ in range(int(rate / 10)):
                fdm.run()
            samples[k, i] = [fdm[f"atmosphere/turb-{a}-fps"] * FT for a in ("north", "east", "down")]
    if height_m / FT <= 1000.0:
        sigma_u, sigma_w, l_u, l_w = _milspec_low_altitude(w20_kt * KT, height_m)
    else:
        from cosim.flight.environment import SEVERITY, milspec_vertical

        sigma_w, l_w = milspec_vertical(w20_kt * KT, SEVERITY[severity][1], height_m)
        sigma_u, l_u = sigma_w, l_w
    total = samples.shape[0] * duration
    tau = np.array([l_u / v, l_u / (2 * v), l_w / (2 * v)])
    bound = 4.0 * np.sqrt(tau / (2.0 * total))
    measured = samples.reshape(-1, 3).std(axis=0)
    expected = np.array([sigma_u, sigma_u, sigma_w])
    assert np.all(np.abs(measured / expected - 1.0) < bound), (measured, expected, bound)
    assert np.abs(samples.reshape(-1, 3).mean(axis=0)).max() < 0.5 * sigma_w  # zero mean (loosely: slow u axis)


def _turbulent_run(seed: int, duration: float = 8.0, **env):
    from cosim.coordinator import fly

    sc = load_scenario(ROOT / "scenarios" / "paper_tracking.toml",
                       {"duration_s": duration, "seed": seed, "environment": {"turbulence": "moderate", **env}})
    return fly(sc, pointmass=False)


@pytest.mark.jsbsim
def test_every_uav_flies_its_own_turbulence_and_a_seed_repeats_exactly():
    """The fleet's aircraft get different turbulence (JSBSim alone would give every instance the same seed); the
    same scenario and seed fly the same air to the bit; another seed flies other air."""
    a, b, c = _turbulent_run(3), _turbulent_run(3), _turbulent_run(4)
    for axis in ("wind_n_mps", "wind_e_mps", "wind_d_mps"):
        w = a.jsbsim.channels[axis]
        assert np.array_equal(w, b.jsbsim.channels[axis])
        assert not np.allclose(w, c.jsbsim.channels[axis], atol=0.1)
        for i, j in ((0, 1), (0, 2), (1, 2)):
            # independent realisations: the difference has the spread of the turbulence itself (sqrt(2) sigma)
            assert np.std(w[:, i] - w[:, j]) > 0.3
    assert np.array_equal(a.jsbsim.q, b.jsbsim.q)


@pytest.mark.jsbsim
def test_the_atmosphere_seed_alone_decides_the_turbulence():
    """Two wind tunnels with one atmosphere seed see identical turbulence, another seed different: the seeding of
    the test above is what makes the fleet's histories differ."""
    from cosim.flight.environment import AircraftEnvironment

    runs = []
    for seed in (11, 11, 12):
        fdm = _wind_tunnel(200.0, 20.0, 120.0)
        AircraftEnvironment(turbulence=(3, 15.0, 4), atmosphere_seed=seed).apply(fdm)
        history = []
        for _ in range(600):
            fdm.run()
            history.append(fdm["atmosphere/turb-down-fps"])
        runs.append(np.array(history))
    assert np.array_equal(runs[0], runs[1])
    assert np.abs(runs[0] - runs[2]).max() > 1.0


# ----- gusts and shear ----------------------------------------------------------------------------------------------
@pytest.mark.jsbsim
def test_a_one_cosine_gust_hits_only_its_uavs_with_its_profile():
    """A vertical 1-cosine gust on UAV 2 (index 1) at t0 = 3 s for D = 4 s, in a steady wind and no turbulence:
    UAV 2's recorded wind is the steady wind plus A (1 - cos(2 pi (t - t0) / D)) / 2 at every sample (to 1 mm/s:
    the gust starts at the FDM step nearest t0, 1 ms away at most at 480 Hz, a slope of at most pi A / D per s);
    the others feel the steady wind only."""
    from cosim.coordinator import fly

    amplitude = np.array([1.0, -2.0, -3.0])
    sc = load_scenario(ROOT / "scenarios" / "paper_tracking.toml", {"duration_s": 9.0, "environment": {
        "wind_ned_mps": [0.0, 4.0, 0.0],
        "gusts": [{"time_s": 3.0, "duration_s": 4.0, "amplitude_ned_mps": amplitude.tolist(), "agents": [1]}]}})
    r = fly(sc, pointmass=False)
    t = r.t
    wind = np.stack([r.jsbsim.channels[f"wind_{a}_mps"] for a in "ned"], axis=-1)  # (T, n, 3)
    profile = np.where((t >= 3.0) & (t <= 7.0), 0.5 * (1.0 - np.cos(2.0 * np.pi * (t - 3.0) / 4.0)), 0.0)
    expected = np.array([0.0, 4.0, 0.0]) + profile[:, None] * amplitude
    assert np.abs(wind[:, 1] - expected).max() < 1e-3
    for i in (0, 2):
        assert np.abs(wind[:, i] - [0.0, 4.0, 0.0]).max() < 1e-9


@pytest.mark.jsbsim
def test_the_wind_follows_the_shear_profile_at_the_aircraft_height():
    """With a power-law or logarithmic shear the recorded wind at each aircraft equals W (h / h_ref)^p or
    W ln(h / z0) / ln(h_ref / z0) at its height h (one FDM step of lag: millimetres of height)."""
    from cosim.coordinator import fly

    w_ref = np.array([-3.0, 4.0])  # a headwind component: the tailwind aloft would slow the airspeed below stall
    for shear, law in (({"kind": "power", "exponent": 0.2, "reference_height_m": 10.0},
                        lambda h: (h / 10.0) ** 0.2),
                       ({"kind": "log", "roughness_m": 0.1, "reference_height_m": 20.0},
                        lambda h: np.log(h / 0.1) / np.log(20.0 / 0.1))):
        sc = load_scenario(ROOT / "scenarios" / "paper_tracking.toml", {"duration_s": 6.0, "environment": {
            "wind_ned_mps": [*w_ref.tolist(), 0.0], "shear": shear}})
        r = fly(sc, pointmass=False)
        h = -r.jsbsim.q[..., 2]
        for k, axis in enumerate("ne"):
            assert np.abs(r.jsbsim.channels[f"wind_{axis}_mps"] - w_ref[k] * law(h)).max() < 1e-3
        assert r.status.ok


# ----- the scenario's [environment] ------------------------------------------------------------------------------
def _paper(env: dict) -> dict:
    import tomllib

    data = tomllib.loads((ROOT / "scenarios" / "paper.toml").read_text())
    data["environment"] = env
    return data


@pytest.mark.parametrize("env, needle", [
    ({"gusts": [{"time_s": 1.0, "amplitude_ned_mps": [0, 1, 0]}]}, "exactly one of duration_s and length_m"),
    ({"gusts": [{"time_s": 1.0, "duration_s": 2.0, "amplitude_ned_mps": [0, 0, 0]}]}, "non-zero amplitude"),
    ({"gusts": [{"time_s": 1.0, "duration_s": 2.0, "amplitude_ned_mps": [0, 1, 0], "agents": [3]}]},
     "environment.gusts[0].agents"),
    ({"gusts": [{"time_s": 1.0, "duration_s": 5.0, "amplitude_ned_mps": [0, 1, 0], "agents": [0]},
                {"time_s": 4.0, "length_m": 100.0, "amplitude_ned_mps": [0, 0, 1]}]}, "overlap"),
    ({"shear": {"kind": "log", "roughness_m": 20.0, "reference_height_m": 10.0}}, "environment.shear.roughness_m"),
    ({"turbulence": "strong"}, "environment.turbulence"),
    ({"wind_ned_mps": [0, 5]}, "environment.wind_ned_mps"),
    ({"windspeed_at_20ft_mps": -3.0}, "environment.windspeed_at_20ft_mps"),
])
def test_bad_environment_is_refused_with_the_field_named(env, needle):
    with pytest.raises(InputError) as info:
        scenario_from_dict(_paper(env))
    assert needle in str(info.value)


def test_turbulence_classes_and_a_given_w20():
    """The classes' W20 (15 / 30 / 45 kt) and exceedance curves; a lone W20 takes the nearest class's curve."""
    from cosim.flight.environment import environment_specs

    for name, kt, index in (("light", 15.0, 3), ("moderate", 30.0, 4), ("severe", 45.0, 6)):
        spec = environment_specs(scenario_from_dict(_paper({"turbulence": name})))[0]
        assert spec.turbulence[1] == pytest.approx(kt * KT, rel=1e-4) and spec.turbulence[2] == index
    spec = environment_specs(scenario_from_dict(_paper({"windspeed_at_20ft_mps": 20.0})))[0]
    assert spec.turbulence[1] == 20.0 and spec.turbulence[2] == 6  # 38.9 kt: nearer 45 kt (severe) than 30 kt
    assert environment_specs(scenario_from_dict(_paper({})))[0] is None  # still air: nothing to configure


def test_a_reference_the_aircraft_cannot_fly_in_the_wind_is_refused():
    """The envelope is air-relative: p0 = 20 m/s north into a 6 m/s headwind needs 26 m/s of airspeed (fine), with
    a 6 m/s tailwind 14 m/s (below 1.1 x stall): refused before anything flies."""
    from cosim.coordinator import check_flight_inputs

    data = _paper({"wind_ned_mps": [6.0, 0.0, 0.0]})
    data["initial"]["speed_range_mps"] = [24.0, 26.0]  # 18-20 m/s of airspeed: the starts are flyable
    sc = scenario_from_dict(data)
    with pytest.raises(InputError) as info:
        check_flight_inputs(sc)
    assert "airspeed |p0 - wind|" in str(info.value) and info.value.field == "reference.velocity_mps"


# ----- the point-mass model in a steady wind ---------------------------------------------------------------------
def _pointmass_in_wind(wind_ned_mps, max_speed_mps: float, duration_s: float = 1.0):
    """The point-mass model (an envelope with the speed ceiling ``max_speed_mps``, no lag) flying paper_tracking
    in a steady wind: its trajectory and status."""
    from cosim.network.delay import make_delay
    from cosim.network.faults import FaultTimeline
    from cosim.pointmass import PointMassEnvelope, PointMassModel, fly_pointmass

    sc = load_scenario(ROOT / "scenarios" / "paper_tracking.toml",
                       {"duration_s": duration_s, "environment": {"wind_ned_mps": list(wind_ned_mps)}})
    env = PointMassEnvelope((5.0, 60.0), (-5.0, -5.0), (5.0, 5.0), 9.0, (-9.0, 9.0), 8.0, 10.0, max_speed_mps, 3.0)
    q0, p0 = sc.initial_state()
    delay = make_delay(sc.delay, FaultTimeline.from_scenario(sc).union_links, sc.rng("delay"))
    traj, status = fly_pointmass(sc, PointMassModel(None, env), q0, p0, delay)
    return traj, status, p0


def test_the_pointmass_envelope_limits_the_airspeed_not_the_ground_speed():
    """The wind triangle in the point-mass model: its recorded airspeed is |v_ground - W|; flying at ~20 m/s over
    the ground into a 5 m/s headwind it flies ~25 m/s through the air, so a 22 m/s speed ceiling is hit (the
    speed flag is raised, the ground speed falls) while the same flight in still air stays below it and keeps
    its speed."""
    wind = np.array([-5.0, 0.0, 0.0])
    traj, status, p0 = _pointmass_in_wind(wind, 22.0)
    assert status.ok
    v_air = np.linalg.norm(traj.p - wind, axis=-1)
    assert np.allclose(traj.channels["airspeed_mps"], v_air, rtol=0, atol=1e-9)
    assert np.allclose(traj.channels["airspeed_mps"][0], np.linalg.norm(p0 - wind, axis=1), atol=1e-9)
    assert np.all(traj.channels["airspeed_mps"][0] > 24.0)
    assert traj.channels["sat_speed"].any()
    # the ceiling pulls the ground speed down: (22 - 25) / tau_v = -1.5 m/s^2 at first, i.e. more than 1 m/s in 1 s
    assert np.all(np.linalg.norm(traj.p[-1], axis=1) < np.linalg.norm(p0, axis=1) - 1.0)
    still, status, _ = _pointmass_in_wind([0.0, 0.0, 0.0], 22.0)
    assert status.ok and still.channels["airspeed_mps"].max() < 22.0
    assert np.all(np.abs(np.linalg.norm(still.p[-1], axis=1) - np.linalg.norm(p0, axis=1)) < 1.0)
    assert np.allclose(still.channels["airspeed_mps"], np.linalg.norm(still.p, axis=-1), atol=1e-9)


# ----- the report ------------------------------------------------------------------------------------------------
def test_the_report_shows_the_wind_and_each_uavs_air_and_ground_speed(monkeypatch):
    """A run in wind gets a wind row in the scenario table and the air/ground-speed figure, drawn from the recorded
    channels (airspeed, ground speed, wind at each UAV); a still-air run gets neither (its report is unchanged)."""
    from test_report import synthetic_result

    from cosim.report import html, plots

    res = synthetic_result(environment={"wind_ned_mps": [0.0, 5.0, 0.0], "turbulence": "moderate"})
    jsb = res.jsbsim
    t = res.t
    wind = np.stack([np.zeros_like(t), 5.0 + np.sin(t), 0.1 * np.cos(t)], axis=-1)[:, None, :] + 0 * jsb.p
    jsb.channels["airspeed_mps"] = np.linalg.norm(jsb.p - wind, axis=-1)
    jsb.channels["ground_speed_mps"] = np.linalg.norm(jsb.p[..., :2], axis=-1)
    for k, axis in enumerate("ned"):
        jsb.channels[f"wind_{axis}_mps"] = wind[..., k]
    row = dict(html.scenario_table(res).rows)["wind"]
    assert "5 m/s towards NED (0, 5, 0)" in row and "moderate turbulence" in row and "W20 15.43 m/s = 30 kt" in row
    fig = plots.plot(res, "air_ground_speed")
    s = plots._stride(t)
    names = ("airspeed_mps", "ground_speed_mps", "wind_n_mps", "wind_e_mps", "wind_d_mps")
    for ax, name in zip(fig.axes[:5], names, strict=True):
        assert np.allclose(ax.lines[0].get_ydata(), jsb.channels[name][s, 0])
    # which figures the report asks for (not rendered: the figures themselves are the report tests' business)
    asked: list[str] = []
    monkeypatch.setattr(html, "figure_to_data_uri", lambda fig: "data:")
    monkeypatch.setattr(plots, "plot", lambda result, kind: asked.append(kind))
    html.figures(res)
    assert "air_ground_speed" in asked
    still = synthetic_result()
    asked.clear()
    html.figures(still)
    assert asked and "air_ground_speed" not in asked and "wind" not in dict(html.scenario_table(still).rows)


def test_the_final_rms_formation_error_is_over_the_last_30_s_of_finite_samples():
    """The level a formation settles to (sweep and summary column): for errors A_i |sin(w t)| the RMS over a whole
    number of periods is sqrt(mean(A_i^2) / 2); samples before the window, or after a divergence (NaN), do not
    count."""
    from cosim.metrics import final_rms

    t = np.arange(0.0, 100.0 + 1e-9, 0.01)
    amp = np.array([1.0, 2.0, 3.0])
    form = np.abs(np.sin(2 * np.pi * 0.5 * t))[:, None] * amp  # period 2 s: 30 s hold 15 of them
    form[t < 70.0] = 1e3  # outside the window
    expected = math.sqrt(np.mean(amp**2) / 2)
    assert final_rms(t, form) == pytest.approx(expected, rel=2e-3)
    form[t > 90.0] = np.nan  # a stop at 90 s: the window is 60-90 s
    form[(t >= 60.0) & (t < 70.0)] = np.abs(np.sin(2 * np.pi * 0.5 * t[(t >= 60.0) & (t < 70.0)]))[:, None] * amp
    assert final_rms(t, form) == pytest.approx(expected, rel=2e-3)
    assert final_rms(t, np.full_like(form, np.nan)) is None


def test_the_sustained_updraft_of_a_run_is_its_median_by_an_independent_synthesis():
    """median_sustained_updraft draws the Dryden vertical gust in the frequency domain; here 2000 runs are made
    in the time domain instead, white noise through the Dryden shaping filter
    sigma sqrt(L / (pi V)) (1 + sqrt(3) (L / V) s) / (1 + (L / V) s)^2 (bilinear, after a 200 s start-up), and the
    largest average over L / (2 V) exceeds the returned value in half of them (3 standard errors of both
    samples: +-0.08)."""
    import scipy.signal

    from cosim.flight.environment import median_sustained_updraft

    sigma, length, v, duration, dt = 1.5, 300.0, 20.0, 120.0, 0.05
    w_median = median_sustained_updraft(sigma, length, v, duration)
    k = length / v
    num, den = [math.sqrt(3.0) * k, 1.0], [k * k, 2.0 * k, 1.0]
    b, a, _ = scipy.signal.cont2discrete((num, den), dt, method="bilinear")
    runs, start, n = 2000, round(200.0 / dt), round(duration / dt)
    noise = np.random.default_rng(7).standard_normal((runs, start + n))
    w = scipy.signal.lfilter(np.ravel(b), a, noise, axis=1)[:, start:]
    w *= sigma / w.std()
    m = round(length / (2 * v) / dt)
    c = np.concatenate([np.zeros((runs, 1)), np.cumsum(w, axis=1)], axis=1)
    sustained = ((c[:, m:] - c[:, :-m]) / m).max(axis=1)
    assert abs(np.mean(sustained > w_median) - 0.5) < 0.08
    assert np.mean(w.max(axis=1) > w_median) > 0.75  # the instantaneous peak is another, larger quantity


def test_a_run_in_moderate_turbulence_is_warned_that_updrafts_outrun_the_brakes_and_light_is_not():
    """paper_wind.toml (moderate, 300 m, 20.6 m/s airspeed): its median sustained updraft gives a UAV that holds
    its height g w / V beyond the Aerosonde's level-flight braking limit (-D / m at zero thrust, 0.78 m/s^2); in
    light turbulence (half the intensity) it does not, unless flown at 600 m, where the exceedance curve sets the
    intensity. JSBSim agrees: the fleet settles in light turbulence on
    both seeds of scenarios/sweeps/turbulence_loss.toml and in moderate on neither (README)."""
    from cosim.runner import updraft_events

    (event,) = updraft_events(load_scenario(ROOT / "scenarios" / "paper_wind.toml"))
    f = event.figures
    assert f["sigma_w_mps"] == pytest.approx(0.1 * 30.0 * KT) and f["L_w_m"] == pytest.approx(300.0)
    assert f["along_gain_mps2"] == pytest.approx(9.80665 * f["updraft_mps"] / f["airspeed_mps"])
    assert f["along_gain_mps2"] > f["braking_mps2"] > 0.5
    light = load_scenario(ROOT / "scenarios" / "paper_wind.toml", {"environment": {
        "wind_ned_mps": [0.0, 5.0, 0.0], "turbulence": "light"}})
    assert updraft_events(light) == []
    high = load_scenario(ROOT / "scenarios" / "paper_wind.toml", {"environment": {
        "wind_ned_mps": [0.0, 5.0, 0.0], "turbulence": "light"},
        "reference": {"position_m": [100.0, 100.0, -600.0]},
        "initial": {"position_min_m": [0.0, 0.0, -605.0], "position_max_m": [200.0, 200.0, -595.0]}})
    (event,) = updraft_events(high)  # light turbulence at 1969 ft is the exceedance curve's: sigma_w 1.6x
    assert event.figures["sigma_w_mps"] > 1.5 * 0.1 * 15.0 * KT
