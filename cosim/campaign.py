"""Parameter sweeps: many runs of one base scenario, on a local process pool or a Dask cluster.

A sweep file (TOML, every key checked) names a base scenario and the runs to make from it::

    name = "delay_map"
    base = "../paper_ideal.toml"        # relative to the sweep file
    tolerance_m = 1.0                   # formation-error tolerance of the convergence time (m)
    save = "summary"                    # "full": time series per run too; "summary": summary.json only
    certificate = true                  # certify each distinct (graph, gains, d, rho) once
    metrics = ["ref.*", "cert.*"]       # which flattened summary columns the table keeps (globs)

    [grid]                              # cartesian product of dotted scenario keys -> values
    "delay.max_delay_s" = [0.5, 0.7, 1.0]
    seed = [1, 2, 3]

    [[cases]]                           # and/or explicit override sets (each combined with the grid)
    label = "V-shape"                   # optional: names the case in tables (not a scenario key)
    "topology.kind" = "paper"

    [[parts]]                           # optional: sub-sweeps with their own base, grid and cases
    name = "table2"
    base = "../paper_ideal.toml"
    [parts.grid]
    ...

Runs are the cartesian product of ``cases`` (one empty case when absent) and ``grid`` (one empty
point when absent), per part. Every dotted key is checked against the scenario schema and every
run's scenario is validated *before* anything starts: a bad key, an empty list or an invalid
combination raises :class:`cosim.errors.InputError`.

Changing ``agents.count`` needs offsets for the new count: give ``"agents.formation"`` (``line``,
``grid`` or ``vee``, with ``agents.spacing_m``), which generates them (:func:`cosim.scenario.formation_offsets`).

Output folder (default ``reports/sweeps/<name>/``; checked before anything runs, see
:func:`cosim.output.prepare_output_dir`: a folder of another sweep or of a single run is refused unless
``overwrite``)::

    sweep.json                 the sweep's name: only this sweep resumes here

    runs/<id>/                 one folder per run (RunResult.save), <id> a stable hash of its base and
                               overrides: summary.json, scenario.toml, provenance.json (+ timeseries.*)
    runs/<id>/record.json      written last (atomically): the run is done; holds overrides and status
    certificates/<key>.json    one certificate per distinct (graph, gains, d, rho)
    table.parquet, table.csv   one row per run: overrides, status, flattened metrics
    timing.json                wall times
    report.html                the aggregated report (:mod:`cosim.report.sweep`)

A sweep that is interrupted (Ctrl-C, a kill, a crash) and started again skips every run whose
``record.json`` exists and whose validated scenario is unchanged (a run's record stores a hash of
its validated scenario: an edited base file invalidates the runs it changes), so nothing done is
lost or recomputed; certificates are likewise kept per delay class.

Execution: local worker processes (``concurrent.futures`` with the forkserver start method; each
worker builds its own JSBSim instances; they start without re-running the calling script, so a script
needs no ``__main__`` guard, see :func:`_main_script_hidden`) or a Dask cluster (``dask.distributed``;
the workers must see the output folder). A run that raises is recorded as ``failed`` with its error
and traceback; a worker process that dies (a native crash) is found by re-running the unfinished tasks
on a single worker, and only its own run is reported failed (not on disk: tried again next time).
Reference-only runs that differ only in their seed and share a seed-independent delay are integrated
as one batch (:func:`cosim.reference.simulate_scenarios`, bit-identical to single runs). Every run, batched
or not, is summarised, judged by the monitors (:func:`cosim.monitors.judge_run`) and saved by
:meth:`cosim.results.RunResult.save` as ``cosim.api.run`` does (``save = "summary"``: the same files without
``timeseries.*``). Layers point one way: ``cosim.api`` imports this module, never the reverse.

Table columns: ``run_id``, ``part``, ``label``, one column per override key, ``status``, ``reason``,
then the flattened summary (:func:`flatten_summary`): ``ref.*`` / ``jsb.*`` (convergence times,
final and maximum errors, per-agent lists as their worst value), ``dev.*`` (JSBSim vs reference),
``formation_distances_m.*`` and ``cert.*`` (``cert.criteria.<criterion>.feasible / max_delay_s /
unbounded / verified``, ``cert.exact_margin_s`` ...; see :func:`cosim.stability.certify`).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import fnmatch
import hashlib
import itertools
import json
import math
import multiprocessing
import os
import re
import shutil
import sys
import time
import traceback
import uuid
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pandas as pd
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from cosim.errors import InputError
from cosim.reference import simulate_scenarios
from cosim.scenario import (
    Scenario,
    apply_overrides,
    format_validation_error,
    plain_name,
    read_toml,
    refuse_sweep_file,
    scenario_from_dict,
)

#: Keys of a case that are not scenario keys.
RESERVED_CASE_KEYS = ("label",)
#: Short prefixes of the flattened summary columns.
_PREFIX = {"reference": "ref", "jsbsim": "jsb", "deviation": "dev", "certificate": "cert"}
#: Seconds to wait for a Dask scheduler to answer.
DASK_CONNECT_TIMEOUT_S = 3.0

RunFn = Callable[[Scenario], Any]


# ----- the sweep file ------------------------------------------------------------------------------
class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class SweepPart(_Model):
    """One sub-sweep: a base scenario, a grid and/or explicit cases."""

    name: str = Field(default="main", min_length=1)
    #: Base scenario TOML, relative to the sweep file (defaults to the sweep's ``base``).
    base: str | None = None
    grid: dict[str, list[Any]] | None = None
    cases: list[dict[str, Any]] | None = None


class ReportOptions(_Model):
    title: str | None = None
    #: Sections of ``report.html``; ``auto`` picks those the data supports.
    sections: list[
        Literal["auto", "summary", "aggregate", "delay", "delay_map", "paper_table2", "paper_table3"]
    ] = ["auto"]
    #: Which part holds Table 2 and Table 3 rows (``paper_table*`` sections).
    table2_part: str = "table2"
    table3_parts: list[str] = ["table3_reference", "table3_jsbsim"]


class SweepSpec(_Model):
    """A validated sweep file (see the module docstring)."""

    name: str = Field(min_length=1)
    description: str = ""
    base: str | None = None
    grid: dict[str, list[Any]] | None = None
    cases: list[dict[str, Any]] | None = None
    parts: list[SweepPart] | None = None
    #: Formation-error tolerance of ``convergence_time_s`` (m).
    tolerance_m: float = Field(default=1.0, gt=0)
    #: Globs of flattened summary columns kept in the table (``None``: all).
    metrics: list[str] | None = None
    #: ``full``: each run's time series and summary (``RunResult.save``); ``summary``: summary only.
    save: Literal["full", "summary"] = "full"
    #: Certify each distinct (graph, gains, d, rho) once and attach it to its runs.
    certificate: bool = True
    report: ReportOptions = ReportOptions()

    @field_validator("name")
    @classmethod
    def _safe_name(cls, v: str) -> str:
        return plain_name(v)

    def all_parts(self) -> list[SweepPart]:
        """The parts to run: ``parts`` plus, when the top level has a grid or cases, a ``main`` part."""
        out = list(self.parts or [])
        if self.grid is not None or self.cases is not None or not out:
            out.insert(0, SweepPart(name="main", base=self.base, grid=self.grid, cases=self.cases))
        return out


# ----- planning --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RunPlan:
    """One run of a sweep: where it comes from and the validated scenario it runs."""

    run_id: str
    index: int
    part: str
    label: str | None
    base: str
    overrides: dict[str, Any]
    #: ``Scenario.model_dump(mode="json")`` of the validated scenario.
    scenario: dict[str, Any]
    scenario_sha: str
    cert_key: str


@dataclass
class SweepPlan:
    spec: SweepSpec
    sweep_file: Path
    runs: list[RunPlan]
    override_keys: list[str]


def _sha(obj: Any, n: int = 12) -> str:
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:n]


def check_scenario_key(dotted: str, source: str = "grid") -> None:
    """Raise :class:`InputError` unless ``dotted`` names a field of :class:`cosim.scenario.Scenario`."""
    model: type[BaseModel] = Scenario
    parts = dotted.split(".")
    for depth, key in enumerate(parts):
        fields = model.model_fields
        if key not in fields:
            where = ".".join(parts[:depth]) or "the top level"
            raise InputError(f"{source}: {dotted!r}", dotted,
                             f"not a scenario key; allowed in {where}: {', '.join(sorted(fields))}")
        ann = fields[key].annotation
        if depth < len(parts) - 1:
            if not (isinstance(ann, type) and issubclass(ann, BaseModel)):
                raise InputError(f"{source}: {dotted!r}", dotted, f"'{key}' is a value, not a section")
            model = ann
        elif isinstance(ann, type) and issubclass(ann, BaseModel):
            raise InputError(f"{source}: {dotted!r}", dotted,
                             f"'{key}' is a section; name one of its keys: {', '.join(sorted(ann.model_fields))}")


def load_sweep_spec(path: str | Path) -> SweepSpec:
    path = Path(path)
    data = read_toml(path, "sweep")
    if "agents" in data and "base" not in data:
        raise InputError("sweep", str(path), "is a scenario file (it has [agents]): run it with `cosim run`, "
                         "or give a sweep file (see scenarios/sweeps/)")
    try:
        return SweepSpec.model_validate(data)
    except ValidationError as exc:
        raise InputError("sweep", str(path), format_validation_error(exc, "sweep file", "cosim/campaign.py",
                                                                      model=SweepSpec)) from None


def _expand_part(part: SweepPart, source: str) -> list[tuple[str | None, dict[str, Any]]]:
    """(label, overrides) for every run of a part, in a stable order."""
    if part.grid is not None and not part.grid and part.cases is None:
        raise InputError(f"{source}.grid", {}, "is empty: give at least one dotted scenario key with a list of values")
    grid = part.grid or {}
    for key, values in grid.items():
        check_scenario_key(key, f"{source}.grid")
        if not isinstance(values, list) or len(values) == 0:
            raise InputError(f"{source}.grid.{key}", values, "needs a non-empty list of values")
    cases: list[dict[str, Any]] = list(part.cases) if part.cases is not None else [{}]
    if part.cases is not None and not cases:
        raise InputError(f"{source}.cases", [], "needs at least one case (or leave it out)")
    for k, case in enumerate(cases):
        label = case.get("label")
        if label is not None and not (isinstance(label, str) and label.strip()):
            raise InputError(f"{source}.cases[{k}].label", label, "a label is a non-empty string (it names the "
                             "case in tables); quote it, e.g. label = \"3\"")
        for key in case:
            if key in RESERVED_CASE_KEYS:
                continue
            check_scenario_key(key, f"{source}.cases[{k}]")
            if key in grid:
                raise InputError(f"{source}.cases[{k}].{key}", case[key], "is also a grid key; set it in one place")
    keys = list(grid)
    out = []
    for case in cases:
        label = case.get("label")
        base_over = {k: v for k, v in case.items() if k not in RESERVED_CASE_KEYS}
        for values in itertools.product(*(grid[k] for k in keys)):
            out.append((label, {**base_over, **dict(zip(keys, values, strict=True))}))
    return out


def _cert_key(sc: Scenario) -> str:
    """What a certificate depends on (the inputs of :func:`cosim.stability.certify_scenario`): the loops it
    certifies (graph, gains, law, delay class, network, the law's hold) and the certificate options -- not
    seeds or initial states."""
    from cosim.stability import loop_from_scenario

    loops = [loop_from_scenario(sc, "flown").describe()]
    if sc.model == "both":
        loops.append(loop_from_scenario(sc, "reference").describe())
    for lp in loops:
        lp.pop("label", None), lp.pop("summary", None)
    return _sha({"adjacency": sc.build_topology().adjacency.tolist(), "loops": loops,
                 "certificate": sc.certificate.model_dump(mode="json")}, 16)


def plan_sweep(sweep_file: str | Path) -> SweepPlan:
    """Read, check and expand a sweep file; every run's scenario is validated here (nothing runs)."""
    sweep_file = Path(sweep_file)
    spec = load_sweep_spec(sweep_file)
    parts = spec.all_parts()
    names = [p.name for p in parts]
    if len(set(names)) != len(names):
        raise InputError("sweep.parts", names, "part names must be unique")
    runs: list[RunPlan] = []
    seen: dict[str, str] = {}
    override_keys: list[str] = []
    base_cache: dict[Path, dict[str, Any]] = {}
    for part in parts:
        source = "sweep" if part.name == "main" else f"parts[{part.name}]"
        base = part.base or spec.base
        if base is None:
            raise InputError(f"{source}.base", None, "needs a base scenario (path relative to the sweep file)")
        base_path = (sweep_file.parent / base).resolve()
        if base_path not in base_cache:
            base_cache[base_path] = read_toml(base_path, f"{source}.base")
            refuse_sweep_file(base_cache[base_path], base_path, f"{source}.base",
                              "a sweep's base must be a scenario file (see scenarios/)")
        base_data = base_cache[base_path]
        for label, overrides in _expand_part(part, source):
            for key in overrides:
                if key not in override_keys:
                    override_keys.append(key)
            where = f"{source} run {json.dumps(overrides, default=str)}"
            sc = scenario_from_dict(apply_overrides(base_data, overrides), where)
            dumped = sc.model_dump(mode="json")
            run_id = _sha({"base": base, "overrides": overrides})
            if run_id in seen:
                raise InputError(where, overrides, f"duplicates run {run_id} of {seen[run_id]}; every run must differ")
            seen[run_id] = source
            runs.append(RunPlan(run_id, len(runs), part.name, label, base, overrides, dumped, _sha(dumped, 16),
                                _cert_key(sc)))
    return SweepPlan(spec, sweep_file, runs, override_keys)


# ----- work done in a worker process --------------------------------------------------------------
def _default_run(sc: Scenario) -> Any:
    """The run of one scenario, as ``cosim.api.run`` makes it (:mod:`cosim.runner`; without the certificate,
    which a sweep makes once per loop): the ideal reference, or JSBSim with its reference and point-mass
    runs. Judged and summarised in :func:`_finish_run`."""
    from cosim import runner

    model, error = runner.aircraft_model(sc)
    return runner.fly_models(sc, model=model, model_error=error)


def execute_certificate(scenario: dict[str, Any]) -> dict[str, Any]:
    """Certificate of one scenario (a worker task); errors are returned, not raised."""
    from cosim import runner

    sc = Scenario.model_validate(scenario)
    model, _error = runner.aircraft_model(sc)  # the aircraft's loop and the region need the identification
    cert = runner.certificate(sc, model)
    if "error" in cert:  # a failed certificate must not stop the sweep
        return {"ok": False, "error": cert["error"]}
    return {"ok": True, "certificate": cert}


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _finish_run(task: dict[str, Any], result: Any, exc: BaseException | None, t0: float) -> dict[str, Any]:
    """Summarise one run and write its folder: under a temporary name, then renamed into place
    (``runs/<id>`` is either complete or absent). An exception becomes a ``failed`` record."""
    from cosim import runner
    from cosim.results import to_jsonable

    run_dir = Path(task["run_dir"])
    record: dict[str, Any] = {"run_id": task["run_id"], "scenario_sha": task["scenario_sha"],
                              "overrides": task["overrides"], "part": task["part"], "label": task["label"],
                              "pid": os.getpid()}
    for key in ("batched", "batch_error"):  # how a reference run was integrated (execute_reference_batch)
        if key in task:
            record[key] = task[key]
    tmp = run_dir.with_name(f".{run_dir.name}.{uuid.uuid4().hex}.tmp")
    interrupted = exc is None and (result.status.kind == "interrupted" or any(
        st.kind == "interrupted" for st in getattr(result, "model_status", {}).values()))
    if interrupted:  # not done (any of its models): leave no record, a resume runs it again
        record.update(status="interrupted", reason=result.status.reason, error=None, summary={},
                      wall_s=time.perf_counter() - t0)
        return record
    try:
        if exc is not None:
            raise exc
        # as cosim.api.run: the certificate, the metrics at the sweep's tolerance, then the monitors' judgement
        runner.judge(result, task.get("certificate"), task["tolerance_m"])
        full = task["save"] == "full"
        result.save(tmp, csv=full)
        if not full:  # the files of a single run without its time series
            (tmp / "timeseries.parquet").unlink()
        record["git_commit"] = _provenance().get("git_commit")
        record.update(status=result.status.kind, reason=result.status.reason, error=None,
                      summary=to_jsonable(result.summary))
    except Exception as err:
        tmp.mkdir(parents=True, exist_ok=True)
        record.update(status="failed", reason=f"{type(err).__name__}: {err}",
                      error="".join(traceback.format_exception(err)), summary={})
    record["wall_s"] = time.perf_counter() - t0
    (tmp / "record.json").write_text(json.dumps(record, indent=2, allow_nan=False, default=str) + "\n")
    if run_dir.exists():  # a stale or outdated folder
        shutil.rmtree(run_dir)
    os.replace(tmp, run_dir)
    return record


_PROVENANCE: dict[str, Any] = {}


def _provenance() -> dict[str, Any]:
    """Package versions and git commit, once per worker process (the code a worker runs is fixed)."""
    if not _PROVENANCE:
        from cosim.provenance import provenance

        _PROVENANCE.update(provenance())
    return _PROVENANCE


def execute_run(task: dict[str, Any]) -> dict[str, Any]:
    """Run one scenario and write its folder (a worker task). Returns the run's record.

    Exceptions become a ``failed`` record: a run never stops the sweep.
    """
    t0 = time.perf_counter()
    try:
        sc = Scenario.model_validate(task["scenario"])
        run_fn: RunFn = task.get("run_fn") or _default_run
        return _finish_run(task, run_fn(sc), None, t0)
    except Exception as exc:
        return _finish_run(task, None, exc, t0)


def _batch_key(scenario: dict[str, Any]) -> str:
    """Runs that differ only in their seed share the law and can be integrated as one batch."""
    return _sha({k: v for k, v in scenario.items() if k not in ("seed", "name", "description")}, 16)


def execute_reference_batch(tasks: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Reference-only runs differing only in their seed, as one batch (a worker task).

    Each record says how it was integrated: ``batched`` (the batch size) on the fast path. If the batch
    fails as a whole, each run is retried alone so one bad run cannot take others down, and its record
    carries ``batch_error`` (the batch's exception): the fallback is never silent (a broken fast path
    would otherwise hide behind correct, slower single runs; ``timing.json`` counts these runs).
    """
    t0 = time.perf_counter()
    try:
        results = simulate_scenarios([Scenario.model_validate(task["scenario"]) for task in tasks])
    except Exception as exc:
        why = f"{type(exc).__name__}: {exc}"
        return [execute_run({**task, "batch_error": why}) for task in tasks]
    share = (time.perf_counter() - t0) / len(tasks)  # each run's share of the batch's wall time
    return [_finish_run({**task, "batched": len(tasks)}, res, None, time.perf_counter() - share)
            for task, res in zip(tasks, results, strict=True)]


# ----- executors ----------------------------------------------------------------------------------
class _SerialExecutor:
    """Runs tasks in this process (``workers=1``): easiest to debug."""

    name = "serial"
    slots = 1

    def submit(self, fn: Callable, *args: Any) -> cf.Future:
        fut: cf.Future = cf.Future()
        try:
            fut.set_result(fn(*args))
        except BaseException as exc:
            fut.set_exception(exc)
        return fut

    def as_completed(self, futures: Iterable) -> Iterable:
        return iter(list(futures))

    def restart(self, workers: int | None = None) -> None:
        pass

    def close(self) -> None:
        pass


@contextlib.contextmanager
def _main_script_hidden(hide: bool = True) -> Iterator[None]:
    """While worker processes start, hide the path of the user's script from ``multiprocessing``.

    The forkserver and spawn start methods make every new process (and the fork server itself) run the
    parent's ``__main__`` script again, as ``__mp_main__``, so that objects pickled by reference to it can
    be found; a script that calls :func:`run_sweep` at its top level, without an
    ``if __name__ == "__main__":`` guard, then starts a sweep in every worker, and the pool dies
    (``BrokenProcessPool``). ``multiprocessing.spawn.get_preparation_data`` sends the script's path only
    when ``__main__`` has a ``__file__`` and no ``__spec__`` (a ``python script.py`` run; ``python -m``
    and interactive sessions send no path). Nothing a sweep sends to its workers lives in ``__main__``
    (tasks are this module's functions and plain data), so the workers need not run the script. Only a
    ``run_fn`` defined in the script does (``hide=False``; such a script needs the guard).
    """
    main = sys.modules.get("__main__")
    path = getattr(main, "__file__", None)
    if not hide or main is None or path is None or getattr(main, "__spec__", None) is not None:
        yield
        return
    del main.__file__
    try:
        yield
    finally:
        main.__file__ = path


def _limit_blas_threads(threads: int) -> None:
    """A pool worker's BLAS runs ``threads`` threads, its share of the cores: with a process per core, BLAS
    threads fighting over the cores slowed eigenvalue-heavy work (the certificates' margins) up to 7x
    (tests/conftest.py)."""
    import numpy  # noqa: F401  (threadpoolctl limits the libraries that are loaded)
    from threadpoolctl import threadpool_limits

    threadpool_limits(threads)


class _PoolExecutor:
    """A local process pool (forkserver on Linux, spawn elsewhere): JSBSim instances live in workers.

    Worker processes start inside :meth:`submit` (the pool starts them on demand), with the user's script
    hidden (:func:`_main_script_hidden`) unless ``hide_main`` is false.
    """

    def __init__(self, workers: int, hide_main: bool = True):
        self.name = f"processes:{workers}"
        self.slots = workers
        self.hide_main = hide_main
        self.pool = self._new_pool()

    def _new_pool(self, workers: int | None = None) -> cf.ProcessPoolExecutor:
        method = "forkserver" if sys.platform.startswith("linux") else "spawn"
        workers = workers or self.slots
        threads = max(1, (os.cpu_count() or 1) // workers)
        return cf.ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context(method),
                                      initializer=_limit_blas_threads, initargs=(threads,))

    def restart(self, workers: int | None = None) -> None:
        """A fresh pool (after a worker died), with ``workers`` processes (default: as configured)."""
        self.pool.shutdown(wait=False, cancel_futures=True)
        self.pool = self._new_pool(workers)

    def submit(self, fn: Callable, *args: Any) -> cf.Future:
        with _main_script_hidden(self.hide_main):
            return self.pool.submit(fn, *args)

    def as_completed(self, futures: Iterable) -> Iterable:
        return cf.as_completed(list(futures))

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)


class _DaskExecutor:
    def __init__(self, address: str, timeout_s: float = DASK_CONNECT_TIMEOUT_S):
        from dask.distributed import Client
        from distributed.comm.addressing import parse_address, parse_host_port

        try:  # the form first: a malformed address would otherwise time out, and its client fail again in __del__
            scheme, location = parse_address(address)
            if scheme in ("tcp", "tls", "ws", "wss"):
                parse_host_port(location)
        except ValueError as exc:
            raise InputError("--dask", address, f"must be a Dask scheduler's address, host:port or "
                             f"tcp://host:port ({exc})") from None
        try:
            self.client = Client(address, timeout=timeout_s, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise InputError("--dask", address, f"must be the address of a running Dask scheduler "
                             f"(no answer within {timeout_s:g} s: {type(exc).__name__}: {exc})") from None
        self.name = f"dask:{address}"
        self.slots = max(1, sum(w.get("nthreads", 1) for w in self.client.scheduler_info()["workers"].values()))

    def submit(self, fn: Callable, *args: Any) -> Any:
        return self.client.submit(fn, *args, pure=False)

    def as_completed(self, futures: Iterable) -> Iterable:
        from dask.distributed import as_completed

        return as_completed(list(futures), loop=self.client.loop)

    def restart(self, workers: int | None = None) -> None:
        pass  # the scheduler reschedules the tasks of a lost worker itself

    def close(self) -> None:
        self.client.close()


#: Most local worker processes (each holds a JSBSim fleet, ~100 MB): beyond a machine's cores they only queue;
#: a larger sweep wants a Dask cluster.
MAX_LOCAL_WORKERS = 256


def _make_executor(workers: int | None, dask_address: str | None, run_fn: RunFn | None = None):
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int)
                                or not 1 <= workers <= MAX_LOCAL_WORKERS):
        raise InputError("--workers", workers, f"must be an integer in [1, {MAX_LOCAL_WORKERS}] local processes "
                         "(default: the CPU count; a cluster: --dask)")
    if dask_address is not None:
        return _DaskExecutor(dask_address)
    workers = workers if workers is not None else os.cpu_count() or 1
    if workers == 1:
        return _SerialExecutor()
    return _PoolExecutor(workers, hide_main=getattr(run_fn, "__module__", None) != "__main__")


# ----- results ----------------------------------------------------------------------------------------
def flatten_summary(record: dict[str, Any]) -> dict[str, Any]:
    """Flat metric columns of one run record: ``ref.convergence_time_s``, ``cert.<...>`` ...

    Nested dicts become dotted names (``reference`` -> ``ref``, ``jsbsim`` -> ``jsb``,
    ``deviation`` -> ``dev``, ``certificate`` -> ``cert``); a per-agent list of numbers becomes its
    worst entry (``.max``, the largest absolute value); other lists are left out.
    """
    out: dict[str, Any] = {}

    def walk(prefix: str, obj: Any) -> None:
        if isinstance(obj, dict):
            for k, v in obj.items():
                k = _PREFIX.get(k, k) if not prefix else k
                walk(f"{prefix}.{k}" if prefix else k, v)
        elif isinstance(obj, list):
            nums = [x for x in obj if isinstance(x, int | float) and not isinstance(x, bool)]
            if obj and len(nums) == len(obj):
                out[f"{prefix}.max"] = float(max(abs(x) for x in nums))
        elif obj is None or isinstance(obj, bool | int | float | str):
            out[prefix] = obj

    summary = dict(record.get("summary") or {})
    for key in ("scenario", "seed", "n_agents", "tolerance_m"):
        summary.pop(key, None)
    walk("", summary)
    # Wall-clock times of the certificate's solves differ from call to call: not results, left out
    # (the table of a sweep is then identical wherever and whenever it runs).
    return {k: v for k, v in out.items() if not (k.startswith("cert.") and _WALL_TIME.search(k))}


_WALL_TIME = re.compile(r"(^|\.|_)(time_s|solve_s)$")


def _column(values: list[Any]) -> list[Any] | np.ndarray:
    """Integers as int64; numbers with None as floats (NaN); lists/dicts as JSON text; the rest unchanged."""
    if values and all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        return np.array(values, dtype=np.int64)
    if all(v is None or (isinstance(v, int | float) and not isinstance(v, bool)) for v in values) and any(
        v is not None for v in values
    ):
        return np.array([np.nan if v is None else float(v) for v in values])
    return [json.dumps(v) if isinstance(v, list | dict) else v for v in values]


def build_table(plan: SweepPlan, records: dict[str, dict[str, Any]],
                certificates: dict[str, dict[str, Any]] | None = None) -> pd.DataFrame:
    """One row per planned run (in plan order): id, part, label, overrides, status, metrics and the
    flattened certificate of the run's graph, gains and (d, rho) (``cert.*``)."""
    rows = []
    for run in plan.runs:
        rec = dict(records.get(run.run_id, {}))
        cert = (certificates or {}).get(run.cert_key)
        if cert is not None:
            shown = cert.get("certificate") if cert.get("ok") else {"error": cert.get("error")}
            rec["summary"] = {**(rec.get("summary") or {}), "certificate": shown}
        row: dict[str, Any] = {"run_id": run.run_id, "part": run.part, "label": run.label}
        for key in plan.override_keys:
            row[key] = run.overrides.get(key)
        row["status"] = rec.get("status", "missing")
        row["reason"] = rec.get("reason") or ""
        metrics = flatten_summary(rec)
        if plan.spec.metrics is not None:
            metrics = {k: v for k, v in metrics.items() if any(fnmatch.fnmatchcase(k, g) for g in plan.spec.metrics)}
        row.update(metrics)
        rows.append(row)
    cols: dict[str, None] = {}
    for row in rows:
        cols.update(dict.fromkeys(row))
    return pd.DataFrame({c: _column([row.get(c) for row in rows]) for c in cols})


def select_metrics(full: pd.DataFrame, plan: SweepPlan) -> tuple[pd.DataFrame, list[str]]:
    """The sweep's table from the table of every metric (:func:`build_table` with ``metrics`` unset): the
    sweep file's ``metrics`` globs keep their columns; also the globs that match no column of any completed
    run (a misspelt glob would otherwise drop its columns in silence; none are named when no run completed)."""
    globs = plan.spec.metrics
    if globs is None:
        return full, []
    fixed = {"run_id", "part", "label", *plan.override_keys, "status", "reason"}
    table = full[[c for c in full.columns if c in fixed or any(fnmatch.fnmatchcase(c, g) for g in globs)]]
    done = full[full["status"] == "completed"]
    present = [c for c in done.columns if c not in fixed and done[c].notna().any()]
    unmatched = [] if done.empty else [g for g in globs if not any(fnmatch.fnmatchcase(c, g) for c in present)]
    return table.reset_index(drop=True), unmatched


@dataclass
class SweepResult:
    """What a sweep produced.

    Attributes:
        table: one row per run (see :func:`build_table`).
        out: the sweep folder.
        records: run id -> record (status, overrides, summary, wall time, worker pid).
        timing: wall time (s) of the whole call, runs computed / skipped / failed, executor.
    """

    table: pd.DataFrame
    out: Path
    plan: SweepPlan
    records: dict[str, dict[str, Any]]
    timing: dict[str, Any] = field(default_factory=dict)
    report: Path | None = None

    def to_pandas(self) -> pd.DataFrame:
        return self.table.copy()


def _load_record(run_dir: Path, scenario_sha: str) -> dict[str, Any] | None:
    path = run_dir / "record.json"
    if not path.is_file():
        return None
    try:
        rec = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return rec if rec.get("scenario_sha") == scenario_sha else None


def _progress(enabled: bool):
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    disable=not enabled, transient=False)


def run_sweep(
    sweep_file: str | Path,
    workers: int | None = None,
    dask_address: str | None = None,
    out: str | Path | None = None,
    progress: bool = False,
    report: bool = True,
    retry_failed: bool = False,
    run_fn: RunFn | None = None,
    batch_size: int = 32,
    overwrite: bool = False,
) -> SweepResult:
    """Run (or resume) a sweep; write runs, ``table.parquet``/``table.csv`` and ``report.html``.

    Args:
        sweep_file: the sweep TOML (see the module docstring).
        workers: local worker processes (default: CPU count; ``1`` runs in this process).
        dask_address: a Dask scheduler (``tcp://host:8786``) to run on instead of local processes;
            the workers must see the output folder (a shared file system) and have cosim installed.
        out: the sweep folder (default ``reports/sweeps/<name>``).
        progress: show a progress bar.
        report: write ``report.html``.
        retry_failed: run again the runs recorded as failed (default: keep their record).
        run_fn: replaces the run of a scenario (:func:`_default_run`; a picklable ``Scenario -> RunResult``;
            for tests).
        batch_size: at most this many reference-only runs that differ only in their seed are
            integrated together (:func:`cosim.reference.simulate_scenarios`, identical numbers, much faster);
            1 turns the fast path off (each run is then a batch of one).
        overwrite: delete cosim's output in ``out`` first (:func:`cosim.output.prepare_output_dir`);
            without it a folder of another sweep or of a single run is refused, and a folder of this
            sweep (same ``name``) is resumed.

    Raises:
        InputError: bad sweep file, unknown key, empty grid, invalid run, unreachable Dask scheduler
            -- all before any run starts.
    """
    t_start = time.perf_counter()
    plan = plan_sweep(sweep_file)
    spec = plan.spec
    out_dir = Path(out) if out is not None else default_sweep_dir(spec.name)
    from cosim.output import mark_sweep, prepare_output_dir

    executor = _make_executor(workers, dask_address, run_fn)  # fails (InputError) before anything is written
    try:
        prepare_output_dir(out_dir, overwrite, sweep=spec.name, option="out")
        runs_dir = out_dir / "runs"
        cert_dir = out_dir / "certificates"
        runs_dir.mkdir(parents=True, exist_ok=True)
        mark_sweep(out_dir, spec.name)
        for stale in runs_dir.glob(".*.tmp"):  # left by a run killed while writing (one sweep per folder)
            shutil.rmtree(stale, ignore_errors=True)
        records: dict[str, dict[str, Any]] = {}
        todo: list[RunPlan] = []
        for run in plan.runs:
            rec = _load_record(runs_dir / run.run_id, run.scenario_sha)
            if rec is not None and not (retry_failed and rec.get("status") == "failed"):
                records[run.run_id] = rec
            else:
                todo.append(run)
        skipped = len(records)

        with _progress(progress) as bar:
            # Certificates live apart from the runs (one per distinct graph/gains/d/rho): a resumed sweep
            # computes the missing ones without running any simulation again. Failed ones are retried.
            certs: dict[str, Any] = {}
            if spec.certificate:
                cert_dir.mkdir(exist_ok=True)
                needed: dict[str, RunPlan] = {}
                for run in plan.runs:
                    path = cert_dir / f"{run.cert_key}.json"
                    if run.cert_key in certs or run.cert_key in needed:
                        continue
                    if path.is_file():
                        certs[run.cert_key] = json.loads(path.read_text())
                    else:
                        needed[run.cert_key] = run
                if needed:
                    task = bar.add_task("certificates", total=len(needed))
                    futs = {executor.submit(execute_certificate, r.scenario): k for k, r in needed.items()}
                    for fut in executor.as_completed(futs):
                        key = futs[fut]
                        certs[key] = _cert_result(fut)
                        if certs[key].get("ok"):
                            _write_atomic(cert_dir / f"{key}.json", json.dumps(certs[key], indent=2, default=str))
                        bar.advance(task)
            task = bar.add_task(f"sweep {spec.name}", total=len(plan.runs), completed=skipped)
            payloads = {}
            for run in todo:
                cert = certs.get(run.cert_key)
                payloads[run.run_id] = {
                    "run_id": run.run_id, "scenario_sha": run.scenario_sha, "overrides": run.overrides,
                    "part": run.part, "label": run.label, "scenario": run.scenario,
                    "run_dir": str((runs_dir / run.run_id).resolve()), "save": spec.save,
                    "tolerance_m": spec.tolerance_m, "run_fn": run_fn,
                    "certificate": (cert or {}).get("certificate") if (cert or {}).get("ok") else None,
                }
            failed_here = 0
            pending = _chunks(todo, run_fn, batch_size, executor.slots)
            isolate = False  # after a worker died: one worker, tasks in order, to find the one that kills it
            while pending:
                futs = {}
                for chunk in pending:
                    if len(chunk) == 1:
                        futs[executor.submit(execute_run, payloads[chunk[0].run_id])] = chunk
                    else:
                        futs[executor.submit(execute_reference_batch, [payloads[r.run_id] for r in chunk])] = chunk
                order = {id(chunk): k for k, chunk in enumerate(pending)}
                pending = []
                for fut in executor.as_completed(futs):
                    chunk = futs[fut]
                    try:
                        got = fut.result()
                        recs = got if isinstance(got, list) else [got]
                    except BrokenProcessPool:
                        # A worker process died (e.g. a crash in a native library): every unfinished task of
                        # the pool fails with it. Those tasks run again (below); only the culprit fails.
                        pending.append(chunk)
                        continue
                    except Exception as exc:  # the task failed outside the run (e.g. Dask KilledWorker)
                        recs = [_worker_failure(r, f"{type(exc).__name__}: {exc}") for r in chunk]
                    for rec in recs:
                        failed_here += rec.get("status") == "failed"
                        records[rec["run_id"]] = rec
                    bar.advance(task, len(recs))
                if not pending:
                    break
                pending.sort(key=lambda c: order[id(c)])
                if isolate:
                    # One worker runs the tasks in submission order: the first unfinished one killed it.
                    culprit = pending.pop(0)
                    if len(culprit) > 1:  # a batch: find the run inside it
                        pending = [[r] for r in culprit] + pending
                    else:
                        rec = _worker_failure(culprit[0], "its worker process died (a crash, not an exception)")
                        failed_here += 1
                        records[culprit[0].run_id] = rec
                        bar.advance(task, 1)
                        isolate = False
                else:
                    isolate = True
                executor.restart(1 if isolate else None)
    finally:
        executor.close()

    every = SweepPlan(plan.spec.model_copy(update={"metrics": None}), plan.sweep_file, plan.runs, plan.override_keys)
    table, unmatched = select_metrics(build_table(every, records, certs), plan)
    _write_table(table, out_dir)
    timing = {
        "executor": executor.name, "wall_s": time.perf_counter() - t_start, "runs": len(plan.runs),
        "computed": len(plan.runs) - skipped, "skipped": skipped,
        "failed": int((table["status"] == "failed").sum()), "failed_now": failed_here,
        "batch_errors": sum("batch_error" in records[r.run_id] for r in todo if r.run_id in records),
        "run_wall_s_sum": float(sum((records[r.run_id].get("wall_s") or 0.0) for r in todo if r.run_id in records)),
        "unmatched_metrics": unmatched,
    }
    _write_atomic(out_dir / "timing.json", json.dumps(timing, indent=2) + "\n")
    result = SweepResult(table=table, out=out_dir, plan=plan, records=records, timing=timing)
    if report:
        from cosim.report.sweep import write_sweep_report

        result.report = write_sweep_report(result, out_dir / "report.html")
    return result


def default_sweep_dir(name: str) -> Path:
    """Where a sweep named ``name`` writes unless told otherwise: ``reports/sweeps/<name>``."""
    return Path("reports") / "sweeps" / name


def _chunks(todo: list[RunPlan], run_fn: RunFn | None, batch_size: int, slots: int) -> list[list[RunPlan]]:
    """Tasks: reference-only runs that differ only in their seed, with a seed-independent delay, go
    together in batches (the fast path) of at most ``batch_size``, split so that every worker slot gets
    work; the rest run alone. Batched runs give bit-identical numbers to runs alone (tested)."""
    if run_fn is not None or batch_size <= 1:
        return [[r] for r in todo]
    groups: dict[str, list[RunPlan]] = {}
    singles = []
    for run in todo:
        # Only seed-independent delays: the simulator aligns its step with the first propagated
        # discontinuity when every run of a batch shares it, so a batch of different delay signals
        # (sinusoidal phases, random delays drawn per seed) would integrate with another step and give
        # (slightly) different numbers than the run alone.
        # (A fault timeline is flown by cosim.pointmass, not by the batch simulator.)
        if (run.scenario.get("model") == "reference" and run.scenario["delay"]["kind"] in ("none", "constant")
                and not run.scenario.get("faults")):
            groups.setdefault(_batch_key(run.scenario), []).append(run)
        else:
            singles.append([run])
    chunks = []
    n_ref = sum(len(g) for g in groups.values())
    size = max(1, min(batch_size, math.ceil(n_ref / max(1, 2 * slots))))
    for group in groups.values():
        chunks.extend(group[i:i + size] for i in range(0, len(group), size))
    return singles + chunks  # the long (JSBSim) runs first


def _worker_failure(run: RunPlan, why: str) -> dict[str, Any]:
    """A failed record for a run whose worker failed (kept in the table, not on disk: retried next time)."""
    return {"run_id": run.run_id, "scenario_sha": run.scenario_sha, "status": "failed",
            "reason": f"worker failed: {why}", "summary": {}}


def _cert_result(fut: Any) -> dict[str, Any]:
    try:
        return fut.result()
    except Exception as exc:
        return {"ok": False, "error": f"worker failed: {type(exc).__name__}: {exc}"}


def _write_table(table: pd.DataFrame, out_dir: Path) -> None:
    for name, writer in (("table.parquet", lambda p: table.to_parquet(p, index=False)),
                         ("table.csv", lambda p: table.to_csv(p, index=False, float_format="%.10g"))):
        tmp = out_dir / f".{name}.{uuid.uuid4().hex}.tmp"
        writer(tmp)
        os.replace(tmp, out_dir / name)


def load_sweep_table(out_dir: str | Path) -> pd.DataFrame:
    """The table of a finished sweep folder."""
    path = Path(out_dir) / "table.parquet"
    if not path.is_file():
        raise InputError("sweep folder", str(out_dir), "must hold a table.parquet written by cosim sweep")
    return pd.read_parquet(path)
