"""The point-mass model's limits (cosim.pointmass) against guidance's, and the dive they must not cause.

Truth used here: guidance itself (:class:`cosim.control.guidance.Guidance`, a separate implementation the
JSBSim runs fly, written for bank, lift and thrust rather than accelerations): its step 0 for the level box,
and the accelerations its bank, lift and thrust make for steps 1-4; and the geometry of a descending path: a
horizontal braking demand has no vertical part, so once the box is applied level nothing may push the agent
down.
"""

from __future__ import annotations

import numpy as np
import pytest

from cosim.control.guidance import G0, Guidance, GuidanceLimits
from cosim.pointmass import PointMassEnvelope, _path, _path_frame, clip_level, clip_to_envelope

MASS_KG, DRAG_N, THRUST_MAX_N = 13.5, 6.0, 30.0
BANK_DEG, N_MIN, N_MAX = 35.0, 0.3, 2.0


def _envelope() -> PointMassEnvelope:
    """An envelope with guidance's box at constant drag: along [(0 - D)/m, (T_max - D)/m], cross g tan(mu_max),
    vertical [-(1 - n_min) g, (n_max - 1) g]; a stall speed far below the speeds flown (no stall cap)."""
    lo, hi = -DRAG_N / MASS_KG, (THRUST_MAX_N - DRAG_N) / MASS_KG
    return PointMassEnvelope((5.0, 60.0), (lo, lo), (hi, hi), G0 * np.tan(np.deg2rad(BANK_DEG)),
                             (-(1 - N_MIN) * G0, (N_MAX - 1) * G0), 1.0, 5.0, 60.0, N_MAX)


def test_the_level_box_is_guidance_step_zero():
    """On random commands (up to 300 m/s^2) and velocities (climbing and diving up to 40 deg), the point-mass
    model's level clip equals guidance's step 0 to rounding. Both rotate through the same
    ``clip_level_box``: what this checks is that the point-mass envelope hands it guidance's limits (the
    along box from drag and thrust, the bank's cross limit, the load-factor range)."""
    rng = np.random.default_rng(3)
    n = 400
    u = rng.uniform(-300.0, 300.0, (n, 3))
    speed = rng.uniform(15.0, 35.0, n)
    chi, gam = rng.uniform(-np.pi, np.pi, n), np.deg2rad(rng.uniform(-40.0, 40.0, n))
    v = speed[:, None] * np.stack([np.cos(gam) * np.cos(chi), np.cos(gam) * np.sin(chi), -np.sin(gam)], axis=1)
    limits = GuidanceLimits(np.deg2rad(BANK_DEG), N_MAX, N_MIN, THRUST_MAX_N)
    truth, along, cross, vertical = Guidance(limits)._feasible(u, v, np.full(n, DRAG_N), np.full(n, MASS_KG),
                                                               THRUST_MAX_N, None)
    ours, flags, _ = clip_level(u, v, speed, _envelope())
    assert np.allclose(ours, truth, rtol=0, atol=1e-9)
    assert np.array_equal(flags[:, 0], along != 0) and np.array_equal(flags[:, 1], cross)
    assert np.array_equal(flags[:, 2], vertical)


def test_a_braking_demand_does_not_steepen_a_dive():
    """A 20 deg descent asked to brake at 100 m/s^2 horizontally with no vertical demand. Clipped in the path
    frame alone, the demand's projection on the path normal (100 sin 20 deg = 34 m/s^2 down) reaches the
    down limit and the agent pushes over: the dive of ring5_vee's point masses from 300 m to 25 m. Clipped
    level first, as guidance does, what is left is the along box, whose vertical part is the small
    |(0 - D)/m| sin 20 deg."""
    env = _envelope()
    gam = np.deg2rad(-20.0)
    v = 20.0 * np.array([[np.cos(gam), 0.0, -np.sin(gam)]])
    u = np.array([[-100.0, 0.0, 0.0]])
    speed, t_hat, e_chi, e_up = _path_frame(v)
    sin_g = -t_hat[:, 2]
    path_only, _ = clip_to_envelope(_path(u, t_hat, e_chi, e_up), speed, sin_g, env)
    boxed, _, _ = clip_level(u, v, speed, env)
    level_first, _ = clip_to_envelope(_path(boxed, t_hat, e_chi, e_up), speed, sin_g, env)
    # pushed down to the load-factor floor: the normal force n_min g
    assert path_only[0, 2] == pytest.approx(N_MIN * G0 - G0 * np.cos(gam), abs=1e-12)
    along_box = DRAG_N / MASS_KG
    assert abs(level_first[0, 2]) <= along_box * np.sin(abs(gam)) + 1e-9


def _random_flight(rng, n: int):
    """``n`` commands (up to 300 m/s^2) and velocities (15-35 m/s, climbing and diving up to 40 deg)."""
    u = rng.uniform(-300.0, 300.0, (n, 3)) * rng.uniform(0.0, 1.0, (n, 1)) ** 3  # many inside the box too
    speed = rng.uniform(15.0, 35.0, n)
    chi, gam = rng.uniform(-np.pi, np.pi, n), np.deg2rad(rng.uniform(-40.0, 40.0, n))
    v = speed[:, None] * np.stack([np.cos(gam) * np.cos(chi), np.cos(gam) * np.sin(chi), -np.sin(gam)], axis=1)
    return u, v


def test_the_path_limits_make_the_accelerations_of_guidance_commands():
    """Steps 1-4 in accelerations equal what guidance's bank, lift and thrust make: on 2000 random commands and
    velocities, the along-track (T - D) / m - g sin(gamma) it reports, and the normal plane
    L (sin mu, cos mu) / m - (0, g cos gamma) (thrust along the velocity: alpha not given). Guidance clips the
    bank, then lift and thrust; the point-mass model clips accelerations: the two must meet, including the
    coupling of bank and load factor and gravity's share along an inclined path."""
    rng = np.random.default_rng(11)
    n = 2000
    u, v = _random_flight(rng, n)
    env = _envelope()
    limits = GuidanceLimits(np.deg2rad(BANK_DEG), N_MAX, N_MIN, THRUST_MAX_N)
    cmd = Guidance(limits).command(u, v, np.full(n, DRAG_N), np.full(n, MASS_KG), min_speed_mps=env.min_speed_mps,
                                   max_speed_mps=env.max_speed_mps)
    speed, t_hat, e_chi, e_up = _path_frame(v)
    sin_g = -t_hat[:, 2]
    truth = np.stack([cmd.accel_along_mps2, cmd.lift_n * np.sin(cmd.bank_rad) / MASS_KG,
                      cmd.lift_n * np.cos(cmd.bank_rad) / MASS_KG - G0 * np.sqrt(1 - sin_g**2)], axis=1)
    boxed, _, stop = clip_level(u, v, speed, env)
    ours, flags = clip_to_envelope(_path(boxed, t_hat, e_chi, e_up), speed, sin_g, env, stop)
    assert np.allclose(ours, truth, rtol=0, atol=1e-9), np.abs(ours - truth).max(axis=0)
    assert np.array_equal(flags[:, 3], cmd.sat_speed)
    # the coupling is exercised: bank-limited and load-limited commands are both among the cases
    assert 100 < flags[:, 1].sum() < n and 100 < flags[:, 2].sum() < n


def test_at_full_bank_near_the_stall_margin_the_point_mass_sinks():
    """Level at 1.1 times a 16 m/s stall speed, asked to turn hard and hold height: the load ceiling
    (V / (1.05 V_s))^2 = 1.10 is below the 1 / cos(35 deg) = 1.22 a level 35 deg turn needs, so the bank is
    kept and the vertical part falls short by g (1.10 cos 35 deg - 1)."""
    env = PointMassEnvelope((5.0, 60.0), (-0.4, -0.4), (1.8, 1.8), G0 * np.tan(np.deg2rad(BANK_DEG)),
                            (-(1 - N_MIN) * G0, (N_MAX - 1) * G0), 16.0, 17.6, 60.0, N_MAX)
    speed = np.array([17.6])
    ours, flags = clip_to_envelope(np.array([[0.0, 30.0, 0.0]]), speed, np.zeros(1), env)
    ceiling = (17.6 / (1.05 * 16.0)) ** 2
    bank = np.deg2rad(BANK_DEG)
    assert ours[0, 1] == pytest.approx(ceiling * G0 * np.sin(bank), rel=1e-12)
    assert ours[0, 2] == pytest.approx(G0 * (ceiling * np.cos(bank) - 1.0), rel=1e-12)
    assert ours[0, 2] < -0.9 and flags[0, 1] and flags[0, 2]


def test_a_descent_at_idle_gains_speed():
    """Braking asked beyond drag on a 10 deg descent: guidance closes the throttle, and the path's share of
    gravity, g sin 10 deg = 1.7 m/s^2, exceeds drag's 0.44 m/s^2: the point mass accelerates, as an aircraft
    gliding down does."""
    env = _envelope()
    gam = np.deg2rad(-10.0)
    v = 25.0 * np.array([[np.cos(gam), 0.0, -np.sin(gam)]])
    u = np.array([[-50.0, 0.0, 0.0]])
    speed, t_hat, e_chi, e_up = _path_frame(v)
    boxed, _, stop = clip_level(u, v, speed, env)
    ours, _ = clip_to_envelope(_path(boxed, t_hat, e_chi, e_up), speed, -t_hat[:, 2], env, stop)
    assert ours[0, 0] == pytest.approx(-DRAG_N / MASS_KG - G0 * np.sin(gam), rel=1e-12)
    assert ours[0, 0] > 1.2


def test_the_flown_ceiling_is_guidance_stall_margin_not_the_realised_limit():
    """Step 0 with the stall margin binding and the identification's realised up limit (1 m/s^2) below it:
    the point masses get guidance's own ceiling (n_max(V) = (V / (1.05 V_s))^2, given to guidance per agent),
    while the sustained box of the region of attraction keeps the realised limit."""
    rng = np.random.default_rng(5)
    n = 400
    u, v = _random_flight(rng, n)
    stall = 14.0
    lo, hi = -DRAG_N / MASS_KG, (THRUST_MAX_N - DRAG_N) / MASS_KG
    env = PointMassEnvelope((5.0, 60.0), (lo, lo), (hi, hi), G0 * np.tan(np.deg2rad(BANK_DEG)),
                            (-(1 - N_MIN) * G0, 1.0), stall, 5.0, 60.0, N_MAX)
    speed = np.linalg.norm(v, axis=1)
    limits = GuidanceLimits(np.deg2rad(BANK_DEG), N_MAX, N_MIN, THRUST_MAX_N)
    truth, *_ = Guidance(limits)._feasible(u, v, np.full(n, DRAG_N), np.full(n, MASS_KG), THRUST_MAX_N,
                                           (speed / (1.05 * stall)) ** 2)
    ours, _, _ = clip_level(u, v, speed, env)
    assert np.allclose(ours, truth, rtol=0, atol=1e-9)
    assert np.all(env.vertical(speed)[1] <= 1.0) and np.any(env.flown_vertical(speed)[1] > 2.0)


def _pullup_drag_n(speed_mps: float, load_factor: float, altitude_m: float = 300.0) -> float:
    """JSBSim's own trim of the Aerosonde in a steady pull-up at ``load_factor`` (``do_simple_trim`` 3, the
    ``ic/targetNlf`` target): its aerodynamic drag (N)."""
    import jsbsim

    from cosim.coordinator import PROJECT_ROOT

    fdm = jsbsim.FGFDMExec(str(PROJECT_ROOT), None)
    fdm.set_debug_level(0)
    try:
        assert fdm.load_model("aerosonde")
        fdm["ic/h-sl-ft"], fdm["ic/vt-fps"], fdm["ic/gamma-deg"] = altitude_m / 0.3048, speed_mps / 0.3048, 0.0
        fdm["ic/targetNlf"] = load_factor
        fdm.run_ic()
        fdm["simulation/do_simple_trim"] = 3
        assert fdm["accelerations/Nz"] == pytest.approx(load_factor, abs=0.01)
        return abs(fdm["forces/fwx-aero-lbs"]) * 4.4482216152605
    finally:
        del fdm


def test_the_induced_drag_of_a_load_factor_is_jsbsims_in_a_pull_up():
    """The polar fitted to level trims (as :meth:`PointMassEnvelope.from_identification` fits it) predicts
    the drag JSBSim trims in steady pull-ups at 1.2 and 1.4 g within 1 % (0.4-0.9 %), where the level-flight
    drag is 5-20 % short; its parasite part is the XML's C_D0 = 0.043 (0.5 rho S C_D0 / m, rho = 1.1901 kg/m^3
    at 300 m)."""
    from cosim.coordinator import PROJECT_ROOT
    from cosim.flight.envelope import _trim_forces, along_track_range
    from cosim.pointmass import fit_drag_polar

    speeds = np.linspace(18.0, 32.0, 12)
    drag = np.array([-along_track_range("aerosonde", PROJECT_ROOT, 300.0, float(v))[0] for v in speeds])
    a, b, worst = fit_drag_polar(speeds, drag)
    assert worst < 0.01
    mass = _trim_forces("aerosonde", str(PROJECT_ROOT), 300.0, 25.0)[1]
    assert a == pytest.approx(0.5 * 1.1901 * 0.55 * 0.043 / mass, rel=0.01)
    env = PointMassEnvelope(tuple(speeds), tuple(-drag), tuple(-drag + 1.0), 5.0, (-5.0, 5.0), 10.0, 17.0, 33.0,
                            3.0, b)
    for speed in (22.0, 28.0):
        level = -env.along(np.array([speed]))[0][0] * mass
        for n in (1.2, 1.4):
            truth = _pullup_drag_n(speed, n)
            predicted = -env.limits(np.array([speed]), np.array([n])).along_lo[0] * mass
            assert predicted == pytest.approx(truth, rel=0.01), (speed, n)
            assert truth - level > 0.05 * truth  # the load's drag is worth modelling


def test_a_constant_disturbance_displaces_the_formation_by_the_laws_static_stiffness():
    """A constant acceleration d added to the point masses (``disturbance_mps2``) is held off by the law alone:
    at rest u + d = 0, so the formation errors settle at (L + alpha I)^-1 d along the track, whatever the
    hold and the lead (the double integrators: no lag, no envelope)."""
    from cosim.network.delay import make_delay
    from cosim.pointmass import PointMassModel, fly_pointmass, integration_rate_hz
    from cosim.scenario import scenario_from_dict

    alpha, gamma = 0.7, 1.3
    sc = scenario_from_dict({
        "name": "disturbed", "duration_s": 60.0, "model": "reference",
        "agents": {"count": 4, "formation": "line", "spacing_m": 40.0},
        "topology": {"kind": "path"}, "control": {"alpha": alpha, "gamma": gamma},
        "delay": {"kind": "none"}, "initial": {"kind": "box", "position_max_m": [0.0, 0.0, 0.0],
                                               "velocity_min_mps": [0.0, 0.0, 0.0], "velocity_max_mps": [0.0] * 3},
    })
    q0, p0 = sc.initial_state()
    steps = round(sc.duration_s * integration_rate_hz(sc))
    d = np.array([0.3, -0.2, 0.0, 0.5])  # m/s^2 along the track, per agent
    dist = np.zeros((steps + 1, 4, 3))
    dist[:, :, 0] = d
    delay = make_delay(sc.delay, sc.build_topology().adjacency, sc.rng("delay"))
    traj, status = fly_pointmass(sc, PointMassModel(None, None), q0, p0, delay, name="reference", air=False,
                                 disturbance_mps2=dist)
    assert status.ok
    q_ref, _, _ = sc.reference_state(traj.t[-1])
    along_error = traj.q[-1, :, 0] - q_ref[0] - sc.offsets[:, 0]
    lap = np.diag(sc.build_topology().adjacency.sum(axis=1)) - sc.build_topology().adjacency
    np.testing.assert_allclose(along_error, np.linalg.solve(lap + alpha * np.eye(4), d), atol=1e-4)
    assert np.abs(traj.q[-1, :, 1:] - q_ref[1:] - sc.offsets[:, 1:]).max() < 1e-6
