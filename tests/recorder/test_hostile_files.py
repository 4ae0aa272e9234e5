"""Every file command ends quickly on a hostile file, with one line and exit 1 or 2 (a cut
but readable file may also be described, exit 0 or 1): zip bombs, false lengths, garbage
metadata, truncations at every record boundary, and paths that are no files."""
from __future__ import annotations

import signal
from contextlib import contextmanager

import pytest

from platoon_sim.coordinator.cli import main
from tests.helpers.hostile_files import cuts, hostile, valid

LIMIT_S = 20  # a command still running after this has hung (the bomb used to run past 150 s)


@contextmanager
def _deadline(what: str):
    def alarm(signum, frame):
        raise TimeoutError(f"{what} still running after {LIMIT_S} s")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(LIMIT_S)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def _commands(path, tmp, good) -> dict[str, list[str]]:
    return {"info": ["info", str(path)], "info --json": ["info", "--json", str(path)],
            "info --recover": ["info", str(path), "--recover", str(tmp / "recovered.mcap")],
            "report": ["report", str(path), "--no-plots"], "compare": ["compare", str(good), str(path)],
            "export": ["export", str(path), "--ros2", str(tmp / "bag")],
            "replay": ["replay", str(path), "--wait", "0", "--quiet", "--namespace", "hostile"]}


def _run(argv: list[str], capsys) -> tuple[int, str, str]:
    with _deadline(" ".join(argv)):
        code = main(argv)
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return code, err, out


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    folder = tmp_path_factory.mktemp("hostile")
    good = valid(folder / "good.mcap")
    return good, hostile(folder / "bad"), cuts(good, folder)


@pytest.mark.parametrize("name", ["bomb-claims-1GB", "bomb-claims-4kB", "bomb-claims-4kB-sized-frame",
                                  "record-claims-2^62", "garbage-metadata",
                                  "not-mcap", "empty", "fifo", "directory", "symlink-loop", "device"])
def test_every_file_command_ends_with_one_line_on_a_hostile_file(corpus, name, tmp_path, capsys):
    good, bad, _ = corpus
    for command, argv in _commands(bad[name], tmp_path, good).items():
        code, err, out = _run(argv, capsys)
        assert code in (1, 2), (name, command, code, err)
        if command.startswith("info") and code == 1 and not err:  # `info` describes the damage
            assert "DAMAGED" in out or '"complete": false' in out, (name, command, out)
        else:
            lines = err.strip().splitlines()  # (replay warns of the damage first)
            assert lines and "error:" in lines[-1] and len(lines) <= 2, (name, command, err)


def test_every_cut_of_a_file_is_read_or_refused_quickly(corpus, tmp_path, capsys):
    good, _, cut_files = corpus
    assert len(cut_files) >= 10
    for path in cut_files:
        for command in ("info", "info --recover", "report", "export"):
            code, err, _ = _run(_commands(path, tmp_path, good)[command], capsys)
            assert code in (0, 1, 2), (path.name, command, code, err)
