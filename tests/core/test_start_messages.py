"""A service's start is one line at INFO (the config's digest and the fields set; the 40-line dump was at INFO on
every start), the whole config at DEBUG."""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass

from harvest_core.config import ServiceConfig, config_changes, config_summary
from harvest_core.service import ServiceSpec, run_service
from harvest_core.session import ZenohSettings


@dataclass
class QuietConfig(ServiceConfig):
    rate_hz: float = 10.0
    name: str = "a"


def test_the_summary_names_what_differs_from_the_defaults():
    assert config_changes(QuietConfig()) == {}
    assert config_summary(QuietConfig()).endswith("(all defaults)")
    cfg = QuietConfig(rate_hz=5.0, zenoh=ZenohSettings(connect=["tcp/10.0.0.2:7447"]))
    assert config_changes(cfg) == {"rate_hz": 5.0, "zenoh.connect": ["tcp/10.0.0.2:7447"]}
    line = config_summary(cfg)
    assert "rate_hz=5.0" in line and "zenoh.connect=['tcp/10.0.0.2:7447']" in line and "\n" not in line
    assert config_summary(QuietConfig(rate_hz=5.0)) != config_summary(QuietConfig(rate_hz=6.0))  # the digest


def test_a_start_logs_one_info_line_and_the_config_at_debug(router_endpoint, caplog):
    cfg = QuietConfig(robot_id="quiet", name="b", zenoh=ZenohSettings(connect=[router_endpoint]))
    with caplog.at_level(logging.DEBUG, logger="harvest_core.service"):
        run_service(ServiceSpec("quiet", "t", QuietConfig, lambda node, c: None), cfg)
    info = [r for r in caplog.records if r.name == "harvest_core.service" and r.levelno == logging.INFO]
    starts = [r.getMessage() for r in info if r.getMessage().startswith("starting quiet")]
    assert len(starts) == 1 and "\n" not in starts[0] and "name='b'" in starts[0], starts
    assert all("\n" not in r.getMessage() for r in info)
    [dump] = [
        r.getMessage() for r in caplog.records if r.levelno == logging.DEBUG and "quiet config:" in r.getMessage()
    ]
    assert json.loads(dump.split("\n", 1)[1])["name"] == "b"
