"""Run a scenario from a test: `platoon run` on a fresh loopback port, some robots replaced.

The pytest plugin (`coordinator.pytest_plugin`) is a thin fixture over `Harness`; the
project's own integration tests use the same pieces. A run is real: `platoon run` as its
own process (it starts the world, the recorder and the robots it is not told to leave
out), the replaced robots started from the given command lines, zenoh over loopback with
multicast scouting off, a namespace of its own, the recording read back from disk.
Everything started here is stopped here, also when the test fails.
"""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

from platoon_sim.coordinator.launcher import terminate
from platoon_sim.coordinator.outputs import free_port

STOP_GRACE = 20.0  # s for `platoon run` to stop its children after SIGINT (it gives them 15 s)


def wait_for(predicate, timeout: float, interval: float = 0.02):
    """Poll `predicate` until it is truthy or `timeout` passes; its last value."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    return predicate()


def wait_liveliness(session, key: str, timeout: float = 10.0) -> bool:
    """True once a liveliness token matching `key` is visible from the zenoh `session`."""
    def present() -> bool:
        return any(r.ok is not None for r in session.liveliness().get(key, timeout=0.5))
    return bool(wait_for(present, timeout, interval=0.05))


def toml_value(value: Any) -> str:
    """A Python value as the TOML text `--set key=VALUE` takes."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)  # a TOML basic string
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(f"cannot give {value!r} ({type(value).__name__}) to --set")


def set_args(sets: Mapping[str, Any] | Sequence[str] | None) -> list[str]:
    """`--set` flags from {"sim.duration": 2.0, ...} or from ["sim.duration=2.0", ...]."""
    if not sets:
        return []
    items = [f"{k}={toml_value(v)}" for k, v in sets.items()] if isinstance(sets, Mapping) else list(sets)
    return [arg for item in items for arg in ("--set", item)]


def run_command(scenario: str, endpoint: str, namespace: str, recording: Path, log_dir: Path, *,
                sets=None, seed: int | None = None, external: Sequence[int] = (),
                extra: Sequence[str] = ()) -> list[str]:
    """The `platoon run` command line of a test run (quiet, results as JSON on stdout)."""
    args = [sys.executable, "-m", "platoon_sim.coordinator.cli", "run", scenario, "--listen", endpoint,
            "--namespace", namespace, "--record", str(recording), "--log-dir", str(log_dir),
            "--quiet", "--json", "--overwrite", *set_args(sets)]
    if seed is not None:
        args += ["--seed", str(seed)]
    for rid in external:
        args += ["--external-robot", str(rid)]
    return args + list(extra)


def fill(command: Sequence[str], **values: Any) -> list[str]:
    """The command line with `{connect}`, `{id}` and `{namespace}` replaced (other braces kept)."""
    out = []
    for arg in command:
        arg = str(arg)
        for name, value in values.items():
            arg = arg.replace("{" + name + "}", str(value))
        out.append(arg)
    return out


def processes_with(token: str) -> list[int]:
    """PIDs of processes whose command line has `token` as one argument (e.g. a run's endpoint)."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().decode(errors="replace").split("\0")
        except OSError:
            continue
        if token in cmd:
            pids.append(int(d.name))
    return pids


def _tail(path: Path, lines: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-lines:])
    except OSError:
        return ""


@dataclass(frozen=True)
class RobotResult:
    """One robot's row of the final table (`platoon run`'s table, as numbers)."""

    id: int
    encoder: tuple[float, float]  # final position from its encoders [m]
    camera: tuple[float, float]  # final position from the overhead camera [m]
    truth: tuple[float, float]
    encoder_minus_camera: float  # distance between the two [m]
    spacing_rms: float  # spacing error to its neighbour [m] (NaN without a neighbour)
    spacing_max: float
    slip_time: float  # seconds any of its wheels slipped
    max_slip_speed: float
    failed: bool
    row: dict = field(repr=False)  # every field `platoon run --json` gives

    @classmethod
    def from_row(cls, row: dict) -> "RobotResult":
        def num(key: str) -> float:  # `--json` writes null for a missing number: NaN here
            value = row.get(key)
            return math.nan if value is None else value

        return cls(id=row["id"], encoder=(num("encoder_x"), num("encoder_y")), camera=(num("camera_x"), num("camera_y")),
                   truth=(num("truth_x"), num("truth_y")), encoder_minus_camera=num("encoder_minus_camera"),
                   spacing_rms=num("spacing_rms"), spacing_max=num("spacing_max"),
                   slip_time=num("slip_time"), max_slip_speed=num("max_slip_speed"), failed=row["failed"], row=row)


@dataclass
class External:
    """A robot started from a user's command line instead of by `platoon run`."""

    rid: int
    command: list[str]
    proc: subprocess.Popen
    log: Path

    @property
    def exit_code(self) -> int | None:
        return self.proc.poll()


@dataclass
class RunResult:
    exit_code: int
    robots: dict[int, RobotResult]  # by robot id
    recording: Path | None  # the MCAP file (None when the recorder was off)
    complete: bool  # the world ran every step
    data: dict | None  # everything `platoon run --json` printed (None if it printed nothing)
    stdout: str
    stderr: str
    namespace: str
    endpoint: str
    log_dir: Path  # the logs of the processes `platoon run` started
    external: dict[int, External]
    aborted: str | None = None  # why the harness stopped the run early

    @property
    def diagnostics(self) -> str:
        """What to print when a test fails: the run's stderr and every log's tail."""
        parts = [f"platoon run exit {self.exit_code}" + (f" ({self.aborted})" if self.aborted else ""),
                 "stderr:", self.stderr.strip()[-3000:]]
        for ext in self.external.values():
            parts += [f"external robot {ext.rid} (exit {ext.exit_code}), {ext.log}:", _tail(ext.log)]
        for log in sorted(p for p in self.log_dir.glob("*.log") if not p.name.startswith("external-")):
            parts += [f"{log.name}:", _tail(log, 8)]
        return "\n".join(parts)


class Handle:
    """One run in progress: `platoon run` and the external robots started for it."""

    def __init__(self, workdir: Path, name: str, scenario: str, *, sets=None, seed: int | None = None,
                 external: Mapping[int, Sequence[str]] | None = None, extra: Sequence[str] = (),
                 cwd: Path | None = None, env: Mapping[str, str] | None = None, port: int | None = None):
        self.port = port or free_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.namespace = f"t{self.port}"
        self.recording = workdir / f"{name}.mcap"
        self.log_dir = workdir / f"{name}-logs"
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.aborted: str | None = None
        self.env = dict(os.environ, PYTHONUNBUFFERED="1", **(env or {}))
        cwd = Path(cwd or os.getcwd())
        self._stdout = open(workdir / f"{name}.stdout", "w+")
        self._stderr = open(workdir / f"{name}.stderr", "w+")
        external = dict(external or {})
        self._seen: set[str] = set()  # the coordinator's tokens seen: "alive", "ready"
        self._watch = None
        self._log = None  # every message of the run, from the harness's own session (`messages`, `wait_for`)
        self.external: dict[int, External] = {}
        self.proc = subprocess.Popen(
            run_command(scenario, self.endpoint, self.namespace, self.recording, self.log_dir, sets=sets,
                        seed=seed, external=sorted(external), extra=extra),
            cwd=cwd, stdout=self._stdout, stderr=self._stderr, stdin=subprocess.DEVNULL, env=self.env,
            start_new_session=True)
        try:
            self._start_external(external, cwd)
            self._watch = self._watch_started()
        except BaseException:
            self.close()  # nothing started here outlives a failed start
            raise

    def _start_external(self, external: Mapping[int, Sequence[str]], cwd: Path) -> None:
        for rid, command in sorted(external.items()):
            cmd = fill(command, connect=self.endpoint, id=rid, namespace=self.namespace)
            log = self.log_dir / f"external-robot-{rid}.log"
            with open(log, "w") as f:
                proc = subprocess.Popen(cmd, cwd=cwd, stdout=f, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                        env=self.env, start_new_session=True)
            self.external[rid] = External(rid, cmd, proc, log)

    def _watch_started(self):
        """A zenoh session noting the coordinator's tokens: `alive` (it handles SIGINT from now on)
        and `ready` (declared just after it started the clock), and keeping every message."""
        import zenoh

        from platoon_sim.protocol.runtime.options import BusOptions
        from platoon_sim.coordinator.harness_messages import MessageLog

        config = BusOptions(connect=[self.endpoint]).zenoh_config()
        # `platoon run` listens a moment after it starts: retry every 0.1-0.5 s, not zenoh's 1-4 s,
        # so the session is linked well before the clock starts and no message is missed
        config.insert_json5("connect/retry", '{"period_init_ms": 100, "period_max_ms": 500, "period_increase_factor": 2}')
        session = zenoh.open(config)
        self._log = MessageLog(session, self.namespace)

        def on_token(sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT:
                self._seen.add(str(sample.key_expr).split("/")[-3])

        sub = session.liveliness().declare_subscriber(f"{self.namespace}/*/coordinator/0", on_token, history=True)
        return session, sub

    @property
    def started(self) -> bool:
        """Whether the coordinator has started the clock (every process passed the start gate)."""
        return "ready" in self._seen

    def wait_started(self, timeout: float = 60.0) -> bool:
        return bool(wait_for(lambda: self.started or self.proc.poll() is not None, timeout, 0.05)) and self.started

    def messages(self, key: str) -> list:
        """Every message so far on `key` (`robot/2/state` under the run's namespace, or a full key;
        wildcards such as `robot/*/state` too), JSON decoded, in arrival order."""
        return self._log.messages(key) if self._log is not None else []

    def wait_for(self, key: str, predicate=None, timeout: float = 30.0):
        """The first message on `key` for which `predicate(message)` is true (any message without
        one), waiting up to `timeout` s while the run goes; None if none came in time."""
        return self._log.wait_for(key, predicate, timeout) if self._log is not None else None

    def children(self) -> list[int]:
        """PIDs of the processes `platoon run` started (they connect to its endpoint)."""
        return [pid for pid in processes_with(self.endpoint) if pid != self.proc.pid
                and pid not in {e.proc.pid for e in self.external.values()}]

    def _check_external(self) -> None:
        """An external robot that died before the start would leave the gate waiting for minutes."""
        if self.aborted or self.started or "alive" not in self._seen or self.proc.poll() is not None:
            return  # (before its alive token the coordinator may not handle SIGINT yet)
        for ext in self.external.values():
            code = ext.proc.poll()
            if code is not None and code != 0:
                self.aborted = f"external robot {ext.rid} exited with status {code} before the run started"
                self.proc.send_signal(signal.SIGINT)
                return

    def wait(self, timeout: float = 300.0) -> RunResult:
        """Wait for `platoon run` to end (then for the external robots to leave) and read its results."""
        deadline = time.monotonic() + timeout
        while self.proc.poll() is None:
            if time.monotonic() > deadline:
                self.stop()
                raise TimeoutError(f"the run did not end within {timeout:.0f} s\n{self.result().diagnostics}")
            self._check_external()
            time.sleep(0.05)
        self._stop_externals(grace=10.0)  # they stop on `stop` or when the coordinator's token goes
        return self.result()

    def result(self) -> RunResult:
        self._stdout.seek(0)
        self._stderr.seek(0)
        out, err = self._stdout.read(), self._stderr.read()
        data = None
        for line in out.splitlines():
            if line.startswith("{"):
                data = json.loads(line)
        rows = data.get("robots", []) if data else []
        recording = data.get("recording") if data else (str(self.recording) if self.recording.exists() else None)
        return RunResult(
            exit_code=self.proc.poll() if self.proc.poll() is not None else -1,
            robots={r["id"]: RobotResult.from_row(r) for r in rows},
            recording=Path(recording) if recording else None, complete=bool(data and data.get("complete")),
            data=data, stdout=out, stderr=err, namespace=self.namespace, endpoint=self.endpoint,
            log_dir=self.log_dir, external=self.external, aborted=self.aborted)

    # ------------------------------------------------------------------ cleanup
    def _stop_externals(self, grace: float) -> None:
        procs = [e.proc for e in self.external.values()]
        terminate(procs, grace)

    def stop(self) -> None:
        """Stop everything this run started: SIGINT to `platoon run`, then the robots, then SIGKILL."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(STOP_GRACE)
            except subprocess.TimeoutExpired:
                pass
        terminate([self.proc], 0.0)
        self._stop_externals(grace=5.0)
        # the children stop by themselves once the coordinator's token is gone; make sure
        if not wait_for(lambda: not self.children(), 3.0):
            for pid in self.children():
                try:
                    os.kill(pid, signal.SIGKILL)
                except (ProcessLookupError, PermissionError):
                    pass
        self._close_watch()

    def _close_watch(self) -> None:
        if self._watch is not None:
            session, sub = self._watch
            self._watch = None
            try:
                if self._log is not None:
                    self._log.close()
                sub.undeclare()
            finally:
                session.close()

    def close(self) -> None:
        """Stop everything and close the output files (after the last `result()`)."""
        self.stop()
        for f in (self._stdout, self._stderr):
            if not f.closed:
                f.close()


class Harness:
    """Runs for one test, in `workdir`; `close()` stops whatever is still running."""

    def __init__(self, workdir: Path):
        self.workdir = Path(workdir)
        self.handles: list[Handle] = []

    def start(self, scenario: str, *, set=None, seed: int | None = None,
              external: Mapping[int, Sequence[str]] | None = None, args: Sequence[str] = (),
              name: str | None = None, cwd: Path | None = None, env: Mapping[str, str] | None = None,
              port: int | None = None) -> Handle:
        """Start a run and return at once (`handle.wait()` for its result); `port`: the loopback
        port it listens on (default: a free one)."""
        handle = Handle(self.workdir, name or f"run{len(self.handles) + 1}", scenario, sets=set, seed=seed,
                        external=external, extra=args, cwd=cwd, env=env, port=port)
        self.handles.append(handle)
        return handle

    def __call__(self, scenario: str, *, set=None, seed: int | None = None,
                 external: Mapping[int, Sequence[str]] | None = None, args: Sequence[str] = (),
                 name: str | None = None, timeout: float = 300.0, cwd: Path | None = None,
                 env: Mapping[str, str] | None = None, port: int | None = None) -> RunResult:
        """Run `scenario` to its end and return its result (see `RunResult`)."""
        handle = self.start(scenario, set=set, seed=seed, external=external, args=args, name=name, cwd=cwd, env=env,
                            port=port)
        try:
            return handle.wait(timeout)
        finally:
            handle.stop()

    def close(self) -> None:
        for handle in self.handles:
            handle.close()
