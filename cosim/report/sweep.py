"""The aggregated HTML report of a sweep (``report.html``): tables and plots over all runs.

One self-contained file: inline CSS, matplotlib figures embedded as base64 PNG, no external URL.
Sections (chosen by the sweep's ``[report]`` options; ``auto`` picks those the data supports):

* ``summary``: runs, statuses, wall time, executor;
* ``aggregate``: per parameter set (all override keys but ``seed``), mean / std / min / max over seeds
  of convergence times and final errors;
* ``delay``: formation error and convergence time against the delay bound d, each criterion's
  certified d* marked;
* ``delay_map``: the (d, rho) plane, each criterion's certified region and the simulated outcome;
* ``paper_table2``: the paper's Table 2 (LMI feasibility) beside each criterion's verdict and d*(rho),
  the exact constant-delay margin and the simulated outcome;
* ``paper_table3``: the paper's Table 3 (convergence time per topology) beside the measured spread.
"""

from __future__ import annotations

import base64
import html
import io
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

#: The paper's Table 2 (formation-consensus-delays.txt): (d, rho) -> "LMI feasible?".
PAPER_TABLE2: dict[tuple[float, float], str] = {(0.5, 0.3): "Yes", (0.7, 0.5): "Yes", (1.0, 0.6): "No",
                                               (1.2, 0.7): "No"}
#: The paper's Table 3: topology -> (number of edges, average convergence time in s).
PAPER_TABLE3: dict[str, tuple[int, float]] = {"Fully connected": (3, 15.0), "Line graph": (2, 40.0),
                                              "V-shape (simulation)": (2, 30.0), "Star graph": (2, 25.0)}

#: Metrics aggregated over seeds (column, heading).
AGG_METRICS = [
    ("ref.convergence_time_1pct_s", "ref t(1 %) [s]"),
    ("ref.convergence_time_s", "ref t(tol) [s]"),
    ("ref.final_formation_error_m.max", "ref final error [m]"),
    ("jsb.convergence_time_1pct_s", "JSBSim t(1 %) [s]"),
    ("jsb.convergence_time_s", "JSBSim t(tol) [s]"),
    ("jsb.final_formation_error_m.max", "JSBSim final error [m]"),
    ("dev.max_m", "max deviation [m]"),
    ("jsb.final_rms_formation_error_m", "JSBSim RMS error, last 30 s [m]"),
]
_NON_PARAM = {"run_id", "part", "label", "status", "reason"}

_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:2em auto;max-width:1200px;
color:#222;line-height:1.4;padding:0 1em}
h1{font-size:1.6em;margin-bottom:.2em}h2{font-size:1.25em;margin-top:1.8em;border-bottom:1px solid #ccc}
table{border-collapse:collapse;margin:.6em 0;font-size:.85em}
th,td{border:1px solid #ccc;padding:.25em .5em;text-align:right;vertical-align:top}
th{background:#f2f2f2}td.l,th.l{text-align:left}
.yes{color:#1a7f37;font-weight:600}.no{color:#b42318;font-weight:600}.muted{color:#777}
.note{background:#f7f7f2;border-left:4px solid #c9c08f;padding:.5em .8em;margin:.8em 0;font-size:.9em}
img{max-width:100%}code{background:#f2f2f2;padding:0 .2em}
"""

_TEMPLATE = """<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{{ title }}</title><style>{{ css }}</style></head>
<body>
<h1>{{ title }}</h1>
{% if description %}<p>{{ description }}</p>{% endif %}
{% for s in sections %}
<h2 id="{{ s.id }}">{{ s.heading }}</h2>
{% for note in s.notes %}<div class="note">{{ note|safe }}</div>{% endfor %}
{% for t in s.tables %}{{ t|safe }}{% endfor %}
{% for img in s.images %}<p><img alt="{{ img.alt }}" src="data:image/png;base64,{{ img.data }}"></p>{% endfor %}
{% endfor %}
<p class="muted">Written by cosim {{ version }} (<code>cosim sweep</code>); one row per run in
<code>table.parquet</code> / <code>table.csv</code>, each run's files in <code>runs/&lt;id&gt;/</code>.</p>
</body></html>
"""


# ----- helpers ---------------------------------------------------------------------------------------
def _png(fig) -> str:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return base64.b64encode(buf.getvalue()).decode()


def _fmt(v: Any, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    if isinstance(v, bool | np.bool_):
        return "Yes" if v else "No"
    if isinstance(v, float | np.floating):
        return f"{v:.{digits}g}" if abs(v) < 1e4 else f"{v:.4g}"
    return str(v)


def _html_table(df: pd.DataFrame, left: tuple[str, ...] = (), classes: dict[str, str] | None = None) -> str:
    """A plain HTML table (text escaped); columns in ``left`` left-aligned."""
    head = "".join(f'<th class="{"l" if c in left else ""}">{html.escape(str(c))}</th>' for c in df.columns)
    rows = []
    for _, r in df.iterrows():
        cells = []
        for c in df.columns:
            text = _fmt(r[c])
            cls = ["l"] if c in left else []
            if text in ("Yes", "No") and (classes is None or c not in classes):
                cls.append("yes" if text == "Yes" else "no")
            cells.append(f'<td class="{" ".join(cls)}">{html.escape(text)}</td>')
        rows.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table>"


def _params(table: pd.DataFrame, plan_keys: list[str]) -> list[str]:
    return [k for k in plan_keys if k in table.columns and k != "seed"]


def _varying(table: pd.DataFrame, keys: list[str]) -> list[str]:
    return [k for k in keys if table[k].astype(str).nunique() > 1]


def certificate_columns(table: pd.DataFrame) -> dict[str, dict[str, str]]:
    """Per criterion, its flattened certificate columns (:func:`cosim.stability.certify` layout):
    ``{criterion: {"verdict": "cert.criteria.<c>.feasible", "d_star": "cert.criteria.<c>.max_delay_s",
    "unbounded": ..., "verified": ..., "skipped": ...}}``."""
    out: dict[str, dict[str, str]] = {}
    keys = {"feasible": "verdict", "max_delay_s": "d_star", "unbounded": "unbounded", "verified": "verified",
            "skipped": "skipped", "max_delay_skipped": "d_star_skipped"}
    for col in table.columns:
        m = re.fullmatch(r"cert\.criteria\.([^.]+)\.([^.]+)", col)
        if m and m.group(2) in keys:
            out.setdefault(m.group(1), {})[keys[m.group(2)]] = col
    return out


def exact_margin_column(table: pd.DataFrame) -> str | None:
    return "cert.exact_margin_s" if "cert.exact_margin_s" in table.columns else None


def d_star(row: pd.Series, cols: dict[str, str]) -> float:
    """The certified delay bound of one run's certificate: ``inf`` when unbounded, NaN when not computed."""
    unbounded = row.get(cols.get("unbounded", ""), None)
    if isinstance(unbounded, bool | np.bool_) and unbounded:
        return math.inf
    v = row.get(cols.get("d_star", ""), None)
    return float(v) if v is not None and not (isinstance(v, float) and math.isnan(v)) else math.nan


def _d_star_series(sub: pd.DataFrame, cols: dict[str, str]) -> pd.Series:
    return sub.apply(lambda r: d_star(r, cols), axis=1) if len(sub) else pd.Series(dtype=float)


def _converged(table: pd.DataFrame, col: str) -> pd.Series:
    return (table["status"] == "completed") & table[col].notna() if col in table.columns else table["status"] == "x"


def _stats(values: pd.Series) -> dict[str, float]:
    v = values.dropna().to_numpy(dtype=float)
    if v.size == 0:
        return {"mean": np.nan, "std": np.nan, "min": np.nan, "max": np.nan}
    return {"mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0, "min": float(v.min()),
            "max": float(v.max())}


# ----- sections ----------------------------------------------------------------------------------------
def _section_summary(result: Any) -> dict[str, Any]:
    t = result.table
    timing = result.timing
    counts = t["status"].value_counts().to_dict()
    rows = pd.DataFrame({
        "runs": [len(t)], **{k: [v] for k, v in counts.items()},
        "computed now": [timing.get("computed")], "already done": [timing.get("skipped")],
        "wall time of this call [s]": [timing.get("wall_s")], "executor": [timing.get("executor")],
        "sum of run times [s]": [sum(float(r.get("wall_s") or 0.0) for r in result.records.values())],
    })
    notes = []
    failed = t[t["status"] == "failed"]
    if len(failed):
        notes.append("Failed runs: " + "; ".join(
            f"<code>{html.escape(r.run_id)}</code>: {html.escape(str(r.reason))[:200]}" for r in failed.itertuples()))
    parts = t.groupby("part", sort=False).size().reset_index(name="runs")
    return {"id": "summary", "heading": "Summary", "notes": notes,
            "tables": [_html_table(rows, left=("executor",)), _html_table(parts, left=("part",))], "images": []}


def _section_aggregate(result: Any) -> dict[str, Any] | None:
    t = result.table
    keys = ["part", "label", *_params(t, result.plan.override_keys)]
    keys = [k for k in keys if k in t.columns and t[k].notna().any()]
    metrics = [(c, h) for c, h in AGG_METRICS if c in t.columns and t[c].notna().any()]
    if not metrics:
        return None
    rows = []
    for group, sub in t.groupby(keys, sort=False, dropna=False):
        group = group if isinstance(group, tuple) else (group,)
        row = dict(zip(keys, group, strict=True))
        row["runs"] = len(sub)
        row["completed"] = int((sub["status"] == "completed").sum())
        for col, head in metrics:
            s = _stats(sub[col])
            n = int(sub[col].notna().sum())
            if n == 0:
                row[head] = f"– (0/{len(sub)})"
            elif len(sub) == 1:
                row[head] = _fmt(s["mean"])
            elif n == 1:  # one value: no spread to show
                row[head] = f"{_fmt(s['mean'])} ({n}/{len(sub)})"
            else:
                row[head] = (f"{_fmt(s['mean'])} ± {_fmt(s['std'], 2)} [{_fmt(s['min'])}, {_fmt(s['max'])}]"
                             f" ({n}/{len(sub)})")
        rows.append(row)
    df = pd.DataFrame(rows)
    note = ("Mean ± sample standard deviation [min, max] (n / runs) over the runs of each parameter set (seeds); "
            "n counts the runs where the metric exists (a convergence time exists only if the formation "
            "error stays below the threshold until the end of the run). t(1 %): the error vector stays below 1 % "
            "of its initial norm; t(tol): every agent's formation error stays below "
            f"{_fmt(result.plan.spec.tolerance_m)} m.")
    return {"id": "aggregate", "heading": "Aggregated over seeds", "notes": [note],
            "tables": [_html_table(df, left=("part", "label"))], "images": []}


def _section_delay(result: Any) -> dict[str, Any] | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = result.table
    key = "delay.max_delay_s"
    if key not in t.columns or t[key].nunique() < 2:
        return None
    crit = certificate_columns(t)
    images = []
    for part, sub in t.groupby("part", sort=False):
        if sub[key].nunique() < 2:
            continue
        others = _varying(sub, [k for k in _params(sub, result.plan.override_keys) if k != key])
        others += ["label"] if sub["label"].notna().any() and sub["label"].nunique() > 1 else []
        plots = [(c, h) for c, h in (AGG_METRICS[2], AGG_METRICS[0], AGG_METRICS[5], AGG_METRICS[3])
                 if c in sub.columns and sub[c].notna().any()]
        if not plots:
            continue
        fig, axes = plt.subplots(1, len(plots), figsize=(5.2 * len(plots), 3.8), squeeze=False)
        groups = sub.groupby(others, sort=False, dropna=False) if others else [((), sub)]
        for ax, (col, head) in zip(axes[0], plots, strict=True):
            for g, gsub in groups:
                agg = gsub.groupby(key)[col].agg(["mean", "min", "max"]).reset_index()
                lab = ", ".join(f"{k}={v}" for k, v in zip(others, g if isinstance(g, tuple) else (g,), strict=True))
                ax.errorbar(agg[key], agg["mean"], yerr=[agg["mean"] - agg["min"], agg["max"] - agg["mean"]],
                            marker="o", capsize=3, label=lab or None)
            for k, (name, cols) in enumerate(crit.items()):
                ds_all = _d_star_series(sub, cols).dropna()
                if ds_all.empty:
                    continue
                ds = float(ds_all.min())
                if np.isfinite(ds) and ds < 4 * float(sub[key].max()):
                    ax.axvline(ds, color=f"C{k + 3}", ls="--", lw=1, label=f"d* {name} = {ds:.3g} s")
                else:
                    ax.plot([], [], " ", label=f"d* {name} = {'unbounded' if np.isinf(ds) else f'{ds:.3g} s'}")
            ax.set_xlabel("delay bound d [s]")
            ax.set_ylabel(head)
            ax.grid(alpha=0.3)
            if col.endswith("error_m.max") and (sub[col] > 0).all():
                ax.set_yscale("log")
        if axes[0][0].get_legend_handles_labels()[0]:
            axes[0][0].legend(fontsize=7)
        fig.suptitle(f"part {part}: against the delay bound (mean, min..max over seeds)", fontsize=10)
        images.append({"alt": f"metrics against d ({part})", "data": _png(fig)})
    if not images:
        return None
    note = ("Dashed lines: the delay bound d* each criterion certifies at the runs' rate bound rho (smallest over the "
            "runs shown). A missing convergence time (never within the threshold) leaves a gap.")
    return {"id": "delay", "heading": "Against the delay bound", "notes": [note], "tables": [], "images": images}


def _section_delay_map(result: Any) -> dict[str, Any] | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = result.table
    kd, kr = "delay.max_delay_s", "delay.max_rate"
    if kd not in t.columns or kr not in t.columns or t[kd].nunique() < 2 or t[kr].nunique() < 2:
        return None
    conv_col = "jsb.convergence_time_s" if "jsb.convergence_time_s" in t.columns else "ref.convergence_time_s"
    # One panel per combination of the other varying parameters (law, topology, ...).
    others = _varying(t, [k for k in _params(t, result.plan.override_keys) if k not in (kd, kr)])
    groups = list(t.groupby(others, sort=False, dropna=False)) if others else [((), t)]
    if len(groups) > 6:
        return None
    crit = certificate_columns(t)
    fig, axes = plt.subplots(1, len(groups), figsize=(6.2 * len(groups), 4.8), squeeze=False)
    xmax = 1.1 * float(t[kd].max())
    rhos = np.sort(t[kr].unique())
    dy = 0.6 * float(np.min(np.diff(rhos))) / max(1, len(crit)) if len(rhos) > 1 else 0.02
    for ax, (g, sub) in zip(axes[0], groups, strict=True):
        # Each criterion's certified delays at each rho of the grid (where it was computed): a bar from
        # d = 0 to d*(rho); an arrow head where d* is unbounded.
        for k, (name, cols) in enumerate(crit.items()):
            if "d_star" not in cols:
                continue
            curve = _d_star_series(sub, cols).groupby(sub[kr]).min().dropna().sort_index()
            y = curve.index.to_numpy(dtype=float) + (k - (len(crit) - 1) / 2) * dy
            ds = curve.to_numpy(dtype=float)
            ax.hlines(y, 0, np.minimum(ds, xmax), color=f"C{k}", lw=3, alpha=0.75, label=f"{name}: certified d < d*")
            unb = ~np.isfinite(ds) | (ds > xmax)
            ax.plot(np.full(unb.sum(), xmax), y[unb], ">", color=f"C{k}", ms=6)
        share = (sub.groupby([kd, kr]).apply(lambda x: float(_converged(x, conv_col).mean()), include_groups=False)
                 .reset_index(name="f"))
        sc = ax.scatter(share[kd], share[kr], c=share["f"], cmap="RdYlGn", vmin=0, vmax=1, s=80, edgecolors="k",
                        zorder=3)
        ax.set_xlabel("delay bound d [s]")
        ax.set_ylabel("delay-rate bound rho")
        ax.set_xlim(0, xmax * 1.02)
        ax.grid(alpha=0.3)
        title = ", ".join(f"{k}={v}" for k, v in zip(others, g if isinstance(g, tuple) else (g,), strict=True))
        ax.set_title(title or "all runs", fontsize=9)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=3, frameon=False)
    fig.colorbar(sc, ax=axes[0].tolist(), label=f"share of runs converged ({conv_col.split('.')[0]}, within tolerance)")
    note = ("Bars: at each rho of the grid, the delays d each criterion certifies (0 <= d < d*(rho); an arrow: "
            "unbounded). Dots: the simulated "
            "outcome, the share of runs at that (d, rho) whose formation error ends and stays below "
            f"{_fmt(result.plan.spec.tolerance_m)} m. A certificate is sufficient only: simulated convergence "
            "outside a certified region is no contradiction; divergence inside one would be.")
    if not crit:
        note += " (No certificate in this sweep's table.)"
    return {"id": "delay_map", "heading": "Certified region and simulated outcome in the (d, rho) plane",
            "notes": [note], "tables": [], "images": [{"alt": "(d, rho) map", "data": _png(fig)}]}


def _section_table2(result: Any) -> dict[str, Any] | None:
    t = result.table
    opts = result.plan.spec.report
    sub = t[t["part"] == opts.table2_part]
    kd, kr = "delay.max_delay_s", "delay.max_rate"
    if sub.empty or kd not in sub.columns or kr not in sub.columns:
        return None
    crit = certificate_columns(sub)
    margin = exact_margin_column(sub)
    rows = []
    for (d, rho), g in sub.groupby([kd, kr], sort=True):
        row: dict[str, Any] = {"d [s]": d, "rho": rho,
                               "paper: LMI feasible?": PAPER_TABLE2.get((round(d, 3), round(rho, 3)), "–")}
        first = g.iloc[0]  # the certificate is the same for every seed of a (d, rho)
        for name, cols in crit.items():
            row[name] = _verdict(first, cols)
            ds = d_star(first, cols)
            row[f"{name} d*(rho) [s]"] = "∞" if np.isinf(ds) else ds
        if margin:
            m = first.get(margin)
            has_cert = "cert.error" not in g.columns or first.get("cert.error") is None
            row["exact constant-delay margin [s]"] = m if m is not None and not pd.isna(m) else (
                "∞" if has_cert else None)
        conv = "ref.convergence_time_s"
        if conv in g.columns:
            row["simulated: converged"] = f"{int(_converged(g, conv).sum())}/{len(g)}"
            row["ref final error [m] (max)"] = g["ref.final_formation_error_m.max"].max()
        rows.append(row)
    df = pd.DataFrame(rows)
    notes = [
        "The paper's Table 2 claims LMI feasibility Yes / Yes / No / No. Each criterion's column is its verdict at "
        "that (d, rho) (a verified certificate, not a solver status), and d*(rho) the largest delay bound it "
        "certifies at that rho. The paper's LMI as written is infeasible at (0.7, 0.5), contradicting the paper; "
        "less conservative criteria certify every row; the exact constant-delay margin is infinite (no root ever "
        "crosses the imaginary axis) for this loop (THEORY.md 2.2, 2.3).",
    ]
    if not crit:
        notes.append("No certificate columns found in this sweep's table (certificate = false, or the stability "
                     "package was not available when the runs were made).")
    return {"id": "paper_table2", "heading": "The paper's Table 2: LMI feasibility against (d, rho)", "notes": notes,
            "tables": [_html_table(df)], "images": []}


def _verdict(row: pd.Series, cols: dict[str, str]) -> str | None:
    """``Yes`` only for a certificate that is feasible and passed the independent re-check."""
    if "skipped" in cols and isinstance(row.get(cols["skipped"]), str):
        return "skipped"
    feas = row.get(cols.get("verdict", ""), None)
    if feas is None or (isinstance(feas, float) and math.isnan(feas)):
        return None
    ver = row.get(cols.get("verified", ""), True)
    if feas and isinstance(ver, bool | np.bool_) and not ver:
        return "unverified"
    return "Yes" if feas else "No"


def _topology_name(label: Any) -> str:
    s = str(label).lower()
    if "full" in s or "complete" in s:
        return "Fully connected"
    if "line" in s or "path" in s:
        return "Line graph"
    if s.startswith("v") or "paper" in s:
        return "V-shape (simulation)"
    if "star" in s:
        return "Star graph"
    return str(label)


def _section_table3(result: Any) -> dict[str, Any] | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = result.table
    opts = result.plan.spec.report
    sub = t[t["part"].isin(opts.table3_parts)]
    if sub.empty or not sub["label"].notna().any():
        return None
    law = "control.law" if "control.law" in sub.columns else None
    rows = []
    box_data: dict[str, list[float]] = {}
    for keys, g in sub.groupby(["label", law, "part"] if law else ["label", "part"], sort=False):
        label, lw, part = keys if law else (keys[0], None, keys[1])
        name = _topology_name(label)
        edges, paper_t = PAPER_TABLE3.get(name, (None, None))
        models = [("ref", "reference" + (" (paper ICs)" if "reference" in part else " (flyable ICs)")),
                  ("jsb", "JSBSim")]
        for prefix, model in models:
            c1, ct = f"{prefix}.convergence_time_1pct_s", f"{prefix}.convergence_time_s"
            if c1 not in g.columns or not (g["status"] != "failed").any() or g[f"{prefix}.final_time_s"].isna().all():
                continue
            s1, st = _stats(g[c1]), _stats(g[ct])
            # The run's status is the JSBSim flight's when flown; the ideal model itself never stops early.
            ok = g["status"] == "completed" if prefix == "jsb" else g[f"{prefix}.final_time_s"].notna()
            final = g.loc[ok, f"{prefix}.final_formation_error_m.max"]
            rows.append({
                "topology (paper's name)": name, "edges": edges, "law": lw, "model": model, "seeds": len(g),
                "runs completed": f"{int(ok.sum())}/{len(g)}",
                "paper t [s]": paper_t,
                "t(1 %) mean [s]": s1["mean"], "std": s1["std"], "min": s1["min"], "max": s1["max"],
                "t(1 %) n": f"{int(g[c1].notna().sum())}/{len(g)}",
                "t(tol) mean [s]": st["mean"], "t(tol) std": st["std"],
                "t(tol) n": f"{int(g[ct].notna().sum())}/{len(g)}",
                "final error median [m] (completed)": final.median() if len(final) else None,
                "final error max [m] (completed)": final.max() if len(final) else None,
            })
            short = {"reference (paper ICs)": "ref, paper ICs", "reference (flyable ICs)": "ref, flyable ICs"}
            box_data[f"{name.split(' ')[0]}\n{lw}\n{short.get(model, model)}"] = (
                g[c1].dropna().tolist(), len(g))
    if not rows:
        return None
    df = pd.DataFrame(rows)
    images = []
    if box_data:
        fig, ax = plt.subplots(figsize=(max(6, 0.9 * len(box_data)), 4))
        labels = list(box_data)
        ax.boxplot([box_data[k][0] or [np.nan] for k in labels], tick_labels=labels)
        for k, lab in enumerate(labels):
            got, total = len(box_data[lab][0]), box_data[lab][1]
            if got < total:  # runs that never converged have no time to plot
                ax.annotate(f"never: {total - got}/{total}", (k + 1, 0.02), xycoords=("data", "axes fraction"),
                            ha="center", fontsize=7, color="C3")
            name = next((n for n in PAPER_TABLE3 if n.startswith(lab.split("\n")[0])), None)
            if name:
                ax.plot([k + 0.7, k + 1.3], [PAPER_TABLE3[name][1]] * 2, color="C3", lw=2,
                        label="paper" if k == 0 else None)
        ax.set_ylabel("1 % convergence time [s]")
        ax.tick_params(axis="x", labelsize=6)
        ax.grid(alpha=0.3, axis="y")
        ax.legend(fontsize=8)
        images.append({"alt": "convergence time per topology", "data": _png(fig)})
    tol = _fmt(result.plan.spec.tolerance_m)
    notes = [
        "The paper's Table 3 gives 15 / 40 / 30 / 25 s for fully connected / line / V-shape / star. On 3 nodes the "
        "paper's V-shape, line and star graphs are one and the same path graph with UAV 3 in the middle "
        "(THEORY.md 2.4), so they are run here as that graph. With alpha = gamma = 1 every agent is pinned to the "
        "reference and the slowest mode is that of s^2 + gamma alpha s + alpha = 0 whatever the graph.",
        f"t(1 %): the whole error vector stays below 1 % of its initial norm; t(tol): every agent's formation error "
        f"stays below {tol} m. Mean, sample std, min and max over the seeds that converged; n = converged / seeds "
        "(the literal law with a moving reference keeps a steady along-track error and never converges).",
    ]
    stopped = sub[sub["status"].isin(["diverged", "failed"])]
    if len(stopped):
        reasons = stopped.groupby(stopped["reason"].str.replace(r"-?\d+(\.\d+)?", "#", regex=True)).size()
        notes.append("Runs that stopped early (counted in n, never converged): " + "; ".join(
            f"{html.escape(r)} ({c})" for r, c in reasons.items()) + ". Their metrics cover the time flown.")
    return {"id": "paper_table3", "heading": "The paper's Table 3: convergence time per topology", "notes": notes,
            "tables": [_html_table(df, left=("topology (paper's name)", "law", "model"))], "images": images}


_BUILDERS = {"summary": _section_summary, "aggregate": _section_aggregate, "delay": _section_delay,
             "delay_map": _section_delay_map, "paper_table2": _section_table2, "paper_table3": _section_table3}


def write_sweep_report(result: Any, path: str | Path) -> Path:
    """Write the aggregated report of a :class:`cosim.campaign.SweepResult` to ``path`` (HTML)."""
    import jinja2

    spec = result.plan.spec
    wanted = list(spec.report.sections)
    if "auto" in wanted:
        wanted = ["summary", "paper_table2", "paper_table3", "delay_map", "delay", "aggregate"]
    sections = [s for s in (_BUILDERS[name](result) for name in wanted) if s is not None]
    text = jinja2.Template(_TEMPLATE, autoescape=True).render(
        title=spec.report.title or f"Sweep {spec.name}", description=spec.description, css=_CSS,
        sections=sections, version=_version())
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    tmp.replace(path)
    return path


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("cosim")
    except metadata.PackageNotFoundError:
        return "?"
