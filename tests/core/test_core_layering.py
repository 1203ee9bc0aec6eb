"""harvest_core is the ground floor: it imports no other harvest package; what it needs from one is passed in."""

from __future__ import annotations

import ast

import pytest

from harvest_core import logs
from harvest_core.errors import ConfigError
from tests.conftest import REPO

ABOVE = ("harvest_bringup", "harvest_sim", "harvest_arm", "harvest_perception", "harvest_localiser")
ABOVE += ("harvest_record", "harvest_camera", "harvest_harvester")


def _imported(path) -> set[str]:
    names: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.add(node.module.split(".")[0])
        elif isinstance(node, ast.Call) and getattr(node.func, "id", "") == "files" and node.args:
            arg = node.args[0]
            if isinstance(arg, ast.Constant) and isinstance(arg.value, str):
                names.add(arg.value.split(".")[0])  # importlib.resources.files("pkg")
    return names


def test_core_imports_no_package_above_it():
    bad = {
        str(p.relative_to(REPO)): sorted(_imported(p) & set(ABOVE))
        for p in sorted((REPO / "services/core/harvest_core").rglob("*.py"))
    }
    assert {k: v for k, v in bad.items() if v} == {}


def test_the_default_manifest_is_the_one_registered(tmp_path, monkeypatch):
    monkeypatch.setattr(logs, "_default_manifest", None)
    with pytest.raises(ConfigError, match="no default manifest"):
        logs.log_dir_of(None)
    manifest = tmp_path / "m.toml"
    manifest.write_text('[launch]\nlog_dir = "somewhere/logs"\n')
    logs.set_default_manifest(manifest)
    assert logs.log_dir_of(None) == logs.Path("somewhere/logs")
