"""Each distribution's version is written once (its package's ``__version__``), Python >= 3.11 is declared
(tomllib, datetime.UTC), the license is Apache-2.0 (LICENSE), and Health reports the service's own version."""

from __future__ import annotations

import sys
import tomllib
import types

import pytest

from harvest_core.config import ServiceConfig
from harvest_core.service import ServiceSpec, service_version
from tests.conftest import REPO

PYPROJECTS = sorted((REPO / "services").glob("*/pyproject.toml"))


def test_every_service_is_checked() -> None:
    assert {p.parent.name for p in PYPROJECTS} >= {"core", "perception", "localiser", "arm", "sim", "record", "bringup"}
    assert (REPO / "LICENSE").read_text().startswith(" " * 30 + "Apache License\n")


@pytest.mark.parametrize("pyproject", PYPROJECTS, ids=lambda p: p.parent.name)
def test_version_from_one_place_python_and_license(pyproject) -> None:
    doc = tomllib.loads(pyproject.read_text())
    project, package = doc["project"], "harvest_" + pyproject.parent.name
    assert "version" not in project and project["dynamic"] == ["version"]
    assert doc["tool"]["setuptools"]["dynamic"]["version"] == {"attr": f"{package}.__version__"}
    init = (pyproject.parent / package / "__init__.py").read_text()
    assert init.count("__version__ = ") == 1
    assert project["requires-python"] == ">=3.11"
    assert project["license"] == "Apache-2.0"


def test_health_reports_the_service_packages_version(monkeypatch: pytest.MonkeyPatch) -> None:
    pkg = types.ModuleType("harvest_fake")
    pkg.__version__ = "9.8.7"
    module = types.ModuleType("harvest_fake.service")

    def run(node, cfg) -> None:
        pass

    run.__module__ = module.__name__
    monkeypatch.setitem(sys.modules, "harvest_fake", pkg)
    monkeypatch.setitem(sys.modules, "harvest_fake.service", module)
    assert service_version(ServiceSpec("fake", "a fake service", ServiceConfig, run)) == "9.8.7"

    from harvest_core.service import ServiceNode

    node = ServiceNode("fake", ServiceConfig(), session=None, version="9.8.7")
    assert node.health().version == "9.8.7"
