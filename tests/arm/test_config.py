import pytest

from harvest_arm.config import ArmConfig
from harvest_core.config import load_config
from harvest_core.errors import ConfigError


def test_defaults_are_the_paper_primitive():
    import math

    c = ArmConfig()
    assert c.tcp_rpy_rad == (-math.pi, -math.pi / 2, 0.0)
    assert c.approach_offset_m == 0.02
    assert c.backend == "sim"


@pytest.mark.parametrize(
    "override, field",
    [
        ("velocity_fraction=0", "velocity_fraction"),
        ("backend=ur5", "backend"),
        ("basket_drop_m=[0.3,0.1]", "basket_drop_m"),
        ("workspace_min_m=[1,0,0]", "workspace_max_m"),
        ("gripper=serial", "serial_port"),
        ("deadman_ms=-1", "deadman_ms"),
        ("busy_policy=drop", "busy_policy"),
        ("home_q_rad=[0,0,0]", "home_q_rad"),
        ("nonsense=1", "nonsense"),
    ],
)
def test_bad_values_name_the_field(override, field):
    with pytest.raises(ConfigError) as exc:
        load_config(ArmConfig, "arm", None, [override], environ={})
    assert exc.value.field == field


def test_franka_backend_needs_an_address():
    with pytest.raises(ConfigError, match="franka_ip"):
        ArmConfig(backend="franka")
