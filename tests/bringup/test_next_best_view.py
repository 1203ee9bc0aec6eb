"""Next-best-view, the pure parts (docs/next-best-view.md): view candidates and their reachability, the exposure
a depth image predicts against a ray-traced scene (a sphere behind a leaf disc), the fusion of views, the
thresholds that decide to look again, and the typed config."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from harvest.v1 import targets_pb2
from harvest_bringup.trial_config import DemoConfig, NbvConfig
from harvest_core.camera import PinholeCamera
from harvest_core.errors import ConfigError
from harvest_core.robot import T_HAND_CAMERA
from harvest_harvester.nbv.exposure import DepthView, predicted_exposure, sphere_samples
from harvest_harvester.nbv.fusion import ViewEstimate, fuse
from harvest_harvester.nbv.look import look_reason
from harvest_harvester.nbv.views import (
    ViewCandidate,
    angle_between_deg,
    candidates_around,
    choose_views,
    look_at,
    t_tcp_camera,
)

CAM = PinholeCamera.from_hfov(160, 120, 65.0)
FRUIT_C = np.array([0.75, 0.05, 0.55])
FRUIT_R = 0.035


# ---- a tiny ray tracer: the test's ground truth ---------------------------------------------------------------
def _rays(t_base_camera: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    v, u = np.mgrid[0 : CAM.height, 0 : CAM.width]
    d_cam = np.stack([(u - CAM.cx) / CAM.fx, (v - CAM.cy) / CAM.fy, np.ones(u.shape)], axis=-1)
    d = d_cam @ t_base_camera[:3, :3].T
    return t_base_camera[:3, 3], d, d_cam[..., 2]  # origin, unnormalised base-frame dirs (z_cam = 1)


def _hit_sphere(o, d, c, r) -> np.ndarray:
    oc = o - c
    a = np.einsum("...i,...i", d, d)
    b = 2 * np.einsum("...i,i", d, oc)
    disc = b * b - 4 * a * (oc @ oc - r * r)
    t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
    return np.where((disc >= 0) & (t > 0), t, np.inf)


def _hit_disc(o, d, centre, normal, radius) -> np.ndarray:
    denom = d @ normal
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((centre - o) @ normal) / denom
    p = o + t[..., None] * d
    inside = np.linalg.norm(p - centre, axis=-1) <= radius
    return np.where(inside & (t > 0) & np.isfinite(t), t, np.inf)


def _render(t_base_camera, leaves) -> tuple[np.ndarray, float]:
    """Planar depth (m, 0 = nothing) and the fruit's true visible share from this camera."""
    o, d, _ = _rays(t_base_camera)
    t_fruit = _hit_sphere(o, d, FRUIT_C, FRUIT_R)
    t_leaf = np.full(t_fruit.shape, np.inf)
    for centre, normal, radius in leaves:
        t_leaf = np.minimum(t_leaf, _hit_disc(o, d, centre, normal, radius))
    t = np.minimum(t_fruit, t_leaf)
    depth = np.where(np.isfinite(t), t, 0.0)  # z_cam of the direction is 1: t is the planar depth
    amodal = np.isfinite(t_fruit)
    visible = amodal & (t_fruit <= t_leaf)
    return depth, float(visible.sum() / amodal.sum())


def _leaf_in_front(cam_pos) -> list:
    """A 3 cm leaf disc 4 cm in front of the fruit, facing the camera, 2 cm to the side: ~60 % occlusion."""
    axis = (FRUIT_C - cam_pos) / np.linalg.norm(FRUIT_C - cam_pos)
    side = np.cross(axis, [0, 0, 1.0])
    side /= np.linalg.norm(side)
    return [(FRUIT_C - (FRUIT_R + 0.04) * axis + 0.02 * side, -axis, 0.03)]


HOME_CAM = np.array([0.40, 0.0, 0.62])


@pytest.fixture(scope="module")
def scene():
    t0 = look_at(HOME_CAM, FRUIT_C)
    leaves = _leaf_in_front(HOME_CAM)
    depth, visible = _render(t0, leaves)
    return t0, leaves, DepthView(depth, CAM, t0), visible


# ---- exposure ------------------------------------------------------------------------------------------------
def test_sphere_samples_lie_on_the_sphere_and_cover_it_evenly():
    pts, normals = sphere_samples(FRUIT_C, FRUIT_R, 500)
    assert np.allclose(np.linalg.norm(pts - FRUIT_C, axis=1), FRUIT_R)
    assert np.allclose(pts, FRUIT_C + FRUIT_R * normals)
    assert np.abs(normals.mean(axis=0)).max() < 0.01  # no side favoured


def test_the_first_view_predicts_its_own_exposure(scene):
    t0, _, dv, visible = scene
    assert 0.15 < visible < 0.6, "the scene must occlude the fruit substantially"
    assert predicted_exposure(dv, FRUIT_C, FRUIT_R, HOME_CAM) == pytest.approx(visible, abs=0.07)


def test_an_unoccluded_scene_predicts_full_exposure_from_anywhere():
    t0 = look_at(HOME_CAM, FRUIT_C)
    depth, visible = _render(t0, [])
    assert visible == 1.0
    dv = DepthView(depth, CAM, t0)
    for cand in candidates_around(FRUIT_C, HOME_CAM, 0.35, [30.0]):
        assert predicted_exposure(dv, FRUIT_C, FRUIT_R, cand.camera_position_m) > 0.97


def test_predicted_exposure_ranks_the_views_as_the_rendered_truth(scene):
    """Each candidate's prediction (from the first view's depth only) against the visible share the tracer
    renders from the candidate itself: close, and the view it calls best is among the truly best."""
    _, leaves, dv, visible0 = scene
    cands = candidates_around(FRUIT_C, HOME_CAM, float(np.linalg.norm(FRUIT_C - HOME_CAM)), [25.0, 40.0])
    pred = np.array([predicted_exposure(dv, FRUIT_C, FRUIT_R, c.camera_position_m) for c in cands])
    truth = np.array([_render(c.t_base_camera, leaves)[1] for c in cands])
    assert np.median(np.abs(pred - truth)) < 0.1
    assert truth[int(np.argmax(pred))] >= np.sort(truth)[-3] - 1e-9
    assert truth[int(np.argmax(pred))] > visible0 + 0.3, "the best predicted view must see much more"
    assert np.corrcoef(pred, truth)[0, 1] > 0.8


def test_the_depth_view_checks_its_shape():
    with pytest.raises(ValueError, match="does not match"):
        DepthView(np.zeros((10, 10)), CAM, np.eye(4))


# ---- candidates ----------------------------------------------------------------------------------------------
def test_look_at_is_an_upright_optical_frame_through_the_target():
    t = look_at(HOME_CAM, FRUIT_C)
    r = t[:3, :3]
    assert np.allclose(r.T @ r, np.eye(3)) and np.linalg.det(r) == pytest.approx(1.0)
    z = (FRUIT_C - HOME_CAM) / np.linalg.norm(FRUIT_C - HOME_CAM)
    assert np.allclose(r[:, 2], z)
    assert r[:, 1] @ [0, 0, 1.0] < 0 and abs(r[:, 0] @ [0, 0, 1.0]) < 1e-12  # image up is world up, no roll
    p = CAM.project((np.linalg.inv(t) @ np.append(FRUIT_C, 1))[:3])
    assert np.allclose(p, [CAM.cx, CAM.cy])


def test_the_paper_home_camera_is_upright_as_the_hand_eye_mounts_it():
    """The paper orientation (TCP x up, approach +x) with the default hand-eye: the same frame look_at gives."""
    from harvest_core.robot import PAPER_RPY_RAD
    from harvest_core.transforms import rpy_matrix

    t_tcp = np.eye(4)
    t_tcp[:3, :3] = rpy_matrix(*PAPER_RPY_RAD)
    t_cam = t_tcp @ t_tcp_camera(T_HAND_CAMERA)
    ahead = t_cam[:3, 3] + t_cam[:3, 2]
    assert np.allclose(t_cam[:3, :3], look_at(t_cam[:3, 3], ahead)[:3, :3], atol=1e-9)


def test_candidates_keep_the_standoff_and_turn_by_their_angle():
    cands = candidates_around(FRUIT_C, HOME_CAM, 0.3, [25.0, 40.0])
    assert len(cands) == 16
    v0 = FRUIT_C - HOME_CAM
    for c in cands:
        assert np.linalg.norm(c.camera_position_m - FRUIT_C) == pytest.approx(0.3)
        assert angle_between_deg(c.direction, v0) == pytest.approx(math.hypot(c.yaw_deg, c.pitch_deg), abs=1.0)
        assert np.allclose(c.t_base_tcp @ t_tcp_camera(), c.t_base_camera)
    up = next(c for c in cands if c.pitch_deg == 25.0 and c.yaw_deg == 0.0)
    assert up.camera_position_m[2] > HOME_CAM[2], "a positive pitch looks down from above"


def test_choose_views_orders_by_exposure_keeps_reachable_and_separated():
    cands = candidates_around(FRUIT_C, HOME_CAM, 0.3, [25.0, 40.0])
    score = {id(c): (c.yaw_deg + 100) / 200 for c in cands}  # prefers large yaw
    refused = {id(c) for c in cands if c.yaw_deg == 40.0 and c.pitch_deg == 0.0}
    asked: list[ViewCandidate] = []

    def reach(c):
        asked.append(c)
        return "IK: unreachable" if id(c) in refused else np.zeros(7)

    chosen = choose_views(cands, 2, lambda c: score[id(c)], reach, FRUIT_C - HOME_CAM, 15.0)
    assert len(chosen) == 2 and all(c.q is not None for c in chosen)
    assert [c.exposure for c in chosen] == sorted((c.exposure for c in chosen), reverse=True)
    assert all(not c.refused for c in chosen) and any(c.refused for c in asked)
    assert angle_between_deg(chosen[0].direction, chosen[1].direction) >= 15.0
    assert len(asked) < len(cands), "reachability is checked only as far as needed"
    assert all(c.exposure is not None for c in cands)


@pytest.mark.slow
def test_panda_reach_solves_views_the_arm_can_take_and_refuses_others():
    from harvest_core.robot import HOME_SEED_RAD
    from harvest_harvester.nbv.views import PandaReach

    reach = PandaReach((0.05, -0.75, 0.15), (0.90, 0.60, 1.00), np.array(HOME_SEED_RAD), ik_restarts=2)
    cands = candidates_around(FRUIT_C, HOME_CAM, 0.3, [25.0])
    ok = [c for c in cands if not isinstance(reach(c), str)]
    assert len(ok) >= 4, "most gentle views in front of the robot are reachable"
    c = ok[0]
    q = reach(c)
    assert np.allclose(reach.kin.fk(q), c.t_base_tcp, atol=1e-3)  # type: ignore[attr-defined]
    far = candidates_around(np.array([1.5, 0.0, 0.5]), np.array([1.1, 0.0, 0.5]), 0.3, [25.0])[0]
    assert "outside the workspace box" in reach(far)


# ---- fusion --------------------------------------------------------------------------------------------------
def _est(view, centre, occ=0.2, quality=0.8, radius=0.035):
    return ViewEstimate(view, np.asarray(centre, float), radius, occ, quality)


def test_fusion_weights_the_clearer_views_and_leaves_out_the_outlier():
    c = np.array([0.7, 0.0, 0.5])
    ests = [
        _est(0, c + [0.012, 0, 0], occ=0.7, quality=0.4, radius=0.030),
        _est(1, c + [0.001, 0.002, 0], occ=0.1, quality=0.9, radius=0.036),
        _est(2, c + [-0.002, 0, 0.001], occ=0.2, quality=0.85, radius=0.035),
        _est(3, c + [0.0, 0.09, 0.0], occ=0.0, quality=0.95),  # a leaf fitted as a fruit, 9 cm away
    ]
    f = fuse(ests, agree_m=0.025)
    assert f.views_used == (0, 1, 2) and f.views_left_out == (3,)
    assert f.source_view == 1
    assert np.linalg.norm(f.centre_m - c) < 0.004, "the occluded view's 12 mm error is weighted down"
    assert 0.033 < f.radius_m < 0.036
    assert 0 < f.spread_m < 0.012


def test_fusion_of_one_view_is_that_view():
    f = fuse([_est(2, [0.6, 0.1, 0.4], occ=None)])
    assert f.views_used == (2,) and f.source_view == 2 and f.spread_m == 0.0
    assert np.allclose(f.centre_m, [0.6, 0.1, 0.4])
    with pytest.raises(ValueError):
        fuse([])


def test_a_view_weight_falls_with_occlusion():
    assert _est(0, [0, 0, 0], occ=0.1).weight > _est(0, [0, 0, 0], occ=0.6).weight > 0


# ---- the decision and the config -----------------------------------------------------------------------------
def test_look_reason_names_each_threshold():
    cfg = NbvConfig(min_score=0.5, min_quality=0.4, max_occlusion=0.5)

    def tg(score=0.9, quality=0.8, occ=0.1):
        return targets_pb2.PickingTarget(score=score, quality=quality, occlusion_estimate=occ)

    assert look_reason(None, cfg) == "missing"
    assert look_reason(tg(score=0.3), cfg) == "low_score"
    assert look_reason(tg(quality=0.2), cfg) == "low_quality"
    assert look_reason(tg(occ=0.6), cfg) == "occluded"
    assert look_reason(tg(occ=-1.0), cfg) is None  # unknown occlusion alone is no reason
    assert look_reason(tg(), cfg) is None


def test_views_is_validated_naming_the_field():
    with pytest.raises(ConfigError, match="views"):
        DemoConfig(views=0)


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"max_occlusion": 1.5}, "nbv.max_occlusion"),
        ({"angles_deg": ()}, "nbv.angles_deg"),
        ({"angles_deg": (95.0,)}, "nbv.angles_deg"),
        ({"min_standoff_m": 0.6, "max_standoff_m": 0.5}, "nbv.max_standoff_m"),
        ({"view_timeout_s": 0.0}, "nbv.view_timeout_s"),
    ],
)
def test_nbv_config_names_the_bad_field(kw, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        NbvConfig(**kw)


def test_views_flag_and_nbv_fields_come_from_the_typed_config():
    from harvest_core.config import load_config

    cfg = load_config(DemoConfig, "demo", None, ["views=3", "nbv.angles_deg=20,35", "nbv.max_occlusion=0.4"])
    assert cfg.views == 3 and cfg.nbv.angles_deg == (20.0, 35.0) and cfg.nbv.max_occlusion == 0.4
    assert DemoConfig().views == 1, "one view is the paper's protocol and the default"
    assert math.isclose(NbvConfig().max_occlusion, 0.5)


# ---- from views to the pick's target, and the record -----------------------------------------------------------
def _targets(seq: int, stamp_ns: int, centre, occ: float, quality: float, instance: int):
    msg = targets_pb2.PickingTargets(ttl_ns=2_000_000_000)
    msg.header.seq, msg.header.stamp_ns = seq, stamp_ns
    t = msg.targets.add(instance_id=instance, quality=quality, occlusion_estimate=occ, score=1.0, fruit_radius_m=0.03)
    t.centre_base_m.x, t.centre_base_m.y, t.centre_base_m.z = centre
    msg.camera_pose_base.position.x = 0.3 + seq  # tells the views apart
    return msg


def _vec3(v):
    return np.array([v.x, v.y, v.z])


def test_records_keep_the_views_and_the_summary_gives_the_look_time():
    from harvest_bringup.records import TrialRecord, timing_split, to_markdown

    rec = TrialRecord(0, 100, "high", 0.6, "oracle", "oracle", "picked", None, "", "", picked=True, wall_s=20.0)
    rec.views_taken, rec.look_reason, rec.target_view, rec.fused_views, rec.look_s = 2, "occluded", 1, [0, 1], 3.5
    rec.views = [{"view": 0, "occlusion_estimate": 0.6}, {"view": 1, "occlusion_estimate": 0.01}]
    back = TrialRecord.from_dict(json.loads(rec.to_json()))
    assert back == rec
    old = TrialRecord.from_dict({k: v for k, v in json.loads(rec.to_json()).items() if "view" not in k})
    assert old.views_taken == 1 and old.views == [] and old.target_view is None  # records from before --views
    plain = TrialRecord(1, 101, "zero", 0.0, "oracle", "oracle", "picked", None, "", "", picked=True, wall_s=12.0)
    timing = timing_split([rec, plain])
    assert timing["looked"] == 1 and timing["look_s"] == 3.5 and timing["views_per_look"] == 2.0
    assert "Looked again (next-best-view) in 1 trials" in to_markdown([], [rec, plain], timing)
    assert "looked" not in timing_split([plain])


def test_a_missing_target_is_expected_on_the_optical_axis_behind_the_canopy():
    from harvest_harvester.nbv.look import prior_centre

    t0 = look_at(HOME_CAM, FRUIT_C)
    wall = np.full((CAM.height, CAM.width), 0.5)
    wall[:5] = 0.0  # holes do not count
    c = prior_centre(DepthView(wall, CAM, t0), 0.04)
    axis = t0[:3, 2]
    assert np.allclose(c, HOME_CAM + 0.54 * axis, atol=2e-3)


def test_the_decision_message_carries_candidates_views_and_fusion():
    from harvest.v1 import views_pb2
    from harvest_harvester.nbv.decision import decision_message

    cands = candidates_around(FRUIT_C, HOME_CAM, 0.3, [25.0])
    for k, c in enumerate(cands):
        c.exposure = k / 10
    cands[3].refused = "IK: unreachable"
    chosen = [cands[7], cands[5]]
    rec0 = {"view": 0, "outcome": "seen", "occlusion_estimate": 0.66, "score": 0.9, "predicted_exposure": 0.4,
            "centre_base_m": [0.75, 0.05, 0.55], "radius_m": 0.035, "true_occlusion": None}  # fmt: skip
    rec1 = {"view": 1, "outcome": "seen", "occlusion_estimate": 0.02, "score": 0.97, "move_s": 1.5,
            "centre_base_m": [0.751, 0.05, 0.55], "radius_m": 0.034, "true_occlusion": 0.01}  # fmt: skip
    rec2 = {"view": 2, "outcome": "move_failed", "detail": "FAILURE_UNREACHABLE"}
    first = look_at(HOME_CAM, FRUIT_C)
    kw = dict(robot="panda0", trial=12, stamp_ns=5_000, reason="occluded", expected_centre_m=FRUIT_C,
              expected_radius_m=0.035, prior=False, candidates=cands, chosen=chosen)  # fmt: skip
    planned = decision_message(**kw, views=[(rec0, first)])
    assert planned.phase == views_pb2.VIEW_PHASE_PLANNED and not planned.fused and planned.source_view == -1
    assert planned.header.seq == planned.trial == 12 and planned.header.stamp_ns == 5_000
    assert [c.chosen for c in planned.candidates] == [k in (5, 7) for k in range(8)]
    assert planned.candidates[3].refused == "IK: unreachable"
    assert planned.candidates[4].predicted_exposure == pytest.approx(0.4)
    p = planned.candidates[7].camera_pose_base
    assert [p.position.x, p.position.y, p.position.z] == pytest.approx(cands[7].camera_position_m)
    q = (p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w)
    from harvest_core.transforms import matrix_from_quat_xyzw

    assert np.allclose(matrix_from_quat_xyzw(q), cands[7].t_base_camera[:3, :3], atol=1e-6)
    done = decision_message(
        **kw, views=[(rec0, first), (rec1, chosen[0].t_base_camera), (rec2, chosen[1].t_base_camera)], done=True,
        fused_centre_m=np.array([0.7508, 0.05, 0.55]), fused_radius_m=0.0342, source_view=1, fused_views=[0, 1],
        spread_mm=0.4, look_s=3.2,
    )  # fmt: skip
    assert done.phase == views_pb2.VIEW_PHASE_DONE and done.fused and done.source_view == 1
    assert list(done.fused_views) == [0, 1] and done.fusion_spread_mm == pytest.approx(0.4)
    assert [v.outcome for v in done.views] == ["seen", "seen", "move_failed"]
    assert done.views[0].true_occlusion == -1.0 and done.views[1].true_occlusion == pytest.approx(0.01)
    assert not done.views[2].HasField("centre_base_m") and done.views[2].occlusion_estimate == -1.0
    assert done.views[1].centre_base_m.x == pytest.approx(0.751)
    assert views_pb2.ViewDecision.FromString(done.SerializeToString()) == done


def test_the_trial_records_the_views_of_the_harvesters_decision():
    """The experiment no longer looks itself: a trial's views come from the harvester's ViewDecision (the last one
    done), with the chosen candidates' turns, and the simulator's occlusion of the frame taken from each view."""
    import threading

    from harvest.v1 import perception_pb2
    from harvest_bringup.experiment import HarvestExperiment, _BySeq
    from harvest_bringup.records import TrialRecord
    from harvest_harvester.nbv.decision import decision_message

    cands = candidates_around(FRUIT_C, HOME_CAM, 0.3, [25.0])
    for k, c in enumerate(cands):
        c.exposure = k / 10
    chosen = [cands[7]]
    first = look_at(HOME_CAM, FRUIT_C)
    rec0 = {"view": 0, "outcome": "seen", "occlusion_estimate": 0.66, "score": 0.9, "predicted_exposure": 0.4,
            "centre_base_m": [0.75, 0.05, 0.55], "radius_m": 0.035}  # fmt: skip
    rec1 = {"view": 1, "outcome": "seen", "occlusion_estimate": 0.02, "score": 0.97, "move_s": 1.5,
            "centre_base_m": [0.751, 0.05, 0.55], "radius_m": 0.034, "predicted_exposure": 0.7}  # fmt: skip
    kw = dict(robot="panda0", trial=3, stamp_ns=5_000, reason="occluded", expected_centre_m=FRUIT_C,
              expected_radius_m=0.035, prior=False, candidates=cands, chosen=chosen)  # fmt: skip
    planned = decision_message(**kw, views=[(rec0, first)])
    done = decision_message(
        **kw, views=[(rec0, first), (rec1, chosen[0].t_base_camera)], done=True,
        fused_centre_m=np.array([0.7508, 0.05, 0.55]), fused_radius_m=0.0342, source_view=1, fused_views=[0, 1],
        spread_mm=0.4, look_s=3.2,
    )  # fmt: skip
    exp = object.__new__(HarvestExperiment)
    exp._targets_lock, exp._truth = threading.Lock(), _BySeq()
    exp._targets_hist = []
    for seq, t_cam, occ in ((10, first, 0.63), (11, chosen[0].t_base_camera, 0.004)):
        m = targets_pb2.PickingTargets()
        m.header.seq = seq
        m.camera_pose_base.position.x, m.camera_pose_base.position.y, m.camera_pose_base.position.z = t_cam[:3, 3]
        exp._targets_hist.append(m)
        truth = perception_pb2.InstanceMasks()
        truth.header.seq = seq
        truth.instances.add(instance_id=0, occlusion_ratio=occ)
        exp._truth.put(type("Item", (), {"message": truth})())
    rec = TrialRecord(0, 100, "high", 0.6, "model", "", "", None, "", "")
    exp._record_look(rec, [planned, done])
    assert rec.look_reason == "occluded" and rec.views_taken == 2 and rec.target_view == 1
    assert rec.fused_views == [0, 1] and rec.fusion_spread_mm == pytest.approx(0.4) and rec.look_s == pytest.approx(3.2)
    v0, v1 = rec.views
    assert v0["candidates"] == len(cands) == 8 and v0["occlusion_estimate"] == pytest.approx(0.66)
    assert [v1["yaw_deg"], v1["pitch_deg"]] == pytest.approx([cands[7].yaw_deg, cands[7].pitch_deg], abs=0.01)
    assert v1["move_s"] == pytest.approx(1.5) and v1["predicted_exposure"] == pytest.approx(0.7)
    assert v0["true_occlusion"] == pytest.approx(0.63) and v1["true_occlusion"] == pytest.approx(0.004)
    plain = TrialRecord(1, 101, "high", 0.6, "model", "", "", None, "", "")
    exp._record_look(plain, [planned])  # no look done: a single view
    assert plain.views_taken == 1 and plain.look_reason is None and plain.views == []
