"""Throughput of the world physics core (WorldCore.step), in robot-substeps per second.

For N = 1, 10, 100, 1000 robots on the default scenario (textured floor, tyre spread,
motor envelope, 1 ms substeps, 10 per step), steps the core with random torques, a new
draw every control step, and prints one JSON object per line:

  {"robots": N, "robot_substeps_per_s": X, "cpu_robot_substeps_per_s": Y,
   "torque": T, "slipping_fraction": F}

``robot_substeps_per_s`` is from wall time, ``cpu_...`` from this process's CPU time (the
two differ only when the machine is busy). ``--torque T``: torques uniform in ±T N·m
(default 0.13, the motor's peak, so that about half the wheels slide; 0.05 keeps every
wheel rolling). ``slipping_fraction``: share of wheel-steps that slid.

The physics is compiled (world/kernel.py, numba); constructing the first core compiles it
or loads it from numba's disk cache, which is outside the timed loop.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from platoon_sim.protocol.scenario.spec import from_dict  # noqa: E402
from platoon_sim.world.dynamics import WorldCore  # noqa: E402


def measure(n: int, torque: float, min_seconds: float, seed: int = 0) -> dict:
    scenario = from_dict({"sim": {"seed": seed}})
    rng = np.random.default_rng(seed)
    poses = np.column_stack((rng.uniform(-5, 5, n), rng.uniform(-5, 5, n), rng.uniform(-3, 3, n)))
    core = WorldCore(scenario.params, scenario, poses)
    draws = rng.uniform(-torque, torque, (64, n, 2))
    for k in range(5):  # warm-up
        core.step(draws[k])
    steps = 0
    slipped = 0
    wall0, cpu0 = time.perf_counter(), time.process_time()
    while True:
        core.step(draws[steps % 64])
        slipped += int(core.wheels["slipping"].sum())
        steps += 1
        wall = time.perf_counter() - wall0
        if wall >= min_seconds and steps >= 10:
            break
    cpu = time.process_time() - cpu0
    work = n * steps * core.substeps
    return {"robots": n, "robot_substeps_per_s": round(work / wall),
            "cpu_robot_substeps_per_s": round(work / max(cpu, 1e-9)), "torque": torque,
            "slipping_fraction": round(slipped / (2 * n * steps), 3)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--torque", type=float, default=0.13, help="torques uniform in ±TORQUE N m")
    ap.add_argument("--robots", type=int, nargs="*", default=[1, 10, 100, 1000])
    ap.add_argument("--seconds", type=float, default=2.0, help="minimum wall time per measurement")
    args = ap.parse_args(argv)
    for n in args.robots:
        print(json.dumps(measure(n, args.torque, args.seconds)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
