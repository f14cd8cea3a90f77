"""The point masses' along-track acceleration at full thrust, against JSBSim's.

The identified along-track response of the Aerosonde has a lead (a zero at 1.1 s): in its linear range guidance
and the autopilot overdrive the throttle against the motor's lag. At full throttle there is nothing left to
overdrive, so the point masses realise at most the full-thrust acceleration (:func:`cosim.pointmass.thrust_range`),
and approach it no faster than the thrust rises at full throttle.
Truth: the identification's own JSBSim flight of a command three times beyond the box, held 1.5 s from the
trim (:func:`cosim.flight.identify.realised_limits`), flown again on a point mass with the identified model.
"""

from __future__ import annotations

import numpy as np
import pytest

from cosim.flight.excitation import Condition, ExcitationLaw, _project
from cosim.flight.identify import (
    BEYOND_AVERAGE_S,
    BEYOND_FACTOR,
    BEYOND_PULSE_S,
    PROJECT_ROOT,
    acceleration_box,
    flight_dict,
    identify,
)

SPEED_MPS, ALTITUDE_M = 20.0, 300.0


def _pulse(cond: Condition, command_mps2: float) -> np.ndarray:
    """``command_mps2`` along track for :data:`BEYOND_PULSE_S` after 0.5 s of trim, on the condition's steps."""
    lead, pulse = round(0.5 / cond.dt_s), round(BEYOND_PULSE_S / cond.dt_s)
    signal = np.zeros(lead + pulse + 1)
    signal[lead:] = command_mps2
    return signal


def _pointmass_pulse(cond: Condition, command_mps2: float, model=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A point mass with the identified model (or ``model``) flies :func:`_pulse` as the identification flew
    JSBSim: (t, realised along acceleration, airspeed), ``(T,)``."""
    from cosim.control.formation import QuadraticReference
    from cosim.network.delay import make_delay
    from cosim.pointmass import fly_pointmass, model_for

    dt = cond.dt_s
    signal = _pulse(cond, command_mps2)
    sc = cond.scenario((signal.size - 1) * dt)
    ref = sc.reference
    law = ExcitationLaw("along", signal, dt, QuadraticReference(ref.position_m, ref.velocity_mps,
                                                                ref.acceleration_mps2))
    traj, status = fly_pointmass(sc, model or model_for(sc), np.array([[0.0, 0.0, -ALTITUDE_M]]),
                                 np.array([[SPEED_MPS, 0.0, 0.0]]),
                                 make_delay(sc.delay, np.zeros((1, 1), dtype=bool), sc.rng("delay")), law=law)
    assert status.kind == "completed"
    p = traj.p[:, 0]
    realised = _project(np.diff(p, axis=0) / np.diff(traj.t)[:, None], 0.5 * (p[1:] + p[:-1]))[:, 0]
    return traj.t[:-1], realised, np.linalg.norm(p[:-1], axis=1)


@pytest.mark.jsbsim
def test_the_point_mass_realises_jsbsims_full_thrust_acceleration():
    """Three times beyond the box, the mean along-track acceleration over the pulse's last 0.5 s is JSBSim's
    within 5 % (at 20 m/s: 2.71 m/s^2 against JSBSim's 2.70; the lagged command alone made 2.91, 8 % high,
    and rose up to 0.35 m/s^2 above full thrust; capped at full thrust without the thrust's rise, 2.59), and
    at no step above full thrust at the point mass's airspeed."""
    from cosim.pointmass import model_for

    response = identify("aerosonde", SPEED_MPS, ALTITUDE_M)
    cond = Condition("aerosonde", SPEED_MPS, ALTITUDE_M, flight_dict(None), response.fdm_rate_hz, PROJECT_ROOT)
    hi = acceleration_box(cond)["along"][1]
    t, realised, speed = _pointmass_pulse(cond, BEYOND_FACTOR * hi)
    end = 0.5 + BEYOND_PULSE_S
    last = (t >= end - BEYOND_AVERAGE_S) & (t < end)
    jsbsim = response.envelope.realised_mps2["along"][1]
    assert np.mean(realised[last]) == pytest.approx(jsbsim, rel=0.05)
    full = model_for(cond.scenario(1.0)).envelope.along(speed)[1]  # level flight: no gravity share
    assert np.all(realised <= full + 0.02 * hi)


@pytest.mark.jsbsim
def test_the_point_mass_rises_to_full_thrust_as_jsbsim_does():
    """The same pulse flown by JSBSim through the real pipeline: at full throttle the thrust rises with the
    propeller's spin-up (a JSBSim wind tunnel: time constant about 0.4 s from the trim at 20 m/s), and the point
    masses that approach full thrust no faster follow JSBSim's realised acceleration over the pulse more closely
    than those capped at full thrust alone (RMS over the pulse: 0.10 against 0.45 m/s^2 at 20 m/s)."""
    import dataclasses

    from cosim.flight.excitation import AXIS_INDEX
    from cosim.pointmass import model_for

    response = identify("aerosonde", SPEED_MPS, ALTITUDE_M)
    cond = Condition("aerosonde", SPEED_MPS, ALTITUDE_M, flight_dict(None), response.fdm_rate_hz, PROJECT_ROOT)
    command = BEYOND_FACTOR * acceleration_box(cond)["along"][1]
    truth = cond.fly("along", _pulse(cond, command)).realised[:, AXIS_INDEX["along"]]
    model = model_for(cond.scenario(1.0))
    assert model.envelope.thrust_rise_s and 0.2 < model.envelope.thrust_rise(np.array([SPEED_MPS]))[0] < 0.6
    no_rise = dataclasses.replace(model, envelope=dataclasses.replace(model.envelope, thrust_rise_s=()))
    errors = []
    for variant in (model, no_rise):
        t, realised, _ = _pointmass_pulse(cond, command, variant)
        size = min(truth.size, realised.size)
        window = (t[:size] >= 0.5) & (t[:size] < 0.5 + BEYOND_PULSE_S)
        errors.append(float(np.sqrt(np.mean((realised[:size][window] - truth[:size][window]) ** 2))))
    assert errors[0] < 0.75 * errors[1]
