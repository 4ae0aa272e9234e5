"""Run a scenario as separate processes over zenoh: world, recorder, one per robot.

The coordinator serves the resolved scenario on NS/config, waits for every process's
liveliness token, starts the clock, shows progress in simulation time, supervises the
children (a robot that dies is reported and the run goes on) and prints the paper's
table at the end: final position of each robot from encoders and from the camera,
spacing errors and slip statistics. Exit status 0 when every component finished,
1 when one failed, 2 for a user mistake, 130 when interrupted.
"""
from __future__ import annotations

import os
import shutil
import sys
import threading
import time
from pathlib import Path

import zenoh

from platoon_sim.protocol import jsonout
from platoon_sim.protocol.runtime.argtypes import add_set_argument, folder, out_file
from platoon_sim.protocol.wire import codec
from platoon_sim.protocol.scenario import spec as scenario_mod
from platoon_sim.protocol.runtime.bus import DEFAULT_ENDPOINT, BusOptions, Node, StopFlag, add_bus_args
from platoon_sim.protocol.scenario.faults import FaultSchedule
from platoon_sim.protocol.wire.limits import RunLimits
from platoon_sim.protocol.wire.messages import WORLD_EVENT_KINDS, CameraPoses, Clock, Control, Event, State, Truth, WorldSummary
from platoon_sim.analysis.summary import RunSummary, results_table, table_title
from platoon_sim.protocol.runtime.bus import ENV_CONFIG_DIGEST, config_digest
from platoon_sim.coordinator.ending import SummaryGate, recording_fault
from platoon_sim.protocol.runtime.argtypes import bounded

MAX_PRINTED_REJECTS = 5
# the end of a run is the world's summary, its last message: the stop goes out after it (the
# last clock comes before the last step's truth and camera frames), docs/contract.md
SUMMARY_GRACE = 2.0  # wall s after the last step's clock to wait for the summary before ending without it
# robots; from this many on the coordinator is the run's zenoh router. 30 robots stay a mesh,
# which keeps the ring peer to peer: the hub is no faster for them (docs/runtime.md)
HUB_FROM = 31
_T0 = time.monotonic()


def _foxglove_address(text: str) -> str:
    """`--foxglove [HOST:]PORT`, checked here and passed on as written to the recorder."""
    from platoon_sim.recorder.formats.live_view import parse_address
    parse_address(text)
    return text


DESCRIPTION = __doc__


def add_arguments(p) -> None:
    p.add_argument("scenario", help="a bundled scenario name (see `platoon scenarios`) or a TOML file")
    add_set_argument(p)
    p.add_argument("--seed", type=int, default=None, help="random seed (surface texture, camera noise)")
    p.add_argument("--mode", choices=["lockstep", "realtime"], default=None,
                   help="lockstep (default, deterministic) or realtime (paced by the wall clock from step 1, "
                        "once every robot has answered step 0; a state not in by the next tick is a deadline miss)")
    p.add_argument("--record", default=None, metavar="FILE", type=out_file,
                   help="MCAP file to record to (default runs/<scenario>.mcap under the current directory)")
    p.add_argument("--no-record", action="store_true", help="run without the recorder")
    p.add_argument("--overwrite", action="store_true", help="replace the --record FILE if it exists (else refused)")
    p.add_argument("--foxglove", type=_foxglove_address, default=None, metavar="[HOST:]PORT",
                   help="serve the run live to Foxglove (WebSocket) on HOST:PORT, from the recorder "
                        "(host default 127.0.0.1); needs the recorder, so not with --no-record or --attach")
    p.add_argument("--attach", action="store_true",
                   help="start no processes: wait for a world, robots and a recorder started elsewhere")
    p.add_argument("--external-robot", dest="external_robots", type=int, action="append", default=[], metavar="N",
                   help="do not start robot N: wait for one started elsewhere, e.g. your own "
                        "(repeatable; docs/own-robot.md)")
    p.add_argument("--log-dir", default=None, type=folder,
                   help="folder for the children's logs (default: runs/logs/<scenario> under the current directory)")
    p.add_argument("--hub", action="store_true",
                   help="the coordinator routes every message and the children are its zenoh clients "
                        f"(one link each instead of a full mesh of peers; the default from {HUB_FROM} robots on, "
                        "and what --secure does; docs/runtime.md)")
    p.add_argument("--robots-per-process", type=bounded(int, 1, 10000, "a robot count"), default=None, metavar="K",
                   help="run the robots K to a process (robot hosts; robots.per_process; default: 1 below "
                        "31 robots, else picked by the run; docs/runtime.md)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the results as JSON instead of a table")
    add_bus_args(p)


class Coordinator:
    """The live side of a run: serves the config, gates the start, follows progress.

    No per-step work: progress comes from `sim/clock` (a few ticks per simulated second,
    polled from a ring of one), the end from `world/summary`. With `live_summary` (no
    local recording to read the table from) it also decodes truth, states and camera
    frames for the final table, in batches from zenoh's queue rather than one wake-up per
    message."""

    def __init__(self, node: Node, sc, console, quiet: bool, live_summary: bool = True):
        self.node = node
        self.sc = sc
        self.console = console
        self.quiet = quiet
        self.config_json = scenario_mod.to_json(sc)
        self.summary = RunSummary.for_scenario(sc)
        self.limits = RunLimits.from_scenario(sc)
        self.lock = threading.Lock()
        self.alive: set[str] = set()
        self.step = 0
        self.t = 0.0
        self.world_summary: WorldSummary | None = None
        self.gate = SummaryGate(sc.sim.steps)  # a summary is the end only when it fits the clock
        self.final_clock_at: float | None = None  # monotonic time the last step's clock came
        self.complete = threading.Event()
        self.changed = threading.Event()
        self.rejects_printed = 0
        self.crashed_services: list[str] = []  # world / recorder processes that died mid-run
        self.started_at = time.monotonic()
        self.run_wall_s = 0.0
        self.stopping = False
        self.startup_s: float | None = None
        self.cpu_at_start: dict[str, float] = {}
        self.cpu_by_role: dict[str, float] = {}
        self.run_cpu_s: float | None = None
        self.ready_token = None
        self.rejected: dict[str, dict[str, int]] = {}  # source -> key -> messages it rejected
        k = node.keys
        self._queryable = node.session.declare_queryable(k.config, self.on_query)
        self._clock_sub = node.session.declare_subscriber(k.clock, zenoh.handlers.RingChannel(1))
        node.subscribe(k.events_all, Event, self.on_event, limits=self.limits)
        node.subscribe(k.summary, WorldSummary, self.on_world_summary, limits=self.limits)
        if live_summary:
            self._types = {k.truth: Truth, k.camera: CameraPoses}
            for key in (k.truth, k.state("*"), k.camera):
                node.subscribe_batched(key, self.on_batch)
        node.watch(k.ready_all, self.on_ready)
        self.pub_control = node.publisher(k.control)

    # ------------------------------------------------------------------ bus handlers
    def on_query(self, query: zenoh.Query) -> None:
        query.reply(self.node.keys.config, self.config_json)

    def on_ready(self, key: str, alive: bool) -> None:
        name = key[len(self.node.keys.ns) + len("/ready/"):]
        with self.lock:
            if alive:
                self.alive.add(name)
            else:
                self.alive.discard(name)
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
        why = self.limits.check(msg)
        if why is not None:
            self.node.reject(str(sample.key_expr), why)
            return
        with self.lock:
            self.step, self.t = msg.step, msg.t
            self.gate.on_clock(msg.step)
        if msg.step >= self.sc.sim.steps and self.final_clock_at is None:
            self.final_clock_at = time.monotonic()
        self.changed.set()

    def summary_overdue(self, now: float) -> bool:
        """The last step's clock came SUMMARY_GRACE ago and the world's summary did not:
        the run is over without it (the world died at its very end: its ready token is gone)."""
        with self.lock:
            world_gone = "world/0" not in self.alive
        if self.final_clock_at is not None and now - self.final_clock_at > SUMMARY_GRACE and world_gone:
            self.complete.set()
        return self.complete.is_set()

    def on_world_summary(self, msg: WorldSummary, key: str) -> None:
        with self.lock:
            self.gate.on_summary(msg, time.monotonic())

    def take_summary(self, now: float) -> None:
        """The pending world summary, once it fits the clock (else it is a rejection)."""
        with self.lock:
            msg, why = self.gate.decide(now)
            if msg is not None:
                self.world_summary = msg
                self.step, self.t = msg.step, msg.t
        if why is not None:
            self.node.reject(self.node.keys.summary, f"WorldSummary: {why}")
        if msg is not None and msg.complete:
            self.complete.set()

    def on_batch(self, batch: list) -> None:
        """Truth, states and camera frames for the live table (no recording to read it from)."""
        keys = self.node.keys
        for key, data, _wall in batch:
            kind = self._types.get(key, State)
            try:
                msg = codec.decode(data, kind)
            except codec.Rejected as exc:
                self.node.reject(key, str(exc))
                continue
            why = self.limits.check(msg)
            if why is not None:
                self.node.reject(key, why)
                continue
            with self.lock:
                if kind is Truth:
                    self.summary.on_truth(msg)
                elif kind is CameraPoses:
                    self.summary.on_camera(msg)
                else:
                    rid = keys.robot_id(key)
                    self.summary.on_pose(rid, msg)  # a State is read as its pose and its status
                    self.summary.on_status(rid, msg)

    def on_event(self, msg: Event, key: str) -> None:
        if msg.kind in WORLD_EVENT_KINDS and key != self.node.keys.event("world"):
            self.node.reject(key, f"`{msg.kind}` is the world's to say, not {self.node.keys.relative(key)}'s")
            return
        if msg.kind == "robot_failed" and self.stopping:
            return  # robots leaving after our stop are not failures
        with self.lock:
            self.summary.on_event(msg.kind, msg.robot)
            if msg.kind == "rejected_totals":  # about the process whose key it came on, whatever it says
                self.rejected[_speaker(self.node.keys, key)] = dict(msg.counts)
                return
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
        for entity in (self._queryable, self._clock_sub, self.ready_token):
            try:
                entity.undeclare()
            except Exception:
                pass


def _speaker(keys, key: str) -> str:
    """Who an event's key says spoke: `world`, `robot/2`, ... (the key, not the `source` field)."""
    role, _, rid = keys.relative(key).removeprefix("events/").partition("/")
    return f"{role}/{rid}" if role == "robot" else role


def _child_connect(opts: BusOptions) -> list[str]:
    """The endpoints a process of this run connects to: the coordinator's own."""
    return [ep.replace("0.0.0.0", "127.0.0.1") for ep in opts.listen] or opts.connect


def _child_bus_args(opts: BusOptions) -> list[str]:
    """Children connect to the coordinator's listen endpoint and listen on loopback themselves.

    Secured, they are clients of the coordinator's router, each with its own credential,
    and listen on nothing (a listening peer would take links without a password)."""
    mode = "client" if opts.secure is not None or opts.mode == "router" else opts.mode
    child = BusOptions(connect=_child_connect(opts), config_file=opts.config_file, mode=mode,
                       scouting=opts.scouting, namespace=opts.namespace, secure=opts.secure)
    args = child.child_args()
    if mode == "peer":
        args += ["--listen", "tcp/127.0.0.1:0"]
    return args


def _secure(opts: BusOptions, sc, attach: bool, hosts: tuple[str, ...] = ()):
    """Apply `--secure [DIR]`: the coordinator becomes the router that checks every password
    and applies the ACL (or, attached to someone else's router, a client with its own
    credential); `hosts`: the `--ids` of the robot hosts it starts. Returns the set, and
    whether it is a fresh one to remove at the end."""
    from platoon_sim.coordinator import security
    from platoon_sim.protocol.errors import UserError

    fresh = not opts.secure
    if fresh and attach:
        raise UserError("--secure without DIR makes credentials for the processes this run starts; with "
                        "--attach give the set the others use: --secure DIR (`platoon secure init DIR`)")
    sset = security.fresh_set(sc.robots.count, opts.namespace, hosts) if fresh else security.load_set(opts.secure)
    opts.secure = str(sset.folder.resolve())
    try:
        sset.check_covers(sc.robots.count, router=bool(opts.listen), hosts=hosts)
        if opts.listen:
            opts.mode = "router"
            opts.extra.update(sset.router_settings(opts.namespace, sc.robots.count, sc.robots.topology))
        elif sset.namespace != opts.namespace:
            raise UserError(f"the security set {sset.folder} protects namespace {sset.namespace}, "
                            f"not {opts.namespace}")
    except Exception:
        if fresh:
            shutil.rmtree(sset.folder, ignore_errors=True)
        raise
    return sset, fresh


def process_age() -> float:
    """Seconds since this process was started (the command's start, for `startup_s`)."""
    import os
    try:
        ticks = int(open("/proc/self/stat").read().rsplit(")", 1)[1].split()[19])
        uptime = float(open("/proc/uptime").read().split()[0])
        return max(0.0, uptime - ticks / os.sysconf("SC_CLK_TCK"))
    except (OSError, ValueError, IndexError):
        return time.monotonic() - _T0


def cpu_by_role(launcher) -> dict[str, float]:
    """CPU seconds used so far by this process and each role of the children (from /proc)."""
    import os
    tck = os.sysconf("SC_CLK_TCK")
    out = {"coordinator": sum(os.times()[:2])}
    for c in (launcher.children if launcher else []):
        try:
            fields = open(f"/proc/{c.proc.pid}/stat").read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        role = "robots" if c.role in ("robot", "robot-host") else c.role
        out[role] = out.get(role, 0.0) + (int(fields[11]) + int(fields[12])) / tck
    return out


def _wait_for_processes(coord: Coordinator, launcher, expected, stop, timeout: float, console) -> None:
    deadline = time.monotonic() + timeout
    with console.status(f"waiting for {len(expected)} processes") as status:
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
            status.update("waiting for " + (", ".join(missing) if len(missing) <= 6
                                            else f"{len(missing)} processes ({', '.join(missing[:4])}, ...)"))
            coord.changed.wait(0.2)
            coord.changed.clear()


def _progress(console, quiet: bool):
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(TextColumn("[bold]simulating"), BarColumn(), TextColumn("{task.fields[simt]}"),
                    TextColumn("step {task.completed:.0f}/{task.total:.0f}"), TimeElapsedColumn(),
                    console=console, disable=quiet or not console.is_terminal, transient=False)


def run(args) -> int:
    from rich.console import Console

    from platoon_sim.coordinator import external as external_mod
    from platoon_sim.protocol.errors import UserError
    from platoon_sim.coordinator.launcher import Launcher
    from platoon_sim.coordinator.scenarios import load_scenario
    from platoon_sim.coordinator import hosts as hosts_mod
    from platoon_sim.coordinator import outputs

    console = Console(stderr=True, width=None if sys.stderr.isatty() else 140)
    overrides = list(args.overrides)
    if args.mode:
        overrides.append(f'sim.mode="{args.mode}"')
    if args.no_record:
        overrides.append("recorder.enabled=false")
    if args.robots_per_process:
        overrides.append(f"robots.per_process={args.robots_per_process}")
    sc = load_scenario(args.scenario, overrides, args.seed)
    per_process, picked = hosts_mod.per_process(sc.robots.count, sc.robots.per_process)
    if args.foxglove and (args.attach or not sc.recorder.enabled):
        raise UserError("--foxglove is served by the recorder: "
                        + ("give it to the `platoon record` you start (--attach starts none)" if args.attach
                           else "run with the recorder (drop --no-record / recorder.enabled=false)"))
    if args.foxglove:
        outputs.check_foxglove(args.foxglove)
    external = external_mod.check(args.external_robots, sc.robots.count, args.attach)
    if not args.attach:  # before anything starts: a run that cannot fit is refused, naming the limit
        from platoon_sim.coordinator import capacity
        why = capacity.refusal(sc.robots.count - len(external), sc.recorder.enabled, capacity.machine_memory())
        if why:
            raise UserError(why)
    opts = BusOptions.from_args(args)
    if sc.recorder.enabled and not args.attach:
        outputs.check_record_path(args.record, args.overwrite)
    if not args.attach and not opts.listen:  # none asked for: 7447, or a free port if it is taken
        listen, note = outputs.default_listen(DEFAULT_ENDPOINT)
        opts.listen = [listen]
        if note:
            console.print(note, highlight=False)
    if not args.attach and (args.hub or sc.robots.count >= HUB_FROM):
        opts.mode = "router"  # a full mesh of N peers is N^2/2 links: from HUB_FROM robots on, one hub
    labels = () if args.attach else hosts_mod.labels(sc.robots.count, per_process, external)
    secure_set, fresh_set = _secure(opts, sc, args.attach, labels) if opts.secure is not None else (None, False)
    record = sc.recorder.enabled
    record_path = Path(args.record or f"runs/{sc.name}.mcap")
    stop = StopFlag()
    try:
        node = Node(opts, "coordinator")
    except zenoh.ZError as exc:
        if fresh_set:
            shutil.rmtree(secure_set.folder, ignore_errors=True)
        raise UserError(f"cannot open the zenoh session on {opts.listen or opts.connect}: {exc} "
                        "(is another run using the port? pick another with --listen)") from None
    from_file = record and not args.attach  # the table can be read from our own recording
    coord = Coordinator(node, sc, console, args.quiet, live_summary=not from_file)
    node.announce()  # children watch this token: when it goes they stop (no orphans)
    launcher = None
    interrupted = False
    try:
        if not args.attach:
            # the children take the scenario only from us: the digest of what our queryable serves
            os.environ[ENV_CONFIG_DIGEST] = config_digest(coord.config_json)
            launcher = Launcher(_child_bus_args(opts), Path(args.log_dir or f"runs/logs/{sc.name}"))
            if record:
                record_path.parent.mkdir(parents=True, exist_ok=True)
                live = ["--foxglove", args.foxglove] if args.foxglove else []
                launcher.start("record", extra=["--out", str(record_path), *live])
            launcher.start("world")
            hosts_mod.start_robots(launcher, sc.robots.count, per_process, external)
        expected = coord.expected()
        console.print(f"[bold]{sc.name}[/]: {sc.robots.count} robot(s), {sc.sim.duration:g} s, "
                      f"{sc.sim.mode}, seed {sc.sim.seed}, limiter "
                      f"{'on' if sc.limiter.enabled else 'off'}; namespace {opts.namespace}, "
                      f"bus {', '.join(opts.listen or opts.connect)}"
                      + (f", secured (credentials in {secure_set.folder})" if secure_set else ""))
        if launcher is not None:  # relative defaults land under the current directory: say where
            console.print(f"{'recording ' + str(record_path.resolve()) + ', ' if record else ''}"
                          f"logs {launcher.log_dir.resolve()}/", highlight=False)
            if per_process > 1:
                console.print(hosts_mod.describe(sc.robots.count, per_process, picked, external), highlight=False)
            if args.foxglove:
                from platoon_sim.recorder.formats.live_view import parse_address
                host, port = parse_address(args.foxglove)
                console.print(f"live view for Foxglove: ws://{host}:{port} (open it in Foxglove, "
                              "docs/recording.md)", highlight=False)
        startup_timeout = external_mod.startup_timeout(external, sc.sim.startup_timeout)
        if external:
            console.print(external_mod.instructions(external, _child_connect(opts), opts.namespace, startup_timeout))
            if secure_set:
                console.print(f"secured: an external robot N joins as a client with its own credential, "
                              f"`platoon robot ... --secure {opts.secure}` (robot-N.json from that folder)")
        try:
            _wait_for_processes(coord, launcher, expected, stop, startup_timeout, console)
        except RuntimeError as exc:
            console.print(f"[red]error[/] {exc}")
            return 1
        if stop:
            interrupted = True
            return 130
        # everything the coordinator needs from here on is made before the start: the first
        # steps are the burst every process competes in (rich's import alone is ~50 ms)
        bar = _progress(console, args.quiet)
        kills = [(w.start, w.robot) for w in FaultSchedule.of(sc).of_kind("kill")]
        children = {c.name: c for c in (launcher.children if launcher else [])}
        hosts_gone: set[str] = set()
        steps = sc.sim.steps
        coord.control("start")
        coord.started_at = time.monotonic()
        coord.startup_s = process_age()
        coord.cpu_at_start = cpu_by_role(launcher)
        coord.ready_token = node.session.liveliness().declare_token(node.keys.ready("coordinator"))
        with bar as progress:
            task = progress.add_task("run", total=steps, simt="")
            while not stop and not coord.complete.wait(0.1):
                coord.poll_clock()
                coord.take_summary(time.monotonic())
                if coord.summary_overdue(time.monotonic()):
                    break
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
                    hosts_mod.say_exited(launcher.exited(), hosts_gone, console)
            coord.take_summary(time.monotonic() + 1.0)  # one that came last: past its settling
            progress.update(task, completed=min(coord.step, steps))
        coord.run_wall_s = time.monotonic() - coord.started_at
        now = cpu_by_role(launcher)
        coord.cpu_by_role = {k: round(v - coord.cpu_at_start.get(k, 0.0), 3) for k, v in now.items()}
        coord.run_cpu_s = sum(coord.cpu_by_role.values())
        interrupted = bool(stop) and not coord.complete.is_set()
    finally:
        coord.control("stop")
        if launcher is not None:
            launcher.stop_all(grace=15.0)
        coord.close()
        node.close()
        if fresh_set:
            shutil.rmtree(secure_set.folder, ignore_errors=True)
    return _finish(args, sc, coord, launcher, record, record_path, interrupted, console)


def _summary_from_file(coord, record_path: Path, console):
    """The results of the run as recorded (same code as `platoon report`)."""
    from platoon_sim.recorder.read.reader import RecordingError
    from platoon_sim.analysis.run_data import load_run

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


def _completeness(record_path: Path) -> dict | None:
    """What the recorder found missing (metadata `completeness`), or None without it."""
    from platoon_sim.recorder.completeness import from_metadata
    from platoon_sim.recorder.read.reader import RecordingError, read_metadata

    try:
        return from_metadata(read_metadata(record_path))
    except RecordingError:
        return None


def _finish(args, sc, coord, launcher, record, record_path, interrupted, console) -> int:
    from platoon_sim.protocol.wire.keys import CONTRACT_VERSION

    summary = coord.summary
    completeness = fault = None
    if record and not args.attach:
        summary = _summary_from_file(coord, record_path, console)
        completeness = _completeness(record_path)
        rec = next((c for c in launcher.children if c.role == "record"), None) if launcher else None
        fault = recording_fault(rec.proc.returncode if rec else None, rec.tail(20) if rec else "", completeness)
    crashed = [c for c in (launcher.children if launcher else [])
               if c.proc.returncode not in (0, None) and not (c.role == "robot" and summary.robots[c.rid].failed)]
    for c in crashed:
        for rid in (c.ids if c.role == "robot-host" else (c.rid,) if c.role == "robot" else ()):
            summary.robots[rid].failed = True
    ws = coord.world_summary
    deadline_misses = ws.deadline_misses if ws is not None else None
    missing = completeness.get("missing", {}) if completeness else {}
    if completeness and completeness.get("rejected_by_key"):
        coord.rejected.setdefault("recorder", completeness["rejected_by_key"])
    if coord.node.rejected_by_key:  # the coordinator's own
        coord.rejected["coordinator"] = dict(coord.node.rejected_by_key)
    if args.json:
        print(jsonout.dumps({"scenario": sc.name, "contract_version": CONTRACT_VERSION,
                          "complete": coord.complete.is_set() and not interrupted and fault is None,
                          "recording_fault": fault,
                          "steps": coord.step, "run_wall_s": coord.run_wall_s, "run_cpu_s": coord.run_cpu_s,
                          "cpu_by_role": coord.cpu_by_role,
                          "startup_s": coord.startup_s, "deadline_misses": deadline_misses,
                          "deadline_misses_by_robot": ws.deadline_misses_by_robot if ws is not None else None,
                          "missing": missing,
                          "missing_truth_steps": completeness.get("missing_truth_steps", []) if completeness else [],
                          "rejected": coord.rejected,
                          "robots": summary.rows(), "events": summary.events,
                          "recording": str(record_path) if record else None}, default=float))
    else:
        from rich.console import Console
        out = Console(width=None if sys.stdout.isatty() else 140)
        out.print(results_table(summary, table_title(summary, sc.name, "on" if sc.limiter.enabled else "off")))
        for source, counts in sorted(coord.rejected.items()):
            out.print(f"rejected by {source}: {sum(counts.values())} ("
                      + ", ".join(f"{k} {n}" for k, n in sorted(counts.items())) + ")")
        if deadline_misses:
            worst = max(range(len(ws.deadline_misses_by_robot)), key=lambda i: ws.deadline_misses_by_robot[i])
            out.print(f"[yellow]real time could not keep up[/]: {deadline_misses} robot-steps missed their "
                      f"deadline ({100.0 * deadline_misses / max(1, ws.step * sc.robots.count):.1f} %; "
                      f"worst robot {worst + 1}: {ws.deadline_misses_by_robot[worst]})")
        if missing:
            from platoon_sim.recorder.completeness import missing_text
            out.print("[yellow]recording is missing messages[/]: " + missing_text(completeness), highlight=False)
        if record:
            out.print("recording: made by the attached recorder" if args.attach else f"recording: {record_path.resolve()}",
                      highlight=False)
    code = _status(coord, summary, [c for c in crashed if fault is None or c.role != "record"], interrupted, console)
    if fault is not None:  # the last line says why the file is not the whole run
        where = "" if str(record_path) in fault else f" ({record_path})"
        console.print(f"[red]recording incomplete[/]: {fault}{where}", highlight=False, soft_wrap=True)
        return code or 1
    return code


def _status(coord, summary, crashed, interrupted, console) -> int:
    """The exit status, with the line that explains a non-zero one."""
    if coord.crashed_services:
        console.print(f"[red]failed components[/]: {', '.join(coord.crashed_services)}")
        return 1
    if interrupted:
        console.print("[yellow]interrupted[/]: the run was stopped before the end")
        return 130
    if summary.any_failed or crashed:
        from platoon_sim.coordinator.hosts import failed_names
        names = failed_names(crashed, {r.id for r in summary.robots.values() if r.failed})
        console.print(f"[red]failed components[/]: {', '.join(names) or 'see the log above'}")
        return 1
    return 0
