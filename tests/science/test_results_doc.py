"""docs/results.md holds no stale figure: its generated tables are what a fresh run gives.

Reruns the cheap `single` table (paper-single and paper-single-unlimited, in-process: the
same figures as the distributed runs the document is made from) through
docs/make_results.py --check, and shows that --check names a tampered table without
writing anything.
"""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from platoon_sim.analysis import results_doc as rd

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "docs" / "make_results.py"
DOC = ROOT / "docs" / "results.md"


def _check(doc: Path, *blocks: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), "--check", "--inprocess", "--doc", str(doc), *blocks],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)


def test_every_block_of_the_document_has_a_renderer():
    names = set(rd.blocks(DOC.read_text()))
    assert names == set(rd.BLOCKS) | {"drift-fit", "spill-sweep"}
    assert all(body.strip() for body in rd.blocks(DOC.read_text()).values()), "an empty generated block"


def test_the_single_robot_table_is_what_a_fresh_run_gives():
    out = _check(DOC, "single")
    assert out.returncode == 0, out.stdout + out.stderr[-2000:]


def test_check_names_a_tampered_table_and_writes_nothing(tmp_path):
    text = DOC.read_text()
    body = rd.blocks(text)["single"]
    assert "0.66 s" in body or "s, up to" in body
    tampered = rd.replace(text, {"single": body.replace("never", "0.01 s", 1)})
    assert tampered != text
    doc = tmp_path / "results.md"
    doc.write_text(tampered)
    out = _check(doc, "single")
    assert out.returncode == 1
    assert "block single differs" in out.stdout
    assert doc.read_text() == tampered


def test_replace_and_differing_work_on_the_markers():
    text = "a\n<!-- results:x -->\nold\n<!-- /results:x -->\nb\n<!-- results:y -->\nsame\n<!-- /results:y -->\n"
    assert rd.blocks(text) == {"x": "old\n", "y": "same\n"}
    assert rd.differing(text, {"x": "new\n", "y": "same\n", "z": "missing\n"}) == ["x", "z"]
    new = rd.replace(text, {"x": "new\n"})
    assert rd.blocks(new) == {"x": "new\n", "y": "same\n"}
    assert new.startswith("a\n") and "\nb\n" in new
    with pytest.raises(KeyError):
        rd.replace(text, {"z": "q\n"})


def test_an_unknown_block_is_one_line_and_exit_2(tmp_path):
    out = subprocess.run([sys.executable, str(SCRIPT), "--check", "no-such-block"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert out.stderr.strip() == "make_results: no block named no-such-block"
