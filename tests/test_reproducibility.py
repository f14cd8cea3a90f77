"""Same scenario and seed -> byte-identical output files (only timing.json may differ)."""

from pathlib import Path

import pytest

from cosim.api import run
from cosim.scenario import apply_overrides, scenario_from_dict

ROOT = Path(__file__).resolve().parent.parent


def json_differences(a, b, path: str = "") -> list[str]:
    """The key paths at which two JSON documents differ (the first 10), to say what a failed comparison saw."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = [f"{path}.{k}: only in one" for k in sorted(set(a) ^ set(b))]
        for k in sorted(set(a) & set(b)):
            out += json_differences(a[k], b[k], f"{path}.{k}")
        return out[:10]
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        pairs = enumerate(zip(a, b, strict=True))
        return [d for i, (x, y) in pairs for d in json_differences(x, y, f"{path}[{i}]")][:10]
    return [] if a == b else [f"{path}: {a!r} != {b!r}"[:300]]


@pytest.mark.jsbsim
def test_two_runs_write_identical_files(tmp_path):
    import tomllib

    data = tomllib.loads((ROOT / "scenarios" / "paper_tracking.toml").read_text())
    sc = scenario_from_dict(apply_overrides(data, {"duration_s": 8.0}))
    run(sc, out=tmp_path / "a", report=True)
    run(sc, out=tmp_path / "b", report=True)
    names = sorted(p.name for p in (tmp_path / "a").iterdir())
    assert {"summary.json", "timeseries.parquet", "report.html", "flight.acmi", "timing.json"} <= set(names)
    differing = [n for n in names if (tmp_path / "a" / n).read_bytes() != (tmp_path / "b" / n).read_bytes()]
    if "summary.json" in differing:
        import json

        seen = json_differences(*(json.loads((tmp_path / r / "summary.json").read_text()) for r in "ab"))
        pytest.fail(f"summary.json differs between the two runs: {seen}")
    assert differing == ["timing.json"]
