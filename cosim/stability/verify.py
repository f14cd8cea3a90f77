"""Independent numpy re-verification of LMI certificates.

A solver's status is never a certificate. Each function here takes the decision variables a solver
returned and rebuilds the conditions from the criterion's definition with code written separately from
the cvxpy constructions (:mod:`cosim.stability.jensen`, :mod:`cosim.stability.lmi`): the bound on the
functional's derivative is assembled as a sum of ``L' M L`` over explicit row operators ``L`` (matrices that
pick signals out of the stacked vector zeta), then every positive matrix is checked to have
``min eig > margin * max(1, |M|)`` and every negative one ``max eig < -margin * max(1, |M|)``.

Returns ``(ok, worst)``: ``worst`` is the smallest signed slack found (> 0 when every condition holds).
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from cosim.stability.loop import DelaySystem

#: eigenvalue margin relative to max(1, |matrix|)
VERIFY_MARGIN = 1e-9


def _sym(m: np.ndarray) -> np.ndarray:
    return 0.5 * (m + m.T)


def _slack(mat: np.ndarray, sign: float) -> tuple[bool, float]:
    mat = _sym(np.asarray(mat, dtype=float))
    if not np.all(np.isfinite(mat)):
        return False, -math.inf
    worst = float(np.min(sign * np.linalg.eigvalsh(mat)))
    return worst > VERIFY_MARGIN * max(1.0, float(np.max(np.abs(mat)))), worst


def _check(positive: list[np.ndarray], negative: list[np.ndarray]) -> tuple[bool, float]:
    ok, worst = True, math.inf
    for sign, mats in ((1.0, positive), (-1.0, negative)):
        for m in mats:
            good, slack = _slack(m, sign)
            ok &= good
            worst = min(worst, slack)
    return bool(ok), worst


def _values_ok(values: dict[str, np.ndarray], needed: dict[str, tuple[int, bool]]) -> dict[str, np.ndarray] | None:
    out = {}
    for name, (size, symmetric) in needed.items():
        if name not in values:
            return None
        m = np.asarray(values[name], dtype=float)
        if m.shape != (size, size) or not np.all(np.isfinite(m)):
            return None
        out[name] = _sym(m) if symmetric else m
    return out


# ----- multi-channel Jensen + reciprocally convex -------------------------------------------------------------


def _signals(system: DelaySystem) -> tuple[int, dict]:
    """zeta's layout, built here from the system alone: returns (size, sample positions).

    Samples: x(t) at offset 0; one per distinct (output matrix, fixed delay) pair; one per channel with a
    variable delay. ``ids[(k, "lo"|"hi"|"var")]`` -> (offset, rows)."""
    offset = system.size
    ids: dict[tuple[int, str], tuple[int, int]] = {}
    seen: list[tuple[np.ndarray, float, int]] = []
    for k, ch in enumerate(system.channels):
        r = ch.c.shape[0]
        for tag, h in (("lo", ch.h_min), ("hi", ch.h_max)):
            if h == 0.0:
                continue
            hit = next((off for c, hh, off in seen if hh == h and c.shape == ch.c.shape and np.array_equal(c, ch.c)),
                       None)
            if hit is None:
                seen.append((ch.c, h, offset))
                hit = offset
                offset += r
            ids[(k, tag)] = (hit, r)
        if ch.h_min != ch.h_max:
            ids[(k, "var")] = (offset, r)
            offset += r
    return offset, ids


def _pick(total: int, start: int, rows: int) -> np.ndarray:
    e = np.zeros((rows, total))
    e[:, start:start + rows] = np.eye(rows)
    return e


def jensen_matrices(system: DelaySystem, values: dict[str, np.ndarray], decay_rate: float = 0.0,
                    inputs: np.ndarray | None = None):
    """The positive and negative matrices of the Jensen certificate for ``values`` (one Phi per vertex).

    ``inputs`` ``(m, p)``: a further signal w in x' (``x' = ... + inputs w``), appended to zeta after the
    samples of :func:`_signals` (its last p entries); Phi then bounds V' for every w.
    """
    total, ids = _signals(system)
    m = system.size
    extra = 0 if inputs is None else inputs.shape[1]
    total += extra
    ex = _pick(total, 0, m)
    positive = [values["P"]]
    delayed = []
    for k, ch in enumerate(system.channels):
        key = (k, "hi") if ch.h_min == ch.h_max else (k, "var")
        delayed.append(_pick(total, *ids[key]))
        for name in ("S0", "R0", "S1", "R1", "Q"):
            if f"{name}_{k}" in values:
                positive.append(values[f"{name}_{k}"])
        if f"X_{k}" in values:
            r1, x = values[f"R1_{k}"], values[f"X_{k}"]
            positive.append(np.block([[r1, x], [x.T, r1]]))
    # vertex lists per channel (B scaled by e^{lambda h} at both ends of the interval)
    choices = []
    for ch in system.channels:
        scales = {1.0} if decay_rate == 0 else {math.exp(decay_rate * ch.h_min), math.exp(decay_rate * ch.h_max)}
        choices.append([s * b for b in ch.b_vertices for s in sorted(scales)])
    negative = []
    a = system.a + decay_rate * np.eye(m)
    for combo in itertools.product(*choices):
        gmat = a @ ex + sum(b @ e for b, e in zip(combo, delayed, strict=True))  # x' = gmat zeta
        if extra:
            gmat = gmat + inputs @ _pick(total, total - extra, extra)
        phi = ex.T @ values["P"] @ gmat
        phi = phi + phi.T
        for k, ch in enumerate(system.channels):
            y_now = ch.c @ ex
            y_dot = ch.c @ gmat
            y_lo = y_now if ch.h_min == 0 else _pick(total, *ids[(k, "lo")])
            y_hi = _pick(total, *ids[(k, "hi")])
            if ch.h_min == ch.h_max:  # constant delay: Jensen on [t - h, t]
                s0, r0 = values[f"S0_{k}"], values[f"R0_{k}"]
                phi += y_now.T @ s0 @ y_now - y_hi.T @ s0 @ y_hi + ch.h_max ** 2 * y_dot.T @ r0 @ y_dot
                phi -= (y_now - y_hi).T @ r0 @ (y_now - y_hi)
                continue
            if ch.h_min > 0:
                s0, r0 = values[f"S0_{k}"], values[f"R0_{k}"]
                phi += y_now.T @ s0 @ y_now - y_lo.T @ s0 @ y_lo + ch.h_min ** 2 * y_dot.T @ r0 @ y_dot
                phi -= (y_now - y_lo).T @ r0 @ (y_now - y_lo)
            y_var = _pick(total, *ids[(k, "var")])
            s1, r1, x = values[f"S1_{k}"], values[f"R1_{k}"], values[f"X_{k}"]
            width = ch.h_max - ch.h_min
            phi += y_lo.T @ s1 @ y_lo - y_hi.T @ s1 @ y_hi + width ** 2 * y_dot.T @ r1 @ y_dot
            w = np.vstack([y_lo - y_var, y_var - y_hi])
            phi -= w.T @ np.block([[r1, x], [x.T, r1]]) @ w
            if ch.rate is not None:
                q = values[f"Q_{k}"]
                phi += y_now.T @ q @ y_now - (1.0 - ch.rate) * y_var.T @ q @ y_var
        negative.append(phi)
    return positive, negative


def verify_jensen(system: DelaySystem, values: dict[str, np.ndarray], decay_rate: float = 0.0) -> tuple[bool, float]:
    """Check a multi-channel Jensen certificate (:mod:`cosim.stability.jensen`) in numpy."""
    from cosim.stability.jensen import variable_shapes

    vals = _values_ok(values, variable_shapes(system))
    if vals is None:
        return False, -math.inf
    return _check(*jensen_matrices(system, vals, decay_rate))


# ----- single-channel criteria (the paper's LMI, delay-independent, Wirtinger) --------------------------------


def single_channel_matrices(criterion: str, a: np.ndarray, ad: np.ndarray, d: float, rho: float | None,
                            values: dict[str, np.ndarray]):
    """The conditions of the single-delay criteria of :mod:`cosim.stability.lmi` for ``x' = a x + ad x(t - tau)``,
    rebuilt from their definitions. ``rho=None``: the rate-free version (no Q term; Wirtinger only)."""
    m = a.shape[0]
    eye = np.eye(m)
    if criterion == "delay_independent":
        p, q = values["P"], values["Q"]
        # V = x'Px + int_{t-tau}^t x'Qx:  V' = [x; xd]' Phi [x; xd]
        ex, ed = np.hstack([eye, 0 * eye]), np.hstack([0 * eye, eye])
        xdot = a @ ex + ad @ ed
        phi = ex.T @ p @ xdot + xdot.T @ p @ ex + ex.T @ q @ ex - (1 - rho) * ed.T @ q @ ed
        return [p, q], [phi]
    if criterion == "paper":
        w, q, r = values["W"], values["Q"], values["R"]
        e, f = a + ad, -ad
        phi22 = (1 - rho) * q - d * f.T @ r @ f + (1 - rho) / d * r
        top = np.hstack([e.T @ w + w @ e + rho * q + d * e.T @ r @ e, w @ f + (1 - rho) * q + d * e.T @ r @ f])
        bottom = np.hstack([(w @ f + (1 - rho) * q + d * e.T @ r @ f).T, -phi22])
        return [w, q, r, phi22], [np.vstack([top, bottom])]
    if criterion == "wirtinger":
        return _wirtinger(a, ad, d, rho, values)
    if criterion == "wirtinger_constant":
        return _wirtinger_constant(a, ad, d, values)
    raise ValueError(f"no independent verifier for {criterion!r}")


def _wirtinger(a, ad, d, rho, values):
    """Seuret & Gouaisbaut (2013), time-varying delay, with the reciprocally convex combination.

    zeta = [x, x(t-tau), x(t-d), (1/tau) int_{t-tau}^t x, (1/(d-tau)) int_{t-d}^{t-tau} x];
    V = [x; int_{t-d}^t x]' P [...] + int_{t-d}^t x'Sx + int_{t-tau}^t x'Qx + d int int x''Rx'."""
    m = a.shape[0]
    p, s, r, x = values["P"], values["S"], values["R"], values["X"]
    sel = [_pick(5 * m, i * m, m) for i in range(5)]
    z0, zt, zd, m1, m2 = sel
    xdot = a @ z0 + ad @ zt
    deriv_int = z0 - zd  # d/dt int_{t-d}^t x
    rt = np.block([[r, 0 * r], [0 * r, 3 * r]])
    w = np.vstack([z0 - zt, z0 + zt - 2 * m1, zt - zd, zt + zd - 2 * m2])
    rcc = np.block([[rt, x], [x.T, rt]])
    common = z0.T @ s @ z0 - zd.T @ s @ zd + d * d * xdot.T @ r @ xdot - w.T @ rcc @ w
    if rho is not None:
        q = values["Q"]
        common = common + z0.T @ q @ z0 - (1 - rho) * zt.T @ q @ zt
    negative = []
    for tau in (0.0, d):
        state = np.vstack([z0, tau * m1 + (d - tau) * m2])  # [x; int_{t-d}^t x]
        state_dot = np.vstack([xdot, deriv_int])
        he = state.T @ p @ state_dot
        negative.append(he + he.T + common)
    positive = [p, s, r, rcc] + ([values["Q"]] if rho is not None else [])
    return positive, negative


def _wirtinger_constant(a, ad, d, values):
    """Seuret & Gouaisbaut (2013), constant delay d: zeta = [x, x(t-d), (1/d) int_{t-d}^t x]."""
    m = a.shape[0]
    p, s, r = values["P"], values["S"], values["R"]
    z0, zd, mean = (_pick(3 * m, i * m, m) for i in range(3))
    xdot = a @ z0 + ad @ zd
    state, state_dot = np.vstack([z0, d * mean]), np.vstack([xdot, z0 - zd])
    he = state.T @ p @ state_dot
    w = np.vstack([z0 - zd, z0 + zd - 2 * mean])
    phi = he + he.T + z0.T @ s @ z0 - zd.T @ s @ zd + d * d * xdot.T @ r @ xdot
    phi -= w.T @ np.block([[r, 0 * r], [0 * r, 3 * r]]) @ w
    return [p, s, r], [phi]


def verify_single(criterion: str, a: np.ndarray, ad_vertices: list[np.ndarray], d: float, rho: float | None,
                  values: dict[str, np.ndarray]) -> tuple[bool, float]:
    """Check a single-channel certificate at every vertex of the delayed matrix (independent code)."""
    m = a.shape[0]
    need = {"delay_independent": {"P": (m, True), "Q": (m, True)},
            "paper": {"W": (m, True), "Q": (m, True), "R": (m, True)},
            "wirtinger": {"P": (2 * m, True), "S": (m, True), "R": (m, True), "X": (2 * m, False),
                          **({"Q": (m, True)} if rho is not None else {})},
            "wirtinger_constant": {"P": (2 * m, True), "S": (m, True), "R": (m, True)}}[criterion]
    vals = _values_ok(values, need)
    if vals is None:
        return False, -math.inf
    positive, negative = None, []
    for ad in ad_vertices:
        pos, neg = single_channel_matrices(criterion, np.asarray(a, float), np.asarray(ad, float), d, rho, vals)
        positive = pos
        negative += neg
    return _check(positive, negative)
