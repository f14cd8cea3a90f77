"""The per-axis error system of the delayed consensus formation law (THEORY.md section 1).

With ``eps = [qbar_1..qbar_n, pbar_1..pbar_n]`` (one spatial axis; the three axes are identical and
decoupled, so every certificate is computed once per axis)::

    eps' = A0 eps + A1 eps(t - tau(t))
    A0 = [[0, I], [-(D + alpha I), -gamma (D + alpha I)]],   A1 = [[0, 0], [A, gamma A]]

and ``E = A0 + A1 = [[0, I], [-(L + alpha I), -gamma (L + alpha I)]]`` is Hurwitz for alpha, gamma > 0.

For a regular graph (``D = deg I``) the orthonormal eigenvectors ``V`` of the adjacency matrix
diagonalise both blocks, so the system splits exactly into ``n`` independent 2x2 delay systems, one per
adjacency eigenvalue ``lambda_k``: ``a = [[0, 1], [-(deg + alpha), -gamma (deg + alpha)]]``,
``ad = [[0, 0], [lambda_k, gamma lambda_k]]``. :func:`symmetry_blocks` generalises this to any graph
through the commutant of ``{D, A}`` (graph symmetries).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cosim.limits import GAIN_MAX, GAIN_MIN, check_range
from cosim.network.topology import Topology


def check_gains(alpha: float, gamma: float, fields: tuple[str, str] = ("control.alpha", "control.gamma")
                ) -> tuple[float, float]:
    """Validate the control gains: each finite and in [GAIN_MIN, GAIN_MAX] (:mod:`cosim.limits`; alpha = 0
    would leave a graph unpinned); an error names ``fields`` (the scenario's keys, or the CLI's options)."""
    return (check_range(fields[0], alpha, GAIN_MIN, GAIN_MAX, "(1/s^2; alpha > 0 pins every agent)"),
            check_range(fields[1], gamma, GAIN_MIN, GAIN_MAX, "(1/s)"))


def error_system(topology: Topology, alpha: float, gamma: float) -> tuple[np.ndarray, np.ndarray]:
    """``(A0, A1)`` of the per-axis error system, each of shape ``(2n, 2n)`` (units 1/s and 1/s^2 blocks)."""
    alpha, gamma = check_gains(alpha, gamma)
    a = np.asarray(topology.adjacency, dtype=float)
    n = a.shape[0]
    k = np.diag(topology.degrees + alpha)
    eye, zero = np.eye(n), np.zeros((n, n))
    a0 = np.block([[zero, eye], [-k, -gamma * k]])
    a1 = np.block([[zero, zero], [a, gamma * a]])
    return a0, a1


@dataclass(frozen=True)
class Block:
    """One invariant subsystem of the per-axis error system.

    ``bases`` holds one orthonormal ``(n, n_b)`` basis ``V`` per copy of this block (copies have identical
    dynamics); in coordinates ``y = [V'q; V'p]`` the subsystem is ``y' = a y + ad y(t - tau)`` with
    ``a, ad`` of shape ``(2 n_b, 2 n_b)``. ``transform(V)`` is the ``(2n, 2 n_b)`` embedding ``M_b``.
    """

    a: np.ndarray
    ad: np.ndarray
    bases: tuple[np.ndarray, ...]

    @property
    def size(self) -> int:
        return self.a.shape[0] // 2

    @property
    def multiplicity(self) -> int:
        return len(self.bases)

    @staticmethod
    def transform(v: np.ndarray) -> np.ndarray:
        n, nb = v.shape
        m = np.zeros((2 * n, 2 * nb))
        m[:n, :nb] = v
        m[n:, nb:] = v
        return m


def _commutant_basis(mats: list[np.ndarray], allowed: np.ndarray | None = None) -> np.ndarray:
    """Basis ``(k, n, n)`` of the symmetric matrices commuting with every (symmetric) matrix in ``mats``.

    ``allowed`` (``(n, n)`` bool) restricts the support a priori (e.g. to equal diagonal entries of a
    diagonal matrix in ``mats``, which any commuting matrix must respect).
    """
    n = mats[0].shape[0]
    iu = np.triu_indices(n)
    if allowed is not None:
        keep = allowed[iu]
        iu = (iu[0][keep], iu[1][keep])
    p = len(iu[0])
    e = np.zeros((p, n, n))  # symmetric unit matrices E_ij, i <= j
    e[np.arange(p), iu[0], iu[1]] = 1.0
    e[np.arange(p), iu[1], iu[0]] = 1.0
    cols = np.concatenate([(e @ m - m @ e).reshape(p, n * n) for m in mats], axis=1)  # (p, len(mats) n^2)
    _u, sv, vt = np.linalg.svd(cols.T, full_matrices=False)
    null = vt[sv <= 1e-10 * max(1.0, float(sv[0]))]
    return np.tensordot(null, e, axes=1)


def _group(values: np.ndarray, tol: float) -> list[np.ndarray]:
    groups: list[list[int]] = []
    for i in np.argsort(values):
        if groups and abs(values[i] - values[groups[-1][-1]]) <= tol:
            groups[-1].append(int(i))
        else:
            groups.append([int(i)])
    return [np.array(g) for g in groups]


@dataclass(frozen=True)
class Subspace:
    """An invariant subspace of ``{K, A}`` (K = D + alpha I): ``bases`` one orthonormal ``(n, n_b)`` basis per
    copy (copies have identical ``k = V'KV`` and ``a = V'AV``)."""

    k: np.ndarray
    a: np.ndarray
    bases: tuple[np.ndarray, ...]


def invariant_subspaces(topology: Topology, alpha: float, max_n: int = 40) -> list[Subspace]:
    """The finest exact splitting of ``{K, A}`` into invariant subspaces (graph symmetries).

    Any symmetric ``X`` commuting with ``D`` and ``A`` has eigenspaces that ``D`` and ``A`` -- hence every
    matrix built as ``M (x) K`` or ``M (x) A`` -- leave invariant; a generic element of that commutant gives
    the finest splitting (the paper's graph splits into 2 + 1 agents, a path into two halves). For a regular
    graph ``D = deg I`` and the splitting is the eigenbasis of ``A``. 1-dimensional subspaces with equal
    ``(v'Kv, v'Av)`` are merged (identical subsystems). Graphs that are not regular with ``n > max_n`` are
    not analysed (one subspace): the commutant costs ``O(n^6)``.
    """
    adj = np.asarray(topology.adjacency, dtype=float)
    n = adj.shape[0]
    kmat = np.diag(topology.degrees + alpha)
    scale = max(1.0, float(np.max(np.abs(adj))), float(np.max(np.abs(kmat))))
    if topology.is_regular():
        _lam, vec = np.linalg.eigh(adj)
        spaces = [vec[:, [i]] for i in range(n)]
    elif n <= max_n:
        kd = np.diag(kmat)
        same_k = np.abs(kd[:, None] - kd[None, :]) <= 1e-12 * scale  # X K = K X forces this support
        basis = _commutant_basis([kmat, adj], same_k)
        # deterministic "generic" element: fixed seed, so the same graph always splits the same way
        coef = np.random.default_rng(np.random.SeedSequence(20130101)).standard_normal(len(basis))
        x = np.tensordot(coef, basis, axes=1)
        ev, vec = np.linalg.eigh(x)
        spaces = [vec[:, g] for g in _group(ev, 1e-8 * max(1.0, float(np.max(np.abs(ev)))))]
    else:
        spaces = [np.eye(n)]
    out: list[Subspace] = []
    one_dim: dict[tuple[float, float], int] = {}
    for v in spaces:
        kb, ab = v.T @ kmat @ v, v.T @ adj @ v
        # exactness check: the subspace must be invariant under K and A
        if np.linalg.norm(kmat @ v - v @ kb) > 1e-8 * scale or np.linalg.norm(adj @ v - v @ ab) > 1e-8 * scale:
            raise RuntimeError("internal error: symmetry splitting produced a non-invariant subspace")
        if v.shape[1] == 1:
            key = (round(float(kb[0, 0]) / scale, 9), round(float(ab[0, 0]) / scale, 9))
            if key in one_dim:
                i = one_dim[key]
                out[i] = Subspace(out[i].k, out[i].a, (*out[i].bases, v))
                continue
            one_dim[key] = len(out)
        out.append(Subspace(kb, ab, (v,)))
    return out


def symmetry_blocks(topology: Topology, alpha: float, gamma: float, max_n: int = 40) -> list[Block]:
    """Exact splitting of the error system into invariant subsystems (same LMI verdicts, smaller LMIs);
    see :func:`invariant_subspaces`. Because every LMI term is built from ``A0``, ``A1`` and congruences, an
    LMI on the full system is feasible iff it is feasible on every block (compress a full solution;
    assemble block solutions)."""
    alpha, gamma = check_gains(alpha, gamma)
    blocks = []
    for sub in invariant_subspaces(topology, alpha, max_n):
        nb = sub.k.shape[0]
        eye, zero = np.eye(nb), np.zeros((nb, nb))
        a = np.block([[zero, eye], [-sub.k, -gamma * sub.k]])
        ad = np.block([[zero, zero], [sub.a, gamma * sub.a]])
        blocks.append(Block(a, ad, sub.bases))
    return blocks


def is_hurwitz(matrix: np.ndarray, margin: float = 0.0) -> bool:
    """True when every eigenvalue has real part < ``-margin``."""
    return bool(np.max(np.linalg.eigvals(matrix).real) < -margin)
