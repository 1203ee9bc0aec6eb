"""Ranges, choices and vectors declared on config fields (Annotated) are checked by harvest_core.config: the
error names the field (its dotted path when loaded), the bad value and what is allowed."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated

import pytest

from harvest_core.config import (
    FRACTION,
    POSITIVE,
    Check,
    Checked,
    OneOf,
    Range,
    ServiceConfig,
    Vec,
    check_fields,
    field_rules,
    load_config,
)
from harvest_core.errors import ConfigError

MODES = ("fast", "slow")


def _even(n: int) -> bool:
    return n % 2 == 0


@dataclass
class Inner(Checked):
    gain: Annotated[float, Range(ge=0.05, le=10)] = 1.0
    xyz: Annotated[tuple[float, float, float], Vec(3)] = (0.0, 0.0, 1.0)


@dataclass
class Rules(ServiceConfig):
    rate_hz: Annotated[float, POSITIVE] = 10.0
    share: Annotated[float, FRACTION] = 0.5
    mode: Annotated[str, OneOf(MODES)] = "fast"
    levels: Annotated[list[str], OneOf(("low", "high"), lower=True)] = field(default_factory=list)
    pair: Annotated[int, Check(_even, "an even number")] = 2
    seed: Annotated[tuple[float, ...], Vec(2, empty=True)] = ()
    inner: Inner = field(default_factory=Inner)


@pytest.mark.parametrize(
    "override, path, text",
    [
        ("rate_hz=0", "rate_hz", "0.0 must be > 0"),
        ("share=1.5", "share", "1.5 must be in (0, 1]"),
        ("mode=medium", "mode", "'medium' must be one of fast, slow"),
        ("levels=low,mid", "levels", "'mid' must be one of low, high"),
        ("pair=3", "pair", "3 must be an even number"),
        ("seed=[1,2,3]", "seed", "expected 2 finite numbers"),
        ("inner.gain=0.01", "inner.gain", "0.01 must be in [0.05, 10]"),
        ("inner.xyz=[1,2]", "inner.xyz", "expected 3 finite numbers"),
        ("log_level=loud", "log_level", "'loud' must be one of DEBUG, INFO, WARNING, ERROR"),
    ],
)
def test_a_declared_rule_names_the_field_the_value_and_what_is_allowed(override, path, text):
    with pytest.raises(ConfigError) as err:
        load_config(Rules, "rules", None, [override], environ={})
    assert err.value.field == path
    assert str(err.value).startswith(f"config field '{path}': {text}")


def test_rules_normalise_what_they_accept():
    cfg = Rules(levels=["LOW", "high"], seed=[1, 2], log_level="debug", inner=Inner(xyz=[1, 2, 3]))
    assert cfg.levels == ["low", "high"] and cfg.seed == (1.0, 2.0) and cfg.log_level == "DEBUG"
    assert cfg.inner.xyz == (1.0, 2.0, 3.0)
    assert Rules().seed == ()  # Vec(empty=True): none given


def test_a_range_refuses_booleans_and_nan():
    with pytest.raises(ConfigError, match="True must be a number > 0"):
        Rules(rate_hz=True)
    with pytest.raises(ConfigError, match="nan must be > 0"):
        Rules(rate_hz=float("nan"))


def test_a_table_its_owner_checks_carries_the_owner_path():
    @dataclass
    class Pose:
        name: Annotated[str, Check(bool, "a name")] = "home"

    with pytest.raises(ConfigError) as err:
        check_fields(Pose(name=""), "poses[2].")
    assert err.value.field == "poses[2].name"


def test_the_rules_are_readable():
    rules = field_rules(Rules)
    assert rules["rate_hz"] == (POSITIVE,) and "inner" not in rules
    assert Range(ge=1, le=9).allowed() == "in [1, 9]" and Range(gt=0, lt=0.9).allowed() == "in (0, 0.9)"
    assert Range(ge=3).allowed() == ">= 3" and Range(le=5).allowed() == "<= 5"


def test_every_service_config_builds_its_defaults():
    """The declared rules accept every service's own defaults (what `--print-config` prints)."""
    from harvest_arm.config import ArmConfig
    from harvest_camera.config import CameraConfig
    from harvest_harvester.config import HarvesterConfig
    from harvest_localiser.config import LocaliserConfig
    from harvest_perception.config import PerceptionConfig
    from harvest_record.config import BridgeConfig

    for cls in (ArmConfig, CameraConfig, HarvesterConfig, LocaliserConfig, PerceptionConfig, BridgeConfig):
        assert field_rules(cls), cls
        cls()
