"""The Jensen problems kept for reuse (:data:`cosim.stability.jensen.PROBLEM_CACHE_SIZE`): a problem built once
with its delays as cvxpy parameters must answer exactly as one built afresh at every delay bound, never reuse
another system's problem, and never report the values of an earlier solve."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.network.topology import parse_topology
from cosim.stability import jensen
from cosim.stability.loop import LoopDescription


@pytest.fixture
def fresh():
    """Solve with the cache off (every problem built afresh), restoring it after."""
    size = jensen.PROBLEM_CACHE_SIZE

    def solve(system):
        jensen.PROBLEM_CACHE_SIZE = 0
        jensen._PROBLEMS.clear()
        try:
            return jensen.solve_jensen(system)
        finally:
            jensen.PROBLEM_CACHE_SIZE = size

    yield solve
    jensen.PROBLEM_CACHE_SIZE = size
    jensen._PROBLEMS.clear()


def _system(d: float, gamma: float = 1.0, rate: float | None = 0.5, hold: float = 0.0):
    loop = LoopDescription(parse_topology("complete:3"), 1.0, gamma, network_delay_s=d, delay_rate=rate, hold_s=hold)
    return loop.systems()[0]


@pytest.mark.parametrize("rate, hold", [(0.5, 0.0), (None, 0.05)])
def test_a_reused_problem_answers_as_a_fresh_one_at_every_delay(fresh, rate, hold):
    """One structure solved at delays on both sides of its d* (rate-bounded; rate-free with the hold as a second
    channel): feasibility and the LMI's margin t equal the fresh problem's."""
    jensen._PROBLEMS.clear()
    delays = (0.1, 0.6, 0.3, 1.5, 0.2)
    reused = [jensen.solve_jensen(_system(d, rate=rate, hold=hold)) for d in delays]
    assert len(jensen._PROBLEMS) == 1  # one structure, built once
    for d, r in zip(delays, reused, strict=True):
        f = fresh(_system(d, rate=rate, hold=hold))
        assert r.feasible == f.feasible, d
        assert r.t == pytest.approx(f.t, rel=1e-6, abs=1e-9), d
    assert any(r.feasible for r in reused) and not all(r.feasible for r in reused)  # both sides of d*


def test_another_system_of_the_same_shape_is_not_reused(fresh):
    """Other gains, same shapes: a problem of its own, and the answer of a fresh build."""
    jensen._PROBLEMS.clear()
    jensen.solve_jensen(_system(0.3, gamma=1.0))
    other = jensen.solve_jensen(_system(0.3, gamma=0.4))
    assert len(jensen._PROBLEMS) == 2
    f = fresh(_system(0.3, gamma=0.4))
    assert other.feasible == f.feasible and other.t == pytest.approx(f.t, rel=1e-6, abs=1e-9)


def test_an_infeasible_solve_after_a_feasible_one_reports_no_values():
    jensen._PROBLEMS.clear()
    ok = jensen.solve_jensen(_system(0.1))
    bad = jensen.solve_jensen(_system(5.0))
    assert ok.feasible and not bad.feasible
    assert not bad.values or not np.allclose(bad.values["P"], ok.values["P"])


def test_a_problem_above_the_size_limit_is_not_kept(monkeypatch):
    monkeypatch.setattr(jensen, "PROBLEM_CACHE_MAX_DIMENSION", jensen.lmi_dimension(_system(0.1)) - 1)
    jensen._PROBLEMS.clear()
    assert jensen.solve_jensen(_system(0.1)).feasible
    assert len(jensen._PROBLEMS) == 0
