"""Deadline misses of `platoon run --mode realtime`, recorded, for N robots, R runs each.

A robot-step misses its deadline when its state has not reached the world by the next
tick (one control period, 10 ms, later). For each N (default 20) it runs
`platoon run paper-platoon --set robots.count=N --mode realtime` R times (default 3) and
prints one JSON object per run:

  robots, run, robot_steps, deadline_misses, miss_fraction, missing (messages the recording
  lacks, per channel), cpu_ms_per_step (per role: robots, world, record, coordinator),
  load_before (the 1-minute load average when the run started, the previous run included)

The figures move with the machine's load by a factor of ten on a shared 2-core machine,
so read `miss_fraction` together with `cpu_ms_per_step` and `load_before`, and compare
code only within one sitting (docs/runtime.md, "Real time").
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.realtime_factor import run_once  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", type=int, nargs="*", default=[20])
    ap.add_argument("--runs", type=int, default=3, help="runs per robot count (default 3)")
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds per run (default 5)")
    ap.add_argument("--extra", action="append", default=[], help="extra argument for platoon run (repeatable)")
    args = ap.parse_args()
    for n in args.robots:
        for run in range(1, args.runs + 1):
            load = os.getloadavg()[0]
            res = run_once(n, True, args.duration, "paper-platoon", ["--mode", "realtime", *args.extra])
            steps = res["steps"]
            misses = res.get("deadline_misses") or 0
            print(json.dumps({
                "robots": n, "run": run, "robot_steps": steps * n, "deadline_misses": misses,
                "miss_fraction": round(misses / (steps * n), 4), "missing": res.get("missing"),
                "cpu_ms_per_step": {k: round(v / steps * 1e3, 2) for k, v in (res.get("cpu_by_role") or {}).items()},
                "load_before": round(load, 2)}), flush=True)


if __name__ == "__main__":
    main()
