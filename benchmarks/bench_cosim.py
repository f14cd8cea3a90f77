"""Co-simulation speed: the lockstep loop against bare ``FGFDMExec.run()`` of the same fleet, same FDM rate.

For each fleet size (grid formation, ring graph, random per-link delays, ideal network) this measures,
every ratio within the same run (the machine may be shared, so each time is the best of ``--repeat``):

* ``bare_s``: the same trimmed aircraft, autopilots engaged on trim-holding targets, stepped with
  ``fdm.run()`` only, on the co-simulation's schedule (each aircraft flies a control period's steps in one go,
  then the next) -- the fleet as the co-simulation flies it, without Python at the control rate;
* ``bare_lockstep_s``: the same, stepped one FDM step of every aircraft at a time (cosim's schedule until
  December 2026; its results are bit-identical either way), and ``schedule_speedup`` = bare_lockstep_s / bare_s,
  what the aircraft-major schedule gains from the CPU's caches;
* ``bare_airframe_s``: the same with the autopilot system switched off (``ap/engaged = 0``): the airframe
  alone, the baseline of issue #11 before the autopilot moved into JSBSim;
* ``cosim_s``: :func:`cosim.coordinator.run_fleet` in one process (network, law, guidance, targets at the
  control rate, checks and recording at the output rate) for the same simulated time;
* ``cosim_packet_s``: the same run on a packet network with 5 % loss (:data:`PACKET_NETWORK`), and
  ``packet_over_ideal`` = cosim_packet_s / cosim_s: what packets cost the co-simulation;
* ``ratio`` = cosim_s / bare_s (lower is better; 1.25 is "0.8x bare throughput"), ``ratio_airframe`` =
  cosim_s / bare_airframe_s, the real-time factor and aircraft-steps per second;
* with ``--workers W`` (default: the machine's cores) and a fleet of at least 2 W aircraft:
  ``sharded_s``, the same run with ``flight.workers = W`` (W shards: the first in this process, the others in
  worker processes), and ``shard_speedup`` = cosim_wall_s / sharded_s (wall times); ``shard_speedup_cpu`` =
  cosim_s / (the busiest process's CPU time), at most what free cores would give, which other users' jobs on
  a shared machine do not depress; ``bit_identical`` says whether both gave the same trajectory;
* with sharding, the machine's own ceiling: ``bare_parallel_speedup``, the wall time of one process stepping the
  whole fleet bare over that of W processes each stepping n / W aircraft bare at the same time (a fleet of
  its own per process, started together). No lockstep, no Python at the control rate: what W cores give
  JSBSim here at best (cores that share caches or a host give less than W). ``shard_efficiency`` =
  shard_speedup / bare_parallel_speedup;
* the top functions of a cProfile of the 10-UAV loop (share of the loop's own time).

The one-process times are this process's CPU time (``time.process_time``): on a shared machine the wall
time also counts the time other users' jobs hold the core. The sharded comparison needs the wall time
(its work is spread over processes): ``cosim_wall_s`` and ``sharded_s`` are wall times, best of
``--repeat``, and ``load_average`` records how busy the machine was.

Output: JSON on stdout and in ``benchmarks/results/bench_cosim.json``.
Usage: ``python benchmarks/bench_cosim.py [--sim-s 10] [--sizes 3 10 30 100] [--repeat 5] [--workers 2]``.
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import platform
import pstats
import time
from pathlib import Path

os.environ.setdefault("JSBSIM_DEBUG", "0")

import numpy as np

from cosim.coordinator import prepare, run_fleet
from cosim.scenario import scenario_from_dict

RESULTS = Path(__file__).resolve().parent / "results"


#: The packet variant of the benchmark fleet (``cosim_packet_s``): 5 % independent loss at the 20 Hz broadcasts.
PACKET_NETWORK = {"semantics": "packet", "loss_probability": 0.05}


def swarm(n: int, sim_s: float, workers: int = 1, fdm_rate_hz: float | None = None, network: dict | None = None):
    flight = {"workers": workers}
    if fdm_rate_hz is not None:
        flight["fdm_rate_hz"] = fdm_rate_hz
    extra = {} if network is None else {"network": network}
    return scenario_from_dict({**extra,
        "name": f"bench{n}",
        "seed": n,
        "duration_s": sim_s,
        "agents": {"count": n, "formation": "grid", "spacing_m": 60.0, "offsets_m": []},
        "topology": {"kind": "ring" if n > 2 else "complete"},
        "reference": {"position_m": [0.0, 0.0, -400.0], "velocity_mps": [22.0, 0.0, 0.0]},
        "delay": {"kind": "random", "max_delay_s": 0.5, "max_rate": 0.3, "per_link": True},
        "initial": {"kind": "flyable", "relative_to": "slot", "position_min_m": [-10.0, -10.0, -2.0],
                    "position_max_m": [10.0, 10.0, 2.0], "speed_range_mps": [20.0, 24.0]},
        "integration": {"output_rate_hz": 10.0},
        "flight": flight,
    })


def step_bare(runs: list, steps: int, chunk: int) -> None:
    """``steps`` FDM steps of every aircraft with ``run()`` only: each aircraft flies ``chunk`` steps in one go,
    then the next (``chunk`` = the control period is the co-simulation's own schedule; 1 is step by step)."""
    for _ in range(steps // chunk):
        for run in runs:
            for _ in range(chunk):
                run()


def control_period_steps(sc) -> int:
    """FDM steps per control period of the scenario."""
    return max(1, round(sc.flight.fdm_rate_hz / sc.control.control_rate_hz))


def bare(sc, autopilot: bool = True, chunk: int | None = None) -> float:
    """CPU time (s) of stepping the trimmed fleet with ``fdm.run()`` for the scenario's duration, each
    aircraft ``chunk`` steps at a time (default: the control period, as the co-simulation flies them)."""
    setup = prepare(sc)
    try:
        fdms = [ac.fdm for ac in setup.aircraft]
        if not autopilot:
            for fdm in fdms:
                fdm["ap/engaged"] = 0
        chunk = control_period_steps(sc) if chunk is None else chunk
        steps = round(sc.duration_s * sc.flight.fdm_rate_hz) // chunk * chunk
        t0 = time.process_time()
        step_bare([fdm.run for fdm in fdms], steps, chunk)
        return (time.process_time() - t0) * round(sc.duration_s * sc.flight.fdm_rate_hz) / steps
    finally:
        setup.close()


def _bare_wall(n: int, sim_s: float, fdm_rate_hz, start, conn) -> None:
    """In a process of its own: trim a fleet of ``n``, wait for ``start``, step it bare; send the wall time."""
    try:
        setup = prepare(swarm(n, sim_s, 1, fdm_rate_hz))
    except BaseException:
        start.abort()  # the parent's start.wait() raises instead of waiting for ever
        raise
    try:
        chunk = control_period_steps(setup.scenario)
        steps = round(sim_s * setup.scenario.flight.fdm_rate_hz) // chunk * chunk
        start.wait()
        t0 = time.perf_counter()
        step_bare([ac.fdm.run for ac in setup.aircraft], steps, chunk)
        conn.send(time.perf_counter() - t0)
    finally:
        setup.close()


def bare_parallel(n: int, sim_s: float, workers: int, fdm_rate_hz) -> tuple[float, float]:
    """Wall times (s) of bare stepping: the fleet of ``n`` in one process, and ``workers`` processes each with
    n / workers aircraft at the same time (the longest of them)."""
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    result = []
    for parts in ([n], [len(r) for r in np.array_split(np.arange(n), workers)]):
        start = ctx.Barrier(len(parts) + 1)
        pipes = [ctx.Pipe() for _ in parts]
        procs = [ctx.Process(target=_bare_wall, args=(m, sim_s, fdm_rate_hz, start, child))
                 for m, (_, child) in zip(parts, pipes, strict=True)]
        for proc in procs:
            proc.start()
        start.wait()
        result.append(max(parent.recv() for parent, _ in pipes))
        for proc in procs:
            proc.join()
    return result[0], result[1]


def cosim(sc, profile: bool = False):
    """``(CPU time, wall time of run_fleet (s), status, trajectory, profile or None, workers' CPU times)``."""
    setup = prepare(sc)
    prof = cProfile.Profile() if profile else None
    try:
        t0, w0 = time.process_time(), time.perf_counter()
        if prof:
            prof.enable()
        traj, status = run_fleet(setup)
        if prof:
            prof.disable()
        cpu, wall = time.process_time() - t0, time.perf_counter() - w0
    finally:
        setup.close()
    return cpu, wall, status, traj, prof, getattr(setup.fleet.backend, "worker_cpu_s", [])


def top_functions(prof: cProfile.Profile, count: int = 12) -> list[dict]:
    st = pstats.Stats(prof)
    total = sum(v[2] for v in st.stats.values())  # total internal time
    rows = sorted(st.stats.items(), key=lambda kv: kv[1][2], reverse=True)[:count]
    return [{"function": f"{Path(k[0]).name}:{k[1]}({k[2]})", "calls": v[1], "share": round(v[2] / total, 3)}
            for k, v in rows]


def same(a, b) -> bool:
    return all(np.array_equal(getattr(a, f), getattr(b, f), equal_nan=True) for f in ("q", "p", "u")) and all(
        np.array_equal(a.channels[k], b.channels[k], equal_nan=True) for k in a.channels)


def case(n: int, args) -> dict:
    sc = swarm(n, args.sim_s, 1, args.fdm_rate_hz)
    shard = args.workers > 1 and n >= 2 * args.workers
    sharded_sc = swarm(n, args.sim_s, args.workers, args.fdm_rate_hz) if shard else None
    packet_sc = swarm(n, args.sim_s, 1, args.fdm_rate_hz, PACKET_NETWORK)
    bares, lockstep, airframes, runs, packets, sharded, parallel = [], [], [], [], [], [], []
    for _ in range(args.repeat):  # interleaved, so that a busy spell of the machine hits every variant alike
        bares.append(bare(sc))
        lockstep.append(bare(sc, chunk=1))
        airframes.append(bare(sc, autopilot=False))
        runs.append(cosim(sc))
        packets.append(cosim(packet_sc)[0])
        if shard:
            sharded.append(cosim(sharded_sc))
            parallel.append(bare_parallel(n, args.sim_s, args.workers, args.fdm_rate_hz))
    b, b_air = min(bares), min(airframes)
    c, _, status, traj, *_ = min(runs, key=lambda r: r[0])
    wall = min(r[1] for r in runs)
    steps = round(sc.duration_s * sc.flight.fdm_rate_hz)
    row = {
        "n_uavs": n, "status": status.kind, "fdm_rate_hz": sc.flight.fdm_rate_hz,
        "bare_s": round(b, 4), "bare_lockstep_s": round(min(lockstep), 4),
        "schedule_speedup": round(min(lockstep) / b, 3), "bare_airframe_s": round(b_air, 4),
        "cosim_s": round(c, 4),
        "cosim_wall_s": round(wall, 4),
        "cosim_packet_s": round(min(packets), 4), "packet_over_ideal": round(min(packets) / c, 3),
        "ratio": round(c / b, 3), "ratio_airframe": round(c / b_air, 3),
        "real_time_factor": round(args.sim_s / c, 2), "bare_real_time_factor": round(args.sim_s / b, 1),
        "aircraft_steps_per_s": round(n * steps / c), "bare_aircraft_steps_per_s": round(n * steps / b),
        "bare_airframe_aircraft_steps_per_s": round(n * steps / b_air),
    }
    if shard:
        _, s, s_status, s_traj, _, _ = min(sharded, key=lambda r: r[1])
        # what free cores would give at best: the busiest process's CPU (the parent flies the first shard and runs
        # the law, guidance and recording; each worker flies one shard)
        critical = min(max(r[0], *r[5]) for r in sharded)
        row.update(workers=args.workers, sharded_s=round(s, 4), shard_speedup=round(wall / s, 3),
                   sharded_critical_cpu_s=round(critical, 4), shard_speedup_cpu=round(c / critical, 3),
                   sharded_status=s_status.kind, bit_identical=same(traj, s_traj))
        one, split = min(r[0] for r in parallel), min(r[1] for r in parallel)
        row.update(bare_wall_s=round(one, 4), bare_parallel_s=round(split, 4),
                   bare_parallel_speedup=round(one / split, 3),
                   shard_efficiency=round(wall / s / (one / split), 3))
    return row


def main() -> dict:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sim-s", type=float, default=10.0)
    ap.add_argument("--sizes", type=int, nargs="+", default=[3, 10, 30, 100])
    ap.add_argument("--repeat", type=int, default=5, help="best of N (the machine may be shared)")
    ap.add_argument("--workers", type=int, default=len(os.sched_getaffinity(0)),
                    help="worker processes of the sharded runs (1: no sharded runs)")
    ap.add_argument("--fdm-rate-hz", type=float, default=None, help="default: the scenario default")
    args = ap.parse_args()
    out: dict = {"benchmark": "bench_cosim", "sim_time_s": args.sim_s, "repeat": args.repeat,
                 "cores": len(os.sched_getaffinity(0)), "python": platform.python_version(),
                 "machine": platform.machine(), "load_average_before": os.getloadavg(),
                 "cases": [case(n, args) for n in args.sizes]}
    out["load_average_after"] = os.getloadavg()
    if 10 in args.sizes:
        prof = cosim(swarm(10, min(args.sim_s, 10.0), 1, args.fdm_rate_hz), profile=True)[4]
        out["profile_10_uavs"] = top_functions(prof)
    RESULTS.mkdir(parents=True, exist_ok=True)
    text = json.dumps(out, indent=2)
    (RESULTS / "bench_cosim.json").write_text(text + "\n")
    print(text)
    return out


if __name__ == "__main__":
    main()
