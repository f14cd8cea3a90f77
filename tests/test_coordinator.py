"""The lockstep coordinator: validation before flight, divergence handling, failures, determinism.

Flight tests are short (a few seconds of simulated time, 2-3 UAVs).
"""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest

from cosim.coordinator import fly, prepare
from cosim.errors import InputError
from cosim.scenario import DEFAULT_FDM_RATE_HZ, ScenarioError, scenario_from_dict

pytestmark = pytest.mark.jsbsim

BASE = {
    "name": "coord",
    "seed": 4,
    "duration_s": 4.0,
    "model": "both",
    "agents": {"count": 2, "offsets_m": [[0.0, 30.0, 0.0], [0.0, -30.0, 0.0]]},
    "topology": {"kind": "complete"},
    "reference": {"position_m": [0.0, 0.0, -300.0], "velocity_mps": [20.0, 0.0, 0.0]},
    "delay": {"kind": "constant", "max_delay_s": 0.3},
    "initial": {
        "kind": "explicit",
        "relative_to": "slot",
        "positions_m": [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
        "velocities_mps": [[20.0, 0.0, 0.0], [20.0, 0.0, 0.0]],
    },
    "flight": {"min_altitude_m": 100.0},
}


def scenario(**changes):
    data = copy.deepcopy(BASE)
    for dotted, value in changes.items():
        node = data
        *parents, leaf = dotted.split("__")
        for key in parents:
            node = node.setdefault(key, {})
        node[leaf] = value
    return scenario_from_dict(data)


# ----- validation before any flight ---------------------------------------------------------
def test_unknown_aircraft_is_an_input_error():
    with pytest.raises(InputError, match=r"agents\.aircraft"):
        prepare(scenario(agents__aircraft="concorde"))


def test_initial_speed_below_stall_is_an_input_error():
    sc = scenario(initial__velocities_mps=[[20.0, 0.0, 0.0], [12.0, 0.0, 0.0]])
    with pytest.raises(InputError, match=r"UAV 2.*stall"):
        prepare(sc)


def test_untrimmable_initial_state_is_an_input_error():
    # 45 m/s is beyond the level-flight top speed of the Aerosonde model (thrust-limited near 32 m/s)
    sc = scenario(initial__velocities_mps=[[45.0, 0.0, 0.0], [20.0, 0.0, 0.0]])
    with pytest.raises(InputError, match=r"UAV 1.*trimmable"):
        prepare(sc)


def test_initial_separation_below_safety_distance_is_an_input_error():
    sc = scenario(initial__positions_m=[[0.0, -27.0, 0.0], [0.0, 27.0, 0.0]])  # 6 m apart
    with pytest.raises(InputError, match="safety_distance"):
        prepare(sc)


def test_formation_separation_and_rates_are_checked_by_the_scenario():
    with pytest.raises(ScenarioError, match="safety_distance"):
        scenario(agents__offsets_m=[[0.0, 3.0, 0.0], [0.0, -3.0, 0.0]])
    with pytest.raises(ScenarioError, match="control_rate_hz"):
        scenario(control__control_rate_hz=2.0 * DEFAULT_FDM_RATE_HZ)


def test_initial_altitude_below_minimum_is_an_input_error():
    with pytest.raises(InputError, match="min_altitude"):
        prepare(scenario(flight__min_altitude_m=350.0))


# ----- flights ---------------------------------------------------------------------------------
def test_same_seed_gives_identical_runs_and_shared_initial_state_and_delays():
    from cosim.network.delay import make_delay

    sc = scenario(delay={"kind": "random", "max_delay_s": 0.4, "max_rate": 0.3, "per_link": True},
                  initial={"kind": "flyable", "relative_to": "slot", "position_min_m": [-3.0, -3.0, -1.0],
                           "position_max_m": [3.0, 3.0, 1.0], "speed_range_mps": [19.0, 21.0]})
    a, b = fly(sc), fly(sc)
    for name in ("q", "p", "u"):
        np.testing.assert_array_equal(getattr(a.jsbsim, name), getattr(b.jsbsim, name))
    np.testing.assert_array_equal(a.reference.q, b.reference.q)
    # the reference starts from the JSBSim fleet's trimmed initial state ...
    np.testing.assert_allclose(a.reference.q[0], a.jsbsim.q[0], atol=1e-9)
    np.testing.assert_allclose(a.reference.p[0], a.jsbsim.p[0], atol=1e-9)
    # ... and both use the scenario's delay realisation (rebuilt here from the seed)
    proc = make_delay(sc.delay, sc.build_topology().adjacency, sc.rng("delay"))
    np.testing.assert_array_equal(a.delays_s, proc.tau(a.t))
    assert a.delays_s.shape == (len(a.t), 2, 2) and np.isnan(a.delays_s[:, 0, 0]).all()
    for ch in ("airspeed_mps", "bank_rad", "cmd_lift_n", "throttle", "sat_bank", "mass_kg"):
        assert a.jsbsim.channels[ch].shape == (len(a.t), 2)
    assert a.status.kind == "completed" and a.status.time_s == sc.duration_s


def test_low_altitude_stops_the_run_and_keeps_the_data():
    # the reference descends at 1 m/s from 300 m (2.9 deg: shallower than the glide, flyable); the floor is
    # 298 m -> the fleet crosses it near t = 2 s
    # (at 20 m/s in all: the point masses' identification at that speed is the other tests' one)
    sc = scenario(reference__velocity_mps=[math.sqrt(399.0), 0.0, 1.0], flight__min_altitude_m=298.0, duration_s=8.0)
    r = fly(sc)
    st = r.status
    assert st.kind == "diverged" and "min_altitude_m" in st.reason and st.agent in (0, 1)
    assert 1.0 < st.time_s < 6.0
    t = r.t
    before, after = t < st.time_s - 1e-9, t > st.time_s + 1e-9
    assert np.isfinite(r.jsbsim.q[before]).all() and np.isnan(r.jsbsim.q[after]).all()
    assert np.isnan(r.jsbsim.channels["airspeed_mps"][after]).all()
    assert -r.jsbsim.q[before][..., 2].min() >= 294.0 - 0.1  # it stopped at the floor, not after
    assert np.isfinite(r.reference.q).all()  # the reference run is complete


def test_stall_is_detected_only_when_sustained():
    # In flight the autopilot's CL limit and the guidance's load ceiling keep the Aerosonde out of the
    # stall (it sinks instead), so the detector is checked on synthetic states.
    from types import SimpleNamespace

    from cosim.coordinator import _divergence
    from cosim.monitors import STALL_PERSISTENCE_S, stall_samples

    sc = scenario()
    n, rate = 2, sc.integration.output_rate_hz  # the checks run at every output sample
    limit = stall_samples(sc)
    assert limit == round(STALL_PERSISTENCE_S * rate)
    q = np.array([[0.0, 0.0, -300.0], [0.0, 30.0, -300.0]])
    p = np.array([[15.0, 0.0, 0.0], [20.0, 0.0, 0.0]])
    vals = np.ones((n, 13))
    states = [SimpleNamespace(on_ground=False)] * n
    vs1 = np.array([16.2, 16.2])
    count = np.zeros(n, dtype=int)
    args = (q, p, vals, states, np.array([15.0, 20.0]), np.array([0.1, 0.1]), np.array([1.0, 1.0]), vs1,
            np.array([0.2, 0.2]), count, limit)
    for k in range(limit - 1):  # UAV 0 below its stall speed, but not yet for long enough
        assert _divergence(sc, k / rate, *args) is None
    st = _divergence(sc, (limit - 1) / rate, *args)
    assert st.kind == "diverged" and st.agent == 0 and "stall" in st.reason and "15.0 m/s" in st.reason
    # stopped at the confirmation, the event timed at the stall's start (as the point masses' guard does)
    assert st.time_s == (limit - 1) / rate and st.event.time_s == 0.0 and "since 0.00 s" in st.reason
    # alpha beyond the stall alpha also counts; recovering resets the count
    count[:] = 0
    args2 = (q, p, vals, states, np.array([20.0, 20.0]), np.array([0.1, 0.3]), np.array([1.0, 1.0]), vs1,
             np.array([0.2, 0.2]), count, limit)
    for k in range(limit - 1):
        assert _divergence(sc, k / rate, *args2) is None
    assert count[1] == limit - 1  # UAV 1's alpha is beyond the stall alpha (0.3 > 0.2 rad)
    _divergence(sc, 0.0, *args)  # UAV 1 back at alpha = 0.1 rad
    assert count[1] == 0


def test_exception_mid_run_gives_failed_status_with_data(monkeypatch):
    from cosim.flight import fleet as fleet_mod

    sc = scenario()
    flown = {"steps": 0}
    original = fleet_mod.LocalShard.advance

    def flaky(self, steps):
        if flown["steps"] + steps > 2.0 * sc.flight.fdm_rate_hz:  # 2 s
            raise RuntimeError("simulated FDM crash")
        flown["steps"] += steps
        return original(self, steps)

    monkeypatch.setattr(fleet_mod.LocalShard, "advance", flaky)
    r = fly(sc)
    assert r.status.kind == "failed" and "simulated FDM crash" in r.status.reason
    assert r.status.time_s == pytest.approx(2.0, abs=0.06)
    assert np.isfinite(r.jsbsim.q[r.t < 1.99]).all() and np.isnan(r.jsbsim.q[r.t > 2.01]).all()


def test_packet_network_with_loss_flies():
    sc = scenario(network={"semantics": "packet", "broadcast_rate_hz": 10.0, "loss_probability": 0.2},
                  initial__positions_m=[[2.0, 1.0, 0.0], [-2.0, 0.0, 0.0]], duration_s=6.0)
    r = fly(sc)
    assert r.status.kind == "completed"
    dev = np.linalg.norm(r.jsbsim.q - r.reference.q, axis=-1)
    # the ideal reference has no sampling or loss: the runs differ, but by little over 6 s
    assert 0 < dev.max() < 3.0


def test_api_run_writes_the_outputs(tmp_path):
    import json

    from cosim.api import run
    from cosim.results import RunResult

    sc = scenario(duration_s=3.0)
    r = run(sc, out=tmp_path / "out", certificate=False, report=False)
    for name in ("timeseries.parquet", "timeseries.csv", "summary.json", "scenario.toml", "provenance.json"):
        assert (tmp_path / "out" / name).is_file(), name
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["status"]["kind"] == "completed"
    for model in ("reference", "jsbsim"):
        assert len(summary[model]["final_formation_error_m"]) == 2
        assert len(summary[model]["final_speed_error_mps"]) == 2
        assert "convergence_time_s" in summary[model]
    # the largest JSBSim - reference distance, recomputed from the raw trajectories; the runs differ
    dist = np.linalg.norm(r.jsbsim.q - r.reference.q, axis=-1)  # (T, n)
    k, i = np.unravel_index(np.nanargmax(dist), dist.shape)
    assert summary["deviation"]["max_m"] == pytest.approx(dist[k, i], rel=1e-9)
    assert (summary["deviation"]["max_agent"], summary["deviation"]["max_time_s"]) == (i, pytest.approx(r.t[k]))
    assert dist[k, i] > 0
    back = RunResult.load(tmp_path / "out")
    np.testing.assert_allclose(back.jsbsim.q, r.jsbsim.q)
    np.testing.assert_allclose(back.jsbsim.channels["cmd_bank_rad"], r.jsbsim.channels["cmd_bank_rad"])


def test_cli_flight_input_error_exits_2(tmp_path):
    from cosim.cli import main
    from cosim.scenario_io import dump_scenario_toml

    bad = scenario(initial__positions_m=[[0.0, -27.0, 0.0], [0.0, 27.0, 0.0]])  # UAVs start 6 m apart
    path = tmp_path / "bad.toml"
    path.write_text(dump_scenario_toml(bad))
    assert main(["run", str(path), "--out", str(tmp_path / "o"), "--no-report", "--no-progress"]) == 2


# ----- the coordinator's plumbing against the reference, with ideal point-mass "aircraft" ------------
class _PointMass:
    """Stand-in for :class:`cosim.flight.aircraft.Aircraft`: the paper's 3-DOF point mass (NED), RK4 at
    the FDM step, driven directly by (mu, L, T) -- written here independently of the guidance."""

    G = 9.80665
    MASS = 11.0

    def __init__(self, model, frame, dt_s, root=None, seed=0):
        self.dt = dt_s
        self.cmd = (0.0, self.MASS * self.G, 0.0)

    def drag(self, v):
        return 0.2 * v * v  # N: 80 N at 20 m/s, so that zero thrust never limits the deceleration

    def rhs(self, x):
        _, _, _, v, chi, gam = x
        mu, lift, thrust = self.cmd
        m, g = self.MASS, self.G
        return np.array([v * np.cos(gam) * np.cos(chi), v * np.cos(gam) * np.sin(chi), -v * np.sin(gam),
                         -g * np.sin(gam) + (thrust - self.drag(v)) / m,
                         lift * np.sin(mu) / (m * v * np.cos(gam)),
                         (lift * np.cos(mu) - m * g * np.cos(gam)) / (m * v)])

    def start(self, position_ned_m, velocity_ned_mps):
        v = np.asarray(velocity_ned_mps, dtype=float)
        speed = np.linalg.norm(v)
        self.x = np.array([*position_ned_m, speed, np.arctan2(v[1], v[0]), np.arcsin(-v[2] / speed)])
        self.trim = None
        return self.state()

    def step(self, n=1):
        h = self.dt
        for _ in range(n):
            x = self.x
            k1 = self.rhs(x)
            k2 = self.rhs(x + h / 2 * k1)
            k3 = self.rhs(x + h / 2 * k2)
            k4 = self.rhs(x + h * k3)
            self.x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    def command(self, mu, lift, thrust, _unused):
        self.cmd = (mu, lift, thrust)

    def state(self):
        from types import SimpleNamespace

        n_, e_, d_, v, chi, gam = self.x
        vel = v * np.array([np.cos(gam) * np.cos(chi), np.cos(gam) * np.sin(chi), -np.sin(gam)])
        return SimpleNamespace(
            position_ned_m=np.array([n_, e_, d_]), velocity_ned_mps=vel, airspeed_mps=v, course_rad=chi,
            flight_path_rad=gam, bank_rad=self.cmd[0], roll_rad=self.cmd[0], pitch_rad=gam, heading_rad=chi,
            alpha_rad=0.0, beta_rad=0.0, lift_n=self.cmd[1], drag_n=self.drag(v), thrust_n=self.cmd[2],
            mass_kg=self.MASS, load_factor=self.cmd[1] / (self.MASS * self.G), on_ground=False)

    def stall_speed_mps(self, load_factor=1.0):
        return 8.0

    def thrust_envelope(self):
        from cosim.flight.aircraft import ThrustEnvelope

        return ThrustEnvelope("point-mass", 300.0, (0.0, 100.0), (1e6, 1e6), (0.0, 0.0), 1.19)  # no real limit

    def close(self):
        pass


class _PassThrough:
    """Stand-in autopilot: hands (mu, L, T) straight to the point mass."""

    def __init__(self, params=None, dt_s=None):
        pass

    def reset(self, state, trim):
        pass

    def update(self, state, bank, lift, thrust):
        return bank, lift, thrust, 0.5  # a mid "throttle": never read as saturated


def _l1_norm_h(k: float, gamma: float) -> float:
    """||h||_1 of H(s) = (1 + gamma s) / (s^2 + gamma k s + k) (THEORY.md 3), by quadrature."""
    from scipy import signal

    t = np.linspace(0.0, 60.0, 300001)
    _, y = signal.impulse(([gamma, 1.0], [1.0, gamma * k, k]), T=t)
    return float(np.trapezoid(np.abs(y), t))


def test_coordinator_with_ideal_aircraft_reproduces_the_reference(monkeypatch):
    """Channel (ideal semantics), law, guidance and loop timing together, against the reference: with
    point-mass aircraft that realise (mu, L, T) exactly, what remains is the zero-order hold of the law
    between control ticks. (1) Rigorous: the hold error |w| <= max|u'| / f_control drives the linear
    deviation system, so |d| <= (I - Gamma)^{-1} diag(||h||_1) max|w| (THEORY.md 3). (2) The deviation
    is first order in the control period: 20 Hz -> 60 Hz divides it by about 3."""
    from cosim.flight import aircraft as ac_mod
    from cosim.flight import autopilot as ap_mod

    monkeypatch.setattr(ac_mod, "Aircraft", _PointMass)
    monkeypatch.setattr(ap_mod, "Autopilot", _PassThrough)
    dev = {}
    for rate in (20.0, 60.0):
        sc = scenario(delay={"kind": "sinusoidal", "max_delay_s": 0.5, "max_rate": 0.4}, duration_s=20.0,
                      initial__positions_m=[[1.0, -0.5, 0.3], [-0.8, 0.6, -0.2]],
                      initial__velocities_mps=[[20.5, 0.3, 0.0], [19.6, -0.2, 0.0]],
                      flight__lag_compensation_s=0.0, control__control_rate_hz=rate,
                      flight__fdm_rate_hz=120.0,  # point masses in Python: the FDM rate is not under test
                      network__broadcast_rate_hz=rate, integration__output_rate_hz=120.0)
        r = fly(sc)
        assert r.status.kind == "completed", r.status
        for name in ("sat_bank", "sat_load", "sat_thrust", "sat_speed"):
            assert np.nansum(r.jsbsim.channels[name]) == 0, name  # the mapping was exact throughout
        # same start: the law's first output equals the reference's (same constant past, same delays)
        np.testing.assert_allclose(r.jsbsim.u[0], r.reference.u[0], atol=1e-6)
        dev[rate] = np.abs(r.jsbsim.q - r.reference.q).max(axis=0)  # (n, 3)
        if rate == 20.0:
            adj = sc.build_topology().adjacency
            k = adj.sum(axis=1) + sc.control.alpha
            h1 = np.array([_l1_norm_h(ki, sc.control.gamma) for ki in k])
            w_max = np.abs(np.gradient(r.reference.u, r.t, axis=0)).max(axis=0) / rate
            bound = np.linalg.solve(np.eye(len(k)) - h1[:, None] * adj, h1[:, None] * w_max)
            assert np.all(dev[rate] <= bound), (dev[rate], bound)
    ratio = dev[20.0].max() / dev[60.0].max()
    assert 2.0 < ratio < 4.5, (dev, ratio)
    assert dev[20.0].max() < 0.5


def test_reference_failure_keeps_the_flight(monkeypatch):
    from cosim.reference import simulator

    def broken(*args, **kwargs):
        raise RuntimeError("simulated reference crash")

    monkeypatch.setattr(simulator, "simulate_scenario", broken)
    r = fly(scenario(duration_s=2.0))
    assert r.status.kind == "failed" and "reference run" in r.status.reason
    assert np.isfinite(r.jsbsim.q).all() and np.isnan(r.reference.q).all()


def test_cli_run_end_to_end_prints_the_key_figures(tmp_path, capsys):
    from cosim.cli import main
    from cosim.scenario_io import dump_scenario_toml

    path = tmp_path / "short.toml"
    path.write_text(dump_scenario_toml(scenario(duration_s=3.0)))
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out), "--no-report", "--progress"]) == 0
    err = capsys.readouterr().err
    assert "jsbsim    converged" in err and "JSBSim" in err and "deviation" in err and "certificate" in err
    for name in ("timeseries.parquet", "summary.json", "scenario.toml", "provenance.json"):
        assert (out / name).is_file()
    events = json.loads((out / "summary.json").read_text())["events"]
    for e in events:  # every warning reaches the terminal, not only summary.json
        assert (f"{e['message']}" in err) or e["severity"] != "warning"


def test_warnings_are_printed_and_other_events_are_not_warnings():
    from types import SimpleNamespace

    from cosim.cli.run import warning_lines
    from cosim.outcomes import Event

    events = [Event("preflight", "aircraft", 0.0, "warning", (), "the aircraft's margin 0.38 s is below d = 0.8 s"),
              Event("separation", "jsbsim", 12.0, "safety", (0, 1), "UAVs 1 and 2 at 4 m"),
              Event("separation", "reference", 1.85, "warning", (1, 3), "UAV 2 and UAV 4 4.89 m apart")]
    assert warning_lines(SimpleNamespace(events=events)) == [
        "warning: the aircraft's margin 0.38 s is below d = 0.8 s",
        "warning: reference separation at 1.85 s: UAV 2 and UAV 4 4.89 m apart"]


def test_the_certificate_line_names_each_status_once():
    """With nothing certified the line says so once and lists the criteria by status (it read "not certified;
    not certified: jensen, small_gain")."""
    from cosim.cli.run import certificate_line

    crit = {"jensen": {"status": "not_certified"}, "small_gain": {"status": "not_certified"},
            "paper": {"status": "not_applicable"}}
    line = certificate_line({"loop": {"summary": "x"}, "criteria": crit})
    assert line.count("not certified") == 1 and "certified by none" in line
    assert line.endswith("not certified: jensen, small_gain; not applicable: paper")
    crit["small_gain"]["status"] = "certified"
    assert "certified by small_gain; not certified: jensen" in certificate_line({"loop": {}, "criteria": crit})


def test_non_finite_state_and_ground_contact_are_divergences():
    from types import SimpleNamespace

    from cosim.coordinator import _divergence

    sc = scenario()
    q = np.array([[0.0, 0.0, -300.0], [0.0, 30.0, -300.0]])
    p = np.array([[20.0, 0.0, 0.0], [20.0, 0.0, 0.0]])
    vals = np.ones((2, 13))
    fine = [SimpleNamespace(on_ground=False)] * 2
    common = (np.array([20.0, 20.0]), np.array([0.1, 0.1]), np.array([1.0, 1.0]), np.array([16.2, 16.2]),
              np.array([0.2, 0.2]), np.zeros(2, dtype=int), 60)
    assert _divergence(sc, 1.0, q, p, vals, fine, *common) is None
    bad = vals.copy()
    bad[1, 4] = np.nan
    st = _divergence(sc, 1.0, q, p, bad, fine, *common)
    assert st.kind == "diverged" and st.agent == 1 and "non-finite" in st.reason
    st = _divergence(sc, 1.0, q, p, vals, [SimpleNamespace(on_ground=False), SimpleNamespace(on_ground=True)],
                     *common)
    assert st.kind == "diverged" and st.agent == 1 and "ground" in st.reason


def test_thrust_commands_stay_within_the_measured_full_throttle_envelope():
    """A UAV 40 m behind its slot asks for far more thrust than the propeller gives: the command sent
    (cmd_thrust_n) is clipped to T_max(V cos alpha cos beta), the unclipped demand is kept, the flag is set
    and the throttle goes to its stop.

    Guidance evaluates the envelope on the autopilot's measurement layer, which JSBSim fills during a step
    from the state before it: at a sample it lags the recorded state by one FDM step, so T_max from the
    recorded airspeed differs from guidance's by at most |dT_max/dV| |dV/dt| dt (here a few hundredths of
    a newton)."""
    from cosim.flight.aircraft import full_throttle_thrust

    sc = scenario(initial__positions_m=[[-40.0, 0.0, 0.0], [40.0, 0.0, 0.0]], duration_s=3.0)
    r = fly(sc)
    assert r.status.kind == "completed", r.status
    ch = r.jsbsim.channels
    env = full_throttle_thrust("aerosonde", altitude_m=300.0)
    axial = ch["airspeed_mps"] * np.cos(ch["alpha_rad"]) * np.cos(ch["beta_rad"])
    t_max = env(axial)
    slope = np.abs(np.diff(env.thrust_n) / np.diff(env.airspeeds_mps)).max()
    lag = slope * np.abs(np.gradient(axial, r.t, axis=0)).max() / sc.flight.fdm_rate_hz
    assert 0 < lag < 0.1
    cmd, demand = ch["cmd_thrust_n"], ch["demand_thrust_n"]
    assert np.all(cmd <= t_max + lag) and np.all(cmd >= 0.0)
    clipped = demand > t_max
    assert clipped[:, 0].mean() > 0.3 and demand.max() > 3 * t_max.max()  # the limit was really hit
    np.testing.assert_allclose(cmd[clipped], t_max[clipped], atol=lag)
    np.testing.assert_array_equal(cmd[~clipped & (demand >= 0)], demand[~clipped & (demand >= 0)])
    assert np.all(ch["sat_thrust"][clipped] == 1)
    # the throttle recorded at a sample is the autopilot's output on the previous control tick's targets
    held = clipped[1:] & clipped[:-1]
    assert held.sum() > 10 and np.all(ch["throttle"][1:][held] == 1.0) and np.all(ch["stop_throttle"][1:][held])
    # the aircraft delivered what the envelope allows: never more (it is the full-throttle thrust)
    assert np.all(ch["thrust_n"] <= t_max * 1.01 + 0.1)


def test_formation_started_in_its_slots_has_no_start_up_kick_with_the_moving_history():
    """Two UAVs trimmed in their slots at p0: with straight flight before t = 0 (the default) both runs
    see consistent neighbour messages, so the law asks for (almost) nothing at the start; with the constant
    past the compensated law sees the neighbour |p0| tau ahead: u(0) = |p0| tau along the track (one
    neighbour, tau = 0.3 s: 6 m/s^2) in JSBSim and in its reference alike."""
    out = {}
    for history in ("moving", "constant"):
        r = fly(scenario(initial__history=history, duration_s=1.0))
        assert r.status.kind == "completed", r.status
        # both runs get the same information at t = 0 (they differ only by the trim's residual p - p0,
        # which the lag compensation weighs with 0.1 s)
        np.testing.assert_allclose(r.jsbsim.u[0], r.reference.u[0], atol=1e-3)
        out[history] = r
    tau = 0.3
    np.testing.assert_allclose(out["constant"].reference.u[0, :, 0], 20.0 * tau, rtol=1e-3)
    # moving: what is left comes from the trimmed states (a few mm/s off p0): 2e-3 and 6e-3 m/s^2 here
    assert np.abs(out["moving"].reference.u).max() < 0.01
    assert np.abs(out["moving"].jsbsim.u).max() < 0.05 < 5.0 < np.abs(out["constant"].jsbsim.u).max()
