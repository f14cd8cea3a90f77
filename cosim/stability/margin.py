"""Exact constant-delay analysis of a loop: the margin of its own characteristic equation, labelled.

* ``compensated`` and ``literal`` (homogeneous part) on double integrators: ``det(sI - A0 - A1 e^{-s tau})``
  through the n x n consensus pencil (:func:`cosim.stability.spectrum.consensus_pencil`).
* ``velocity_predict``: the delayed matrix depends on the delay, A1(tau) = [[0, 0], [A, (gamma + tau) A]]
  (THEORY.md 6): the characteristic equation has tau in two places, so the margin is the first tau where the
  rightmost root of ``det(sI - A0 - A1(tau) e^{-s tau})`` reaches the imaginary axis (a sweep in tau of the
  collocation roots, refined by bisection), per invariant block.
* the aircraft's loop (identified lags, dead time theta, lead): per axis, the own-state term is delayed by
  theta and the neighbour term by theta + tau; at ``s = j w`` the crossing condition is the pencil
  ``(j w I - A - A_own e^{-j w theta}) v = z A_nb v`` with ``z = e^{-j w (theta + tau)}``, ``|z| = 1``, whose
  solutions give the crossing delays tau = (-arg z mod 2 pi) / w - theta (+ 2 pi k / w, tau >= 0); the loop
  at tau = 0 (delay theta only) is checked with the rightmost collocation roots.

Every margin is for one constant delay shared by every link, with a continuous-time law: a zero-order hold
of the law is not part of the characteristic equation, and per-link delays are not one delay. The ``label``
of :class:`ExactMargin` says so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from cosim.stability.loop import DelaySystem, LoopDescription
from cosim.stability.spectrum import (
    Pencil,
    _crossings_from,
    consensus_pencil,
    first_crossing,
    rightmost_roots,
)

#: velocity_predict: the tau sweep stops here (s); no crossing below it gives a lower bound, not infinity
SWEEP_CAP_S = 20.0
SWEEP_STEP_S = 0.02


@dataclass(frozen=True)
class ExactMargin:
    """The largest constant shared delay below which the loop is stable (s).

    Attributes
    ----------
    value_s : float
        The margin (s); ``math.inf`` when no root ever reaches the imaginary axis.
    lower_bound : bool
        True when only "no crossing up to ``value_s``" is known (a finite sweep).
    label : str
        What delay this is about (``"shared constant delay"``, and what is left out).
    method : str
        How it was computed.
    crossing : dict or None
        ``{"omega_rad_s", "axis"}`` of the first crossing.
    """

    value_s: float
    lower_bound: bool
    label: str
    method: str
    crossing: dict[str, Any] | None = None
    #: the aircraft's loop: the margin of each axis (s; inf: none)
    per_axis: dict[str, float] | None = None

    @property
    def json_value(self) -> float | None:
        return None if math.isinf(self.value_s) else float(self.value_s)

    def to_dict(self) -> dict[str, Any]:
        per_axis = None if self.per_axis is None else {
            k: (None if math.isinf(v) else float(v)) for k, v in self.per_axis.items()}
        return {"value_s": self.json_value, "infinite": math.isinf(self.value_s), "lower_bound": self.lower_bound,
                "label": self.label, "method": self.method, "crossing": self.crossing, "per_axis": per_axis}


def describe_margin(margin: dict[str, Any] | None, missing: str = "not computed") -> str:
    """One line for the CLI and the report from :meth:`ExactMargin.to_dict`: the value, and per axis."""
    if not margin:
        return missing
    if margin.get("infinite"):
        text = "infinite (no root ever crosses)"
    else:
        text = (">= " if margin.get("lower_bound") else "") + f"{margin['value_s']:.4g} s"
    axes = margin.get("per_axis") or {}
    bounded = set((margin.get("crossing") or {}).get("lower_bound_axes") or [])
    if axes:
        def one(k: str, v: float | None) -> str:
            return "infinite" if v is None else (">= " if k in bounded else "") + format(v, ".4g") + " s"

        text += " (" + ", ".join(f"{k} {one(k, v)}" for k, v in axes.items()) + ")"
    if "time budget" in margin.get("method", ""):
        text += "; " + margin["method"].split("; ", 1)[1]
    return text


def _label(loop: LoopDescription) -> str:
    parts = ["shared constant delay"]
    if loop.per_link:
        parts.append("the scenario's per-link delays are not one delay: this is the case where every link has it")
    if loop.hold_s:
        parts.append(f"continuous-time law (the {loop.hold_s:g} s sample-and-hold is not included)")
    if loop.lags is not None:
        parts.append("aircraft's identified response per axis (dead time on the own state too)")
    return "; ".join(parts)


def loop_margin(loop: LoopDescription) -> ExactMargin | None:
    """The exact constant-delay margin of the loop's own characteristic equation (module docstring);
    ``None`` when it is not computed (velocity_predict with the aircraft's lags)."""
    label = _label(loop)
    if loop.lags is None and loop.law != "velocity_predict":
        a0, a1 = loop_matrices(loop)
        pencil = consensus_pencil(loop.topology.adjacency, loop.alpha, loop.gamma)
        m, cr = first_crossing(a0, a1, pencil=pencil)
        crossing = None if cr is None else {"omega_rad_s": cr.omega, "axis": "all"}
        return ExactMargin(m, False, label, "crossing frequencies of the consensus pencil", crossing)
    if loop.lags is None:
        return _velocity_predict_margin(loop, label)
    if loop.law == "velocity_predict":
        return None
    return _aircraft_margin(loop, label)


def loop_matrices(loop: LoopDescription) -> tuple[np.ndarray, np.ndarray]:
    """``(A0, A1)`` of the double-integrator loop at tau = 0 of the delayed-matrix family (2n x 2n)."""
    from cosim.stability.error_system import error_system

    return error_system(loop.topology, loop.alpha, loop.gamma)


def _vp_blocks(loop: LoopDescription):
    from cosim.stability.error_system import invariant_subspaces

    g = loop.gamma
    out = []
    for sub in invariant_subspaces(loop.topology, loop.alpha):
        nb = sub.k.shape[0]
        eye, zero = np.eye(nb), np.zeros((nb, nb))
        a0 = np.block([[zero, eye], [-sub.k, -g * sub.k]])
        out.append((a0, sub.a))
    return out


def velocity_predict_abscissa(blocks, gamma: float, tau: float) -> float:
    """Rightmost root's real part of the velocity_predict loop at the constant delay tau (1/s)."""
    worst = -math.inf
    for a0, adj in blocks:
        nb = adj.shape[0]
        a1 = np.block([[np.zeros((nb, nb)), np.zeros((nb, nb))], [adj, (gamma + tau) * adj]])
        if tau == 0:
            worst = max(worst, float(np.max(np.linalg.eigvals(a0 + a1).real)))
        else:
            worst = max(worst, rightmost_roots(a0, a1, tau, count=1)[0]["real"])
    return worst


def _velocity_predict_margin(loop: LoopDescription, label: str) -> ExactMargin:
    blocks = _vp_blocks(loop)
    g = loop.gamma

    def stable(tau: float) -> bool:
        return velocity_predict_abscissa(blocks, g, tau) < 0

    method = f"sweep of the rightmost roots of det(sI - A0 - A1(tau) e^(-s tau)) in steps of {SWEEP_STEP_S:g} s"
    if not stable(0.0):
        return ExactMargin(0.0, False, label, method)
    prev = 0.0
    for tau in np.arange(SWEEP_STEP_S, SWEEP_CAP_S + 1e-9, SWEEP_STEP_S):
        if not stable(float(tau)):
            lo, hi = prev, float(tau)
            while hi - lo > 1e-6 * hi:
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if stable(mid) else (lo, mid)
            return ExactMargin(lo, False, label, method)
        prev = float(tau)
    return ExactMargin(SWEEP_CAP_S, True, label, method + f" (no crossing up to {SWEEP_CAP_S:g} s)")


def _frozen(system: DelaySystem) -> tuple[np.ndarray, np.ndarray, float, np.ndarray]:
    """``(A, A_own, theta, A_nb)`` of an aircraft-loop axis system (own channel optional)."""
    a = system.a
    own = np.zeros_like(a)
    theta = 0.0
    nb = None
    for ch in system.channels:
        if ch.name.startswith("own"):
            own, theta = ch.matrices[0], ch.h_min
        else:
            nb = ch.matrices[0]
    return a, own, theta, nb


def _axis_pencil(a: np.ndarray, own: np.ndarray, theta: float, nb: np.ndarray) -> Pencil:
    """``(jw I - A - Own e^{-jw theta}) v = z Nb v``: one axis's loop with its dead time ``theta`` on both terms."""
    eye = np.eye(a.shape[0])
    return Pencil(lambda ws: (1j * ws[:, None, None] * eye - a - own * np.exp(-1j * ws * theta)[:, None, None],
                              nb.astype(complex)))


def _aircraft_margin(loop: LoopDescription, label: str) -> ExactMargin:
    from dataclasses import replace

    # any constant network delay: only the matrices are read (a zero one would fold the neighbour term into A
    # when the dead time is zero too, and the pencil needs it apart)
    plain = replace(loop, hold_s=0.0, semantics="ideal", jitter_s=0.0, network_delay_s=1.0, constant_delay_s=1.0,
                    per_link=False, delay_rate=0.0)
    best, where = math.inf, None
    per_axis: dict[str, float] = {}
    for axis_blocks in plain.block_systems():
        axis = axis_blocks[0][0].label
        per_axis[axis] = math.inf
        for sys_, _t in axis_blocks:
            a, own, theta, nb = _frozen(sys_)
            # tau = 0: the loop with the dead time theta on both terms
            a_tot = own + nb
            abscissa = (float(np.max(np.linalg.eigvals(a + a_tot).real)) if theta == 0 else
                        rightmost_roots(a, a_tot, theta, count=1)[0]["real"])
            if abscissa >= 0:
                per_axis[axis] = 0.0
                return ExactMargin(0.0, False, label, "unstable without network delay", {"axis": axis}, per_axis)
            w_max = (np.linalg.norm(a, 2) + np.linalg.norm(own, 2) + np.linalg.norm(nb, 2)) * 1.01 + 1e-9
            for cr in _crossings_from(_axis_pencil(a, own, theta, nb), float(w_max), 3000):
                period = 2 * math.pi / cr.omega
                tau = cr.tau_s - theta
                while tau < 0:
                    tau += period
                per_axis[axis] = min(per_axis[axis], tau)
                if tau < best:
                    best, where = tau, {"omega_rad_s": float(cr.omega), "axis": axis}
    return ExactMargin(best, False, label, "crossing frequencies of the frequency-dependent pencil, per axis",
                       where, per_axis)


# ----- the consensus loop on its own (``cosim margin``) ---------------------------------------------------------


def consensus_margin(topology, alpha: float, gamma: float) -> dict[str, Any]:
    """Exact constant-delay margin of the compensated double-integrator loop via the ``n x n`` consensus pencil.

    Returns ``{"exact_margin_s": float | None (None = infinite), "crossing": {omega_rad_s, z_re, z_im} | None}``.
    """
    from cosim.stability.error_system import check_gains, error_system

    alpha, gamma = check_gains(alpha, gamma)
    a0, a1 = error_system(topology, alpha, gamma)
    pencil = consensus_pencil(topology.adjacency, alpha, gamma)
    margin, cr = first_crossing(a0, a1, pencil=pencil)
    crossing = None if cr is None else {"omega_rad_s": cr.omega, "z_re": cr.z.real, "z_im": cr.z.imag}
    return {"exact_margin_s": None if math.isinf(margin) else float(margin), "crossing": crossing}


def consensus_rightmost_roots(topology, alpha: float, gamma: float, tau: float, count: int = 3, blocks=None):
    """Rightmost characteristic roots (``Im >= 0``) for the constant delay ``tau`` (s), block by block
    (exact: the characteristic roots of the loop are the union of those of its invariant blocks)."""
    from cosim.stability.error_system import check_gains, symmetry_blocks

    alpha, gamma = check_gains(alpha, gamma)
    blocks = blocks if blocks is not None else symmetry_blocks(topology, alpha, gamma)
    roots = []
    for blk in blocks:
        roots += rightmost_roots(blk.a, blk.ad, tau, count)
    roots.sort(key=lambda r: -r["real"])
    return roots[:count]
