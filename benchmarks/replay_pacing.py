"""Replay pacing at `--rate 1` on files whose chunks overlap in time (issue 19, item 5).

A v1 recording (tests/data) stores messages in arrival order, so consecutive chunks overlap
in log time. This rewrites it with small chunks (many overlaps, `--chunk-kb`), replays it
with `platoon replay --rate 1` (whole, and over a `--start/--end` window, which reads
through the chunk indexes) to a zenoh subscriber on loopback, and prints the schedule error
of every message: arrival minus when it was due (w0 + (t - S) / rate, where a message
whose log time is behind an earlier one's is due at once after it), w0 fitted as the
earliest offset. The machine may be shared: compare rows of one run, not runs.

    .venv/bin/python benchmarks/replay_pacing.py [--chunk-kb 8] [--repeat 2]
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import zenoh
from mcap.reader import make_reader
from mcap.writer import Writer

ROOT = Path(__file__).resolve().parent.parent
V1 = ROOT / "tests" / "data" / "v1-paper-platoon-1s.mcap"


def rechunk(src: Path, dst: Path, chunk_size: int) -> int:
    """`src` rewritten in file order with chunks of ~chunk_size bytes; returns how many overlap."""
    with open(src, "rb") as f, open(dst, "wb") as out:
        reader = make_reader(f)
        w = Writer(out, chunk_size=chunk_size)
        w.start()
        schemas, channels = {}, {}
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding,
                                                          schemas.get(channel.schema_id, 0), channel.metadata)
            w.add_message(channels[channel.id], msg.log_time, msg.data, msg.publish_time)
        for m in reader.iter_metadata():
            w.add_metadata(m.name, m.metadata)
        w.finish()
    with open(dst, "rb") as f:
        idx = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    return sum(b.message_start_time < a.message_end_time for a, b in zip(idx, idx[1:]))


def measure(path: Path, port: int, window: tuple[float, float] | None) -> dict:
    ep = f"tcp/127.0.0.1:{port}"
    conf = zenoh.Config()
    conf.insert_json5("listen/endpoints", json.dumps([ep]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    got: list[tuple[float, float]] = []
    lock = threading.Lock()

    def on(sample) -> None:
        now = time.monotonic()
        try:
            t = json.loads(bytes(sample.payload)).get("t")
        except ValueError:
            return
        if isinstance(t, (int, float)):
            with lock:
                got.append((now, float(t)))

    sub = session.declare_subscriber("platoon/**", on)
    args = [sys.executable, "-m", "platoon_sim.coordinator.cli", "replay", str(path), "--rate", "1", "--quiet",
            "--connect", ep, "--exclude", "replay/*"]
    if window:
        args += ["--start", str(window[0]), "--end", str(window[1])]
    subprocess.run(args, cwd=ROOT, check=True, capture_output=True)
    time.sleep(0.2)
    sub.undeclare()
    session.close()
    return errors(got, window[0] if window else None)


def errors(got: list[tuple[float, float]], start: float | None) -> dict:
    s = start if start is not None else min(t for _, t in got)
    w0 = min(w - (t - s) for w, t in got)
    due_so_far, errs = -1e9, []
    for w, t in got:
        due_so_far = max(due_so_far, w0 + (t - s))
        errs.append(w - due_so_far)
    span = got[-1][0] - got[0][0]
    errs.sort()
    return {"messages": len(got), "wall_s": span, "sim_s": max(t for _, t in got) - min(t for _, t in got),
            "median_ms": 1000 * statistics.median(errs), "p99_ms": 1000 * errs[int(0.99 * (len(errs) - 1))],
            "max_ms": 1000 * errs[-1]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--chunk-kb", type=float, default=8.0)
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args()
    from platoon_sim.coordinator.outputs import free_port

    with tempfile.TemporaryDirectory() as tmp:
        small = Path(tmp) / "v1-small-chunks.mcap"
        overlaps = rechunk(V1, small, int(args.chunk_kb * 1024))
        print(f"{small.name}: {overlaps} chunk boundaries overlap in log time ({args.chunk_kb:g} KB chunks)")
        print(f"{'file':24} {'window':10} {'msgs':>5} {'sim s':>6} {'wall s':>7} {'median ms':>10} "
              f"{'p99 ms':>7} {'max ms':>7}")
        for _ in range(args.repeat):
            for path in (V1, small):
                for window in (None, (0.2, 0.9)):
                    r = measure(path, free_port(), window)
                    print(f"{path.name[:24]:24} {str(window or 'all'):10} {r['messages']:5d} {r['sim_s']:6.2f} "
                          f"{r['wall_s']:7.2f} {r['median_ms']:10.2f} {r['p99_ms']:7.2f} {r['max_ms']:7.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
