"""`harvest run <service>` has a flag per typed config field (generated, not written by hand), plus aliases."""

from __future__ import annotations

import argparse
import tomllib
from dataclasses import dataclass, field

import pytest

from harvest_core.cli import main
from harvest_core.config import ServiceConfig, add_config_arguments, config_fields, load_config, overrides_from_flags
from harvest_core.errors import ConfigError


@dataclass
class Inner:
    gain: float = 0.5
    names: tuple[str, ...] = ("a", "b")


@dataclass
class Demo(ServiceConfig):
    rate_hz: float = 10.0
    enabled: bool = False
    inner: Inner = field(default_factory=Inner)


def test_every_leaf_field_gets_a_flag_and_flags_become_overrides() -> None:
    assert [p for p, _, _ in config_fields(Demo)] == [
        "robot_id",
        "log_level",
        "health_period_s",
        "router_wait_s",
        "rate_hz",
        "enabled",
        "inner.gain",
        "inner.names",
    ]  # fmt: skip  (zenoh has its own flags)
    p = argparse.ArgumentParser()
    add_config_arguments(p, Demo, {"rate": "rate_hz"})
    args = p.parse_args(["--rate", "20", "--enabled", "true", "--inner.gain", "0.25", "--inner.names", "x,y,z"])
    overrides = overrides_from_flags(args)
    assert overrides == ["enabled=true", "inner.gain=0.25", "inner.names=x,y,z", "rate_hz=20"]
    cfg = load_config(Demo, "demo", overrides=overrides, environ={})
    assert (cfg.rate_hz, cfg.enabled, cfg.inner.gain, cfg.inner.names) == (20.0, True, 0.25, ("x", "y", "z"))


def test_a_bad_flag_value_is_a_config_error_naming_the_field() -> None:
    p = argparse.ArgumentParser()
    add_config_arguments(p, Demo)
    overrides = overrides_from_flags(p.parse_args(["--inner.gain", "fast"]))
    with pytest.raises(ConfigError, match="config field 'inner.gain': expected float"):
        load_config(Demo, "demo", overrides=overrides, environ={})
    with pytest.raises(ConfigError, match="'nope'"):
        add_config_arguments(argparse.ArgumentParser(), Demo, {"x": "nope"})


def test_harvest_run_flags_reach_the_service_config(capsys: pytest.CaptureFixture[str]) -> None:
    pytest.importorskip("harvest_localiser.service")
    argv = ["run", "localiser", "--strategy", "paper", "--ttl-s", "1.5", "--localisation.paper.hole-search-px", "7"]
    assert main([*argv, "--print-config"]) == 0
    cfg = tomllib.loads(capsys.readouterr().out)["localiser"]
    assert (cfg["ttl_s"], cfg["localisation"]["depth_strategy"], cfg["localisation"]["paper"]["hole_search_px"]) == (
        1.5,
        "paper",
        7,
    )
