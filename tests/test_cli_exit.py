"""How ``cosim`` ends: exit codes of ``cosim run``, Ctrl-C anywhere, bugs, the version, output folders.

The expected codes are the table of ``cosim/outcomes.py`` (0 converged, 3 not converged, 4 safety or
degraded, 5 diverged, 6 failed, 130 interrupted, 2 bad input, 1 internal error), written out here.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cosim.cli import main
from cosim.outcomes import Event, Outcome, exit_code
from cosim.scenario_io import dump_toml

ROOT = Path(__file__).resolve().parent.parent
PAPER_IDEAL = ROOT / "scenarios" / "paper_ideal.toml"


def short_reference(path: Path, **changes) -> Path:
    """The paper's ideal experiment, 3 s, with dotted-key changes, written to ``path``."""
    import tomllib

    from cosim.scenario import apply_overrides

    data = apply_overrides(tomllib.loads(PAPER_IDEAL.read_text()), {"duration_s": 3.0, **changes})
    path.write_text(dump_toml(data))
    return path


# ----- the exit code of a run ---------------------------------------------------------------------------------
def test_exit_code_from_outcomes_and_events():
    ok = Outcome("converged")
    assert exit_code({"reference": ok, "jsbsim": ok}, []) == 0
    slow = {"reference": ok, "jsbsim": Outcome("not_converged")}
    assert exit_code(slow, []) == 3
    close = Event("separation", "jsbsim", 3.0, "safety", (0, 1))
    assert exit_code({"reference": ok, "jsbsim": ok}, [close]) == 4
    rocking = Event("oscillation", "jsbsim", 3.0, "degraded", (0,))
    assert exit_code({"reference": ok, "jsbsim": ok}, [rocking]) == 4
    note = Event("fault", "network", 3.0, "info", (2,))
    assert exit_code({"reference": ok, "jsbsim": ok}, [note]) == 0  # a fault of the timeline is not a verdict
    assert exit_code({**slow, "jsbsim": Outcome("diverged")}, [close]) == 5
    assert exit_code({"reference": ok, "jsbsim": Outcome("failed")}, []) == 6
    assert exit_code({"reference": Outcome("interrupted"), "jsbsim": Outcome("failed")}, []) == 130
    assert exit_code({"reference": ok, "jsbsim": ok}, [], internal_error=True) == 1


def test_a_certificate_that_failed_is_an_internal_error():
    """A certificate whose computation raised (or whose region block did) makes the run exit 1, however well
    the fleet flew: part of the run's answer is missing because of a bug."""
    from cosim.results import certificate_error

    assert certificate_error({"error": "ValueError: x"}) == "ValueError: x"
    assert certificate_error({"criteria": {}, "region": {"status": "error", "reason": "failed: y"}}) == "failed: y"
    assert certificate_error({"criteria": {}, "region": {"status": "not_certified", "reason": "z"}}) is None
    assert certificate_error(None) is None


@pytest.mark.slow  # about 10 s: two certificates and a 90 s reference run of 10 agents
def test_cosim_run_exits_0_when_it_converges_3_when_not_yet_and_5_when_it_diverges(capsys, tmp_path):
    good = short_reference(tmp_path / "good.toml", duration_s=20.0)  # the reference settles by ~9 s
    assert main(["run", str(good), "--out", str(tmp_path / "good"), "--no-report", "--no-progress"]) == 0
    assert "reference converged" in capsys.readouterr().err
    short = short_reference(tmp_path / "short.toml")  # 3 s: still acquiring
    assert main(["run", str(short), "--out", str(tmp_path / "short"), "--no-report", "--no-progress"]) == 3
    # complete graph of 10, alpha = 0.1, gamma = 0.2, constant delay 2 s: beyond the exact margin (1.07 s);
    # the rightmost root has Re s = +0.24 1/s, so an error of ~100 m passes 1e9 m near t = 68 s
    bad = short_reference(tmp_path / "bad.toml", **{
        "topology.kind": "complete", "agents.count": 10, "agents.formation": "line", "control.alpha": 0.1,
        "control.gamma": 0.2, "delay.kind": "constant", "delay.max_delay_s": 2.0, "duration_s": 90.0})
    assert main(["run", str(bad), "--out", str(tmp_path / "bad"), "--no-report", "--no-progress"]) == 5
    err = capsys.readouterr().err.split("wrote")[-2]  # the bad run's lines
    # the divergence monitor (cosim.monitors) sees the growth long before the 1e9 m blow-up near 68 s
    when = float(err.split("reference diverged at t = ")[1].split(" s")[0])
    assert 15.0 <= when < 68.0 and (tmp_path / "bad" / "summary.json").is_file()


# ----- Ctrl-C --------------------------------------------------------------------------------------------------
def _interrupt(*args, **kwargs):
    raise KeyboardInterrupt


def _only_line(capsys) -> str:
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1, lines
    return lines[0]


def test_ctrl_c_during_the_certificate(monkeypatch, capsys):
    import cosim.stability

    monkeypatch.setattr(cosim.stability, "paper_table", _interrupt)
    assert main(["certify", "--paper-table"]) == 130
    assert _only_line(capsys) == "interrupted; nothing was written"


def test_ctrl_c_before_the_flight_says_nothing_was_written(monkeypatch, capsys, tmp_path):
    import cosim.api

    monkeypatch.setattr(cosim.api, "run", _interrupt)
    out = tmp_path / "out"
    assert main(["run", str(PAPER_IDEAL), "--out", str(out), "--no-progress"]) == 130
    assert _only_line(capsys) == f"interrupted; nothing was written to {out}/"
    assert not out.exists()


def test_ctrl_c_during_a_sweep_says_what_is_kept(monkeypatch, capsys, tmp_path):
    import cosim.campaign

    monkeypatch.setattr(cosim.campaign, "run_sweep", _interrupt)
    sweep = tmp_path / "s.toml"
    sweep.write_text(f'name = "s"\nbase = "{PAPER_IDEAL}"\n[grid]\nseed = [1, 2]\n')
    out = tmp_path / "out"
    assert main(["sweep", str(sweep), "--out", str(out), "--no-progress"]) == 130
    line = _only_line(capsys)
    assert line.startswith("interrupted; ") and f"{out}/runs" in line and "resume" in line


@pytest.mark.jsbsim
def test_ctrl_c_during_the_flight_keeps_the_data_and_exits_130(monkeypatch, capsys, tmp_path):
    """The coordinator turns Ctrl-C into status "interrupted"; the run is saved and the exit code is 130."""
    from cosim.flight import fleet as fleet_mod

    advance = fleet_mod.LocalShard.advance
    flown = {"steps": 0}

    def advance_then_interrupt(self, steps):
        flown["steps"] += steps
        if flown["steps"] > 480:  # about 1 s of flight at the default 480 Hz (the fleet steps between events)
            raise KeyboardInterrupt
        advance(self, steps)

    monkeypatch.setattr(fleet_mod.LocalShard, "advance", advance_then_interrupt)
    out = tmp_path / "out"
    scenario = ROOT / "scenarios" / "paper_tracking.toml"
    assert main(["run", str(scenario), "--out", str(out), "--no-report", "--no-progress"]) == 130
    err = capsys.readouterr().err
    assert "jsbsim    interrupted" in err and "(the data up to the interruption)" in err
    assert err.count("interrupted;") == 0  # the command's own account, not main's generic line
    assert (out / "summary.json").is_file() and (out / "timeseries.parquet").is_file()


def test_real_ctrl_c_during_the_certificate_exits_130():
    """SIGINT to the whole process group, as a terminal sends it, during ``cosim certify --paper-table``, 8 s in:
    inside the table's Clarabel solves (imports take ~1.5 s, the table ~22 s). Clarabel stops on the signal but
    swallows the KeyboardInterrupt; before cosim.interrupts the command finished and exited 0 (at 6, 10 and 15 s
    alike)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "cosim", "certify", "--paper-table"], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    time.sleep(8.0)
    os.killpg(proc.pid, signal.SIGINT)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert err.strip().splitlines() == ["interrupted; nothing was written"], err
    assert out == ""


# ----- bugs -------------------------------------------------------------------------------------------------
def test_an_unexpected_exception_is_one_line_and_a_traceback_file(monkeypatch, capsys):
    import cosim.stability

    def broken():
        raise RuntimeError("the solver returned a shape (2, 3)\nsecond line")

    monkeypatch.setattr(cosim.stability, "paper_table", broken)
    assert main(["certify", "--paper-table"]) == 1
    line = _only_line(capsys)
    head = ("internal error: RuntimeError: the solver returned a shape (2, 3); second line "
            "(a bug in cosim; full traceback in ")
    assert line.startswith(head) and line.endswith(")"), line
    path = Path(line[len(head):-1])
    try:
        text = path.read_text()
        assert "Traceback" in text and "broken" in text and "second line" in text
    finally:
        path.unlink()


def test_version_in_process(capsys):
    assert main(["--version"]) == 0
    cap = capsys.readouterr()
    assert cap.out == "cosim 0.1.0\n" and cap.err == ""


# ----- output folders across runs ----------------------------------------------------------------------------
def test_rerun_into_a_used_folder_needs_overwrite_which_removes_the_old_report(capsys, tmp_path):
    f = short_reference(tmp_path / "s.toml", duration_s=20.0)  # converges: exit 0
    out = tmp_path / "out"
    (tmp_path / "keep").mkdir()
    assert main(["run", str(f), "--out", str(out), "--no-progress"]) == 0
    assert (out / "report.html").is_file()
    (out / "my-notes.txt").write_text("mine")
    capsys.readouterr()
    assert main(["run", str(f), "--out", str(out), "--no-progress", "--no-report"]) == 2
    assert "--overwrite" in _only_line(capsys)
    assert (out / "report.html").is_file()  # refused: untouched
    assert main(["run", str(f), "--out", str(out), "--no-progress", "--no-report", "--overwrite"]) == 0
    assert not (out / "report.html").exists()  # the old run's report does not outlive it
    assert (out / "summary.json").is_file() and (out / "my-notes.txt").read_text() == "mine"


def test_a_ctrl_c_a_native_call_swallows_is_raised_again():
    """The guard of cosim.interrupts without a solver: a SIGINT whose KeyboardInterrupt is caught and dropped
    (what Clarabel does) is raised again by ``check``; without a SIGINT ``check`` does nothing, and the handler
    the guard replaced is put back."""
    from cosim import interrupts

    before = signal.getsignal(signal.SIGINT)
    previous = interrupts.install()
    try:
        interrupts.check()  # nothing requested
        try:
            signal.raise_signal(signal.SIGINT)
        except KeyboardInterrupt:
            pass  # swallowed, as by the native solver
        with pytest.raises(KeyboardInterrupt):
            interrupts.check()
    finally:
        interrupts.restore(previous)
    assert signal.getsignal(signal.SIGINT) is before
    interrupts.install()  # the flag is cleared by the next install
    interrupts.restore(before)
    interrupts.check()
