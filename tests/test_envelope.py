"""The flight envelope behind the pre-flight checks (cosim.flight.envelope), and JSBSim's silenced chatter.

Checked against independent truth: the top speed found by trims against the wind-tunnel measurement of
the full-throttle thrust (two different JSBSim computations); the idle deceleration against the hand
calculation of the drag from the published coefficients (tests/test_aircraft.py).
"""

from __future__ import annotations

import math

import pytest

from cosim.errors import FlightSetupError
from cosim.flight import Aircraft
from cosim.flight.aircraft import PROJECT_ROOT, full_throttle_thrust
from cosim.flight.envelope import along_track_range, level_flight

pytestmark = pytest.mark.jsbsim


def test_trim_failure_prints_nothing_and_says_what_jsbsim_said(capfd):
    ac = Aircraft()
    with pytest.raises(FlightSetupError) as err:
        ac.start([0.0, 0.0, -300.0], [40.0, 0.0, 0.0])  # beyond the top speed (about 32 m/s)
    out = capfd.readouterr().out
    assert out == ""  # JSBSim's "Sorry, udot doesn't appear to be trimmable" went into the message
    assert "JSBSim: " in str(err.value) and "trimmable" in str(err.value)
    ac.start([0.0, 0.0, -300.0], [20.0, 0.0, 0.0])  # stdout is back and the wrapper still works
    print("after")
    assert capfd.readouterr().out == "after\n"


def test_top_speed_is_where_full_throttle_balances_drag():
    lf = level_flight("aerosonde", PROJECT_ROOT, 300.0)
    assert 25.0 < lf.top_speed_mps < 40.0
    ac = Aircraft()
    ac.start([0.0, 0.0, -300.0], [lf.top_speed_mps, 0.0, 0.0])
    trim = ac.trim
    # the trim's thrust at the top speed is the wind tunnel's full-throttle thrust at V cos(alpha)
    t_max = float(full_throttle_thrust("aerosonde", PROJECT_ROOT, 300.0)(lf.top_speed_mps * math.cos(trim.alpha_rad)))
    assert trim.thrust_n == pytest.approx(t_max, rel=0.03)
    assert trim.throttle > 0.95
    with pytest.raises(FlightSetupError):
        ac.start([0.0, 0.0, -300.0], [lf.top_speed_mps + 0.2, 0.0, 0.0])
    ac.close()
    assert lf.min_speed_mps == pytest.approx(1.1 * lf.stall_speed_mps)


def test_idle_deceleration_is_the_hand_calculated_drag():
    from test_aircraft import MASS, hand_trim

    alpha, _, thrust = hand_trim(20.0, 300.0)
    drag = thrust * math.cos(alpha)  # hand_trim: T cos(alpha) = D
    lo, hi = along_track_range("aerosonde", PROJECT_ROOT, 300.0, 20.0)
    assert lo == pytest.approx(-drag / MASS, rel=0.03)
    assert hi > 0


@pytest.mark.parametrize("climb_mps, flyable", [(1.0, True), (-1.0, True), (5.0, True), (10.0, False),
                                                (-3.0, False)])
def test_a_reference_path_the_aircraft_cannot_hold_its_speed_on_is_refused(climb_mps, flyable):
    """At 20 m/s the Aerosonde climbs at full throttle up to asin((T_max - D) / (m g)) and descends with the
    throttle closed down to asin(-D / (m g)) (its glide): a steeper reference path is refused before any flight,
    naming the field and the range; 1 m/s up or down (2.9 deg) and 5 m/s up (14 deg) are flown."""
    from cosim.errors import InputError
    from cosim.flight.envelope import check_reference_envelope
    from cosim.scenario import load_scenario

    sc = load_scenario(PROJECT_ROOT / "scenarios" / "paper.toml",
                       {"reference.velocity_mps": [math.sqrt(400.0 - climb_mps**2), 0.0, -climb_mps]})
    if flyable:
        check_reference_envelope(sc, PROJECT_ROOT)
        return
    lo, hi = along_track_range("aerosonde", PROJECT_ROOT, 300.0, 20.0)
    with pytest.raises(InputError, match="holds its airspeed there on paths from") as err:
        check_reference_envelope(sc, PROJECT_ROOT)
    assert err.value.field == "reference.velocity_mps"
    assert f"{math.degrees(math.asin(hi / 9.80665)):+.1f} deg" in str(err.value)
    assert f"{math.degrees(math.asin(lo / 9.80665)):.1f} deg" in str(err.value)
