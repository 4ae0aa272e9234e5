"""The recorder process: everything under NS on the bus into one MCAP file.

`platoon record --out FILE` (the CLI is coordinator/cli.py; this module gives it
`add_arguments(parser)` and `run(args) -> int`). See docs/recording.md for the channels.

Off the hot path: samples wait in zenoh's own queue and are decoded, validated and
written in batches every few tens of milliseconds (`Node.subscribe_batched`), so the
recorder costs the run one Python wake-up per batch, not one per message.

Order of startup matters: the subscription to `NS/**` and the liveliness subscriber are
declared *before* the recorder's liveliness token, and the coordinator starts the clock
only once it sees the token, so no message of the run is missed.
"""
from __future__ import annotations

import argparse
import json
import socket
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import msgspec

from platoon_sim.protocol.wire import codec
from platoon_sim.protocol.runtime.argtypes import bounded
from platoon_sim.protocol.runtime.bus import Node, StopFlag
from platoon_sim.protocol.runtime.options import BusOptions, add_bus_args, use_one_zenoh_thread, zenoh_log_to_stdout
from platoon_sim.protocol.wire.keys import CONTRACT_VERSION, Keys
from platoon_sim.protocol.wire.limits import RunLimits
from platoon_sim.protocol.wire.messages import Control, Event, WorldSummary
from platoon_sim.protocol.runtime.shell import settle_memory, watch_coordinator
from platoon_sim.recorder.formats import live_view
from platoon_sim.recorder.completeness import Completeness, missing_text
from platoon_sim.recorder.formats.foxglove import DERIVED_FROM, FoxgloveDeriver, sim_ns
from platoon_sim.recorder.formats.foxglove import SCHEMAS as FOXGLOVE_SCHEMAS
from platoon_sim.recorder.channels import (LIVELINESS_SCHEMA, LIVELINESS_SUFFIX, PERMISSIVE_SCHEMA, REJECTED_SCHEMA,
                                           REJECTED_SUFFIX, channel_matcher, message_schema, schema_name)
from platoon_sim.recorder.record.writer import COMPRESSIONS, RecordingWriter, SplitWriter
from platoon_sim.protocol.wire.keys import DEFAULT_MAX_BYTES, channel_for

STOP_GRACE = 0.5  # wall seconds to wait for stragglers after the world's summary and a `stop`
STOP_WAIT = 5.0  # wall seconds to wait after a `stop` when the world's summary never comes
MAX_REJECTED_PAYLOAD = 4096  # bytes of a rejected payload kept in the file
MAX_UNKNOWN_KEYS = 64  # keys outside the contract kept as channels; beyond that rejected
MAX_REJECT_KEYS = 256  # distinct keys counted one by one in the rejected totals
MAX_ROUTES = 4096  # keys whose handling is kept (forged keys beyond that are worked out each time)

_json_any = msgspec.json.Decoder()
_enc = msgspec.json.Encoder()


def _finite_number(value) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and value == value \
        and abs(value) != float("inf")


class _Route:
    """Per key: its type, whether it is recorded, and what to do with its messages."""

    __slots__ = ("kind", "keep", "needed", "rid", "name", "schema", "has_t", "complete", "derive", "last",
                 "old")

    def __init__(self, kind, keep: bool):
        self.kind, self.keep, self.needed, self.rid = kind, keep, False, None
        self.old = False  # a channel of an earlier contract only: nobody in a live v2 run sends it
        self.name, self.schema, self.has_t = "", None, False
        self.complete = self.derive = None
        self.last = False  # the stop or the world's summary: the recorder acts on it


class Recorder:
    """Classifies, validates and writes messages; the zenoh wiring is in `RecorderProcess`.

    `on_message(key, data, wall_ns)` and `on_batch([...])` may be called from any thread.
    `limits` (set once the scenario is known) rejects messages that make no sense in the
    run, so a forged `t = 1e308` can neither crash the recorder nor move its clock.
    """

    def __init__(self, writer: RecordingWriter, keys: Keys, foxglove: bool = True,
                 topics: list[str] | None = None, exclude: list[str] | None = None):
        self.writer = writer
        self.keys = keys
        self.topics, self.exclude = list(topics or []), list(exclude or [])
        self._match = channel_matcher(self.topics, self.exclude) if (self.topics or self.exclude) else None
        self._wanted: dict[str, bool] = {}
        self.filtered = 0  # messages received on channels not asked for
        self.deriver = FoxgloveDeriver(keys) if foxglove else None
        self.limits: RunLimits | None = None
        self.completeness = Completeness(keys)
        self.sim_time = 0.0
        self.rejected = 0
        self.rejected_by_key: dict[str, int] = {}
        self.unknown_keys = 0
        self.skipped = 0
        self.world_summary: WorldSummary | None = None
        self.stop_requested_at: float | None = None  # monotonic time a `stop` command arrived
        self.summary_at: float | None = None  # monotonic time the world's summary arrived
        self.rejected_topic = f"{keys.ns}/{REJECTED_SUFFIX}"
        self.liveliness_topic = f"{keys.ns}/{LIVELINESS_SUFFIX}"
        self._routes: dict[str, _Route] = {}
        self._log_t: float | None = None
        self._log_ns = 0  # ns_time(_log_t)

    ns_time = staticmethod(sim_ns)  # simulation time -> log time [ns]

    def prepare(self, keys: list[str]) -> None:
        """Work out the routes of keys the run will publish on before it starts: the first
        message on each key cost ~0.15 ms (schema, handlers): a 20-robot run's first batch
        took 15 ms instead of ~1.5, in its first steps; 8-12 ms with this. Not past what
        the route cache keeps (MAX_ROUTES): those would be made again anyway."""
        if len(self._routes) + len(keys) > MAX_ROUTES:
            return
        for key in keys:
            self._route(key)

    def _route(self, key: str) -> "_Route":
        """What the recorder does with messages on `key`, worked out once per key (a bounded
        number of keys; forged keys beyond that are worked out each time)."""
        try:
            return self._routes[key]
        except KeyError:
            pass
        kind = self.keys.message_type(key)
        route = _Route(kind, self.wanted(key))
        if kind is not None:
            route.rid = Keys.robot_id(key)
            route.name, route.schema = schema_name(kind), message_schema(kind)
            route.needed = self._needed(kind)
            route.has_t = "t" in kind.__struct_fields__
            route.complete = self.completeness.handler(key, kind)
            route.derive = self.deriver.handler(key, kind) if self.deriver is not None else None
            route.last = issubclass(kind, (Control, WorldSummary))
            route.old = not channel_for(self.keys.relative(key)).current
        if len(self._routes) < MAX_ROUTES:
            self._routes[key] = route
        return route

    def wanted(self, topic: str) -> bool:
        """Is `topic` to be written (`--topics` / `--exclude`, as in replay)? Cached per topic."""
        if self._match is None:
            return True
        try:
            return self._wanted[topic]
        except KeyError:
            ok = self._match(topic, self.keys.ns)
            if len(self._wanted) < MAX_ROUTES:
                self._wanted[topic] = ok
            return ok

    def _needed(self, kind) -> bool:
        """A message on a channel not asked for is still decoded when the recorder needs it:
        the stop and the world's summary (to know when to finish and what was published),
        and the sources of the derived Foxglove channels."""
        return kind in (Control, WorldSummary) or (self.deriver is not None and kind in DERIVED_FROM)

    def on_batch(self, batch: list[tuple[str, bytes, int]]) -> None:
        """Every message of a batch: one that cannot be handled is rejected alone (never the
        batch with it); a failing write (a full disk) is raised, for the process to report."""
        with self.writer.lock:
            one = self._on_message
            for key, data, wall_ns in batch:
                try:
                    one(key, data, wall_ns)
                except OSError:
                    raise
                except Exception as exc:  # a bug or a hostile payload: count it, keep the rest
                    self._reject(key, f"could not be handled: {type(exc).__name__}", data, wall_ns)

    def on_message(self, key: str, data: bytes, wall_ns: int | None = None) -> None:
        with self.writer.lock:
            self._on_message(key, data, time.time_ns() if wall_ns is None else wall_ns)

    def _on_message(self, key: str, data: bytes, wall_ns: int) -> None:
        """One message, the writer's lock held: validate, write, derive."""
        try:
            route = self._routes[key]
        except KeyError:
            if key == self.keys.config:
                self.skipped += 1
                return
            route = self._route(key)
        kind = route.kind
        if kind is None:
            self._untyped(key, data, wall_ns, route.keep)
            return
        keep = route.keep
        if not keep:
            self.filtered += 1
            if not route.needed:
                return
        limits = self.limits
        if limits is not None:
            rid = route.rid
            if rid is not None and not 1 <= rid <= limits.robots:
                self._reject(key, f"no robot {rid} in this run (1..{limits.robots})", data, wall_ns)
                return
            if route.old:  # forged: it would only make "steps missing" on channels nobody uses
                self._reject(key, f"a contract v1 channel in a v{CONTRACT_VERSION} run", data, wall_ns)
                return
        try:
            msg = codec.decode(data, kind)
        except codec.Rejected as exc:
            self._reject(key, str(exc), data, wall_ns)
            return
        if limits is not None:
            why = limits.check(msg)
            if why is not None:
                self._reject(key, f"{kind.__name__}: {why}", data, wall_ns)
                return
        if route.has_t:
            self.sim_time = float(msg.t)
        if self.sim_time != self._log_t:  # messages of one step share their time
            self._log_t = self.sim_time
            self._log_ns = self.ns_time(self.sim_time)
        log_ns = self._log_ns
        w = self.writer
        if keep:
            w.write(key, log_ns, wall_ns, data, route.name, route.schema)
            if route.complete is not None:
                route.complete(msg)
        if route.derive is not None:
            match = self._match
            for topic, name, payload in route.derive(msg):
                if match is None or self.wanted(topic):
                    w.write(topic, log_ns, wall_ns, payload, name, FOXGLOVE_SCHEMAS[name])
        if route.last:
            if isinstance(msg, WorldSummary):
                self.world_summary = msg
                self.summary_at = time.monotonic()
            elif msg.command == "stop" and self.stop_requested_at is None:
                self.stop_requested_at = time.monotonic()

    def _untyped(self, key: str, data: bytes, wall_ns: int, keep: bool) -> None:
        """A key without a known type: kept if it is JSON at all (on a bounded number of keys)."""
        if not keep:
            self.filtered += 1
            return
        w = self.writer
        if not w.has_channel(key) and self.unknown_keys >= MAX_UNKNOWN_KEYS:
            self._reject(key, f"more than {MAX_UNKNOWN_KEYS} keys outside the contract", data, wall_ns)
            return
        if len(data) > DEFAULT_MAX_BYTES:
            self._reject(key, f"{len(data)} bytes on a key outside the contract (limit {DEFAULT_MAX_BYTES})",
                         data, wall_ns)
            return
        try:
            value = _json_any.decode(data)
        except RecursionError:
            self._reject(key, "no known type and nested too deeply", data, wall_ns)
            return
        except (msgspec.DecodeError, ValueError) as exc:
            self._reject(key, f"no known type and not valid JSON: {exc}", data, wall_ns)
            return
        t = value.get("t") if isinstance(value, dict) else None
        log_ns = self.ns_time(t if _finite_number(t) else self.sim_time)
        if not w.has_channel(key):
            self.unknown_keys += 1
        w.write(key, log_ns, wall_ns, data, "json", PERMISSIVE_SCHEMA)

    def _reject(self, key: str, reason: str, data: bytes, wall_ns: int) -> None:
        if not self.wanted(key):  # a bad message on a channel not asked for: not ours to count
            return
        self.rejected += 1
        counted = key if key in self.rejected_by_key or len(self.rejected_by_key) < MAX_REJECT_KEYS \
            else f"{self.keys.ns}/(other keys)"
        self.rejected_by_key[counted] = self.rejected_by_key.get(counted, 0) + 1
        text = data[:MAX_REJECTED_PAYLOAD].decode("utf-8", errors="replace")
        if len(data) > MAX_REJECTED_PAYLOAD:
            text += f"... ({len(data)} bytes in all)"
        record = {"key": key, "reason": reason, "payload": text}
        if self.wanted(self.rejected_topic):
            self.writer.write(self.rejected_topic, self.ns_time(self.sim_time), wall_ns, _enc.encode(record),
                              "platoon.Rejected", REJECTED_SCHEMA)

    def on_liveliness(self, key: str, alive: bool, wall_ns: int | None = None) -> None:
        wall_ns = time.time_ns() if wall_ns is None else wall_ns
        if not self.wanted(self.liveliness_topic):
            return
        rel = self.keys.relative(key).split("/")
        role = rel[1] if len(rel) > 1 else ""
        rid = "/".join(rel[2:]) if len(rel) > 2 else ""
        with self.writer.lock:
            record = {"t": self.sim_time, "key": key, "role": role, "id": rid, "alive": alive}
            self.writer.write(self.liveliness_topic, self.ns_time(self.sim_time), wall_ns, _enc.encode(record),
                              "platoon.Liveliness", LIVELINESS_SCHEMA)

    def write_event(self, source: str, level: str, kind: str, message: str) -> bytes:
        """Write an Event of the recorder's own into the file (when NS/events is recorded);
        returns its payload."""
        with self.writer.lock:
            ev = Event(t=self.sim_time, source=source, level=level, kind=kind, message=message)
            data = codec.encode(ev)
            key = self.keys.event("recorder")
            if self.wanted(key):
                self.writer.write(key, self.ns_time(self.sim_time), time.time_ns(), data,
                                  schema_name(Event), message_schema(Event))
            return data

    def done(self, now: float) -> bool:
        """After a `stop`: once the world's summary is in (it is the world's last message, so
        every truth and camera frame before it is too) plus STOP_GRACE for the robots'
        last states on their own links; without a summary, STOP_WAIT after the stop."""
        if self.stop_requested_at is None:
            return False
        if self.summary_at is not None:
            return now - max(self.summary_at, self.stop_requested_at) >= STOP_GRACE
        return now - self.stop_requested_at >= STOP_WAIT

    def finish(self, source: str) -> dict:
        """Write what is missing (per channel) and the rejected totals into the file."""
        robots = self.limits.robots if self.limits is not None else None
        report = self.completeness.report(self.world_summary, wanted=self.wanted if self._match else None,
                                          robots=robots)
        if self._match is not None:
            report["topics"], report["exclude"] = self.topics, self.exclude
            report["filtered"] = self.filtered
        report["rejected"] = self.rejected
        report["rejected_by_key"] = dict(self.rejected_by_key)
        self.writer.add_metadata("completeness", {k: json.dumps(v) for k, v in report.items()})
        if report["missing_total"]:
            text = "recording is missing " + missing_text(report)
            self.write_event(source, "warning", "messages_missing", text)
        return report


class RecorderProcess:
    """Zenoh wiring of a `Recorder`: subscriptions, token, config, shutdown."""

    def __init__(self, opts: BusOptions, out: Path, flush_interval: float | None = None,
                 foxglove: bool = True, log=print, topics: list[str] | None = None,
                 exclude: list[str] | None = None, compression: str = "zstd",
                 split_duration: float | None = None, split_size: float | None = None,
                 live: tuple[str, int] | None = None):
        self.opts = opts
        self.out = out
        self.log = log
        self.flush_override = flush_interval
        interval = flush_interval if flush_interval else 1.0
        if split_duration or split_size:
            self.writer = SplitWriter(out, flush_interval=interval, compression=compression,
                                      duration_ns=int(round(split_duration * 1e9)) if split_duration else None,
                                      max_bytes=int(split_size * 1e6) if split_size else None)
        else:
            self.writer = RecordingWriter(out, flush_interval=interval, compression=compression)
        self.view = None
        if live is not None:  # the live view shows exactly what is written (docs/recording.md, Foxglove)
            from platoon_sim.recorder.formats.live_view import LiveView, Tee
            try:
                self.view = LiveView(*live)
            except BaseException:
                self.writer.close()
                raise
            self.writer = Tee(self.writer, self.view)
        try:
            self.node = Node(opts, "recorder")
        except BaseException:
            self.writer.close()  # (and the live view)
            raise
        self.recorder = Recorder(self.writer, self.node.keys, foxglove=foxglove, topics=topics, exclude=exclude)
        self._live_sub = None
        self._sub = None
        self._started_wall = datetime.now(timezone.utc)
        self.scenario_name: str | None = None
        self.write_error: str | None = None  # the first batch that could not be written: why

    def start(self) -> None:
        keys = self.node.keys
        rec = self.recorder
        failures = [0]

        def on_batch(batch: list) -> None:
            try:
                rec.on_batch(batch)
            except Exception as exc:  # disk full, ...: say so (a few times), keep the process alive
                failures[0] += 1
                if self.write_error is None:
                    self.write_error = write_error_text(self.out, exc)
                if failures[0] <= 3:
                    self.log(f"recorder: error: could not record {len(batch)} message(s): {exc}", file=sys.stderr)

        self._sub = self.node.subscribe_batched(keys.all, on_batch)

        def on_live(key: str, alive: bool) -> None:
            try:
                rec.on_liveliness(key, alive, time.time_ns())
            except Exception as exc:  # never let a callback die silently mid-run
                self.log(f"recorder: liveliness record failed: {exc}", file=sys.stderr)

        self._live_sub = self.node.watch(keys.alive_all, on_live)
        self.writer.add_metadata("recording", {
            "namespace": keys.ns, "started_at": self._started_wall.isoformat(timespec="seconds"),
            "host": socket.gethostname(), "recorder": "platoon-sim recorder",
            "contract_version": str(CONTRACT_VERSION),
            "log_time": "simulation time [ns]",
            "publish_time": "wall time the recorder took the message from its queue [ns since Unix epoch]"})
        self.node.announce()

    def store_config(self, data: bytes) -> None:
        text = data.decode("utf-8", errors="replace")
        self.writer.add_metadata("scenario", {"json": text})
        try:
            cfg = json.loads(text)
        except ValueError:
            cfg = None
        try:
            from platoon_sim.protocol.scenario.spec import from_json
            self.recorder.limits = RunLimits.from_scenario(from_json(data))
        except ValueError:  # not a scenario we can read: record without range checks
            pass
        if self.recorder.limits is not None:  # a scenario we could read: its robots are known
            self.recorder.prepare(self.recorder.keys.of_run(self.recorder.limits.robots))
        if isinstance(cfg, dict):
            self.scenario_name = str(cfg.get("name", "")) or None
            section = cfg.get("recorder")
            interval = section.get("flush_interval") if isinstance(section, dict) else None
            if self.flush_override is None and _finite_number(interval) and interval > 0:
                self.writer.flush_interval = float(interval)

    def finish(self) -> dict:
        """Stop receiving, write what is missing and the summary, close the file and the session."""
        if self._live_sub is not None:
            try:
                self._live_sub.undeclare()
            except Exception:
                pass
            self._live_sub = None
        if self._sub is not None:  # write everything queued, stop the NS/** subscription
            try:
                self._sub.undeclare()  # (Node.close undeclares it again, harmlessly)
            except Exception:
                pass
            self._sub = None
        rec = self.recorder
        report = {}
        try:
            report = rec.finish(self.node.source)
            if rec.rejected:
                keys = ", ".join(f"{k} ({n})" for k, n in sorted(rec.rejected_by_key.items()))
                text = f"recorder rejected {rec.rejected} message(s): {keys}"
                rec.write_event(self.node.source, "warning", "rejected_messages", text)
                self.node.sim_time = rec.sim_time
                self.node.event("warning", "rejected_messages", text)
        finally:
            try:
                self.writer.close()
            finally:
                self.node.close()
        return report


def write_error_text(path: Path, exc: BaseException) -> str:
    """One line for a failed write: a full disk is named as such, with the path."""
    import errno

    if isinstance(exc, OSError) and exc.errno == errno.ENOSPC:
        return f"disk full writing {path}"
    return f"cannot write {path}: {getattr(exc, 'strerror', None) or exc}"


def _expected_from_config(data: bytes) -> list[str]:
    """The processes of the run (to wait for their tokens); none if the config is unusable."""
    from platoon_sim.protocol.scenario.spec import ScenarioError, expected_processes, from_json
    try:
        return expected_processes(from_json(data))
    except ScenarioError:
        return []


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of `platoon record`, the zenoh options among them."""
    add_bus_args(parser)
    parser.add_argument("--out", "-o", required=True, metavar="FILE", help="MCAP file to write")
    parser.add_argument("--no-config", action="store_true",
                        help="do not ask the coordinator for the scenario (record without it)")
    parser.add_argument("--config-timeout", type=float, default=30.0, metavar="S",
                        help="seconds to wait for the scenario on NS/config (default 30); "
                             "on timeout the recorder warns and records without it")
    parser.add_argument("--flush-interval", type=float, default=None, metavar="S",
                        help="wall seconds between chunk flushes (default: the scenario's "
                             "recorder.flush_interval, else 1)")
    parser.add_argument("--no-foxglove", action="store_true", help="do not write the derived /foxglove/* channels")
    parser.add_argument("--topics", action="append", default=None, metavar="PATTERN",
                        help="record only channels matching this glob, on the full key or the part after the "
                             "namespace (repeatable), e.g. 'robot/*/state' or '/foxglove/*'")
    parser.add_argument("--exclude", action="append", default=None, metavar="PATTERN",
                        help="do not record channels matching this glob (repeatable; wins over --topics)")
    parser.add_argument("--compression", choices=sorted(COMPRESSIONS), default="zstd",
                        help="chunk compression (default zstd; lz4 is faster, none is largest)")
    parser.add_argument("--split-duration", type=bounded(float, 0, 1e9, "seconds", above=True), default=None, metavar="S",
                        help="start a new file FILE-0002.mcap, ... every S seconds of simulation time")
    parser.add_argument("--split-size", type=bounded(float, 0, 1e9, "megabytes", above=True), default=None, metavar="MB",
                        help="start a new file once the current one has reached MB megabytes (10^6 bytes)")
    live_view.add_argument(parser)
    parser.add_argument("--quiet", "-q", action="store_true", help="print nothing but errors")


def run(args: argparse.Namespace) -> int:
    """Record until SIGINT/SIGTERM or a `stop` on NS/sim/control; 0 on a clean finish."""
    use_one_zenoh_thread()  # its samples wait in zenoh's queue: no callback of its own blocks
    zenoh_log_to_stdout()
    quiet = getattr(args, "quiet", False)

    def log(*parts, file=None):
        if not quiet or file is sys.stderr:
            print(*parts, file=file or sys.stdout, flush=True)

    out = Path(args.out)
    if out.parent and not out.parent.exists():
        print(f"error: cannot write {out}: directory {out.parent} does not exist", file=sys.stderr)
        return 2
    if args.flush_interval is not None and not args.flush_interval > 0:
        print("error: --flush-interval must be > 0", file=sys.stderr)
        return 2
    stop = StopFlag()
    opts = BusOptions.from_args(args)
    try:
        proc = RecorderProcess(opts, out, flush_interval=args.flush_interval,
                               foxglove=not getattr(args, "no_foxglove", False), log=log,
                               topics=args.topics, exclude=args.exclude, compression=args.compression,
                               split_duration=args.split_duration, split_size=args.split_size,
                               live=args.foxglove)
    except OSError as exc:
        print(f"error: cannot write {out}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # the Foxglove server could not start (address in use, ...)
        if args.foxglove is None:
            raise
        print(f"error: cannot serve Foxglove on {args.foxglove[0]}:{args.foxglove[1]}: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:  # zenoh could not open (bad endpoint, port in use)
        print(f"error: recorder cannot join the bus: {exc}", file=sys.stderr)
        return 1
    rec = proc.recorder
    try:
        watch_coordinator(proc.node, stop, lambda text: log(f"recorder: {text}", file=sys.stderr))
        proc.start()
        split = getattr(proc.writer, "paths", None) is not None  # a SplitWriter (perhaps inside a Tee)
        log(f"recorder: writing {proc.writer.path if split else out}{' and further parts' if split else ''} "
            f"(namespace {opts.namespace}, {args.compression})")
        if proc.view is not None:
            log(f"recorder: live view for Foxglove on {proc.view.url}")
        if not args.no_config:
            try:
                data = proc.node.fetch_config(timeout=args.config_timeout, stop=stop)
                proc.store_config(data)
                log(f"recorder: scenario {proc.scenario_name or '(unnamed)'} stored")
                settle_memory()
                proc.node.ready(_expected_from_config(data), stop=stop)
            except TimeoutError as exc:
                if not stop:
                    log(f"recorder: warning: {exc}; recording without the scenario", file=sys.stderr)
        if proc.node.ready_token is None:
            proc.node.ready([], stop=stop)
        while not stop:
            if rec.done(time.monotonic()):
                break
            stop.wait(0.05)
    finally:
        try:
            report = proc.finish()
        except OSError as exc:  # the end of the file could not be written (a full disk)
            proc.write_error = proc.write_error or write_error_text(out, exc)
            report = {}
    if proc.write_error:  # the one line the coordinator shows as the run's cause
        log(f"recorder: error: {proc.write_error}; the recording is incomplete", file=sys.stderr)
        return 1
    counts = proc.writer.counts
    paths = getattr(proc.writer, "paths", None)
    files = ", ".join(map(str, paths)) if paths is not None else str(out)
    log(f"recorder: {proc.writer.message_count} messages on {len(counts)} channels -> {files}")
    if rec.filtered:
        log(f"recorder: {rec.filtered} message(s) on channels not asked for (--topics/--exclude) left out")
    if rec.rejected:
        log(f"recorder: {rec.rejected} rejected message(s) on {rec.rejected_topic}", file=sys.stderr)
    else:
        log("recorder: 0 rejected messages")
    if report.get("missing_total"):
        log("recorder: missing messages: " + missing_text(report), file=sys.stderr)
    return 0
