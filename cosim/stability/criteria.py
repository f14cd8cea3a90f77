"""The certificate criteria as objects: each says whether it applies to a loop and, if so, certifies it.

================== ===============================================================================================
criterion          applies to
================== ===============================================================================================
``paper``          the paper's LMI as printed: one shared, rate-bounded delay, fixed delayed matrix (comparison)
``delay_independent`` one shared rate-bounded delay, fixed delayed matrix, no own-state delay
``jensen``         every loop with a deterministic delay bound: several channels (own-state hold and dead time,
                   a shared neighbour delay or one per link), rate-bounded or not (rate-free: no Q term),
                   polytopic delayed matrices (velocity_predict)
``wirtinger``      one shared neighbour delay, rate-bounded or rate-free, polytopic delayed matrix; no own-state
                   delay (no multi-delay form here)
``small_gain``     every loop with a deterministic delay bound: any delay signal on any link, the own-state
                   hold as a bounded perturbation, the aircraft's lags and dead time inside each agent's loop
================== ===============================================================================================

Every criterion answers with a :class:`cosim.stability.certificate.Certificate`. Costs are *predicted*
before solving, from the LMI's size, so that the same scenario always gets the same answer within the same
budget (a criterion predicted to exceed it is ``skipped``, never "not certified"); the prediction models are
:func:`predicted_solve_s` (one dense LMI) and :func:`predicted_sparse_solve_s` (a chordally decomposed one,
from its clique sizes), calibrated on this project's 2-core machine (benchmarks/bench_certify.py).

Structure. Jensen and Wirtinger can solve with structured decision variables (:mod:`cosim.stability.jensen`:
``full``, ``reduced``, ``agent_block``), which are particular certificates verified by the same numpy
checks, cheaper and possibly more conservative. With ``structure="auto"`` (the default) :meth:`LmiCriterion.plan`
takes the least conservative one whose predicted cost fits the budget -- one solve plus the d* search when it
is asked for, else one solve -- and the certificate's ``details`` say which (``structure``, and the predicted
cost of each). ``full`` uses the exact symmetry splitting; the structured variants solve each axis whole.

The largest certified network delay bound d* comes from a bisection on d (feasibility is taken as monotone in
d; the certificate at the reported d* is itself solved and verified). It is reported as a
:class:`~cosim.stability.certificate.Bound`: a value, ``every`` d, or ``at_least`` the search cap.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from cosim.stability.certificate import Bound, Certificate, CertStatus
from cosim.stability.loop import DelaySystem, LoopDescription

#: Clarabel cost of one solve: ``SOLVE_OVERHEAD_S + SOLVE_SCALE_S * (dim / 18) ** SOLVE_EXPONENT`` per vertex
#: LMI, dim the size of the largest matrix inequality. Its dense KKT block has (dim (dim + 1) / 2)^2 entries, so
#: the cost tends to dim^6. Fit (log time) to 11 solves measured in one run of benchmarks/bench_certify.py on
#: the shared 2-core machine (load average about 5): Jensen full and reduced, n = 3, 10, 30 (dim 12 ... 120,
#: 0.11 ... 529 s) and Wirtinger n = 3, 10 (dim 30 and 100, two vertices: 0.51 and 1313 s); within a factor 2
#: of every one. (The previous constants, 0.06 s and exponent 4.4 from two solves, predicted 227 s for the
#: 10-agent Wirtinger solve.)
SOLVE_OVERHEAD_S = 0.17
SOLVE_SCALE_S = 0.0236
SOLVE_EXPONENT = 5.64
#: solves of a typical bisection for d*
BISECTION_SOLVES = 10
#: default time budget per criterion (s): the one answer every command gives for a scenario
DEFAULT_BUDGET_S = 60.0
#: upper end of the search for d* (s)
SEARCH_CAP_S = 1000.0
#: full-size re-verification of split certificates up to this many agents
FULL_CHECK_MAX_N = 60


#: chordally decomposed (``agent_block``) solve, cvxpy's compilation included: ``SPARSE_OVERHEAD_S +
#: SPARSE_SCALE_S * sum_c (c / 18) ** SPARSE_EXPONENT`` per vertex LMI over the cliques c of
#: :func:`cosim.stability.jensen.chordal_cliques`. Least-squares fit (log time) to 15 measured Jensen solves
#: here (random graphs n = 10 ... 60; rate-free, rate-bounded, with an own-state hold; 0.15 ... 56 s): within
#: a factor 2.2 of every one (benchmarks/bench_certify.py measures it again).
SPARSE_OVERHEAD_S = 0.25
SPARSE_SCALE_S = 0.0038
SPARSE_EXPONENT = 3.5


#: SCS solve of the ``reduced`` LMI (``reduced_scs``), compilation included: ``FIRST_ORDER_OVERHEAD_S +
#: FIRST_ORDER_SCALE_S * sum_c (c / 18) ** FIRST_ORDER_EXPONENT`` over its PSD cones c (each iteration
#: eigendecomposes every cone). Fit to 10 measured solves here (random graphs n = 3, 10, 20, 30; rate-free,
#: rate-bounded, with an own-state hold; 0.27 ... 392 s): within a factor 2.2 of every one. An infeasible
#: problem runs longer (more iterations) than a feasible one of the same size.
FIRST_ORDER_OVERHEAD_S = 0.25
FIRST_ORDER_SCALE_S = 0.121
FIRST_ORDER_EXPONENT = 3.33


def predicted_solve_s(dim: int, vertices: int = 1) -> float:
    """Predicted wall time (s) of one LMI solve with ``vertices`` matrix inequalities of size ``dim``."""
    return SOLVE_OVERHEAD_S + vertices * SOLVE_SCALE_S * (dim / 18.0) ** SOLVE_EXPONENT


def predicted_first_order_solve_s(cones: list[int]) -> float:
    """Predicted wall time (s) of one SCS solve with PSD cones of the sizes ``cones``."""
    return FIRST_ORDER_OVERHEAD_S + FIRST_ORDER_SCALE_S * sum((c / 18.0) ** FIRST_ORDER_EXPONENT for c in cones)


def predicted_sparse_solve_s(cliques: list[int], vertices: int = 1) -> float:
    """Predicted wall time (s) of one chordally decomposed solve: ``vertices`` LMIs split into cones of the
    sizes ``cliques`` (scalar rows each)."""
    return SPARSE_OVERHEAD_S + vertices * SPARSE_SCALE_S * sum((c / 18.0) ** SPARSE_EXPONENT for c in cliques)


@dataclass(frozen=True)
class Options:
    """How hard to try: ``budget_s`` per criterion (None: no limit), ``max_delay`` (search d*),
    ``decay`` (search the guaranteed decay rate of the small-gain certificate: cheap), ``lmi_decay`` (also
    of the Jensen certificate: one bisection of LMI solves), ``rel_tol`` of the searches."""

    budget_s: float | None = DEFAULT_BUDGET_S
    max_delay: bool = True
    decay: bool = True
    rel_tol: float = 1e-2
    lmi_decay: bool = False


class Criterion:
    """Base: ``name``, :meth:`not_applicable` (a reason, or None), :meth:`certify`."""

    name = "criterion"
    title = ""

    def not_applicable(self, loop: LoopDescription) -> str | None:
        if loop.effective_max_delay_s is None:
            return ("packet loss with no bound on consecutive losses gives no deterministic delay bound; set "
                    "network.max_consecutive_losses to certify the runs with at most that many losses in a row")
        return None

    def certify(self, loop: LoopDescription, options: Options = Options()) -> Certificate:
        raise NotImplementedError

    def _na(self, loop: LoopDescription, reason: str) -> Certificate:
        return Certificate(self.name, CertStatus.NOT_APPLICABLE, reason, loop.network_delay_s, Bound.unknown(),
                           loop=loop.summary())


# ----- LMI criteria ------------------------------------------------------------------------------------------


@dataclass
class _Solve:
    feasible: bool
    verified: bool
    t: float
    values: dict[str, np.ndarray]
    solves: int = 1


@dataclass(frozen=True)
class Plan:
    """How a criterion solves a loop: the ``structure`` of its decision variables and the predicted cost of
    one solve (s) of every structure it considered (the choice is made from predictions only, so the same
    loop and budget always give the same plan)."""

    structure: str
    cost_s: float
    costs_s: dict[str, float]
    reason: str = ""


class LmiCriterion(Criterion):
    """Shared flow of the LMI criteria: choose the structure the budget allows, split into invariant blocks
    (``full`` structure) or keep each axis whole (structured variants), solve, re-verify, search d* and the
    decay rate within the budget.

    Parameters
    ----------
    structure : str
        ``auto`` (default: the least conservative of :attr:`structures` whose predicted cost fits the
        budget, the search for d* included when it is asked for) or one of :attr:`structures`.
    """

    #: gives a decay rate (Jensen)
    decay = False
    #: structures of the decision variables, least conservative first
    structures: tuple[str, ...] = ("full",)

    def __init__(self, structure: str = "auto"):
        from cosim.errors import InputError

        if structure != "auto" and structure not in self.structures:
            raise InputError(f"{self.name}.structure", structure, f"allowed: auto, {', '.join(self.structures)}")
        self.structure = structure

    def solve_system(self, system: DelaySystem, decay_rate: float = 0.0, structure: str = "full",
                     labels: np.ndarray | None = None) -> _Solve:
        raise NotImplementedError

    def verify_full(self, system: DelaySystem, values: dict[str, np.ndarray]) -> bool:
        raise NotImplementedError

    def dimension(self, system: DelaySystem) -> tuple[int, int]:
        """(size of the largest LMI, number of vertex LMIs)."""
        raise NotImplementedError

    def structured_cost_s(self, system: DelaySystem, structure: str, labels: np.ndarray) -> float:
        """Predicted time (s) of one solve of a structured variant on one whole axis."""
        raise NotImplementedError

    def cost_s(self, blocks: list[list[tuple[DelaySystem, tuple]]]) -> float:
        return sum(predicted_solve_s(*self.dimension(b)) for axis in blocks for b, _t in axis)

    def plan(self, loop: LoopDescription, options: Options) -> Plan:
        """The structure to solve ``loop`` with (class docstring); ``cost_s`` is infinite when none fits."""
        costs = {}
        for s in self.structures:
            if s == "full":
                costs[s] = self.cost_s(loop.block_systems())
            else:
                costs[s] = sum(self.structured_cost_s(sys_, s, agent_labels(loop, sys_)) for sys_ in loop.systems())
        budget = math.inf if options.budget_s is None else options.budget_s
        order = self.structures if self.structure == "auto" else (self.structure,)
        factor = 1 + BISECTION_SOLVES if options.max_delay else 1
        for s in order:  # everything asked for within the budget, else one solve at the loop's d
            if costs[s] * factor <= budget:
                return Plan(s, costs[s], costs)
        for s in order:
            if costs[s] <= budget:
                return Plan(s, costs[s], costs)
        return Plan(order[-1], math.inf, costs,
                    "predicted " + ", ".join(f"{s}: {c:.3g} s" for s, c in costs.items() if s in order)
                    + f" for one solve exceed the budget of {budget:g} s")

    # --- one network delay bound -----------------------------------------------------------------------
    def feasible_at(self, loop: LoopDescription, d: float, decay_rate: float = 0.0,
                    structure: str = "full") -> tuple[bool, bool, int]:
        """(certified, verified, solves) at network delay bound d: every block of every axis (``full``), or
        every whole axis with the structured variables."""
        solves = 0
        fulls = loop.systems(d)
        if structure != "full":
            for sys_ in fulls:
                res = self.solve_system(sys_, decay_rate, structure, agent_labels(loop, sys_))
                solves += 1
                if not res.feasible:
                    return False, False, solves
            return True, True, solves
        for axis_blocks, full in zip(loop.block_systems(d), fulls, strict=True):
            results = []
            for sys_, _t in axis_blocks:
                res = self.solve_system(sys_, decay_rate)
                solves += 1
                results.append(res)
                if not res.feasible:
                    return False, False, solves
            split = len(axis_blocks) > 1 or axis_blocks[0][0].size != full.size
            if split and loop.n <= FULL_CHECK_MAX_N:
                values = assemble(axis_blocks, [r.values for r in results], full.size)
                if not self.verify_full(full, values):
                    return False, False, solves
        return True, True, solves

    def certify(self, loop: LoopDescription, options: Options = Options()) -> Certificate:
        reason = self.not_applicable(loop)
        if reason:
            return self._na(loop, reason)
        t0 = time.perf_counter()
        d = loop.network_delay_s
        plan = self.plan(loop, options)
        blocks = loop.block_systems() if plan.structure == "full" else [[(s, ())] for s in loop.systems()]
        one = plan.cost_s
        details: dict[str, Any] = {"method": _method(blocks, loop), "block_states": [b.size for b, _ in blocks[0]],
                                   "axes": list(loop.axes), "structure": plan.structure,
                                   "predicted_solve_s": round(one, 4) if math.isfinite(one) else None,
                                   "predicted_solve_s_by_structure": {k: round(v, 4) for k, v in plan.costs_s.items()}}
        budget = options.budget_s
        if not math.isfinite(one):
            return Certificate(self.name, CertStatus.SKIPPED, plan.reason, d, Bound.unknown(), loop=loop.summary(),
                               details=details)
        ok, verified, solves = self.feasible_at(loop, d, structure=plan.structure)
        status = CertStatus.CERTIFIED if ok else CertStatus.NOT_CERTIFIED
        bound = Bound("at_least", d, "certified at the loop's d") if ok else Bound.unknown()
        spent = one * solves / max(1, sum(len(a) for a in blocks))
        notes = []
        if options.max_delay:
            if budget is None or spent + BISECTION_SOLVES * one <= budget:
                bound, n_solves = self.search_bound(loop, ok, options.rel_tol, plan.structure)
                solves += n_solves
            else:
                notes.append(f"d* search skipped: predicted {BISECTION_SOLVES * one:.3g} s > budget {budget:g} s")
        rate = None
        if ok and self.decay and options.lmi_decay and (budget is None or 2 * BISECTION_SOLVES * one <= budget):
            rate, n_solves = self.search_decay(loop, options.rel_tol, plan.structure)
            solves += n_solves
        details.update(solves=solves, time_s=round(time.perf_counter() - t0, 4))
        if notes:
            details["note"] = "; ".join(notes)
        why = (f"feasible and verified at d = {d:g} s" if ok else f"no certificate found at d = {d:g} s")
        if plan.structure != "full":
            why += f" ({plan.structure} variables)"
        return Certificate(self.name, status, why, d, bound, rate, bool(ok and verified), loop.summary(), details)

    def search_bound(self, loop: LoopDescription, ok_at_d: bool, rel_tol: float,
                     structure: str = "full") -> tuple[Bound, int]:
        """Bisection on the network delay bound (s) from the loop's d."""
        solves = 0

        def feas(d: float) -> bool:
            nonlocal solves
            good, _v, s = self.feasible_at(loop, d, structure=structure)
            solves += s
            return good

        d0 = loop.network_delay_s if loop.network_delay_s > 0 else 0.5
        if ok_at_d and loop.network_delay_s > 0:
            lo, hi = d0, 2 * d0
        elif feas(d0):
            lo, hi = d0, 2 * d0
        else:
            lo, hi = 0.0, d0
        if lo > 0:
            while feas(hi):
                lo, hi = hi, 2 * hi
                if hi > SEARCH_CAP_S:
                    return Bound("at_least", lo, f"feasible up to the search cap {SEARCH_CAP_S:g} s"), solves
        else:
            while hi > 1e-3:
                hi *= 0.25
                if feas(hi):
                    lo, hi = hi, 4 * hi
                    break
            if lo == 0:
                return (Bound("value", 0.0, "infeasible for every network delay down to 1 ms (and at 0 if the loop "
                              "has other delays)"), solves)
        while hi - lo > rel_tol * hi:
            mid = 0.5 * (lo + hi)
            if feas(mid):
                lo = mid
            else:
                hi = mid
        return Bound("value", lo, f"bisection on d, relative tolerance {rel_tol:g}"), solves

    def search_decay(self, loop: LoopDescription, rel_tol: float, structure: str = "full") -> tuple[float | None, int]:
        """Largest decay rate lambda (1/s) certified at the loop's d (bisection)."""
        solves = 0
        lo, hi = 0.0, 0.5
        d = loop.network_delay_s

        def feas(lam: float) -> bool:
            nonlocal solves
            good, _v, s = self.feasible_at(loop, d, lam, structure)
            solves += s
            return good

        while feas(hi):
            lo, hi = hi, 2 * hi
            if hi > 50:
                break
        for _ in range(12):
            if hi - lo <= rel_tol * hi:
                break
            mid = 0.5 * (lo + hi)
            if feas(mid):
                lo = mid
            else:
                hi = mid
        return (lo if lo > 0 else None), solves


def agent_labels(loop: LoopDescription, system: DelaySystem) -> np.ndarray:
    """The agent of each state of an axis system: the state is component-major (``kron(F, I_n)``)."""
    return np.arange(system.size) % loop.n


def _method(blocks, loop: LoopDescription) -> str:
    axis = blocks[0]
    if not loop.shared_delay:
        return "full (per-link channels)"
    if len(axis) == 1:
        return "full"
    return "modal" if all(b.size == axis[0][0].size for b, _t in axis) else "symmetry"


def assemble(axis_blocks: list[tuple[DelaySystem, tuple]], block_values: list[dict[str, np.ndarray]],
             m: int) -> dict[str, np.ndarray]:
    """A full-size certificate from block certificates: every variable acts on a component-major stack of
    ``q`` agent vectors of the block (its size is ``q n_b``), so each copy with agent basis V contributes
    ``(I_q (x) V) X_b (I_q (x) V)'``."""
    out: dict[str, np.ndarray] = {}
    for name in block_values[0]:
        total = None
        for (_sys, bases), vals in zip(axis_blocks, block_values, strict=True):
            q = vals[name].shape[0] // bases[0].shape[1]
            for v in bases:
                big = np.kron(np.eye(q), v)
                term = big @ vals[name] @ big.T
                total = term if total is None else total + term
        out[name] = total
    return out


class Jensen(LmiCriterion):
    name = "jensen"
    title = "Jensen + reciprocally convex (multi-channel)"
    decay = True
    structures = ("full", "reduced", "reduced_scs", "agent_block")

    def not_applicable(self, loop):
        from cosim.stability.jensen import MAX_VERTICES, vertex_count

        reason = super().not_applicable(loop)
        if reason:
            return reason
        count = vertex_count(loop.systems()[0], 1.0)
        if count > MAX_VERTICES:
            return f"{count} vertex LMIs (polytopic delayed matrices per link) exceed the limit of {MAX_VERTICES}"
        return None

    def dimension(self, system):
        from cosim.stability.jensen import lmi_dimension, vertex_count

        return lmi_dimension(system), vertex_count(system)

    def structured_cost_s(self, system, structure, labels):
        from cosim.stability.jensen import chordal_cliques, cone_sizes, lmi_dimension, reduce_outputs, vertex_count

        reduced, out_labels = reduce_outputs(system, labels)
        if structure == "reduced":
            return predicted_solve_s(lmi_dimension(reduced), vertex_count(reduced))
        if structure == "reduced_scs":
            return predicted_first_order_solve_s(cone_sizes(reduced))
        return predicted_sparse_solve_s(chordal_cliques(reduced, labels, out_labels), vertex_count(reduced))

    def solve_system(self, system, decay_rate=0.0, structure="full", labels=None):
        from cosim.stability.jensen import solve_jensen

        r = solve_jensen(system, decay_rate, structure=structure, labels=labels)
        return _Solve(r.feasible, r.verified, r.t, r.values)

    def verify_full(self, system, values):
        from cosim.stability.verify import verify_jensen

        return verify_jensen(system, values)[0]


class _SingleChannel(LmiCriterion):
    """Criteria written for ``x' = A x + Ad x(t - tau)``: one shared neighbour channel, nothing else."""

    needs_rate = True
    polytopic_ok = False

    def not_applicable(self, loop):
        reason = super().not_applicable(loop)
        if reason:
            return reason
        if loop.per_link:
            return "per-link delays: the criterion is written for one delay signal shared by every link"
        if loop.hold_s == 0 and loop.lags is None and loop.effective_max_delay_s == 0:
            return "the loop has no delay (an ODE: its exact margin's roots decide, and jensen certifies it)"
        if loop.hold_s > 0 or loop.lags is not None:
            return ("the law's sample-and-hold or the aircraft's dead time delays the own state too: the criterion "
                    "has one delay channel (use jensen or small_gain)")
        if self.needs_rate and not loop.rate_bounded:
            return "the loop's delay is not rate-bounded (packets or sample-and-hold); the criterion needs tau' <= rho"
        if not self.polytopic_ok and loop.law == "velocity_predict":
            return ("velocity_predict's delayed matrix depends on the delay; the criterion is stated for a fixed "
                    "delayed matrix")
        return None

    @staticmethod
    def _parts(system: DelaySystem):
        (ch,) = system.channels
        return system.a, ch.matrices, ch.h_max, ch.rate, ch.constant

    def dimension(self, system):
        (ch,) = system.channels
        return self.lmi_size * system.size, len(ch.b_vertices)

    def solve_system(self, system, decay_rate=0.0, structure="full", labels=None):
        from cosim.stability import lmi

        a, ads, d, rate, constant = self._parts(system)
        rate_free = rate is None
        r = lmi.solve(self.name, a, ads, d, 0.0 if rate_free else rate, constant_delay=self._constant(constant),
                      rate_free=rate_free, structure=structure, labels=labels)
        return _Solve(r.feasible, r.verified, r.t, r.values)

    def _constant(self, constant: bool) -> bool:
        return False

    def verify_full(self, system, values):
        from cosim.stability import lmi

        a, ads, d, rate, constant = self._parts(system)
        return lmi.verify(self.name, a, ads, d, 0.0 if rate is None else rate, values,
                          constant_delay=self._constant(constant), rate_free=rate is None)[0]


class PaperLmi(_SingleChannel):
    name = "paper"
    title = "the paper's LMI as printed"
    lmi_size = 2


class DelayIndependent(_SingleChannel):
    name = "delay_independent"
    title = "delay-independent"
    lmi_size = 2

    def certify(self, loop, options=Options()):
        cert = super().certify(loop, Options(options.budget_s, False, False, options.rel_tol, False))
        if cert.status is CertStatus.CERTIFIED:
            return Certificate(cert.criterion, cert.status, cert.reason + "; independent of d",
                               cert.delay_s, Bound.every("delay-independent"), None, cert.verified, cert.loop,
                               cert.details)
        if cert.status is CertStatus.NOT_CERTIFIED:
            return Certificate(cert.criterion, cert.status, cert.reason, cert.delay_s,
                               Bound("value", 0.0, "delay-independent LMI infeasible"), None, False, cert.loop,
                               cert.details)
        return cert


class Wirtinger(_SingleChannel):
    name = "wirtinger"
    title = "Wirtinger + reciprocally convex"
    needs_rate = False
    polytopic_ok = True
    lmi_size = 5
    structures = ("full", "agent_block")

    def dimension(self, system):
        (ch,) = system.channels
        return (3 if ch.constant else 5) * system.size, len(ch.b_vertices) * (1 if ch.constant else 2)

    def structured_cost_s(self, system, structure, labels):
        from cosim.stability.jensen import coupling_graph, elimination_cliques

        (ch,) = system.channels
        dim, vertices = self.dimension(system)
        # per agent: its rows of zeta (3 or 5 samples of its states) and of the Schur border (its states)
        weight = np.array([np.sum(labels == x) for x in np.unique(labels)]) * (dim // system.size + 1)
        link = coupling_graph(labels, [(system.a, labels)] + [(m, labels) for m in ch.matrices])
        return predicted_sparse_solve_s(elimination_cliques(link, weight), vertices)

    def _constant(self, constant):
        return constant


# ----- small gain ---------------------------------------------------------------------------------------------


class SmallGain(Criterion):
    """The vector small-gain certificate (:mod:`cosim.stability.smallgain`): rate-independent, per-link."""

    name = "small_gain"
    title = "vector small gain (any delay signal)"

    def gains(self, loop: LoopDescription, d: float | None = None, lam: float = 0.0, fast: bool = False):
        """``(M, verified, G_y)`` per axis for network delay bound d (the loop's by default): the gain matrix,
        whether every gain was resolved to tolerance, and the agents' input -> y gains ``(n,)``."""
        from cosim.stability.smallgain import (
            AgentLoop,
            loop_gain_matrix,
            response_norms,
            sampled_response_gains,
            weighted_l1_norm,
        )

        eff = loop.effective_delay_s(d)
        age = eff - loop.hold_s  # the largest message age when the law samples it
        c_max = age if loop.law == "velocity_predict" else 0.0
        # a held law has its hold inside each agent's gain; the neighbour data are then `age` old at most
        neighbour_delay = age if loop.hold_s > 0 else eff
        out = []
        for axis in loop.axes:
            f, b, f_own, f_nb, theta = loop.local_model(axis)
            cache: dict[float, tuple[np.ndarray, bool]] = {}
            for k in map(float, loop.topology.degrees + loop.alpha):
                if k in cache:
                    continue
                ag = AgentLoop(f, b, f_own, f_nb, theta, k)
                if loop.hold_s > 0:
                    g, agreed = sampled_response_gains(ag, loop.hold_s, lam, fast=fast)
                else:
                    g, agreed = response_norms(ag, lam)
                    if loop.lags is None:  # the closed form of G_y exists: an independent check
                        exact = weighted_l1_norm(k, loop.gamma, lam)
                        agreed &= (not math.isfinite(exact)) or bool(abs(g[0] - exact) <= 5e-3 * max(exact, 1e-12))
                cache[k] = (g, agreed)
            gains = [cache[float(k)][0] for k in loop.topology.degrees + loop.alpha]
            verified = all(v for _g, v in cache.values())
            out.append((loop_gain_matrix(loop.topology.adjacency, gains, neighbour_delay, c_max, lam), verified,
                        np.array([g[0] for g in gains])))
        return out

    def radius(self, loop: LoopDescription, d: float | None = None, lam: float = 0.0,
               fast: bool = False) -> tuple[float, bool]:
        """The spectral radius of M (max over axes) and whether every gain was verified (never with ``fast``)."""
        from cosim.stability.smallgain import spectral_radius

        res = self.gains(loop, d, lam, fast)
        return max(spectral_radius(m) for m, _v, _n in res), all(v for _m, v, _n in res)

    def certify(self, loop, options=Options()):
        reason = self.not_applicable(loop)
        if reason:
            return self._na(loop, reason)
        t0 = time.perf_counter()
        d = loop.network_delay_s
        radius, verified = self.radius(loop)
        ok = radius < 1.0 and verified
        details = {"radius": radius, "rate_independent": True, "method": "analytic" if loop.lags is None else
                   "impulse responses"}
        depends_on_d = loop.law == "velocity_predict"
        if not ok:
            bound = Bound("value", 0.0, f"rho(M) = {radius:.4g} >= 1") if not depends_on_d else Bound.unknown()
            if depends_on_d and options.max_delay:
                bound = self._search(loop, options.rel_tol)
            why = f"rho(M) = {radius:.4g}" + ("" if verified else " (norms not resolved to tolerance)")
            details["time_s"] = round(time.perf_counter() - t0, 4)
            return Certificate(self.name, CertStatus.NOT_CERTIFIED, why, d, bound, None, False, loop.summary(),
                               details)
        bound = Bound.every("the gains do not depend on d") if not depends_on_d else (
            self._search(loop, options.rel_tol) if options.max_delay else Bound("at_least", d, ""))
        rate = self.decay_rate(loop, tol=2e-3) if options.decay else None
        details["time_s"] = round(time.perf_counter() - t0, 4)
        return Certificate(self.name, CertStatus.CERTIFIED,
                           f"rho(M) = {radius:.4g} < 1: stable for every delay signal in the loop's class", d, bound,
                           rate, True, loop.summary(), details)

    def _search(self, loop: LoopDescription, rel_tol: float) -> Bound:
        def ok(d: float) -> bool:
            r, v = self.radius(loop, d)
            return r < 1.0 and v

        lo, hi = 0.0, max(loop.network_delay_s, 0.25)
        if not ok(0.0):
            return Bound("value", 0.0, "not certified even without network delay")
        while ok(hi):
            lo, hi = hi, 2 * hi
            if hi > SEARCH_CAP_S:
                return Bound("at_least", lo, f"certified up to the search cap {SEARCH_CAP_S:g} s")
        while hi - lo > rel_tol * hi:
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if ok(mid) else (lo, mid)
        return Bound("value", lo, f"bisection on d, relative tolerance {rel_tol:g}")

    def decay_rate(self, loop: LoopDescription, tol: float = 1e-3, fast: bool = False) -> float | None:
        """Largest lambda with rho(M_lambda) < 1 at the loop's d (1/s); ``fast``: an unverified estimate on
        coarse grids (to rank design candidates)."""

        def ok(lam: float) -> bool:
            r, v = self.radius(loop, None, lam, fast)
            return r < 1.0 and (v or fast)

        lo, hi = 0.0, 0.05
        while ok(hi):
            lo, hi = hi, 2 * hi
            if hi > 100:
                return lo
        while hi - lo > tol * max(hi, 1e-3):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if ok(mid) else (lo, mid)
        return lo if lo > 0 else None


#: every criterion, in report order
CRITERIA: tuple[Criterion, ...] = (PaperLmi(), DelayIndependent(), Jensen(), Wirtinger(), SmallGain())
CRITERION_NAMES: tuple[str, ...] = tuple(c.name for c in CRITERIA)


def by_name(names: list[str] | tuple[str, ...] | None) -> tuple[Criterion, ...]:
    """The criteria named (all by default); an unknown name is an :class:`~cosim.errors.InputError`."""
    from cosim.errors import InputError

    if names is None:
        return CRITERIA
    table = {c.name: c for c in CRITERIA}
    for n in names:
        if n not in table:
            raise InputError("criteria", n, f"allowed: {', '.join(CRITERION_NAMES)}")
    return tuple(table[n] for n in names)
