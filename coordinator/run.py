"""Run a scenario as separate processes over zenoh: world, recorder, one per robot.

The coordinator serves the resolved scenario on NS/config, waits for every process's
liveliness token, starts the clock, shows progress in simulation time, supervises the
children (a robot that dies is reported and the run goes on) and prints the paper's
table at the end: final position of each robot from encoders and from the camera,
spacing errors and slip statistics. Exit status 0 when every component finished,
1 when one failed, 2 for a user mistake, 130 when interrupted.
"""
from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path

import zenoh

from protocol import codec, scenario as scenario_mod
from protocol.bus import DEFAULT_ENDPOINT, BusOptions, Node, StopFlag
from protocol.messages import CameraPoses, Clock, Control, Event, Pose, Status, Truth
from recorder.summary import RunSummary, results_table

MAX_PRINTED_REJECTS = 5


def add_arguments(p) -> None:
    p.add_argument("--seed", type=int, default=None, help="random seed (surface texture, camera noise)")
    p.add_argument("--mode", choices=["lockstep", "realtime"], default=None,
                   help="lockstep (default, deterministic) or realtime (paced by the wall clock)")
    p.add_argument("--record", default=None, metavar="FILE",
                   help="MCAP file to record to (default runs/<scenario>.mcap)")
    p.add_argument("--no-record", action="store_true", help="run without the recorder")
    p.add_argument("--attach", action="store_true",
                   help="start no processes: wait for a world, robots and a recorder started elsewhere")
    p.add_argument("--log-dir", default=None, help="folder for the children's logs (default: runs/logs/<scenario>)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the results as JSON instead of a table")


class Coordinator:
    """The live side of a run. With `live_summary` it decodes every truth, pose, status
    and camera message for the final table; when a local recording will exist it does
    not (each delivery costs the 2-core machine ~0.1 ms) and the table is read from the
    finished file instead, with the same code as `platoon report`."""

    def __init__(self, node: Node, sc, console, quiet: bool, live_summary: bool = True):
        self.node = node
        self.sc = sc
        self.console = console
        self.quiet = quiet
        self.config_json = scenario_mod.to_json(sc)
        self.summary = RunSummary.for_scenario(sc)
        self.lock = threading.Lock()
        self.alive: set[str] = set()
        self.step = 0
        self.t = 0.0
        self.complete = threading.Event()
        self.changed = threading.Event()
        self.rejects_printed = 0
        self.crashed_services: list[str] = []  # world / recorder processes that died mid-run
        self.started_at = time.monotonic()
        self.run_wall_s = 0.0
        self.stopping = False
        k = node.keys
        self._queryable = node.session.declare_queryable(k.config, self.on_query)
        # the clock ticks every step but the coordinator only needs the newest tick a few
        # times a second: a ring of one, polled, costs no Python wake-up per step
        self._clock_sub = node.session.declare_subscriber(k.clock, zenoh.handlers.RingChannel(1))
        node.subscribe(k.events, Event, self.on_event)
        if live_summary:
            node.subscribe(k.truth, Truth, self.on_truth)
            node.subscribe(f"{k.ns}/robot/*/pose", Pose, self.on_pose)
            node.subscribe(f"{k.ns}/robot/*/status", Status, self.on_status)
            node.subscribe(k.camera, CameraPoses, self.on_camera)
        self._alive_sub = node.session.liveliness().declare_subscriber(k.ready_all, self.on_alive, history=True)
        self.pub_control = node.publisher(k.control)

    # ------------------------------------------------------------------ bus handlers
    def on_query(self, query: zenoh.Query) -> None:
        query.reply(self.node.keys.config, self.config_json)

    def on_alive(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr)[len(self.node.keys.ns) + len("/ready/"):]
        with self.lock:
            if sample.kind == zenoh.SampleKind.DELETE:
                self.alive.discard(name)
            else:
                self.alive.add(name)
        self.changed.set()

    def poll_clock(self) -> None:
        sample = self._clock_sub.try_recv()
        if sample is None:
            return
        try:
            msg = codec.decode(sample.payload.to_bytes(), Clock)
        except codec.Rejected as exc:
            self.node.reject(str(sample.key_expr), str(exc))
            return
        self.on_clock(msg, str(sample.key_expr))

    def on_clock(self, msg: Clock, key: str) -> None:
        with self.lock:
            self.step, self.t = msg.step, msg.t
        if msg.step >= self.sc.sim.steps:
            self.complete.set()
        self.changed.set()

    def on_truth(self, msg: Truth, key: str) -> None:
        with self.lock:
            self.summary.on_truth(msg)

    def on_pose(self, msg: Pose, key: str) -> None:
        with self.lock:
            self.summary.on_pose(self.node.keys.robot_id(key), msg)

    def on_status(self, msg: Status, key: str) -> None:
        with self.lock:
            self.summary.on_status(self.node.keys.robot_id(key), msg)

    def on_camera(self, msg: CameraPoses, key: str) -> None:
        with self.lock:
            self.summary.on_camera(msg)

    def on_event(self, msg: Event, key: str) -> None:
        if msg.kind == "robot_failed" and self.stopping:
            return  # robots leaving after our stop are not failures
        with self.lock:
            self.summary.on_event(msg.kind, msg.robot)
        if msg.kind == "rejected_message":
            self.rejects_printed += 1
            if self.rejects_printed > MAX_PRINTED_REJECTS:
                return
        if msg.kind == "run_aborted":
            self.complete.set()
        if msg.level in ("warning", "error"):
            where = f" step {msg.step}" if msg.step >= 0 else ""
            self.console.print(f"[{'red' if msg.level == 'error' else 'yellow'}]{msg.level}[/] "
                               f"t={msg.t:.2f}s{where} [{msg.source}] {msg.message}")

    # ------------------------------------------------------------------ phases
    def expected(self) -> list[str]:
        return scenario_mod.expected_processes(self.sc)

    def missing(self, expected: list[str]) -> list[str]:
        with self.lock:
            return [n for n in expected if n not in self.alive]

    def control(self, command: str) -> None:
        if command == "stop":
            self.stopping = True
        self.pub_control.put(codec.encode(Control(command=command, t=self.t)))

    def close(self) -> None:
        for entity in (self._queryable, self._alive_sub, self._clock_sub):
            try:
                entity.undeclare()
            except Exception:
                pass


def _child_bus_args(opts: BusOptions) -> list[str]:
    """Children connect to the coordinator's listen endpoint and listen on loopback themselves."""
    connect = [ep.replace("0.0.0.0", "127.0.0.1") for ep in opts.listen] or opts.connect
    child = BusOptions(connect=connect, config_file=opts.config_file, mode=opts.mode,
                       scouting=opts.scouting, namespace=opts.namespace)
    args = child.child_args()
    if opts.mode == "peer":
        args += ["--listen", "tcp/127.0.0.1:0"]
    return args


def _wait_for_processes(coord: Coordinator, launcher, expected, stop, timeout: float, console) -> None:
    deadline = time.monotonic() + timeout
    with console.status("waiting for " + ", ".join(expected)) as status:
        while not stop:
            missing = coord.missing(expected)
            if not missing:
                return
            if launcher is not None:
                dead = launcher.exited()
                if dead:
                    c = dead[0]
                    raise RuntimeError(f"{c.name} exited with status {c.proc.returncode} before the run "
                                       f"started; its log ({c.log_path}) ends:\n{c.tail()}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"not every process came up within {timeout:.0f} s; still missing: "
                                   f"{', '.join(missing)}")
            status.update("waiting for " + ", ".join(missing))
            coord.changed.wait(0.2)
            coord.changed.clear()


def _progress(console, quiet: bool):
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(TextColumn("[bold]simulating"), BarColumn(), TextColumn("{task.fields[simt]}"),
                    TextColumn("step {task.completed:.0f}/{task.total:.0f}"), TimeElapsedColumn(),
                    console=console, disable=quiet or not console.is_terminal, transient=False)


def run(args) -> int:
    from rich.console import Console

    from coordinator.cli import UserError
    from coordinator.launcher import Launcher
    from coordinator.scenarios import load_scenario

    console = Console(stderr=True, width=None if sys.stderr.isatty() else 140)
    overrides = list(args.overrides)
    if args.mode:
        overrides.append(f'sim.mode="{args.mode}"')
    if args.no_record:
        overrides.append("recorder.enabled=false")
    sc = load_scenario(args.scenario, overrides, args.seed)
    opts = BusOptions.from_args(args)
    if not args.attach and not opts.listen:
        opts.listen = [DEFAULT_ENDPOINT]
    record = sc.recorder.enabled
    record_path = Path(args.record or f"runs/{sc.name}.mcap")
    stop = StopFlag()
    try:
        node = Node(opts, "coordinator")
    except zenoh.ZError as exc:
        raise UserError(f"cannot open the zenoh session on {opts.listen or opts.connect}: {exc} "
                        "(is another run using the port? pick another with --listen)") from None
    from_file = record and not args.attach  # the table can be read from our own recording
    coord = Coordinator(node, sc, console, args.quiet, live_summary=not from_file)
    launcher = None
    interrupted = False
    try:
        if not args.attach:
            launcher = Launcher(_child_bus_args(opts), Path(args.log_dir or f"runs/logs/{sc.name}"))
            if record:
                record_path.parent.mkdir(parents=True, exist_ok=True)
                launcher.start("record", extra=["--out", str(record_path)])
            launcher.start("world")
            for rid in range(1, sc.robots.count + 1):
                launcher.start("robot", rid)
        expected = coord.expected()
        console.print(f"[bold]{sc.name}[/]: {sc.robots.count} robot(s), {sc.sim.duration:g} s, "
                      f"{sc.sim.mode}, seed {sc.sim.seed}, limiter "
                      f"{'on' if sc.limiter.enabled else 'off'}; namespace {opts.namespace}, "
                      f"bus {', '.join(opts.listen or opts.connect)}")
        try:
            _wait_for_processes(coord, launcher, expected, stop, sc.sim.startup_timeout, console)
        except RuntimeError as exc:
            console.print(f"[red]error[/] {exc}")
            return 1
        if stop:
            interrupted = True
            return 130
        node.announce()
        coord.control("start")
        coord.started_at = time.monotonic()
        kills = sorted((f.t, f.robot) for f in sc.faults if f.kind == "kill")
        children = {c.name: c for c in (launcher.children if launcher else [])}
        steps = sc.sim.steps
        with _progress(console, args.quiet) as progress:
            task = progress.add_task("run", total=steps, simt="")
            while not stop and not coord.complete.wait(0.1):
                coord.poll_clock()
                with coord.lock:
                    step, t = coord.step, coord.t
                progress.update(task, completed=step, simt=f"t={t:6.2f}/{sc.sim.duration:g} s")
                while kills and kills[0][0] <= t and launcher:
                    _, rid = kills.pop(0)
                    c = children.get(f"robot {rid}")
                    if c and c.proc.poll() is None:
                        c.proc.kill()
                        node.event("warning", "fault_injected", f"fault: killed robot {rid} at t={t:.2f} s",
                                   robot=rid, step=step)
                if launcher:
                    for c in launcher.exited():
                        if c.role in ("world", "record") and c.name not in coord.crashed_services:
                            coord.crashed_services.append(c.name)
                            console.print(f"[red]error[/] the {c.name} process exited "
                                          f"(status {c.proc.returncode}); its log ends:\n{c.tail()}")
                            stop.set()
            progress.update(task, completed=min(coord.step, steps))
        coord.run_wall_s = time.monotonic() - coord.started_at
        interrupted = bool(stop) and not coord.complete.is_set()
    finally:
        coord.control("stop")
        if launcher is not None:
            launcher.stop_all(grace=15.0)
        coord.close()
        node.close()
    return _finish(args, sc, coord, launcher, record, record_path, interrupted, console)


def _summary_from_file(coord, record_path: Path, console):
    """The results of the run as recorded (same code as `platoon report`)."""
    from recorder.reader import RecordingError
    from recorder.report import load_run

    try:
        summary = load_run(record_path).summary
    except RecordingError as exc:
        console.print(f"[red]error[/] cannot read the recording for the table: {exc}")
        return coord.summary
    for kind, n in coord.summary.events.items():  # events seen live, e.g. after the recorder died
        summary.events[kind] = max(summary.events.get(kind, 0), n)
    for rid, res in coord.summary.robots.items():
        summary.robots[rid].failed |= res.failed
    return summary


def _finish(args, sc, coord, launcher, record, record_path, interrupted, console) -> int:
    summary = coord.summary
    if record and not args.attach:
        summary = _summary_from_file(coord, record_path, console)
    crashed = [c for c in (launcher.children if launcher else [])
               if c.proc.returncode not in (0, None) and not (c.role == "robot" and summary.robots[c.rid].failed)]
    for c in crashed:
        if c.role == "robot":
            summary.robots[c.rid].failed = True
    if args.json:
        print(json.dumps({"scenario": sc.name, "complete": coord.complete.is_set() and not interrupted,
                          "steps": coord.step, "run_wall_s": coord.run_wall_s,
                          "robots": summary.rows(), "events": summary.events,
                          "recording": str(record_path) if record else None}, default=float))
    else:
        from rich.console import Console
        out = Console(width=None if sys.stdout.isatty() else 140)
        out.print(results_table(summary, f"{sc.name}: final positions at t = {summary.last_t:.2f} s "
                                         f"(limiter {'on' if sc.limiter.enabled else 'off'})"))
        rejected = summary.events.get("rejected_message", 0)
        if rejected:
            out.print(f"rejected messages: {rejected} (see NS/events in the recording)")
        if record:
            out.print("recording: made by the attached recorder" if args.attach else f"recording: {record_path}")
    if interrupted:
        console.print("[yellow]interrupted[/]: the run was stopped before the end")
        return 130
    if summary.any_failed or coord.crashed_services or crashed:
        names = sorted({f"robot {r.id}" for r in summary.robots.values() if r.failed} |
                       set(coord.crashed_services))
        console.print(f"[red]failed components[/]: {', '.join(names) or 'see the log above'}")
        return 1
    return 0
