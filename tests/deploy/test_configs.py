"""deploy/config/<service>.toml (from `harvest run <service> --print-config`) load as the service's defaults."""

from __future__ import annotations

import pytest

from harvest_core.cli import discover_services
from harvest_core.config import load_config
from tests.conftest import REPO

CONFIGS = sorted((REPO / "deploy/config").glob("*.toml"))


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_example_config_is_valid_and_current(path):
    spec = discover_services()[path.stem]
    assert load_config(spec.config_type, spec.name, path, environ={}) == load_config(
        spec.config_type, spec.name, environ={}
    )
