"""The command line turns bad input into a one-line message and exit code 2, never a traceback."""

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def cosim(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "cosim", *args], capture_output=True, text=True, cwd=cwd, timeout=120)


def test_help_lists_commands():
    r = cosim("--help")
    assert r.returncode == 0
    assert "run" in r.stdout


@pytest.mark.parametrize(
    "content, expected",
    [
        ("name = 'x'\n", "agents"),
        ("[agents]\ncount = 2\noffsets_m = [[0, 0, 0], [0, 30, 0]]\n[delay]\nmax_rate = 1.5\n", "delay.max_rate"),
        ("[agents]\ncount = 2\noffsets_m = [[0, 0, 0], [0, 30, 0]]\n[control]\nalhpa = 1\n", "control.alhpa"),
        # a value in brackets must reach the user verbatim (not be taken for console markup)
        ("[agents]\ncount = 2\noffsets_m = [[0, 0, 0], [0, 30, 0]]\n[topology]\nkind = '[star]'\n", "'[star]'"),
    ],
)
def test_bad_scenario_exit_code_2(tmp_path, content, expected):
    f = tmp_path / "bad.toml"
    f.write_text(content)
    r = cosim("run", str(f), "--out", str(tmp_path / "out"))
    assert r.returncode == 2, r.stderr
    assert expected in r.stderr
    assert "Traceback" not in r.stderr + r.stdout


def test_missing_scenario_file(tmp_path):
    r = cosim("run", str(tmp_path / "none.toml"))
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    assert "none.toml" in r.stderr


def test_identify_out_that_is_a_file_is_bad_input(tmp_path):
    """Checked before the identification flies: exit 2 naming --out, not an internal error after it."""
    f = tmp_path / "a_file"
    f.write_text("x")
    r = cosim("identify", "aerosonde", "--out", str(f))
    assert r.returncode == 2, r.stderr
    assert "--out" in r.stderr and "Traceback" not in r.stderr + r.stdout
