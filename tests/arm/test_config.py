import numpy as np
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


def test_robot_model_defaults_to_the_backends_robot_and_is_validated():
    assert ArmConfig().model == "panda" and ArmConfig().robot_model == ""
    assert ArmConfig(backend="franka", franka_ip="172.16.0.2").model == "fr3"
    assert ArmConfig(robot_model="fr3").model == "fr3"  # the simulator planning within the FR3's limits
    with pytest.raises(ConfigError, match="robot_model") as exc:
        ArmConfig(robot_model="ur5")
    assert exc.value.field == "robot_model"
    with pytest.raises(ConfigError, match="Franka Research 3"):  # pylibfranka 0.21 cannot drive a FER
        ArmConfig(backend="franka", franka_ip="172.16.0.2", robot_model="panda")


def test_the_arm_plans_within_the_robot_models_limits():
    from harvest_arm.limits import JointLimits
    from harvest_arm.primitive import HarvestPrimitive
    from harvest_core.robot import FR3_LIMITS

    class NoRobot:
        watchdog = None

    prim = HarvestPrimitive(ArmConfig(robot_model="fr3"), NoRobot())
    np.testing.assert_array_equal(prim.hard_limits.q_min, FR3_LIMITS.q_min)
    assert np.all(prim.limits.v_max <= FR3_LIMITS.v_max) and np.all(prim.limits.j_max <= FR3_LIMITS.j_max)
    # the basket of the default cell: the Panda's plan turns joint 1 past the FR3's range, the FR3's does not
    panda = HarvestPrimitive(ArmConfig(), NoRobot()).plan_pick(np.array([0.6, 0.05, 0.55]))
    fr3 = prim.plan_pick(np.array([0.6, 0.05, 0.55]), q_start=prim.home_q)
    assert panda.q_basket[0] < FR3_LIMITS.q_min[0]
    lim = JointLimits.for_model("fr3")
    for q in (prim.home_q, fr3.q_pre_grasp, fr3.q_basket, *fr3.approach.positions):
        assert np.all(q >= lim.q_min) and np.all(q <= lim.q_max)


def test_a_written_out_default_config_follows_its_backend():
    """The example deploy/config/arm.toml once pinned robot_model = "panda" (the resolved default): the same file with
    backend = "franka" was refused. The default stays empty: the backend's robot."""
    from harvest_core.config import to_toml

    text = to_toml(ArmConfig(), "arm")
    assert 'robot_model = ""' in text
