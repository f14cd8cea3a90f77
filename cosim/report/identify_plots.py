"""The figure of an identification (:mod:`cosim.flight.identify`): measured against fitted responses.

One row per acceleration axis (along-track, cross-track, vertical up). Left: 10 s of the fit data (the
multisine), right: the validation data (the 1-2-1 pulses) the models never saw. Each panel shows the
command (grey), the realised acceleration (black, the finite difference of the recorded velocity) and
every fitted model's prediction from the command alone (the selected one solid, the others dashed).
An axis with a surface authority (:mod:`cosim.flight.authority`) gets a row more: its validation reversals
against the linear and the limited response (left), and the authority's schedule on airspeed (right).
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from cosim.flight.identify import AXES, Identification
from cosim.report.plots import _new_figure

#: Length of the fit excerpt (s) and its offset from the start of the fit window (past the taper).
FIT_EXCERPT_S, FIT_OFFSET_S = 10.0, 4.0
_MODEL_COLOURS = {"fopdt": "tab:blue", "sopdt": "tab:orange", "sopdt_zero": "tab:green", "linear": "tab:blue",
                  "limited": "tab:red"}
_LABELS = {"along": "along-track", "cross": "cross-track", "vertical": "vertical (up)"}


def _panel(ax, t, command, realised, predictions: dict[str, tuple[str, np.ndarray]], selected: str,
           window: np.ndarray) -> None:
    ax.plot(t[window], command[window], color="0.6", linewidth=1.0, label="command")
    ax.plot(t[window], realised[window], color="black", linewidth=1.4, label="realised")
    for kind, (label, y) in predictions.items():
        style = {"linewidth": 1.6} if kind == selected else {"linewidth": 1.0, "linestyle": "--"}
        ax.plot(t[window], y[window], color=_MODEL_COLOURS.get(kind, "tab:red"), label=label, **style)
    ax.grid(True, alpha=0.3)
    ax.set_ylabel("m/s$^2$")


def _authority_row(left, right, rec, axis) -> None:
    """The validation reversals with the linear and the limited response; the schedule (d, L) on airspeed."""
    from cosim.flight.authority import simulate

    a = axis.authority
    lin_a, lin_b, lin_c = axis.state_space()
    predictions = {"linear": (f"linear (VAF {a['vaf_linear']:.3f})",
                              simulate(lin_a, lin_b, lin_c, axis.dead_time_s, rec.command_mps2, rec.dt_s, None)),
                   "limited": (f"with the authority (VAF {a['vaf_limited']:.3f})",
                               simulate(lin_a, lin_b, lin_c, axis.dead_time_s, rec.command_mps2, rec.dt_s,
                                        axis.condition_authority))}
    _panel(left, rec.t_s, rec.command_mps2, rec.realised_mps2, predictions, "limited", np.ones(rec.t_s.size, bool))
    left.set_title(f"{_LABELS[axis.axis]}, validation reversals at {a['validation_amplitude_mps2']:.2f} m/s^2: "
                   f"d {a['damping_per_s']:.2f} 1/s, L {a['limit']:.0f}", fontsize=8, loc="left")
    left.legend(fontsize=7, loc="upper right")
    speeds = np.asarray(a["speeds_mps"])
    rate = np.asarray(a["limit_at"]) / np.maximum(np.asarray(a["damping_per_s_at"]), 1e-12)
    right.plot(speeds, rate, "o-", color="tab:red", label="rate limit L / d")
    right.set_xlabel("airspeed (m/s)")
    right.set_ylabel("m/s$^3$")
    right.grid(True, alpha=0.3)
    right.set_title("surface authority on airspeed (rate limit of the realised acceleration)", fontsize=8, loc="left")


def identification_figure(ident: Identification) -> Figure:
    """Measured vs fitted responses per axis, fit data and validation data (module docstring)."""
    r = ident.response
    extra = [name for name in AXES if name in ident.reversals and r.axes[name].authority]
    fig = _new_figure(13.0, 9.5 + 3.0 * len(extra))
    grid = fig.subplots(len(AXES) + len(extra), 2, squeeze=False)
    for row, name in enumerate(AXES):
        rec, axis = ident.records[name], r.axes[name]
        t = rec.t_s
        predictions = {kind: (f"{kind} (VAF {alt['vaf_validation']:.4f})",
                              axis.alternative(kind).predict(rec.command_mps2, rec.dt_s))
                       for kind, alt in axis.alternatives.items()}
        start = rec.fit_window_s[0] + FIT_OFFSET_S
        fit = (t >= start) & (t < start + FIT_EXCERPT_S)
        val = (t >= rec.validation_window_s[0]) & (t <= rec.validation_window_s[1])
        left, right = grid[row]
        _panel(left, t, rec.command_mps2, rec.realised_mps2, predictions, axis.kind, fit)
        _panel(right, t, rec.command_mps2, rec.realised_mps2, predictions, axis.kind, val)
        left.set_title(f"{_LABELS[name]}, fit data (multisine): {axis.describe()}", fontsize=8, loc="left")
        right.set_title(f"validation (1-2-1 pulses): VAF {axis.vaf_validation:.4f} (fit {axis.vaf_fit:.4f})",
                        fontsize=8, loc="left")
        right.legend(fontsize=7, loc="upper right")
    for row, name in enumerate(extra, start=len(AXES)):
        _authority_row(grid[row][0], grid[row][1], ident.reversals[name], r.axes[name])
    for ax in grid[len(AXES) - 1]:
        ax.set_xlabel("time (s)")
    fig.suptitle(f"{r.aircraft} at {r.speed_mps:g} m/s, {r.altitude_m:g} m: realised vs commanded acceleration",
                 fontsize=11)
    return fig
