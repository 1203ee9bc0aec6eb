import math

import numpy as np
import pinocchio as pin
import pytest

from harvest_arm.config import ArmConfig
from harvest_arm.errors import IKError, UnreachableError
from harvest_arm.kinematics import TCP_OFFSET_M, rpy_matrix
from harvest_arm.safety import WorkspaceBox


def test_paper_orientation_points_the_approach_axis_along_base_x(paper_rotation):
    # docs/conventions.md: TCP z (approach) along base +x, TCP x up (base +z).
    np.testing.assert_allclose(paper_rotation[:, 2], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(paper_rotation[:, 0], [0, 0, 1], atol=1e-12)


def test_tcp_is_hand_plus_offset_and_matches_urdf_tcp_frame(kin):
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = rng.uniform(kin.q_low, kin.q_high)
        hand = kin.frame_pose(q, "panda_hand")
        expected = hand @ np.block([[np.eye(3), np.array([[0], [0], [TCP_OFFSET_M]])], [np.zeros((1, 3)), 1]])
        np.testing.assert_allclose(kin.fk(q), expected, atol=1e-12)
        np.testing.assert_allclose(kin.fk(q), kin.frame_pose(q, "panda_hand_tcp"), atol=1e-12)


def _paper_orientation_configuration(kin, rotation, q):
    """Rotate q (orientation-only DLS) until the TCP has ``rotation``: its position is then reachable with the
    paper orientation by construction."""
    for _ in range(300):
        m = kin.fk(q)
        e = pin.log3(rotation @ m[:3, :3].T)
        if np.linalg.norm(e) < 1e-10:
            return q
        jac = pin.computeFrameJacobian(kin.model, kin.data, q, kin.tcp_frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        jr = jac[3:]
        q = np.clip(q + jr.T @ np.linalg.solve(jr @ jr.T + 1e-6 * np.eye(3), e), kin.q_low, kin.q_high)
    return None


HARVEST_REGION = WorkspaceBox.from_bounds([0.40, -0.45, 0.30], [0.90, 0.45, 0.90])  # in front of the robot
WHOLE_BOX = WorkspaceBox.from_bounds(ArmConfig().workspace_min_m, ArmConfig().workspace_max_m)


def _reachable_targets(kin, rotation, n, seed, box):
    """TCP positions of random configurations with the paper orientation, inside ``box``."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        q = _paper_orientation_configuration(kin, rotation, rng.uniform(kin.q_low, kin.q_high))
        if q is not None and box.contains(kin.tcp_position(q)):
            out.append(kin.tcp_position(q))
    return out


HOME_SEED = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 3.14, 0.785])


def test_ik_reaches_200_random_reachable_targets_within_1mm(kin, paper_rotation):
    home_seed = HOME_SEED
    targets = _reachable_targets(kin, paper_rotation, 200, seed=1, box=HARVEST_REGION)
    worst_mm, worst_deg = 0.0, 0.0
    for p in targets:
        r = kin.ik(p, paper_rotation, home_seed)
        t = kin.fk(r.q)
        worst_mm = max(worst_mm, 1000 * float(np.linalg.norm(t[:3, 3] - p)))
        worst_deg = max(worst_deg, math.degrees(np.linalg.norm(pin.log3(paper_rotation @ t[:3, :3].T))))
        assert np.all(r.q >= kin.q_low - 1e-12) and np.all(r.q <= kin.q_high + 1e-12)
    assert worst_mm < 1.0
    assert worst_deg < 0.1


def test_ik_over_the_whole_workspace_box_fails_only_at_the_envelope_edge(kin, paper_rotation):
    # Near the base or low down the paper orientation drives joint 6 to its limit; the few targets IK then
    # misses are refused as unreachable (the safe direction), never answered with a wrong configuration.
    targets = _reachable_targets(kin, paper_rotation, 200, seed=2, box=WHOLE_BOX)
    solved = 0
    for p in targets:
        try:
            r = kin.ik(p, paper_rotation, HOME_SEED)
        except UnreachableError:
            continue
        assert np.linalg.norm(kin.tcp_position(r.q) - p) < 1e-3
        solved += 1
    assert solved >= 196


def test_ik_honours_a_configured_orientation(kin):
    rng = np.random.default_rng(2)
    for _ in range(30):
        q_true = rng.uniform(kin.q_low, kin.q_high)
        t = kin.fk(q_true)
        r = kin.ik(t[:3, 3], t[:3, :3], seed=None)
        np.testing.assert_allclose(kin.fk(r.q)[:3, 3], t[:3, 3], atol=1e-3)


@pytest.mark.parametrize("p", [[1.2, 0.0, 0.4], [0.0, 0.0, 1.6], [-0.9, 0.5, 0.3]])
def test_targets_beyond_reach_are_refused_at_once(kin, paper_rotation, p):
    with pytest.raises(UnreachableError, match="beyond the Panda's reach"):
        kin.ik(p, paper_rotation)


def test_target_inside_reach_but_not_with_the_fixed_orientation_is_unreachable(kin):
    # Approach pointing down at a point inside the base column: within the reach sphere, no joint solution.
    down = rpy_matrix(math.pi, 0.0, 0.0)
    with pytest.raises(UnreachableError, match="not reachable within the joint limits"):
        kin.ik([0.0, 0.0, 0.05], down)


def test_unreachable_is_an_ik_error_and_names_the_target(kin, paper_rotation):
    with pytest.raises(IKError, match=r"\[1.2, 0.0, 0.4\]"):
        kin.ik([1.2, 0.0, 0.4], paper_rotation)


def test_ik_rejects_non_finite_targets(kin, paper_rotation):
    with pytest.raises(IKError, match="non-finite"):
        kin.ik([math.nan, 0.0, 0.5], paper_rotation)
