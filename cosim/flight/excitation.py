r"""Flying an excitation through the real pipeline: signals, the stand-in law, the 1-UAV condition.

Used by :mod:`cosim.flight.identify`. The pipeline is flown through the coordinator
(:func:`cosim.coordinator.prepare`, :func:`cosim.coordinator.run_fleet`), not a copy of it: one UAV in
straight level flight north at V and H, no delay, the law evaluated and recorded at
:data:`SAMPLE_RATE_HZ` (or the FDM rate if lower): the fits model the command as held over each sample, so
this hold is part of the fitted model's input, not of its lag (the 20 Hz hold of a normal run is a
separate, known element); sampling at the FDM rate (480 Hz) would cost four times the Python time for the
same information below 6 rad/s), and ``flight.lag_compensation_s = 0`` (the lead is not part of the
aircraft). The formation
law is replaced by :class:`ExcitationLaw`: the prescribed virtual acceleration on one path axis of the
aircraft's current velocity (:func:`cosim.control.guidance.path_axes`: along-track t, cross-track
e_chi, vertical e_gamma, which points up), weak slot-tracking feedback on the other two. The network
carries nothing for a lone UAV, so :class:`SilentChannel` stands in for it (a third of the loop's cost).

The signals are arrays on the FDM grid, peak 1: :func:`multisine` (fit), :func:`pulses` (validation),
:func:`sine_burst` (bandwidth); :func:`excitation_plan` lays out one identification flight.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cosim.control.guidance import flight_angles, path_axes
from cosim.errors import FlightSetupError, InputError
from cosim.network.channel import NeighbourView

AXES = ("along", "cross", "vertical")
#: Index of each axis in the path frame (t, e_chi, e_gamma).
AXIS_INDEX = {"along": 0, "cross": 1, "vertical": 2}
#: Weak slot-tracking feedback on the axes not excited (rad/s).
FEEDBACK_RAD_S = 0.2
#: Multisine: harmonics of BASE_RAD_S, log-spaced up to MAX_RAD_S.
BASE_RAD_S, MAX_RAD_S, HARMONICS = 0.2, 6.0, 15
LEAD_IN_S, REST_S, PULSE_EDGE_S = 1.0, 2.0, 0.25
PULSE_WIDTHS_S = (2.0, 1.0, 0.5)
PULSE_GAP_S = 1.5
#: A surface command at or beyond this fraction of its travel is at its stop.
STOP_FRACTION = 0.999


# ----------------------------------------------------------------------------------------------
# excitation signals (arrays on the FDM grid, peak 1 unless stated)
# ----------------------------------------------------------------------------------------------
def multisine_harmonics() -> np.ndarray:
    """Harmonic numbers of :data:`BASE_RAD_S`: log-spaced from 1 to MAX_RAD_S / BASE_RAD_S (15 distinct)."""
    top = MAX_RAD_S / BASE_RAD_S
    return np.unique(np.round(np.geomspace(1.0, top, HARMONICS + 5)).astype(int))


def multisine(dt_s: float) -> np.ndarray:
    """One period (2 pi / BASE_RAD_S) of the fit signal, peak 1, ``(M,)`` samples of ``dt_s``.

    Equal acceleration amplitude per harmonic, Schroeder phases phi_k = -pi k (k - 1) / N (a low crest
    factor). Over a full period a zero-mean periodic acceleration returns the velocity to its start; the
    displacement it leaves is the period times the mean velocity, -V(tau0) with
    V(tau) = sum sin(w_k tau + phi_k) / w_k. The period is therefore started at the zero of the
    acceleration (no jump at either end, no taper needed) where |V| is smallest.
    """
    w = BASE_RAD_S * multisine_harmonics()
    n = w.size
    phase = -np.pi * np.arange(n) * (np.arange(1, n + 1)) / n
    period = 2.0 * np.pi / BASE_RAD_S
    grid = np.arange(0.0, period, 1e-3)
    vel = np.sin(np.outer(grid, w) + phase) @ (1.0 / w)
    acc = np.cos(np.outer(grid, w) + phase).sum(axis=1)
    zeros = np.nonzero(np.signbit(acc[1:]) != np.signbit(acc[:-1]))[0]
    k0 = zeros[np.argmin(np.abs(vel[zeros]))]
    tau0 = grid[k0] - acc[k0] / (acc[k0 + 1] - acc[k0]) * 1e-3  # the zero, interpolated
    t = np.arange(round(period / dt_s)) * dt_s
    a = np.cos(np.outer(t + tau0, w) + phase).sum(axis=1)
    return a / np.abs(a).max()


def _smooth_step(s: np.ndarray, width: float) -> np.ndarray:
    """0 before -width/2, 1 after +width/2, a raised-cosine edge between."""
    x = np.clip(s / width, -0.5, 0.5)
    return 0.5 + 0.5 * np.sin(np.pi * x)


def pulses(dt_s: float) -> np.ndarray:
    """The validation signal, peak 1: 1-2-1 patterns (+1 for w, -1 for 2 w, +1 for w) of the widths
    :data:`PULSE_WIDTHS_S`, each followed by :data:`PULSE_GAP_S` of rest. A pattern is symmetric in time,
    so it leaves the velocity and the displacement unchanged."""
    total = sum(4.0 * w + PULSE_GAP_S for w in PULSE_WIDTHS_S) + PULSE_GAP_S
    t = np.arange(round(total / dt_s)) * dt_s
    a = np.zeros_like(t)
    t0 = PULSE_GAP_S
    for w in PULSE_WIDTHS_S:
        for offset, size in ((0.0, 1.0), (w, -2.0), (3.0 * w, 2.0), (4.0 * w, -1.0)):
            a += size * _smooth_step(t - t0 - offset, PULSE_EDGE_S)
        t0 += 4.0 * w + PULSE_GAP_S
    return a


def sine_burst(omega_rad_s: float, dt_s: float, lead_s: float = 0.5, full_cycles: int = 2) -> tuple[np.ndarray, slice]:
    """A sinusoid of amplitude 1 at ``omega_rad_s`` after ``lead_s`` of rest, and the slice of its
    full-amplitude part (``full_cycles`` periods).

    It is the second derivative of the displacement -sin(w tau) / w^2 faded in by a quintic smooth step
    over one period (at least 0.5 s): the velocity oscillates about zero instead of about A / w, so a
    low-frequency burst does not drift the aircraft off its condition.
    """
    period = 2.0 * np.pi / omega_rad_s
    ramp = max(period, 0.5)
    t = np.arange(round((lead_s + ramp + full_cycles * period) / dt_s) + 1) * dt_s
    tau = t - lead_s
    x = np.clip(tau / ramp, 0.0, 1.0)
    win = x**3 * (10.0 - 15.0 * x + 6.0 * x * x)
    win1 = 30.0 * x * x * (1.0 - x) ** 2 / ramp
    win2 = 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x) / ramp**2
    s, c = np.sin(omega_rad_s * tau), np.cos(omega_rad_s * tau)
    disp, vel, acc = -s / omega_rad_s**2, -c / omega_rad_s, s
    a = np.where(tau > 0, win2 * disp + 2.0 * win1 * vel + win * acc, 0.0)
    return a, slice(round((lead_s + ramp) / dt_s), t.size)


@dataclass(frozen=True)
class ExcitationPlan:
    """The per-axis identification signal (peak 1) and its windows (sample slices)."""

    signal: np.ndarray
    fit: slice
    validation: slice


def excitation_plan(dt_s: float) -> ExcitationPlan:
    """Lead-in, multisine (fit), rest, pulses (validation), on steps of ``dt_s``.

    The fit window covers the multisine and the rest after it (the response's tail); the validation
    window the pulses and their final rest."""
    lead = np.zeros(round(LEAD_IN_S / dt_s))
    ms = multisine(dt_s)
    rest = np.zeros(round(REST_S / dt_s))
    pl = pulses(dt_s)
    k_ms, k_rest = lead.size, lead.size + ms.size
    k_val = k_rest + rest.size
    signal = np.concatenate([lead, ms, rest, pl, [0.0]])
    return ExcitationPlan(signal, slice(k_ms, k_val), slice(k_val, signal.size - 1))


# ----------------------------------------------------------------------------------------------
# flying the real pipeline
# ----------------------------------------------------------------------------------------------
class SilentChannel:
    """The network of a lone UAV: nothing to carry. ``broadcast`` drops the message; ``receive`` returns
    the (unused) neighbour view of the :class:`cosim.network.channel.Channel` interface."""

    def __init__(self, n: int):
        self.n = n

    def broadcast(self, t: float, q: np.ndarray, p: np.ndarray) -> None:
        """Nothing is sent."""

    def receive(self, t: float) -> NeighbourView:
        """An all-zero view sent at ``t`` (the excitation law reads none of it)."""
        zeros = np.zeros((self.n, self.n, 3))
        return NeighbourView(zeros, zeros.copy(), np.full((self.n, self.n), float(t)))


class ExcitationLaw:
    """Stands in for the formation law: a prescribed acceleration on one path axis, weak slot-tracking
    feedback on the other two (module docstring).

    Parameters
    ----------
    axis:
        Excited axis (``along``, ``cross``, ``vertical``).
    excitation_mps2:
        ``(N,)`` command on that axis at FDM step k (held beyond the end).
    dt_s:
        FDM step (s); the law is called at t = k dt_s.
    reference:
        ``reference(t) -> (q0, p0, u0)`` of the slot (:class:`cosim.control.formation.QuadraticReference`).
    feedback_rad_s:
        Bandwidth w_f of the feedback -w_f^2 e_q - 2 w_f e_p on the other axes.
    """

    def __init__(self, axis: str, excitation_mps2: np.ndarray, dt_s: float, reference,
                 feedback_rad_s: float = FEEDBACK_RAD_S):
        self.axis = AXIS_INDEX[axis]
        self.excitation = np.asarray(excitation_mps2, dtype=float)
        self.dt_s = float(dt_s)
        self.reference = reference
        self.kp, self.kd = feedback_rad_s**2, 2.0 * feedback_rad_s

    def control(self, t, q, p, q_recv, p_recv, t_send, active=None, adjacency=None) -> np.ndarray:
        """Virtual acceleration ``(n, 3)`` (m/s^2, NED); the neighbour arguments (and the link mask) are ignored.

        The path axes are :func:`cosim.control.guidance.path_axes` of each velocity, written out in plain
        floats (this runs at every FDM step, for one UAV: numpy's per-call cost would be a quarter of the
        loop's)."""
        k = min(round(t / self.dt_s), self.excitation.size - 1)
        q0, p0, u0 = (np.asarray(x, dtype=float).reshape(3).tolist() for x in self.reference(t))
        out = np.empty_like(np.asarray(q, dtype=float))
        for i, (qi, pi) in enumerate(zip(np.asarray(q).tolist(), np.asarray(p).tolist(), strict=True)):
            vn, ve, vd = pi
            h = max(math.hypot(vn, ve), 1e-9)
            v = math.sqrt(h * h + vd * vd)
            axes = ((vn / v, ve / v, vd / v), (-ve / h, vn / h, 0.0), (vd * vn / (v * h), vd * ve / (v * h), -h / v))
            eq = [qi[c] - q0[c] for c in range(3)]
            ep = [pi[c] - p0[c] for c in range(3)]
            acc = list(u0)
            for j, e in enumerate(axes):
                if j == self.axis:
                    comp = float(self.excitation[k])
                else:
                    comp = -self.kp * (eq[0] * e[0] + eq[1] * e[1] + eq[2] * e[2]) - self.kd * (
                        ep[0] * e[0] + ep[1] * e[1] + ep[2] * e[2])
                acc = [acc[c] + comp * e[c] for c in range(3)]
            out[i] = acc
        return out


@dataclass(frozen=True)
class FlightRecord:
    """One flown excitation, in the path frame (along, cross, up).

    ``command`` ``(N - 1, 3)``: the law's output at step k projected on the axes of the velocity at step
    k (what guidance received), held over the step; ``realised`` ``(N - 1, 3)``: (v[k+1] - v[k]) / dt
    projected on the axes of the mid-step velocity; ``stop`` and ``saturated`` ``(N - 1,)``: a surface at
    its stop, a guidance saturation flag, at step k.
    """

    t_s: np.ndarray
    command: np.ndarray
    realised: np.ndarray
    stop: np.ndarray
    saturated: np.ndarray


def _project(vectors: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """``(T, 3)`` NED vectors on the path axes of ``(T, 3)`` velocities -> ``(T, 3)`` (along, cross, up)."""
    _, chi, gamma = flight_angles(velocity)
    return np.stack([np.einsum("ij,ij->i", vectors, e) for e in path_axes(chi, gamma)], axis=1)


#: Rate (Hz) at which the identification flights command and record (at most the FDM rate).
SAMPLE_RATE_HZ = 120.0


class Condition:
    """One aircraft at one flight condition: builds and flies the 1-UAV scenario through the coordinator.

    Parameters
    ----------
    aircraft:
        Model folder under ``root/aircraft``.
    speed_mps, altitude_m:
        Airspeed (m/s) and altitude (m above sea level) of straight level flight north.
    flight:
        The scenario's ``[flight]`` section (a :class:`cosim.scenario.FlightConfig` or a dict);
        ``fdm_rate_hz`` and ``lag_compensation_s`` are replaced (0: the lead is not identified).
    fdm_rate_hz:
        JSBSim rate (Hz); the law and the recording run at min(fdm_rate_hz, :data:`SAMPLE_RATE_HZ`).
    root:
        Folder holding ``aircraft/``.
    """

    def __init__(self, aircraft: str, speed_mps: float, altitude_m: float, flight: dict, fdm_rate_hz: float,
                 root: Path):
        self.aircraft = aircraft
        self.speed_mps = float(speed_mps)
        self.altitude_m = float(altitude_m)
        self.flight = {**flight, "fdm_rate_hz": float(fdm_rate_hz), "lag_compensation_s": 0.0}
        self.sample_rate_hz = min(float(fdm_rate_hz), SAMPLE_RATE_HZ)
        #: the step of the signals and records (s)
        self.dt_s = 1.0 / self.sample_rate_hz
        self.root = root
        self.setup = None  # the FlightSetup of the first flight (trim, thrust envelope, speed floor)

    def scenario(self, duration_s: float):
        """The 1-UAV scenario (validated :class:`cosim.scenario.Scenario`)."""
        from cosim.scenario import scenario_from_dict

        rate = self.sample_rate_hz
        data = {
            "name": f"identify-{self.aircraft}", "seed": 0, "duration_s": float(duration_s), "model": "both",
            "agents": {"count": 1, "offsets_m": [[0.0, 0.0, 0.0]], "aircraft": self.aircraft},
            "topology": {"kind": "complete"},
            "reference": {"position_m": [0.0, 0.0, -self.altitude_m], "velocity_mps": [self.speed_mps, 0.0, 0.0]},
            "delay": {"kind": "none"},
            "initial": {"kind": "explicit", "relative_to": "slot", "positions_m": [[0.0, 0.0, 0.0]],
                        "velocities_mps": [[self.speed_mps, 0.0, 0.0]]},
            "control": {"control_rate_hz": rate},
            "network": {"broadcast_rate_hz": rate},
            "flight": self.flight,
            "integration": {"output_rate_hz": rate},
            # the excitation flies open loop: its drift from the reference is no formation error, so the
            # divergence test (which needs 2.5 windows) is kept out of the run; stall, ground and the
            # altitude floor still stop it
            "monitors": {"divergence_window_s": float(max(duration_s, 1.0))},
        }
        return scenario_from_dict(data, "identification scenario")

    def fly(self, axis: str, excitation_mps2: np.ndarray) -> FlightRecord:
        """Fly ``excitation_mps2`` ``(N,)`` on ``axis`` (one sample per step of ``dt_s``) and record it."""
        from cosim.control.formation import QuadraticReference
        from cosim.coordinator import run_fleet

        sc = self.scenario((excitation_mps2.size - 1) * self.dt_s)
        setup = self._prepare(sc)
        ref = sc.reference
        law = ExcitationLaw(axis, excitation_mps2, self.dt_s,
                            QuadraticReference(ref.position_m, ref.velocity_mps, ref.acceleration_mps2))
        setup = dataclasses.replace(setup, law=law, channel=SilentChannel(1))
        try:
            traj, status = run_fleet(setup)
        finally:
            setup.close()
        if self.setup is None:
            self.setup = setup
        if status.kind != "completed":
            raise FlightSetupError(f"identification flight ({axis} axis) of '{self.aircraft}' at "
                                   f"{self.speed_mps:g} m/s, {self.altitude_m:g} m: {status.kind} at "
                                   f"t = {status.time_s} s ({status.reason})")
        return self._record(traj)

    def _record(self, traj) -> FlightRecord:
        p, u, ch = traj.p[:, 0], traj.u[:, 0], traj.channels
        realised = _project((p[1:] - p[:-1]) / self.dt_s, 0.5 * (p[1:] + p[:-1]))
        command = _project(u, p)[:-1]
        surf = np.stack([np.abs(ch[name][:, 0]) for name in ("aileron", "elevator", "rudder")], axis=1)
        thr = ch["throttle"][:, 0]
        stop = (surf >= STOP_FRACTION).any(axis=1) | (thr >= STOP_FRACTION) | (thr <= 1.0 - STOP_FRACTION)
        sat = np.zeros(p.shape[0], dtype=bool)
        for name in ("sat_bank", "sat_load", "sat_thrust", "sat_speed"):
            sat |= ch[name][:, 0] > 0.5
        return FlightRecord(traj.t[:-1], command, realised, stop[:-1], sat[:-1])

    def _prepare(self, scenario):
        """:func:`cosim.coordinator.prepare`; an initial state it rejects (below stall, untrimmable) is
        this condition's speed that is wrong."""
        from cosim.coordinator import prepare

        try:
            return prepare(scenario, self.root)
        except InputError as exc:
            if exc.field != "initial":
                raise
            raise InputError("speed_mps", self.speed_mps,
                             f"{exc.allowed} (straight level flight at {self.altitude_m:g} m)") from None

    def prepare(self) -> None:
        """Trim once (no flight) to learn the trim, the thrust envelope and the guidance limits."""
        if self.setup is not None:
            return
        setup = self._prepare(self.scenario(1.0))
        setup.close()
        self.setup = setup
