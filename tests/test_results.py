"""RunResult persistence and metric definitions on hand-built trajectories."""

from pathlib import Path

import numpy as np
import pytest

from cosim import metrics
from cosim.errors import InputError
from cosim.results import RunResult, Status, Trajectory
from cosim.scenario import load_scenario

PAPER = Path(__file__).resolve().parent.parent / "scenarios" / "paper.toml"


def exact_formation_run(decay_rate=0.5, jsb_offset=None):
    """Agents whose error decays as e^{-k t} from a known start: metrics follow in closed form."""
    sc = load_scenario(PAPER, {"duration_s": 20.0})
    t = sc.integration.output_times(sc.duration_s)
    q0, p0, _ = sc.reference_state(t)
    e0 = np.array([[10.0, 0, 0], [0, -20.0, 0], [0, 0, 5.0]])
    decay = np.exp(-decay_rate * t)[:, None, None]
    q = q0[:, None, :] + sc.offsets[None] + e0[None] * decay
    p = p0[:, None, :] - decay_rate * e0[None] * decay
    ref = Trajectory(t, q, p, np.zeros_like(q))
    jsb = None
    if jsb_offset is not None:
        jsb = Trajectory(t, q + jsb_offset, p.copy(), np.zeros_like(q), {"airspeed_mps": np.full(q.shape[:2], 20.0)})
    delays = np.where(sc.build_topology().adjacency > 0, 0.7, np.nan)[None].repeat(len(t), 0)
    return sc, RunResult(sc, ref, jsb, delays, Status("completed", time_s=float(t[-1])))


def test_convergence_time_matches_closed_form():
    _, res = exact_formation_run(decay_rate=0.5)
    s = metrics.summarize(res, tolerance_m=1.0)
    # Worst agent starts at 20 m: 20 e^{-0.5 t} = 1  =>  t = 2 ln 20 (up to one output sample).
    assert s["reference"]["convergence_time_s"] == pytest.approx(2 * np.log(20), abs=1 / 20)
    # ||eps|| decays exactly as e^{-0.5 t}: 1 % at t = 2 ln 100.
    assert s["reference"]["convergence_time_1pct_s"] == pytest.approx(2 * np.log(100), abs=1 / 20)
    final = s["reference"]["final_formation_error_m"]
    np.testing.assert_allclose(final, np.array([10, 20, 5]) * np.exp(-10), rtol=1e-6)
    assert s["formation_distances_m"]["0-1"] == pytest.approx(100.0)
    assert s["formation_distances_m"]["0-2"] == pytest.approx(np.hypot(50, 50))


def test_deviation_reports_worst_agent_and_time():
    offset = np.zeros((1, 3, 3))
    offset[0, 2, 1] = 3.0
    _, res = exact_formation_run(jsb_offset=offset)
    dev = metrics.deviation(res.jsbsim, res.reference)
    assert dev["max_m"] == pytest.approx(3.0)
    assert dev["max_agent"] == 2
    assert dev["rms_m"] == pytest.approx(3.0 / np.sqrt(3))


def test_every_link_of_the_gap_is_measured_over_the_window_all_models_flew():
    """A point-mass run stopped by a monitor at 5 s (NaN after it) against a JSBSim run flown to 20 s: each
    deviation says which window it covers, and the gap's links (ideal -> envelope -> lag -> JSBSim) are all
    measured over 0-5 s, so that they describe one flight. The RMS over a window follows from the construction:
    JSBSim is 4 m north of the reference until 5 s and 10 m after."""
    from dataclasses import replace

    _, res = exact_formation_run(jsb_offset=np.zeros((1, 3, 3)))
    ref, t = res.reference, res.reference.t
    stopped = t > 5.0
    res.jsbsim.q[:, :, 0] += np.where(stopped, 10.0, 4.0)[:, None]

    def shifted(metres: float, stop: bool) -> Trajectory:
        q = ref.q + np.array([metres, 0.0, 0.0])
        if stop:
            q = np.where(stopped[:, None, None], np.nan, q)
        return Trajectory(t, q, ref.p.copy(), np.zeros_like(q))

    res = replace(res, pointmass=shifted(3.0, stop=True),
                  extra_trajectories={"pointmass_envelope": shifted(1.0, stop=False)})
    whole = metrics.deviation(res.jsbsim, res.reference)
    share = np.mean(stopped)
    assert whole["window_s"] == [0.0, pytest.approx(t[-1])]
    assert whole["rms_m"] == pytest.approx(np.sqrt(16.0 * (1 - share) + 100.0 * share))
    assert metrics.deviation(res.jsbsim, res.pointmass)["window_s"] == [0.0, pytest.approx(5.0)]
    gap = metrics.gap_decomposition(res)
    assert gap["window_s"] == [0.0, pytest.approx(5.0)]
    assert gap["ideal_to_jsbsim_rms_m"] == pytest.approx(4.0)
    assert gap["envelope_explains_rms_m"] == pytest.approx(1.0)
    assert gap["lag_explains_rms_m"] == pytest.approx(2.0)
    assert gap["rest_rms_m"] == pytest.approx(1.0)


def test_settling_time_treats_nan_as_not_settled():
    t = np.arange(5.0)
    assert metrics.settling_time(t, np.array([5, 0.5, 0.4, np.nan, 0.1]), 1.0) == 4.0
    assert metrics.settling_time(t, np.array([5, 0.5, 0.4, 0.3, np.nan]), 1.0) is None


def test_settling_needs_the_dwell_unless_the_error_was_in_the_band_all_along():
    t = np.arange(0.0, 30.01, 0.5)
    dip = np.where(t < 28.0, 5.0, 0.5)  # enters the band 2 s before the end
    assert metrics.settling_time(t, dip, 1.0) == 28.0
    assert metrics.settling_time(t, dip, 1.0, dwell_s=10.0) is None
    assert metrics.settling_time(t, dip, 1.0, dwell_s=2.0) == 28.0  # exactly the dwell is enough
    assert metrics.settling_time(t, np.full(t.shape, 0.5), 1.0, dwell_s=100.0) == 0.0


def test_a_dip_into_the_band_at_the_end_is_not_converged():
    """The closed-form decay 20 e^{-0.5 t} enters the 1 m band at 2 ln 20 = 5.99 s of a 20 s run: converged
    with the default 10 s dwell, not converged when the dwell asks for more than the 14 s it stayed."""
    from cosim.monitors import outcome_of

    sc, res = exact_formation_run(decay_rate=0.5)
    status = Status("completed", time_s=20.0)
    ok = outcome_of(res.reference, sc.model_copy(update={"monitors": sc.monitors.model_copy(
        update={"tolerance_m": 1.0})}), status, [])
    assert ok.status == "converged" and ok.time_s == pytest.approx(2 * np.log(20), abs=1 / 20)
    strict = sc.model_copy(update={"monitors": sc.monitors.model_copy(update={"tolerance_m": 1.0,
                                                                              "settle_dwell_s": 15.0})})
    late = outcome_of(res.reference, strict, status, [])
    assert late.status == "not_converged"
    assert "only from 6.00 s" in late.reason and "settle_dwell_s = 15 s" in late.reason
    assert metrics.summarize(res, 1.0, dwell_s=15.0)["reference"]["convergence_time_s"] is None


def test_save_load_round_trip(tmp_path):
    offset = np.zeros((1, 3, 3))
    sc, res = exact_formation_run(jsb_offset=offset)
    res.jsbsim.q[-5:] = np.nan  # a diverged tail survives the round trip as NaN
    res.status = Status("diverged", "stall: airspeed 11.0 m/s", 19.75, 1, "lower the gains")
    res.summary = metrics.summarize(res)
    res.save(tmp_path)
    for name in ("timeseries.parquet", "timeseries.csv", "summary.json", "scenario.toml", "provenance.json"):
        assert (tmp_path / name).is_file()
    back = RunResult.load(tmp_path)
    np.testing.assert_array_equal(back.reference.q, res.reference.q)
    np.testing.assert_array_equal(back.jsbsim.q, res.jsbsim.q)
    np.testing.assert_array_equal(back.delays_s, res.delays_s)
    np.testing.assert_array_equal(back.jsbsim.channels["airspeed_mps"], res.jsbsim.channels["airspeed_mps"])
    assert back.status == res.status
    assert back.scenario == sc


def test_load_rejects_a_folder_without_results(tmp_path):
    with pytest.raises(InputError, match=r"summary\.json"):
        RunResult.load(tmp_path)


def test_load_rejects_a_damaged_table(tmp_path):
    """A table that lost a model's column or some rows does not hold the run its scenario describes: refused
    (InputError, exit 2 from `cosim report`), not turned into a report that quietly lacks a fleet."""
    import pandas as pd

    _sc, res = exact_formation_run(jsb_offset=np.zeros((1, 3, 3)))
    res.summary = metrics.summarize(res)
    res.save(tmp_path)
    table = pd.read_parquet(tmp_path / "timeseries.parquet")
    RunResult.load(tmp_path)  # intact: loads
    table.drop(columns=["jsb_q_n"]).to_parquet(tmp_path / "timeseries.parquet", index=False)
    with pytest.raises(InputError, match="jsb_q_n"):
        RunResult.load(tmp_path)
    table.head(30).to_parquet(tmp_path / "timeseries.parquet", index=False)
    with pytest.raises(InputError, match="rows"):
        RunResult.load(tmp_path)
    (tmp_path / "summary.json").write_text("[]")
    with pytest.raises(InputError, match="summary"):
        RunResult.load(tmp_path)
