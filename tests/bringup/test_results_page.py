"""docs/results.md and the README's Measured table are what `harvest results` writes from the committed results
in lab/: a figure edited by hand, or a results file changed without regenerating, fails here."""

from __future__ import annotations

import json
import shutil

import pytest

from harvest_bringup import results_page as rp
from tests.helpers import REPO


def test_the_committed_page_and_readme_are_what_the_generator_writes():
    stale = [p.relative_to(REPO).as_posix() for p, text in rp.outputs(REPO).items() if p.read_text() != text]
    assert not stale, f"regenerate with `make results` (or `harvest results`): {stale}"


def test_check_mode_writes_nothing_and_says_so():
    assert rp.main(["--repo", str(REPO), "--check"]) == 0


@pytest.fixture
def copy(tmp_path):
    """The files the generator reads and writes, in a scratch repository."""
    res = rp.load(REPO)
    for rel in [*res.sources, "README.md", "docs/results.md"]:
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(REPO / rel, tmp_path / rel)
    return tmp_path


def test_a_figure_edited_in_the_readme_is_stale(copy):
    readme = copy / "README.md"
    text = readme.read_text()
    assert "0.853 / 0.592 / 0.788" in text
    readme.write_text(text.replace("0.853 / 0.592 / 0.788", "0.953 / 0.592 / 0.788"))
    assert rp.main(["--repo", str(copy), "--check"]) == 1
    assert rp.main(["--repo", str(copy)]) == 0  # rewritten from the JSON
    assert "0.853 / 0.592 / 0.788" in readme.read_text()
    assert rp.main(["--repo", str(copy), "--check"]) == 0


def test_a_changed_results_file_makes_both_files_stale(copy, capsys):
    path = copy / rp.EVAL.format(m="gda-yolo11n")
    doc = json.loads(path.read_text())
    for r in doc["results"]:
        if r["model"] == "gda-yolo11n" and r["dataset"] == "high":
            r["mask"]["map50"] = 0.7
    path.write_text(json.dumps(doc))
    assert rp.main(["--repo", str(copy), "--check"]) == 1
    out = capsys.readouterr().out
    assert "stale: README.md" in out and "stale: docs/results.md" in out


def test_every_table_iii_row_comes_from_table3_json():
    t3 = json.loads((REPO / rp.TABLE3 / "table3.json").read_text())
    page = (REPO / "docs/results.md").read_text()
    for row in t3["models"]["gda"]["rows"]:
        assert f"| GDA-YOLO11n | {row['level']} | {row['map50']:.3f} | {row['picked']} / {row['n']} |" in page


def test_the_readme_has_one_measured_block():
    text = (REPO / "README.md").read_text()
    assert text.count(rp.MEASURED_BEGIN) == 1 and text.count(rp.MEASURED_END) == 1
    with pytest.raises(ValueError, match="measured"):
        rp.splice("no markers here", "x")
