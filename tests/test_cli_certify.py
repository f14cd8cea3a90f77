"""``cosim certify`` / ``cosim margin`` and the certify facade: JSON shape, the paper's Table 2, bad input."""

import json
from pathlib import Path

import pytest

from cosim.cli import main
from cosim.network import topology as topo
from cosim.scenario import load_scenario, scenario_from_dict
from cosim.stability import CRITERIA, certify, certify_scenario

ROOT = Path(__file__).resolve().parent.parent


def _not_json(name):
    raise AssertionError(f"{name} is not JSON (the CLI must print null for an infinite or undefined value)")


def run_json(capsys, args):
    """The command's JSON, parsed strictly: Python's json accepts NaN and Infinity, which are not JSON."""
    rc = main(args)
    out = capsys.readouterr().out
    assert rc == 0, out
    return json.loads(out, parse_constant=_not_json)


def test_paper_table(capsys):
    rows = run_json(capsys, ["certify", "--paper-table", "--json"])
    assert [(r["d"], r["rho"], r["paper_claim"]) for r in rows] == [
        (0.5, 0.3, True), (0.7, 0.5, True), (1.0, 0.6, False), (1.2, 0.7, False)]
    crit = [r["criteria"] for r in rows]
    # THEORY.md 2.2: the paper's own LMI holds at (0.5, 0.3) but not at (0.7, 0.5)
    assert crit[0]["paper"]["feasible"] is True and crit[1]["paper"]["feasible"] is False
    # a correct, less conservative criterion certifies every row (the loop is stable for any constant delay)
    for c in crit:
        assert c["wirtinger"]["feasible"] and c["wirtinger"]["verified"]
        assert c["small_gain"]["feasible"] and c["small_gain"]["verified"]
    # d*(rho) at rho = 0.5 / 0.6 / 0.7 (THEORY.md 2.2)
    for c, jensen, wirt in zip(crit[1:], (0.75, 0.74, 0.74), (2.26, 1.68, 1.51), strict=True):
        assert c["jensen"]["max_delay_s"] == pytest.approx(jensen, abs=0.015)
        assert c["wirtinger"]["max_delay_s"] == pytest.approx(wirt, abs=0.02)
    assert crit[0]["delay_independent"]["unbounded"] and crit[1]["delay_independent"]["max_delay_s"] == 0.0
    assert all(r["exact_margin_s"] is None for r in rows)
    assert all(r["soundness_violations"] == [] for r in rows)


def test_certify_topology_json_finite_margin(capsys):
    res = run_json(capsys, ["certify", "-t", "complete:3", "--alpha", "0.2", "--gamma", "0.3",
                            "--rho", "0.5", "--d", "0.7", "--json"])
    assert set(res["criteria"]) == set(CRITERIA)
    m = res["exact_margin_s"]
    assert m == pytest.approx(1.0651, abs=2e-4)
    for name, e in res["criteria"].items():
        assert {"feasible", "max_delay_s", "verified"} <= set(e)
        if e["max_delay_s"] is not None:
            assert e["max_delay_s"] <= m, name
        assert name == "small_gain" or e["method"] == "modal"
    assert res["criteria"]["wirtinger"]["feasible"] is True
    assert res["criteria"]["small_gain"]["feasible"] is False  # finite margin: cannot hold for all delays
    assert res["soundness_violations"] == []


def test_certify_table_output(capsys):
    assert main(["certify", "-t", "ring:5", "--rho", "0.2", "--d", "0.3", "--criteria", "jensen,small_gain"]) == 0
    out = capsys.readouterr().out
    assert "jensen" in out and "small_gain" in out and "exact constant-delay margin" in out


def test_margin_command(capsys):
    res = run_json(capsys, ["margin", "-t", "paper", "--json"])
    assert res["exact_margin_s"] is None
    by_tau = {r["tau_s"]: r["roots"][0]["real"] for r in res["rightmost_roots"]}
    assert by_tau[0.0] == pytest.approx(-0.5, abs=1e-6) and by_tau[2.0] == pytest.approx(-0.13, abs=0.01)
    res = run_json(capsys, ["margin", "-t", "complete:3", "--alpha", "0.2", "--gamma", "0.3", "--tau", "1.0",
                            "--json"])
    assert res["exact_margin_s"] == pytest.approx(1.0651, abs=2e-4)
    assert res["rightmost_roots"][0]["roots"][0]["real"] < 0


def test_margin_text_shows_only_confirmed_roots(capsys):
    """A lone agent has no delayed term: s^2 + s + 1 = 0, roots -0.5 +- 0.866j at every delay. The collocation
    offers further candidates that the refinement does not confirm; the text shows the root alone and says how
    many candidates it left out."""
    assert main(["margin", "-t", "complete:1"]) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("tau = 1 s")]
    assert lines and lines[0].startswith("tau = 1 s: -0.5+0.866j") and "unconfirmed candidate" in lines[0]
    assert lines[0].count("j") == 1 + lines[0].count("json")


@pytest.mark.parametrize(
    "args, field",
    [
        (["certify", "-t", "paper", "--rho", "1.2"], "rho"),
        (["certify", "-t", "paper", "--rho", "0.3", "--d", "-1"], "d"),
        (["certify", "-t", "paper", "--rho", "0.3", "--alpha", "0"], "alpha"),
        (["certify", "-t", "paper", "--rho", "0.3", "--gamma", "-1"], "gamma"),
        (["certify", "-t", "hexagon:3", "--rho", "0.3"], "topology"),
        (["certify", "-t", "paper"], "--rho"),
        (["certify"], "certify"),
        (["certify", "--paper-table", "-t", "paper", "--rho", "0.1"], "certify"),
        (["certify", "-t", "paper", "--rho", "0.1", "--criteria", "lyapunov"], "criteria"),
        (["margin", "-t", "paper", "--alpha", "-2"], "alpha"),
        (["margin", "-t", "paper", "--tau", "-1"], "--tau"),
        (["certify", "does-not-exist.toml"], "scenario"),
    ],
)
def test_bad_input_exit_code_2(capsys, args, field):
    assert main(args) == 2
    captured = capsys.readouterr()
    assert field in captured.err
    assert "Traceback" not in captured.err + captured.out


def test_certify_scenario_paper_flown_and_reference_loops():
    sc = load_scenario(ROOT / "scenarios" / "paper.toml")
    res = certify_scenario(sc, max_delay=False)
    # the JSBSim loop holds the law at 20 Hz: a sawtooth delay, no rate bound; the reference keeps rho = 0.5
    assert res["d"] == 0.7 and res["rho"] is None and res["loop"]["rate_bounded"] is False
    assert res["loop"]["effective_max_delay_s"] == pytest.approx(0.75)
    assert res["criteria"]["paper"]["status"] == "not_applicable"
    ref = res["reference"]
    assert ref["loop"]["rate_bounded"] and ref["loop"]["rate"] == 0.5
    assert ref["criteria"]["wirtinger"]["feasible"] and ref["criteria"]["jensen"]["feasible"]
    assert ref["criteria"]["paper"]["feasible"] is False
    json.dumps(res, allow_nan=False)  # raises on NaN or inf anywhere in the result
    data = sc.to_toml_dict()
    data["delay"] = {"kind": "constant", "max_delay_s": 0.9, "max_rate": 0.5}
    data["model"] = "reference"
    res = certify_scenario(scenario_from_dict(data), max_delay=False)
    assert res["rho"] == 0.0 and res["constant_delay_stable"] is True


def test_certify_skips_expensive_full_lmis_within_budget():
    g = topo.random_connected(12, 0.3, 1)
    res = certify(g, 1.0, 1.0, 0.3, 0.5, criteria=["wirtinger", "small_gain"], budget_s=1.0)
    e = res["criteria"]["wirtinger"]
    assert e["status"] == "skipped" and "budget of 1 s" in e["reason"]
    assert e["feasible"] is None and e["bound"]["kind"] == "unknown" and not e["unbounded"]
    assert res["criteria"]["small_gain"]["radius"] > 0
    # alpha gamma^2 >= 1: no characteristic root reaches the imaginary axis on any graph (THEORY.md 2.3,
    # Gershgorin), so the exact margin is infinite, reported as None -- whatever the random graph
    assert res["exact_margin_s"] is None
