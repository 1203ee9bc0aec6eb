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


BUF = REPO / "tools/buf/node_modules/.bin/buf"
RELEASE = REPO / "schemas/releases/harvest-v1-0.2.0.binpb"


def _buf(*args: str) -> subprocess.CompletedProcess:
    if not BUF.exists():
        import pytest

        pytest.skip("buf not installed: npm ci --prefix tools/buf")
    return subprocess.run([str(BUF), *args], cwd=REPO, capture_output=True, text=True, timeout=120)


def test_the_contract_passes_buf_lint_and_keeps_the_release_wire_and_json():
    lint = _buf("lint")
    assert lint.returncode == 0, lint.stdout + lint.stderr
    breaking = _buf("breaking", "--against", str(RELEASE.relative_to(REPO)))
    assert breaking.returncode == 0, breaking.stdout + breaking.stderr


def test_buf_breaking_catches_a_renumbered_field(tmp_path: Path):
    import shutil

    shutil.copytree(REPO / "schemas", tmp_path / "schemas", ignore=shutil.ignore_patterns("releases"))
    proto = tmp_path / "schemas/harvest/v1/targets.proto"
    proto.write_text(proto.read_text().replace("Vector3 point_base_m = 5;", "Vector3 point_base_m = 12;"))
    _buf("--version")  # skips without buf
    out = subprocess.run(
        [str(BUF), "breaking", str(tmp_path / "schemas"), "--against", str(RELEASE)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode != 0 and "point_base_m" in out.stdout, out.stdout + out.stderr
