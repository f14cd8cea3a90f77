"""A catalogue of bad inputs: each one is refused before anything runs.

For every case the command line must exit with 2, print exactly one line on stderr that names the field
(``error: <field>: got <value>; <what is allowed>``, or click's message naming the option), print no
traceback, and write nothing: the ``--out`` folder must not exist afterwards. Most cases go through
``cosim.cli.main(argv)`` in this process; a few run the real entry point (``python -m cosim``).

Every scenario case is a valid scenario with one thing changed, so the case tests that one check; the
base scenarios are short (2 s), so that a check that wrongly lets a case through fails fast on the exit
code rather than hanging.
"""

from __future__ import annotations

import copy
import os
import subprocess
import sys
from pathlib import Path

import pytest

from cosim.cli import main
from cosim.scenario_io import dump_toml

ROOT = Path(__file__).resolve().parent.parent
PAPER_IDEAL = ROOT / "scenarios" / "paper_ideal.toml"
OFFSETS = [[0.0, 50.0, 0.0], [0.0, -50.0, 0.0], [50.0, 0.0, 0.0]]

#: Ideal model only: no JSBSim check applies.
REFERENCE = {
    "name": "bad", "seed": 1, "duration_s": 2.0, "model": "reference",
    "agents": {"count": 3, "offsets_m": OFFSETS},
    "topology": {"kind": "paper"},
    "delay": {"kind": "constant", "max_delay_s": 0.5, "max_rate": 0.5},
    "initial": {"kind": "box"},
}
#: JSBSim and reference, flyable: the flight checks apply.
BOTH = {
    "name": "bad_flight", "seed": 1, "duration_s": 2.0, "model": "both",
    "agents": {"count": 3, "offsets_m": OFFSETS},
    "topology": {"kind": "paper"},
    "reference": {"position_m": [0.0, 0.0, -300.0], "velocity_mps": [20.0, 0.0, 0.0]},
    "delay": {"kind": "constant", "max_delay_s": 0.5, "max_rate": 0.5},
    "initial": {"kind": "flyable", "relative_to": "slot", "position_min_m": [-2.0, -2.0, 0.0],
                "position_max_m": [2.0, 2.0, 0.0], "speed_range_mps": [19.5, 20.5], "course_range_deg": [-2.0, 2.0]},
    "flight": {"min_altitude_m": 100.0},
}
DELETE = object()


def scenario_text(base: dict, changes: dict) -> str:
    """``base`` with dotted keys replaced (or removed: ``DELETE``), as TOML."""
    data = copy.deepcopy(base)
    for dotted, value in changes.items():
        node = data
        *parents, leaf = dotted.split(".")
        for key in parents:
            node = node.setdefault(key, {})
        if value is DELETE:
            node.pop(leaf, None)
        else:
            node[leaf] = value
    return dump_toml(data)


# (id, base, changes, text that the message must contain)
SCENARIO_CASES = [
    # top level
    ("name-empty", REFERENCE, {"name": ""}, "name"),
    ("name-climbs", REFERENCE, {"name": "../elsewhere"}, "name"),
    ("name-nests", REFERENCE, {"name": "a/b"}, "name"),
    ("name-dot", REFERENCE, {"name": "."}, "name"),
    ("name-300-bytes", REFERENCE, {"name": "a" * 300}, "name"),
    ("name-control-character", REFERENCE, {"name": "a\x01b"}, "name"),
    ("seed-negative", REFERENCE, {"seed": -1}, "seed"),
    ("seed-float", REFERENCE, {"seed": 1.5}, "seed"),
    ("seed-string", REFERENCE, {"seed": "one"}, "seed"),
    ("duration-zero", REFERENCE, {"duration_s": 0.0}, "duration_s"),
    ("duration-negative", REFERENCE, {"duration_s": -5.0}, "duration_s"),
    ("duration-inf", REFERENCE, {"duration_s": float("inf")}, "duration_s"),
    ("duration-nan", REFERENCE, {"duration_s": float("nan")}, "duration_s"),
    ("duration-1e9", REFERENCE, {"duration_s": 1e9}, "duration_s"),  # beyond cosim.limits.TIME_MAX_S
    ("duration-1e6", REFERENCE, {"duration_s": 1e6}, "GiB"),  # inside it, refused by the memory estimate
    ("duration-1e6-both", BOTH, {"duration_s": 1e6}, "GiB"),
    ("duration-string", REFERENCE, {"duration_s": "long"}, "duration_s"),
    ("model-unknown", REFERENCE, {"model": "jsbsim"}, "model"),
    ("model-number", REFERENCE, {"model": 3}, "model"),
    ("unknown-top-key", REFERENCE, {"colour": "red"}, "colour"),
    ("section-not-table", REFERENCE, {"control": 3}, "control"),
    ("agents-missing", REFERENCE, {"agents": DELETE}, "agents"),
    # agents
    ("count-zero", REFERENCE, {"agents.count": 0}, "agents.count"),
    ("count-negative", REFERENCE, {"agents.count": -1}, "agents.count"),
    ("count-huge", REFERENCE, {"agents.count": 100000}, "agents.count"),
    ("count-float", REFERENCE, {"agents.count": 2.5}, "agents.count"),
    ("count-string", REFERENCE, {"agents.count": "three"}, "agents.count"),
    ("count-offsets-mismatch", REFERENCE, {"agents.count": 4}, "offsets_m"),
    ("offsets-2d", REFERENCE, {"agents.offsets_m": [[0, 0], [0, 50], [50, 0]]}, "agents.offsets_m"),
    ("offsets-strings", REFERENCE, {"agents.offsets_m": ["a", "b", "c"]}, "agents.offsets_m"),
    ("offsets-inf", REFERENCE, {"agents.offsets_m": [[float("inf"), 0, 0], [0, 50, 0], [50, 0, 0]]},
     "agents.offsets_m"),
    ("offsets-too-close", REFERENCE, {"agents.offsets_m": [[0, 0, 0], [0, 5, 0], [50, 0, 0]]}, "safety_distance"),
    ("aircraft-unknown", BOTH, {"agents.aircraft": "concorde"}, "agents.aircraft"),
    ("formation-unknown", REFERENCE, {"agents.formation": "circle"}, "agents.formation"),
    ("spacing-zero", REFERENCE, {"agents.formation": "line", "agents.spacing_m": 0.0}, "spacing_m"),
    ("agents-unknown-key", REFERENCE, {"agents.cuont": 3}, "agents.cuont"),
    # topology
    ("topology-unknown", REFERENCE, {"topology.kind": "hexagon"}, "topology.kind"),
    ("topology-paper-4", REFERENCE, {"agents.count": 4, "agents.formation": "line"}, "paper"),
    ("ring-of-two", REFERENCE, {"topology.kind": "ring", "agents.count": 2, "agents.formation": "line"},
     "agents.count: got 2; topology.kind = 'ring'"),
    ("edges-repeated", REFERENCE, {"topology.kind": "edges", "topology.edges": [[0, 1], [1, 0], [1, 2]]},
     "each edge once"),
    ("random-no-probability", REFERENCE, {"topology.kind": "random", "topology.seed": 1}, "probability"),
    ("random-probability-2", REFERENCE, {"topology.kind": "random", "topology.probability": 2.0,
                                         "topology.seed": 1}, "probability"),
    ("edges-none", REFERENCE, {"topology.kind": "edges"}, "topology.edges"),
    ("edges-self-loop", REFERENCE, {"topology.kind": "edges", "topology.edges": [[0, 1], [1, 1]]}, "topology.edges"),
    ("edges-out-of-range", REFERENCE, {"topology.kind": "edges", "topology.edges": [[0, 1], [1, 7]]},
     "topology.edges"),
    ("edges-weight-negative", REFERENCE, {"topology.kind": "edges", "topology.edges": [[0, 1], [1, 2]],
                                          "topology.weights": [1.0, -1.0]}, "topology.weights"),
    ("edges-weights-count", REFERENCE, {"topology.kind": "edges", "topology.edges": [[0, 1], [1, 2]],
                                        "topology.weights": [1.0]}, "topology.weights"),
    ("adjacency-asymmetric", REFERENCE, {"topology.kind": "adjacency",
                                         "topology.adjacency": [[0, 1, 0], [0, 0, 1], [0, 1, 0]]}, "symmetric"),
    ("adjacency-shape", REFERENCE, {"topology.kind": "adjacency", "topology.adjacency": [[0, 1], [1, 0]]},
     "topology.adjacency"),
    ("adjacency-negative", REFERENCE, {"topology.kind": "adjacency",
                                       "topology.adjacency": [[0, -1, 0], [-1, 0, 1], [0, 1, 0]]},
     "greater than or equal to 0"),
    ("topology-weight-zero", REFERENCE, {"topology.weight": 0.0}, "topology.weight"),
    ("topology-weight-1e300", REFERENCE, {"topology.weight": 1e300}, "topology.weight"),
    ("edges-weight-1e300", REFERENCE, {"topology.kind": "edges", "topology.edges": [[0, 1], [1, 2]],
                                       "topology.weights": [1e300, 1.0]}, "topology.weights"),
    ("adjacency-ragged", REFERENCE, {"topology.kind": "adjacency",
                                     "topology.adjacency": [[0, 1, 0], [1, 0], [0, 1, 0]]}, "topology.adjacency"),
    ("random-seed-negative", REFERENCE, {"topology.kind": "random", "topology.probability": 0.5,
                                         "topology.seed": -1}, "topology.seed"),
    # control
    ("alpha-zero", REFERENCE, {"control.alpha": 0.0}, "control.alpha"),
    ("alpha-negative", REFERENCE, {"control.alpha": -1.0}, "control.alpha"),
    ("alpha-nan", REFERENCE, {"control.alpha": float("nan")}, "control.alpha"),
    ("gamma-zero", REFERENCE, {"control.gamma": 0.0}, "control.gamma"),
    ("gamma-inf", REFERENCE, {"control.gamma": float("inf")}, "control.gamma"),
    ("alpha-1e300", REFERENCE, {"control.alpha": 1e300}, "control.alpha"),
    # numbers are numbers: pydantic would read "1.5" as 1.5 and true as 1
    ("alpha-text", REFERENCE, {"control.alpha": "1.5"}, "control.alpha"),
    ("alpha-boolean", REFERENCE, {"control.alpha": True}, "control.alpha"),
    ("count-boolean", REFERENCE, {"agents.count": True, "agents.formation": "line"}, "agents.count"),
    ("seed-boolean", REFERENCE, {"seed": True}, "seed"),
    ("delay-text", REFERENCE, {"delay.max_delay_s": "0.5"}, "delay.max_delay_s"),
    ("gamma-1e-300", REFERENCE, {"control.gamma": 1e-300}, "control.gamma"),
    ("law-unknown", REFERENCE, {"control.law": "fast"}, "control.law"),
    ("control-rate-zero", REFERENCE, {"control.control_rate_hz": 0.0}, "control.control_rate_hz"),
    ("control-rate-above-fdm", REFERENCE, {"control.control_rate_hz": 500.0}, "control.control_rate_hz"),
    ("control-unknown-key", REFERENCE, {"control.alhpa": 1.0}, "control.alhpa"),
    ("control-period-vs-loop", BOTH, {"control.alpha": 30.0, "control.gamma": 3.0}, "control.control_rate_hz"),
    # reference
    ("reference-position-2d", REFERENCE, {"reference.position_m": [0.0, 0.0]}, "reference.position_m"),
    ("reference-position-1e300", REFERENCE, {"reference.position_m": [1e300, 0.0, -300.0]}, "reference.position_m"),
    ("reference-velocity-1e200", REFERENCE, {"reference.velocity_mps": [1e200, 0.0, 0.0]}, "reference.velocity_mps"),
    ("reference-velocity-string", REFERENCE, {"reference.velocity_mps": ["fast", 0.0, 0.0]},
     "reference.velocity_mps"),
    ("reference-acceleration-nan", REFERENCE, {"reference.acceleration_mps2": [float("nan"), 0.0, 0.0]},
     "reference.acceleration_mps2"),
    ("reference-speed-zero-flight", BOTH, {"reference.velocity_mps": [0.0, 0.0, 0.0]}, "reference.velocity_mps"),
    ("reference-speed-below-stall", BOTH, {"reference.velocity_mps": [10.0, 0.0, 0.0]}, "reference.velocity_mps"),
    ("reference-speed-above-top", BOTH, {"reference.velocity_mps": [60.0, 0.0, 0.0]}, "reference.velocity_mps"),
    ("reference-speed-above-max", BOTH, {"flight.max_speed_mps": 19.0}, "reference.velocity_mps"),
    ("reference-accel-50", BOTH, {"reference.acceleration_mps2": [50.0, 0.0, 0.0]}, "reference.acceleration_mps2"),
    ("reference-accel-along", BOTH, {"reference.acceleration_mps2": [5.0, 0.0, 0.0], "duration_s": 0.5},
     "reference.acceleration_mps2"),
    ("reference-accel-cross", BOTH, {"reference.acceleration_mps2": [0.0, 9.0, 0.0], "duration_s": 0.1},
     "reference.acceleration_mps2"),
    ("reference-accel-up", BOTH, {"reference.acceleration_mps2": [0.0, 0.0, -15.0], "duration_s": 0.1},
     "reference.acceleration_mps2"),
    ("reference-speed-drifts-below-stall", BOTH, {"reference.acceleration_mps2": [-0.5, 0.0, 0.0],
                                                  "duration_s": 10.0}, "reference.acceleration_mps2"),
    # delay
    ("delay-kind-unknown", REFERENCE, {"delay.kind": "gaussian"}, "delay.kind"),
    ("delay-zero", REFERENCE, {"delay.max_delay_s": 0.0}, "delay.max_delay_s"),
    ("delay-negative", REFERENCE, {"delay.max_delay_s": -1.0}, "delay.max_delay_s"),
    ("delay-inf", REFERENCE, {"delay.max_delay_s": float("inf")}, "delay.max_delay_s"),
    ("delay-1e300", REFERENCE, {"delay.max_delay_s": 1e300}, "delay.max_delay_s"),
    ("rho-one", REFERENCE, {"delay.max_rate": 1.0}, "delay.max_rate"),
    ("rho-negative", REFERENCE, {"delay.max_rate": -0.1}, "delay.max_rate"),
    ("rho-above-one", REFERENCE, {"delay.max_rate": 1.5}, "delay.max_rate"),
    ("delay-value-above-bound", REFERENCE, {"delay.value_s": 0.9}, "delay.value_s"),
    ("delay-value-negative", REFERENCE, {"delay.value_s": -0.1}, "delay.value_s"),
    ("delay-correlation-zero", REFERENCE, {"delay.kind": "random", "delay.correlation_time_s": 0.0},
     "correlation_time_s"),
    ("delay-below-two-steps", REFERENCE, {"delay.max_delay_s": 0.01}, "delay.max_delay_s"),
    ("delay-unknown-key", REFERENCE, {"delay.maxdelay": 0.5}, "delay.maxdelay"),
    # initial
    ("initial-kind-unknown", REFERENCE, {"initial.kind": "random"}, "initial.kind"),
    ("initial-explicit-empty", REFERENCE, {"initial.kind": "explicit"}, "explicit"),
    ("initial-explicit-rows", REFERENCE, {"initial.kind": "explicit", "initial.positions_m": [[0, 0, 0]],
                                          "initial.velocities_mps": [[20, 0, 0]]}, "initial.positions_m"),
    ("initial-box-reversed", REFERENCE, {"initial.position_min_m": [10.0, 0.0, 0.0],
                                         "initial.position_max_m": [0.0, 0.0, 0.0]}, "initial.position_min"),
    ("initial-speed-negative", REFERENCE, {"initial.speed_range_mps": [-5.0, 20.0]}, "speed_range_mps"),
    ("initial-speed-reversed", REFERENCE, {"initial.speed_range_mps": [24.0, 18.0]}, "speed_range_mps"),
    ("initial-course-1e308", REFERENCE, {"initial.course_range_deg": [-1e308, 1e308]}, "course_range_deg"),
    ("initial-positions-1e300", REFERENCE, {"initial.kind": "explicit", "initial.velocities_mps": [[20, 0, 0]] * 3,
                                            "initial.positions_m": [[1e300, 0, 0], [0, 100, 0], [0, 200, 0]]},
     "initial.positions_m"),
    ("initial-history-unknown", REFERENCE, {"initial.history": "none"}, "initial.history"),
    ("initial-relative-unknown", REFERENCE, {"initial.relative_to": "world"}, "initial.relative_to"),
    ("initial-below-stall", BOTH, {"initial.speed_range_mps": [10.0, 12.0]}, "stall"),
    ("initial-above-top", BOTH, {"initial.speed_range_mps": [45.0, 46.0]}, "trimmable"),
    ("initial-too-close", BOTH, {"initial.kind": "explicit", "initial.positions_m": [[0, 0, 0], [0, 97, 0], [0, 0, 0]],
                                 "initial.velocities_mps": [[20, 0, 0]] * 3}, "safety_distance"),
    ("initial-below-floor", BOTH, {"reference.position_m": [0.0, 0.0, -80.0]}, "min_altitude_m"),
    # network
    ("network-semantics-unknown", REFERENCE, {"network.semantics": "udp"}, "network.semantics"),
    ("network-rate-zero", REFERENCE, {"network.broadcast_rate_hz": 0.0}, "network.broadcast_rate_hz"),
    ("network-loss-one", REFERENCE, {"network.loss_probability": 1.0}, "network.loss_probability"),
    ("duration-shorter-than-two-samples", REFERENCE, {"duration_s": 0.001}, "duration_s"),
    ("overspeed-limit-below-the-start", REFERENCE, {"monitors.max_speed_mps": 19.0}, "monitors.max_speed_mps"),
    ("ceiling-below-the-start", REFERENCE, {"monitors.max_altitude_m": 290.0}, "monitors.max_altitude_m"),
    ("network-loss-negative", REFERENCE, {"network.loss_probability": -0.1}, "network.loss_probability"),
    ("network-loss-with-no-losses-allowed", REFERENCE, {"network.semantics": "packet", "network.loss_probability": 0.5,
                                                        "network.max_consecutive_losses": 0},
     "network.max_consecutive_losses"),
    ("network-rate-above-fdm", REFERENCE, {"network.broadcast_rate_hz": 500.0}, "network.broadcast_rate_hz"),
    # flight
    ("fdm-rate-zero", REFERENCE, {"flight.fdm_rate_hz": 0.0}, "flight.fdm_rate_hz"),
    # below the rates the inner loops were validated at (at 40 Hz they diverge): refused, not flown
    ("fdm-rate-unvalidated", BOTH, {"flight.fdm_rate_hz": 60.0}, "flight.fdm_rate_hz"),
    ("fdm-rate-too-low", BOTH, {"flight.fdm_rate_hz": 10.0, "control.control_rate_hz": 5.0,
                                "network.broadcast_rate_hz": 5.0, "integration.output_rate_hz": 5.0},
     "flight.fdm_rate_hz"),
    ("latitude-pole", REFERENCE, {"flight.origin_latitude_deg": 95.0}, "flight.origin_latitude_deg"),
    ("bank-90", REFERENCE, {"flight.max_bank_deg": 90.0}, "flight.max_bank_deg"),
    ("load-factor-one", REFERENCE, {"flight.max_load_factor": 1.0}, "flight.max_load_factor"),
    ("load-factor-negative", REFERENCE, {"flight.min_load_factor": -1.0}, "flight.min_load_factor"),
    ("min-load-factor-one", REFERENCE, {"flight.min_load_factor": 1.0}, "flight.min_load_factor"),
    ("safety-negative", REFERENCE, {"flight.safety_distance_m": -1.0}, "flight.safety_distance_m"),
    ("lag-compensation-2", REFERENCE, {"flight.lag_compensation_s": 2.0}, "flight.lag_compensation_s"),
    ("speed-limits-reversed", BOTH, {"flight.min_speed_mps": 25.0, "flight.max_speed_mps": 20.0},
     "flight.min_speed_mps"),
    # a guidance floor below stall lets the law slow the aircraft into a stall (aerosonde: 16.2 m/s at 300 m)
    ("speed-floor-below-stall", BOTH, {"flight.min_speed_mps": 12.0}, "flight.min_speed_mps"),
    # environment, faults
    ("gust-length-without-airspeed", REFERENCE, {"reference.velocity_mps": [0.0, 0.0, 0.0], "environment.gusts": [
        {"time_s": 0.5, "length_m": 10.0, "amplitude_ned_mps": [0.0, 3.0, 0.0]}]}, "environment.gusts[0].length_m"),
    ("jitter-1e300", REFERENCE, {"network.semantics": "packet", "faults": [
        {"kind": "jitter", "time_s": 0.0, "max_s": 1e300}]}, "max_s"),
    # integration
    ("dt-zero", REFERENCE, {"integration.dt_s": 0.0}, "integration.dt_s"),
    ("dt-10-no-delay", REFERENCE, {"integration.dt_s": 10.0, "delay.kind": "none"}, "integration.dt_s"),
    ("dt-above-loop-scale", REFERENCE, {"integration.dt_s": 0.2, "delay.kind": "none", "control.alpha": 20.0},
     "integration.dt_s"),
    ("dt-negative", REFERENCE, {"integration.dt_s": -0.01}, "integration.dt_s"),
    ("output-rate-zero", REFERENCE, {"integration.output_rate_hz": 0.0}, "integration.output_rate_hz"),
    ("output-rate-absurd", REFERENCE, {"integration.output_rate_hz": 1e9, "flight.fdm_rate_hz": 1e9,
                                       "duration_s": 100.0}, "integration.output_rate_hz"),
    ("output-rate-huge", REFERENCE, {"integration.output_rate_hz": 1e5, "flight.fdm_rate_hz": 1e5,
                                     "duration_s": 1000.0}, "GiB"),
    ("integration-unknown-key", REFERENCE, {"integration.step": 0.01}, "integration.step"),
]


@pytest.fixture
def refused(capsys, tmp_path):
    """Run ``argv`` (``{out}`` -> a fresh folder path) and check the refusal; returns the line."""

    def check(argv: list[str], expect: str) -> str:
        out = tmp_path / "out"
        rc = main([a.replace("{out}", str(out)) for a in argv])
        cap = capsys.readouterr()
        lines = cap.err.splitlines()
        assert rc == 2, (rc, cap.err[-2000:])
        assert len(lines) == 1, cap.err
        assert lines[0].startswith("error: "), lines[0]
        assert expect in lines[0], lines[0]
        assert "Traceback" not in cap.err + cap.out
        assert not out.exists(), sorted(p.name for p in out.iterdir())
        return lines[0]

    return check


@pytest.mark.parametrize("base, changes, expect", [pytest.param(*c[1:], id=c[0]) for c in SCENARIO_CASES])
def test_bad_scenario(refused, tmp_path, base, changes, expect):
    f = tmp_path / "scenario.toml"
    f.write_text(scenario_text(base, changes))
    refused(["run", str(f), "--out", "{out}", "--no-progress", "--no-report"], expect)


def test_an_unknown_key_lists_the_keys_its_section_allows(refused, tmp_path):
    """A misspelt key in a nested section and one in a list of sections: the message names each, and lists the
    keys of its own section (the GNSS section's position_noise_m, a gust's amplitude_ned_mps), not another's."""
    f = tmp_path / "scenario.toml"
    f.write_text(scenario_text(REFERENCE, {"sensors": {"gnss": {"noise_std_m": 1.0}}}))
    line = refused(["run", str(f), "--out", "{out}", "--no-progress", "--no-report"], "sensors.gnss.noise_std_m")
    assert "[sensors.gnss] allows" in line and "position_noise_m" in line and "amplitude_ned_mps" not in line
    f.write_text(scenario_text(REFERENCE, {"environment": {"gusts": [
        {"time_s": 1.0, "duration_s": 1.0, "amplitude_ned_mps": [0.0, 0.0, 1.0], "ampl": 2.0}]}}))
    line = refused(["run", str(f), "--out", "{out}", "--no-progress", "--no-report"], "environment.gusts.0.ampl")
    assert "[environment.gusts.0] allows" in line and "amplitude_ned_mps" in line and "position_noise_m" not in line


def _write(path: Path, data: bytes | str) -> Path:
    if isinstance(data, bytes):
        path.write_bytes(data)
    else:
        path.write_text(data, encoding="utf-8")
    return path


FILE_CASES = [
    ("binary", b"\x7fELF\x02\x01\x01\x00\xff\xfe\x00\x00", "UTF-8"),
    ("latin-1", "name = 'caf\xe9'\n".encode("latin-1"), "UTF-8"),
    ("utf-16", "name = 'x'\n".encode("utf-16"), "UTF-8"),
    ("empty", "", "empty"),
    ("whitespace", "  \n\n", "empty"),
    ("bad-toml", "name = [unclosed", "valid TOML"),
    ("duplicate-key", "name = 'a'\nname = 'b'\n", "valid TOML"),
    ("agents-array", "[[agents]]\ncount = 3\n", "agents"),
    ("a-sweep-file", f"name = 'x'\nbase = '{PAPER_IDEAL}'\n[grid]\nseed = [1]\n", "cosim sweep"),
]


@pytest.mark.parametrize("data, expect", [pytest.param(*c[1:], id=c[0]) for c in FILE_CASES])
def test_bad_scenario_file(refused, tmp_path, data, expect):
    f = _write(tmp_path / "scenario.toml", data)
    refused(["run", str(f), "--out", "{out}", "--no-progress"], expect)


def test_scenario_path_problems(refused, tmp_path):
    refused(["run", str(tmp_path / "missing.toml"), "--out", "{out}"], "missing.toml")
    refused(["run", str(tmp_path), "--out", "{out}"], "folder")
    refused(["certify", str(tmp_path / "missing.toml")], "missing.toml")


# ----- the command line --------------------------------------------------------------------------------------
CLI_CASES = [
    ("unknown-command", ["fly"], "No such command"),
    ("unknown-option", ["--bogus"], "--bogus"),
    ("run-missing-argument", ["run"], "Missing argument"),
    ("run-unknown-option", ["run", str(PAPER_IDEAL), "--outt", "{out}"], "--outt"),
    ("run-out-needs-value", ["run", str(PAPER_IDEAL), "--out"], "--out"),
    ("run-two-scenarios", ["run", str(PAPER_IDEAL), str(PAPER_IDEAL), "--out", "{out}"], "unexpected extra argument"),
    ("certify-alpha-abc", ["certify", "-t", "paper", "--rho", "0.3", "--alpha", "abc"], "--alpha"),
    ("certify-rho-abc", ["certify", "-t", "paper", "--rho", "abc"], "--rho"),
    ("certify-complete-0", ["certify", "-t", "complete:0", "--rho", "0.3"], "complete.n = 0"),
    ("certify-complete-100000", ["certify", "-t", "complete:100000", "--rho", "0.3"], "GiB"),
    ("certify-ring-2", ["certify", "-t", "ring:2", "--rho", "0.3"], "ring.n = 2"),
    ("certify-random-p2", ["certify", "-t", "random:5:2:1", "--rho", "0.3"], "probability = 2.0"),
    ("certify-random-short", ["certify", "-t", "random:5:0.5", "--rho", "0.3"], "topology"),
    ("certify-edges-self", ["certify", "-t", "edges:0-0", "--rho", "0.3"], "edges = "),
    ("certify-edges-garbage", ["certify", "-t", "edges:a-b", "--rho", "0.3"], "topology"),
    ("certify-edges-huge", ["certify", "-t", "edges:0-100000000", "--rho", "0.3"], "GiB"),
    ("certify-unknown-graph", ["certify", "-t", "hexagon:3", "--rho", "0.3"], "topology"),
    ("certify-rho-1.2", ["certify", "-t", "paper", "--rho", "1.2"], "rho"),
    ("certify-rho-nan", ["certify", "-t", "paper", "--rho", "nan"], "rho"),
    ("certify-rho-missing", ["certify", "-t", "paper"], "--rho"),
    ("certify-d-negative", ["certify", "-t", "paper", "--rho", "0.3", "--d", "-1"], "d"),
    ("certify-d-inf", ["certify", "-t", "paper", "--rho", "0.3", "--d", "inf"], "d"),
    ("certify-alpha-zero", ["certify", "-t", "paper", "--rho", "0.3", "--alpha", "0"], "alpha"),
    ("certify-gamma-negative", ["certify", "-t", "paper", "--rho", "0.3", "--gamma", "-1"], "gamma"),
    ("certify-budget-negative", ["certify", "-t", "paper", "--rho", "0.3", "--budget", "-1"], "--budget"),
    ("certify-criteria-unknown", ["certify", "-t", "paper", "--rho", "0.3", "--criteria", "lyapunov"], "criteria"),
    ("certify-criteria-empty", ["certify", "-t", "paper", "--rho", "0.3", "--criteria", ","], "--criteria"),
    ("certify-no-mode", ["certify"], "certify"),
    ("certify-two-modes", ["certify", "--paper-table", "-t", "paper", "--rho", "0.1"], "certify"),
    ("certify-no-search-no-d", ["certify", "-t", "paper", "--rho", "0.3", "--no-max-delay"], "--no-max-delay"),
    ("margin-no-topology", ["margin"], "--topology"),
    ("margin-count-zero", ["margin", "-t", "paper", "--count", "0"], "--count"),
    ("margin-tau-negative", ["margin", "-t", "paper", "--tau", "-1"], "--tau"),
    ("margin-lead-without-aircraft", ["margin", "-t", "ring:3", "--lead", "5"], "--lead"),
    ("margin-tau-abc", ["margin", "-t", "paper", "--tau", "abc"], "--tau"),
    ("margin-alpha-inf", ["margin", "-t", "paper", "--alpha", "inf"], "alpha"),
    ("margin-alpha-1e300", ["margin", "-t", "paper", "--alpha", "1e300"], "--alpha"),
    ("margin-tau-1e300", ["margin", "-t", "paper", "--tau", "1e300"], "--tau"),
    ("margin-count-1e8", ["margin", "-t", "ring:3", "--count", "100000000"], "--count"),
    ("certify-alpha-1e300", ["certify", "-t", "ring:3", "--rho", "0.5", "--alpha", "1e300"], "--alpha"),
    ("certify-gamma-1e-300", ["certify", "-t", "ring:3", "--rho", "0.5", "--gamma", "1e-300"], "--gamma"),
    ("certify-d-1e300", ["certify", "-t", "ring:3", "--rho", "0.5", "--d", "1e300"], "--d"),
    ("design-d-1e300", ["design", "-t", "ring:3", "--d", "1e300"], "--d"),
    ("design-write-a-folder", ["design", str(PAPER_IDEAL), "--write", str(ROOT / "scenarios")], "--write"),
    ("run-out-empty", ["run", str(PAPER_IDEAL), "--out", ""], "--out"),
    ("run-out-forgotten", ["run", str(PAPER_IDEAL), "-o", "--no-progress"], "--out"),
    ("run-out-name-too-long", ["run", str(PAPER_IDEAL), "--out", "{out}/" + "b" * 300], "--out"),
    ("report-missing-argument", ["report"], "Missing argument"),
    ("report-no-folder", ["report", "/nonexistent/run"], "RUN_DIR"),
    ("sweep-missing-argument", ["sweep"], "Missing argument"),
    ("sweep-workers-abc", ["sweep", str(PAPER_IDEAL), "--workers", "abc"], "--workers"),
    ("sweep-a-scenario-file", ["sweep", str(PAPER_IDEAL), "--out", "{out}"], "cosim run"),
]


@pytest.mark.parametrize("argv, expect", [pytest.param(*c[1:], id=c[0]) for c in CLI_CASES])
def test_bad_command_line(refused, argv, expect):
    refused(argv, expect)


def test_report_of_a_folder_that_holds_no_run(refused, tmp_path):
    (tmp_path / "notes.txt").write_text("not a run")
    refused(["report", str(tmp_path)], "run directory")
    (tmp_path / "summary.json").write_text("{not json")
    (tmp_path / "scenario.toml").write_text(PAPER_IDEAL.read_text())
    (tmp_path / "timeseries.parquet").write_bytes(b"PAR1 not parquet")
    refused(["report", str(tmp_path)], "RUN_DIR")


def test_report_of_a_run_without_its_series_says_why(refused, tmp_path):
    """A sweep point saved with save = "summary", and a folder whose Parquet table is gone but not its CSV."""
    (tmp_path / "summary.json").write_text('{"status": {"kind": "completed"}}')
    (tmp_path / "scenario.toml").write_text(PAPER_IDEAL.read_text())
    refused(["report", str(tmp_path)], 'save = "summary"')
    (tmp_path / "timeseries.csv").write_text("t,agent\n")
    refused(["report", str(tmp_path)], "beside timeseries.csv")


SWEEP_CASES = [
    ("unknown-key", 'colour = "red"\n[grid]\nseed = [1]\n', "colour"),
    ("no-base", None, "base"),
    ("missing-base", 'base = "nowhere.toml"\n[grid]\nseed = [1]\n', "nowhere.toml"),
    ("base-is-a-sweep", 'base = "sweep.toml"\n[grid]\nseed = [1]\n', "a sweep's base must be a scenario file"),
    ("empty-grid", "[grid]\n", "empty"),
    ("empty-values", '[grid]\n"delay.max_delay_s" = []\n', "non-empty"),
    ("grid-unknown-key", '[grid]\n"delay.max_delay" = [0.5]\n', "delay.max_delay"),
    ("grid-unknown-section", '[grid]\n"dealy.max_delay_s" = [0.5]\n', "dealy.max_delay_s"),
    ("grid-section-as-value", '[grid]\n"delay" = [0.5]\n', "section"),
    ("grid-value-as-section", '[grid]\n"delay.max_delay_s.x" = [0.5]\n', "not a section"),
    ("grid-invalid-run", '[grid]\n"delay.max_delay_s" = [0.001]\n', "delay.max_delay_s"),
    ("grid-duplicate-runs", "[grid]\nseed = [1, 1]\n", "duplicates"),
    ("grid-not-a-list", "[grid]\nseed = 1\n", "grid"),
    ("empty-cases", "cases = []\n", "cases"),
    ("case-unknown-key", '[[cases]]\n"control.alhpa" = 1.0\n', "control.alhpa"),
    ("case-and-grid-key", '[[cases]]\nseed = 3\n[grid]\nseed = [1, 2]\n', "grid key"),
    ("case-label-integer", '[[cases]]\nlabel = 3\nseed = 3\n', "cases[0].label"),
    ("case-label-empty", '[[cases]]\nlabel = " "\nseed = 3\n', "non-empty string"),
    ("parts-same-name", '[[parts]]\nname = "a"\n[parts.grid]\nseed = [1]\n[[parts]]\nname = "a"\n'
                        '[parts.grid]\nseed = [2]\n', "unique"),
    ("name-with-slash", None, "name"),
    ("tolerance-zero", "tolerance_m = 0.0\n[grid]\nseed = [1]\n", "tolerance_m"),
    ("tolerance-inf", "tolerance_m = inf\n[grid]\nseed = [1]\n", "tolerance_m"),
    ("save-unknown", 'save = "everything"\n[grid]\nseed = [1]\n', "save"),
    ("report-section-unknown", '[report]\nsections = ["pictures"]\n[grid]\nseed = [1]\n', "sections"),
]


def _sweep_text(name: str, body: str | None) -> str:
    if name == "no-base":
        return 'name = "s"\n[grid]\nseed = [1]\n'
    if name == "name-with-slash":
        return f'name = "a/b"\nbase = "{PAPER_IDEAL}"\n[grid]\nseed = [1]\n'
    head = 'name = "s"\n' if "base =" in body else f'name = "s"\nbase = "{PAPER_IDEAL}"\n'
    return head + body


@pytest.mark.parametrize("case, body, expect", [pytest.param(*c, id=c[0]) for c in SWEEP_CASES])
def test_bad_sweep_file(refused, tmp_path, case, body, expect):
    f = _write(tmp_path / "sweep.toml", _sweep_text(case, body))
    refused(["sweep", str(f), "--workers", "1", "--out", "{out}", "--no-progress"], expect)


@pytest.mark.parametrize("workers", ["0", "-1", "100000"])
def test_sweep_workers_outside_the_local_range(refused, tmp_path, workers):
    f = _write(tmp_path / "sweep.toml", _sweep_text("ok", "[grid]\nseed = [1]\n"))
    refused(["sweep", str(f), "--workers", workers, "--out", "{out}"], "--workers")


def test_sweep_workers_with_dask(refused, tmp_path):
    f = _write(tmp_path / "sweep.toml", _sweep_text("ok", "[grid]\nseed = [1]\n"))
    refused(["sweep", str(f), "--workers", "2", "--dask", "tcp://127.0.0.1:1", "--out", "{out}"], "--dask")


# ----- output folders ----------------------------------------------------------------------------------------
def test_out_is_a_file_or_below_one(refused, tmp_path):
    f = _write(tmp_path / "file.txt", "x")
    for out in (f, f / "sub"):
        line = refused(["run", str(PAPER_IDEAL), "--out", str(out)], "--out")
        assert str(f) in line
    assert f.read_text() == "x"


def test_out_unwritable(refused):
    # /proc takes no new files, even for root (for whom permission bits say nothing)
    refused(["run", str(PAPER_IDEAL), "--out", "/proc/cosim-out"], "writable")


@pytest.mark.parametrize("command", ["run", "sweep"])
def test_out_holding_another_run_is_refused_and_kept(capsys, tmp_path, command):
    out = tmp_path / "old"
    out.mkdir()
    (out / "summary.json").write_text('{"old": true}')
    (out / "scenario.toml").write_text('name = "another"\n')
    (out / "report.html").write_text("<p>another scenario</p>")
    if command == "run":
        argv = ["run", str(PAPER_IDEAL), "--out", str(out), "--no-progress"]
    else:
        argv = ["sweep", str(_write(tmp_path / "s.toml", _sweep_text("ok", "[grid]\nseed = [1]\n"))),
                "--workers", "1", "--out", str(out), "--no-progress"]
    assert main(argv) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and "another" in err[0] and "--overwrite" in err[0], err
    assert sorted(p.name for p in out.iterdir()) == ["report.html", "scenario.toml", "summary.json"]
    assert (out / "report.html").read_text() == "<p>another scenario</p>"


# ----- the real entry point ----------------------------------------------------------------------------------
def cosim(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "cosim", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=120, env=env)


@pytest.mark.parametrize("args, expect", [
    (["--bogus"], "--bogus"),
    (["run"], "Missing argument"),
    (["certify", "-t", "complete:100000", "--rho", "0.3"], "GiB"),
    (["certify", "-t", "paper", "--rho", "0.3", "--alpha", "abc"], "--alpha"),
    (["run", "{binary}", "--out", "{out}"], "UTF-8"),
])
def test_entry_point_refuses_in_one_line(tmp_path, args, expect):
    binary = _write(tmp_path / "x.toml", bytes(range(256)))
    out = tmp_path / "out"
    r = cosim(*(a.replace("{binary}", str(binary)).replace("{out}", str(out)) for a in args))
    assert r.returncode == 2, r.stderr
    lines = r.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and expect in lines[0], r.stderr
    assert "Traceback" not in r.stderr + r.stdout
    assert not out.exists()


def test_entry_point_version_and_bare_help():
    r = cosim("--version")
    assert (r.returncode, r.stdout.strip(), r.stderr) == (0, "cosim 0.1.0", "")
    r = cosim()
    assert r.returncode == 0 and "Usage" in r.stdout and "run" in r.stdout and r.stderr == ""


# ----- a count a test can rely on ----------------------------------------------------------------------------
def test_catalogue_has_at_least_100_distinct_inputs():
    n = (len(SCENARIO_CASES) + len(FILE_CASES) + 3 + len(CLI_CASES) + 2 + len(SWEEP_CASES) + 3 + 2 + 1 + 2 + 5)
    assert n >= 100, n
    assert len({c[0] for c in SCENARIO_CASES}) == len(SCENARIO_CASES)


def test_jsbsim_channel_count_in_the_memory_estimate():
    """The run-memory estimate counts the JSBSim trajectory's floats per (sample, agent): keep in step."""
    from cosim.coordinator import COMMAND_CHANNELS, FLAG_CHANNELS, STATE_CHANNELS, WIND_CHANNELS
    from cosim.scenario import JSBSIM_FLOATS

    assert JSBSIM_FLOATS == 9 + len(STATE_CHANNELS) + len(WIND_CHANNELS) + len(COMMAND_CHANNELS) + len(FLAG_CHANNELS)
