"""deploy/config/<service>.toml (from `harvest run <service> --print-config`) load as the service's defaults."""

from __future__ import annotations

import pytest

from harvest_core.cli import discover_services
from harvest_core.config import load_config
from tests.conftest import REPO

CONFIGS = sorted((REPO / "deploy/config").glob("*.toml"))


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_example_config_is_valid_and_current(path):
    from harvest_core.config import to_toml

    spec = discover_services()[path.stem]
    defaults = load_config(spec.config_type, spec.name, environ={})
    assert load_config(spec.config_type, spec.name, path, environ={}) == defaults
    # every field written out, as --print-config writes it: a field added later is in the example too
    assert path.read_text() == to_toml(defaults, spec.name), f"regenerate: harvest run {spec.name} --print-config"


UNITS = sorted((REPO / "deploy/systemd").glob("*.service"))


def _exec_start(unit) -> list[str]:
    import shlex

    [line] = [ln for ln in unit.read_text().splitlines() if ln.startswith("ExecStart=")]
    return shlex.split(line.removeprefix("ExecStart="))


@pytest.mark.parametrize("unit", UNITS, ids=[u.stem for u in UNITS])
def test_systemd_unit_is_valid(unit, tmp_path):
    """`systemd-analyze verify` accepts the unit as written, once its paths point into this checkout."""
    import shutil
    import subprocess

    from tests.conftest import HARVEST

    if shutil.which("systemd-analyze") is None:
        pytest.skip("systemd-analyze is not installed")
    name = unit.name.replace("@.service", "@perception.service")
    text = unit.read_text().replace("/opt/harvest/bin/harvest", HARVEST)
    (tmp_path / name).write_text(text)
    r = subprocess.run(["systemd-analyze", "verify", "--man=no", str(tmp_path / name)], capture_output=True,
                       text=True, timeout=60)  # fmt: skip
    problems = [ln for ln in (r.stdout + r.stderr).splitlines() if name in ln or "harvest" in ln]
    assert r.returncode == 0 and not problems, r.stdout + r.stderr


@pytest.mark.parametrize("service", [p.stem for p in CONFIGS])
def test_service_unit_command_runs_as_written(service, tmp_path):
    """harvest@.service's ExecStart for each service, with its /etc/harvest config from deploy/config: the command
    line parses and the config validates (`--print-config` stops before joining the network)."""
    import subprocess

    from tests.conftest import HARVEST, subprocess_env

    argv = _exec_start(REPO / "deploy/systemd/harvest@.service")
    argv = [a.replace("%i", service) for a in argv]
    argv[0] = HARVEST
    argv = [str(REPO / "deploy/config" / f"{service}.toml") if a == f"/etc/harvest/{service}.toml" else a for a in argv]
    r = subprocess.run([*argv, "--print-config"], capture_output=True, text=True, timeout=120, env=subprocess_env())
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"[{service}]" in r.stdout


def test_router_unit_command_parses():
    from harvest_core.cli import build_parser

    argv = _exec_start(REPO / "deploy/systemd/harvest-router.service")
    assert argv[0].endswith("/harvest") and argv[1] == "router"
    args = build_parser().parse_args(argv[1:])
    assert args.zenoh_config == "/etc/harvest/router.json5" and args.listen == ["tcp/0.0.0.0:7447"]
