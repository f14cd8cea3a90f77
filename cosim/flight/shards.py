"""Fleets on every core: shards of aircraft in worker processes, in lockstep through shared memory.

JSBSim's ``run()`` holds the GIL, so aircraft step in parallel only in separate processes, and instances
cannot be pickled: each worker creates, trims and engages its own shard (a contiguous block of agents)
from the same inputs the single-process path uses, and steps it. The first shard flies in the parent itself,
between sending the workers their step and collecting their answers: W shards take W processes, one per core
(a parent that only waited made W + 1 processes on W cores, and every wake-up of a worker preempted it). The
parent also keeps everything else (the network, the law, guidance, the checks, the recording) and talks to
the worker shards through

* two shared-memory arrays (``multiprocessing.shared_memory``): ``raw`` ``(n, FULL_WIDTH)``, where each
  worker writes its rows of :meth:`cosim.flight.fleet.LocalShard.raw`, and ``targets`` ``(n, 5)``, where
  the parent writes the autopilots' targets;
* one pipe per worker carrying the lockstep: at every event of the loop the parent sends
  ``("step", steps, full, new_targets)``; the worker writes the new targets into its aircraft (if any),
  flies ``steps`` FDM steps, writes its raw rows and answers ``("ok",)``.

The parent converts the assembled ``(n, W)`` raw array with the very code the single-process fleet uses,
and every worker performs on its aircraft the operations :class:`~cosim.flight.fleet.LocalShard` performs,
in the same order: a sharded run is bit-identical to a one-process run (``tests/test_shards.py``).

Workers start by ``fork`` on Linux when the parent runs a single thread, else through ``forkserver``
(``spawn`` off Linux; with these two a script that flies a sharded fleet needs the usual
``if __name__ == "__main__":`` guard). A worker creates its own JSBSim instances and never touches the
parent's. A worker that fails sends its error back and the parent raises it;
workers are daemonic, so they die with the parent.
"""

from __future__ import annotations

import itertools
import multiprocessing as mp
import os
import sys
import threading
import time
import traceback
from multiprocessing import shared_memory

import numpy as np

from cosim.errors import FlightSetupError, InputError
from cosim.flight.autopilot import TARGET_PROPERTIES
from cosim.flight.fleet import CONTROL_WIDTH, FULL_WIDTH

#: Fleet size from which ``flight.workers`` defaults to one worker per core. Measured with
#: ``benchmarks/bench_cosim.py`` on the project's 2-core machine (480 Hz, 20 Hz control, 2 workers): a
#: lockstep round trip costs 40 us at best, 150 us typically on a busy machine, against 24 FDM steps of
#: about 10 us per aircraft per control tick; the sharded 8-UAV fleet was no faster in wall time on a busy
#: machine (0.97x; 1.4x in CPU time), the 10-UAV fleet 1.19-1.29x faster (1.55-1.76x in CPU time). With the
#: aircraft-major schedule (December 2026, best of 3, load 0.3-1.1): 1.20x, 1.16x, 1.11x, 1.22x, 1.21x and
#: 1.41x at 6, 8, 10, 12, 16 and 20 UAVs, and 1.01-1.41x at 10 UAVs over four runs: kept at 10.
SHARD_MIN_FLEET = 10


def cores() -> int:
    """Cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def resolve_workers(requested: int | None, n: int) -> int:
    """Worker processes for a fleet of ``n``: ``requested`` (at most ``n``), or by default one per core when
    ``n >= SHARD_MIN_FLEET`` and this is the main process (a sweep's worker process has its own core to
    itself already), else 1."""
    if requested is not None:
        return max(1, min(int(requested), n))
    if n >= SHARD_MIN_FLEET and mp.parent_process() is None:
        return max(1, min(cores(), n))
    return 1


def shard_rows(n: int, workers: int) -> list[range]:
    """Contiguous, as even as possible blocks of ``range(n)``, one per worker (``min(workers, n)`` blocks)."""
    w = max(1, min(int(workers), n))
    edges = np.linspace(0, n, w + 1).round().astype(int)
    return [range(int(a), int(b)) for a, b in itertools.pairwise(edges.tolist())]


def _context():
    """``fork`` on Linux in a single-threaded process (fast, and the caller's script is not re-imported);
    ``forkserver`` when other threads run (forking them is unsafe); ``spawn`` elsewhere."""
    if sys.platform.startswith("linux"):
        if threading.active_count() == 1:
            return mp.get_context("fork")
        ctx = mp.get_context("forkserver")
        ctx.set_forkserver_preload(["cosim.flight.shards"])
        return ctx
    return mp.get_context("spawn")


class ShardedBackend:
    """The raw-I/O backend of :class:`cosim.flight.fleet.JsbsimFleet` with the aircraft in worker processes.

    Parameters
    ----------
    model, frame, dt_s, root:
        As for :class:`cosim.flight.aircraft.Aircraft`.
    seeds, positions, velocities:
        ``(n,)`` JSBSim seeds and ``(n, 3)`` initial states (m, m/s, shared NED) of the whole fleet.
    params:
        The :class:`cosim.flight.autopilot.AutopilotParams` every autopilot is engaged with.
    workers:
        Number of shards (at most ``n``): the first flies in this process, each other one in a worker process.
    winds, environments:
        ``(n, 3)`` steady wind at each start (m/s, NED; None: still air) and the per-aircraft
        :class:`cosim.flight.environment.AircraftEnvironment` (None: none), applied after engagement.

    After construction :attr:`info` holds, per agent, ``(stall_speed_mps, altitude_m, mass_kg)`` and
    :attr:`errors` the ``(agent, error)`` pairs of aircraft that could not start (the backend is then
    closed and unusable).
    """

    def __init__(self, model, frame, dt_s, root, seeds, positions, velocities, params, workers: int,
                 winds=None, environments=None):
        self.n = len(seeds)
        self.rows = shard_rows(self.n, workers)
        self._raw_shm = shared_memory.SharedMemory(create=True, size=self.n * FULL_WIDTH * 8)
        self._tgt_shm = shared_memory.SharedMemory(create=True, size=self.n * len(TARGET_PROPERTIES) * 8)
        self._raw = np.ndarray((self.n, FULL_WIDTH), dtype=float, buffer=self._raw_shm.buf)
        self._targets = np.ndarray((self.n, len(TARGET_PROPERTIES)), dtype=float, buffer=self._tgt_shm.buf)
        self._pending, self._new_targets = 0, False
        self._conns, self._procs = [], []
        self._local, self._local_aircraft = None, []
        self.info = np.full((self.n, 3), np.nan)
        self.worker_cpu_s: list[float | None] = []
        self.errors: list[tuple[int, BaseException]] = []
        ctx = _context()
        try:
            def inputs(rows):  # _build_shard's arguments for the agents ``rows``
                air = ([None if winds is None else winds[i] for i in rows],
                       [None if environments is None else environments[i] for i in rows])
                return (rows, model, frame, dt_s, str(root), [int(seeds[i]) for i in rows],
                        np.asarray(positions)[rows.start:rows.stop], np.asarray(velocities)[rows.start:rows.stop],
                        params, air)

            for rows in self.rows[1:]:
                parent, child = ctx.Pipe()
                args = (child, self._raw_shm.name, self._tgt_shm.name, self.n, inputs(rows))
                proc = ctx.Process(target=_worker, args=args, daemon=True)
                proc.start()
                child.close()
                self._conns.append(parent)
                self._procs.append(proc)
            # the first shard flies here, in the parent, built after the fork so that no worker inherits it: W
            # shards take W processes, one per core, where a parent waiting on W workers made W + 1
            self._start_local(inputs(self.rows[0]))
            for conn, rows in zip(self._conns, self.rows[1:], strict=True):
                reply = self._receive(conn)
                if reply[0] == "ready":
                    self.info[rows.start:rows.stop] = reply[1]
                else:  # ("start-failed", [(agent, error as data), ...])
                    self.errors.extend((i, _rebuild(err)) for i, err in reply[1])
            self.errors.sort(key=lambda e: e[0])
        except BaseException:
            self.close()
            raise
        if self.errors:
            self.close()

    def _start_local(self, inputs: tuple) -> None:
        """Build the first shard here from :func:`_build_shard`'s ``inputs``."""
        rows = inputs[0]
        shard, aircraft, failed, info = _build_shard(*inputs)
        self._local, self._local_aircraft = shard, aircraft
        if failed:
            self.errors.extend((i, _rebuild(err)) for i, err in failed)
            return
        self.info[rows.start:rows.stop] = np.array(info)
        self._raw[rows.start:rows.stop] = shard.raw(True)

    @staticmethod
    def _receive(conn):
        try:
            reply = conn.recv()
        except (EOFError, OSError):
            raise FlightSetupError("a fleet worker process died") from None
        if reply[0] == "error":
            raise FlightSetupError(f"fleet worker failed: {reply[1]}")
        return reply

    def advance(self, steps: int) -> None:
        """Steps are flown at the next :meth:`raw` (one round trip per event of the loop)."""
        self._pending += int(steps)

    def raw(self, full: bool) -> np.ndarray:
        msg = ("step", self._pending, bool(full), self._new_targets)
        for conn in self._conns:
            try:
                conn.send(msg)
            except OSError:  # a broken pipe: the worker is gone
                raise FlightSetupError("a fleet worker process died") from None
        rows = self.rows[0]  # the parent's shard flies while the workers fly theirs
        if self._new_targets:
            self._local.write_targets(self._targets[rows.start:rows.stop])
        self._local.advance(self._pending)
        self._raw[rows.start:rows.stop, :FULL_WIDTH if full else CONTROL_WIDTH] = self._local.raw(full)
        for conn in self._conns:
            self._receive(conn)
        self._pending, self._new_targets = 0, False
        return self._raw[:, :FULL_WIDTH if full else CONTROL_WIDTH].copy()

    def write_targets(self, values: np.ndarray) -> None:
        self._targets[:] = values
        self._new_targets = True

    def close(self) -> None:
        """Stop the workers and release the shared memory (safe to call twice). :attr:`worker_cpu_s` gets
        each worker's CPU time (s) from its shard's engagement to the close, as it reports it (None if it could
        not)."""
        cpu = []
        for conn in self._conns:
            try:
                conn.send(("close",))
                reply = conn.recv() if conn.poll(10) else None
                cpu.append(reply[1] if reply and reply[0] == "closed" else None)
            except (OSError, ValueError, EOFError):
                cpu.append(None)
        if self._conns:
            self.worker_cpu_s = cpu
        for proc in self._procs:
            proc.join(timeout=10)
            if proc.is_alive():
                proc.terminate()
        for conn in self._conns:
            conn.close()
        self._conns, self._procs = [], []
        if self._local is not None:
            self._local.close()
        for ac in self._local_aircraft:
            ac.close()
        self._local, self._local_aircraft = None, []
        for shm in (self._raw_shm, self._tgt_shm):
            if shm is not None:
                shm.close()
                shm.unlink()
        self._raw_shm = self._tgt_shm = None
        self._raw = self._targets = None


def _rebuild(err: tuple) -> BaseException:
    return InputError(*err[1:]) if err[0] == "input" else FlightSetupError(err[1])


def _build_shard(rows, model, frame, dt_s, root, seeds, positions, velocities, params, air=None):
    """Start, trim and engage the aircraft of one shard (in their air: ``air`` = (winds, environments), one per
    aircraft), in this process. Returns ``(shard or None, aircraft, failed, info)``: ``failed`` lists
    ``(agent, error as data)`` of the aircraft that could not start (then no shard is built), ``info`` per
    aircraft ``(stall_speed_mps, altitude_m, mass_kg)``."""
    from cosim.flight.aircraft import Aircraft
    from cosim.flight.autopilot import JsbsimAutopilot
    from cosim.flight.environment import configure
    from cosim.flight.fleet import LocalShard

    winds, environments = air if air is not None else ([None] * len(rows), [None] * len(rows))
    failed, info, aircraft = [], [], []
    for k, i in enumerate(rows):
        ac = Aircraft(model, frame, dt_s, root, seeds[k])
        try:
            st = ac.start(positions[k], velocities[k], winds[k])
        except InputError as exc:  # sent as data: InputError's constructor does not unpickle
            failed.append((i, ("input", exc.field, exc.value, exc.allowed)))
            continue
        except FlightSetupError as exc:
            failed.append((i, ("setup", str(exc))))
            continue
        aircraft.append(ac)
        info.append((ac.stall_speed_mps(1.0), st.altitude_m, ac.trim.mass_kg))
    if failed:
        return None, aircraft, failed, info
    for ac in aircraft:
        JsbsimAutopilot(params).engage(ac)
    for ac, spec in zip(aircraft, environments, strict=True):
        if spec is not None:
            configure(ac, spec)
    return LocalShard(aircraft), aircraft, failed, info


def _worker(conn, raw_name: str, tgt_name: str, n: int, inputs: tuple):
    """One shard in a worker process (:func:`_build_shard` of ``inputs``), flying in lockstep until told to
    close; ``raw_name``, ``tgt_name``: the shared arrays of the fleet of ``n``."""
    rows = inputs[0]
    shard = raw = targets = None
    aircraft = []
    raw_shm = shared_memory.SharedMemory(name=raw_name)
    tgt_shm = shared_memory.SharedMemory(name=tgt_name)
    try:
        raw = np.ndarray((n, FULL_WIDTH), dtype=float, buffer=raw_shm.buf)
        targets = np.ndarray((n, len(TARGET_PROPERTIES)), dtype=float, buffer=tgt_shm.buf)
        shard, aircraft, failed, info = _build_shard(*inputs)
        if failed:
            conn.send(("start-failed", failed))
            return
        raw[rows.start:rows.stop] = shard.raw(True)
        ready = time.process_time()
        conn.send(("ready", np.array(info)))
        while True:
            msg = conn.recv()
            if msg[0] == "close":
                conn.send(("closed", time.process_time() - ready))
                return
            _, steps, full, new_targets = msg
            if new_targets:
                shard.write_targets(targets[rows.start:rows.stop])
            shard.advance(steps)
            raw[rows.start:rows.stop, :FULL_WIDTH if full else CONTROL_WIDTH] = shard.raw(full)
            conn.send(("ok",))
    except (EOFError, KeyboardInterrupt):
        pass
    except BaseException as exc:  # report, then exit
        try:
            conn.send(("error", f"{type(exc).__name__}: {exc}\n{traceback.format_exc()}"))
        except OSError:
            pass
    finally:
        if shard is not None:
            shard.close()
        for ac in aircraft:
            ac.close()
        del raw, targets
        raw_shm.close()
        tgt_shm.close()
        conn.close()
