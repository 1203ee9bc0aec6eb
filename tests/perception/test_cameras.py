"""One perception service, many cameras (issue 36): the camera list, the newest-frame slots, the turn order.

Before: one perception process served one camera (``camera_id``); there was no ``camera_ids``.
"""

from __future__ import annotations

import threading

import pytest

from harvest_core.errors import ConfigError
from harvest_perception.cameras import (
    CameraIdError,
    CameraRef,
    CameraSlots,
    camera_of_key,
    claim_conflicts,
    parse_camera,
    parse_cameras,
)
from harvest_perception.config import PerceptionConfig

A, B, C = CameraRef("panda0", "wrist"), CameraRef("panda1", "wrist"), CameraRef("panda2", "wrist")


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


# ---- the camera list --------------------------------------------------------------------------------
def test_the_three_forms_of_a_camera_entry():
    assert parse_camera("wrist", "panda0") == A
    assert parse_camera("panda1/wrist", "panda0") == B
    pattern = parse_camera("harvest/*/camera/*/rgbd", "panda0")
    assert pattern == CameraRef("*", "*") and pattern.is_pattern and pattern.frames_key == "harvest/*/camera/*/rgbd"
    assert parse_camera("harvest/panda3/camera/*/rgbd", "panda0").matches(CameraRef("panda3", "head"))
    assert B.masks_key == "harvest/panda1/perception/masks" and B.frames_key == "harvest/panda1/camera/wrist/rgbd"


@pytest.mark.parametrize(
    ("entry", "why"),
    [
        ("", "empty"),
        ("wr ist", "not a key chunk"),
        ("wrist*", "not a key chunk"),
        ("*", "not a key chunk"),  # a wildcard only in the key-expression form
        ("panda1/", "not a key chunk"),
        ("a/b/c", "is not CAMERA, ROBOT/CAMERA"),
        ("harvest/**/rgbd", "is not CAMERA, ROBOT/CAMERA"),
        ("harvest/*/camera/**/rgbd", "not a key chunk"),
        ("harvest/p$1/camera/wrist/rgbd", "not a key chunk"),
        ("wrist?x", "not a key chunk"),
        ("cam#1", "not a key chunk"),
    ],
)
def test_a_camera_id_breaking_the_key_rules_is_refused_naming_it(entry, why):
    with pytest.raises(CameraIdError) as err:
        parse_camera(entry, "panda0")
    assert why in str(err.value)
    if entry:
        assert entry in str(err.value) or entry.split("/")[-1] in str(err.value)


def test_the_same_camera_twice_or_overlapping_patterns_are_refused():
    with pytest.raises(CameraIdError, match="already covers"):
        parse_cameras(["wrist", "panda0/wrist"], "panda0")
    with pytest.raises(CameraIdError, match="already covers"):
        parse_cameras(["panda1/wrist", "harvest/*/camera/wrist/rgbd"], "panda0")
    assert parse_cameras(["wrist", "panda1/wrist", "panda1/head"], "panda0") == [A, B, CameraRef("panda1", "head")]


def test_the_config_refuses_a_bad_camera_list_at_start_naming_the_field():
    with pytest.raises(ConfigError, match="camera_ids") as err:
        PerceptionConfig(camera_ids=["wrist", "panda1/wr/ist"])
    assert "panda1/wr/ist" in str(err.value)
    with pytest.raises(ConfigError, match="max_cameras"):
        PerceptionConfig(camera_ids=["wrist"], max_cameras=0)
    assert PerceptionConfig(camera_ids=["wrist", "panda1/wrist"]).camera_ids == ["wrist", "panda1/wrist"]
    with pytest.raises(ConfigError, match="camera_ids.*pipelined"):
        PerceptionConfig(camera_ids=["wrist"], pipelined=True)


def test_the_camera_of_a_frames_key():
    assert camera_of_key("harvest/panda1/camera/wrist/rgbd") == B
    assert camera_of_key("harvest/panda1/camera/wrist/depth") is None
    assert camera_of_key("harvest/pa nda/camera/wrist/rgbd") is None


def test_two_services_claiming_the_same_camera_conflict():
    why = claim_conflicts([A, B], [(B, "panda9/perception on edge pid 7")])
    assert why and "panda1/wrist" in why and "panda9/perception on edge pid 7" in why
    assert claim_conflicts([A], [(CameraRef("*", "*"), "x")])  # a pattern claims every camera
    assert claim_conflicts([A], [(B, "x"), (CameraRef("panda0", "head"), "y")]) is None


# ---- the slots and the turn order -------------------------------------------------------------------
def test_the_newest_frame_per_camera_is_kept_and_the_rest_counted_superseded():
    superseded = []
    slots: CameraSlots[int] = CameraSlots([A, B], on_superseded=superseded.append)
    for i in range(100):
        assert slots.put(A, i)
    slots.put(B, 1000)
    assert slots.waiting() == 2  # no queue growth: one slot per camera
    assert superseded == [A] * 99 and slots.stats[A].superseded == 99
    got = [slots.take(0.0), slots.take(0.0)]
    assert [(g[0], g[1]) for g in got] == [(A, 99), (B, 1000)]
    assert slots.take(0.0) is None


def test_cameras_are_served_in_turn_and_a_flooding_camera_gets_no_more_than_its_share():
    slots: CameraSlots[int] = CameraSlots([A, B, C])
    served = {A: 0, B: 0, C: 0}
    for _ in range(300):  # A floods (10 frames per service turn), B and C send one frame per turn
        for i in range(10):
            slots.put(A, i)
        slots.put(B, 0)
        slots.put(C, 0)
        cam, _, _ = slots.take(0.0)
        served[cam] += 1
        slots.done(cam, 1.0)
    assert served[A] == served[B] == served[C] == 100
    assert slots.fairness() == 1.0
    while slots.take(0.0) is not None:  # what is still waiting
        pass
    # B and C quiet: the service gives A every turn (a share is a ceiling when others wait, not a cap)
    for _ in range(5):
        slots.put(A, 1)
        assert slots.take(0.0)[0] == A


def test_a_pattern_admits_new_cameras_up_to_max_cameras():
    slots: CameraSlots[int] = CameraSlots([CameraRef("*", "wrist")], max_cameras=2)
    assert slots.cameras == []
    assert slots.put(A, 1) and slots.put(B, 1)
    assert not slots.put(C, 1)  # a third camera id: refused, the store does not grow
    assert not slots.put(CameraRef("panda0", "head"), 1)  # outside the pattern
    assert slots.cameras == [A, B]


def test_per_camera_counters_and_latency():
    clock = Clock()
    slots: CameraSlots[int] = CameraSlots([A, B], clock=clock)
    slots.put(A, 1)
    clock.t = 0.25
    cam, item, waited = slots.take(0.0)
    assert (cam, item) == (A, 1) and waited == pytest.approx(0.25)
    for ms in range(1, 101):
        slots.done(A, float(ms))
    assert slots.stats[A].percentile(50) == pytest.approx(50, abs=1)
    assert slots.stats[A].percentile(99) == pytest.approx(99, abs=1)
    summary = slots.summary()
    assert set(summary) == {"camera:panda0/wrist", "camera:panda1/wrist"}
    assert "masks 100" in summary["camera:panda0/wrist"] and "p99 99 ms" in summary["camera:panda0/wrist"]
    assert slots.fairness() == 0.0  # B got nothing


def test_take_waits_for_a_frame_and_close_wakes_it():
    slots: CameraSlots[int] = CameraSlots([A])
    threading.Timer(0.05, lambda: slots.put(A, 7)).start()
    assert slots.take(5.0)[1] == 7
    threading.Timer(0.05, slots.close).start()
    assert slots.take(5.0) is None
