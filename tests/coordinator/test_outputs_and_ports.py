"""What a user meets with files and ports: `--record` over an existing file is refused unless
`--overwrite` (as `ros2 bag record` does), `make run` works twice in a row, and a run given
no endpoint while a zenoh router holds 7447 takes a free port and says so; `--listen` stays
strict."""
from __future__ import annotations

import json
import re
import socket
import subprocess

from platoon_sim.coordinator.outputs import default_listen, port_taken
from tests.helpers.processes import ROOT, free_port, run_platoon

SHORT = ("--set", "sim.duration=0.3")


def _listen_on(port: int) -> socket.socket | None:
    """Hold `127.0.0.1:port` as a router would (None when someone else already holds it)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        s.bind(("127.0.0.1", port))
    except OSError:
        s.close()
        return None
    s.listen()
    return s


def test_record_over_an_existing_file_is_refused_in_one_line(tmp_path):
    keep = tmp_path / "keep.mcap"
    keep.write_bytes(b"an earlier run")
    p = run_platoon("run", "paper-single", *SHORT, "--record", str(keep), "--listen",
                    f"tcp/127.0.0.1:{free_port()}", timeout=60)
    assert p.returncode == 2, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and "--overwrite" in p.stderr, p.stderr
    assert keep.read_bytes() == b"an earlier run"


def test_make_run_passes_overwrite_and_the_second_run_replaces_the_file(tmp_path):
    lines = subprocess.run(["make", "-n", "run", "PORT=7501"], cwd=ROOT, capture_output=True, text=True).stdout
    runs = [line for line in lines.splitlines() if "platoon run" in line]
    assert len(runs) == 2 and all("--overwrite" in r and "--listen tcp/127.0.0.1:7501" in r for r in runs), lines
    out = tmp_path / "r.mcap"
    for _ in range(2):  # what `make run` does twice in a row, on its own file
        p = run_platoon("run", "paper-single", *SHORT, "--record", str(out), "--overwrite", "--quiet",
                        "--log-dir", str(tmp_path / "logs"), "--listen", f"tcp/127.0.0.1:{free_port()}", timeout=90)
        assert p.returncode == 0, p.stderr
        assert out.stat().st_size > 0


def test_default_listen_keeps_a_free_default_and_replaces_a_taken_one():
    port = free_port()
    assert default_listen(f"tcp/127.0.0.1:{port}") == (f"tcp/127.0.0.1:{port}", None)
    held = _listen_on(port)
    try:
        assert port_taken("127.0.0.1", port)
        chosen, note = default_listen(f"tcp/127.0.0.1:{port}")
        assert chosen != f"tcp/127.0.0.1:{port}" and chosen in note
    finally:
        held.close()


def test_a_run_without_endpoint_moves_off_a_taken_7447_and_an_explicit_listen_stays_strict(tmp_path):
    held = _listen_on(7447)  # a router's port (held by someone else already: taken all the same)
    try:
        p = run_platoon("run", "paper-single", *SHORT, "--record", str(tmp_path / "a.mcap"), "--json", "--quiet",
                        "--namespace", f"t{free_port()}", "--log-dir", str(tmp_path / "logs"), timeout=90)
        assert p.returncode == 0, p.stderr
        moved = re.search(r"port 7447 is taken .*listens on (tcp/127\.0\.0\.1:\d+)", p.stderr)
        assert moved, p.stderr
        # 7447 holds a socket that speaks no zenoh: the run completes only if every child got the new port
        assert json.loads(p.stdout.splitlines()[-1])["complete"]
        busy = _listen_on(port := free_port())
        try:
            strict = run_platoon("run", "paper-single", *SHORT, "--no-record", "--listen",
                                 f"tcp/127.0.0.1:{port}", timeout=60)
        finally:
            busy.close()
        assert strict.returncode == 2 and f"127.0.0.1:{port}" in strict.stderr, strict.stderr
    finally:
        if held is not None:
            held.close()


def test_foxglove_on_a_busy_port_is_one_line_and_exit_2_before_anything_starts(tmp_path):
    held = _listen_on(port := free_port())
    try:
        p = run_platoon("run", "paper-single", *SHORT, "--foxglove", str(port), "--record", str(tmp_path / "f.mcap"),
                        "--listen", f"tcp/127.0.0.1:{free_port()}", "--log-dir", str(tmp_path / "logs"), timeout=60)
    finally:
        held.close()
    assert p.returncode == 2 and f"port {port} is in use" in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert not (tmp_path / "logs").exists() and not (tmp_path / "f.mcap").exists()  # nothing started
