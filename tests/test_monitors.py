"""The divergence monitor (cosim.monitors.divergence_time) on errors of known growth: an exponential whose
growth per window is known in closed form, a converging one, a plateau; and the runs too short for it."""

import math
from pathlib import Path

import numpy as np
import pytest

from cosim.monitors import divergence_time, shortest_divergence_run_s
from cosim.runner import short_run_events
from cosim.scenario import MonitorsConfig, load_scenario

CFG = MonitorsConfig()  # 15 s windows, doubling twice or 5 % in four windows, above 3x the start
TOL = 1.0


def grid(duration_s, rate_hz=20.0):
    return np.arange(0.0, duration_s + 1e-9, 1.0 / rate_hz)


def test_a_doubling_error_is_caught_in_a_run_with_a_partial_last_window():
    """e = 15 exp(t / 12): the envelope grows by e^(15/12) = 3.5x per whole window; a 40 s run has two whole
    windows and a last one of 10 s (2/3 of a window), whose maximum 15 e^(40/12) is 2.3x the one before."""
    t = grid(40.0)
    hit = divergence_time(t, 15.0 * np.exp(t / 12.0), CFG, TOL)
    assert hit is not None and hit[0] == 40.0
    assert hit[1] == 15.0 * math.exp(40.0 / 12.0) and hit[2].startswith("x2 in each of the last 2 windows")
    fast, _slow = shortest_divergence_run_s(CFG)
    t = grid(fast - 1.0)  # the last window under half a window: not counted, nothing can fire
    assert divergence_time(t, 15.0 * np.exp(t / 12.0), CFG, TOL) is None


def test_converging_and_levelling_errors_do_not_fire():
    t = grid(120.0)
    assert divergence_time(t, 100.0 * np.exp(-t / 5.0), CFG, TOL) is None
    plateau = np.minimum(15.0 * np.exp(t / 12.0), 200.0)  # grows 13x, then stays: the envelope stops growing
    assert divergence_time(t, plateau, CFG, TOL) is None
    # linear growth: window maxima 15 (1 + 15 k / 20), never doubling, each > 5 % above the last; the slow test
    # fires after four growing windows, at the end of the fifth (75 s; windows are [start, end), so its
    # maximum is the sample at 74.95 s), where 71.2 m > 3 x 15 m
    hit = divergence_time(t, 15.0 * (1.0 + t / 20.0), CFG, TOL)
    assert hit is not None and hit[0] == 75.0 and math.isclose(hit[1], 15.0 * (1.0 + 74.95 / 20.0))
    assert hit[2].startswith("+5 % or more in each of the last 4 windows")


def test_a_run_too_short_for_the_tests_is_warned_about():
    from pathlib import Path

    sc = load_scenario(Path(__file__).resolve().parent.parent / "scenarios" / "paper.toml",
                       {"duration_s": 40.0})
    (event,) = short_run_events(sc)  # 40 s: twice the final window, long enough for the tests of the end
    assert event.severity == "warning" and "only an error that doubles" in event.message
    assert "neither test" in short_run_events(sc.model_copy(update={"duration_s": 20.0}))[0].message
    assert short_run_events(sc.model_copy(update={"duration_s": 120.0})) == []


def test_the_guard_stops_point_masses_at_the_floor_the_ground_and_a_lasting_stall():
    """Point masses have no flight model to check their envelope: the guard does, as JSBSim's run does for
    itself (ground contact, below flight.min_altitude_m, airspeed below the stall speed for 0.5 s)."""
    from pathlib import Path

    from cosim.monitors import STALL_PERSISTENCE_S, Guard

    sc = load_scenario(Path(__file__).resolve().parent.parent / "scenarios" / "paper.toml", {"duration_s": 10.0})
    t = sc.integration.output_times(sc.duration_s)
    q0, p0, _ = sc.reference_state(t)
    q, p = q0[0] + sc.offsets, np.tile(p0[0], (3, 1))
    fresh = lambda: Guard(sc, t, "pointmass", stall_speed_mps=16.0)  # noqa: E731
    assert fresh().check(0, q, p, np.full(3, 20.0)) is None  # healthy
    low = q.copy()
    low[1, 2] = -(sc.flight.min_altitude_m - 1.0)
    assert fresh().check(0, low, p, np.full(3, 20.0)).kind == "altitude_floor"
    low[1, 2] = 0.5
    ev = fresh().check(0, low, p, np.full(3, 20.0))
    assert ev.kind == "ground" and ev.agents == (1,) and ev.severity == "safety"
    guard, slow = fresh(), np.array([20.0, 15.0, 20.0])
    need = round(STALL_PERSISTENCE_S * sc.integration.output_rate_hz)
    events = [guard.check(j, q, p, slow) for j in range(need)]
    assert events[:-1] == [None] * (need - 1) and events[-1].kind == "stall" and events[-1].agents == (1,)
    assert events[-1].time_s == t[0]  # when the stall began, not when it was confirmed
    assert Guard(sc, t, "jsbsim").check(0, low, p, slow) is None  # JSBSim's run checks these itself


def test_a_separation_stop_sees_a_pass_between_samples():
    """With on_separation = 'stop', two UAVs that swap sides between two 1 Hz samples (34 m apart, then 17 m,
    never closer at a sample) came within 1 m of each other: the flight stops, as the event reports."""
    from pathlib import Path

    from cosim.monitors import Guard

    sc = load_scenario(Path(__file__).resolve().parent.parent / "scenarios" / "paper.toml",
                       {"duration_s": 10.0, "monitors.on_separation": "stop", "integration.output_rate_hz": 1.0})
    t = sc.integration.output_times(sc.duration_s)
    base = np.array([[0.0, 0.0, -300.0], [0.0, 200.0, -300.0], [0.0, 34.0, -300.0]])
    p = np.array([[20.0, 0.0, 0.0], [20.0, 0.0, 0.0], [20.0, -51.0, 0.0]])  # UAV 3 crosses UAV 1's track
    guard, airspeed = Guard(sc, t, "jsbsim"), np.full(3, 20.0)  # the test is about positions, not speed
    assert guard.check(0, base, p, airspeed) is None
    moved = base + p * 1.0  # one second later: UAV 3 is 17 m on UAV 1's other side
    ev = guard.check(1, moved, p, airspeed)
    assert ev is not None and ev.kind == "separation" and set(ev.agents) == {0, 2}
    assert ev.figures["min_distance_m"] < 1.0


def test_saturation_of_a_flight_stopped_early_is_judged_on_what_was_flown():
    """A flight stopped at 45 s of 60 (NaN after): its final window ends at the stop, and the event says how
    long that was; a UAV at its bank limit over the last 15 s flown is sustained saturation."""
    from cosim.monitors import saturation_events
    from cosim.results import Trajectory

    t = np.arange(0.0, 60.0 + 1e-9, 0.05)
    q = np.zeros((t.size, 2, 3))
    q[t > 45.0] = np.nan
    sat = np.zeros((t.size, 2))
    sat[(t >= 30.0) & (t <= 45.0), 1] = 1.0
    traj = Trajectory(t, q, q.copy(), q.copy(), {"sat_bank": sat})
    _summary, (event,) = saturation_events(traj, "jsbsim", MonitorsConfig())
    assert event.agents == (1,) and event.time_s == 25.0 and event.end_time_s == 45.0
    assert "75 % of the final 20 s flown" in event.message


def test_a_run_too_short_for_the_tests_of_its_end_is_not_judged_degraded():
    """A 10 s flight at its bank limit throughout (an acquisition): in a run shorter than twice the final window
    the window would hold the acquisition, so no saturation event, and a warning before the flight; the same
    saturation over the final 20 s of a 60 s run is sustained."""
    from cosim.monitors import judge
    from cosim.results import Status, Trajectory

    sc = load_scenario(Path(__file__).resolve().parent.parent / "scenarios" / "paper.toml")

    def flown(duration_s):
        t = np.arange(0.0, duration_s + 1e-9, 0.05)
        q = np.zeros((t.size, 3, 3))
        sat = np.zeros((t.size, 3))
        sat[t >= duration_s - 20.0, 0] = 1.0
        traj = Trajectory(t, q, q.copy(), q.copy(), {"sat_bank": sat})
        short = sc.model_copy(update={"duration_s": duration_s})
        return judge(traj, short, "jsbsim", Status("completed", time_s=duration_s))[1], short

    events, short = flown(10.0)
    assert not [e for e in events if e.kind == "saturation"]
    assert any("too short for the tests of its end" in e.message for e in short_run_events(short))
    events, long = flown(60.0)
    assert [e.agents for e in events if e.kind == "saturation"] == [(0,)]
    assert not any("tests of its end" in e.message for e in short_run_events(long))


def _flown(t, load_g, bank_deg=None):
    from cosim.results import Trajectory

    n = load_g.shape[1]
    q = np.zeros((t.size, n, 3))
    q[:, :, 1] = 100.0 * np.arange(n)  # every agent in its slot: no formation-error oscillation
    mass = np.full((t.size, n), 13.5)
    bank = np.zeros_like(load_g) if bank_deg is None else np.deg2rad(bank_deg)
    return Trajectory(t, q, np.zeros_like(q), np.zeros_like(q),
                      {"lift_n": load_g * mass * 9.80665, "mass_kg": mass, "bank_rad": bank})


def test_a_pitch_limit_cycle_is_caught_and_turbulence_is_not():
    """A 2.2 Hz load-factor limit cycle of +-0.25 g with a little noise is an event with its frequency and
    amplitude; a broadband response of larger amplitude (first-order filtered white noise, corner 1 rad/s,
    the shape of a Dryden gust response) and a decaying pitch oscillation are not."""
    from scipy.signal import lfilter

    from cosim.coordinator import STATE_CHANNELS
    from cosim.monitors import oscillation_events

    assert {"lift_n", "mass_kg"} <= set(STATE_CHANNELS)  # the flown trajectory carries what the test reads
    sc = load_scenario(Path(__file__).resolve().parent.parent / "scenarios" / "paper.toml")
    t = grid(60.0)
    rng = np.random.default_rng(3)
    noise = 0.02 * rng.standard_normal(t.size)
    cycle = 1.0 + 0.25 * np.sin(2 * np.pi * 2.2 * t) + noise
    a = math.exp(-1.0 * 0.05)
    gusts = 1.0 + lfilter([1 - a], [1, -a], rng.standard_normal(t.size)) * 2.5
    decaying = 1.0 + 0.25 * np.exp(-t / 8.0) * np.sin(2 * np.pi * 2.2 * t)
    fin = t >= 40.0
    assert np.ptp(gusts[fin]) > 0.6  # larger than the cycle, and no limit cycle
    events = oscillation_events(_flown(t, np.stack([cycle, gusts, decaying], axis=1)), sc, "jsbsim", sc.monitors)
    (event,) = events
    assert event.agents == (0,) and event.severity == "degraded" and event.figures["signal"] == "load_factor"
    assert abs(event.figures["frequency_hz"] - 2.2) < 0.1
    # half the peak to peak: at least the cycle's amplitude, at most that plus the largest noise sample
    assert 0.24 < event.figures["amplitude_g"] < 0.25 + np.abs(noise[fin]).max()


def _crossing_pair(t):
    """UAV 2 crosses UAV 1's track: relative position (3, 45 - 10 t, 0) m, closest (3 m) at t = 4.5 s, within
    10 m for |45 - 10 t| < sqrt(91), i.e. from 4.5 - sqrt(0.91) to 4.5 + sqrt(0.91) s."""
    from cosim.results import Trajectory

    q = np.zeros((t.size, 2, 3))
    q[:, 0] = np.stack([20.0 * t, 0.0 * t, -300.0 + 0.0 * t], axis=1)
    q[:, 1] = np.stack([20.0 * t + 3.0, 45.0 - 10.0 * t, -300.0 + 0.0 * t], axis=1)
    p = np.zeros_like(q)
    p[:, 0] = [20.0, 0.0, 0.0]
    p[:, 1] = [20.0, -10.0, 0.0]
    return Trajectory(t, q, p, np.zeros_like(q))


def test_a_separation_episode_has_the_times_of_the_straight_line_crossing():
    """Sampled at 1 Hz, the episode starts and ends where the pair crosses the safety distance and its closest
    approach is at 4.5 s, between samples (not at the samples that bound them: 3, 6 and 4 s)."""
    from cosim.monitors import separation_events

    (ev,) = separation_events(_crossing_pair(np.arange(0.0, 10.0 + 1e-9, 1.0)), 10.0, "jsbsim")
    half = math.sqrt(0.91)
    assert ev.agents == (0, 1)
    assert ev.time_s == pytest.approx(4.5 - half, abs=1e-9) and ev.end_time_s == pytest.approx(4.5 + half, abs=1e-9)
    assert ev.figures["min_time_s"] == pytest.approx(4.5, abs=1e-9)
    assert ev.figures["min_distance_m"] == pytest.approx(3.0, abs=1e-9)


def test_a_stopped_flight_is_not_extrapolated_into_a_separation_and_a_stop_is_reported_once():
    """Stopped at 3 s (NaN after), the pair is 15.3 m apart: the 5 m it would reach at 4 s on straight lines
    was never flown. A flight stopped by the separation itself reports the episode once, as its stop event."""
    from cosim.monitors import _without_stopped_episode, separation_events
    from cosim.outcomes import Event

    t = np.arange(0.0, 10.0 + 1e-9, 1.0)
    traj = _crossing_pair(t)
    traj.q[t > 3.0] = np.nan
    traj.p[t > 3.0] = np.nan
    assert separation_events(traj, 10.0, "jsbsim") == []
    episodes = separation_events(_crossing_pair(t), 10.0, "jsbsim")
    stop = Event("separation", "jsbsim", 5.0, "safety", (0, 1), "stopped")
    other = Event("separation", "jsbsim", 5.0, "safety", (1, 2), "stopped")
    assert _without_stopped_episode(episodes, stop) == []
    assert _without_stopped_episode(episodes, other) == episodes


def test_an_overspeed_just_past_its_limit_reads_as_past_it():
    """The first sample over the limit is often within a rounding of it: the message gets the digits that show
    the speed above the limit ('at 40.7 m/s, above 40.7 m/s' read as a fault of the monitor)."""
    from cosim.monitors import _overspeed

    assert "at 40.71 m/s, above the overspeed limit of 40.70 m/s" in _overspeed(1, 40.7061, 40.7)
    assert "at 45.0 m/s, above the overspeed limit of 40.7 m/s" in _overspeed(1, 45.0, 40.7)


def test_thrust_saturation_says_which_side_and_the_air_it_was_in():
    """Guidance's thrust target tells the sides apart: UAV 1 holds zero thrust in air rising at 2 m/s over the
    final window, UAV 2 full thrust for three quarters of it and zero thrust in sinking air for the rest."""
    from cosim.monitors import saturation_events
    from cosim.results import Trajectory

    t = np.arange(0.0, 60.0 + 1e-9, 0.05)
    q = np.zeros((t.size, 2, 3))
    fin = t >= 40.0
    sat = np.zeros((t.size, 2))
    sat[fin] = 1.0
    cmd = np.full((t.size, 2), 20.0)
    cmd[fin, 0] = 0.0
    cmd[fin & (t >= 55.0), 1] = 0.0
    wind_d = np.zeros((t.size, 2))
    wind_d[:, 0] = -2.0
    wind_d[:, 1] = 0.5
    traj = Trajectory(t, q, q.copy(), q.copy(), {"sat_thrust": sat, "cmd_thrust_n": cmd, "wind_d_mps": wind_d})
    _summary, events = saturation_events(traj, "jsbsim", MonitorsConfig())
    first, second = sorted(events, key=lambda e: e.agents)
    assert "at zero thrust 100 % of it, full thrust 0 %; at zero thrust the air rose 2.0 m/s" in first.message
    assert first.figures["mean_updraft_at_zero_thrust_mps"] == pytest.approx(2.0)
    assert "at zero thrust 25 % of it, full thrust 75 %; at zero thrust the air sank 0.5 m/s" in second.message
    still = Trajectory(t, q, q.copy(), q.copy(), {"sat_thrust": sat, "cmd_thrust_n": cmd,
                                                   "wind_d_mps": np.full((t.size, 2), 3e-15)})  # round-off
    _summary, events = saturation_events(still, "jsbsim", MonitorsConfig())
    assert all("the air" not in e.message and "zero thrust" in e.message for e in events)  # still air: no wind
    q_only = Trajectory(t, q, q.copy(), q.copy(), {"sat_thrust": sat})  # the point masses: no thrust target
    _summary, (event, _other) = saturation_events(q_only, "pointmass", MonitorsConfig())
    assert event.message.endswith("flown")


def test_a_non_finite_velocity_names_its_own_uav():
    """The point masses named UAV 1 whenever only a velocity was non-finite; the shared check names the UAV
    whose row is not finite in any of the states."""
    from cosim.monitors import first_non_finite

    q, p = np.zeros((3, 3)), np.zeros((3, 3))
    assert first_non_finite(q, p) is None
    p[2, 1] = np.nan
    assert first_non_finite(q, p) == 2
    q[1, 0] = np.inf
    assert first_non_finite(q, p) == 1
