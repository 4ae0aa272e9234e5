"""docs/results.md holds no stale figure: its generated tables are what a fresh run gives.

Reruns the cheap `single` table (paper-single and paper-single-unlimited, in-process: the
same figures as the distributed runs the document is made from) with docs/make_results.py,
compares it with the document, and shows that --check names a tampered table without
writing anything.
"""
from __future__ import annotations

import subprocess
import sys

import pytest

from platoon_sim.analysis import results_doc as rd
from tests.helpers.docs_scripts import docs_script
from tests.helpers.processes import ROOT

SCRIPT = ROOT / "docs" / "make_results.py"
DOC = ROOT / "docs" / "results.md"


@pytest.fixture(scope="module")
def make_results():
    return docs_script("make_results")


@pytest.fixture(scope="module")
def fresh_single(make_results) -> dict[str, str]:
    return make_results.fresh(["single"], all_inprocess=True, plots=False)


def test_every_block_of_the_document_has_a_renderer(make_results):
    found = rd.blocks(DOC.read_text())
    assert set(found) == set(rd.BLOCKS) | set(make_results.SPECIAL)
    assert all(body.strip() for body in found.values()), "an empty generated block"


def test_the_single_robot_table_is_what_a_fresh_run_gives(fresh_single):
    assert rd.differing(DOC.read_text(), fresh_single) == []


def test_check_names_a_tampered_table_and_writes_nothing(make_results, fresh_single, tmp_path, monkeypatch, capsys):
    text = DOC.read_text()
    body = rd.blocks(text)["single"]
    tampered = rd.replace(text, {"single": body.replace("never", "0.01 s", 1)})
    assert tampered != text
    doc = tmp_path / "results.md"
    doc.write_text(tampered)
    monkeypatch.setattr(make_results, "fresh", lambda *a, **k: fresh_single)  # the runs are done once, above
    assert make_results.main(["--check", "--inprocess", "--doc", str(doc), "single"]) == 1
    assert capsys.readouterr().out == "block single differs from a fresh run\n"
    assert doc.read_text() == tampered
    doc.write_text(text)
    assert make_results.main(["--check", "--inprocess", "--doc", str(doc), "single"]) == 0
    doc.write_text(tampered)
    assert make_results.main(["--inprocess", "--doc", str(doc), "single"]) == 0
    assert doc.read_text() == text, "rewriting the block puts the fresh figures back"


def test_replace_and_differing_work_on_the_markers():
    text = "a\n<!-- results:x -->\nold\n<!-- /results:x -->\nb\n<!-- results:y -->\nsame\n<!-- /results:y -->\n"
    assert rd.blocks(text) == {"x": "old\n", "y": "same\n"}
    assert rd.differing(text, {"x": "new\n", "y": "same\n", "z": "missing\n"}) == ["x", "z"]
    new = rd.replace(text, {"x": "new\n"})
    assert rd.blocks(new) == {"x": "new\n", "y": "same\n"}
    assert new.startswith("a\n") and "\nb\n" in new
    with pytest.raises(KeyError):
        rd.replace(text, {"z": "q\n"})


def test_an_unknown_block_is_one_line_and_exit_2():
    out = subprocess.run([sys.executable, str(SCRIPT), "--check", "no-such-block"], cwd=ROOT,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert out.stderr.strip() == "make_results: no block named no-such-block"
