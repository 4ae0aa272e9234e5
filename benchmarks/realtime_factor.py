"""Control steps per second of the distributed lockstep run, against the zenoh round trip.

For N = 1, 3, 10, 30 robots, with and without the recorder, runs `platoon run` (real
processes, loopback) and prints one JSON object per line:
  {"robots", "recorded", "steps_per_s", "realtime_factor", "rtt_s", "period_over_rtt", "cpu_s"}
`cpu_s` is the CPU time of all the run's processes together (start-up included: numba
compiles the physics kernel in each world, ~3 s). `rtt_s` is the median zenoh
publish->echo round trip between two processes, measured in
the same run just before each measurement, so the ratio means something on a noisy machine.
"""
from __future__ import annotations

import argparse
import json
import resource
import socket
import statistics
import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

ECHO = textwrap.dedent("""
    import sys, time, zenoh
    from protocol.bus import BusOptions, StopFlag
    stop = StopFlag()
    s = zenoh.open(BusOptions(connect=[sys.argv[1]]).zenoh_config())
    pub = s.declare_publisher("bench/pong")
    sub = s.declare_subscriber("bench/ping", lambda sample: pub.put(sample.payload.to_bytes()))
    print("ready", flush=True)
    while not stop.wait(0.1):
        pass
    sub.undeclare(); pub.undeclare(); s.close()
""")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def zenoh_rtt(rounds: int = 300) -> float:
    import zenoh

    from protocol.bus import BusOptions

    ep = f"tcp/127.0.0.1:{free_port()}"
    session = zenoh.open(BusOptions(listen=[ep]).zenoh_config())
    echo = subprocess.Popen([sys.executable, "-c", ECHO, ep], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    try:
        echo.stdout.readline()
        got = threading.Event()
        sub = session.declare_subscriber("bench/pong", lambda s: got.set())
        pub = session.declare_publisher("bench/ping")
        time.sleep(0.5)
        samples = []
        for i in range(rounds):
            got.clear()
            t0 = time.perf_counter()
            pub.put(b"x" * 64)
            if got.wait(1.0):
                samples.append(time.perf_counter() - t0)
        sub.undeclare()
        pub.undeclare()
        return statistics.median(samples[rounds // 10:]) if samples else float("nan")
    finally:
        echo.terminate()
        echo.wait(5)
        session.close()


def run_once(robots: int, recorded: bool, duration: float) -> dict:
    port = free_port()
    with tempfile.TemporaryDirectory() as tmp:
        args = [sys.executable, "-m", "coordinator.cli", "run", "paper-platoon", "--quiet", "--json",
                "--listen", f"tcp/127.0.0.1:{port}", "--log-dir", f"{tmp}/logs",
                "--set", f"robots.count={robots}", "--set", "robots.start=[]",
                "--set", f"sim.duration={duration}", "--namespace", f"bench{port}"]
        args += ["--record", f"{tmp}/b.mcap"] if recorded else ["--no-record"]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        out = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=600)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    result = json.loads([line for line in out.stdout.splitlines() if line.startswith("{")][-1])
    # the coordinator waits for its children, so their CPU time is in its RUSAGE_CHILDREN
    result["cpu_s"] = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--robots", type=int, nargs="*", default=[1, 3, 10, 30])
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run")
    args = ap.parse_args()
    for n in args.robots:
        for recorded in (False, True):
            rtt = zenoh_rtt()
            res = run_once(n, recorded, args.duration)
            steps_per_s = res["steps"] / res["run_wall_s"]
            period = 1.0 / steps_per_s
            print(json.dumps({"robots": n, "recorded": recorded, "steps_per_s": round(steps_per_s, 1),
                              "realtime_factor": round(steps_per_s * 0.01, 2), "rtt_s": rtt,
                              "period_over_rtt": round(period / rtt, 2),
                              "cpu_s": round(res["cpu_s"], 2)}), flush=True)


if __name__ == "__main__":
    main()
