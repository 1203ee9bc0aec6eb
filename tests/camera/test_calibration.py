"""Hand-eye and intrinsics calibration: the solver on exact and noisy synthetic poses, the TOML write-back,
and the whole procedure in the MuJoCo cell against the simulator's camera mount (2 mm / 0.5 deg)."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest

from harvest_camera.calibration.handeye import METHODS, error_to, solve
from harvest_camera.calibration.writeback import TABLE, quaternion_xyzw, write_hand_eye
from harvest_camera.errors import CameraError

MOUNT = np.array([[0.0, -1.0, 0.0, 0.065], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.045], [0.0, 0.0, 0.0, 1.0]])


def _rot(rng, max_deg: float) -> np.ndarray:
    import cv2

    return cv2.Rodrigues(np.radians(rng.uniform(-max_deg, max_deg, 3)))[0]


def _views(n: int, noise_mm: float = 0.0, noise_deg: float = 0.0, seed: int = 0):
    rng = np.random.default_rng(seed)
    t_base_board = np.eye(4)
    t_base_board[:3, 3] = (0.9, 0.0, 0.8)
    hands, boards = [], []
    for _ in range(n):
        h = np.eye(4)
        h[:3, :3] = _rot(rng, 30) @ np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])
        h[:3, 3] = (0.45, 0.0, 0.75) + rng.uniform(-0.1, 0.1, 3)
        b = np.linalg.inv(h @ MOUNT) @ t_base_board
        b[:3, :3] = _rot(rng, noise_deg) @ b[:3, :3] if noise_deg else b[:3, :3]
        b[:3, 3] += rng.normal(0, noise_mm * 1e-3, 3)
        hands.append(h)
        boards.append(b)
    return hands, boards


def test_every_method_recovers_an_exact_mount() -> None:
    sols = solve(*_views(10))
    assert {s.method for s in sols} == set(METHODS)
    for s in sols:
        mm, deg = error_to(s.t_hand_camera, MOUNT)
        assert mm < 1e-3 and deg < 1e-4, s.method
        assert s.residual_mm < 1e-3


def test_noise_shows_in_the_residual_and_best_comes_first() -> None:
    sols = solve(*_views(15, noise_mm=0.5, noise_deg=0.05, seed=1))
    assert sols[0].residual_mm <= sols[-1].residual_mm
    mm, deg = error_to(sols[0].t_hand_camera, MOUNT)
    assert mm < 2.0 and deg < 0.5
    assert 0.1 < sols[0].residual_mm < 3.0


def test_too_few_views_is_an_error() -> None:
    with pytest.raises(CameraError, match=">= 3 views"):
        solve(*_views(2))


def test_write_back_replaces_only_the_hand_eye_table(tmp_path) -> None:
    from tests.conftest import REPO

    cfg = tmp_path / "localiser.toml"
    original = (REPO / "deploy" / "config" / "localiser.toml").read_text()
    cfg.write_text(original)
    x = MOUNT.copy()
    x[:3, 3] += (0.001, -0.002, 0.0005)
    write_hand_eye(cfg, x, "test run\nsecond line")
    tree = tomllib.loads(cfg.read_text())
    he = tree["localiser"]["localisation"]["hand_eye"]
    assert np.allclose(he["translation_m"], x[:3, 3]) and np.allclose(he["quaternion_xyzw"], quaternion_xyzw(x[:3, :3]))
    assert np.allclose(he["quaternion_xyzw"], (0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)))
    assert (
        tree["localiser"]["localisation"]["workspace"]
        == tomllib.loads(original)["localiser"]["localisation"]["workspace"]
    )
    kept = [line for line in original.splitlines() if "translation_m" not in line and "quaternion_xyzw" not in line]
    assert all(line in cfg.read_text().splitlines() for line in kept)
    # the localiser loads it and builds the same transform
    from harvest_core.config import load_config
    from harvest_localiser.config import LocaliserConfig

    loaded = load_config(LocaliserConfig, "localiser", cfg)
    assert np.allclose(loaded.localisation.hand_eye.t_hand_camera, x, atol=1e-6)
    # a new file gets the table alone
    fresh = write_hand_eye(tmp_path / "new.toml", x)
    assert TABLE in fresh.read_text()


@pytest.mark.slow
def test_sim_hand_eye_within_2mm_and_half_a_degree(tmp_path) -> None:
    pytest.importorskip("mujoco")
    from harvest_camera.calibration.sim import calibrate_in_sim
    from harvest_core.robot import T_HAND_CAMERA

    result = calibrate_in_sim()
    assert np.allclose(result.truth, T_HAND_CAMERA, atol=1e-9)  # the scene's mount is the sim's mount
    assert result.views_used >= 8
    assert result.reprojection_px < 0.5
    for s in result.solutions:
        mm, deg = error_to(s.t_hand_camera, result.truth)
        assert mm < 2.0 and deg < 0.5, f"{s.method}: {mm:.3f} mm {deg:.4f} deg"
    assert result.best.residual_mm < 1.0


@pytest.mark.slow
def test_sim_intrinsics_recover_the_camera_matrix() -> None:
    pytest.importorskip("mujoco")
    from harvest_camera.calibration.board import CharucoSpec
    from harvest_camera.calibration.intrinsics import calibrate_intrinsics
    from harvest_camera.calibration.sim import PosePlan, render_views

    views = render_views(PosePlan(n_poses=20, tilt_deg=30.0, distance_m=(0.3, 0.45), seed=3))
    res = calibrate_intrinsics(views.images, CharucoSpec())
    i, k = res.intrinsics, views.k
    assert res.rms_px < 0.5
    assert abs(i.fx - k[0, 0]) / k[0, 0] < 0.01 and abs(i.fy - k[1, 1]) / k[1, 1] < 0.01
    assert abs(i.cx - k[0, 2]) < 3.0 and abs(i.cy - k[1, 2]) < 3.0
    # The simulator's camera has no distortion: the fitted model must move no pixel of the central image by
    # more than half a pixel (the coefficients alone are ill-conditioned where the board never reached).
    import cv2

    grid = np.stack(np.meshgrid(np.linspace(0.2, 0.8, 9) * i.width, np.linspace(0.2, 0.8, 9) * i.height), -1)
    pts = grid.reshape(-1, 1, 2).astype(np.float64)
    kk = np.array([[i.fx, 0, i.cx], [0, i.fy, i.cy], [0, 0, 1]])
    und = cv2.undistortPoints(pts, kk, np.array(i.distortion), P=kk)
    assert np.abs(und - pts).max() < 0.5


@pytest.mark.slow
def test_recorded_views_give_the_same_answer_from_joint_angles(tmp_path) -> None:
    """The robot path: images + joint states on disk, FK by the localiser's pinocchio model, same solver."""
    pytest.importorskip("mujoco")
    import json

    from harvest_camera.calibration.sim import PosePlan, calibrate_in_sim, render_views
    from harvest_camera.calibration.views import calibrate_from_folder

    plan = PosePlan(n_poses=10, seed=1)
    sim = calibrate_in_sim(plan, save_views=str(tmp_path))
    from_files = calibrate_from_folder(tmp_path)
    assert from_files.views_used == sim.views_used
    np.testing.assert_allclose(from_files.best.t_hand_camera, sim.best.t_hand_camera, atol=1e-6)
    views = render_views(plan)  # the same poses: rewrite every view's pose as joint angles
    for i, q in zip(views.indices, views.qs, strict=True):
        (tmp_path / f"view_{i:02d}.json").write_text(json.dumps({"q": q.tolist()}))
    from_q = calibrate_from_folder(tmp_path)
    mm, deg = error_to(from_q.best.t_hand_camera, sim.truth)
    assert mm < 2.0 and deg < 0.5
    np.testing.assert_allclose(from_q.best.t_hand_camera, sim.best.t_hand_camera, atol=1e-5)
