"""How `platoon sweep` scales on Dask, in one sitting: a 64-run in-process study of
`paper-platoon` (limiter.safety 0.7..0.95 in 8 steps x seeds 1-8) with `--workers 1` and
with the default LocalCluster (one single-threaded worker process per core), Dask's
overhead per task (1000 no-op tasks on the same kind of cluster), and a 1000-run Monte
Carlo (surface.mu_s drawn uniformly in 0.24 +- 20 %) on the default cluster.

Prints one JSON object per measurement and a summary line with the ratios. On a machine
shared with other work only the ratios of one sitting mean anything: the two 64-run
studies are interleaved (`--rounds`), `cpu_s_per_run` (this process and its workers) does
not depend on the load, and `load_1min` says how busy the machine was.

  python benchmarks/sweep_scaling.py [--duration S] [--mc-duration 2] [--mc-runs 1000] [--overhead-tasks 1000]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from platoon_sim.coordinator.study.engine import default_workers  # noqa: E402
from platoon_sim.coordinator.sweep import sweep  # noqa: E402

GRID = ["limiter.safety=0.7:0.95:8"]


def _noop(payload: bytes) -> dict:
    return {"error": ""}


def _cpu() -> float:
    """CPU seconds of this process and of its finished children (a LocalCluster's workers
    count once the cluster is closed)."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def timed(**kw) -> tuple[float, float, list[dict]]:
    """Wall and CPU seconds of one study (cluster start and stop included)."""
    t0, c0 = time.perf_counter(), _cpu()
    rows = sweep("paper-platoon", **kw)
    return time.perf_counter() - t0, _cpu() - c0, rows


def overhead_per_task(workers: int, tasks: int = 1000) -> dict:
    """Wall time of `tasks` no-op tasks on the study's LocalCluster, per task and per task per worker."""
    from platoon_sim.coordinator.study.engine import dask_client

    t0 = time.perf_counter()
    with dask_client(workers, None) as client:
        started = time.perf_counter() - t0
        client.gather(client.map(_noop, [b"warm"] * workers * 4, pure=False))
        t1 = time.perf_counter()
        client.gather(client.map(_noop, [str(i).encode() for i in range(tasks)], pure=False))
        wall = time.perf_counter() - t1
    return {"measure": "overhead", "tasks": tasks, "workers": workers, "cluster_start_s": round(started, 2),
            "ms_per_task": round(1000 * wall / tasks, 3), "ms_per_task_per_worker": round(1000 * wall * workers / tasks, 3)}


def resolve_time(sets: list[str]) -> dict:
    """CPU seconds of resolving the 64 runs (serial, in this process, on every engine)."""
    import argparse as ap

    from platoon_sim.coordinator.study.run import resolve
    from platoon_sim.coordinator.study.spec import spec_from_args

    spec = spec_from_args(ap.Namespace(vary=GRID, sample=[], samples=None, seed=None, seeds="1-8", repeat=None))
    c0 = time.process_time()
    n = len(resolve("paper-platoon", sets, spec))
    return {"measure": "resolve", "runs": n, "cpu_s": round(time.process_time() - c0, 3)}


def monte_carlo(duration: float, runs: int, workers: int) -> dict:
    wall, cpu, rows = timed(overrides=[f"sim.duration={duration:g}", "surface.mu_k=0.19"],
                            sample=["surface.mu_s=uniform(0.192,0.288)"],  # mu 0.24 +- 20 %
                            samples=runs, seed=1, workers=workers)
    slid = sum(r["slid"] or 0 for r in rows) / len(rows)
    return {"measure": "Monte Carlo", "runs": len(rows), "workers": workers, "wall_s": round(wall, 2),
            "runs_per_s": round(len(rows) / wall, 2), "cpu_s_per_run": round(cpu / len(rows), 3),
            "sim_duration_s": duration, "fraction_slid": round(slid, 3), "load_1min": os.getloadavg()[0]}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--duration", type=float, default=None,
                   help="sim.duration of the 64-run study [s] (default: the scenario's, 16 s)")
    p.add_argument("--mc-duration", type=float, default=2.0, help="sim.duration of the Monte Carlo runs [s]")
    p.add_argument("--mc-runs", type=int, default=1000, help="runs of the Monte Carlo (0: none)")
    p.add_argument("--overhead-tasks", type=int, default=1000, help="no-op tasks of the overhead measure (0: none)")
    p.add_argument("--rounds", type=int, default=2, help="interleaved rounds of the two 64-run studies")
    args = p.parse_args()
    workers = default_workers()
    sets = [] if args.duration is None else [f"sim.duration={args.duration:g}"]
    print(json.dumps(resolve_time(sets)), flush=True)
    walls: dict[int, list[float]] = {1: [], workers: []}
    for rep in range(args.rounds):  # interleaved: a change of the machine's load hits both alike
        for w in (1, workers):
            wall, cpu, rows = timed(overrides=sets, vary=GRID, seeds="1-8", workers=w)
            assert len(rows) == 64 and not any(r["error"] for r in rows)
            walls[w].append(wall)
            print(json.dumps({"measure": "64-run study", "round": rep, "workers": w, "wall_s": round(wall, 2),
                              "runs_per_s": round(64 / wall, 2), "cpu_s_per_run": round(cpu / 64, 3),
                              "load_1min": os.getloadavg()[0]}), flush=True)
    over = overhead_per_task(workers, args.overhead_tasks) if args.overhead_tasks else None
    if over:
        print(json.dumps(over), flush=True)
    if args.mc_runs:
        print(json.dumps(monte_carlo(args.mc_duration, args.mc_runs, workers)), flush=True)
    speedup = sum(walls[1]) / sum(walls[workers])
    print(f"speed-up {workers} workers / 1: x{speedup:.2f} over {args.rounds} interleaved rounds (cluster start included)"
          + (f"; Dask overhead {over['ms_per_task_per_worker']:.2f} ms per task per worker" if over else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
