"""Replay pacing at `--rate 1` on files whose chunks overlap in time (issue 19, item 5).

A v1 recording (tests/data) stores messages in arrival order, so consecutive chunks overlap
in log time. This rewrites it with small chunks (many overlaps, `--chunk-kb`), replays it
with `platoon replay --rate 1` (whole, and over a `--start/--end` window, which reads
through the chunk indexes) to a zenoh subscriber on loopback, and prints the schedule error:
arrival minus when it was due (w0 + (t - S) / rate, where a message whose log time is
behind an earlier one's is due at once after it), w0 fitted as the earliest offset. It is
given per message and per timestamp group (the messages of one log time go out back to
back: a group's error is its first message's, `spread` its last minus its first), and
beside it the zenoh round trip on the same loopback in the same run (a put answered by a
put, between two sessions of this process), with the load average. `--files` adds
recordings, e.g. a 30-robot one:

    platoon run platoon-30 --set sim.duration=3 --record /tmp/p30.mcap --quiet
    .venv/bin/python benchmarks/replay_pacing.py [--chunk-kb 8] [--repeat 2] [--files /tmp/p30.mcap]

The machine may be shared: compare rows of one run, not runs.
"""
from __future__ import annotations

import argparse
import json
import os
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
    raw: list[tuple[float, bytes]] = []  # decoded after the replay, so the receiver does little per message
    lock = threading.Lock()

    def on(sample) -> None:
        now = time.monotonic()
        if "/replay/" not in str(sample.key_expr):  # the player's own status carries a `t` too
            with lock:
                raw.append((now, sample.payload.to_bytes()))

    sub = session.declare_subscriber("platoon/**", on)
    args = [sys.executable, "-m", "platoon_sim.coordinator.cli", "replay", str(path), "--rate", "1", "--quiet",
            "--connect", ep, "--exclude", "replay/*"]
    if window:
        args += ["--start", str(window[0]), "--end", str(window[1])]
    subprocess.run(args, cwd=ROOT, check=True, capture_output=True)
    time.sleep(0.2)
    rtt = round_trip(session, ep)
    sub.undeclare()
    session.close()
    got = []
    for now, data in raw:
        try:
            t = json.loads(data).get("t")
        except (ValueError, AttributeError):
            continue
        if isinstance(t, (int, float)):
            got.append((now, float(t)))
    return {**errors(got, window[0] if window else None), "rtt": rtt}


def round_trip(session, ep: str, n: int = 300) -> dict:
    """Zenoh's round trip on this loopback: a put from `session` answered by a put from a
    second session connected to it, n times, one at a time."""
    conf = zenoh.Config()
    conf.insert_json5("connect/endpoints", json.dumps([ep]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    echo = zenoh.open(conf)
    back = echo.declare_publisher("bench/pong")
    echo_sub = echo.declare_subscriber("bench/ping", lambda s: back.put(s.payload))
    got = threading.Event()
    sub = session.declare_subscriber("bench/pong", lambda s: got.set())
    ping = session.declare_publisher("bench/ping")
    time.sleep(0.3)  # the declarations reach the other side
    rtts = []
    for _ in range(n):
        got.clear()
        t0 = time.perf_counter()
        ping.put(b"x")
        if got.wait(1.0):
            rtts.append(time.perf_counter() - t0)
    for thing in (ping, sub, echo_sub, back):
        thing.undeclare()
    echo.close()
    return {"p50_ms": 1000 * pct(rtts, 0.5), "p99_ms": 1000 * pct(rtts, 0.99)} if rtts else {}


def pct(values, q: float) -> float:
    v = sorted(values)
    return v[int(q * (len(v) - 1))]


def errors(got: list[tuple[float, float]], start: float | None) -> dict:
    """Per message and per timestamp group (a run of messages with one log time)."""
    s = start if start is not None else min(t for _, t in got)
    w0 = min(w - (t - s) for w, t in got)
    due_so_far, errs, groups, spreads = -1e9, [], [], []
    prev_t, first_w = None, None
    for w, t in got:
        due_so_far = max(due_so_far, w0 + (t - s))
        errs.append(w - due_so_far)
        if t != prev_t:
            groups.append(w - due_so_far)
            prev_t, first_w = t, w
            spreads.append(0.0)
        else:
            spreads[-1] = w - first_w
    span = got[-1][0] - got[0][0]
    return {"messages": len(got), "groups": len(groups), "wall_s": span,
            "sim_s": max(t for _, t in got) - min(t for _, t in got),
            "median_ms": 1000 * statistics.median(errs), "p99_ms": 1000 * pct(errs, 0.99),
            "max_ms": 1000 * max(errs), "group_p50_ms": 1000 * pct(groups, 0.5),
            "group_p99_ms": 1000 * pct(groups, 0.99), "spread_p99_ms": 1000 * pct(spreads, 0.99)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--chunk-kb", type=float, default=8.0)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--files", nargs="*", type=Path, default=[], help="more recordings to replay, whole")
    ap.add_argument("--no-window", action="store_true", help="whole files only")
    args = ap.parse_args()
    from platoon_sim.coordinator.outputs import free_port

    with tempfile.TemporaryDirectory() as tmp:
        small = Path(tmp) / "v1-small-chunks.mcap"
        overlaps = rechunk(V1, small, int(args.chunk_kb * 1024))
        print(f"{small.name}: {overlaps} chunk boundaries overlap in log time ({args.chunk_kb:g} KB chunks)")
        print(f"{'file':24} {'window':10} {'msgs':>6} {'sim s':>6} {'wall s':>7} {'p50 ms':>7} {'p99 ms':>7} "
              f"{'max ms':>7} {'grp p50':>8} {'grp p99':>8} {'spread99':>8} {'rtt p50':>8} {'rtt p99':>8} {'load':>5}")
        plays = [(path, window) for path in (V1, small) for window in (None, (0.2, 0.9))
                 if window is None or not args.no_window] + [(path, None) for path in args.files]
        for _ in range(args.repeat):
            for path, window in plays:
                r = measure(path, free_port(), window)
                rtt = r["rtt"]
                print(f"{path.name[:24]:24} {str(window or 'all'):10} {r['messages']:6d} {r['sim_s']:6.2f} "
                      f"{r['wall_s']:7.2f} {r['median_ms']:7.2f} {r['p99_ms']:7.2f} {r['max_ms']:7.2f} "
                      f"{r['group_p50_ms']:8.2f} {r['group_p99_ms']:8.2f} {r['spread_p99_ms']:8.2f} "
                      f"{rtt.get('p50_ms', float('nan')):8.3f} {rtt.get('p99_ms', float('nan')):8.3f} "
                      f"{os.getloadavg()[0]:5.1f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
