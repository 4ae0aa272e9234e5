"""Bad command lines: every one exits 2 with one line on stderr naming the bad value,
no traceback, within 10 s. Each case runs `platoon` as a real process."""
from __future__ import annotations

import time

import pytest

from tests.helpers.processes import run_platoon



@pytest.fixture
def files(tmp_path):
    binary = tmp_path / "binary.toml"
    binary.write_bytes(bytes(range(256)) * 4)
    folder = tmp_path / "folder"
    folder.mkdir()
    a_file = tmp_path / "a-file"
    a_file.write_text("not a folder\n")
    broken_conf = tmp_path / "broken.json5"
    broken_conf.write_text("{listen: [\n")
    return {"binary": str(binary), "folder": str(folder), "file": str(a_file), "broken": str(broken_conf),
            "missing": str(tmp_path / "no-such.json5")}


# (argv with {placeholders}, what the one line must name)
CASES = [
    (["run", "{binary}"], "{binary}"),
    (["run", "{folder}"], "{folder}"),
    (["sweep", "{binary}"], "{binary}"),
    (["params", "{folder}"], "{folder}"),
    (["run", "paper-single", "--set", "sim.duration=1e308"], "sim.duration"),
    (["run", "paper-single", "--log-dir", "{file}"], "--log-dir"),
    (["run", "paper-single", "--record", "{folder}"], "--record"),
    (["run", "paper-single", "--listen", "garbage"], "garbage"),
    (["world", "--connect", "tcp/127.0.0.1:99999"], "tcp/127.0.0.1:99999"),
    (["run", "paper-single", "--zenoh-config", "{missing}"], "--zenoh-config"),
    (["robot", "--id", "1", "--zenoh-config", "{broken}"], "--zenoh-config"),
    (["sweep", "paper-single", "--set", "sim.physics_substep=1e-300"], "sim.physics_substep"),
    (["run", "paper-single", "--set", "camera.rate=1e9"], "camera.rate"),
    (["sweep", "paper-single", "--set", "camera.noise_xy=-0.001"], "camera.noise_xy"),
    (["sweep", "paper-single", "--set", "camera.latency=-0.1"], "camera.latency"),
    (["sweep", "paper-single", "--set", "estimator.camera_window=-0.2"], "estimator.camera_window"),
    (["sweep", "paper-single", "--vary", "params.g=9.81,1e9"], "params.g"),
    (["run", "paper-single", "--namespace", "lab/*/x"], "lab/*/x"),
    (["record", "--out", "x.mcap", "--namespace", "a/**"], "a/**"),
    (["replay", "any.mcap", "--wait", "nan"], "--wait"),
    (["robot", "--id", "0"], "--id"),
    (["robot-host", "--ids", "3-1"], "3-1"),
    (["robot-host", "--ids", "1-x"], "1-x"),
    (["run", "paper-single", "--robots-per-process", "0"], "--robots-per-process"),
    (["run", "paper-single", "--set", "robots.per_process=-1"], "robots.per_process"),
    (["secure", "init", "{folder}/s", "--robots", "2", "--host", "2-3"], "2-3"),
    (["router", "--listen", "garbage"], "garbage"),
    (["run", "paper-single", "--seed", "-1"], "sim.seed"),
]


@pytest.mark.parametrize("argv, names", CASES, ids=[" ".join(c[0]) for c in CASES])
def test_bad_command_line_is_one_line_and_exit_2(argv, names, files, tmp_path):
    argv = [a.format(**files) for a in argv]
    names = names.format(**files)
    t0 = time.monotonic()
    proc = run_platoon(*argv, timeout=10, cwd=tmp_path)
    took = time.monotonic() - t0
    err = proc.stderr.strip()
    assert proc.returncode == 2, (proc.returncode, err)
    assert "Traceback" not in err
    assert len(err.splitlines()) == 1, err
    assert names in err, err
    assert took < 10
