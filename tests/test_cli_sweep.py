"""``cosim sweep``: a small real sweep through the command line, the report, and exit code 2 on bad input."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parent.parent
PAPER = ROOT / "scenarios" / "paper.toml"


def cosim(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cosim", *args], capture_output=True, text=True, cwd=ROOT,
                          timeout=timeout)


def test_sweep_writes_table_and_self_contained_report(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(f"""
name = "cli"
base = "{PAPER}"
save = "full"
certificate = false
[grid]
model = ["reference"]
duration_s = [3.0]
"delay.max_delay_s" = [0.5, 1.0]
"delay.kind" = ["constant"]
seed = [1, 2]
""")
    out = tmp_path / "out"
    r = cosim("sweep", str(f), "--workers", "1", "--out", str(out), "--no-progress")
    assert r.returncode == 0, r.stderr
    assert "4 runs" in r.stderr
    table = pd.read_parquet(out / "table.parquet")
    assert len(table) == 4 and (table["status"] == "completed").all()
    assert sorted(set(table["delay.max_delay_s"])) == [0.5, 1.0]
    for run_id in table["run_id"]:  # save = "full": each run's own files
        assert (out / "runs" / run_id / "timeseries.parquet").is_file()
        assert (out / "runs" / run_id / "summary.json").is_file()
    html = (out / "report.html").read_text()
    assert "data:image/png;base64," in html  # the plot against d is embedded
    assert not re.search(r"""(src|href)=["']?(https?:)?//""", html)  # no external resource
    # Started again: nothing to do.
    r2 = cosim("sweep", str(f), "--workers", "1", "--out", str(out), "--no-progress", "--no-report")
    assert r2.returncode == 0 and "0 computed, 4 already done" in r2.stderr


@pytest.mark.parametrize(
    "body, expected",
    [
        ('[grid]\n"delay.max_delya_s" = [0.5]\n', "delay.max_delya_s"),
        ('[grid]\n"delay.max_delay_s" = []\n', "delay.max_delay_s"),
        ('[grid]\nseed = [1]\n[report]\nsections = ["nope"]\n', "sections"),
    ],
)
def test_bad_sweep_exit_code_2(tmp_path, body, expected):
    f = tmp_path / "bad.toml"
    f.write_text(f'name = "bad"\nbase = "{PAPER}"\n{body}')
    r = cosim("sweep", str(f), "--out", str(tmp_path / "out"))
    assert r.returncode == 2, r.stderr
    assert expected in r.stderr
    assert "Traceback" not in r.stderr + r.stdout
    assert not (tmp_path / "out").exists()


def test_dead_dask_address_exit_code_2_without_hanging(tmp_path):
    """A dead scheduler is given up after the connection timeout (campaign.DASK_CONNECT_TIMEOUT_S), not
    waited for: the subprocess' own timeout (a hang) would fail the test. No wall-clock bound here: the
    machine's load sets the interpreter's start-up time."""
    f = tmp_path / "s.toml"
    f.write_text(f'name = "d"\nbase = "{PAPER}"\n[grid]\nseed = [1]\n')
    r = cosim("sweep", str(f), "--dask", "tcp://127.0.0.1:1", "--out", str(tmp_path / "out"), timeout=240)
    assert r.returncode == 2, r.stderr
    assert "--dask" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("address", ["foo", "tcp://127.0.0.1:notaport"])
def test_malformed_dask_address_exit_code_2_at_once(tmp_path, address):
    """A malformed address is refused by its form, before any connection (it used to time out and print the
    client's traceback from its __del__)."""
    f = tmp_path / "s.toml"
    f.write_text(f'name = "d"\nbase = "{PAPER}"\n[grid]\nseed = [1]\n')
    r = cosim("sweep", str(f), "--dask", address, "--out", str(tmp_path / "out"), timeout=240)
    assert r.returncode == 2, r.stderr
    assert "--dask" in r.stderr and "host:port" in r.stderr and "Traceback" not in r.stderr + r.stdout


def test_workers_and_dask_together_exit_code_2(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text(f'name = "d"\nbase = "{PAPER}"\n[grid]\nseed = [1]\n')
    r = cosim("sweep", str(f), "--workers", "2", "--dask", "tcp://127.0.0.1:1")
    assert r.returncode == 2 and "--workers" in r.stderr


def test_missing_sweep_file_exit_code_2(tmp_path):
    r = cosim("sweep", str(tmp_path / "none.toml"))
    assert r.returncode == 2 and "none.toml" in r.stderr


def test_report_puts_the_paper_tables_beside_the_measured_values(tmp_path):
    """The Table 2 / Table 3 sections from a planned sweep with given records and certificates."""
    from cosim import campaign
    from cosim.report.sweep import write_sweep_report

    f = tmp_path / "pt.toml"
    f.write_text(f"""
name = "pt"
base = "{PAPER}"
[[parts]]
name = "table2"
[parts.grid]
seed = [1]
[[parts.cases]]
"delay.max_delay_s" = 0.5
"delay.max_rate" = 0.3
[[parts.cases]]
"delay.max_delay_s" = 0.7
"delay.max_rate" = 0.5
[[parts]]
name = "table3_reference"
[parts.grid]
seed = [1, 2]
[[parts.cases]]
label = "Fully connected"
"topology.kind" = "complete"
""")
    plan = campaign.plan_sweep(f)
    records, certs = {}, {}
    for k, run in enumerate(plan.runs):
        t_conv = None if k == 3 else 10.0 + k  # one Table 3 seed never converges
        records[run.run_id] = {"status": "completed", "summary": {"reference": {
            "final_time_s": 60.0, "convergence_time_s": t_conv, "convergence_time_1pct_s": t_conv,
            "final_formation_error_m": [0.1 * k, 0.0]}}}
        d = run.scenario["delay"]["max_delay_s"]
        certs[run.cert_key] = {"ok": True, "certificate": {"exact_margin_s": None, "criteria": {
            "paper": {"feasible": d < 0.6, "max_delay_s": 0.354, "unbounded": False, "verified": True},
            "wirtinger": {"feasible": True, "max_delay_s": 2.25, "unbounded": False, "verified": True}}}}
    table = campaign.build_table(plan, records, certs)
    result = campaign.SweepResult(table=table, out=tmp_path, plan=plan, records=records, timing={"wall_s": 1.0})
    html = write_sweep_report(result, tmp_path / "report.html").read_text()
    t2 = html[html.index('id="paper_table2"'):html.index('id="paper_table3"')]
    assert "paper: LMI feasible?" in t2 and "wirtinger d*(rho) [s]" in t2
    rows = re.findall(r"<tr>(.*?)</tr>", t2)
    cells = [c for c in (re.findall(r"<td[^>]*>(.*?)</td>", r) for r in rows) if c]
    # (d, rho), the paper's claim, then per criterion its verdict and d*.
    assert cells[0][:7] == ["0.5", "0.3", "Yes", "Yes", "0.354", "Yes", "2.25"]
    assert cells[1][:7] == ["0.7", "0.5", "Yes", "No", "0.354", "Yes", "2.25"]
    assert "∞" in cells[0]  # no crossing: an infinite exact margin
    t3 = html[html.index('id="paper_table3"'):]
    row = next(c for c in (re.findall(r"<td[^>]*>(.*?)</td>", r) for r in re.findall(r"<tr>(.*?)</tr>", t3)) if c)
    assert row[0] == "Fully connected" and "15" in row  # the paper's 15 s beside the measured value
    assert "12" in row and "1/2" in row  # the converged seed's time (10 + 2) and the count
