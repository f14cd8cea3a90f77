r"""The delayed consensus loop under acceleration saturation, and its region-of-attraction LMI.

The aircraft cannot realise any virtual acceleration: guidance clips each agent's command to a box per path
axis (:class:`cosim.pointmass.PointMassEnvelope`), and the point-mass model does the same. This module
writes the loop of any :class:`~cosim.stability.loop.LoopDescription` it can (the reference's double
integrators, or the aircraft's loop with its identified lags and dead times, the law's hold, packets,
per-link delays) with the saturation made explicit, and certifies ellipsoidal regions of attraction of it.

Loop. Per axis :meth:`LoopDescription.systems` gives ``x' = A x + sum_c B_c y_c(t - tau_c)`` (the
multi-channel form of :mod:`cosim.stability.jensen`). Every law term enters through the command's input
matrix B (``b (x) I_n``: the lag's input, or p' for double integrators), so ``A = A_f + B K0`` (K0 the
law's undelayed part, zero when the law is held or the aircraft has a dead time) and ``B_c = B K_c``
(:func:`saturated_axes` factors them and checks the factorisation). The command is
``v = K0 x + sum_c K_c y_c(t - tau_c)``, the realised one ``u = sat(v) = v - psi(v)``, clipped per agent to
[-u0, u0] (psi the dead zone)::

    x' = A x + sum_c B_c y_c(t - tau_c) - B psi(v).

A delayed clip is the clip of a delayed command (the clip is static), so a dead time of the aircraft only
delays the channels.

Generalised sector condition (Tarbouriech, Garcia, Gomes da Silva, Queinnec, *Stability and Stabilization
of Linear Systems with Saturating Actuators*, Springer 2011, Lemma 1.6): for any w with
``|v_i - w_i| <= u0`` and any diagonal T > 0, ``psi(v)' T (psi(v) - w) <= 0``. Here w is v with the gain
of one term, the *sector term* (the undelayed K0 x if the law has one, else the least-delayed channel: the
own state), replaced by a free G; the condition then holds wherever ``|(K_s - G)_i s| <= u0`` for that
term's sample s alone.

Functional: the multi-channel Jensen + reciprocally convex functional of :mod:`cosim.stability.jensen`
(one group of terms per channel, on its output), with zeta extended by psi:
``V' - 2 psi'T(psi - w) <= zeta' Phi zeta``. The certificate is ``Phi <= -eps diag(P, c I, T)``, the
functional's matrices positive, and the inclusion: every state x with x'Px <= 1 gives
``|((K_s - G) C_s)_i x| <= u0`` (C_s = I for the undelayed term), one LMI per agent:
``[[P, c_i'], [c_i, u0^2]] >= 0`` with ``c_i = ((K_s - G) C_s)_i``.

Why it is a region of attraction: if V(0) <= 1 and every point of the initial history satisfies
x(s)'Px(s) <= 1, then while the sector condition holds V decreases, so x(t)'Px(t) <= V(t) <= 1, and the
sector term's sample is either a history point or an earlier state, both in the ellipsoid: the sector
condition keeps holding, V' < 0 for every t and x -> 0. The initial history phi (over the longest delay H)
is covered when ``max(V(phi), max_s phi(s)'P phi(s)) <= 1``.

Initial history (``initial.history``): ``constant`` (x(s) = x0) or ``moving`` (straight flight,
x(s) = (I + s E) x0 with E the free motion q' = p: the lag states and the realised accelerations are zero).
Both give V(phi) in closed form, linear in the decision variables (:func:`history_value`); a channel's
``int_{t - tau}^t y'Qy`` is bounded by its integral over the longest delay. The LMI minimises
``max(V(phi), x0'Px0, x(-H)'Px(-H))`` (x'Px along the history is convex in s, so its ends bound it), so it
maximises the fraction of the scenario's initial error that is certified (the largest s with s x0 covered
is ``1 / sqrt(max(...))``, the bound being homogeneous of degree 2 in the history).

The sector multiplier T = tau_s I times the gain G is bilinear; with Z = T G the LMI is linear for a fixed
tau_s (searched by :func:`cosim.stability.region.solve_region`). The problem is homogeneous: a box scaled by
c gives every matrix / c^2 (the ellipsoid scaled by c), so it is solved in units of the box and of |x0|
(the solver's absolute tolerances then mean the same for every box) and its values are scaled back before
the verification, which works in SI units.

Outputs are reduced agent by agent to the rank of the delayed terms (:func:`cosim.stability.jensen.
reduce_outputs`: the functional's delay terms act on q_j + gamma p_j instead of the whole state), a
particular functional of the same dynamics and a smaller LMI.

Not covered (``not_applicable`` with the reason): the velocity-predict law (its delayed matrix varies) and
the literal law (a bounded input), a delay with no deterministic bound (packet losses with no bound on
consecutive losses), an accelerating reference; the speed envelope is not modelled. A solver status is never
a certificate: the values are re-checked by :func:`verify_region`, written separately (Phi assembled by
:func:`cosim.stability.verify.jensen_matrices` from selection matrices plus the sector term, the inclusion
checked as the exact support-function bound, not the LMI).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np

from cosim import interrupts
from cosim.stability.loop import DelaySystem, LoopDescription

#: strictness of the derivative bound relative to the functional's own blocks
EPS_DECAY = 1e-4
#: strictness of P > 0 and of the functional's matrices relative to trace(P) / m
EPS_POS = 1e-7
#: the inclusion LMI is imposed with this share of u0^2 (the verifier checks the exact bound with u0)
INCLUSION_SHRINK = 1.0 - 1e-6
#: eigenvalue margin relative to |matrix| (the problem is homogeneous: a scale-free margin, far above the
#: rounding error of the eigenvalues, ~1e-16 |matrix|)
VERIFY_MARGIN = 1e-9
#: relative accuracy of the factorisations B_c = B K_c and A - A_f = B K0
FACTOR_TOL = 1e-9


@dataclass(frozen=True)
class SaturatedAxis:
    """One axis of the saturated loop (module docstring).

    Attributes
    ----------
    system : DelaySystem
        The linear loop ``x' = A x + sum_c B_c y_c(t - tau_c)``, outputs reduced; state ``(m,)``,
        component-major (all agents' q, then p, then the lag states).
    b : ndarray
        ``(m, n)`` input matrix of the realised commands.
    k0 : ndarray
        ``(n, m)`` the law's undelayed part (zeros when every term is delayed).
    k_delayed : tuple of ndarray
        ``(n, r_c)`` the law's gain on each channel's output.
    kinematics : ndarray
        ``(m, m)`` E, the free motion of straight flight (q' = p).
    sector : int
        The sector term: -1 for K0 x, else the channel index.
    name : str
        The axis (``along``, ``cross``, ``vertical``).
    """

    system: DelaySystem
    b: np.ndarray
    k0: np.ndarray
    k_delayed: tuple[np.ndarray, ...]
    kinematics: np.ndarray
    sector: int
    name: str = "along"

    @property
    def m(self) -> int:
        return self.system.size

    @property
    def n(self) -> int:
        return self.b.shape[1]

    @property
    def history_s(self) -> float:
        """H, the longest delay: the initial history the certificate needs (s)."""
        return max((ch.h_max for ch in self.system.channels), default=0.0)

    def sector_gain(self) -> tuple[np.ndarray, np.ndarray]:
        """``(K_s, C_s)`` of the sector term: its gain ``(n, r)`` and its output matrix ``(r, m)``."""
        if self.sector < 0:
            return self.k0, np.eye(self.m)
        return self.k_delayed[self.sector], self.system.channels[self.sector].c


def applicability(loop: LoopDescription) -> str | None:
    """Why the region certificate cannot describe ``loop`` (``None`` when it can)."""
    if loop.law != "compensated":
        return f"the {loop.law} law is not covered (compensated law only)"
    if loop.effective_max_delay_s is None:
        return "the delay has no deterministic bound (packet losses with no bound on consecutive losses)"
    return None


def _factor(b: np.ndarray, mat: np.ndarray, what: str) -> np.ndarray:
    """K with ``b K = mat`` (checked: every law term must enter through the command)."""
    k = np.linalg.lstsq(b, mat, rcond=None)[0]
    scale = max(1.0, float(np.abs(mat).max(initial=0.0)))
    if float(np.abs(b @ k - mat).max(initial=0.0)) > FACTOR_TOL * scale:
        raise ValueError(f"{what} does not enter through the command's input matrix")
    return k


def saturated_axes(loop: LoopDescription) -> list[SaturatedAxis]:
    """The saturated system of each of the loop's axes (one when the axes are identical)."""
    from cosim.stability.jensen import reduce_outputs

    n = loop.n
    out = []
    for axis, system in zip(loop.axes, loop.systems(), strict=True):
        f, b_local, _f_own, _f_nb, _theta = loop.local_model(axis)
        c = f.shape[0]
        b = np.kron(b_local[:, None], np.eye(n))
        k0 = _factor(b, system.a - np.kron(f, np.eye(n)), "the undelayed law")
        if any(len(ch.b_vertices) != 1 for ch in system.channels):
            raise ValueError("a channel with a varying matrix (velocity_predict) is not covered")
        reduced, _labels = reduce_outputs(system, np.tile(np.arange(n), c))
        # a channel with no delayed terms (a lone agent's neighbours) reduces to no output: it adds nothing
        reduced = reduced.with_channels(tuple(ch for ch in reduced.channels if ch.c.shape[0] > 0))
        ks = tuple(_factor(b, ch.b_vertices[0], f"channel {ch.name!r}") for ch in reduced.channels)
        if np.any(k0 != 0) or not reduced.channels:
            sector = -1
        else:
            sector = min(range(len(reduced.channels)), key=lambda k: (reduced.channels[k].h_max, k))
        kin = np.zeros((c, c))
        kin[0, 1] = 1.0
        out.append(SaturatedAxis(reduced, b, k0, ks, np.kron(kin, np.eye(n)), sector, axis))
    return out


def pad_error(axis: SaturatedAxis, x0: np.ndarray) -> np.ndarray:
    """The axis state ``(m,)`` of an initial error ``(2n,)`` (qbar, pbar): lag states zero."""
    out = np.zeros(axis.m)
    x0 = np.asarray(x0, dtype=float)
    out[:x0.size] = x0
    return out


# ----- the initial history in the functional -------------------------------------------------------------------


def _poly(y0, e, mat, lo: float, hi: float):
    """``int_{-hi}^{-lo} (y0 + s e)' M (y0 + s e) ds`` (M numpy or cvxpy; y0, e constant)."""
    s1 = (lo * lo - hi * hi) / 2.0
    s2 = (hi ** 3 - lo ** 3) / 3.0
    return (hi - lo) * (y0 @ mat @ y0) + 2.0 * s1 * (y0 @ mat @ e) + s2 * (e @ mat @ e)


def history_value(axis: SaturatedAxis, values: dict, x0: np.ndarray, history: str):
    """V(phi) of the initial history from x0 ``(m,)``: numpy values give a float, cvxpy variables an affine
    expression. The history is x(s) = x0 (``constant``) or (I + s E) x0 (``moving``) for s in [-H, 0]."""
    e_x = axis.kinematics @ x0 if history == "moving" else np.zeros(axis.m)
    total = x0 @ values["P"] @ x0
    for k, ch in enumerate(axis.system.channels):
        y0, e = ch.c @ x0, ch.c @ e_x
        h0 = ch.h_max if ch.constant else ch.h_min
        if f"S0_{k}" in values:  # [t - h0, t]
            total = total + _poly(y0, e, values[f"S0_{k}"], 0.0, h0) + h0 ** 3 / 2.0 * (e @ values[f"R0_{k}"] @ e)
        if f"S1_{k}" in values:  # [t - h_max, t - h_min]
            lo, hi = ch.h_min, ch.h_max
            total = total + _poly(y0, e, values[f"S1_{k}"], lo, hi)
            total = total + (hi - lo) * (hi * hi - lo * lo) / 2.0 * (e @ values[f"R1_{k}"] @ e)
        if f"Q_{k}" in values:  # int_{t - tau}^t y'Qy <= its integral over [t - h_max, t] (Q >= 0)
            total = total + _poly(y0, e, values[f"Q_{k}"], 0.0, ch.h_max)
    return total


def history_far(axis: SaturatedAxis, x0: np.ndarray, history: str) -> np.ndarray:
    """x(-H), the history's far end ``(m,)``."""
    return x0 - axis.history_s * (axis.kinematics @ x0) if history == "moving" else np.asarray(x0, dtype=float)


def history_measure(axis: SaturatedAxis, values: dict[str, np.ndarray], x0: np.ndarray,
                    history: str) -> tuple[float, float]:
    """``(V(phi), max_s phi(s)' P phi(s))`` of the initial history from x0 ``(m,)``; covered when both <= 1."""
    x0 = np.asarray(x0, dtype=float)
    p = values["P"]
    far = history_far(axis, x0, history)
    return float(history_value(axis, values, x0, history)), float(max(x0 @ p @ x0, far @ p @ far))


def covered_fraction(v_initial: float, peak: float) -> float:
    """The largest s such that s x0 is covered: ``1 / sqrt(max(V, peak))`` (inf for a zero error)."""
    worst = max(v_initial, peak)
    return math.inf if worst <= 0 else 1.0 / math.sqrt(worst)


# ----- the LMI (cvxpy + Clarabel) -----------------------------------------------------------------------------


class RegionProblem:
    """The LMI for one axis and the direction of the initial error, in units of the box (u0 = 1) and of |x0|,
    with tau_s (and 1 / tau_s) as parameters: built once, solved along the search of tau_s."""

    def __init__(self, axis: SaturatedAxis, x0: np.ndarray, history: str):
        import cvxpy as cp

        from cosim.stability.jensen import _Layout, _reciprocal_blocks, variable_shapes

        system, m, n = axis.system, axis.m, axis.n
        self.axis = axis
        self.tau = cp.Parameter(pos=True, name="tau")
        self.inv_tau = cp.Parameter(pos=True, name="inv_tau")
        shapes = variable_shapes(system)
        v = {k: cp.Variable((s, s), symmetric=sym, name=k) for k, (s, sym) in shapes.items()}
        k_s, c_s = axis.sector_gain()
        v["Z"] = cp.Variable(k_s.shape, name="Z")
        self.v, self.shapes = v, shapes
        pos = EPS_POS * cp.trace(v["P"]) / m
        cons = [v[k] >> pos * np.eye(s) for k, (s, sym) in shapes.items() if sym]
        cons += [rc >> pos * np.eye(rc.shape[0]) for rc in _reciprocal_blocks(system, v, {}, "full")]
        lay = _Layout(system)
        psi = lay._add(("psi",), n)
        cons.append(self._phi(lay, psi) + EPS_DECAY * self._strict(lay, psi) << 0)
        cons += self._inclusion(k_s, c_s)
        x0 = np.asarray(x0, dtype=float)
        x0 = x0 / max(np.linalg.norm(x0), 1e-300)
        r = cp.Variable(name="r")
        if np.linalg.norm(x0) == 0:  # nothing to cover: the largest ellipsoid on average
            objective = cp.trace(v["P"])
        else:
            far = history_far(axis, x0, history)
            cons += [r >= history_value(axis, v, x0, history), r >= x0 @ v["P"] @ x0, r >= far @ v["P"] @ far]
            objective = r
        with warnings.catch_warnings():  # cvxpy's advice on compile speed for many-channel LMIs: not for users
            warnings.filterwarnings("ignore", message=".*too many subexpressions.*")
            self.problem = cp.Problem(cp.Minimize(objective), cons)

    def _phi(self, lay, psi: int):
        """Phi of the module docstring, symmetrised: the Jensen terms with psi in x', plus the sector term."""
        from cosim.stability.jensen import _phi_blocks

        axis, v = self.axis, self.v
        system = axis.system
        sector_block = 0 if axis.sector < 0 else lay.delayed_block(axis.sector, system.channels[axis.sector])
        extra = [(psi, psi, -2.0 * self.tau * np.eye(axis.n))]
        terms = [(sector_block, v["Z"])]  # K0 is zero unless it is the sector term (saturated_axes)
        for k, ch in enumerate(system.channels):
            if k != axis.sector:
                terms.append((lay.delayed_block(k, ch), self.tau * axis.k_delayed[k]))
        for blk, mat in terms:  # +2 psi' T w, w the law with G on the sector term
            extra += [(psi, blk, mat), (blk, psi, mat.T)]
        phi = _phi_blocks(system, lay, system.a, [ch.b_vertices[0] for ch in system.channels], v,
                          inputs=((psi, -axis.b),), extra=tuple(extra))
        return 0.5 * (phi + phi.T)

    def _strict(self, lay, psi: int):
        """diag(P, trace(P)/m I on the delayed samples, tau I on psi): the strictness of Phi < 0."""
        import cvxpy as cp

        v, m = self.v, self.axis.m
        sizes = [s for _n, s in lay.blocks]
        diag = [v["P"]] + [cp.trace(v["P"]) / m * np.eye(s) for s in sizes[1:psi]] + [self.tau * np.eye(sizes[psi])]
        return cp.bmat([[diag[i] if i == j else np.zeros((sizes[i], sizes[j])) for j in range(len(sizes))]
                        for i in range(len(sizes))])

    def _inclusion(self, k_s: np.ndarray, c_s: np.ndarray) -> list:
        import cvxpy as cp

        rows = (k_s - self.inv_tau * self.v["Z"]) @ c_s
        bound = np.array([[INCLUSION_SHRINK]])
        return [cp.bmat([[self.v["P"], rows[i:i + 1].T], [rows[i:i + 1], bound]]) >> 0 for i in range(self.axis.n)]

    def solve(self, tau: float, u0: float) -> tuple[float, dict[str, np.ndarray]]:
        """Solve at the unit box with tau_s = ``tau``; the values for the box [-u0, u0]: every matrix / u0^2."""
        import cvxpy as cp

        self.tau.value, self.inv_tau.value = tau, 1.0 / tau
        try:
            with warnings.catch_warnings():  # inaccurate solutions are judged by the verification
                warnings.simplefilter("ignore")
                self.problem.solve(solver=cp.CLARABEL)
        except cp.error.SolverError:
            interrupts.check()  # a Ctrl-C Clarabel swallowed (cosim.interrupts)
            return math.inf, {}
        interrupts.check()
        if self.problem.status not in ("optimal", "optimal_inaccurate") or self.problem.value is None:
            return math.inf, {}
        if any(var.value is None for var in self.v.values()):
            return math.inf, {}
        scale = 1.0 / (u0 * u0)
        values = {k: scale * np.array(var.value, dtype=float) for k, var in self.v.items()}
        values["T"] = scale * tau * np.eye(self.axis.n)
        return float(self.problem.value), values


# ----- independent verification (numpy) ----------------------------------------------------------------------


def region_matrices(axis: SaturatedAxis, values: dict[str, np.ndarray]):
    """``(positive, negative)`` matrices of the certificate: the Jensen bound of V' with psi in x'
    (:func:`cosim.stability.verify.jensen_matrices`, its own sample layout) plus ``-2 psi'T(psi - w)``
    assembled here from selection matrices."""
    from cosim.stability.verify import _pick, _signals, jensen_matrices

    system, n = axis.system, axis.n
    positive, negative = jensen_matrices(system, values, inputs=-axis.b)
    total, ids = _signals(system)
    total += n
    psi = _pick(total, total - n, n)
    t = values["T"]
    g = np.linalg.solve(t, values["Z"])
    samples = [_pick(total, *ids[(k, "hi") if ch.constant else (k, "var")]) for k, ch in enumerate(system.channels)]
    w = (g if axis.sector < 0 else axis.k0) @ _pick(total, 0, axis.m)
    for k, sample in enumerate(samples):
        w = w + (g if k == axis.sector else axis.k_delayed[k]) @ sample
    sector = psi.T @ t @ (psi - w)
    phi = negative[0] - sector - sector.T
    return [*positive, t], [phi]


def inclusion_slack(axis: SaturatedAxis, values: dict[str, np.ndarray], u0: float) -> np.ndarray:
    """Per agent ``u0 - max |((K_s - G) C_s)_i x|`` over x in {x'Px <= 1} (the exact support function
    ``|c_i|_{P^-1}``); >= 0 means the sector condition holds on the ellipsoid."""
    k_s, c_s = axis.sector_gain()
    rows = (k_s - np.linalg.solve(values["T"], values["Z"])) @ c_s
    p_inv = np.linalg.inv(values["P"])
    return u0 - np.sqrt(np.einsum("ij,jk,ik->i", rows, p_inv, rows))


def verify_region(axis: SaturatedAxis, values: dict[str, np.ndarray], u0: float) -> tuple[bool, float]:
    """Check a region certificate in numpy: ``(ok, worst slack)``."""
    from cosim.stability.jensen import variable_shapes

    shapes = variable_shapes(axis.system)
    need = {**{k: s for k, (s, _sym) in shapes.items()}, "T": axis.n}
    k_s, _c_s = axis.sector_gain()
    if any(k not in values or np.shape(values[k]) != (s, s) for k, s in need.items()):
        return False, -math.inf
    if np.shape(values.get("Z")) != k_s.shape:
        return False, -math.inf
    if not all(np.all(np.isfinite(values[k])) for k in (*need, "Z")):
        return False, -math.inf
    vals = {k: (0.5 * (values[k] + values[k].T) if k == "T" or shapes.get(k, (0, False))[1] else values[k])
            for k in (*need, "Z")}
    t = np.diag(vals["T"])
    if np.any(t <= 0) or np.max(np.abs(vals["T"] - np.diag(t))) > 0:
        return False, -math.inf  # the multiplier must be diagonal positive
    ok, worst = True, math.inf
    positive, negative = region_matrices(axis, vals)
    for sign, mats in ((1.0, positive), (-1.0, negative)):
        for mat in mats:
            mat = 0.5 * (mat + mat.T)
            slack = float(np.min(sign * np.linalg.eigvalsh(mat)))
            ok &= slack > VERIFY_MARGIN * float(np.max(np.abs(mat)))
            worst = min(worst, slack)
    if ok:
        inc = float(np.min(inclusion_slack(axis, vals, u0)))
        ok &= inc >= 0
        worst = min(worst, inc)
    return bool(ok), worst


def describe_axis(axis: SaturatedAxis) -> dict[str, Any]:
    """What the LMI is made of (for the ``search`` block): its size and the sector term."""
    from cosim.stability.jensen import lmi_dimension

    name = "the undelayed law" if axis.sector < 0 else axis.system.channels[axis.sector].name
    return {"states": axis.m, "channels": len(axis.system.channels), "history_s": axis.history_s,
            "lmi_dimension": lmi_dimension(axis.system) + axis.n, "sector_term": name}
