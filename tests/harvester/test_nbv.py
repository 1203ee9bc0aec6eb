"""The harvester's looking state with the next-best-view planner (harvest_harvester.nbv), with plain arrays: a
rendered depth image of a fruit behind a leaf, a fake reach for the arm's IK, the fake arm of test_core."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harvest.v1 import arm_pb2, harvester_pb2, views_pb2
from harvest_core.camera import PinholeCamera
from harvest_core.errors import ConfigError
from harvest_harvester.config import HarvesterConfig, NbvLookConfig
from harvest_harvester.core import Harvester
from harvest_harvester.machine import State
from harvest_harvester.nbv.exposure import DepthView, predicted_exposure
from harvest_harvester.nbv.fusion import ViewEstimate
from harvest_harvester.nbv.planner import ViewPlanner, fuse_estimates
from harvest_harvester.nbv.views import look_at
from tests.harvester.fake_arm import HOME_Q, FakeArm, FakeFruit
from tests.helpers import wait_until

H = harvester_pb2
CAM = PinholeCamera.from_hfov(160, 120, 65.0)
FRUIT_C = np.array([0.75, 0.05, 0.55])
FRUIT_R = 0.035
CAM0 = np.array([0.35, 0.05, 0.55])


def _render(t_base_camera: np.ndarray, leaf_centre: np.ndarray, leaf_normal: np.ndarray, leaf_r: float) -> np.ndarray:
    """Planar depth (m, 0 = nothing) of the fruit and one leaf disc."""
    v, u = np.mgrid[0 : CAM.height, 0 : CAM.width]
    d_cam = np.stack([(u - CAM.cx) / CAM.fx, (v - CAM.cy) / CAM.fy, np.ones(u.shape)], axis=-1)
    d = d_cam @ t_base_camera[:3, :3].T
    o = t_base_camera[:3, 3]
    oc = o - FRUIT_C
    a = np.einsum("...i,...i", d, d)
    b = 2 * np.einsum("...i,i", d, oc)
    disc = b * b - 4 * a * (oc @ oc - FRUIT_R**2)
    t_s = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
    t_fruit = np.where((disc >= 0) & (t_s > 0), t_s, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_l = ((leaf_centre - o) @ leaf_normal) / (d @ leaf_normal)
    p = o + t_l[..., None] * d
    t_leaf = np.where((np.linalg.norm(p - leaf_centre, axis=-1) <= leaf_r) & (t_l > 0) & np.isfinite(t_l), t_l, np.inf)
    t = np.minimum(t_fruit, t_leaf)
    return np.where(np.isfinite(t), t, 0.0)


def first_view() -> DepthView:
    t_cam = look_at(CAM0, FRUIT_C)
    axis = (FRUIT_C - CAM0) / np.linalg.norm(FRUIT_C - CAM0)
    side = np.cross(axis, [0, 0, 1.0])
    side /= np.linalg.norm(side)
    leaf = FRUIT_C - (FRUIT_R + 0.04) * axis + 0.02 * side  # a leaf in front, to one side: most of the fruit hidden
    return DepthView(_render(t_cam, leaf, -axis, 0.03), CAM, t_cam)


class Reach:
    """The arm's IK, faked: a candidate turned to negative yaw is out of reach; the others' joints turn the base
    a little (the fake arm sees the fruit while |q[0]| < 0.2)."""

    def __init__(self) -> None:
        self.given: list[np.ndarray] = []

    def __call__(self, cand):
        if cand.yaw_deg < 0:
            return "IK: out of reach (test)"
        q = HOME_Q + np.array([math.radians(cand.yaw_deg) / 10, 0, 0, 0, 0, math.radians(cand.pitch_deg) / 10, 0])
        self.given.append(q)
        return q


def test_the_planner_chooses_reachable_views_that_see_more_of_the_fruit():
    dv = first_view()
    reach = Reach()
    planner = ViewPlanner(NbvLookConfig(), reach)
    first = predicted_exposure(dv, FRUIT_C, FRUIT_R, CAM0)
    cands, chosen = planner.plan(dv, FRUIT_C, FRUIT_R, 2)
    assert len(cands) == 16  # two angles, eight compass directions
    assert len(chosen) == 2
    assert all(c.q is not None and c.yaw_deg >= 0 for c in chosen)
    assert all(c.refused.startswith("IK") for c in cands if c.yaw_deg < 0 and c.refused)
    assert chosen[0].exposure >= chosen[1].exposure
    assert chosen[0].exposure > first + 0.2, (first, chosen[0].exposure)
    assert planner.inside(FRUIT_C) and not planner.inside(np.array([2.0, 0.0, 0.5]))


def test_fusion_of_observations_leaves_out_the_view_that_disagrees():
    good = [ViewEstimate(v, FRUIT_C + 0.002 * v, FRUIT_R, 0.2, 0.9) for v in range(2)]
    wrong = ViewEstimate(2, FRUIT_C + np.array([0.0, 0.08, 0.0]), FRUIT_R, 0.1, 0.9)
    fused = fuse_estimates([*good, wrong, ViewEstimate(3, FRUIT_C, 0.0, None, 0.5)], agree_m=0.025)
    assert fused is not None and fused.views_used == (0, 1) and fused.views_left_out == (2,)
    assert fuse_estimates([ViewEstimate(0, FRUIT_C, 0.0, None, 0.5)], 0.025) is None


class DepthArm(FakeArm):
    """The fake arm with a camera: the fruit is behind a leaf (occlusion 0.8) from home and clear (0.1) from
    anywhere else; every targets message's frame has the home view's depth image."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.watching: list[bool] = []
        self.dv = first_view()

    def watch_frames(self, on: bool) -> None:
        self.watching.append(on)

    def depth_view(self, msg):
        return self.dv

    def newest_targets(self):
        msg = super().newest_targets()
        at_home = np.allclose(self.q, HOME_Q)
        for t in msg.targets if msg is not None else ():
            t.occlusion_estimate = 0.8 if at_home else 0.1
        return msg


def cfg(**kw) -> HarvesterConfig:
    base = dict(
        robot_id="fake", views=3, empty_view_s=0.1, target_timeout_s=0.3, move_timeout_s=5.0, pick_timeout_s=10.0
    )
    base.update(kw)
    return HarvesterConfig(**base)


def start() -> H.HarvesterControlRequest:
    return H.HarvesterControlRequest(action=H.HARVESTER_ACTION_START, mode=H.HARVEST_MODE_ONE, requested_by="test")


def test_looking_plans_next_best_views_moves_there_fuses_and_says_so():
    arm = DepthArm([FakeFruit(tuple(FRUIT_C), occlusion=0.8)])
    reach = Reach()
    decisions: list[views_pb2.ViewDecision] = []
    progress: list[H.HarvesterProgress] = []
    h = Harvester(
        cfg(), arm, progress.append, planner=lambda: ViewPlanner(NbvLookConfig(), reach), on_decision=decisions.append
    )
    assert h.control(start()).accepted
    wait_until(lambda: h.state is State.DONE, timeout=20, what=f"done (is {h.state.value})")
    assert arm.fruits[0].picked
    looking = [p.last_transition.reason for p in progress if p.last_transition.to_state == H.HARVESTER_STATE_LOOKING]
    assert any("planning views (occluded)" in r for r in looking), looking
    # the arm was sent to the first chosen view: joints the IK gave, not a fixed offset
    moves = [np.array(c.joint_position_rad) for c in arm.sent if c.type == arm_pb2.ARM_COMMAND_MOVE_JOINTS]
    assert moves and any(np.allclose(moves[0], q) for q in reach.given)
    assert arm.watching == [True, False]  # frames only during the run
    planned, done = decisions
    assert planned.phase == views_pb2.VIEW_PHASE_PLANNED and done.phase == views_pb2.VIEW_PHASE_DONE
    assert len(planned.candidates) == 16 and sum(c.chosen for c in planned.candidates) == 2
    assert any(c.refused for c in planned.candidates)
    assert planned.header.robot_id == "fake" and planned.reason == "occluded"
    # clear from the first extra view: the look stops there (two views), the views are fused
    assert [v.outcome for v in done.views] == ["seen", "seen"]
    assert done.fused and list(done.fused_views) == [0, 1] and done.look_s > 0
    assert abs(done.views[1].occlusion_estimate - 0.1) < 1e-6
    harvest = next(c for c in arm.sent if c.type == arm_pb2.ARM_COMMAND_HARVEST)
    c = harvest.target.centre_base_m
    assert np.allclose([c.x, c.y, c.z], FRUIT_C)


@pytest.mark.parametrize("why", ["no_planner", "factory_fails", "no_depth"])
def test_without_the_planner_or_a_depth_image_the_looks_take_the_fixed_offsets(why, caplog):
    arm = (
        DepthArm([FakeFruit(tuple(FRUIT_C), occlusion=0.8)])
        if why != "no_depth"
        else FakeArm([FakeFruit(tuple(FRUIT_C), occlusion=0.8)])
    )
    decisions: list = []

    def fails():
        raise ImportError("No module named 'harvest_arm' (test)")

    planner = {"no_planner": None, "factory_fails": fails, "no_depth": lambda: ViewPlanner(NbvLookConfig(), Reach())}[
        why
    ]
    h = Harvester(cfg(), arm, planner=planner, on_decision=decisions.append)
    assert h.control(start()).accepted
    wait_until(lambda: h.state is State.DONE, timeout=20, what=f"done (is {h.state.value})")
    assert arm.fruits[0].picked and decisions == []
    offset = np.asarray(h.cfg.look_offsets[0].home_offset_rad)
    moves = [np.array(c.joint_position_rad) for c in arm.sent if c.type == arm_pb2.ARM_COMMAND_MOVE_JOINTS]
    assert moves and np.allclose(moves[0], HOME_Q + offset)
    if why == "factory_fails":
        assert "planner unavailable" in caplog.text


def test_the_planner_can_be_switched_off_and_its_settings_are_checked():
    arm = DepthArm([FakeFruit(tuple(FRUIT_C), occlusion=0.8)])
    decisions: list = []
    h = Harvester(
        cfg(nbv=NbvLookConfig(planner=False)),
        arm,
        planner=lambda: ViewPlanner(NbvLookConfig(), Reach()),
        on_decision=decisions.append,
    )
    h.control(start())
    wait_until(lambda: h.state is State.DONE, timeout=20, what="done")
    assert decisions == [] and arm.watching == []
    for bad, field in (
        (dict(angles_deg=[]), "nbv.angles_deg"),
        (dict(angles_deg=[95.0]), "nbv.angles_deg"),
        (dict(min_standoff_m=0.6), "nbv.max_standoff_m"),
        (dict(agree_m=0.0), "nbv.agree_m"),
        (dict(camera_id="a/b"), "nbv.camera_id"),
    ):
        with pytest.raises(ConfigError, match=field):
            cfg(nbv=NbvLookConfig(**bad))


class UnsureArm(DepthArm):
    """From home the fruit is clear but its detection unsure (score 0.3); from anywhere else sure (0.9)."""

    def newest_targets(self):
        msg = FakeArm.newest_targets(self)
        at_home = np.allclose(self.q, HOME_Q)
        for t in msg.targets if msg is not None else ():
            t.occlusion_estimate, t.score = 0.1, 0.3 if at_home else 0.9
        return msg


def test_a_fruit_whose_target_scores_low_is_looked_at_too():
    """As the experiment's look did (look_reason): a low score (or quality) is a reason to look, not occlusion only."""
    arm = UnsureArm([FakeFruit(tuple(FRUIT_C), occlusion=0.1)])
    decisions: list[views_pb2.ViewDecision] = []
    h = Harvester(cfg(), arm, planner=lambda: ViewPlanner(NbvLookConfig(), Reach()), on_decision=decisions.append)
    assert h.control(start()).accepted
    wait_until(lambda: h.state is State.DONE, timeout=20, what=f"done (is {h.state.value})")
    assert arm.fruits[0].picked
    assert [d.reason for d in decisions] == ["low_score", "low_score"]
    assert [v.outcome for v in decisions[-1].views] == ["seen", "seen"]  # sure from the first extra view: stops
    assert h.picks and h.picks[0].look_s > 0
    # with the thresholds at 0 the same fruit is picked from home without a look
    arm2 = UnsureArm([FakeFruit(tuple(FRUIT_C), occlusion=0.1)])
    quiet: list = []
    h2 = Harvester(
        cfg(nbv=NbvLookConfig(min_score=0.0, min_quality=0.0)),
        arm2,
        planner=lambda: ViewPlanner(NbvLookConfig(), Reach()),
        on_decision=quiet.append,
    )
    assert h2.control(start()).accepted
    wait_until(lambda: h2.state is State.DONE, timeout=20, what="done")
    assert arm2.fruits[0].picked and quiet == []


class HiddenArm(DepthArm):
    """The fruit gives no target from home (hidden); from any view it is seen, clear."""

    def newest_targets(self):
        msg = FakeArm.newest_targets(self)
        if msg is not None and np.allclose(self.q, HOME_Q):
            del msg.targets[:]
        for t in msg.targets if msg is not None else ():
            t.occlusion_estimate = 0.1
        return msg


def test_an_empty_view_looks_around_the_canopy_and_picks_the_fruit_from_where_it_saw_it():
    arm = HiddenArm([FakeFruit(tuple(FRUIT_C), occlusion=0.1)])
    reach = Reach()
    decisions: list[views_pb2.ViewDecision] = []
    h = Harvester(cfg(), arm, planner=lambda: ViewPlanner(NbvLookConfig(), reach), on_decision=decisions.append)
    assert h.control(start()).accepted
    wait_until(lambda: h.state is State.DONE, timeout=20, what=f"done (is {h.state.value})")
    assert arm.fruits[0].picked
    planned, done = decisions
    assert planned.reason == done.reason == "missing" and planned.expectation_is_prior
    assert [v.outcome for v in done.views] == ["no_target", "seen"] and done.source_view == 1
    # the HARVEST left while the arm stood at the view that saw the fruit (the home view never did)
    kinds = [c.type for c in arm.sent]
    k = kinds.index(arm_pb2.ARM_COMMAND_HARVEST)
    assert kinds[k - 1] == arm_pb2.ARM_COMMAND_MOVE_JOINTS
    assert any(np.allclose(arm.sent[k - 1].joint_position_rad, q) for q in reach.given)
    # switched off: the empty view is only empty, the run is done with nothing picked
    arm2 = HiddenArm([FakeFruit(tuple(FRUIT_C), occlusion=0.1)])
    h2 = Harvester(
        cfg(nbv=NbvLookConfig(look_missing=False)), arm2, planner=lambda: ViewPlanner(NbvLookConfig(), Reach())
    )
    assert h2.control(start()).accepted
    wait_until(lambda: h2.state is State.DONE, timeout=20, what="done")
    assert not arm2.fruits[0].picked and arm_pb2.ARM_COMMAND_MOVE_JOINTS not in [c.type for c in arm2.sent]
