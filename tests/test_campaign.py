"""Sweeps (cosim.campaign): planning and validation, pool vs Dask, resume after a kill, failures.

All runs are real ``cosim.api.run`` / reference-simulator runs on short durations.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from cosim import campaign
from cosim.api import run as api_run
from cosim.errors import InputError
from cosim.scenario import formation_offsets, load_scenario

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"

SMALL = """
name = "small"
base = "{base}"
save = "summary"
certificate = false
tolerance_m = 5.0

[grid]
model = ["reference"]
duration_s = [3.0]
"delay.max_delay_s" = [0.5, 0.7]
"control.law" = ["compensated", "literal"]
"delay.kind" = ["constant", "sinusoidal"]
seed = [1, 2]
"""


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def small_sweep(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("sweep")
    return write(d / "small.toml", SMALL.format(base=os.path.relpath(PAPER, d)))


@pytest.fixture(scope="module")
def serial_table(small_sweep, tmp_path_factory) -> pd.DataFrame:
    """The small sweep in this process, one run at a time through ``cosim.api.run`` (no batching)."""
    res = campaign.run_sweep(small_sweep, workers=1, batch_size=1, out=tmp_path_factory.mktemp("serial"),
                             report=False)
    return res.table


@pytest.fixture(scope="module")
def dask_cluster():
    from dask.distributed import LocalCluster

    cluster = LocalCluster(n_workers=2, processes=True, host="127.0.0.1", threads_per_worker=1,
                           dashboard_address=None)
    yield cluster
    cluster.close()


# ----- planning and validation ---------------------------------------------------------------------------
def test_plan_is_the_cartesian_product_with_stable_ids(small_sweep):
    plan = campaign.plan_sweep(small_sweep)
    assert len(plan.runs) == 2 * 2 * 2 * 2
    combos = {tuple(r.overrides[k] for k in ("delay.max_delay_s", "control.law", "delay.kind", "seed"))
              for r in plan.runs}
    assert len(combos) == 16
    again = campaign.plan_sweep(small_sweep)
    assert [r.run_id for r in plan.runs] == [r.run_id for r in again.runs]
    assert len({r.run_id for r in plan.runs}) == 16
    # The base resolves relative to the sweep file and the overrides reach the scenario.
    r = plan.runs[-1]
    assert r.scenario["delay"]["max_delay_s"] == 0.7 and r.scenario["control"]["law"] == "literal"
    assert r.scenario["agents"]["offsets_m"] == load_scenario(PAPER).agents.offsets_m


@pytest.mark.parametrize(
    "grid, expected",
    [
        ('"delay.max_delay" = [0.5]', "delay.max_delay"),  # misspelt leaf
        ('"dealy.max_delay_s" = [0.5]', "dealy.max_delay_s"),  # unknown section
        ('"delay" = [0.5]', "section"),  # a section, not a value
        ('"delay.max_delay_s.x" = [0.5]', "not a section"),
        ('"delay.max_delay_s" = []', "non-empty"),
        ('"delay.max_delay_s" = [0.001]', "delay.max_delay_s"),  # invalid value: below 2 dt
        ('seed = [1, 1]', "duplicates"),
        ("", "empty"),
    ],
)
def test_bad_grid_raises_before_anything_runs(tmp_path, grid, expected):
    f = write(tmp_path / "bad.toml", f'name = "bad"\nbase = "{PAPER}"\n[grid]\n{grid}\n')
    out = tmp_path / "out"
    with pytest.raises(InputError) as exc:
        campaign.run_sweep(f, workers=1, out=out)
    assert expected in str(exc.value)
    assert not out.exists()


def test_bad_sweep_files(tmp_path):
    cases = {
        "extra": f'name = "x"\nbase = "{PAPER}"\ncolour = "red"\n[grid]\nseed = [1]\n',
        "no_base": 'name = "x"\n[grid]\nseed = [1]\n',
        "missing_base": 'name = "x"\nbase = "nowhere.toml"\n[grid]\nseed = [1]\n',
        "empty_cases": f'name = "x"\nbase = "{PAPER}"\ncases = []\n',
        "case_key": f'name = "x"\nbase = "{PAPER}"\n[[cases]]\n"control.alhpa" = 1.0\n',
    }
    expected = {"extra": "colour", "no_base": "base", "missing_base": "nowhere.toml", "empty_cases": "cases",
                "case_key": "control.alhpa"}
    for name, text in cases.items():
        with pytest.raises(InputError) as exc:
            campaign.plan_sweep(write(tmp_path / f"{name}.toml", text))
        assert expected[name] in str(exc.value), name


def test_formation_generator_reproduces_the_paper_and_scales():
    # The paper's offsets (formation-consensus-delays.txt): c1 = [0, 50, 0], c2 = [0, -50, 0], c3 = [50, 0, 0].
    np.testing.assert_array_equal(formation_offsets("vee", 3, 50.0), [[0, 50, 0], [0, -50, 0], [50, 0, 0]])
    for kind in ("line", "grid", "vee"):
        for n in (1, 2, 5, 10):
            c = formation_offsets(kind, n, 20.0)
            assert c.shape == (n, 3)
            if n > 1:
                dist = np.linalg.norm(c[:, None] - c[None], axis=-1) + np.eye(n) * 1e9
                assert dist.min() >= 20.0 - 1e-9, (kind, n)
    sc = load_scenario(PAPER, {"agents.count": 6, "agents.formation": "grid", "agents.spacing_m": 30.0,
                               "topology.kind": "ring"})
    assert sc.offsets.shape == (6, 3)


def test_count_sweep_with_formation(tmp_path):
    text = (f'name = "n"\nbase = "{PAPER}"\n[grid]\n"agents.count" = [3, 4, 6]\n"agents.formation" = ["vee"]\n'
            '"topology.kind" = ["ring"]\n')
    plan = campaign.plan_sweep(write(tmp_path / "n.toml", text))
    assert [len(r.scenario["agents"]["offsets_m"]) for r in plan.runs] == [3, 4, 6]
    # Without a formation the base's 3 offsets cannot serve 4 agents: named, before anything runs.
    bad = f'name = "n"\nbase = "{PAPER}"\n[grid]\n"agents.count" = [4]\n"topology.kind" = ["ring"]\n'
    with pytest.raises(InputError, match="offsets_m"):
        campaign.plan_sweep(write(tmp_path / "bad.toml", bad))


def test_parts_and_labels(tmp_path):
    text = f"""
name = "parts"
base = "{PAPER}"
[[parts]]
name = "a"
[[parts.cases]]
label = "V"
"topology.kind" = "paper"
[[parts.cases]]
label = "full"
"topology.kind" = "complete"
[parts.grid]
seed = [1, 2]
[[parts]]
name = "b"
[parts.grid]
"delay.max_rate" = [0.3, 0.6]
"""
    plan = campaign.plan_sweep(write(tmp_path / "p.toml", text))
    assert [(r.part, r.label) for r in plan.runs] == [("a", "V"), ("a", "V"), ("a", "full"), ("a", "full"),
                                                      ("b", None), ("b", None)]
    assert "label" not in plan.override_keys


# ----- execution ------------------------------------------------------------------------------------------
def direct_formation_errors(sc) -> np.ndarray:
    """``(T, n)`` formation errors |q_i - c_i - q0| of the ideal run, straight from the simulator: no
    sweep planning, overrides, batching, ``cosim.api``, metrics or table flattening on the way."""
    from cosim.control.formation import FormationLaw
    from cosim.network.delay import make_delay
    from cosim.reference.simulator import simulate

    law = FormationLaw.from_scenario(sc)
    q, p = sc.initial_state()
    t = sc.integration.output_times(sc.duration_s)
    sim = simulate(law, make_delay(sc.delay, law.adjacency, sc.rng("delay")), q, p, sc.duration_s,
                   sc.integration.dt_s, t, history=sc.initial.history)
    ref = sc.reference
    q0 = np.asarray(ref.position_m) + np.outer(t, ref.velocity_mps) + 0.5 * np.outer(t**2, ref.acceleration_mps2)
    return np.linalg.norm(sim.q - np.asarray(sc.agents.offsets_m) - q0[:, None, :], axis=-1)


def test_table_matches_direct_runs(serial_table):
    """Each row holds the metrics of its scenario integrated directly (the path above)."""
    t = serial_table
    assert (t["status"] == "completed").all()
    for k in (0, 5, 10, 15):
        row = t.iloc[k]
        over = {"model": "reference", "duration_s": 3.0, "seed": int(row["seed"])}
        over.update({k: row[k] for k in ("delay.max_delay_s", "control.law", "delay.kind")})
        err = direct_formation_errors(load_scenario(PAPER, over))
        assert row["ref.max_formation_error_m"] == pytest.approx(err.max(), rel=1e-12)
        assert row["ref.final_formation_error_m.max"] == pytest.approx(err[-1].max(), rel=1e-12)


def test_pool_batched_and_dask_give_the_same_table(small_sweep, serial_table, dask_cluster, tmp_path):
    pool = campaign.run_sweep(small_sweep, workers=2, out=tmp_path / "pool", report=False)
    pd.testing.assert_frame_equal(pool.table, serial_table, check_exact=True)
    assert len({rec["pid"] for rec in pool.records.values()}) >= 2  # the runs really spread over workers
    # the constant-delay runs took the batched fast path (2 seeds per batch), without falling back
    for run in pool.plan.runs:
        rec = pool.records[run.run_id]
        assert "batch_error" not in rec
        assert rec.get("batched") == (2 if run.overrides["delay.kind"] == "constant" else None), run.overrides
    assert pool.timing["batch_errors"] == 0
    dask = campaign.run_sweep(small_sweep, dask_address=dask_cluster.scheduler_address, out=tmp_path / "dask",
                              report=False)
    pd.testing.assert_frame_equal(dask.table, serial_table, check_exact=True)
    assert dask.timing["executor"].startswith("dask:")
    # The files agree with the in-memory table.
    pd.testing.assert_frame_equal(pd.read_parquet(tmp_path / "dask" / "table.parquet"), serial_table)
    csv = pd.read_csv(tmp_path / "pool" / "table.csv")
    assert list(csv.columns) == list(serial_table.columns) and len(csv) == len(serial_table)


def test_a_failing_batch_falls_back_to_single_runs_and_says_so(small_sweep, serial_table, tmp_path, monkeypatch):
    real = campaign.simulate_scenarios

    def broken(scenarios, **kwargs):  # batches fail, batches of one (the fallback) work
        if len(scenarios) > 1:
            raise RuntimeError("broken batch")
        return real(scenarios, **kwargs)

    monkeypatch.setattr(campaign, "simulate_scenarios", broken)
    res = campaign.run_sweep(small_sweep, workers=1, out=tmp_path / "out", report=False)
    pd.testing.assert_frame_equal(res.table, serial_table, check_exact=True)  # the single runs are right
    fell_back = [rec for rec in res.records.values() if "batch_error" in rec]
    assert len(fell_back) == 8 and all(rec["batch_error"] == "RuntimeError: broken batch" for rec in fell_back)
    assert res.timing["batch_errors"] == 8
    rec = json.loads((tmp_path / "out" / "runs" / fell_back[0]["run_id"] / "record.json").read_text())
    assert rec["batch_error"] == "RuntimeError: broken batch"


def test_interrupted_sweep_resumes_without_recomputing(small_sweep, serial_table, tmp_path):
    out = tmp_path / "resume"
    code = (f"from cosim.campaign import run_sweep; run_sweep({str(small_sweep)!r}, workers=1, batch_size=1, "
            f"out={str(out)!r}, report=False)")
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 60
    try:
        while time.time() < deadline and len(list(out.glob("runs/*/record.json"))) < 3:
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # an abrupt stop, in the middle of the sweep
        proc.wait()
    # (pathlib's * also matches the hidden temporary folders of a run being written: not done)
    done = {p.parent.name: p.stat().st_mtime_ns for p in out.glob("runs/*/record.json")
            if not p.parent.name.startswith(".")}
    assert 3 <= len(done) < 16, "the kill should land mid-sweep"
    res = campaign.run_sweep(small_sweep, workers=2, out=out, report=False)
    assert res.timing["skipped"] == len(done) and res.timing["computed"] == 16 - len(done)
    for run_id, mtime in done.items():  # done runs were not recomputed
        assert (out / "runs" / run_id / "record.json").stat().st_mtime_ns == mtime
    assert not list((out / "runs").glob(".*.tmp"))  # half-written folders of the killed run are gone
    pd.testing.assert_frame_equal(res.table, serial_table, check_exact=True)
    # A third call has nothing to do.
    again = campaign.run_sweep(small_sweep, workers=1, out=out, report=False)
    assert again.timing["computed"] == 0 and again.timing["skipped"] == 16


def test_changed_base_invalidates_done_runs(tmp_path):
    base = tmp_path / "base.toml"
    base.write_text(PAPER.read_text())
    f = write(tmp_path / "s.toml", 'name = "c"\nbase = "base.toml"\nsave = "summary"\ncertificate = false\n'
              '[grid]\nmodel = ["reference"]\nduration_s = [2.0]\nseed = [1]\n')
    first = campaign.run_sweep(f, workers=1, out=tmp_path / "out", report=False)
    base.write_text(PAPER.read_text().replace("alpha = 1.0", "alpha = 2.0"))
    second = campaign.run_sweep(f, workers=1, out=tmp_path / "out", report=False)
    assert second.timing["computed"] == 1  # same id, different scenario: not reused
    assert first.table["ref.max_formation_error_m"][0] != second.table["ref.max_formation_error_m"][0] or (
        first.table["ref.final_formation_error_m.max"][0] != second.table["ref.final_formation_error_m.max"][0])


def test_failed_run_is_recorded_and_the_sweep_goes_on(tmp_path):
    """A JSBSim run with a missing aircraft model fails at set-up; the reference runs are unaffected."""
    f = write(tmp_path / "f.toml", f'name = "f"\nbase = "{PAPER}"\nsave = "summary"\ncertificate = false\n'
              '[grid]\nduration_s = [2.0]\nseed = [1]\n'
              '[[cases]]\nmodel = "reference"\n[[cases]]\nmodel = "both"\n"agents.aircraft" = "no_such_aircraft"\n')
    res = campaign.run_sweep(f, workers=1, out=tmp_path / "out", report=True)
    t = res.table
    assert list(t["status"]) == ["completed", "failed"]
    assert t["reason"][1] != ""
    rec = json.loads((tmp_path / "out" / "runs" / t["run_id"][1] / "record.json").read_text())
    assert rec["status"] == "failed" and rec["error"]
    assert (tmp_path / "out" / "report.html").is_file()
    # Failed runs are kept (not retried) unless asked.
    assert campaign.run_sweep(f, workers=1, out=tmp_path / "out", report=False).timing["computed"] == 0
    assert campaign.run_sweep(f, workers=1, out=tmp_path / "out", report=False,
                              retry_failed=True).timing["computed"] == 1


def test_flatten_summary():
    rec = {"summary": {"seed": 3, "reference": {"convergence_time_s": 7.5, "final_formation_error_m": [0.1, -0.4],
                                                "nested": {"ok": True}},
                       "certificate": {"jensen": {"feasible": False, "d_star_s": 0.74}, "rows": [{"a": 1}]}}}
    flat = campaign.flatten_summary(rec)
    assert flat == {"ref.convergence_time_s": 7.5, "ref.final_formation_error_m.max": 0.4, "ref.nested.ok": True,
                    "cert.jensen.feasible": False, "cert.jensen.d_star_s": 0.74}


def test_certificates_once_per_delay_class_and_joined_into_the_table(tmp_path):
    """One certificate per distinct (graph, gains, d, rho), joined into the rows of that class; a resumed
    sweep reuses it."""
    f = write(tmp_path / "c.toml", f'name = "c"\nbase = "{PAPER}"\nsave = "summary"\n'
              '[grid]\nmodel = ["reference"]\nduration_s = [1.0]\n"topology.kind" = ["complete"]\n'
              '"delay.max_delay_s" = [0.5, 1.0]\n"control.law" = ["compensated", "literal"]\nseed = [1, 2]\n')
    out = tmp_path / "out"
    res = campaign.run_sweep(f, workers=1, out=out, report=False)
    files = sorted((out / "certificates").glob("*.json"))
    assert len(files) == len({r.cert_key for r in res.plan.runs}) == 4  # one per loop (delay bound x law)
    t = res.table
    # Each row carries the certificate of its own delay class (the certificate records its d and rho).
    assert (t["cert.d"] == t["delay.max_delay_s"]).all() and (t["cert.rho"] == 0.5).all()
    assert (t["cert.topology"] == "complete:3").all()
    # Soundness across the table: a criterion feasible at the larger d is feasible at the smaller one.
    crits = [c for c in t.columns if c.startswith("cert.criteria.") and c.endswith(".feasible")]
    assert {c.split(".")[2] for c in crits} >= {"paper", "jensen", "wirtinger", "small_gain"}
    for col in crits:
        small, large = t[col][t["delay.max_delay_s"] == 0.5], t[col][t["delay.max_delay_s"] == 1.0]
        assert not (large.any() and not small.all()), col
    mtimes = [p.stat().st_mtime_ns for p in files]
    again = campaign.run_sweep(f, workers=1, out=out, report=False)
    assert [p.stat().st_mtime_ns for p in files] == mtimes
    pd.testing.assert_frame_equal(again.table, t)


def crash_on_seed_2(sc):
    """``cosim.api.run`` -- except that seed 2 kills its worker process (as a native crash would)."""
    if sc.seed == 2:
        os._exit(70)
    return api_run(sc, certificate=False)


def test_a_dying_worker_fails_only_its_run(tmp_path):
    f = write(tmp_path / "k.toml", f'name = "k"\nbase = "{PAPER}"\nsave = "summary"\ncertificate = false\n'
              '[grid]\nmodel = ["reference"]\nduration_s = [1.0]\nseed = [1, 2, 3]\n')
    res = campaign.run_sweep(f, workers=2, out=tmp_path / "out", report=False, run_fn=crash_on_seed_2)
    status = dict(zip(res.table["seed"], res.table["status"], strict=True))
    assert status == {1: "completed", 2: "failed", 3: "completed"}
    assert "worker" in res.table["reason"][1]
    # The crash left no record on disk: the next call tries that run again (and only that one).
    assert not (tmp_path / "out" / "runs" / res.table["run_id"][1] / "record.json").exists()


def test_a_run_interrupted_by_the_user_is_not_recorded_as_done(tmp_path):
    """Ctrl-C reaches the workers too: the coordinator returns what it has with status
    "interrupted", and that run must be run again on resume, not kept as a failure."""
    from types import SimpleNamespace

    from cosim.campaign import _finish_run
    from cosim.results import Status

    task = {"run_id": "abc", "scenario_sha": "x", "overrides": {}, "part": "main", "label": None,
            "run_dir": str(tmp_path / "runs" / "abc"), "save": "summary", "tolerance_m": 1.0}
    (tmp_path / "runs").mkdir()
    result = SimpleNamespace(status=Status("interrupted", "interrupted by the user", 3.0))
    record = _finish_run(task, result, None, 0.0)
    assert record["status"] == "interrupted"
    assert list((tmp_path / "runs").iterdir()) == []  # no folder, no record.json: not done
    # the JSBSim flight complete, Ctrl-C in the point-mass model flown after it: not done either
    late = SimpleNamespace(status=Status("completed", time_s=40.0),
                           model_status={"jsbsim": Status("completed", time_s=40.0),
                                         "pointmass": Status("interrupted", "interrupted by the user", 38.8)})
    assert _finish_run(task, late, None, 0.0)["status"] == "interrupted"
    assert list((tmp_path / "runs").iterdir()) == []


def test_campaign_does_not_import_the_api(tmp_path):
    """Layers point one way (cli -> api -> campaign -> core): a whole sweep, batched reference runs and a
    run alone, runs without ``cosim.api`` ever being imported."""
    f = write(tmp_path / "s.toml", f'name = "s"\nbase = "{PAPER}"\nsave = "full"\ncertificate = false\n'
              '[grid]\nmodel = ["reference"]\nduration_s = [1.0]\n"delay.kind" = ["constant", "sinusoidal"]\n'
              'seed = [1, 2, 3, 4]\n')
    code = (f"import sys; from cosim.campaign import run_sweep; r = run_sweep({str(f)!r}, workers=1, "
            f"out={str(tmp_path / 'out')!r}, report=False); "
            "assert sorted(v.get('batched') or 1 for v in r.records.values()) == [1] * 4 + [2] * 4, r.records; "
            "print(sorted(m for m in sys.modules if m.startswith('cosim.')))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "'cosim.campaign'" in proc.stdout and "'cosim.reference.simulator'" in proc.stdout
    assert "cosim.api" not in proc.stdout


def test_sweep_runs_are_judged_and_saved_like_single_runs(tmp_path):
    """A batched sweep run's folder holds what ``cosim.api.run`` saves for the same scenario: the same files
    (``save = "full"``) and the same summary -- the monitors' outcome and events, the exit code, the metrics
    (the sweep's tolerance set equal to the scenario's)."""
    f = write(tmp_path / "s.toml", f'name = "j"\nbase = "{PAPER}"\nsave = "full"\ncertificate = false\n'
              'tolerance_m = 1.0\n[grid]\nmodel = ["reference"]\nduration_s = [2.0]\n"delay.kind" = ["constant"]\n'
              'seed = [1, 2, 3, 4]\n')
    res = campaign.run_sweep(f, workers=1, out=tmp_path / "out", report=False)
    run = res.plan.runs[1]
    assert res.records[run.run_id]["batched"] == 2
    sc = load_scenario(PAPER, run.overrides)
    assert sc.monitors.tolerance_m == 1.0
    api_run(sc, certificate=False, out=tmp_path / "single")
    swept = tmp_path / "out" / "runs" / run.run_id
    files = {p.name for p in (tmp_path / "single").iterdir()} - {"timing.json"}
    assert files <= {p.name for p in swept.iterdir()} and "summary.json" in files
    single = json.loads((tmp_path / "single" / "summary.json").read_text())
    got = json.loads((swept / "summary.json").read_text())
    assert got["reference"]["outcome"] == single["reference"]["outcome"] and got["reference"]["outcome"]["status"]
    assert got == single
    pd.testing.assert_frame_equal(pd.read_parquet(swept / "timeseries.parquet"),
                                  pd.read_parquet(tmp_path / "single" / "timeseries.parquet"), check_exact=True)


def test_a_metrics_glob_that_matches_nothing_is_reported(tmp_path):
    """A misspelt ``metrics`` glob would drop its columns in silence: the sweep names it (timing and CLI)."""
    import pandas as pd

    from cosim.campaign import build_table, run_sweep

    ideal = ROOT / "scenarios" / "paper_ideal.toml"
    f = write(tmp_path / "m.toml", f'name = "m"\nbase = "{ideal}"\ncertificate = false\n'
                                   'metrics = ["ref.*", "nosuch.*"]\n[grid]\nduration_s = [5.0]\n')
    res = run_sweep(f, workers=1, out=tmp_path / "out", report=False)
    assert res.timing["unmatched_metrics"] == ["nosuch.*"]
    assert any(c.startswith("ref.") for c in res.table.columns)
    # the table is the one build_table filters row by row with the globs
    pd.testing.assert_frame_equal(res.table, build_table(res.plan, res.records))


@pytest.mark.parametrize("workers", [1, 2])
def test_pool_workers_share_the_cores_between_their_blas_threads(workers):
    """A local pool's workers run BLAS on their share of the cores (one each on a 2-core machine with 2
    workers): BLAS threads fighting over the cores made eigenvalue-heavy work up to 7x slower."""
    from threadpoolctl import threadpool_info

    pool = campaign._PoolExecutor(workers)
    try:
        info = pool.submit(threadpool_info).result(timeout=120)
    finally:
        pool.pool.shutdown(wait=True)
    blas = [lib["num_threads"] for lib in info if lib["user_api"] == "blas"]
    assert blas and all(t == max(1, (os.cpu_count() or 1) // workers) for t in blas), info
