"""A bad config fails at start with a message naming the field."""

from __future__ import annotations

import numpy as np
import pytest

from harvest_core.config import load_config
from harvest_core.errors import ConfigError
from harvest_localiser.config import LocaliserConfig


def load(*overrides: str) -> LocaliserConfig:
    return load_config(LocaliserConfig, "localiser", overrides=list(overrides), environ={})


def test_defaults_follow_the_conventions() -> None:
    cfg = load()
    t = cfg.localisation.hand_eye.t_hand_camera
    rz90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    assert np.allclose(t[:3, :3], rz90) and np.allclose(t[:3, 3], [0.065, 0.0, 0.045])
    assert cfg.localisation.depth_strategy == "robust"


@pytest.mark.parametrize(
    "override, field",
    [
        ("localisation.depth_strategy=median", "localisation.depth_strategy"),
        ("localisation.hand_eye.quaternion_xyzw=[0, 0, 0, 2]", "localisation.hand_eye.quaternion_xyzw"),
        ("localisation.hand_eye.translation_m=[0.065, 0]", "localisation.hand_eye.translation_m"),
        ("localisation.workspace.max_m=[0.1, 0.8, 1.4]", "localisation.workspace.max_m"),
        ("localisation.robust.fruit_radius_max_m=0.01", "localisation.robust.fruit_radius_min_m"),
        ("ttl_s=0", "ttl_s"),
        ("joint_window_s=-1", "joint_window_s"),
        ("frame_cache_size=0", "frame_cache_size"),
        ("localisation.bogus=1", "localisation.bogus"),
    ],
)
def test_bad_values_name_their_field(override: str, field: str) -> None:
    with pytest.raises(ConfigError) as exc:
        load(override)
    assert exc.value.field == field


def test_a_rotated_hand_eye_transform_is_read_as_x_y_z_w(tmp_path) -> None:
    toml = tmp_path / "localiser.toml"
    toml.write_text(
        "[localiser.localisation.hand_eye]\nquaternion_xyzw = [0.0, 0.0, 0.7071067811865476, 0.7071067811865476]\n"
    )
    cfg = load_config(LocaliserConfig, "localiser", toml, environ={})
    r = cfg.localisation.hand_eye.t_hand_camera[:3, :3]
    assert r @ np.array([1.0, 0.0, 0.0]) == pytest.approx([0.0, 1.0, 0.0])  # 90 deg about z
