"""The README's links and paths lead somewhere in the repository, and it names no path of one machine."""

from __future__ import annotations

import re

from tests.conftest import REPO

README = (REPO / "README.md").read_text()


def test_every_link_and_image_is_a_file_of_the_repository() -> None:
    links = [t for t in re.findall(r"\]\(([^)#\s]+)", README) if "://" not in t]
    assert len(links) > 10
    missing = [t for t in links if not (REPO / t).exists()]
    assert not missing, missing


def test_backticked_repository_paths_exist() -> None:
    paths = {
        p
        for p in re.findall(r"`([\w.-]+/[\w./@-]+)`", README)
        if p.split("/")[0] in {"docs", "services", "deploy", "requirements", "scripts", "tests", "tools", ".ci"}
    }
    assert "requirements/train.txt" in paths
    missing = sorted(p for p in paths if not (REPO / p.rstrip("/")).exists())
    assert not missing, missing


def test_no_machine_paths() -> None:
    assert not re.search(r"(?<![\w./])/(work|root|home|tmp)/", README)
    # the one path outside the clone is described where it is used
    for line in README.splitlines():
        if "../" in line:
            assert "beside the clone" in line, line
