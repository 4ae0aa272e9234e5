"""Zenoh session setup shared by every process: endpoints, namespace, config fetch.

The only module that builds a zenoh config, so every process agrees on scouting,
endpoints and environment variables (docs/runtime.md, "Endpoints").
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import threading
import time
from typing import Callable

import zenoh

from platoon_sim.protocol.wire import codec
from platoon_sim.protocol.wire.keys import DEFAULT_NAMESPACE, Keys
from platoon_sim.protocol.wire.messages import Event
from platoon_sim.protocol.errors import PlatoonError

ENV_CONNECT = "PLATOON_ZENOH_CONNECT"
ENV_LISTEN = "PLATOON_ZENOH_LISTEN"
ENV_NAMESPACE = "PLATOON_NAMESPACE"
ENV_MODE = "PLATOON_ZENOH_MODE"
ENV_CONFIG = "PLATOON_ZENOH_CONFIG"
ENV_SECURE = "PLATOON_SECURE"
ENV_CONFIG_DIGEST = "PLATOON_CONFIG_SHA256"  # the scenario's digest, from the coordinator to its children
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
CLIENT_CONNECT_TIMEOUT_MS = 60000
MAX_REJECT_KEYS = 256  # distinct keys counted one by one; the rest are counted together
REJECT_EVENTS_PER_KEY = 5  # rejected messages reported one by one per key; the rest only counted
ROUTER_WAIT_BEFORE_DROP_US = 5_000_000  # zenoh's wait_before_close for `block` messages
TX_QUEUE_BATCHES = 16  # zenoh's tx queue for data, in 64 kB batches per link (zenoh's default: 2)
# publisher `express` (skip zenoh's batching queue); measured in docs/runtime.md
EXPRESS = os.environ.get("PLATOON_ZENOH_EXPRESS", "0") == "1"
#: zenoh's runtimes (receive, transmit, accept, network) handed over to one thread
ONE_THREAD_RUNTIME = "(rx: (handover: app), tx: (handover: app), acc: (handover: app), net: (handover: app))"


def use_one_zenoh_thread() -> None:
    """Run this process's zenoh on one thread, unless ZENOH_RUNTIME says otherwise.

    A robot steps inside the callback of its sensors and answers from there; with zenoh's
    default runtimes the message comes in on one thread, goes out on another and both
    wake per message. On one thread a step costs ~1.6 context switches instead of ~8, and
    about 15 % less CPU (docs/runtime.md, "Where the time goes"). Safe only for processes
    whose callbacks never wait on the bus themselves (world, robots, recorder; not the
    coordinator, whose session may be the router of a hub). Call before the first session
    opens: zenoh reads the variable once.
    """
    os.environ.setdefault("ZENOH_RUNTIME", ONE_THREAD_RUNTIME)


def zenoh_log_to_stdout() -> None:
    """zenoh's own log on stdout, as RUST_LOG asks (e.g. `RUST_LOG=zenoh=warn`; unset:
    nothing). For the children, whose stdout is their log file; not the coordinator,
    whose stdout is the user's terminal or `--json`. The targets that print the session's
    config (with its password) stay at info whatever RUST_LOG asks (SECRET_LOG_TARGETS)."""
    if os.environ.get("RUST_LOG"):
        os.environ["RUST_LOG"] = quiet_secrets(os.environ["RUST_LOG"])
    zenoh.try_init_log_from_env()


#: zenoh's log targets that print a credential at debug or trace (`Config: ...` at session
#: open, the user-password exchange): kept at info in every child's log
SECRET_LOG_TARGETS = ("zenoh::api::session", "zenoh_transport::unicast::establishment::ext::auth",
                      "zenoh_config")


def quiet_secrets(rust_log: str) -> str:
    """RUST_LOG with the targets that print credentials held at info (later directives win)."""
    return ",".join([rust_log, *(f"{t}=info" for t in SECRET_LOG_TARGETS)])


def _split_env(name: str) -> list[str]:
    return [part.strip() for part in os.environ.get(name, "").split(",") if part.strip()]


def add_bus_args(parser: argparse.ArgumentParser, namespace_help: str | None = None) -> None:
    """The zenoh options every process takes. With `namespace_help`, --namespace has no
    default of its own (a replay then uses each recording's namespace)."""
    g = parser.add_argument_group("zenoh")
    g.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help=f"zenoh endpoint to connect to (repeatable; env {ENV_CONNECT}, comma-separated)")
    g.add_argument("--listen", action="append", default=None, metavar="ENDPOINT",
                   help=f"zenoh endpoint to listen on (repeatable; env {ENV_LISTEN})")
    g.add_argument("--zenoh-config", default=os.environ.get(ENV_CONFIG), metavar="FILE",
                   help=f"a whole zenoh JSON5 config file (env {ENV_CONFIG}); endpoints given here still apply")
    g.add_argument("--zenoh-mode", choices=["peer", "client"], default=os.environ.get(ENV_MODE, "peer"),
                   help=f"zenoh session mode (env {ENV_MODE}; default peer)")
    g.add_argument("--scouting", action="store_true", help="turn multicast scouting on (off by default)")
    g.add_argument("--secure", nargs="?", const="", default=os.environ.get(ENV_SECURE), metavar="DIR",
                   help=f"join with this process's own credential from the security set DIR (made by "
                        f"`platoon secure init`; env {ENV_SECURE}); implies client mode. `platoon run "
                        f"--secure` without DIR makes a fresh set for that run alone (docs/runtime.md, Security)")
    if namespace_help:
        g.add_argument("--namespace", default=os.environ.get(ENV_NAMESPACE) or None, help=namespace_help)
    else:
        g.add_argument("--namespace", default=os.environ.get(ENV_NAMESPACE, DEFAULT_NAMESPACE),
                       help=f"key-expression namespace (env {ENV_NAMESPACE}; default {DEFAULT_NAMESPACE})")


class BusOptionError(PlatoonError, ValueError):
    """A zenoh option that cannot work (endpoint, namespace, mode, config file); the text names it."""


#: zenoh link protocols; those in IP_PROTOCOLS take HOST:PORT
ENDPOINT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "unixpipe", "serial", "vsock")
IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")


def check_endpoint(endpoint: str, flag: str = "--connect") -> None:
    """Raise BusOptionError unless `endpoint` is PROTOCOL/ADDRESS (HOST:PORT for IP links)."""
    example = "e.g. tcp/127.0.0.1:7447"
    proto, sep, rest = endpoint.partition("/")
    address = rest.split("?", 1)[0].split("#", 1)[0]
    if not sep or not address:
        raise BusOptionError(f"{flag} `{endpoint}` is not a zenoh endpoint (PROTOCOL/ADDRESS, {example})")
    if proto not in ENDPOINT_PROTOCOLS:
        raise BusOptionError(f"{flag} `{endpoint}`: unknown protocol `{proto}` "
                             f"(one of {', '.join(ENDPOINT_PROTOCOLS)})")
    if proto in IP_PROTOCOLS:
        host, colon, port = address.rpartition(":")
        if not colon or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
            raise BusOptionError(f"{flag} `{endpoint}`: the address must be HOST:PORT with a port "
                                 f"0-65535 ({example})")


def check_namespace(namespace: str) -> None:
    """Raise BusOptionError unless `namespace` is a plain zenoh key (chunks, no wildcards).

    A wildcard (`*`, `**`, `$*`) would make every key of the run a pattern, so a process
    would publish to and hear other runs; `?` and `#` are not allowed in zenoh keys at all.
    """
    ns = namespace.strip("/")
    bad = sorted(set(ns) & set("*$?#"))
    if not ns or bad or any(not chunk for chunk in ns.split("/")) or any(c.isspace() for c in ns):
        why = (f"contains {' '.join(bad)}" if bad else "is empty" if not ns
               else "has an empty level (`//`)" if any(not c for c in ns.split("/")) else "contains white space")
        raise BusOptionError(f"--namespace `{namespace}` {why}: a namespace is one or more "
                             "`/`-separated levels without wildcards, e.g. `platoon` or `lab/run1`")
    if ns.startswith("@"):
        raise BusOptionError(f"--namespace `{namespace}`: keys starting with `@` are zenoh's own")


class BusOptions:
    """Resolved zenoh options (from CLI args and environment)."""

    def __init__(self, connect=(), listen=(), config_file=None, mode="peer", scouting=False,
                 namespace=DEFAULT_NAMESPACE, secure=None):
        self.connect = list(connect)
        self.listen = list(listen)
        self.config_file = config_file
        self.mode = mode
        self.scouting = scouting
        self.namespace = namespace
        self.secure = secure  # security set folder ("" = `platoon run` makes a fresh one)
        self.extra: dict[str, object] = {}  # config path -> value, inserted last (the secure router)

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> "BusOptions":
        """The options of a command line (and environment), validated: BusOptionError."""
        opts = cls(
            connect=args.connect if args.connect else _split_env(ENV_CONNECT),
            listen=args.listen if args.listen else _split_env(ENV_LISTEN),
            config_file=args.zenoh_config, mode=args.zenoh_mode, scouting=args.scouting,
            namespace=args.namespace, secure=getattr(args, "secure", None))
        opts.validate()
        return opts

    def validate(self) -> None:
        """Raise BusOptionError naming the first option zenoh could not use."""
        if self.mode not in ("peer", "client"):
            raise BusOptionError(f"--zenoh-mode `{self.mode}` must be peer or client (env {ENV_MODE})")
        for flag, endpoints in (("--connect", self.connect), ("--listen", self.listen)):
            for ep in endpoints:
                check_endpoint(ep, flag)
        if self.namespace is not None:  # None: replay's "the recording's own"
            check_namespace(self.namespace)
        if self.secure and not os.path.isdir(self.secure):
            raise BusOptionError(f"--secure `{self.secure}` is not a folder (a security set from "
                                 f"`platoon secure init`; env {ENV_SECURE})")
        if self.config_file:
            path = self.config_file
            if not os.path.isfile(path):
                why = "is a directory" if os.path.isdir(path) else "does not exist"
                raise BusOptionError(f"--zenoh-config `{path}` {why} (env {ENV_CONFIG})")
            try:
                zenoh.Config.from_file(path)
            except Exception as exc:  # zenoh.ZError with the parser's message
                text = " ".join(str(exc).split(" at /", 1)[0].split())
                raise BusOptionError(f"--zenoh-config `{path}` is not a zenoh config: {text}") from None

    def child_args(self) -> list[str]:
        """Command-line flags that give a child process the same bus."""
        out = ["--namespace", self.namespace, "--zenoh-mode", self.mode]
        for ep in self.connect:
            out += ["--connect", ep]
        if self.config_file:
            out += ["--zenoh-config", self.config_file]
        if self.scouting:
            out.append("--scouting")
        if self.secure:
            out += ["--secure", self.secure]
        return out

    def zenoh_config(self, identity: str | None = None) -> zenoh.Config:
        """The session's config; with `secure`, `identity`'s credential from the set, in client mode."""
        conf = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        mode = self.mode
        if self.secure is not None and mode != "router":
            for path, value in credential(self.secure, identity).items():
                conf.insert_json5(path, json.dumps(value))
            mode = "client"  # a peer would accept unauthenticated links of its own
        conf.insert_json5("mode", json.dumps(mode))
        for path, value in data_path_settings(router=mode == "router").items():
            conf.insert_json5(path, json.dumps(value))
        if not self.scouting:
            conf.insert_json5("scouting/multicast/enabled", "false")
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(self.listen))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(self.connect))
            if mode == "client":
                # a client gives up at once by default; containers start in any order, so
                # wait for the router as long as we would wait for the scenario
                conf.insert_json5("connect/timeout_ms", str(CLIENT_CONNECT_TIMEOUT_MS))
        for path, value in self.extra.items():
            conf.insert_json5(path, json.dumps(value))
        return conf


def data_path_settings(router: bool) -> dict[str, object]:
    """zenoh settings (config path -> value) every process of a run needs to lose nothing;
    also written into a security set's router.json5 and used by `platoon router`, so a
    zenohd or a container router of a deployment is as safe as the coordinator's."""
    out: dict[str, object] = {
        # room for bursts (a 30-robot step is ~30 kB of truth and sensors) before a link is
        # "congested": 16 batches instead of 2 for data (docs/runtime.md, "What went missing")
        "transport/link/tx/queue/size/data": TX_QUEUE_BATCHES,
        # zenoh puts payloads of 3 kB and more (a truth of 10+ robots) into shared memory
        # between local processes, and drops them silently when the receiver was descheduled
        # for ~100 ms before it took them (zenoh issue 2628; docs/runtime.md, "Lost truths")
        "transport/shared_memory/enabled": False,
    }
    if router:
        # a hub shares one link to the recorder among everyone: a message published with
        # `drop` (a robot's state) waits there as long as a `block` one (zenoh's default
        # is 1 ms), so a recorder that stalls holds the run back instead of losing states
        out["transport/link/tx/queue/congestion_control/drop/wait_before_drop"] = ROUTER_WAIT_BEFORE_DROP_US
    return out


def config_digest(data: bytes) -> str:
    """SHA-256 of a resolved scenario as served on NS/config: in an open run anyone can answer
    there, so a child started by the coordinator takes only the scenario with this digest."""
    import hashlib

    return hashlib.sha256(data).hexdigest()


def identity_of(role: str, rid: int | str = 0) -> str:
    """The user name a process authenticates as in a security set (`robot-2`, `host-1-25`, `world`, ...)."""
    return f"{role}-{rid}" if role in ("robot", "host") else role


def credential(folder: str, identity: str | None) -> dict[str, object]:
    """Config paths -> values of `identity`'s credential file in a security set folder.

    The file (`DIR/<identity>.json`, written by `platoon secure init`) is a zenoh config
    fragment: the user/password and, for a TLS set, the CA that signs the router's
    certificate (named relative to DIR).
    """
    if not folder:
        raise FileNotFoundError("--secure needs the folder of a security set here "
                                "(`platoon secure init DIR`; only `platoon run` makes a fresh one)")
    path = os.path.join(folder, f"{identity}.json")
    try:
        with open(path) as f:
            frag = json.load(f)
        usrpwd = frag["transport"]["auth"]["usrpwd"]
    except FileNotFoundError:
        raise FileNotFoundError(f"no credential for {identity} in the security set {folder} "
                                f"({path} is missing; `platoon secure init` makes one per process)") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise FileNotFoundError(f"{path} is not a credential of a security set ({exc})") from None
    out: dict[str, object] = {"transport/auth/usrpwd": usrpwd}
    tls = frag["transport"].get("link", {}).get("tls")
    if tls:  # file names relative to the set, so a set can be copied to another host's folder
        out["transport/link/tls"] = {k: os.path.join(folder, v) if isinstance(v, str) else v
                                     for k, v in tls.items()}
    return out


class StopFlag:
    """Set by SIGINT/SIGTERM so a process leaves its loop and closes its session cleanly."""

    def __init__(self, install: bool = True):
        self.event = threading.Event()
        if install and threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, self._handle)
            signal.signal(signal.SIGTERM, self._handle)

    def _handle(self, signum, frame) -> None:
        self.event.set()

    def __bool__(self) -> bool:
        return self.event.is_set()

    def set(self) -> None:
        self.event.set()

    def wait(self, timeout: float) -> bool:
        return self.event.wait(timeout)


def queued(sub):
    """(key, payload) of every sample waiting in a queued subscriber's handler, oldest first."""
    while True:
        sample = sub.try_recv()
        if sample is None:
            return
        yield str(sample.key_expr), sample.payload.to_bytes()


class BatchSubscriber:
    """A subscriber whose samples wait in zenoh's queue and are handed over in batches."""

    def __init__(self, session, key: str, on_batch: Callable[[list], None], interval: float, capacity: int):
        self._sub = session.declare_subscriber(key, zenoh.handlers.FifoChannel(capacity))
        self._on_batch = on_batch
        self._interval = interval
        self._stop = threading.Event()
        self.errors = 0
        self._thread = threading.Thread(target=self._loop, name=f"batch {key}", daemon=True)
        self._thread.start()

    def _drain(self) -> list:
        return [(key, payload, time.time_ns()) for key, payload in queued(self._sub)]

    def _loop(self) -> None:
        while True:
            stopping = self._stop.wait(self._interval)
            batch = self._drain()
            if batch:
                try:
                    self._on_batch(batch)
                except Exception as exc:  # never let the batch thread die silently
                    self.errors += 1
                    if self.errors <= 3:
                        print(f"error handling {len(batch)} message(s): {exc}", flush=True)
            if stopping:
                return

    def flush(self) -> None:
        """Stop, hand over everything still queued, then stop receiving."""
        if not self._stop.is_set():
            self._stop.set()
            self._thread.join(30)

    def undeclare(self) -> None:
        self.flush()
        self._sub.undeclare()


class QueuedSubscriber:
    """A subscriber whose samples wait in a zenoh ring queue until `take()` (Node.subscribe_queued)."""

    def __init__(self, node: "Node", key: str, kind, limits, capacity: int):
        self._node, self._kind, self._limits = node, kind, limits
        self._sub = node.session.declare_subscriber(key, zenoh.handlers.RingChannel(capacity))

    def take(self) -> list:
        """(message, key) of every valid message queued since the last call, oldest first."""
        out = []
        for keystr, payload in queued(self._sub):
            msg = self._node.validate(keystr, payload, self._kind, self._limits)
            if msg is not None:
                out.append((msg, keystr))
        return out

    def undeclare(self) -> None:
        self._sub.undeclare()


class Node:
    """A process's presence on the bus: session, liveliness token, events, rejects.

    Subclasses (the world, a robot, the recorder, the coordinator) declare their own
    subscribers through `subscribe`, which decodes and validates, so a bad message is
    counted and reported here and never reaches the core.
    """

    def __init__(self, opts: BusOptions, role: str, rid: int | str = 0, identity: str | None = None,
                 session: zenoh.Session | None = None):
        """`session`: share another node's session (the agents of a robot host), which this
        node then never closes; `identity`: the credential to open one with, if not the role's."""
        self.opts = opts
        self.keys = Keys(opts.namespace)
        self.role = role
        self.rid = rid
        self.source = f"{role}/{rid}" if role == "robot" else role
        self.owns_session = session is None
        self.session = session or zenoh.open(opts.zenoh_config(identity or identity_of(role, rid)))
        self._declared: list = []
        self._events_pub = self.session.declare_publisher(self.keys.event(role, rid))
        self.rejected = 0
        self.rejected_by_key: dict[str, int] = {}
        self._lock = threading.Lock()
        self.sim_time = 0.0
        self.token = None
        self.ready_token = None
        self.block_data = False  # lockstep: per-step traffic blocks too (see `publisher`)

    # ---------------------------------------------------------------- presence
    def announce(self) -> None:
        """Declare the liveliness token: from now on others see this process."""
        self.token = self.session.liveliness().declare_token(self.keys.alive(self.role, self.rid))

    def ready(self, expected: list[str], timeout: float = 60.0, stop: "StopFlag | None" = None) -> list[str]:
        """Declare NS/ready/{role}/{id} once the tokens of all `expected` peers are seen.

        In peer mode a token only arrives over a direct link, after the subscribers its
        owner declared before it, so seeing every peer's token means every message this
        process publishes from now on reaches them. The coordinator starts the clock on
        the ready tokens, so no first message is lost. Returns the peers still missing
        (on timeout: declared ready anyway, the coordinator reports it).
        """
        seen: set[str] = set()
        changed = threading.Event()
        prefix = f"{self.keys.ns}/alive/"

        def on_alive(sample: zenoh.Sample) -> None:
            name = str(sample.key_expr)[len(prefix):]
            if sample.kind == zenoh.SampleKind.DELETE:
                seen.discard(name)
            else:
                seen.add(name)
            changed.set()

        sub = self.session.liveliness().declare_subscriber(self.keys.alive_all, on_alive, history=True)
        me = f"{self.role}/{self.rid}"
        want = [n for n in expected if n != me]
        deadline = time.monotonic() + timeout
        try:
            while not stop and time.monotonic() < deadline:
                if all(n in seen for n in want):
                    break
                changed.wait(0.1)
                changed.clear()
        finally:
            sub.undeclare()
        self.declare_ready()
        return [n for n in want if n not in seen]

    def declare_ready(self) -> None:
        """Declare NS/ready/{role}/{id} (`ready` waits for the peers first)."""
        self.ready_token = self.session.liveliness().declare_token(self.keys.ready(self.role, self.rid))

    def publisher(self, key: str, block: bool = False):
        """A publisher; `block`: wait for room when a link is congested instead of dropping.

        In real time, per-step control traffic (sensors, states) drops for a congested
        link: a robot behind a cut link must not stall the world or its neighbours, and a
        stale sensor is worth nothing. The world's record of the run (truth, camera, clock,
        summary) blocks: nothing of it is lost on the way to the recorder. In lockstep
        (`block_data`, set once the scenario is known) every publisher blocks: the run slows
        down rather than lose a message. Whatever is still lost is counted in the
        recording's completeness report.
        """
        cc = zenoh.CongestionControl.BLOCK if block or self.block_data else zenoh.CongestionControl.DROP
        pub = self.session.declare_publisher(key, congestion_control=cc, express=EXPRESS)
        self._declared.append(pub)
        return pub

    def watch(self, key: str, on_change: Callable[[str, bool], None], history: bool = True):
        """Follow liveliness tokens matching `key`: `on_change(token_key, alive)`."""

        def callback(sample: zenoh.Sample) -> None:
            on_change(str(sample.key_expr), sample.kind != zenoh.SampleKind.DELETE)

        sub = self.session.liveliness().declare_subscriber(key, callback, history=history)
        self._declared.append(sub)
        return sub

    def subscribe_batched(self, key: str, on_batch: Callable[[list], None], interval: float = 0.02,
                          capacity: int = 1 << 20) -> "BatchSubscriber":
        """Receive `key` into zenoh's own queue and hand it over in batches from one thread.

        `on_batch([(key, payload, wall_ns), ...])` runs every `interval` wall seconds with
        whatever arrived, so a process that sees every message of a run (the recorder)
        takes one Python wake-up per batch instead of one per message. The queue blocks the
        sender when full rather than dropping.
        """
        batch = BatchSubscriber(self.session, key, on_batch, interval, capacity)
        self._declared.append(batch)
        return batch

    def subscribe_queued(self, key: str, kind, limits=None, capacity: int = 256) -> "QueuedSubscriber":
        """Receive `key` into zenoh's own queue, with no Python wake-up per message; `take()`
        returns the valid ones that arrived since (bad ones counted like `subscribe`'s).

        For an input that is read when something else arrives (a robot reads its ring
        neighbour's state when its sensors come): the robot process wakes once per step,
        not twice. The queue keeps the newest `capacity` messages and drops older ones.
        """
        sub = QueuedSubscriber(self, key, kind, limits, capacity)
        self._declared.append(sub)
        return sub

    def validate(self, keystr: str, data: bytes, kind, limits):
        """The decoded, range-checked message, or None (then counted and reported)."""
        try:
            msg = codec.decode(data, kind)
        except codec.Rejected as exc:
            self.reject(keystr, str(exc))
            return None
        if limits is not None:
            try:
                why = limits.check(msg)
            except Exception as exc:  # a check that cannot cope with a value: the message is bad
                why = f"cannot be checked ({type(exc).__name__})"
            if why is not None:
                self.reject(keystr, f"{kind.__name__}: {why}")
                return None
        return msg

    def subscribe(self, key: str, kind, handler: Callable, raw: bool = False, direct: bool = True,
                  limits=None):
        """Subscribe with validation: `handler(msg, key)` only ever sees a valid message.

        `direct` (default) runs the handler on zenoh's own receiving thread instead of
        zenoh-python's default hand-off to a Python thread per subscriber: one thread
        wake-up less per message (see docs/runtime.md, "Where the time goes"). A direct
        handler must not block for long (it holds up that link's reception); it may
        publish. With `direct=False` the handler runs on a Python thread of its own.
        """

        def callback(sample: zenoh.Sample) -> None:
            keystr = str(sample.key_expr)
            data = sample.payload.to_bytes()
            if raw:
                handler(data, keystr)
                return
            msg = self.validate(keystr, data, kind, limits)
            if msg is not None:
                handler(msg, keystr)

        sub = self.session.declare_subscriber(
            key, zenoh.handlers.Callback(callback, indirect=False) if direct else callback)
        self._declared.append(sub)
        return sub

    def reject(self, key: str, reason: str) -> None:
        """Count a bad message; report the first few per key one by one (a flood stays cheap)."""
        with self._lock:
            self.rejected += 1
            if key not in self.rejected_by_key and len(self.rejected_by_key) >= MAX_REJECT_KEYS:
                key = f"{self.keys.ns}/(other keys)"  # a flood of made-up keys stays bounded
            n = self.rejected_by_key[key] = self.rejected_by_key.get(key, 0) + 1
        if n <= REJECT_EVENTS_PER_KEY:
            more = " (further ones on this key are only counted)" if n == REJECT_EVENTS_PER_KEY else ""
            self.event("warning", "rejected_message",
                       f"{self.source} rejected a message on {key}: {reason}{more}", robot=Keys.robot_id(key) or 0)

    def report_rejected(self) -> None:
        """One event with this process's rejected-message totals per key (called at the end)."""
        with self._lock:
            counts = dict(self.rejected_by_key)
        if counts:
            text = ", ".join(f"{k} {n}" for k, n in sorted(counts.items()))
            self.event("warning", "rejected_totals", f"{self.source} rejected {sum(counts.values())} "
                       f"message(s): {text}", counts=counts)

    def event(self, level: str, kind: str, message: str, robot: int = 0, step: int = -1,
              counts: dict[str, int] | None = None) -> None:
        ev = Event(t=float(self.sim_time), source=self.source, level=level, kind=kind, message=message,
                   robot=robot, step=step, counts=counts or {})
        try:
            self._events_pub.put(codec.encode(ev))
        except Exception:  # session already closing: the event cannot be delivered
            pass

    # ---------------------------------------------------------------- config
    def fetch_config(self, timeout: float = 60.0, stop: StopFlag | None = None) -> bytes:
        """Ask the coordinator's queryable for the resolved scenario, retrying until it answers."""
        deadline = time.monotonic() + timeout
        digest = os.environ.get(ENV_CONFIG_DIGEST)  # set by `platoon run` for the children it starts
        while time.monotonic() < deadline and not stop:
            for reply in self.session.get(self.keys.config, timeout=1.0, target=zenoh.QueryTarget.ALL,
                                          consolidation=zenoh.ConsolidationMode.NONE):
                if reply.ok is None:
                    continue
                data = reply.ok.payload.to_bytes()
                if digest is None or config_digest(data) == digest:
                    return data
                self.reject(self.keys.config, "a scenario that is not the coordinator's (its SHA-256 "
                                              f"differs from {ENV_CONFIG_DIGEST})")
            time.sleep(0.2)
        raise TimeoutError(f"no scenario on {self.keys.config} within {timeout:.0f} s "
                           "(is the coordinator running, and are the endpoints right?)")

    # ---------------------------------------------------------------- shutdown
    def close(self) -> None:
        """Undeclare everything and close the session (avoids zenoh's hang at exit)."""
        self.leave()
        if self.owns_session:
            try:
                self.session.close()
            except Exception:
                pass

    def take_declared(self) -> list:
        """Hand over what this node declared so far (a robot host keeps its process-wide
        watch of the coordinator when the robot whose node it was made on leaves)."""
        out, self._declared = self._declared, []
        return out

    def leave(self) -> None:
        """Undeclare everything this node declared (its tokens go: to the others it is gone);
        the session stays open (a robot host's other agents share it)."""
        for entity in reversed(self._declared):
            try:
                entity.undeclare()
            except Exception:
                pass
        self._declared.clear()
        for name in ("ready_token", "token"):
            token = getattr(self, name)
            if token is not None:
                try:
                    token.undeclare()
                except Exception:
                    pass
                setattr(self, name, None)
        try:
            self._events_pub.undeclare()
        except Exception:
            pass
