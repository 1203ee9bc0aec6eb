"""The product speaks of what it is and does: no history of how the work was organised in its code, docs or
tests (issue 34). Zenoh sessions are fine; "session 3" or "phase 2" as history is not."""

from __future__ import annotations

import re
import subprocess

import pytest

from tests.conftest import REPO

HISTORY = r"session [0-9]|this session|phase [0-9]"
PATHS = ["services", "docs", "tests", "README.md", "CHANGELOG.md", "CONTRIBUTING.md"]


def _tracked(paths: list[str]) -> list[str]:
    try:
        out = subprocess.run(["git", "ls-files", "--", *paths], cwd=REPO, capture_output=True, text=True, check=True)
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return [p for p in out.stdout.splitlines() if p.endswith((".py", ".md", ".toml", ".txt", ".json5", ".yaml"))]


def test_no_history_words_in_the_product():
    pattern = re.compile(HISTORY, re.IGNORECASE)
    hits = []
    for rel in _tracked(PATHS):
        if rel == "tests/core/test_product_words.py":
            continue
        text = (REPO / rel).read_text(encoding="utf-8", errors="replace")
        hits += [f"{rel}:{n}: {line.strip()}" for n, line in enumerate(text.splitlines(), 1) if pattern.search(line)]
    assert not hits, "history words in the product (say what it does, not how the work went):\n" + "\n".join(hits)
