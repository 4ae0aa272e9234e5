"""The zenoh floor of a lockstep step: the run's process shape with no simulation work.

One world process and N robot processes, each its own OS process meshed over loopback
(peer mode, multicast scouting off). Each step the world publishes one ~150-byte message
per robot; each robot answers with one ~200-byte message from a direct callback; the
world goes on once all N answers are in.

- bare: just that.
- platoon: also what the mission needs: each robot receives its predecessor's answer
  (the ring) and one more process (a naive recorder) subscribes to everything.
- combined (`python benchmarks/floor.py --combined N`): the platoon floor with the world's
  N messages of a step sent as one message of N x 150 bytes, to which every robot
  subscribes: what one sensors message for all robots would let the world save.
- bundled (`--bundled N`): the platoon floor with a recorder that gets the step in one
  delivery: the world sends it one message with the step's N inputs and the N answers it
  received, and the recorder subscribes to nothing else.

`floor_steps_per_s(n, platoon=True)` returns steps per second; `python benchmarks/floor.py
N` prints both floors. Used by benchmarks/realtime_factor.py to put `platoon run` against
what zenoh itself needs, measured in the same sitting.
"""
from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time

PAYLOAD_IN = b'{"step":0,"t":0.0,' + b'"x":0.123456789,' * 8 + b'"pad":1}'  # ~150 bytes
PAYLOAD_OUT = b'{"step":0,"t":0.0,' + b'"x":0.123456789,' * 11 + b'"pad":1}'  # ~200 bytes


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _session(listen: str | None, connect: list[str]):
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([listen] if listen else ["tcp/127.0.0.1:0"]))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    return zenoh.open(conf)


def _direct(fn):
    import zenoh

    return zenoh.handlers.Callback(fn, indirect=False)


def robot_main(ns: str, connect: str, rids: list[int], n: int, platoon: bool, combined: bool = False) -> None:
    """Robots `rids` in this process (packed: one session, each robot its own keys)."""
    s = _session(None, [connect])
    entities = []
    for rid in rids:
        pub = s.declare_publisher(f"{ns}/robot/{rid}/out")
        key = f"{ns}/robots/in" if combined else f"{ns}/robot/{rid}/in"
        entities += [pub, s.declare_subscriber(key, _direct(lambda sample, pub=pub: pub.put(PAYLOAD_OUT)))]
        if platoon and n > 1:
            pred = n if rid == 1 else rid - 1
            entities.append(s.declare_subscriber(f"{ns}/robot/{pred}/out", _direct(lambda sample: None)))
        entities.append(s.liveliness().declare_token(f"{ns}/alive/robot/{rid}"))
    sys.stdin.read()  # until the parent closes our stdin
    for e in reversed(entities):
        e.undeclare()
    s.close()


def recorder_main(ns: str, connect: str, bundled: bool = False) -> None:
    s = _session(None, [connect])
    count = [0]

    def on(sample) -> None:
        count[0] += 1
        sample.payload.to_bytes()

    sub = s.declare_subscriber(f"{ns}/record" if bundled else f"{ns}/**", _direct(on))
    token = s.liveliness().declare_token(f"{ns}/alive/recorder/0")
    sys.stdin.read()
    sub.undeclare()
    token.undeclare()
    s.close()


def floor_steps_per_s(n: int, platoon: bool = True, steps: int = 600, warmup: int = 100,
                      combined: bool = False, bundled: bool = False, per_process: int = 1) -> float:
    """Lockstep steps per second of the floor for `n` robots (world in this process);
    `combined`: one message for all robots per step instead of one each; `bundled`: the
    recorder gets one message per step from the world instead of subscribing to all;
    `per_process`: robots packed K to a process (robot hosts), each with its own keys."""
    ns = f"floor{_free_port()}"
    ep = f"tcp/127.0.0.1:{_free_port()}"
    world = _session(ep, [])
    cond = threading.Condition()
    answered = [0]

    answers: list[bytes] = []

    def on_answer(sample) -> None:
        data = sample.payload.to_bytes()
        with cond:
            if bundled:
                answers.append(data)
            answered[0] += 1
            if answered[0] >= n:
                cond.notify()

    sub = world.declare_subscriber(f"{ns}/robot/*/out", _direct(on_answer))
    if combined:
        pubs, payload = [world.declare_publisher(f"{ns}/robots/in")], PAYLOAD_IN * n
    else:
        pubs, payload = [world.declare_publisher(f"{ns}/robot/{i}/in") for i in range(1, n + 1)], PAYLOAD_IN
    record = world.declare_publisher(f"{ns}/record") if bundled else None
    alive = set()
    live = world.liveliness().declare_subscriber(f"{ns}/alive/**", lambda s: alive.add(str(s.key_expr)))
    kids = []
    try:
        k = max(1, per_process)
        roles = ([["robot", ",".join(map(str, range(i, min(n, i + k - 1) + 1)))] for i in range(1, n + 1, k)]
                 + ([["recorder", "0"]] if platoon else []))
        for role in roles:
            kids.append(subprocess.Popen([sys.executable, __file__, "--child", ns, ep, str(n),
                                          "1" if platoon else "0", "1" if combined else "0",
                                          "1" if bundled else "0", *role],
                                         stdin=subprocess.PIPE))
        deadline = time.monotonic() + 120
        while len(alive) < n + (1 if platoon else 0) and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5 + 0.02 * n)  # let the peers mesh
        t0 = None
        for k in range(steps + warmup):
            if k == warmup:
                t0 = time.perf_counter()
            with cond:
                answered[0] = 0
                if record is not None:
                    done, answers[:] = b"".join(answers), []
            for p in pubs:
                p.put(payload)
            if record is not None:  # this step's inputs and the last step's answers, in one
                record.put(payload * (1 if combined else n) + done)
            with cond:
                if not cond.wait_for(lambda: answered[0] >= n, timeout=10):
                    raise RuntimeError(f"floor: only {answered[0]} of {n} answers at step {k}")
        return steps / (time.perf_counter() - t0)
    finally:
        for kid in kids:
            try:
                kid.stdin.close()
            except OSError:
                pass
        for kid in kids:
            try:
                kid.wait(10)
            except subprocess.TimeoutExpired:
                kid.kill()
        live.undeclare()
        sub.undeclare()
        if record is not None:
            record.undeclare()
        for p in pubs:
            p.undeclare()
        world.close()


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        ns, ep, n, platoon, combined, bundled, role, rid = sys.argv[2:10]
        if role == "robot":
            robot_main(ns, ep, [int(r) for r in rid.split(",")], int(n), platoon == "1", combined == "1")
        else:
            recorder_main(ns, ep, bundled == "1")
        return
    shapes = {"--combined", "--bundled"}
    asked = shapes & set(sys.argv[1:])
    for n in [int(a) for a in sys.argv[1:] if a not in shapes] or [3]:
        row = {"robots": n, "bare_floor_steps_per_s": round(floor_steps_per_s(n, False), 1),
               "floor_steps_per_s": round(floor_steps_per_s(n, True), 1)}
        for shape in sorted(asked):
            name = shape[2:]
            row[f"{name}_floor_steps_per_s"] = round(floor_steps_per_s(n, True, **{name: True}), 1)
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
