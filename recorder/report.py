"""`platoon report FILE` and `platoon compare A B`: the paper's table and plots from recordings.

`load_run` reads a recording once and gives a `RunData`: the scenario stored as metadata,
a `RunSummary` fed with every truth/pose/status/camera/event message in file order (the
same accumulator `platoon run` prints from, so the tables agree), and per-robot time
series as numpy arrays for the plots (`recorder.plots`).

Only `protocol` and the recorder's own modules are imported here (world, robot_agent and recorder never import each other; docs/runtime.md).
"""
from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from protocol import codec
from protocol.keys import Keys
from protocol.messages import WORLD_EVENT_KINDS, CameraPoses, Event, FrictionObservation, Pose, State, Status, Truth
from protocol.scenario import Scenario, ScenarioError, from_json
from recorder.completeness import contract_version
from recorder import integrity, reader
from recorder.reader import RecordingError
from recorder.summary import RunSummary, results_table, table_title

# ---------------------------------------------------------------------------- data

def _empty(*shape: int, dtype=float) -> np.ndarray:
    return np.zeros((0, *shape), dtype=dtype)


@dataclass
class RobotSeries:
    """Time series of one robot. Arrays of the same prefix share their time base.

    Wheel arrays are (n, 2) with column 0 = right, 1 = left.
    """

    id: int
    # truth, one row per world step (NS/world/truth)
    t: np.ndarray = field(default_factory=_empty)
    x: np.ndarray = field(default_factory=_empty)
    y: np.ndarray = field(default_factory=_empty)
    phi: np.ndarray = field(default_factory=_empty)
    v: np.ndarray = field(default_factory=_empty)
    tau: np.ndarray = field(default_factory=lambda: _empty(2))  # torque the motor applied [N m]
    slip_speed: np.ndarray = field(default_factory=lambda: _empty(2))  # [m/s]
    slipping: np.ndarray = field(default_factory=lambda: _empty(2, dtype=bool))
    mu_true: np.ndarray = field(default_factory=lambda: _empty(2))  # friction under each wheel
    wheel_angle: np.ndarray = field(default_factory=lambda: _empty(2))  # true wheel angle [rad]
    wheel_rate: np.ndarray = field(default_factory=lambda: _empty(2))  # true wheel spin rate [rad/s]
    active: np.ndarray = field(default_factory=lambda: _empty(dtype=bool))
    # encoder odometry (NS/robot/{id}/pose)
    enc_t: np.ndarray = field(default_factory=_empty)
    enc_x: np.ndarray = field(default_factory=_empty)
    enc_y: np.ndarray = field(default_factory=_empty)
    enc_phi: np.ndarray = field(default_factory=_empty)
    enc_v: np.ndarray = field(default_factory=_empty)  # the robot's own speed estimate [m/s]
    enc_omega: np.ndarray = field(default_factory=_empty)  # [rad/s]
    # overhead camera (NS/camera/poses), at capture times
    cam_t: np.ndarray = field(default_factory=_empty)
    cam_x: np.ndarray = field(default_factory=_empty)
    cam_y: np.ndarray = field(default_factory=_empty)
    cam_phi: np.ndarray = field(default_factory=_empty)
    # robot status (NS/robot/{id}/status)
    status_t: np.ndarray = field(default_factory=_empty)
    tau_limit: np.ndarray = field(default_factory=_empty)
    tau_raw: np.ndarray = field(default_factory=lambda: _empty(2))  # controller's torque before the limiter
    saturated: np.ndarray = field(default_factory=lambda: _empty(2, dtype=bool))
    mu_estimate: np.ndarray = field(default_factory=_empty)
    # spacing error to the predecessor (followers only): gap along the predecessor's
    # heading minus robots.spacing, signed, at every truth step where both are present
    spacing_t: np.ndarray = field(default_factory=_empty)
    spacing_error: np.ndarray = field(default_factory=_empty)

    def encoder_vs_camera(self) -> tuple[np.ndarray, np.ndarray]:
        """(camera times, |encoder - camera| [m]) with the encoder interpolated to each frame."""
        if len(self.enc_t) < 1 or len(self.cam_t) < 1:
            return _empty(), _empty()
        keep = (self.cam_t >= self.enc_t[0]) & (self.cam_t <= self.enc_t[-1])
        tc = self.cam_t[keep]
        ex = np.interp(tc, self.enc_t, self.enc_x)
        ey = np.interp(tc, self.enc_t, self.enc_y)
        return tc, np.hypot(ex - self.cam_x[keep], ey - self.cam_y[keep])


@dataclass
class RunData:
    path: Path
    scenario: Scenario
    scenario_stored: bool  # False: no (readable) scenario metadata, defaults assumed
    namespace: str
    summary: RunSummary
    robots: dict[int, RobotSeries]
    events: list[Event] = field(default_factory=list)
    truncated: bool = False
    rejected: int = 0  # messages on the topics read that did not decode (skipped)
    notes: list[str] = field(default_factory=list)
    friction: list[FrictionObservation] = field(default_factory=list)  # estimator.shared_map, in file order

    @property
    def name(self) -> str:
        return self.scenario.name if self.scenario_stored else self.path.stem

    @property
    def limiter_label(self) -> str:
        if not self.scenario_stored:
            return "limiter unknown"
        lim = self.scenario.limiter
        if not lim.enabled:
            return "limiter off"
        extra = [f"safety {lim.safety:g}"] if lim.safety != 1.0 else []
        if lim.adaptive:
            extra.append("adaptive")
        if lim.mode != "per_wheel":
            extra.append(lim.mode)
        return "limiter on" + (f" ({', '.join(extra)})" if extra else "")

    @property
    def controller_label(self) -> str:
        if not self.scenario_stored:
            return "controller unknown"
        mode = self.scenario.control.mode
        if mode == "cacc":
            return f"cacc, h {self.scenario.control.cacc.headway:g} s"
        return mode

    @property
    def title(self) -> str:
        """The title `platoon run` gives its table."""
        on = "?" if not self.scenario_stored else ("on" if self.scenario.limiter.enabled else "off")
        return table_title(self.summary, self.name, on)

    # ---------------------------------------------------------------- headline numbers
    def worst_encoder_vs_camera(self) -> tuple[float, int, float]:
        """(largest |encoder - camera| during the run [m], robot, time [s]); nan when unknown."""
        best = (math.nan, 0, math.nan)
        for rid, s in self.robots.items():
            tc, err = s.encoder_vs_camera()
            if len(err) and not (err.max() <= best[0]):
                i = int(np.argmax(err))
                best = (float(err[i]), rid, float(tc[i]))
        return best

    def headline(self) -> list[str]:
        res = self.summary.robots
        lines = []
        finals = [(r.encoder_vs_camera, rid) for rid, r in res.items() if not math.isnan(r.encoder_vs_camera)]
        if finals:
            gap, rid = max(finals)
            line = f"encoder vs camera: max {gap:.3f} m at the end (robot {rid})"
            worst, wid, wt = self.worst_encoder_vs_camera()
            if not math.isnan(worst):
                line += f"; worst during the run {worst:.3f} m (robot {wid}, t = {wt:.2f} s)"
            lines.append(line)
        else:
            lines.append("encoder vs camera: no encoder or no camera poses in the recording")
        total = sum(r.slip_time for r in res.values())
        line = f"slipping: {total:.2f} s in total"
        if total > 0:
            most = max(res.values(), key=lambda r: r.slip_time)
            fast = max(res.values(), key=lambda r: r.max_slip_speed)
            line += (f" (most: robot {most.id}, {most.slip_time:.2f} s); "
                     f"max slip speed {fast.max_slip_speed:.3f} m/s (robot {fast.id})")
        lines.append(line)
        followers = [r for r in res.values() if r.spacing_n]
        if followers:
            w = max(followers, key=lambda r: r.spacing_rms)
            lines.append(f"spacing error RMS: max {w.spacing_rms:.4f} m (robot {w.id}); max |error| "
                         f"{max(r.spacing_max for r in followers):.4f} m, from t = "
                         f"{self.summary.coordination_start:g} s, desired spacing {self.summary.spacing:g} m")
        return lines


# ---------------------------------------------------------------------------- loading

def _namespace(s: reader.RecordingSummary) -> str:
    heads = [ch.topic[: -len("/world/truth")] for ch in s.channels
             if ch.topic.endswith("/world/truth") and not ch.topic.startswith("/")]
    meta = s.metadata.get("recording", {}).get("namespace")
    if meta and meta in heads:
        return meta
    if not heads:
        raise RecordingError(f"{s.path}: no `NS/world/truth` channel: not a recording of a platoon run "
                             f"(was the world running while it recorded?)")
    return sorted(heads)[0]


def _scenario(s: reader.RecordingSummary, notes: list[str]) -> tuple[Scenario, bool]:
    raw = s.metadata.get("scenario", {}).get("json")
    if raw is None:
        notes.append("no scenario stored in the recording: robot count and step from the messages, "
                     "spacing and coordination start are the defaults")
        return Scenario(), False
    try:
        return from_json(raw.encode("utf-8")), True
    except ScenarioError as exc:
        notes.append(f"the stored scenario does not read ({exc}); defaults assumed")
        return Scenario(), False


def _check_integrity(p: Path) -> integrity.Integrity:
    """The file's integrity; RecordingError for corrupt chunks, which a report would
    otherwise leave out without a word."""
    integ = integrity.check(p)
    if integ.corrupt or integ.problems:
        raise RecordingError(f"{p} is damaged: {integ.summary_line()}; `platoon info {p} --recover OUT` "
                             "writes a copy without the damage, whose report names the steps missing")
    return integ


def _integrity_notes(integ: integrity.Integrity, sc: Scenario | None, notes: list[str]) -> None:
    """Notes on a cut end and on steps missing per channel."""
    if integ.cut:
        upto = "-" if integ.end_ns is None else f"{integ.end_ns / 1e9:.2f} s"
        of = f" of the scenario's {sc.sim.duration:g} s" if sc is not None else ""
        notes.append(f"recording cut short ({integ.cut_reason}; the recorder was killed?): "
                     f"the report covers t = 0 .. {upto}{of} only")
    if integ.gaps:
        shown = "; ".join(g.line() for g in integ.gaps[:3])
        more = f"; and {len(integ.gaps) - 3} more channel(s) (`platoon info`)" if len(integ.gaps) > 3 else ""
        notes.append(f"steps missing on {len(integ.gaps)} channel(s): {shown}{more}")


def load_run(path: str | Path) -> RunData:
    """Read a recording once into a RunData; RecordingError for a file that is not a run."""
    p = Path(path)
    s = reader.summary(p)  # raises RecordingError for missing / non-MCAP files
    integ = _check_integrity(p)
    notes: list[str] = []
    try:
        ns = _namespace(s)
    except RecordingError as exc:
        if integ.salvaged:
            raise RecordingError(f"{exc}; the file is cut and {integ.salvaged} message(s) of its last chunk "
                                 f"read only after `platoon info {p} --recover OUT`") from None
        raise
    sc, stored = _scenario(s, notes)
    _integrity_notes(integ, sc if stored else None, notes)
    keys = Keys(ns)
    truth_topic, camera_topic, events_topic = keys.truth, keys.camera, keys.events
    pose_glob, status_glob, state_glob = keys.pose("*"), keys.status("*"), keys.state("*")  # v1, v1, v2
    friction_glob = keys.friction("*")  # v2, estimator.shared_map

    # one pass over the file: decode into memory, in file order
    decoded: list[tuple[str, int, object]] = []
    rejected = 0
    events_glob = f"{keys.events}/*/*"  # v2: one events key per process
    # the world speaks on events/world/0 (v2); v1's shared key is the world's only in a v1 file
    world_keys = (keys.event("world"),) + ((keys.events,) if contract_version(s.metadata) < 2 else ())
    for topic, _log, _pub, payload in reader.iter_messages(p, [truth_topic, camera_topic, events_topic, events_glob,
                                                                pose_glob, status_glob, state_glob,
                                                                friction_glob]):
        try:
            if topic == truth_topic:
                decoded.append(("truth", 0, codec.decode(payload, Truth)))
            elif topic == camera_topic:
                decoded.append(("camera", 0, codec.decode(payload, CameraPoses)))
            elif keys.is_events(topic):
                ev = codec.decode(payload, Event)
                if ev.kind in WORLD_EVENT_KINDS and topic not in world_keys:
                    rejected += 1  # a failure or an abort claimed by someone else than the world
                    continue
                decoded.append(("event", 0, ev))
            else:
                rid = Keys.robot_id(topic)
                if rid is None:
                    continue
                if topic.endswith("/state"):  # contract v2: pose and status in one message
                    state = codec.decode(payload, State)
                    decoded.append(("pose", rid, state.pose()))
                    decoded.append(("status", rid, state.status()))
                elif topic.endswith("/pose"):
                    decoded.append(("pose", rid, codec.decode(payload, Pose)))
                elif topic.endswith("/status"):
                    decoded.append(("status", rid, codec.decode(payload, Status)))
                elif topic.endswith("/friction"):
                    decoded.append(("friction", rid, codec.decode(payload, FrictionObservation)))
        except codec.Rejected:
            rejected += 1
    truths = [m for kind, _, m in decoded if kind == "truth"]
    if not truths:
        raise RecordingError(f"{p}: no truth messages on `{truth_topic}`: nothing to report")
    if rejected:
        notes.append(f"{rejected} message(s) did not decode and were skipped")

    if stored:
        summary = RunSummary.for_scenario(sc)
    else:
        n = max((r.id for m in truths for r in m.robots), default=1)
        ts = np.array([m.t for m in truths])
        dt = float(np.median(np.diff(ts))) if len(ts) > 1 else sc.sim.control_period
        summary = RunSummary(n, dt if dt > 0 else sc.sim.control_period, sc.robots.spacing,
                             sc.robots.coordination_start)

    ids = list(summary.robots)
    L: dict[int, dict[str, list]] = {rid: {k: [] for k in ("truth", "enc", "cam", "status", "spacing")}
                                     for rid in ids}
    events: list[Event] = []
    friction: list[FrictionObservation] = []
    for kind, rid, msg in decoded:
        if kind == "truth":
            summary.on_truth(msg)
            by_id = {}
            for r in msg.robots:
                lst = L.get(r.id)
                if lst is None:
                    continue
                by_id[r.id] = r
                w = {wh.side: wh for wh in r.wheels}
                wr, wl = w.get("right"), w.get("left")
                row = [msg.t, r.x, r.y, r.phi, r.v, float(r.active)]
                for wh in (wr, wl):
                    row += ([wh.torque, wh.slip_speed, float(wh.slipping), wh.mu, wh.angle, wh.rate]
                            if wh is not None else [math.nan, math.nan, 0.0, math.nan, math.nan, math.nan])
                lst["truth"].append(row)
            for r_id, r in by_id.items():
                pred = by_id.get(r_id - 1)
                if pred is not None:
                    gap = (pred.x - r.x) * math.cos(pred.phi) + (pred.y - r.y) * math.sin(pred.phi)
                    L[r_id]["spacing"].append((msg.t, gap - summary.desired_gap(r.v)))
        elif kind == "pose":
            summary.on_pose(rid, msg)
            if rid in L:
                L[rid]["enc"].append((msg.t, msg.x, msg.y, msg.phi, msg.v, msg.omega))
        elif kind == "status":
            summary.on_status(rid, msg)
            if rid in L:
                L[rid]["status"].append((msg.t, msg.tau_limit, msg.tau_r_raw, msg.tau_l_raw,
                                         float(msg.saturated_r), float(msg.saturated_l), msg.mu_estimate))
        elif kind == "camera":
            summary.on_camera(msg)
            tc = msg.t_capture if msg.t_capture > 0 else msg.t
            for r in msg.robots:
                if r.id in L:
                    L[r.id]["cam"].append((tc, r.x, r.y, r.phi))
        elif kind == "event":
            summary.on_event(msg.kind, msg.robot)
            events.append(msg)
        elif kind == "friction":
            friction.append(msg)

    if hasattr(summary, "settle"):  # final positions at one common step, as `platoon run` prints them
        summary.settle()
    robots = {rid: _series(rid, L[rid]) for rid in ids}
    return RunData(path=p, scenario=sc, scenario_stored=stored, namespace=ns, summary=summary, robots=robots,
                   events=events, truncated=s.truncated, rejected=rejected, notes=notes, friction=friction)


def _arr(rows: list, width: int) -> np.ndarray:
    return np.asarray(rows, dtype=float).reshape(-1, width)


def _series(rid: int, lists: dict[str, list]) -> RobotSeries:
    s = RobotSeries(rid)
    tr = _arr(lists["truth"], 18)
    if len(tr):
        s.t, s.x, s.y, s.phi, s.v = tr[:, 0], tr[:, 1], tr[:, 2], tr[:, 3], tr[:, 4]
        s.active = tr[:, 5] > 0.5
        s.tau = tr[:, [6, 12]]
        s.slip_speed = tr[:, [7, 13]]
        s.slipping = tr[:, [8, 14]] > 0.5
        s.mu_true = tr[:, [9, 15]]
        s.wheel_angle = tr[:, [10, 16]]
        s.wheel_rate = tr[:, [11, 17]]
    enc = _arr(lists["enc"], 6)
    if len(enc):
        enc = enc[np.argsort(enc[:, 0], kind="stable")]
        s.enc_t, s.enc_x, s.enc_y, s.enc_phi, s.enc_v, s.enc_omega = enc.T
    cam = _arr(lists["cam"], 4)
    if len(cam):
        cam = cam[np.argsort(cam[:, 0], kind="stable")]
        s.cam_t, s.cam_x, s.cam_y, s.cam_phi = cam.T
    st = _arr(lists["status"], 7)
    if len(st):
        s.status_t, s.tau_limit = st[:, 0], st[:, 1]
        s.tau_raw = st[:, [2, 3]]
        s.saturated = st[:, [4, 5]] > 0.5
        s.mu_estimate = st[:, 6]
    sp = _arr(lists["spacing"], 2)
    if len(sp):
        s.spacing_t, s.spacing_error = sp[:, 0], sp[:, 1]
    return s


# ---------------------------------------------------------------------------- string stability
# Kept apart from loading on purpose: it reads only the RunSummary (per-follower max and
# RMS of the spacing error after coordination start), so it works the same on a
# recording (platoon report) and on an in-process run (platoon sweep).

STRING_MIN_ROBOTS = 4  # a string of followers worth the name: more than three robots
STRING_TOLERANCE = 1.05  # amplification below this counts as not growing (noise, rounding)
STRING_FLOOR = 1e-4  # m; errors are compared from this up (below it is odometry quantisation)


@dataclass
class StringStability:
    """Spacing error against robot index, and its amplification from one follower to the next.

    ids are the followers (2..N) in string order; amp_* hold, for ids[1:], the ratio of a
    follower's error norm to its predecessor's (||e_i|| / ||e_{i-1}||, the classic string
    stability measure: <= 1 everywhere means the errors do not grow down the string), each
    norm taken as at least STRING_FLOOR (0.1 mm).
    """

    ids: list[int]
    max_error: list[float]
    rms_error: list[float]
    amp_max: list[float]
    amp_rms: list[float]

    @property
    def worst_amplification(self) -> tuple[float, int]:
        """(largest RMS ratio, the follower where it happens)."""
        if not self.amp_rms:
            return math.nan, 0
        i = int(np.nanargmax(self.amp_rms))
        return self.amp_rms[i], self.ids[i + 1]

    @property
    def mean_amplification(self) -> float:
        """Geometric mean of the RMS ratios: (||e_N|| / ||e_2||)^(1 / (N - 2))."""
        if len(self.ids) < 2:
            return math.nan
        first, last = max(self.rms_error[0], STRING_FLOOR), max(self.rms_error[-1], STRING_FLOOR)
        return (last / first) ** (1.0 / (len(self.ids) - 1))

    @property
    def grows(self) -> bool:
        return any(a > STRING_TOLERANCE for a in self.amp_rms)


def _ratio_list(values: list[float]) -> list[float]:
    """Consecutive ratios, each norm taken as at least STRING_FLOOR: the ratio of two errors
    at the level of a count's quantisation says nothing (it reads 1)."""
    v = [max(x, STRING_FLOOR) for x in values]
    return [b / a for a, b in zip(v, v[1:])]


def string_stability(summary: RunSummary) -> StringStability | None:
    """String-stability numbers of a run with more than three robots (None otherwise, or when
    no follower has spacing samples)."""
    if summary.n < STRING_MIN_ROBOTS:
        return None
    followers = [r for rid, r in sorted(summary.robots.items()) if rid >= 2 and r.spacing_n]
    if len(followers) < 2:
        return None
    mx = [r.spacing_max for r in followers]
    rms = [r.spacing_rms for r in followers]
    return StringStability([r.id for r in followers], mx, rms, _ratio_list(mx), _ratio_list(rms))


def string_table(ss: StringStability, title: str):
    """Per follower: max and RMS spacing error and the amplification from its predecessor."""
    from rich.table import Table

    t = Table(title=title)
    for col in ("robot", "max |error| [mm]", "RMS [mm]", "max / predecessor", "RMS / predecessor"):
        t.add_column(col, justify="right")
    for i, rid in enumerate(ss.ids):
        amp_m = "-" if i == 0 else f"{ss.amp_max[i - 1]:.2f}"
        amp_r = "-" if i == 0 else f"{ss.amp_rms[i - 1]:.2f}"
        t.add_row(str(rid), f"{1000 * ss.max_error[i]:.2f}", f"{1000 * ss.rms_error[i]:.2f}", amp_m, amp_r)
    return t


def string_verdict(ss: StringStability) -> str:
    worst, at = ss.worst_amplification
    mean = ss.mean_amplification
    if ss.grows:
        return (f"string stability: the spacing error grows down the string (RMS x{worst:.2f} at robot {at}; "
                f"x{mean:.2f} per robot on average from robot {ss.ids[0]} to {ss.ids[-1]})")
    return (f"string stability: the spacing error does not grow down the string (largest RMS ratio "
            f"x{worst:.2f} at robot {at}; x{mean:.2f} per robot on average)")


# ---------------------------------------------------------------------------- commands

def _console():
    from rich.console import Console

    console = Console()
    if not console.is_terminal:
        console = Console(width=120)
    return console


def default_out(path: str | Path) -> Path:
    p = Path(path)
    return p.with_name(p.stem + "-report")


def _error(cmd: str, exc: Exception) -> int:
    print(f"platoon {cmd}: error: {exc}", file=sys.stderr)
    return 2


def _print_notes(console, data: RunData) -> None:
    for note in data.notes:
        console.print(f"[yellow]note[/]: {note}")


def _print_events(console, data: RunData) -> None:
    bad = [e for e in data.events if e.level in ("warning", "error")]
    if not bad:
        return
    kinds: dict[str, int] = {}
    for e in bad:
        kinds[e.kind] = kinds.get(e.kind, 0) + 1
    console.print("events: " + ", ".join(f"{k} x{n}" for k, n in sorted(kinds.items())))
    for e in bad[:5]:
        console.print(f"  t = {e.t:.2f} s  {e.level}: {e.message}", markup=False, highlight=False)
    if len(bad) > 5:
        console.print(f"  ... and {len(bad) - 5} more (see NS/events in the recording)")


def run(args: argparse.Namespace) -> int:
    """`platoon report FILE [--out DIR] [--no-plots]`."""
    try:
        data = load_run(args.file)
    except RecordingError as exc:
        return _error("report", exc)
    console = _console()
    _print_notes(console, data)
    console.print(results_table(data.summary, data.title))
    for line in data.headline():
        console.print(line, highlight=False)
    ss = string_stability(data.summary)
    if ss is not None:
        console.print(string_table(ss, f"spacing error along the string ({data.scenario.robots.topology}, "
                                       f"from t = {data.summary.coordination_start:g} s)"))
        console.print(string_verdict(ss), highlight=False)
    _print_events(console, data)
    if getattr(args, "no_plots", False):
        return 0
    from recorder import plots

    out = Path(args.out) if getattr(args, "out", None) else default_out(data.path)
    try:
        written = plots.write_plots(data, out)
    except OSError as exc:
        return _error("report", f"{out}: cannot write the plots: {exc.strerror or exc}")
    console.print(f"plots in {out}/:", highlight=False)
    for path in written:
        console.print(f"  {path}", highlight=False)
    return 0


# ---------------------------------------------------------------------------- compare

def _flatten(d: object, prefix: str = "") -> dict[str, object]:
    if isinstance(d, dict):
        out: dict[str, object] = {}
        for k, v in d.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: d}


def scenario_differences(a: RunData, b: RunData) -> list[tuple[str, object, object]]:
    """Scenario keys whose values differ between two runs (name and description left out)."""
    import msgspec

    fa = _flatten(msgspec.to_builtins(a.scenario))
    fb = _flatten(msgspec.to_builtins(b.scenario))
    out = []
    for k in sorted(set(fa) | set(fb)):
        if k in ("name", "description"):
            continue
        if fa.get(k) != fb.get(k):
            out.append((k, fa.get(k, "-"), fb.get(k, "-")))
    return out


def _short(value: object, width: int = 32) -> str:
    text = str(value)
    return text if len(text) <= width else text[: width - 3] + "..."


def _f(x: float, digits: int = 3) -> str:
    return "-" if x is None or math.isnan(x) else f"{x:.{digits}f}"


def _ratio(a: float, b: float) -> str:
    """B / A as `x N`, for errors where A is the reference (e.g. the limited run)."""
    if math.isnan(a) or math.isnan(b):
        return "-"
    if a <= 0:
        return "-" if b <= 0 else "inf"
    ratio = b / a
    return f"x{ratio:.2f}" if ratio < 1000 else ">x1000"


def _diff(a: float, b: float, digits: int = 2) -> str:
    if math.isnan(a) or math.isnan(b):
        return "-"
    return f"{b - a:+.{digits}f}"


def _metrics(data: RunData, rid: int) -> tuple[float, float, float, float]:
    r = data.summary.robots.get(rid)
    if r is None:
        return math.nan, math.nan, math.nan, math.nan
    return r.encoder_vs_camera, r.spacing_rms, r.slip_time, r.max_slip_speed


def compare_table(a: RunData, b: RunData):
    from rich.table import Table

    t = Table(title=f"A = {a.name} ({a.controller_label}, {a.limiter_label})  vs  "
                    f"B = {b.name} ({b.controller_label}, {b.limiter_label})")
    t.add_column("robot", justify="right")
    for col in ("|enc - cam| A [m]", "B", "B/A", "spacing RMS A [m]", "B", "B/A",
                "slipping A [s]", "B", "B-A", "max slip A [m/s]", "B"):
        t.add_column(col, justify="right")
    ids = sorted(set(a.summary.robots) | set(b.summary.robots))
    for rid in ids:
        ea, sa, pa, ma = _metrics(a, rid)
        eb, sb, pb, mb = _metrics(b, rid)
        t.add_row(str(rid), _f(ea), _f(eb), _ratio(ea, eb), _f(sa, 4), _f(sb, 4), _ratio(sa, sb),
                  _f(pa, 2), _f(pb, 2), _diff(pa, pb), _f(ma), _f(mb))
    ta, tb = totals(a), totals(b)
    t.add_section()
    t.add_row("all", _f(ta["enc_cam_max"]), _f(tb["enc_cam_max"]), _ratio(ta["enc_cam_max"], tb["enc_cam_max"]),
              _f(ta["spacing_rms_max"], 4), _f(tb["spacing_rms_max"], 4),
              _ratio(ta["spacing_rms_max"], tb["spacing_rms_max"]),
              _f(ta["slip_time"], 2), _f(tb["slip_time"], 2), _diff(ta["slip_time"], tb["slip_time"]),
              _f(ta["max_slip_speed"]), _f(tb["max_slip_speed"]))
    return t


def totals(data: RunData) -> dict[str, float]:
    """Run-wide numbers: worst final |enc - cam|, worst spacing RMS, total slip time, max slip speed."""
    res = list(data.summary.robots.values())
    gaps = [r.encoder_vs_camera for r in res if not math.isnan(r.encoder_vs_camera)]
    rms = [r.spacing_rms for r in res if r.spacing_n]
    return {
        "enc_cam_max": max(gaps) if gaps else math.nan,
        "spacing_rms_max": max(rms) if rms else math.nan,
        "slip_time": sum(r.slip_time for r in res),
        "max_slip_speed": max((r.max_slip_speed for r in res), default=math.nan),
    }


def run_compare(args: argparse.Namespace) -> int:
    """`platoon compare A B`: per robot |enc - cam|, spacing RMS and slip time of both runs."""
    try:
        a = load_run(args.a)
        b = load_run(args.b)
    except RecordingError as exc:
        return _error("compare", exc)
    console = _console()
    for label, d in (("A", a), ("B", b)):
        console.print(f"{label}: {d.path}  ({d.name}, {d.summary.n} robot(s), t = {d.summary.last_t:.2f} s, "
                      f"controller {d.controller_label}, {d.limiter_label})", highlight=False)
        for note in d.notes:
            console.print(f"   [yellow]note[/]: {note}")
    if a.scenario_stored and b.scenario_stored:
        diffs = scenario_differences(a, b)
        if diffs:
            shown = ", ".join(f"{k}: {_short(va)} -> {_short(vb)}" for k, va, vb in diffs[:8])
            more = f" (+{len(diffs) - 8} more)" if len(diffs) > 8 else ""
            console.print(f"scenario differences (A -> B): {shown}{more}", highlight=False)
        else:
            console.print("scenario differences: none (same settings)")
    console.print(compare_table(a, b))
    ta, tb = totals(a), totals(b)
    console.print("B/A > 1: B has the larger error; B-A > 0: B slipped longer.", style="dim")
    lines = []
    if not (math.isnan(ta["enc_cam_max"]) or math.isnan(tb["enc_cam_max"])):
        lines.append(f"encoder vs camera (worst robot): A {ta['enc_cam_max']:.3f} m, B {tb['enc_cam_max']:.3f} m")
    lines.append(f"slipping (all robots): A {ta['slip_time']:.2f} s, B {tb['slip_time']:.2f} s")
    if not (math.isnan(ta["spacing_rms_max"]) or math.isnan(tb["spacing_rms_max"])):
        lines.append(f"spacing error RMS (worst follower): A {ta['spacing_rms_max']:.4f} m, "
                     f"B {tb['spacing_rms_max']:.4f} m")
    for line in lines:
        console.print(line, highlight=False)
    return 0
