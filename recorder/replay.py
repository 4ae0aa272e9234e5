"""`platoon replay FILE`: republish a recording on zenoh with its original timing.

Messages go out in file order (the order the recorder received them), each under its
original key expression (or with the namespace swapped, `--namespace`), paced by their
log_time (simulation time) divided by `--rate`. The recorder's own channels (`/foxglove/*`,
`NS/_rejected`, `NS/_liveliness`) are skipped unless `--include-internal`.
"""
from __future__ import annotations

import argparse
import fnmatch
import os
import sys
import time

import zenoh
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from coordinator.args import bounded
from protocol.bus import ENV_NAMESPACE, BusOptions, Node, StopFlag
from recorder import integrity
from recorder.reader import RecordingError, is_internal, iter_messages, summary


def parse_rate(text: str) -> float:
    """`--rate`: a speed factor; 0 or `max` = as fast as possible."""
    if str(text).strip().lower() in ("max", "inf", "0"):
        return 0.0
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"rate must be a number or 'max', got {text!r}") from None
    if not value >= 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"rate must be >= 0 (0 or 'max' = as fast as possible), got {text!r}")
    return value


_sim_time = bounded(float, 0, 1e9, "a simulation time [s]")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags of `platoon replay`. `--namespace` is the zenoh option of protocol.bus.add_bus_args.

    Without --namespace (or PLATOON_NAMESPACE) the recording's own namespace is used.
    """
    parser.add_argument("file", metavar="FILE", help="MCAP recording")
    parser.add_argument("--rate", type=parse_rate, default=1.0, metavar="R",
                        help="speed factor of simulation time (default 1; 0 or 'max' = as fast as possible)")
    parser.add_argument("--topics", action="append", default=None, metavar="GLOB",
                        help="only channels matching this fnmatch glob, on the full key expression or on the "
                             "part after the namespace (repeatable), e.g. 'robot/*/pose'")
    parser.add_argument("--start", type=_sim_time, default=None, metavar="S",
                        help="start at this simulation time [s]")
    parser.add_argument("--end", type=_sim_time, default=None, metavar="S", help="stop after this simulation time [s]")
    parser.add_argument("--loop", action="store_true", help="start over at the end, until interrupted")
    parser.add_argument("--include-internal", action="store_true",
                        help="also replay /foxglove/* (as foxglove/*), NS/_rejected and NS/_liveliness")
    parser.add_argument("--wait", type=bounded(float, 0, 3600, "seconds"), default=1.0, metavar="S",
                        help="seconds to wait for a subscriber to appear before starting (default 1)")
    parser.add_argument("--quiet", "-q", action="store_true", help="no progress bar, no summary line")
    ns = parser._option_string_actions.get("--namespace")  # from add_bus_args
    if ns is not None:
        ns.default = os.environ.get(ENV_NAMESPACE) or None
        ns.help = ("publish under this namespace instead of the recording's own "
                   f"(env {ENV_NAMESPACE}; default: the recording's namespace)")


def _requested_namespace(args: argparse.Namespace) -> str | None:
    """The namespace asked for with --namespace / PLATOON_NAMESPACE, None when not asked
    (add_arguments, called after add_bus_args, makes the option's default None)."""
    return getattr(args, "namespace", None) or None


def _matcher(globs: list[str] | None, namespace: str | None):
    def match(topic: str) -> bool:
        if not globs:
            return True
        rel = topic[len(namespace) + 1:] if namespace and topic.startswith(namespace + "/") else None
        return any(fnmatch.fnmatchcase(topic, g) or (rel is not None and fnmatch.fnmatchcase(rel, g))
                   for g in globs)
    return match


def _key_for(topic: str, source_ns: str | None, target_ns: str | None) -> str:
    if topic.startswith("/"):
        return topic.lstrip("/")
    if target_ns and source_ns and target_ns != source_ns and topic.startswith(source_ns + "/"):
        return target_ns.strip("/") + topic[len(source_ns):]
    return topic


def _valid_key(key: str) -> bool:
    try:
        zenoh.KeyExpr(key)
        return True
    except Exception:
        return False


def run(args: argparse.Namespace) -> int:
    quiet = getattr(args, "quiet", False)
    err = Console(stderr=True)
    try:
        s = summary(args.file)
    except RecordingError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    integ = integrity.check(args.file, steps=False)
    if integ.damaged:  # the reader stops at the first damage: say so rather than replay less quietly
        print(f"warning: {integ.summary_line()}; replaying what reads before it", file=sys.stderr)
    if args.start is not None and args.end is not None and args.end < args.start:
        print(f"error: --end ({args.end}) is before --start ({args.start})", file=sys.stderr)
        return 2
    source_ns = s.namespace
    target_ns = _requested_namespace(args) or source_ns
    match = _matcher(args.topics, source_ns)
    selected = [c.topic for c in s.channels
                if match(c.topic) and (args.include_internal or not is_internal(c.topic))]
    if not selected:
        known = ", ".join(c.topic for c in s.channels) or "none"
        want = " ".join(args.topics) if args.topics else "(all)"
        print(f"error: {args.file}: no channel matches {want} (channels: {known})", file=sys.stderr)
        return 2
    keys = {}
    for topic in selected:
        key = _key_for(topic, source_ns, target_ns)
        if _valid_key(key):
            keys[topic] = key
        else:
            print(f"warning: skipping {topic}: `{key}` is not a valid zenoh key expression", file=sys.stderr)
    if not keys:
        print("error: nothing to replay", file=sys.stderr)
        return 2
    start_ns = None if args.start is None else int(round(args.start * 1e9))
    end_ns = None if args.end is None else int(round(args.end * 1e9))
    first = start_ns if start_ns is not None else (s.start_ns or 0)
    last = end_ns if end_ns is not None else (s.end_ns or 0)
    span = max(0.0, (last - first) / 1e9)

    stop = StopFlag()
    opts = BusOptions.from_args(args)
    opts.namespace = target_ns or opts.namespace or "platoon"
    try:
        node = Node(opts, "replay")
    except Exception as exc:
        print(f"error: cannot join the bus: {exc}", file=sys.stderr)
        return 1
    pubs: dict[str, zenoh.Publisher] = {}
    sent = 0
    t_wall = time.monotonic()
    try:
        for topic, key in keys.items():
            pubs[topic] = node.session.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)
        deadline = time.monotonic() + max(0.0, args.wait)
        while time.monotonic() < deadline and not stop:
            if any(p.matching_status for p in pubs.values()):
                break
            stop.wait(0.02)
        progress = Progress(TextColumn("[bold]replay[/]"), BarColumn(),
                            TextColumn("{task.completed:.2f}/{task.total:.2f} s sim"),
                            TextColumn("{task.fields[sent]} msgs"), TimeElapsedColumn(),
                            console=err, disable=quiet or not err.is_terminal, transient=False)
        with progress:
            task = progress.add_task("replay", total=span or 1.0, sent=0)
            while not stop:
                wall0 = time.monotonic()
                t0 = None
                for topic, log_ns, _pub_ns, data in iter_messages(args.file, list(keys)):
                    if stop:
                        break
                    if start_ns is not None and log_ns < start_ns:
                        continue
                    if end_ns is not None and log_ns > end_ns:
                        continue
                    if t0 is None:
                        t0 = start_ns if start_ns is not None else min(first, log_ns)
                    if args.rate > 0:
                        delay = wall0 + (log_ns - t0) / 1e9 / args.rate - time.monotonic()
                        if delay > 0 and stop.wait(delay):
                            break
                    pubs[topic].put(data)
                    sent += 1
                    if sent % 64 == 0:
                        progress.update(task, completed=min(span, max(0.0, (log_ns - first) / 1e9)), sent=sent)
                progress.update(task, completed=span or 1.0, sent=sent)
                if not args.loop:
                    break
                if sent == 0:  # nothing in range: looping would spin
                    break
    finally:
        for p in pubs.values():
            try:
                p.undeclare()
            except Exception:
                pass
        node.close()
    if sent == 0 and not stop:
        print(f"error: {args.file}: no message of the selected channels between "
              f"{first / 1e9:.3f} s and {last / 1e9:.3f} s", file=sys.stderr)
        return 2
    if not quiet:
        err.print(f"replayed {sent} messages on {len(keys)} channels in {time.monotonic() - t_wall:.1f} s"
                  f"{' (interrupted)' if stop else ''}"
                  + (f", namespace {escape(source_ns or '?')} -> {escape(target_ns)}"
                     if target_ns and target_ns != source_ns else ""))
    return 0
