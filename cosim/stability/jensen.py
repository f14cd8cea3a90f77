r"""Jensen + reciprocally convex certificate for several delay channels (cvxpy + Clarabel).

System (:class:`cosim.stability.loop.DelaySystem`)::

    x' = A x + sum_c B_c(t) y_c(t - tau_c(t)),   y_c = C_c x,   h_min_c <= tau_c(t) <= h_max_c,

with each B_c(t) anywhere in the convex hull of its vertices, and tau_c' <= mu_c < 1 where the channel has a
rate bound (else no bound: sawtooth delays of packets and of a sample-and-hold). Lyapunov-Krasovskii
functional, one group of terms per channel on its own output y_c (Fridman, *Introduction to Time-Delay
Systems*, 2014, ch. 3 and 4; Park, Ko, Jeong, Automatica 47, 2011)::

    V = x'Px + sum_c [ int_{t-hm}^t y'S0 y + hm int_{-hm}^0 int_{t+s}^t y''R0 y'
                       + int_{t-hM}^{t-hm} y'S1 y + (hM - hm) int_{-hM}^{-hm} int_{t+s}^t y''R1 y'
                       + int_{t-tau}^t y'Q y  (only with a rate bound) ]

Its derivative is bounded with Jensen's inequality on [t - hm, t] and the reciprocally convex combination
(matrix X_c, [[R1, X], [X', R1]] >= 0) on [t - hM, t - hm] split at t - tau; without a rate bound there is
no Q term, so nothing depends on tau' and the bound holds for every piecewise-continuous tau_c in
[hm, hM] (Fridman 2014, "fast-varying delays"). With ``zeta`` the stacked samples (x(t), the fixed-delay
samples y_c(t - h), and the variable ones y_c(t - tau_c)), ``V' <= zeta' Phi zeta`` and the certificate is
``P > 0``, every S, R, Q > 0, the combination matrices > 0, and ``Phi < 0``. Phi is affine in every B_c
except for the terms h^2 y'' R y', which are convex in B_c (y' = C G zeta with G affine in B), so Phi < 0 at
every vertex of the polytope implies Phi < 0 inside it: the LMI is imposed at each vertex combination.

Decay rate lambda: z = e^{lambda t} x obeys the same system with A + lambda I and B_c multiplied by
e^{lambda tau_c(t)} in [e^{lambda hm}, e^{lambda hM}] -- another polytope (its two ends are vertices); a
certificate of the z-system proves that every solution decays at least like e^{-lambda t}.

Fixed-delay samples with the same output matrix and delay are shared between channels (one signal); every
channel keeps its own functional terms. Strict inequalities are written ``>= t I`` / ``<= -t I`` with a
trace normalisation, and ``t`` is maximised; a solver status is never a certificate: the returned values
are checked by :func:`cosim.stability.verify.verify_jensen`, written separately from this construction.

Structure (``STRUCTURES``), for large swarms. Clarabel treats a dense PSD cone of size m through a dense block
of size m(m+1)/2 in its KKT system: one solve costs about m^4.4 (measured: m = 60, 10 agents, 20 s; m = 180,
30 agents, a prediction of 25 minutes). Three ways around it, each a particular certificate:

* ``reduced``: the delayed terms of the consensus law read one signal per agent, ``q_j + gamma p_j`` (and the
  own-state hold reads ``k_i (q_i + gamma p_i)``): each channel's output is cut to the rank of its delayed
  terms, agent by agent (:func:`reduce_outputs`; ``B C`` unchanged, checked). The functional then acts on
  these outputs: m = 4n instead of 6n (one channel), 6n instead of 10n (with the hold). It is a restriction
  of the full functional, but measured lossless: equal d* on every graph tried (n = 3, 5, 10).
* ``agent_block``: reduced outputs, and every matrix of the functional zero outside its agents' diagonal
  blocks (P: 2x2 per agent; S, R, Q, X: 1x1 per agent and channel). The term ``h^2 y'' R y'`` would still
  couple every two neighbours of an agent (y' reads the neighbours' delayed outputs), so it is moved into a
  Schur border (:func:`_phi_blocks`), linear in R. Phi then has the sparsity of the graph, and Clarabel's
  chordal decomposition (on by default) replaces the big cone by one cone per clique of a chordal extension
  (:func:`chordal_cliques`): 30 agents (random graph, p = 0.15), 1 s per solve instead of ~25 minutes. The
  price is conservatism: d* = 0.63 ... 0.78 of the full LMI's (measured at n = 3 and 10, bench_certify.py); with
  weak pinning (alpha small against the degrees) a block-diagonal P may not exist at all (nothing certified).
  Trying to win it back with graph-sparse S, Q, X, R and a block-diagonal bound R~ >= R in the border gave
  nothing (0.191 -> 0.197 s against 0.253 s full, 5 agents): the loss comes from P and R both being blocks.

* ``reduced_scs``: the ``reduced`` LMI solved by SCS, a first-order solver whose iteration costs one
  eigendecomposition per cone (no dense KKT block). 30 agents: 75 ... 100 s per solve (measured, rate-free
  and rate-bounded), verified certificates beyond agent_block's d* (d = 0.10 s where agent_block's d* is
  0.077 s). Its accuracy (1e-6) limits it near d*, where the verification then fails: no false certificate.

Reuse: a d* bisection solves one structure at many delay bounds. :func:`solve_jensen` keeps the problems it
builds (:data:`PROBLEM_CACHE_SIZE`, keyed by everything but the delays) with the delay scalars of Phi (h,
h^2, h_max - h_min and its square) as cvxpy parameters, so cvxpy compiles each structure once (DPP); with a
decay rate the vertices scale by e^{lambda h} and nothing is kept, nor is a problem whose Phi is larger than
:data:`PROBLEM_CACHE_MAX_DIMENSION` (``benchmarks/bench_dstar_reuse.py``).

A structured certificate is a particular certificate of the same dynamics: :func:`solve_jensen` returns the
full-size matrices (zero off the blocks) with the output-reduced system they certify, and the same
:func:`~cosim.stability.verify.verify_jensen` checks them (the Schur border is not used by the check).
Every structure builds Phi with the same :func:`_phi_blocks` on the same channels (the reduction keeps each
channel's ``h_min``, ``h_max`` and rate), so an interval delay -- a constant network delay under packets or the
hold, [d, d + sawtooth] with no rate bound -- gets the same S0/R0 terms on [t - h_min, t] as in the full LMI.

Measured limits of ``agent_block`` (beyond its d* cost): on weakly pinned loops (the soundness suite's cases,
alpha 0.05 ... 0.6 against degrees up to 3) it certified none of 9 at a quarter of the exact margin, where the
full Wirtinger LMI certified all 9 (a common block-diagonal P may not exist when (L + alpha I) has a wide
spectrum); it is the budget's last resort, not a substitute for the full LMI.
"""

from __future__ import annotations

import hashlib
import itertools
import math
import time
import warnings
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from cosim import interrupts
from cosim.stability.loop import DelayChannel, DelaySystem

#: solver margin below which a problem counts as infeasible
T_TOL = 1e-7
#: most vertex combinations imposed in one problem
MAX_VERTICES = 64
#: structures of the decision variables (:func:`solve_jensen`)
STRUCTURES = ("full", "reduced", "reduced_scs", "agent_block")
#: SCS (``reduced_scs``): accuracy and iteration cap; QDLDL, single-threaded, so that a solve is repeatable
SCS_EPS = 1e-6
SCS_MAX_ITERS = 20000


@dataclass
class JensenResult:
    """One solve. ``feasible`` only when ``t > T_TOL`` and the independent verification passed."""

    feasible: bool
    verified: bool
    t: float
    status: str
    solve_time_s: float
    worst: float = float("nan")
    vertices: int = 0
    values: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    structure: str = "full"
    system: DelaySystem | None = field(default=None, repr=False)


def variable_shapes(system: DelaySystem) -> dict[str, tuple[int, bool]]:
    """Name -> (size, symmetric) of every decision variable (the naming the verifier shares)."""
    shapes = {"P": (system.size, True)}
    for k, ch in enumerate(system.channels):
        r = ch.c.shape[0]
        if ch.h_min > 0 or ch.constant:
            shapes[f"S0_{k}"] = (r, True)
            shapes[f"R0_{k}"] = (r, True)
        if not ch.constant:
            shapes[f"S1_{k}"] = (r, True)
            shapes[f"R1_{k}"] = (r, True)
            shapes[f"X_{k}"] = (r, False)
            if ch.rate is not None:
                shapes[f"Q_{k}"] = (r, True)
    return shapes


def vertex_count(system: DelaySystem, decay_rate: float = 0.0) -> int:
    count = 1
    for ch in system.channels:
        count *= len(ch.b_vertices) * (2 if decay_rate > 0 and not ch.constant else 1)
    return count


def lmi_dimension(system: DelaySystem) -> int:
    """Size of Phi (the stacked samples)."""
    return _Layout(system).size


class _Layout:
    """Positions of the samples in zeta: x(t), shared fixed-delay samples, one variable sample per channel."""

    def __init__(self, system: DelaySystem):
        self.blocks: list[tuple[str, int]] = [("x", system.size)]
        self.index: dict[object, int] = {"x": 0}
        self.fixed_of: dict[tuple[int, float], int] = {}
        keys: dict[tuple[bytes, tuple, float], int] = {}
        for k, ch in enumerate(system.channels):
            for h in sorted({ch.h_min, ch.h_max} - {0.0}):
                key = (ch.c.tobytes(), ch.c.shape, float(h))
                if key not in keys:
                    keys[key] = self._add(("fixed", key), ch.c.shape[0])
                self.fixed_of[(k, float(h))] = keys[key]
            if not ch.constant:
                self._add(("var", k), ch.c.shape[0])

    def _add(self, name, size: int) -> int:
        self.blocks.append((name, size))
        self.index[name] = len(self.blocks) - 1
        return len(self.blocks) - 1

    @property
    def size(self) -> int:
        return sum(s for _n, s in self.blocks)

    def delayed_block(self, k: int, ch: DelayChannel) -> int:
        """The block of zeta holding y_k(t - tau_k)."""
        return self.fixed_of[(k, ch.h_max)] if ch.constant else self.index[("var", k)]


def _vertex_systems(system: DelaySystem, decay_rate: float):
    """Every vertex combination: (A + lambda I, [B_c at the vertex])."""
    per_channel = []
    for ch in system.channels:
        factors = [1.0]
        if decay_rate > 0:
            factors = sorted({math.exp(decay_rate * ch.h_min), math.exp(decay_rate * ch.h_max)})
        per_channel.append([f * b for b in ch.b_vertices for f in factors])
    a = system.a + decay_rate * np.eye(system.size)
    for combo in itertools.product(*per_channel):
        yield a, list(combo)


def _delay_scalars(system: DelaySystem) -> dict[int, dict[str, float]]:
    """Per channel the delay scalars Phi uses: ``h0`` (the constant delay, or h_min) and ``h0sq``; ``delta`` =
    h_max - h_min and ``deltasq`` (only those the channel has)."""
    out = {}
    for k, ch in enumerate(system.channels):
        sc = {}
        if ch.h_min > 0 or ch.constant:
            h0 = ch.h_max if ch.constant else ch.h_min
            sc.update(h0=h0, h0sq=h0 * h0)
        if not ch.constant:
            delta = ch.h_max - ch.h_min
            sc.update(delta=delta, deltasq=delta * delta)
        out[k] = sc
    return out


def _phi_blocks(system: DelaySystem, lay: _Layout, a: np.ndarray, bs: list[np.ndarray], v: dict,
                schur: bool = False, inputs: tuple = (), extra: tuple = (), scalars: dict | None = None):
    """Phi (a cvxpy block matrix) at one vertex.

    With ``schur`` every term ``h^2 y'' R y'`` is moved into a border by Schur's complement,
    ``[[Phi_0, h (R C G)'], [h R C G, -R]] < 0  <=>  Phi_0 + h^2 (C G)' R (C G) < 0`` (R > 0): the border is
    linear in R and keeps the sparsity of ``G`` (x' = G zeta), where the term itself couples every pair of an
    agent's neighbours (two hops). ``inputs``: further ``(block, matrix)`` terms of x' on blocks that the
    caller added to ``lay`` (the dead zone of :mod:`cosim.stability.saturation`); ``extra``: further
    ``(i, j, expression)`` terms of Phi; ``scalars``: :func:`_delay_scalars`, whose values may be cvxpy
    parameters (a problem reused at other delay bounds); by default the system's.
    """
    import cvxpy as cp

    scalars = _delay_scalars(system) if scalars is None else scalars

    acc: dict[tuple[int, int], object] = {}
    border: list[tuple[float, object, list[tuple[int, np.ndarray]]]] = []

    def add(i: int, j: int, expr) -> None:
        acc[(i, j)] = acc[(i, j)] + expr if (i, j) in acc else expr

    def quad(terms_l: list[tuple[int, np.ndarray]], mat, terms_r: list[tuple[int, np.ndarray]] | None = None,
             sign: float = 1.0) -> None:
        """Add sign * (sum_l L_i zeta_i)' mat (sum_r R_j zeta_j) (+ its transpose when terms differ)."""
        right = terms_l if terms_r is None else terms_r
        for bi, li in terms_l:
            for bj, rj in right:
                term = sign * (li.T @ mat @ rj)
                add(bi, bj, term)
                if terms_r is not None:
                    add(bj, bi, term.T)

    # G: x' = sum_b G_b zeta_b
    g = [(0, a)] + [(lay.delayed_block(k, ch), bs[k]) for k, ch in enumerate(system.channels)] + list(inputs)
    quad([(0, np.eye(system.size))], v["P"], g)  # x'P x' + x''P x  (He)
    for k, ch in enumerate(system.channels):
        c = ch.c
        r = c.shape[0]
        eye = np.eye(r)
        now = [(0, c)]
        ydot = [(b, c @ gb) for b, gb in g]
        lo = now if ch.h_min == 0 else [(lay.fixed_of[(k, ch.h_min)], eye)]
        sc = scalars[k]
        if ch.h_min > 0 or ch.constant:
            end0 = lo if not ch.constant else [(lay.fixed_of[(k, ch.h_max)], eye)]
            quad(now, v[f"S0_{k}"])
            quad(end0, v[f"S0_{k}"], sign=-1.0)
            if schur:
                border.append((sc["h0"], v[f"R0_{k}"], ydot))
            else:
                quad(ydot, sc["h0sq"] * v[f"R0_{k}"])
            diff = now + [(b, -m) for b, m in end0]
            quad(diff, v[f"R0_{k}"], sign=-1.0)
        if not ch.constant:
            hi = [(lay.fixed_of[(k, ch.h_max)], eye)]
            var = [(lay.index[("var", k)], eye)]
            quad(lo, v[f"S1_{k}"])
            quad(hi, v[f"S1_{k}"], sign=-1.0)
            if schur:
                border.append((sc["delta"], v[f"R1_{k}"], ydot))
            else:
                quad(ydot, sc["deltasq"] * v[f"R1_{k}"])
            w1 = lo + [(b, -m) for b, m in var]
            w2 = var + [(b, -m) for b, m in hi]
            quad(w1, v[f"R1_{k}"], sign=-1.0)
            quad(w2, v[f"R1_{k}"], sign=-1.0)
            quad(w1, v[f"X_{k}"], w2, sign=-1.0)
            if ch.rate is not None:
                quad(now, v[f"Q_{k}"])
                quad(var, (1.0 - ch.rate) * v[f"Q_{k}"], sign=-1.0)
    for i, j, expr in extra:
        add(i, j, expr)
    sizes = [s for _n, s in lay.blocks]
    for h, r_mat, ydot in border:
        new = len(sizes)
        sizes.append(r_mat.shape[0])
        for b, m in ydot:
            add(new, b, h * (r_mat @ m))
            add(b, new, h * (r_mat @ m).T)
        add(new, new, -r_mat)
    rows = []
    for i, si in enumerate(sizes):
        row = []
        for j, sj in enumerate(sizes):
            e = acc.get((i, j))
            row.append(e if e is not None else np.zeros((si, sj)))
        rows.append(row)
    return cp.bmat(rows)


def agent_groups(labels: np.ndarray) -> list[np.ndarray]:
    """Index sets of the coordinates of each agent (sorted by agent), from one label per coordinate."""
    labels = np.asarray(labels)
    return [np.flatnonzero(labels == a) for a in np.unique(labels)]


def reduce_outputs(system: DelaySystem, labels: np.ndarray, tol: float = 1e-10) -> tuple[DelaySystem, list]:
    """The same system with each channel's output cut to the rank of its delayed terms, agent by agent.

    A channel enters only through ``M_v = B_v C`` (one matrix per vertex). For each agent j the columns of
    the ``M_v`` that act on agent j's states span a row space of rank r_j (1 for the consensus law: the
    delayed signal is ``q_j + gamma p_j``); its orthonormal basis ``W_j`` (SVD) is agent j's new output and
    ``B_v' = M_v C'`` the new input matrix, so that ``B_v' C' = M_v`` exactly (checked): the dynamics are
    those of ``system``; only the functional's terms now act on the reduced outputs.

    Parameters
    ----------
    system : DelaySystem
    labels : ndarray
        ``(size,)`` agent of each state coordinate.
    tol : float
        Relative singular-value cut.

    Returns
    -------
    (DelaySystem, list of ndarray)
        The reduced system and, per channel, the agent of each output row.
    """
    groups = agent_groups(labels)
    channels, out_labels = [], []
    for ch in system.channels:
        mats = ch.matrices
        scale = max(1.0, max(float(np.abs(m).max()) for m in mats))
        rows, lab = [], []
        for g in groups:
            stacked = np.vstack([m[:, g] for m in mats])
            _u, sv, vt = np.linalg.svd(stacked, full_matrices=False)
            for w in vt[sv > tol * scale]:
                row = np.zeros(system.size)
                row[g] = w
                rows.append(row)
                lab.append(int(labels[g[0]]))
        c = np.array(rows).reshape(len(rows), system.size)
        bs = tuple(m @ c.T for m in mats)
        err = max(float(np.abs(b @ c - m).max()) for b, m in zip(bs, mats, strict=True))
        if err > 1e-9 * scale:  # cannot happen for an exact row-space basis: refuse rather than certify another loop
            raise RuntimeError(f"internal error: output reduction of channel {ch.name!r} changed it by {err:.3g}")
        channels.append(DelayChannel(bs, c, ch.h_min, ch.h_max, ch.rate, ch.name))
        out_labels.append(np.array(lab, dtype=int))
    return system.with_channels(tuple(channels)), out_labels


def coupling_graph(labels: np.ndarray, couplings: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """``(n, n)`` bool: agents i != j coupled by some ``mat[r, c] != 0`` with r a state of i and c a coordinate
    of j (``couplings``: ``(mat, agent of each column)``; agents in the order of ``numpy.unique(labels)``)."""
    agents = np.unique(labels)
    pos = {int(x): k for k, x in enumerate(agents)}
    link = np.zeros((agents.size, agents.size), dtype=bool)
    for mat, col_labels in couplings:
        for i, j in zip(*np.nonzero(np.abs(mat) > 0), strict=True):
            link[pos[int(labels[i])], pos[int(col_labels[j])]] = True
    return (link | link.T) & ~np.eye(agents.size, dtype=bool)


def elimination_cliques(link: np.ndarray, weight: np.ndarray) -> list[int]:
    """Scalar sizes of the maximal cliques of a chordal extension of the agents' graph ``link``, each agent
    standing for ``weight`` rows of the LMI: minimum-(weighted-)degree elimination, ties by index
    (deterministic). A chordal decomposition solves one cone per clique (Clarabel uses its own ordering and
    merges small cliques: this predicts the cost, calibrated in benchmarks/bench_certify.py)."""
    n = link.shape[0]
    nbrs = {i: set(np.flatnonzero(link[i]).tolist()) for i in range(n)}
    alive = set(range(n))
    cliques: list[set[int]] = []
    while alive:
        v = min(alive, key=lambda i: (sum(int(weight[j]) for j in nbrs[i]), i))
        clique = nbrs[v] | {v}
        if not any(clique <= c for c in cliques):
            cliques.append(clique)
        for u in nbrs[v]:
            nbrs[u] |= nbrs[v] - {u}
            nbrs[u].discard(v)
        alive.remove(v)
        del nbrs[v]
    return [int(sum(int(weight[j]) for j in c)) for c in cliques]


def chordal_cliques(system: DelaySystem, labels: np.ndarray, out_labels: list) -> list[int]:
    """Clique sizes of the ``agent_block`` Jensen LMI (:func:`elimination_cliques`).

    With agent-block variables and the Schur border, an entry of Phi couples two agents only if one's
    derivative reads the other's state or delayed output (``A``, ``B_c``): the LMI's pattern is the graph of
    the agents, each agent standing for its rows (its states, its delayed samples, its border rows).

    Parameters
    ----------
    system : DelaySystem
        The output-reduced system (:func:`reduce_outputs`).
    labels, out_labels : ndarray, list of ndarray
        Agent of each state, and of each output row of each channel.
    """
    agents = np.unique(labels)
    weight = np.array([np.sum(labels == x) for x in agents])
    lay = _Layout(system)
    couplings = [(system.a, labels)]
    for k, ch in enumerate(system.channels):
        lab = out_labels[k]
        couplings += [(b, lab) for b in ch.b_vertices]
        per = np.array([np.sum(lab == x) for x in agents])
        # delayed samples of this channel (fixed ones counted per channel even when shared: an upper bound)
        # and its border rows (one per R term)
        samples = sum(1 for key in lay.fixed_of if key[0] == k) + (0 if ch.constant else 1)
        border = (1 if (ch.h_min > 0 or ch.constant) else 0) + (0 if ch.constant else 1)
        weight = weight + per * (samples + border)
    return elimination_cliques(coupling_graph(labels, couplings), weight)


class _BlockVariable:
    """A decision matrix that is zero outside the diagonal blocks ``groups`` (one small matrix per agent),
    as a cvxpy expression ``reshape(T v)`` of one vector ``v``; ``blocks`` are the agents' own blocks."""

    def __init__(self, name: str, size: int, symmetric: bool, groups: list[np.ndarray]):
        import cvxpy as cp
        import scipy.sparse as sp

        flat, param, spans = [], [], []
        count = 0
        for g in groups:
            pairs = [(a, b) for a in range(len(g)) for b in range(len(g)) if (a <= b or not symmetric)]
            for a, b in pairs:
                for i, j in {(g[a], g[b]), (g[b], g[a])} if symmetric else {(g[a], g[b])}:
                    flat.append(i + j * size)  # column-major, as cvxpy's reshape
                    param.append(count)
                count += 1
            spans.append((g, pairs))
        self.vec = cp.Variable(count, name=name)
        self.map = sp.csc_matrix((np.ones(len(flat)), (flat, param)), shape=(size * size, count))
        self.size = size
        self.expr = cp.reshape(self.map @ self.vec, (size, size), order="F")
        self.blocks = [self.expr[g[0]:g[-1] + 1, g[0]:g[-1] + 1] if np.all(np.diff(g) == 1) else None
                       for g, _p in spans]
        self.groups = groups

    def block(self, k: int):
        """Agent k's block as an expression (contiguous index sets are sliced; others are gathered)."""
        if self.blocks[k] is not None:
            return self.blocks[k]
        g = self.groups[k]
        sel = np.eye(self.size)[:, g]
        return sel.T @ self.expr @ sel

    def value(self) -> np.ndarray | None:
        if self.vec.value is None:
            return None
        return np.asarray(self.map @ self.vec.value).reshape((self.size, self.size), order="F")


def _full_variables(shapes):
    """Unstructured variables: name -> (expression, positive blocks), with the value readers."""
    import cvxpy as cp

    v = {k: cp.Variable((s, s), symmetric=sym, name=k) for k, (s, sym) in shapes.items()}
    blocks = {k: [v[k]] for k, (_s, sym) in shapes.items() if sym}
    return v, blocks, {k: (lambda var=var: None if var.value is None else np.array(var.value)) for k, var in v.items()}


def _agent_variables(system: DelaySystem, shapes, labels: np.ndarray, out_labels: list):
    """Agent-block-diagonal variables: P on the states, S, R, Q, X on each channel's outputs."""
    groups_x = agent_groups(labels)
    groups_y = [agent_groups(lab) for lab in out_labels]
    v, blocks, readers = {}, {}, {}
    for name, (size, sym) in shapes.items():
        groups = groups_x if name == "P" else groups_y[int(name.rsplit("_", 1)[1])]
        var = _BlockVariable(name, size, sym, groups)
        v[name], readers[name] = var.expr, var.value
        if sym:
            blocks[name] = [var.block(k) for k in range(len(groups))]
        else:
            blocks[name] = var
    return v, blocks, readers


def _reciprocal_blocks(system: DelaySystem, v: dict, blocks: dict, structure: str):
    """The reciprocally convex combination matrices [[R1, X], [X', R1]] that must be > 0 (one per agent when
    the variables are agent blocks: the matrix is then a permutation of their direct sum)."""
    import cvxpy as cp

    out = []
    for k, ch in enumerate(system.channels):
        if ch.constant:
            continue
        if structure != "agent_block":
            pairs = [(v[f"R1_{k}"], v[f"X_{k}"])]
        else:
            xv = blocks[f"X_{k}"]
            pairs = [(r1, xv.block(j)) for j, r1 in enumerate(blocks[f"R1_{k}"])]
        for r1, x in pairs:
            rc = cp.bmat([[r1, x], [x.T, r1]])
            out.append(0.5 * (rc + rc.T))
    return out


def _solve(prob, structure: str) -> str:
    """Solve with Clarabel (SCS for ``reduced_scs``); the status, or the solver's error."""
    import cvxpy as cp

    try:
        with warnings.catch_warnings():  # "inaccurate" solutions are judged by the verification, not the status
            warnings.simplefilter("ignore")
            if structure == "reduced_scs":
                import scs

                prob.solve(solver=cp.SCS, eps_abs=SCS_EPS, eps_rel=SCS_EPS, max_iters=SCS_MAX_ITERS,
                           linear_solver=scs.LinearSolver.QDLDL)
            else:
                prob.solve(solver=cp.CLARABEL)
        status = str(prob.status)
    except cp.error.SolverError as exc:
        status = f"solver_error: {exc}"
    interrupts.check()  # a Ctrl-C the solver swallowed (cosim.interrupts)
    return status


def cone_sizes(system: DelaySystem) -> list[int]:
    """Sizes of the PSD cones of the unstructured problem on ``system``: one Phi per vertex, P, each channel's
    S, R, Q and its reciprocally convex matrix (the cost of a first-order solver's iteration is their
    eigendecompositions)."""
    sizes = [lmi_dimension(system)] * vertex_count(system)
    for name, (size, sym) in variable_shapes(system).items():
        if sym:
            sizes.append(size)
        elif name.startswith("X_"):
            sizes.append(2 * size)
    return sizes


#: Parametrised problems kept for reuse: a d* bisection solves one structure at many delay bounds, and with the
#: delays as cvxpy parameters (DPP) cvxpy compiles it once; compilation was about 80 % of a solve's time.
PROBLEM_CACHE_SIZE = 8
#: Larger problems are built afresh each time: their solve, not their compilation, is the cost (Phi of size 60:
#: 8 s a solve, 0.91x with reuse, benchmarks/bench_dstar_reuse.py), and a kept one holds its memory.
PROBLEM_CACHE_MAX_DIMENSION = 48
_PROBLEMS: OrderedDict[bytes, _Built] = OrderedDict()


@dataclass
class _Built:
    """A built Jensen problem: its variables, value readers, vertex count, and the delay parameters (None when
    the delays are constants in it: with a decay rate, which scales the vertices by e^{lambda h})."""

    prob: Any
    t: Any
    v: dict
    readers: dict
    vertices: int
    params: dict[int, dict[str, Any]] | None

    def set_delays(self, system: DelaySystem) -> None:
        """Write ``system``'s delay scalars into the parameters."""
        if self.params is None:
            return
        for k, values in _delay_scalars(system).items():
            for name, value in values.items():
                self.params[k][name].value = value


def _structure_key(system: DelaySystem, lay: _Layout, structure: str, labels) -> bytes:
    """Everything a problem without decay rate depends on but the delay bounds: matrices, rates, which delays are
    constant or zero, which fixed-delay samples the layout ``lay`` shares, the structure and the agent labels."""
    h = hashlib.sha256(repr((structure, system.a.shape)).encode())
    h.update(np.ascontiguousarray(system.a).tobytes())
    for ch in system.channels:
        for m in (*ch.b_vertices, ch.c):
            h.update(repr(m.shape).encode() + np.ascontiguousarray(m).tobytes())
        h.update(repr((ch.rate, ch.constant, ch.h_min == 0)).encode())
    # fixed-delay samples named by the end of their channel's interval they hold, not by the delay's value
    ends = sorted((k, "min" if hv == system.channels[k].h_min else "max", b) for (k, hv), b in lay.fixed_of.items())
    h.update(repr((ends, [s for _n, s in lay.blocks])).encode())
    if labels is not None:
        h.update(np.asarray(labels).tobytes())
    return h.digest()


def _problem(system: DelaySystem, decay_rate: float, structure: str, labels, out_labels) -> _Built:
    """The problem of :func:`solve_jensen` on ``system``, from the cache when one of the same structure was built
    (its delays are parameters then; at a decay rate > 0, or above :data:`PROBLEM_CACHE_MAX_DIMENSION`, nothing is
    cached)."""
    import cvxpy as cp

    lay = _Layout(system)
    small = lay.size <= PROBLEM_CACHE_MAX_DIMENSION
    key = _structure_key(system, lay, structure, labels) if decay_rate == 0 and small else None
    if key is not None and key in _PROBLEMS:
        _PROBLEMS.move_to_end(key)
        return _PROBLEMS[key]
    params = None
    scalars = _delay_scalars(system)
    if key is not None:
        params = {k: {name: cp.Parameter(nonneg=True, value=value, name=f"{name}_{k}") for name, value in sc.items()}
                  for k, sc in scalars.items()}
        scalars = params
    shapes = variable_shapes(system)
    if structure != "agent_block":
        v, blocks, readers = _full_variables(shapes)
    else:
        v, blocks, readers = _agent_variables(system, shapes, labels, out_labels)
    t = cp.Variable(name="t")
    cons = [b >> t * np.eye(b.shape[0]) for k in blocks if shapes[k][1] for b in blocks[k]]
    cons += [rc >> t * np.eye(rc.shape[0]) for rc in _reciprocal_blocks(system, v, blocks, structure)]
    nv = 0
    for a, bs in _vertex_systems(system, decay_rate):
        phi = _phi_blocks(system, lay, a, bs, v, schur=structure == "agent_block", scalars=scalars)
        cons.append(0.5 * (phi + phi.T) << -t * np.eye(phi.shape[0]))
        nv += 1
    cons.append(sum(cp.trace(v[k]) for k, (_s, sym) in shapes.items() if sym) == 1)
    cons.append(t <= 1)
    with warnings.catch_warnings():  # cvxpy's advice on compile speed for many-channel LMIs: not for users
        warnings.filterwarnings("ignore", message=".*too many subexpressions.*")
        prob = cp.Problem(cp.Maximize(t), cons)
    built = _Built(prob, t, v, readers, nv, params)
    if key is not None:
        _PROBLEMS[key] = built
        while len(_PROBLEMS) > PROBLEM_CACHE_SIZE:
            _PROBLEMS.popitem(last=False)
    return built


def solve_jensen(system: DelaySystem, decay_rate: float = 0.0, keep_values: bool = True,
                 structure: str = "full", labels: np.ndarray | None = None) -> JensenResult:
    """Solve the multi-channel Jensen criterion; the result is re-verified independently.

    Parameters
    ----------
    system : DelaySystem
        The delay system (one axis or one invariant block).
    decay_rate : float
        lambda >= 0 (1/s): certify decay at least like e^{-lambda t}.
    keep_values : bool
        Keep the decision variables' values in the result.
    structure : str
        ``full``: every matrix of the functional unstructured, on the channels' outputs as given.
        ``reduced``: the same on the channels' outputs reduced agent by agent to the rank of the delayed terms
        (:func:`reduce_outputs`; the functional's delay terms act on ``q_j + gamma p_j`` instead of the whole
        state: a smaller LMI). ``reduced_scs``: the ``reduced`` LMI solved by SCS (first order: one
        eigendecomposition per cone and iteration instead of Clarabel's dense KKT block); its answer is only
        as good as the numpy verification says, and near d* it is less often verified. ``agent_block``:
        reduced outputs, every matrix zero outside its agents' diagonal blocks, the ``h^2 y'' R y'`` terms by
        Schur complement; the LMI is then as sparse as the graph and Clarabel splits it along a chordal
        extension (its chordal decomposition). All are particular certificates of the same system: cheaper,
        possibly more conservative (measured in benchmarks/bench_certify.py).
    labels : ndarray, optional
        ``(size,)`` agent of each state coordinate (needed unless ``full``).

    Returns
    -------
    JensenResult
        ``system`` is the system the values certify (the output-reduced one unless ``full``, with the same
        dynamics); :func:`cosim.stability.verify.verify_jensen` re-checks them on it.
    """
    from cosim.stability.verify import verify_jensen

    if structure not in STRUCTURES:
        raise ValueError(f"unknown structure {structure!r}; allowed: {STRUCTURES}")
    if structure != "full":
        if labels is None:
            raise ValueError(f"structure {structure!r} needs the agent label of every state")
        system, out_labels = reduce_outputs(system, labels)
    built = _problem(system, decay_rate, structure, labels if structure == "agent_block" else None,
                     out_labels if structure == "agent_block" else None)
    prob, t, v, readers, nv = built.prob, built.t, built.v, built.readers, built.vertices
    built.set_delays(system)
    for var in prob.variables():  # a reused problem must not report the last solve's values
        var.value = None
    t0 = time.perf_counter()
    status = _solve(prob, structure)
    elapsed = time.perf_counter() - t0
    tval = float(t.value) if t.value is not None else float("nan")
    values = {k: val for k in v if (val := readers[k]()) is not None}
    verified, worst = False, float("-inf")
    if len(values) == len(v) and tval > T_TOL:
        verified, worst = verify_jensen(system, values, decay_rate)
    return JensenResult(bool(verified and tval > T_TOL), bool(verified), tval, status, elapsed, worst, nv,
                        values if keep_values else {}, structure, system)
