from __future__ import annotations

import json
from dataclasses import dataclass, field

import pytest

from harvest_core.config import ServiceConfig, load_config
from harvest_core.errors import ConfigError
from harvest_core.session import ZenohSettings, build_config


@dataclass
class DemoConfig(ServiceConfig):
    rate_hz: float = 10.0
    names: list[str] = field(default_factory=lambda: ["a"])
    enabled: bool = True
    count: int = 3

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.rate_hz <= 0:
            raise ConfigError("rate_hz", "must be > 0")


def test_precedence_defaults_toml_env_overrides(tmp_path):
    toml = tmp_path / "c.toml"
    toml.write_text('[demo]\nrate_hz = 20.0\ncount = 4\n[demo.zenoh]\nmode = "peer"\n')
    cfg = load_config(DemoConfig, "demo", toml, environ={})
    assert (cfg.rate_hz, cfg.count, cfg.zenoh.mode) == (20.0, 4, "peer")
    env = {"HARVEST_DEMO__RATE_HZ": "30", "HARVEST_DEMO__ZENOH__CONNECT": "tcp/10.0.0.1:7447"}
    cfg = load_config(DemoConfig, "demo", toml, ["count=5", "names=x,y", "enabled=false"], environ=env)
    assert cfg.rate_hz == 30.0 and cfg.count == 5 and cfg.names == ["x", "y"] and cfg.enabled is False
    assert cfg.zenoh.connect == ["tcp/10.0.0.1:7447"]
    cfg = load_config(DemoConfig, "demo", toml, ["rate_hz=40"], environ=env)
    assert cfg.rate_hz == 40.0


@pytest.mark.parametrize(
    "override, field_name",
    [
        ("rate_hz=-1", "rate_hz"),
        ("rate_hz=fast", "rate_hz"),
        ("count=1.5", "count"),
        ("enabled=maybe", "enabled"),
        ("nope=1", "nope"),
        ("zenoh.mode=satellite", "zenoh.mode"),
        ("zenoh.connect=127.0.0.1", "zenoh.connect"),
        ("robot_id=a/b", "robot_id"),
    ],
)
def test_bad_values_name_the_field(override, field_name):
    with pytest.raises(ConfigError) as err:
        load_config(DemoConfig, "demo", None, [override], environ={})
    assert err.value.field == field_name
    assert field_name in str(err.value)


def test_bad_toml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("rate_hz = = 3")
    with pytest.raises(ConfigError, match="--config"):
        load_config(DemoConfig, "demo", bad, environ={})
    with pytest.raises(ConfigError, match="no such file"):
        load_config(DemoConfig, "demo", tmp_path / "missing.toml", environ={})


def test_zenoh_config_builder(tmp_path):
    overlay = tmp_path / "z.json5"
    overlay.write_text('{ "transport": { "shared_memory": { "enabled": false } } }')
    s = ZenohSettings(
        mode="peer",
        connect=["tcp/127.0.0.1:1"],
        listen=["tcp/127.0.0.1:2"],
        config_file=str(overlay),
        overrides=["adminspace/enabled=true"],
    )
    conf = build_config(s)
    assert conf.get_json("mode") == '"peer"'
    assert conf.get_json("scouting/multicast/enabled") == "false"
    assert conf.get_json("transport/shared_memory/enabled") == "false"
    assert conf.get_json("adminspace/enabled") == "true"
    assert "tcp/127.0.0.1:1" in conf.get_json("connect/endpoints")
    with pytest.raises(ConfigError, match="zenoh.overrides"):
        build_config(ZenohSettings(overrides=["no/such/key=1"]))


def test_to_toml_round_trips(tmp_path):
    from harvest_core.config import to_toml

    cfg = load_config(DemoConfig, "demo", None, ["names=x,y", "zenoh.mode=peer"], environ={})
    path = tmp_path / "demo.toml"
    path.write_text(to_toml(cfg, "demo"))
    assert load_config(DemoConfig, "demo", path, environ={}) == cfg


def test_zenoh_config_file_beats_builtin_defaults_and_explicit_values_beat_the_file(tmp_path):
    """`--zenoh-config FILE` lost to the defaults: a TLS router listened on tcp/127.0.0.1:7447 (issue 14)."""
    import json

    from harvest_core.session import router_settings

    f = tmp_path / "client.json5"
    f.write_text(
        '{ mode: "peer", connect: { endpoints: ["tls/robot-pc:7448"] }, scouting: { multicast: { enabled: true } } }'
    )
    conf = build_config(ZenohSettings(config_file=str(f)))
    assert json.loads(conf.get_json("connect/endpoints")) == ["tls/robot-pc:7448"]
    assert json.loads(conf.get_json("mode")) == "peer"
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is True
    explicit = build_config(ZenohSettings(config_file=str(f), mode="router", connect=["tcp/10.0.0.2:7447"]))
    assert json.loads(explicit.get_json("connect/endpoints")) == ["tcp/10.0.0.2:7447"]
    assert json.loads(explicit.get_json("mode")) == "router"
    # without a file, the defaults apply as before
    plain = build_config(ZenohSettings())
    assert json.loads(plain.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]

    r = tmp_path / "router.json5"
    r.write_text('{ mode: "router", listen: { endpoints: ["tcp/127.0.0.1:17448"] } }')
    s = router_settings(None, str(r))
    assert s.listen == [] and json.loads(build_config(s).get_json("listen/endpoints")) == ["tcp/127.0.0.1:17448"]
    assert router_settings(["tcp/127.0.0.1:9"], str(r)).listen == ["tcp/127.0.0.1:9"]
    assert router_settings().listen == ["tcp/127.0.0.1:7447"]


def test_sessions_retry_a_lost_router_every_second_unless_the_file_or_a_flag_says_otherwise(tmp_path):
    import json

    from harvest_core.session import RECONNECT_RETRY

    assert json.loads(build_config(ZenohSettings()).get_json("connect/retry")) == RECONNECT_RETRY
    f = tmp_path / "slow.json5"
    f.write_text("{ connect: { retry: { period_init_ms: 2000, period_max_ms: 8000, period_increase_factor: 2 } } }")
    assert (
        json.loads(build_config(ZenohSettings(config_file=str(f))).get_json("connect/retry"))["period_max_ms"] == 8000
    )
    flag = ZenohSettings(
        overrides=["connect/retry={period_init_ms: 100, period_max_ms: 500, period_increase_factor: 2}"]
    )
    assert json.loads(build_config(flag).get_json("connect/retry"))["period_max_ms"] == 500


def test_command_rate_limit_is_a_valid_router_downsampling_entry():
    """`harvest router --command-rate-limit HZ`: the entry zenoh accepts, refused when not positive."""
    from harvest_core.config import ConfigError
    from harvest_core.session import ZenohSettings, build_config, command_rate_limit_override

    conf = build_config(ZenohSettings(mode="router", connect=[], overrides=[command_rate_limit_override(50)]))
    [entry] = json.loads(conf.get_json("downsampling"))
    freq = {r["key_expr"]: r["freq"] for r in entry["rules"]}
    # the e-stop key too, far above any operator's rate
    assert freq == {"harvest/*/arm/command": 50.0, "harvest/*/arm/reset": 50.0, "harvest/*/arm/estop": 1000.0}
    assert entry["flows"] == ["ingress"]
    assert json.loads(build_config(ZenohSettings(mode="router", connect=[])).get_json("downsampling")) == []
    with pytest.raises(ConfigError, match="command_rate_limit"):
        command_rate_limit_override(0)
