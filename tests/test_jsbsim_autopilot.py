"""The JSBSim autopilot system (aircraft/aerosonde/Systems) against the Python reference autopilot.

Both fly the same Aerosonde (20 m/s, 300 m) on the same target profile, written every FDM step, so the
differences are the implementations' own:

* the JSBSim loops run inside ``FGFDMExec.run()`` after JSBSim has integrated the step, so their attitude
  and rate feedback is one FDM step (8.3 ms) fresher than the Python reference's, which reads the state
  before the step: the bank loop overshoots a few points less. Tolerance on the bank angle: 1.5 deg
  (5 % of the 30 deg step), about two FDM steps of the response's steepest slope (100 deg/s);
* the lift loop feeds back the accelerometers' normal force L + T sin(alpha) instead of the FDM's lift
  (the command includes T sin(alpha)): within 0.02 g;
* the speed loop closes on a complementary filter's airspeed rate with a thrust-map feedforward and a drag polar
  instead of the FDM's thrust and drag, and its integral remembers the commanded speed change: within
  0.2 m/s of the Python loop on a 1 m/s change, and the speed it settles at is the commanded one.
"""

from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from dataclasses import fields

import numpy as np
import pytest

from cosim.flight import Aircraft
from cosim.flight.autopilot import AutopilotParams, JsbsimAutopilot
from cosim.flight.performance import FleetDragPolar, FleetThrustMap
from cosim.flight.steps import fly_inner_loops, step_metrics
from cosim.flight.units import PROJECT_ROOT

pytestmark = pytest.mark.jsbsim
SYSTEM = PROJECT_ROOT / "aircraft" / "aerosonde" / "Systems" / "aerosonde_autopilot.xml"


def test_xml_default_gains_are_the_autopilot_params():
    root = ET.parse(SYSTEM).getroot()
    xml = {el.text.strip().removeprefix("ap/gain/"): float(el.get("value"))
           for el in root.findall("property") if el.text.strip().startswith("ap/gain/")}
    py = {f.name: getattr(AutopilotParams(), f.name) for f in fields(AutopilotParams)}
    assert xml and all(xml[name] == pytest.approx(py[name], rel=1e-12) for name in xml)
    # every surface gain of the reference is in the XML (only the thrust loop's and the schedule's are not)
    assert set(py) - set(xml) == {"k_tff", "kp_t", "ki_t", "design_airspeed_mps"}


def test_loops_read_the_aircraft_only_through_the_measurement_layer():
    """Outside the ``ap/in`` layer the loops read only ``ap/*`` and the frame time step; the layer reads
    airspeed, dynamic pressure, attitude, air-flow angles, rates and accelerometers, never a force."""
    root = ET.parse(SYSTEM).getroot()
    for channel in root.findall("channel"):
        refs = {re.sub(r"^-", "", el.text.strip()) for el in channel.iter() if el.tag in ("property", "input")}
        if channel.get("name") == "AP inputs":
            assert not any(r.startswith(("forces/", "propulsion/", "moments/")) for r in refs), refs
            assert {"accelerations/Nx", "accelerations/Nz", "velocities/vt-fps", "aero/qbar-psf"} <= refs
        else:
            assert all(r.startswith("ap/") or r == "simulation/dt" for r in refs), (channel.get("name"), refs)


def test_bank_step_matches_the_python_reference():
    bank = lambda t: math.radians(30.0) if t >= 1.0 else 0.0  # noqa: E731
    py, js = fly_inner_loops("python", 8.0, bank), fly_inner_loops("jsbsim", 8.0, bank)
    t = js[:, 0]
    rise, overshoot = step_metrics(t, js[:, 1], 1.0, math.radians(30.0))
    assert rise < 0.6 and overshoot < 0.10
    assert np.degrees(np.abs(js[:, 3])).max() < 3.0 and np.degrees(np.abs(js[t > 4.0, 3])).max() < 0.5
    assert np.abs(np.degrees(js[t > 4.0, 1]) - 30.0).max() < 1.0
    assert np.degrees(np.abs(js[:, 1] - py[:, 1])).max() < 1.5
    assert np.degrees(np.abs(js[:, 3] - py[:, 3])).max() < 0.5


def test_load_factor_step_matches_the_python_reference():
    n = lambda t: 1.15 if t >= 1.0 else 1.0  # noqa: E731
    py, js = fly_inner_loops("python", 3.0, lambda t: 0.0, n), fly_inner_loops("jsbsim", 3.0, lambda t: 0.0, n)
    rise, overshoot = step_metrics(js[:, 0], js[:, 2], 1.0, 1.15)
    assert rise < 0.6 and overshoot < 0.10
    assert abs(js[-1, 2] - 1.15) < 0.015
    assert np.abs(js[:, 2] - py[:, 2]).max() < 0.02


def test_speed_loop_realises_the_commanded_speed_change():
    """0.5 m/s^2 for 2 s, then 0: the speed rises by 1 m/s and stays there (the loop's integral is a speed
    error), close to the Python thrust loop with FDM truth on the way."""
    accel = lambda t: 0.5 if 1.0 <= t < 3.0 else 0.0  # noqa: E731
    py = fly_inner_loops("python", 6.0, lambda t: 0.0, accel_fn=accel)
    js = fly_inner_loops("jsbsim", 6.0, lambda t: 0.0, accel_fn=accel)
    assert np.abs(js[:, 4] - py[:, 4]).max() < 0.2
    v0 = js[0, 4]
    assert js[-1, 4] - v0 == pytest.approx(1.0, abs=0.05)
    assert js[:, 4].max() - v0 < 1.1  # overshoot below 10 % of the change


def test_straight_flight_holds_speed_and_height():
    d = fly_inner_loops("jsbsim", 30.0, lambda t: 0.0)
    assert np.abs(d[:, 4] - 20.0).max() < 0.2
    assert np.abs(d[:, 5] - 300.0).max() < 2.0
    assert np.degrees(np.abs(d[:, 1])).max() < 0.5


def test_drag_polar_and_thrust_map_against_the_fdm_in_a_turn():
    """Out of the fits' samples: a steady 30 deg turn (the polar was fitted to level trims, the map is
    static). The polar's drag is within 2 % of the FDM's and the map's throttle for the FDM's thrust within
    0.01 of the throttle flown."""
    ac = Aircraft()
    ac.start([0.0, 0.0, -300.0], [20.0, 0.0, 0.0])
    JsbsimAutopilot().engage(ac)
    f, tr = ac.fdm, ac.trim
    polar, tmap = FleetDragPolar([ac.drag_polar()]), FleetThrustMap([ac.thrust_map()])
    f["ap/target/bank-rad"] = math.radians(30.0)
    f["ap/target/normal-force-n"] = tr.normal_force_n / math.cos(math.radians(30.0))
    for _ in range(round(6.0 / ac.dt_s)):
        ac.step()
    st = ac.state()
    assert abs(math.degrees(st.bank_rad) - 30.0) < 1.0
    drag = polar(np.array([f["ap/in/qbar-pa"]]), np.array([f["ap/normal-force-n"]]))[0]
    assert drag == pytest.approx(st.drag_n, rel=0.02)
    axial = st.airspeed_mps * math.cos(st.alpha_rad) * math.cos(st.beta_rad)
    thr = tmap.throttle_for(np.array([st.thrust_n]), np.array([axial]))[0]
    assert thr == pytest.approx(f["fcs/throttle-pos-norm"], abs=0.01)
    ac.close()


def _speed_loop_flight(turbulence: str, frames: int, seed: int = 5, sensors: dict | None = None):
    """One Aerosonde of paper_tracking (trimmed and engaged as the coordinator does), ``turbulence`` (a MIL-F-8785C
    class) and ``sensors`` (a ``[sensors]`` table), flown ``frames`` FDM steps at 480 Hz: 1 m/s^2 of airspeed rate
    asked from 1 s to 3 s, then none. Per frame: the true airspeed (m/s), the speed loop's airspeed rate (m/s^2)
    and the throttle command."""
    from cosim.coordinator import prepare
    from cosim.scenario import load_scenario

    over = {"seed": seed, "flight.workers": 1, "environment": {"turbulence": turbulence}}
    if sensors:
        over["sensors"] = sensors
    sc = load_scenario(PROJECT_ROOT / "scenarios" / "paper_tracking.toml", over)
    setup = prepare(sc)
    try:
        fdm = setup.aircraft[0].fdm
        rows = np.empty((frames, 3))
        for k in range(frames):
            if k in (480, 1440):
                fdm["ap/target/airspeed-rate-mps2"] = 1.0 if k == 480 else 0.0
            setup.fleet.advance(1)
            rows[k] = (fdm["velocities/vt-fps"] * 0.3048, fdm["ap/airspeed-rate-mps2"], fdm["fcs/throttle-cmd-norm"])
    finally:
        setup.close()
    return rows


def test_the_speed_loops_airspeed_rate_is_the_true_rate_in_still_air():
    """The complementary filter's rate (accelerometers along the air path less g sin(gamma), plus the pitot's
    correction) against the true airspeed differenced frame by frame, through a 1 m/s^2 speed change: a wrong
    sign or axis in the specific force or the path angle would leave it g sin(alpha) ~ 1 m/s^2 off."""
    rows = _speed_loop_flight("none", 2400)
    true_rate = np.gradient(rows[:, 0], 1.0 / 480.0)
    assert rows[480:1440, 1].mean() > 0.5  # the speed change happened
    assert np.sqrt(np.mean((rows[10:-10, 1] - true_rate[10:-10]) ** 2)) < 0.01


def test_turbulence_does_not_drive_the_throttle_from_stop_to_stop():
    """In moderate turbulence the pitot's airspeed, differenced over one 480 Hz frame, has 13 m/s^2 (std) of rate: a
    speed loop closed on it drove the throttle from stop to stop (paper_wind: at a stop 43-48 % of the time, the
    realised thrust 20 N below guidance's). Through the complementary filter, turbulence reaches the rate
    scaled by the crossover (1 rad/s) times the gust's part above it: straight flight, 10 s after the speed
    change, the throttle never reaches a stop and moves by less than 0.1 RMS."""
    rows = _speed_loop_flight("moderate", 6240)
    raw_rate = np.diff(rows[:, 0]) * 480.0
    assert raw_rate[1440:].std() > 3.0  # the turbulence is there, and differencing would amplify it
    throttle = rows[1440:, 2]
    assert 0.0 < throttle.min() and throttle.max() < 1.0
    assert throttle.std() < 0.1
    assert rows[1440:, 1].std() < 1.0


def test_pitot_noise_does_not_drive_the_throttle_from_stop_to_stop():
    """0.3 m/s of white pitot noise per frame, differenced over a 480 Hz frame, is 200 m/s^2 of rate: the old
    loop held the throttle at a stop 94 % of the time. Through the filter the noise reaches the rate scaled by
    the crossover (0.3 m/s^2): in straight flight the throttle never reaches a stop and moves by less than 0.05
    RMS."""
    rows = _speed_loop_flight("none", 4800, sensors={"airspeed": {"noise_std": 0.3}})
    throttle = rows[1440:, 2]
    assert 0.0 < throttle.min() and throttle.max() < 1.0
    assert throttle.std() < 0.05
