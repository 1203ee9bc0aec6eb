"""The committed generated code must match schemas/ (regenerate with `make proto`)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from tests.conftest import REPO

GENERATED = REPO / "services/core/harvest/v1"


def test_generated_code_matches_proto_files(tmp_path: Path):
    protos = sorted(str(p.relative_to(REPO / "schemas")) for p in (REPO / "schemas").rglob("*.proto"))
    subprocess.run(
        [
            sys.executable,
            "-m",
            "grpc_tools.protoc",
            "-I",
            "schemas",
            f"--python_out={tmp_path}",
            f"--pyi_out={tmp_path}",
            *protos,
        ],
        cwd=REPO,
        check=True,
    )
    fresh = {p.name: p.read_bytes() for p in (tmp_path / "harvest/v1").iterdir()}
    committed = {
        p.name: p.read_bytes() for p in GENERATED.iterdir() if p.suffix in (".py", ".pyi") and p.name != "__init__.py"
    }
    assert set(fresh) == set(committed), "generated file set differs: run `make proto`"
    stale = [name for name in fresh if fresh[name] != committed[name]]
    assert not stale, f"stale generated code, run `make proto`: {stale}"


def test_every_message_declares_package_harvest_v1():
    for proto in (REPO / "schemas/harvest/v1").glob("*.proto"):
        assert "package harvest.v1;" in proto.read_text(), proto
