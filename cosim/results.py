"""Run results: what a run produced, how it ended, and how to save and load it.

A :class:`RunResult` holds up to three :class:`Trajectory` objects on one common time grid -- the ideal
reference run and, when JSBSim flies, the point-mass model (:mod:`cosim.pointmass`) and the JSBSim run --
plus the delays applied on every link, each model's outcome, the monitors' events and the run's
:class:`Status`. The core knows nothing of plots: ``plot()`` hands off to
:mod:`cosim.report.plots`.

Files written by :meth:`RunResult.save` (``DIR``)::

    timeseries.parquet   one row per (time, agent): reference and JSBSim channels, delays
    timeseries.csv       the same table as CSV (for spreadsheets and other tools)
    summary.json         status, metrics, certificate (see :mod:`cosim.metrics`)
    scenario.toml        the validated scenario
    provenance.json      package versions, git commit, platform
    timing.json          wall-clock times (the only file that differs between identical runs)
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd

from cosim.errors import InputError

AXES = ("n", "e", "d")

#: How a run ended (diffrax-style: a result says how it ended and what to do about it).
#: ``interrupted``: stopped by the user (Ctrl-C); the data up to then are kept, and a sweep runs it again.
StatusKind = Literal["completed", "diverged", "failed", "interrupted"]


@dataclass(frozen=True)
class Status:
    kind: StatusKind = "completed"
    #: Why it stopped early, e.g. ``"stall: airspeed 11.2 m/s below 12.5 m/s"``.
    reason: str = ""
    #: Simulation time of the event (s); the end time for completed runs.
    time_s: float | None = None
    #: Which agent triggered it (0-based), if any.
    agent: int | None = None
    #: What a user can try.
    advice: str = ""
    #: The monitor event that stopped the run (:class:`cosim.outcomes.Event`), if one did.
    event: Any = None

    @property
    def ok(self) -> bool:
        return self.kind == "completed"

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "reason": self.reason, "time_s": self.time_s, "agent": self.agent,
                "advice": self.advice}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Status:
        return cls(data.get("kind", "completed"), data.get("reason", ""), data.get("time_s"), data.get("agent"),
                   data.get("advice", ""))


@dataclass
class Trajectory:
    """One model's run, sampled on the common grid ``t``.

    Attributes:
        t: ``(T,)`` sample times (s).
        q: ``(T, n, 3)`` positions, NED (m).
        p: ``(T, n, 3)`` velocities, NED (m/s).
        u: ``(T, n, 3)`` virtual acceleration the formation law commanded (m/s^2).
        channels: extra per-agent signals, each ``(T, n)`` (JSBSim: airspeed_mps, course_rad,
            flight_path_rad, bank_rad (wind-axis mu), alpha_rad, beta_rad, lift_n, drag_n, thrust_n,
            cmd_bank_rad, cmd_lift_n, cmd_thrust_n, aileron, elevator, rudder, throttle,
            sat_bank, sat_load, sat_thrust, roll_rad, pitch_rad, heading_rad ...). Samples after a
            divergence are NaN.
    """

    t: np.ndarray
    q: np.ndarray
    p: np.ndarray
    u: np.ndarray
    channels: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def n_agents(self) -> int:
        return self.q.shape[1]

    def valid(self) -> np.ndarray:
        """``(T,)`` True where every agent's state is finite."""
        return np.isfinite(self.q).all(axis=(1, 2))


@dataclass
class RunResult:
    """A scenario's run: reference and (optionally) JSBSim trajectories on one time grid.

    Attributes:
        scenario: the validated :class:`cosim.scenario.Scenario`.
        reference: the ideal delayed double-integrator run.
        jsbsim: the co-simulation, or ``None`` for ``model = "reference"``.
        delays_s: ``(T, n, n)`` delay on link j -> i (row: receiver i, column: sender j) at each
            sample; NaN where there is no link.
        status: how the run ended (of the JSBSim run when flown, else of the reference run).
        certificate: the scenario gains' certificate (``cosim.stability`` report as a dict).
        summary: metrics (filled by :func:`cosim.metrics.summarize`).
        timing: wall-clock figures (s, real-time factor). Kept apart from ``summary`` so that the
            same scenario and seed write identical ``summary.json`` files; saved as ``timing.json``.
    """

    scenario: Any
    reference: Trajectory
    jsbsim: Trajectory | None = None
    delays_s: np.ndarray | None = None
    status: Status = field(default_factory=Status)
    certificate: dict[str, Any] | None = None
    summary: dict[str, Any] = field(default_factory=dict)
    timing: dict[str, Any] = field(default_factory=dict)
    #: How each model's run ended (:class:`cosim.outcomes.Outcome`), filled by :func:`cosim.monitors.judge_run`.
    outcomes: dict[str, Any] = field(default_factory=dict)
    #: What the monitors found, every model, in time order (:class:`cosim.outcomes.Event`).
    events: list[Any] = field(default_factory=list)
    #: How each model's integration ended (``{"reference": Status, "jsbsim": Status, ...}``).
    model_status: dict[str, Status] = field(default_factory=dict)
    #: The point-mass model's run (:mod:`cosim.pointmass`), flown with JSBSim.
    pointmass: Trajectory | None = None
    #: Its model (lags, envelope), when flown.
    pointmass_model: Any = None
    #: Further runs kept in memory only (e.g. ``pointmass_envelope`` of the gap decomposition).
    extra_trajectories: dict[str, Trajectory] = field(default_factory=dict)

    @property
    def models(self) -> dict[str, Trajectory]:
        """The trajectories flown, by model name."""
        return {name: traj for name, traj in (("reference", self.reference), ("pointmass", self.pointmass),
                                               ("jsbsim", self.jsbsim)) if traj is not None}

    def exit_code(self) -> int:
        """The exit code of this run (:func:`cosim.outcomes.exit_code`); a certificate that failed with an
        internal error (its ``error`` key, or a region block that failed) makes it 1: the flight's data are
        kept, but a part of the run's answer is missing because of a bug."""
        from cosim.outcomes import exit_code

        return exit_code(self.outcomes, self.events, internal_error=certificate_error(self.certificate) is not None)

    @property
    def t(self) -> np.ndarray:
        return self.reference.t

    def to_pandas(self) -> pd.DataFrame:
        """Long-by-agent table: one row per (t, agent); columns ``ref_q_n``, ``jsb_q_n``,
        ``jsb_<channel>``, ``delay_from_<j>`` ..."""
        t = self.t
        n = self.reference.n_agents
        cols: dict[str, np.ndarray] = {
            "t": np.repeat(t, n),
            "agent": np.tile(np.arange(n), len(t)),
        }
        for prefix, traj in (("ref", self.reference), ("pm", self.pointmass), ("jsb", self.jsbsim)):
            if traj is None:
                continue
            for name in ("q", "p", "u"):
                arr = getattr(traj, name)
                for k, ax in enumerate(AXES):
                    cols[f"{prefix}_{name}_{ax}"] = arr[:, :, k].reshape(-1)
            for name, arr in traj.channels.items():
                cols[f"{prefix}_{name}"] = np.asarray(arr).reshape(-1)
        if self.delays_s is not None:
            for j in range(n):
                cols[f"delay_from_{j}"] = self.delays_s[:, :, j].reshape(-1)
        return pd.DataFrame(cols)

    @classmethod
    def from_pandas(cls, df: pd.DataFrame, scenario: Any, **kwargs: Any) -> RunResult:
        agents = np.sort(df["agent"].unique())
        n = len(agents)
        t = df["t"].to_numpy()[::n]

        def grab(col: str) -> np.ndarray:
            return df[col].to_numpy().reshape(len(t), n)

        def traj(prefix: str) -> Trajectory | None:
            if f"{prefix}_q_n" not in df.columns:
                return None
            q, p, u = (np.stack([grab(f"{prefix}_{name}_{ax}") for ax in AXES], axis=-1) for name in "qpu")
            skip = {f"{prefix}_{name}_{ax}" for name in "qpu" for ax in AXES}
            channels = {
                c.removeprefix(prefix + "_"): grab(c)
                for c in df.columns
                if c.startswith(prefix + "_") and c not in skip
            }
            return Trajectory(t, q, p, u, channels)

        delay_cols = [f"delay_from_{j}" for j in range(n)]
        delays = np.stack([grab(c) for c in delay_cols], axis=-1) if delay_cols[0] in df.columns else None
        return cls(scenario=scenario, reference=traj("ref"), jsbsim=traj("jsb"), pointmass=traj("pm"), delays_s=delays,
                   **kwargs)

    # ----- persistence ----------------------------------------------------------
    def save(self, directory: str | Path, csv: bool = True) -> Path:
        """Write the run to ``directory`` (created). Returns the directory."""
        from cosim.provenance import provenance
        from cosim.scenario_io import dump_scenario_toml

        out = Path(directory)
        out.mkdir(parents=True, exist_ok=True)
        df = self.to_pandas()
        df.to_parquet(out / "timeseries.parquet", index=False)
        if csv:
            df.to_csv(out / "timeseries.csv", index=False, float_format="%.9g")
        summary = {"status": self.status.to_dict(), **self.summary, "certificate": self.certificate,
                   "events": [e.to_dict() for e in self.events], "exit_code": self.exit_code()}
        (out / "summary.json").write_text(json.dumps(to_jsonable(summary), indent=2, allow_nan=False) + "\n")
        (out / "scenario.toml").write_text(dump_scenario_toml(self.scenario))
        (out / "provenance.json").write_text(json.dumps(provenance(), indent=2) + "\n")
        if self.timing:
            (out / "timing.json").write_text(json.dumps(to_jsonable(self.timing), indent=2) + "\n")
        return out

    @classmethod
    def load(cls, directory: str | Path) -> RunResult:
        """Read a run written by :meth:`save`."""
        from cosim.scenario import load_scenario

        d = Path(directory)
        needed = ["timeseries.parquet", "summary.json", "scenario.toml"]
        missing = [name for name in needed if not (d / name).is_file()]
        if missing:
            raise InputError("run directory", str(d), f"must hold a cosim run ({', '.join(missing)} missing)"
                             + _missing_series_hint(d, missing))
        from cosim.outcomes import Event, Outcome

        scenario = load_scenario(d / "scenario.toml")
        summary = json.loads((d / "summary.json").read_text())
        if not (isinstance(summary, dict) and isinstance(summary.get("status"), dict)):
            raise InputError("run directory", str(d / "summary.json"), "must hold a cosim run's summary (a JSON "
                             "object with its status); the file is damaged or not cosim's")
        status = Status.from_dict(summary.pop("status"))
        certificate = summary.pop("certificate", None)
        events = [Event.from_dict(e) for e in summary.pop("events", [])]
        summary.pop("exit_code", None)
        outcomes = {m: Outcome.from_dict(block["outcome"]) for m, block in summary.items()
                    if isinstance(block, dict) and isinstance(block.get("outcome"), dict)}
        df = pd.read_parquet(d / "timeseries.parquet")
        _check_table(df, scenario, d / "timeseries.parquet")
        return cls.from_pandas(df, scenario, status=status, certificate=certificate, summary=summary,
                               outcomes=outcomes, events=events)

    def plot(self, kind: str = "overview", **kwargs: Any):
        """Matplotlib figure of this run (see :mod:`cosim.report.plots`)."""
        from cosim.report import plots

        return plots.plot(self, kind, **kwargs)


def to_jsonable(obj: Any) -> Any:
    """numpy scalars/arrays to Python; NaN and inf to None (JSON has neither)."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        f = float(obj)
        return f if np.isfinite(f) else None
    return obj


def certificate_error(cert: dict[str, Any] | None) -> str | None:
    """The internal error of a run's certificate (its computation raised, or its region block's did), or
    ``None``."""
    if not cert:
        return None
    if "error" in cert:
        return str(cert["error"])
    region = cert.get("region") or {}
    return str(region.get("reason")) if region.get("status") == "error" else None


#: the column prefix of each model's trajectory in the saved table
MODEL_PREFIX = {"reference": "ref", "jsbsim": "jsb", "pointmass": "pm"}


def _check_table(df: pd.DataFrame, scenario: Any, path: Path) -> None:
    """Refuse a saved table that does not hold the run its scenario describes: every sample of every agent
    (a flight that stopped early keeps its rows, NaN after the stop), and the position, velocity and command
    columns of the reference, of JSBSim when the scenario flies it, and of every model with a column."""
    n, samples = scenario.agents.count, scenario.integration.sample_count(scenario.duration_s)
    if not {"t", "agent"} <= set(df.columns):
        raise InputError("run directory", str(path), "must hold the columns t and agent (the file is damaged)")
    agents, rows = df["agent"].nunique(), len(df)
    if agents != n or rows != n * samples:
        raise InputError("run directory", str(path), (
            f"holds {rows} rows of {agents} agents; the scenario ({n} UAVs, {scenario.duration_s:g} s at "
            f"{scenario.integration.output_rate_hz:g} Hz) needs {n * samples} rows: the file is damaged or from "
            "another run"))
    flies = {"reference": True, "jsbsim": scenario.model == "both", "pointmass": False}
    models = [m for m, prefix in MODEL_PREFIX.items() if flies[m] or any(c.startswith(prefix + "_") for c in df)]
    for model in models:
        prefix = MODEL_PREFIX[model]
        missing = [f"{prefix}_{name}_{ax}" for name in "qpu" for ax in AXES if f"{prefix}_{name}_{ax}" not in df]
        if missing:
            raise InputError("run directory", str(path), f"lacks the {model} columns {', '.join(missing)} "
                             "(the file is damaged)")


def _missing_series_hint(d: Path, missing: list[str]) -> str:
    """Why a run folder that has its summary but not ``timeseries.parquet`` has no series, and what to do."""
    if missing != ["timeseries.parquet"]:
        return ""
    if (d / "timeseries.csv").is_file():
        return ("; cosim reads the Parquet table, which it writes beside timeseries.csv: the folder was edited or "
                "copied in part, so run the scenario again")
    return ("; a sweep with save = \"summary\" keeps no time series: set save = \"full\" in the sweep file, or fly "
            "this point alone with cosim run on its scenario.toml")
