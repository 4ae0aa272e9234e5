"""Steps per second of the distributed lockstep run, against zenoh's own floor, same sitting.

For each N (default 1, 3, 10, 30; `--robots 100` for more) it measures, back to back:
the bare and the platoon floor for N robots (benchmarks/floor.py: the run's process shape
with no simulation work), then `platoon run paper-platoon --set robots.count=N`
unrecorded and recorded (real processes, loopback). One JSON object per line:

  robots, recorded, steps_per_s, floor_steps_per_s (platoon floor), bare_floor_steps_per_s,
  ratio (steps_per_s / floor_steps_per_s), realtime_factor (at 100 Hz), cpu_s_per_step
  (CPU of every process of the run while stepping, per step), startup_s (command to first
  step), cpu_s (whole run, start-up included)

Only ratios taken in one sitting mean anything on a shared machine: the floors are
measured right before the runs they are compared with.
"""
from __future__ import annotations

import argparse
import json
import resource
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from benchmarks.floor import floor_steps_per_s  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run_once(robots: int, recorded: bool, duration: float, scenario: str, extra: list[str]) -> dict:
    port = free_port()
    with tempfile.TemporaryDirectory() as tmp:
        args = [sys.executable, "-m", "platoon_sim.coordinator.cli", "run", scenario, "--quiet", "--json",
                "--listen", f"tcp/127.0.0.1:{port}", "--log-dir", f"{tmp}/logs",
                "--set", f"robots.count={robots}", "--set", f"sim.duration={duration}",
                "--namespace", f"bench{port}", *extra]
        args += ["--record", f"{tmp}/b.mcap"] if recorded else ["--no-record"]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.monotonic()
        out = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=1200)
        wall = time.monotonic() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    lines = [line for line in out.stdout.splitlines() if line.startswith("{")]
    if not lines:
        raise RuntimeError(f"platoon run failed ({out.returncode}): {out.stderr[-2000:]}")
    result = json.loads(lines[-1])
    result["cpu_s"] = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    result["wall_s"] = wall
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", type=int, nargs="*", default=[1, 3, 10, 30])
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds per run (default 5)")
    ap.add_argument("--scenario", default="paper-platoon")
    ap.add_argument("--only-recorded", action="store_true", help="skip the unrecorded runs")
    ap.add_argument("--extra", action="append", default=[], help="extra argument for platoon run (repeatable)")
    args = ap.parse_args()
    for n in args.robots:
        bare = floor_steps_per_s(n, platoon=False)
        floor = floor_steps_per_s(n, platoon=True)
        for recorded in ((True,) if args.only_recorded else (False, True)):
            res = run_once(n, recorded, args.duration, args.scenario, args.extra)
            steps_per_s = res["steps"] / res["run_wall_s"]
            run_cpu = res.get("run_cpu_s")
            print(json.dumps({
                "robots": n, "recorded": recorded, "steps_per_s": round(steps_per_s, 1),
                "floor_steps_per_s": round(floor, 1), "bare_floor_steps_per_s": round(bare, 1),
                "ratio": round(steps_per_s / floor, 3), "realtime_factor": round(steps_per_s * 0.01, 2),
                "cpu_s_per_step": round(run_cpu / res["steps"], 5) if run_cpu is not None else None,
                "startup_s": res.get("startup_s"), "cpu_s": round(res["cpu_s"], 2),
                "wall_s": round(res["wall_s"], 2)}), flush=True)


if __name__ == "__main__":
    main()
