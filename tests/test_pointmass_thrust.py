"""The point masses' along-track acceleration at full thrust, against JSBSim's.

The identified along-track response of the Aerosonde has a lead (a zero at 1.1 s): in its linear range guidance
and the autopilot overdrive the throttle against the motor's lag. At full throttle there is nothing left to
overdrive, so the point masses realise at most the full-thrust acceleration (:func:`cosim.pointmass.thrust_range`).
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


def _pointmass_pulse(cond: Condition, command_mps2: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A point mass with the identified model flies ``command_mps2`` along track for :data:`BEYOND_PULSE_S`
    after 0.5 s of trim, as the identification flew JSBSim: (t, realised along acceleration, airspeed), ``(T,)``."""
    from cosim.control.formation import QuadraticReference
    from cosim.network.delay import make_delay
    from cosim.pointmass import fly_pointmass, model_for

    dt = cond.dt_s
    lead, pulse = round(0.5 / dt), round(BEYOND_PULSE_S / dt)
    signal = np.zeros(lead + pulse + 1)
    signal[lead:] = command_mps2
    sc = cond.scenario((signal.size - 1) * dt)
    ref = sc.reference
    law = ExcitationLaw("along", signal, dt, QuadraticReference(ref.position_m, ref.velocity_mps,
                                                                ref.acceleration_mps2))
    traj, status = fly_pointmass(sc, model_for(sc), np.array([[0.0, 0.0, -ALTITUDE_M]]),
                                 np.array([[SPEED_MPS, 0.0, 0.0]]),
                                 make_delay(sc.delay, np.zeros((1, 1), dtype=bool), sc.rng("delay")), law=law)
    assert status.kind == "completed"
    p = traj.p[:, 0]
    realised = _project(np.diff(p, axis=0) / np.diff(traj.t)[:, None], 0.5 * (p[1:] + p[:-1]))[:, 0]
    return traj.t[:-1], realised, np.linalg.norm(p[:-1], axis=1)


@pytest.mark.jsbsim
def test_the_point_mass_realises_jsbsims_full_thrust_acceleration():
    """Three times beyond the box, the mean along-track acceleration over the pulse's last 0.5 s is JSBSim's
    within 5 % (at 20 m/s: 2.59 m/s^2 against JSBSim's 2.70; the lagged command alone made 2.91, 8 % high,
    and rose up to 0.35 m/s^2 above full thrust), and at no step above full thrust at the point mass's
    airspeed."""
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
