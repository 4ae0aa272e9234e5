"""Many robots: `platoon run` with robots packed K to a process, against both floors.

For each N (default 30, 100, 300, 1000) and each K of `--per-process` (default 1 and 10),
back to back in one sitting: today's platoon floor (one process per robot; only up to
`--floor-max` robots, as beyond it that shape does not start in reasonable time), the
packed floor (K robots to a process, each with its own keys: benchmarks/floor.py), then
`platoon run paper-platoon --set robots.count=N --robots-per-process K`, recorded, in
lockstep. One JSON object per line:

  robots, per_process, steps_per_s, realtime_factor (at 100 Hz), ratio (to today's
  platoon floor, null where not measured), ratio_packed (to the packed floor of the same
  K), cpu_s_per_robot_step (CPU of every process of the run while stepping, per robot
  and step), startup_s (command to first step), lossless (every truth and state recorded)

Only ratios taken in one sitting mean anything on a shared machine.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.floor import floor_steps_per_s  # noqa: E402
from benchmarks.realtime_factor import run_once  # noqa: E402


def row(n: int, k: int, duration: float, floor: float | None, scenario: str) -> dict:
    packed = floor_steps_per_s(n, platoon=True, steps=300, warmup=50, per_process=k)
    res = run_once(n, True, duration, scenario, ["--robots-per-process", str(k)])
    steps_per_s = res["steps"] / res["run_wall_s"]
    cpu = res.get("run_cpu_s")
    return {"robots": n, "per_process": k, "steps_per_s": round(steps_per_s, 1),
            "realtime_factor": round(steps_per_s * 0.01, 2),
            "ratio": round(steps_per_s / floor, 3) if floor else None,
            "ratio_packed": round(steps_per_s / packed, 3),
            "floor_steps_per_s": round(floor, 1) if floor else None, "packed_floor_steps_per_s": round(packed, 1),
            "cpu_s_per_robot_step": round(cpu / (res["steps"] * n), 6) if cpu is not None else None,
            "startup_s": res.get("startup_s"), "complete": res.get("complete"),
            "lossless": res.get("missing") == {} and not res.get("missing_truth_steps")}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", type=int, nargs="*", default=[30, 100, 300, 1000])
    ap.add_argument("--per-process", type=int, nargs="*", default=[1, 10], metavar="K",
                    help="robots per process to run each N with (K > N counts as N)")
    ap.add_argument("--duration", type=float, default=2.0, help="simulated seconds per run (default 2)")
    ap.add_argument("--floor-max", type=int, default=30, help="measure today's one-per-process floor up to N robots")
    ap.add_argument("--scenario", default="paper-platoon")
    args = ap.parse_args()
    for n in args.robots:
        floor = floor_steps_per_s(n, platoon=True, steps=300, warmup=50) if n <= args.floor_max else None
        for k in dict.fromkeys(min(k, n) for k in args.per_process):
            print(json.dumps(row(n, k, args.duration, floor, args.scenario)), flush=True)


if __name__ == "__main__":
    main()
