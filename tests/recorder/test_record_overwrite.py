"""`platoon record --out FILE` over an existing file: refused in one line (exit 2) and the file
left as it was, unless `--overwrite`, as `platoon run --record` and `ros2 bag record` do. A
split recording checks its first part, the file it would replace first."""
from __future__ import annotations

import signal

from mcap.reader import make_reader

from tests.helpers.processes import endpoint, free_port, open_session, run_platoon, start_module, wait_liveliness


def test_record_refuses_an_existing_file_and_its_first_part(tmp_path):
    keep = tmp_path / "keep.mcap"
    keep.write_bytes(b"an earlier run")
    part = tmp_path / "split-0001.mcap"
    part.write_bytes(b"an earlier part")
    ep = endpoint(free_port())
    for args, named in ((["--out", str(keep)], str(keep)),
                        (["--out", str(tmp_path / "split.mcap"), "--split-duration", "1"], str(part))):
        p = run_platoon("record", *args, "--no-config", "--connect", ep, timeout=30)
        assert p.returncode == 2, p.stderr
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and "--overwrite" in lines[0] and named in lines[0], p.stderr
    assert keep.read_bytes() == b"an earlier run" and part.read_bytes() == b"an earlier part"


def test_record_with_overwrite_replaces_the_file(tmp_path):
    out = tmp_path / "keep.mcap"
    out.write_bytes(b"an earlier run")
    port = free_port()
    session = open_session(listen=[endpoint(port)])
    try:
        proc = start_module("platoon_sim.coordinator.cli", "record", "--out", str(out), "--overwrite",
                            "--no-config", "--connect", endpoint(port))
        try:
            assert wait_liveliness(session, "platoon/alive/recorder/*", timeout=20), proc.stderr
        finally:
            proc.send_signal(signal.SIGTERM)
            _, err = proc.communicate(timeout=20)
    finally:
        session.close()
    assert proc.returncode == 0, err
    with open(out, "rb") as f:  # a real recording now (with its metadata), not the old bytes
        names = {m.name for m in make_reader(f).iter_metadata()}
    assert "recording" in names
