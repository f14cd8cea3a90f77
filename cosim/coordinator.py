"""The lockstep co-simulation: N JSBSim aircraft, one network, one formation law.

The inner loops (bank, normal force, sideslip, airspeed rate) are the aircraft model's own JSBSim
autopilot system and run inside ``FGFDMExec.run()`` every FDM step (``flight.fdm_rate_hz``). Python
touches the fleet only at events, the FDM steps k (t = k dt) where something happens::

    fleet.advance(k - k_last)                  every aircraft flies the steps in between (inner loops inside;
                                               one aircraft after the other: they meet only here)
    read the fleet (shared NED frame)          -> q, p (n, 3), the flight channels, the autopilot's measurements
    every broadcast tick: channel.broadcast(t, q, p)
    every control tick:   u = law(t, q^, p^, channel.receive(t))  (held between ticks: zero-order hold;
                          q^, p^ the lag-compensated own state, see below; per link, O(links), when
                          the channel is ideal and fault-free: channel.receive_links, law.control_links)
                          guidance(u, measurements) -> wind-axis bank mu, lift L, thrust T, airspeed rate
                          -> the autopilot's targets (held until the next control tick)
    every output sample: record, then the per-sample checks (non-finite, ground, altitude floor, stall,
                          the monitors' divergence, envelope and separation tests); a check that fails
                          ends the run there

The fleet is an adapter (:mod:`cosim.flight.fleet`): :class:`~cosim.flight.fleet.JsbsimFleet` for JSBSim
aircraft with their JSBSim autopilot (in this process, or in shards of worker processes), or
:class:`~cosim.flight.fleet.PythonAutopilotFleet` for the Python reference autopilot and for stand-in
aircraft (tests), whose autopilots run in Python once per FDM step inside ``advance``. Guidance reads
what the autopilot measures (airspeed, angle of attack and sideslip from its measurement layer, its drag
estimate from a drag polar fitted to trimmed flights), never the FDM's forces; the recorded state
channels are the FDM's truth. The ``aileron`` ... ``throttle`` channels are the autopilot's commands at
the sample, ``stop_*`` flag a command at its stop.

:func:`fly` validates the scenario for flight, trims every aircraft at its initial state, flies the
fleet and runs the ideal reference (:func:`cosim.reference.simulator.simulate_scenario`) from the
fleet's *trimmed* initial states with the *same* delay realisation (one delay process, built from
``scenario.rng("delay")``, serves both). Both are sampled on ``integration.output_times``; the
JSBSim samples are taken at the nearest FDM step. ``Trajectory.u`` of the JSBSim run is the law's output
as commanded (held between control ticks, evaluated at the lag-compensated own state). The network
and the reference share the scenario's history before t = 0 (``initial.history``: straight flight by
default, or the constant initial state; see :mod:`cosim.network.channel` and
:mod:`cosim.reference.simulator`), so both runs see the same start-up.

Thrust limit. Guidance clips the thrust command to [0, T_max], T_max the aircraft's full-throttle
thrust at the propeller's axial airspeed V cos(alpha) cos(beta), measured once per model and altitude
bin in a JSBSim wind tunnel (:func:`cosim.flight.performance.full_throttle_thrust`, cached per process).
``cmd_thrust_n`` records the clipped command sent to the autopilot, ``demand_thrust_n`` the unclipped
demand; a demand above T_max is a full-throttle command (the autopilot's throttle goes to its stop).
``sat_thrust`` is set when the command is clipped or the throttle sits at a stop while the thrust lags
the command. The autopilot's speed loop gets the thrust as a throttle feedforward (through the measured
thrust map) and the along-track acceleration it gives as an airspeed-rate target.

Inner-loop lag compensation (``flight.lag_compensation_s``, default 0.1 s). Guidance + autopilot + airframe
realise the commanded acceleration with an equivalent lag of about 0.2 s on all three axes (measured with
sinusoidal commands at 2-4 rad/s on the Aerosonde at 20 m/s), and the paper's gains put the formation loop's
crossover near gamma (deg + alpha) = 3 rad/s. The law can therefore be fed the own state predicted by tau:
``qbar + tau pbar`` and ``pbar + tau (a - u0)`` with the measured acceleration a (the shared-frame velocity
differenced over the FDM step before the control tick). For the own terms of the law, -k (1 + gamma s)(1 + tau
s), this is a lead that cancels a first-order lag 1 / (1 + tau s) exactly; neighbour data are used as
received, and the steady state is unchanged (pbar = 0, a = u0 there). Measured (3 UAVs, paper's graph and
gains): with an earlier, slower bank loop (0.47 s lag) the delayed fleet limit-cycled without it and converged
with tau = 0.2 s; with the current autopilot the shipped scenarios converge for tau in [0, 0.15] s, a small
lead still damps the constant 0.7 s delay case better (residual 0.03 m at tau = 0 vs 0.006 m at 0.1 s after 40
s), and tau >= 0.2 s excites a 4-5 rad/s lateral oscillation (the lead amplifies where the inner loops are no
longer first order). Hence 0.1 s.

A diverged run stops with ``Status(kind="diverged")`` and keeps every sample up to and including the event's
(later samples NaN); an exception mid-run gives ``Status(kind="failed")`` with the data computed so far. Input
problems (unknown aircraft, initial speed below stall, untrimmable state, UAVs closer than the safety
distance, rates) raise :class:`cosim.errors.InputError` before any aircraft flies.
"""

from __future__ import annotations

import math
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cosim.control.formation import FormationLaw
from cosim.control.guidance import Guidance, GuidanceLimits
from cosim.errors import FlightSetupError, InputError
from cosim.monitors import Guard, first_non_finite, stall_samples
from cosim.network.channel import Channel
from cosim.network.delay import make_delay
from cosim.network.faults import FaultTimeline
from cosim.results import RunResult, Status, Trajectory
from cosim.scenario import closest_pair

#: Project root holding ``aircraft/`` (models are loaded from there, never from site-packages).
PROJECT_ROOT = Path(__file__).resolve().parent.parent

#: Trajectory channels recorded for the JSBSim run, each ``(T, n)``.
STATE_CHANNELS = (
    "airspeed_mps", "course_rad", "flight_path_rad", "bank_rad", "roll_rad", "pitch_rad", "heading_rad",
    "alpha_rad", "beta_rad", "lift_n", "drag_n", "thrust_n", "mass_kg",
)
#: The air at each aircraft: ground speed ``|p|`` (m/s, 3-D, beside the airspeed of STATE_CHANNELS) and the
#: wind there (m/s, NED: steady, gusts and turbulence, as JSBSim flies it; NaN for fleets that cannot say).
WIND_CHANNELS = ("ground_speed_mps", "wind_n_mps", "wind_e_mps", "wind_d_mps")
#: ``cmd_thrust_n`` is the thrust sent to the autopilot (clipped to the full-throttle envelope and 0);
#: ``demand_thrust_n`` the unclipped along-track demand of the guidance.
#: ``aileron`` ... ``throttle`` are the inner loops' normalised commands at the sample.
SURFACE_CHANNELS = ("aileron", "elevator", "rudder", "throttle")
COMMAND_CHANNELS = ("cmd_bank_rad", "cmd_lift_n", "cmd_thrust_n", "demand_thrust_n", *SURFACE_CHANNELS)
#: ``sat_*``: guidance clipped that command (or the throttle sat at a stop while the thrust lagged);
#: ``stop_*``: that surface's command sits at a stop (+-1; the throttle at 0 or 1).
FLAG_CHANNELS = ("sat_bank", "sat_load", "sat_thrust", "sat_speed", *(f"stop_{s}" for s in SURFACE_CHANNELS))

#: Guidance speed floor and load-factor ceiling as multiples of the 1-g stall speed V_s1 (the floor
#: keeps a 10 % speed margin; the ceiling keeps lift 10 % below CL_max: n <= (V / (1.05 V_s1))^2).
MIN_SPEED_STALL_FACTOR = 1.1
LOAD_STALL_FACTOR = 1.05


@dataclass(frozen=True)
class FlightSetup:
    """What :func:`prepare` built: everything the loop needs, before anything has flown.

    ``fleet`` is the adapter the loop steps, reads and commands (:mod:`cosim.flight.fleet`); ``aircraft``
    and ``autopilots`` are the in-process aircraft and Python autopilots behind it (empty when the fleet
    flies in worker processes, or for the JSBSim autopilot). :meth:`close` releases the fleet.
    """

    scenario: Any
    aircraft: list
    autopilots: list
    law: FormationLaw
    guidance: Guidance
    channel: Channel
    delay: Any
    q0: np.ndarray  # (n, 3) initial positions (m, NED), the fleet's first read
    p0: np.ndarray  # (n, 3) initial velocities (m/s, NED)
    stall_speed_mps: np.ndarray  # (n,) 1-g stall speed at the initial altitude
    min_speed_mps: np.ndarray  # (n,) guidance speed floor
    max_speed_mps: np.ndarray | None
    thrust_envelopes: list  # (n,) ThrustEnvelope at each aircraft's initial altitude
    fleet: Any = None

    def close(self) -> None:
        """Release the fleet (its JSBSim instances, or its worker processes); safe to call twice."""
        if self.fleet is not None:
            self.fleet.close()
        for ac in self.aircraft:
            ac.close()


# ----------------------------------------------------------------------------------------------
# validation and setup
# ----------------------------------------------------------------------------------------------
def check_flight_inputs(scenario, root: Path = PROJECT_ROOT) -> tuple[np.ndarray, np.ndarray]:
    """Checks before any aircraft flies; returns the initial state ``(q, p)``, each ``(n, 3)``.

    The model exists, the rates fit the FDM rate, the initial states keep the safety distance and the
    altitude floor and are flyable, and the reference is flyable by the model over the whole run
    (:mod:`cosim.flight.envelope`: a few cached trims, the only JSBSim use).
    """
    fl = scenario.flight
    name = scenario.agents.aircraft
    model_dir = root / "aircraft" / name
    if not (model_dir / f"{name}.xml").is_file():
        known = sorted(p.name for p in (root / "aircraft").iterdir() if (p / f"{p.name}.xml").is_file())
        raise InputError("agents.aircraft", name, f"must be a model folder under aircraft/ (known: {known})")
    for key, rate in (("control.control_rate_hz", scenario.control.control_rate_hz),
                      ("network.broadcast_rate_hz", scenario.network.broadcast_rate_hz),
                      ("integration.output_rate_hz", scenario.integration.output_rate_hz)):
        if rate > fl.fdm_rate_hz:
            raise InputError(key, rate, f"must not exceed flight.fdm_rate_hz = {fl.fdm_rate_hz}")
    q, p = scenario.initial_state()
    n = q.shape[0]
    if n > 1 and fl.safety_distance_m > 0:
        i, j, dist = closest_pair(q)
        if dist < fl.safety_distance_m:
            raise InputError("initial", f"UAVs {i + 1} and {j + 1} start {dist:.2f} m apart",
                             f"initial separation must be at least flight.safety_distance_m = {fl.safety_distance_m}")
    altitude = -q[:, 2]
    if np.any(altitude < fl.min_altitude_m):
        i = int(np.argmin(altitude))
        raise InputError("initial", f"UAV {i + 1} starts at {altitude[i]:.1f} m",
                         f"initial altitude must be above flight.min_altitude_m = {fl.min_altitude_m}")
    if fl.min_speed_mps is not None and fl.max_speed_mps is not None and fl.min_speed_mps >= fl.max_speed_mps:
        raise InputError("flight.min_speed_mps", fl.min_speed_mps,
                         f"must be below flight.max_speed_mps = {fl.max_speed_mps}")
    speed = np.linalg.norm(p, axis=1)
    if np.any(speed <= 0):
        raise InputError("initial", "a UAV starts at zero speed", "fixed-wing aircraft need an airspeed above stall")
    from cosim.flight import Aircraft  # the package name: the real model even where tests stub the module's
    from cosim.flight.envelope import check_initial_speeds, check_reference_envelope

    Aircraft(name, dt_s=1.0 / fl.fdm_rate_hz, root=root)  # checks the FDM step; no JSBSim instance yet
    check_initial_speeds(scenario, root, q, p)
    check_reference_envelope(scenario, root)
    return q, p


def stall_alpha_rad(model: str, root: Path = PROJECT_ROOT) -> float:
    """Angle of attack (rad) of the maximum of the model's lift table ``aero/coefficient/CL_alpha``
    (within +-40 deg); +inf when the model has no such table (the alpha test is then skipped)."""
    import xml.etree.ElementTree as ET

    tree = ET.parse(root / "aircraft" / model / f"{model}.xml").getroot()
    for fn in tree.iter("function"):
        if fn.get("name", "").startswith("aero/coefficient/CL_alpha"):
            data = fn.find(".//tableData")
            if data is not None and data.text:
                vals = np.array(data.text.split(), dtype=float).reshape(-1, 2)
                vals = vals[np.abs(vals[:, 0]) <= np.deg2rad(40.0)]
                return float(vals[np.argmax(vals[:, 1]), 0])
    return math.inf


def prepare(scenario, root: Path = PROJECT_ROOT, autopilot: str = "jsbsim") -> FlightSetup:
    """Validate, build the network and the law, create and trim every aircraft and engage its autopilot.

    ``autopilot``: ``"jsbsim"``, the model's JSBSim autopilot system (:class:`cosim.flight.fleet.JsbsimFleet`,
    Python at the control rate); ``"python"``, the Python reference autopilot updated every FDM step
    (:class:`cosim.flight.fleet.PythonAutopilotFleet`, also the path of stand-in aircraft that are not
    :class:`~cosim.flight.aircraft.Aircraft`). With ``flight.workers`` (or its default, see
    :func:`cosim.flight.shards.resolve_workers`) above 1 the JSBSim fleet is created, trimmed and engaged
    in worker processes (:class:`cosim.flight.shards.ShardedBackend`) and ``aircraft`` stays empty.
    Nothing flies yet; ``q0``, ``p0`` are the fleet's first read. Call :meth:`FlightSetup.close` when done.
    """
    from cosim.flight import aircraft as ac_mod
    from cosim.flight.autopilot import AutopilotParams
    from cosim.flight.environment import MeanWind, aircraft_seeds, environment_specs
    from cosim.flight.frames import LocalFrame

    if autopilot not in ("jsbsim", "python"):
        raise InputError("autopilot", autopilot, "'jsbsim' or 'python'")
    q_init, p_init = check_flight_inputs(scenario, root)
    fl = scenario.flight
    n = scenario.agents.count
    dt = 1.0 / fl.fdm_rate_hz
    frame = LocalFrame(fl.origin_latitude_deg, fl.origin_longitude_deg, 0.0)
    topology = scenario.build_topology()
    timeline = FaultTimeline.from_scenario(scenario)  # the delay process covers every planned graph's links
    delay = make_delay(scenario.delay, timeline.union_links, scenario.rng("delay"))
    channel = Channel.from_scenario(scenario, topology.adjacency, delay, timeline)
    law = FormationLaw.from_scenario(scenario)
    params = AutopilotParams(max_bank_rad=float(np.deg2rad(fl.max_bank_deg)))

    aircraft: list = []
    autopilots: list = []
    fleet = None
    seeds = aircraft_seeds(scenario.seed, n)[:, 0]  # simulation/randomseed (cosim.flight.environment)
    specs = environment_specs(scenario)
    mean_wind = MeanWind(scenario.environment)
    wind0 = None if mean_wind.still else mean_wind(-q_init[:, 2])  # the steady wind at each start
    workers = 1
    from cosim.flight import Aircraft as RealAircraft  # the package-level name: see cosim.flight.fleet

    if autopilot == "jsbsim" and ac_mod.Aircraft is RealAircraft:  # stand-ins fly in this process
        from cosim.flight.shards import resolve_workers

        workers = resolve_workers(fl.workers, n)
    try:
        if workers > 1:
            fleet, stall, envelopes = _sharded_fleet(scenario, root, frame, dt, seeds, q_init, p_init, params, workers,
                                                     wind0, specs)
        else:
            for i in range(n):
                aircraft.append(ac_mod.Aircraft(scenario.agents.aircraft, frame, dt, root, int(seeds[i])))
            states = [_start(ac, i, q_init[i], p_init[i], None if wind0 is None else wind0[i])
                      for i, ac in enumerate(aircraft)]
            # 1-g stall speed at each aircraft's initial air density
            stall = np.array([ac.stall_speed_mps(1.0) for ac in aircraft])
            envelopes = [ac.thrust_envelope() for ac in aircraft]
            fleet, autopilots = _fleet(aircraft, states, params, dt, autopilot)
            _configure_air(aircraft, specs, autopilot)
        first = fleet.read()
    except BaseException:
        if fleet is not None:
            fleet.close()
        for ac in aircraft:
            ac.close()
        raise
    fl_min, fl_max = fl.min_speed_mps, fl.max_speed_mps
    min_speed = np.full(n, fl_min) if fl_min is not None else MIN_SPEED_STALL_FACTOR * stall
    max_speed = None if fl_max is None else np.full(n, fl_max)
    # The thrust ceiling is the measured full-throttle envelope T_max(V cos alpha), evaluated every control
    # tick (module docstring); the static limit stays infinite.
    guidance = Guidance(GuidanceLimits.from_flight(fl))
    return FlightSetup(scenario, aircraft, autopilots, law, guidance, channel, delay, first.q.copy(),
                       first.p.copy(), stall, min_speed, max_speed, envelopes, fleet)


def _start(ac, i: int, position, velocity, wind=None):
    """``ac.start`` (in the steady ``wind`` at its start, m/s NED, if any) with its input problems reported
    against the scenario's initial state of UAV ``i + 1``."""
    try:
        return ac.start(position, velocity) if wind is None else ac.start(position, velocity, wind)
    except (InputError, FlightSetupError) as exc:
        raise _start_error(i, position, velocity, exc) from None


def _configure_air(aircraft: list, specs: list, autopilot: str) -> None:
    """Apply each aircraft's :class:`~cosim.flight.environment.AircraftEnvironment` (wind, turbulence, gusts,
    seeds; then the autopilot's sensor layer) after its autopilot is engaged, before it flies."""
    from cosim.flight.environment import configure

    for ac, spec in zip(aircraft, specs, strict=True):
        if spec is not None:
            configure(ac, spec, jsbsim_autopilot=autopilot == "jsbsim")


def _start_error(i: int, position, velocity, exc: Exception) -> InputError:
    where = f"UAV {i + 1} at {np.round(position, 1).tolist()} m, {np.round(velocity, 2).tolist()} m/s"
    if isinstance(exc, InputError):  # e.g. below the stall speed at that altitude
        return InputError("initial", where, exc.allowed)
    return InputError("initial", where, f"must be a trimmable flight state ({exc})")


def _fleet(aircraft: list, states: list, params, dt: float, autopilot: str):
    """The fleet adapter for started ``aircraft`` and the Python autopilots behind it (module docstring)."""
    from cosim.flight import autopilot as ap_mod
    from cosim.flight.fleet import JsbsimFleet, LocalShard, PythonAutopilotFleet

    if autopilot == "jsbsim" and JsbsimFleet.supports(aircraft):
        for ac in aircraft:
            ap_mod.JsbsimAutopilot(params).engage(ac)
        altitudes = [ac.state().altitude_m for ac in aircraft]
        masses = [ac.trim.mass_kg for ac in aircraft]
        return _jsbsim_fleet(LocalShard(aircraft), aircraft[0].model, aircraft[0].root, aircraft[0].frame, dt,
                             altitudes, masses), []
    autopilots = []
    for ac, st in zip(aircraft, states, strict=True):
        ap = ap_mod.Autopilot(params, dt)
        ap.reset(st, ac.trim)
        autopilots.append(ap)
    return PythonAutopilotFleet(aircraft, autopilots, dt), autopilots


def _jsbsim_fleet(backend, model: str, root: Path, frame, dt: float, altitudes, masses):
    """A :class:`~cosim.flight.fleet.JsbsimFleet` over ``backend`` with each agent's measured drag polar and
    thrust map at its initial altitude."""
    from cosim.flight.aircraft import frame_constants
    from cosim.flight.fleet import JsbsimFleet
    from cosim.flight.performance import FleetDragPolar, FleetThrustMap, drag_polar, thrust_map

    polars = FleetDragPolar([drag_polar(model, root, alt) for alt in altitudes])
    maps = FleetThrustMap([thrust_map(model, root, alt) for alt in altitudes])
    return JsbsimFleet(backend, *frame_constants(frame), dt, polars, maps, np.asarray(masses, dtype=float))


def _sharded_fleet(scenario, root: Path, frame, dt: float, seeds, q_init, p_init, params, workers: int,
                   wind0=None, specs=None):
    """``(fleet, stall speeds (n,), thrust envelopes)`` with the aircraft in ``workers`` worker processes."""
    from cosim.flight.performance import full_throttle_thrust
    from cosim.flight.shards import ShardedBackend

    model = scenario.agents.aircraft
    backend = ShardedBackend(model, frame, dt, root, seeds, q_init, p_init, params, workers, wind0, specs)
    if backend.errors:
        i, exc = min(backend.errors, key=lambda e: e[0])
        raise _start_error(i, q_init[i], p_init[i], exc)
    try:
        stall, altitudes, masses = backend.info.T
        envelopes = [full_throttle_thrust(model, root, alt) for alt in altitudes]
        return _jsbsim_fleet(backend, model, root, frame, dt, altitudes, masses), stall.copy(), envelopes
    except BaseException:
        backend.close()
        raise


# ----------------------------------------------------------------------------------------------
# the loop
# ----------------------------------------------------------------------------------------------
class _Recorder:
    """Output-grid arrays, NaN-filled so that samples after an early stop stay NaN."""

    def __init__(self, t_out: np.ndarray, n: int):
        shape = (len(t_out), n)
        self.t = t_out
        self.q = np.full((*shape, 3), np.nan)
        self.p = np.full((*shape, 3), np.nan)
        self.u = np.full((*shape, 3), np.nan)
        self.ch = {name: np.full(shape, np.nan)
                   for name in (*STATE_CHANNELS, *WIND_CHANNELS, *COMMAND_CHANNELS, *FLAG_CHANNELS)}

    def store(self, j: int, q: np.ndarray, p: np.ndarray, u: np.ndarray, channels: dict[str, np.ndarray]) -> None:
        self.q[j], self.p[j], self.u[j] = q, p, u
        for name, values in channels.items():
            self.ch[name][j] = values

    def trajectory(self) -> Trajectory:
        return Trajectory(self.t, self.q, self.p, self.u, self.ch)


def _ticks(rate_hz: float, fdm_rate_hz: float, n_steps: int) -> np.ndarray:
    """Boolean ``(n_steps + 1,)``: the FDM steps at which an event of ``rate_hz`` falls (nearest step)."""
    ratio = fdm_rate_hz / rate_hz
    k = np.unique(np.round(np.arange(0, n_steps / ratio + 1e-9) * ratio).astype(int))
    mask = np.zeros(n_steps + 1, dtype=bool)
    mask[k[k <= n_steps]] = True
    return mask


def _output_index(t_out: np.ndarray, fdm_rate_hz: float, n_steps: int) -> np.ndarray:
    """``(n_steps + 1,)``: the output sample each FDM step writes (the step nearest its time), -1 for none."""
    out_step = np.round(t_out * fdm_rate_hz).astype(int)
    index = np.full(n_steps + 1, -1)
    index[out_step[out_step <= n_steps]] = np.nonzero(out_step <= n_steps)[0]
    return index


class _Progress:
    def __init__(self, enabled: bool, total_s: float, label: str):
        self.bar = None
        if enabled:
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

            self.bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(),
                                TextColumn("{task.completed:.1f}/{task.total:.0f} s sim"),
                                TimeElapsedColumn(), TimeRemainingColumn(), transient=False)
            self.bar.start()
            self.task = self.bar.add_task(label, total=total_s)

    def update(self, t: float) -> None:
        if self.bar is not None:
            self.bar.update(self.task, completed=t)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def run_fleet(setup: FlightSetup, progress: bool = False) -> tuple[Trajectory, Status]:
    """Fly the prepared fleet for ``scenario.duration_s``; returns the JSBSim trajectory and status.

    The loop visits only the FDM steps where something happens (a broadcast, a control tick, an output
    sample) and lets the fleet fly the steps in between (``fleet.advance``): the inner loops run inside
    the fleet every step, Python at the events.
    """
    from cosim.flight.performance import FleetThrustEnvelope

    sc = setup.scenario
    fl = sc.flight
    n = sc.agents.count
    dt = 1.0 / fl.fdm_rate_hz
    n_steps = round(sc.duration_s * fl.fdm_rate_hz)
    t_out = sc.integration.output_times(sc.duration_s)
    out_index = _output_index(t_out, fl.fdm_rate_hz, n_steps)
    bcast = set(np.nonzero(_ticks(sc.network.broadcast_rate_hz, fl.fdm_rate_hz, n_steps))[0].tolist())
    ctrl = set(np.nonzero(_ticks(sc.control.control_rate_hz, fl.fdm_rate_hz, n_steps))[0].tolist())
    nav = _Navigation(sc, setup.q0, setup.p0, fl.fdm_rate_hz, n_steps)
    events = sorted(bcast | ctrl | set(np.nonzero(out_index >= 0)[0].tolist()) | nav.fixes)
    rec = _Recorder(t_out, n)
    fleet, channel = setup.fleet, setup.channel
    stall_count = np.zeros(n, dtype=int)
    stall_limit = stall_samples(sc)
    stall_alpha = np.full(n, stall_alpha_rad(sc.agents.aircraft))
    vs1 = setup.stall_speed_mps
    loop = _Guide(setup, FleetThrustEnvelope(setup.thrust_envelopes))
    u = np.zeros((n, 3))
    cmd = None
    status = Status("completed", time_s=float(sc.duration_s))
    guard = Guard(sc, t_out, "jsbsim")
    bar = _Progress(progress, sc.duration_s, sc.name)
    k = done = 0
    try:
        for k in events:
            fleet.advance(k - done)
            done = k
            t = k * dt
            j = int(out_index[k]) if out_index[k] >= 0 else None
            s = fleet.read(full=j is not None)
            q, p = s.q, s.p  # the truth: recorded and judged
            qm, pm = nav.measure(k, t, q, p, k in bcast or k in ctrl)  # what the law and the network see
            if k in bcast:
                channel.broadcast(t, qm, pm)
            if k in ctrl:
                u = loop.law_output(t, k, qm, pm, s.acc)
                cmd, targets = loop.targets(u, qm, pm, s)
                fleet.command(targets)
            if j is not None:  # the output sample: record it, then the per-sample checks (the one call site)
                rec.store(j, q, p, u, _sample_channels(s, cmd))
                bar.update(t)
                vals = s.x[:, 6:19]
                stop = _divergence(sc, t, q, p, vals, s.on_ground, vals[:, 0], vals[:, 7], s.x[:, 19], vs1,
                                   stall_alpha, stall_count, stall_limit)
                if stop is None:
                    event = guard.check(j, q, p, vals[:, 0])  # divergence, envelope, separation (cosim.monitors)
                    stop = None if event is None else _guard_stop(event)
                if stop is not None:
                    status = stop
                    break
    except KeyboardInterrupt:  # a user's Ctrl-C: keep what was computed
        status = Status("interrupted", reason="interrupted by the user", time_s=float(k * dt),
                        advice="the data up to the interruption are kept")
    except Exception as exc:  # keep what was computed; say what broke (and where)
        where = traceback.extract_tb(exc.__traceback__)[-1]
        status = Status("failed", reason=f"{type(exc).__name__}: {exc} (at {Path(where.filename).name}:{where.lineno})",
                        time_s=float(k * dt),
                        advice="this is a bug or a model failure; the data up to the failure are kept")
    finally:
        bar.close()
    return rec.trajectory(), status


class _Navigation:
    """What the law and the network see: the truth, or with ``[sensors.gnss]`` the navigation solution of
    :class:`cosim.flight.sensors.Gnss` (fixes at :attr:`fixes`, FDM steps)."""

    def __init__(self, sc, q0: np.ndarray, p0: np.ndarray, fdm_rate_hz: float, n_steps: int):
        from cosim.flight.sensors import Gnss

        self.gnss = Gnss.from_scenario(sc)
        self.fixes: set[int] = set()
        if self.gnss is not None:
            self.fixes = set(np.nonzero(self.gnss.fix_steps(fdm_rate_hz, n_steps))[0].tolist())
            self.gnss.start(q0, p0)

    def measure(self, k: int, t: float, q: np.ndarray, p: np.ndarray, needed: bool) -> tuple[np.ndarray, np.ndarray]:
        """The measured ``(q, p)`` at FDM step ``k`` (time ``t``) from the true ``(q, p)``; ``needed``: the
        law or the network reads it now (otherwise only a fix is taken)."""
        if self.gnss is None:
            return q, p
        if k in self.fixes:
            self.gnss.fix(t, q, p)
        return self.gnss.solution(t) if needed else (q, p)


class _Guide:
    """The control tick: the law on the lag-compensated own state, then guidance -> the inner loops' targets."""

    def __init__(self, setup: FlightSetup, max_thrust):
        from cosim.flight.environment import MeanWind

        sc = setup.scenario
        self.sc, self.setup, self.max_thrust = sc, setup, max_thrust
        self.wind = MeanWind(sc.environment)
        self.lead = float(sc.flight.lag_compensation_s)
        self.acc0 = np.broadcast_to(sc.reference_state(0.0)[2], (sc.agents.count, 3))
        self.inv_vs_load2 = 1.0 / (LOAD_STALL_FACTOR * setup.stall_speed_mps) ** 2  # n_max = (V / (1.05 V_s1))^2
        # the O(links) path of the channel and the law when both list the same links (the O(n^2) view was a
        # quarter of a 100-UAV run's Python)
        ch, law = setup.channel, setup.law
        self.per_link = (hasattr(ch, "receive_links") and hasattr(law, "control_links")
                         and np.array_equal(ch.link_rows, law.link_rows)
                         and np.array_equal(ch.link_cols, law.link_cols))

    def law_output(self, t: float, k: int, q: np.ndarray, p: np.ndarray, acc: np.ndarray) -> np.ndarray:
        """``u`` ``(n, 3)`` (m/s^2) for the channel's view at ``t``; ``acc`` the realised acceleration."""
        channel, law = self.setup.channel, self.setup.law
        links = channel.receive_links(t) if self.per_link else None
        view = channel.receive(t) if links is None else None
        if self.lead > 0:  # inner-loop lag compensation (module docstring)
            _, p_ref, u_ref = self.sc.reference_state(t)
            a = acc if k > 0 else self.acc0
            q, p = q + self.lead * (p - p_ref), p + self.lead * (a - u_ref)
        if links is not None:
            return law.control_links(t, q, p, links.q, links.p, links.send_time, links.active)
        return law.control(t, q, p, view.q, view.p, view.send_time, view.active, view.adjacency)

    def targets(self, u: np.ndarray, q: np.ndarray, p: np.ndarray, s):
        """Guidance on what the aircraft measure (``q``, ``p`` the navigation solution, ``s`` the fleet's read
        with the autopilot's measurements): ``(GuidanceCommand, Targets)``. The point-mass inversion runs in the
        air-relative path frame, ``p - W(h)`` with the mean wind W at the measured altitude
        (:mod:`cosim.control.guidance`); in still air that is ``p`` itself."""
        from cosim.flight.fleet import Targets

        setup = self.setup
        airspeed, alpha, beta, drag = s.sensed.T
        axial = airspeed * np.cos(alpha) * np.cos(beta)  # the propeller's inflow
        t_max = self.max_thrust(axial)
        air = p if self.wind.still else p - self.wind(-q[:, 2])
        cmd = setup.guidance.command(u, air, drag, s.mass_kg, max_load_factor=airspeed * airspeed * self.inv_vs_load2,
                                     max_thrust_n=t_max, min_speed_mps=setup.min_speed_mps,
                                     max_speed_mps=setup.max_speed_mps, alpha_rad=alpha,
                                     track_velocity_ned=None if self.wind.still else p)
        # A demand above the envelope is a full-throttle command (a thrust loop fed T_max would only creep
        # towards the stop).
        full = cmd.demand_thrust_n > t_max
        return cmd, Targets(cmd.bank_rad, cmd.lift_n, cmd.thrust_n, cmd.accel_along_mps2, full, alpha, axial)


def _sample_channels(s, cmd) -> dict[str, np.ndarray]:
    """The recorded channels of one sample, each ``(n,)``: state, commands held since the last control tick,
    saturation and surface-stop flags."""
    ch = {name: s.x[:, 6 + c] for c, name in enumerate(STATE_CHANNELS)}
    ch["ground_speed_mps"] = np.linalg.norm(s.p, axis=1)
    if s.wind is not None:
        ch["wind_n_mps"], ch["wind_e_mps"], ch["wind_d_mps"] = s.wind.T
    thr, thrust = s.surfaces[:, 3], ch["thrust_n"]
    ch.update(cmd_bank_rad=cmd.bank_rad, cmd_lift_n=cmd.lift_n, cmd_thrust_n=cmd.thrust_n,
              demand_thrust_n=cmd.demand_thrust_n, sat_bank=cmd.sat_bank, sat_load=cmd.sat_load,
              sat_speed=cmd.sat_speed,
              # clipped to the envelope (guidance), or the throttle at a stop while the thrust still lags the
              # command (propeller spin-up, throttle rate limit)
              sat_thrust=(cmd.sat_thrust | ((thr >= 1.0) & (cmd.thrust_n > thrust))
                          | ((thr <= 0.0) & (cmd.thrust_n < thrust))))
    for c, name in enumerate(SURFACE_CHANNELS):
        ch[name] = s.surfaces[:, c]
        ch[f"stop_{name}"] = (thr >= 1.0) | (thr <= 0.0) if name == "throttle" else np.abs(s.surfaces[:, c]) >= 1.0
    return ch



def _divergence(sc, t, q, p, vals, states, airspeed, alpha, load, vs1, stall_alpha, stall_count,
                stall_limit) -> Status | None:
    """A :class:`Status` if any aircraft has left the flyable envelope at time ``t``, else None.

    ``states``: the aircraft states (objects with ``on_ground``) or directly the ``(n,)`` on-ground flags.
    """
    fl = sc.flight
    if isinstance(states, np.ndarray):
        ground = states
    else:
        ground = np.array([bool(s.on_ground) for s in states])
    v_stall = vs1 * np.sqrt(np.maximum(load, 0.0))
    stalled = (airspeed < v_stall) | (alpha > stall_alpha)
    stall_count[:] = np.where(stalled, stall_count + 1, 0)
    # fast path (every FDM step): one reduction per condition. A NaN or inf anywhere makes the sum
    # non-finite; a finite state whose sum overflows merely takes the full checks below.
    if (math.isfinite(float(vals.sum()) + float(q.sum()) + float(p.sum()))
            and not ground.any() and -q[:, 2].max() >= fl.min_altitude_m
            and stall_count.max() < stall_limit):
        return None
    i = first_non_finite(q, p, vals)
    if i is not None:
        return _stop("non_finite", t, i, f"non-finite state of UAV {i + 1}",
                     "the flight model blew up; try a smaller flight.fdm_rate_hz step or gentler gains")
    if ground.any():
        i = int(np.nonzero(ground)[0][0])
        return _stop("ground", t, i, f"ground contact of UAV {i + 1}",
                     "start higher (reference.position_m) or limit the descent (flight.min_load_factor)")
    altitude = -q[:, 2]
    low = altitude < fl.min_altitude_m
    if low.any():
        i = int(np.nonzero(low)[0][0])
        return _stop("altitude_floor", t, i, f"UAV {i + 1} at {altitude[i]:.1f} m, below flight.min_altitude_m = "
                     f"{fl.min_altitude_m} m", "start higher or reduce the vertical gains / formation offsets in down",
                     {"altitude_m": float(altitude[i])})
    if np.any(stall_count >= stall_limit):
        i = int(np.argmax(stall_count))
        why = (f"airspeed {airspeed[i]:.1f} m/s below the stall speed {v_stall[i]:.1f} m/s at n = {load[i]:.2f}"
               if airspeed[i] < v_stall[i] else (f"alpha {np.rad2deg(alpha[i]):.1f} deg beyond the stall alpha "
                                       f"{np.rad2deg(stall_alpha[i]):.1f} deg"))
        # the event is timed at the stall's start, as the point masses' (cosim.monitors.Guard); the flight
        # stops at its confirmation, STALL_PERSISTENCE_S later
        since = round(t - (int(stall_count[i]) - 1) / sc.integration.output_rate_hz, 9)
        return _stop("stall", t, i, f"stall of UAV {i + 1}: {why} since {since:.2f} s",
                     "fly faster (reference.velocity_mps), lower the gains, or raise flight.min_speed_mps",
                     {"airspeed_mps": float(airspeed[i]), "alpha_rad": float(alpha[i])}, since=since)
    return None


def _stop(kind: str, t: float, agent: int, reason: str, advice: str, figures: dict | None = None,
          since: float | None = None) -> Status:
    """A diverged :class:`Status` at ``t`` carrying the monitor event that stopped the flight (timed ``since``
    the condition began, if given)."""
    from cosim.outcomes import Event

    event = Event(kind, "jsbsim", float(t if since is None else since), "safety", (agent,), reason,
                  figures=figures or {})
    return Status("diverged", reason=reason, time_s=t, agent=agent, advice=advice, event=event)


def _guard_stop(event) -> Status:
    advice = {"separation": "UAVs came closer than flight.safety_distance_m (monitors.on_separation = 'stop')",
              }.get(event.kind, "check the certificate of the loop flown (cosim certify) and the aircraft's margin")
    return Status("diverged", reason=event.message, time_s=event.time_s,
                  agent=event.agents[0] if event.agents else None, advice=advice, event=event)


# ----------------------------------------------------------------------------------------------
# the entry point
# ----------------------------------------------------------------------------------------------
def fly(scenario, progress: bool = False, root: Path = PROJECT_ROOT, pointmass: bool = True,
        pointmass_model=None, pointmass_error: str | None = None) -> RunResult:
    """Co-simulate a scenario in JSBSim, then fly its ideal reference and its point-mass model from the same
    initial state and delay realisation.

    Returns:
        :class:`RunResult` with ``reference``, ``jsbsim`` and ``pointmass`` trajectories on
        ``scenario.integration.output_times``, ``delays_s`` ``(T, n, n)`` (NaN off links) and the
        JSBSim run's :class:`Status`.
    """
    from cosim.reference.simulator import simulate_scenario

    setup = prepare(scenario, root)
    try:
        wall = time.perf_counter()
        traj, status = run_fleet(setup, progress)
        wall = time.perf_counter() - wall
    finally:
        setup.close()
    t = traj.t
    if status.kind == "interrupted":  # the user wants to stop: keep the flight, fly nothing more
        nan = np.full_like(traj.q, np.nan)
        result = RunResult(scenario=scenario, reference=Trajectory(t, nan, nan.copy(), nan.copy()), jsbsim=traj,
                           delays_s=np.asarray(setup.delay.tau(t)), status=status,
                           model_status={"jsbsim": status, "reference": status})
        result.timing = {"flight_wall_time_s": wall}
        return result
    try:
        if scenario.faults:  # the ideal model behind the same network timeline (cosim.pointmass)
            from cosim.pointmass import reference_with_faults

            ref_run = reference_with_faults(scenario, setup.q0, setup.p0, setup.delay)
        else:
            ref_run = simulate_scenario(scenario, q_init=setup.q0, p_init=setup.p0, delay=setup.delay)
        reference, ref_status = ref_run.reference, ref_run.status
    except Exception as exc:  # keep the flight: an all-NaN reference and a failed status
        nan = np.full_like(traj.q, np.nan)
        reference = Trajectory(t, nan, nan.copy(), nan.copy())
        ref_status = Status("failed", reason=f"reference run: {type(exc).__name__}: {exc}", time_s=0.0,
                            advice="the JSBSim run is complete; the reference simulation failed")
    # the run's status says a part failed; each model's own status stays in model_status
    overall = ref_status if (status.ok and ref_status.kind == "failed") else status
    result = RunResult(scenario=scenario, reference=reference, jsbsim=traj,
                       delays_s=np.asarray(setup.delay.tau(t)), status=overall,
                       model_status={"jsbsim": status, "reference": ref_status})
    flown = float(status.time_s) if status.time_s is not None else float(scenario.duration_s)
    result.timing = {"flight_wall_time_s": wall, "real_time_factor": flown / wall if wall > 0 else math.inf}
    if pointmass:
        fly_pointmass_models(result, setup, pointmass_model, pointmass_error)
    return result


def fly_pointmass_models(result: RunResult, setup: FlightSetup, model=None, error: str | None = None) -> None:
    """The point-mass model (:mod:`cosim.pointmass`; identified here unless given) from the JSBSim run's
    trimmed state and delay realisation, and its envelope-only variant for the gap decomposition; a failure
    (e.g. of the identification: ``error``) costs the point-mass model only."""
    from cosim.pointmass import fly_pointmass, model_for, variants

    sc = result.scenario
    t0 = time.perf_counter()
    try:
        if error is not None:
            raise RuntimeError(f"identification failed: {error}")
        model = model if model is not None else model_for(sc)
        result.pointmass_model = model
        for name, variant in variants(model).items():
            traj, st = fly_pointmass(sc, variant, setup.q0, setup.p0, setup.delay)
            if name == "full":
                result.pointmass, result.model_status["pointmass"] = traj, st
            else:
                result.extra_trajectories[f"pointmass_{name}"] = traj
            if st.kind == "interrupted":  # the run is not done: a sweep must not keep it as completed
                result.model_status["pointmass"] = st
                result.status = Status("interrupted", reason=f"interrupted by the user in the point-mass model "
                                       f"({name})", time_s=st.time_s,
                                       advice="the JSBSim and reference runs are complete; the point-mass data up "
                                              "to the interruption are kept")
                break
    except Exception as exc:  # keep the other models
        where = traceback.extract_tb(exc.__traceback__)[-1]
        nan = np.full_like(result.jsbsim.q, np.nan)
        result.pointmass = Trajectory(result.t, nan, nan.copy(), nan.copy())
        result.model_status["pointmass"] = Status(
            "failed", reason=f"point-mass model: {type(exc).__name__}: {exc} (at {Path(where.filename).name}:"
            f"{where.lineno})", time_s=0.0, advice="the JSBSim and reference runs are complete")
    result.timing["pointmass_wall_time_s"] = time.perf_counter() - t0
