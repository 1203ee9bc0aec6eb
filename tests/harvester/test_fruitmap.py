"""The fruit map and the config, with plain arrays."""

from __future__ import annotations

import numpy as np
import pytest

from harvest_core.errors import ConfigError
from harvest_harvester.config import HarvesterConfig, ScanPose
from harvest_harvester.fruitmap import FruitMap, Observation, Status
from harvest_harvester.machine import State, StateMachine


def obs(x, y, z, occ=0.2, q=0.9, view=0, r=0.04):
    return Observation(np.array([x, y, z]), r, occ, q, 0.9, view)


def test_the_same_fruit_from_two_views_is_one_fruit_weighted_to_the_clearer_view():
    m = FruitMap(merge_radius_m=0.03)
    a = m.add(obs(0.6, 0.0, 0.5, occ=0.8, view=1))
    b = m.add(obs(0.62, 0.0, 0.5, occ=0.0, view=2))
    assert a is b and len(m) == 1 and a.views == 2
    assert 0.61 < a.centre_m[0] < 0.62  # nearer the unoccluded view's estimate
    assert a.occlusion == 0.0
    c = m.add(obs(0.6, 0.05, 0.5))
    assert c is not a and len(m) == 2


def test_order_least_occluded_first_unknown_last_then_quality():
    m = FruitMap()
    f_unknown = m.add(obs(0.6, 0.0, 0.5, occ=None))
    f_high = m.add(obs(0.6, 0.1, 0.5, occ=0.7))
    f_low_q = m.add(obs(0.6, 0.2, 0.5, occ=0.1, q=0.3))
    f_low = m.add(obs(0.6, 0.3, 0.5, occ=0.12, q=0.9))
    assert [f.fruit_id for f in m.pending()] == [f_low.fruit_id, f_low_q.fruit_id, f_high.fruit_id, f_unknown.fruit_id]


def test_a_failed_fruit_is_remembered_and_not_pending_again():
    m = FruitMap(max_attempts=2)
    f = m.add(obs(0.6, 0.0, 0.5))
    m.record_attempt(f.fruit_id, False, 2, "ik")
    assert f.status is Status.PENDING  # one more attempt allowed
    m.record_attempt(f.fruit_id, False, 2, "ik")
    assert f.status is Status.FAILED
    again = m.add(obs(0.61, 0.0, 0.5))  # seen again: the same, failed fruit
    assert again is f and m.pending() == []
    g = m.add(obs(0.6, 0.2, 0.5))
    m.record_attempt(g.fruit_id, True)
    assert g.status is Status.PICKED and m.skip_pending("end") == 0


def test_non_finite_observation_is_refused():
    with pytest.raises(ValueError):
        FruitMap().add(obs(float("nan"), 0.0, 0.5))


def test_machine_refuses_a_transition_it_does_not_have_and_keeps_reasons():
    seen = []
    sm = StateMachine(seen.append)
    with pytest.raises(ValueError):
        sm.go(State.PICKING, "no")
    sm.go(State.SCANNING, "start")
    sm.go(State.PAUSED, "operator")
    assert [(t.source, t.target, t.reason) for t in seen] == [
        (State.IDLE, State.SCANNING, "start"),
        (State.SCANNING, State.PAUSED, "operator"),
    ]


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"scan": ["nowhere"]}, "scan[0]"),
        ({"scan": []}, "scan"),
        ({"poses": [ScanPose("home"), ScanPose("home")]}, "poses[1].name"),
        ({"poses": [ScanPose("home", joints_rad=[0.0] * 6)]}, "poses[0].joints_rad"),
        ({"views": 9}, "views"),
        ({"merge_radius_m": 0.0}, "merge_radius_m"),
        ({"max_occlusion": 1.5}, "max_occlusion"),
        ({"target_timeout_s": 0}, "target_timeout_s"),
    ],
)
def test_config_errors_name_the_field(kw, field):
    with pytest.raises(ConfigError) as err:
        HarvesterConfig(**kw)
    assert err.value.field == field


def test_a_transient_failure_leaves_the_fruit_pending_a_bounded_number_of_times():
    m = FruitMap(max_attempts=1, max_transient=2)
    f = m.add(obs(0.6, 0.0, 0.5))
    m.record_attempt(f.fruit_id, False, 12, "deadman", transient=True)
    m.record_attempt(f.fruit_id, False, 12, "deadman", transient=True)
    assert f.status is Status.PENDING and f.attempts == 2
    m.record_attempt(f.fruit_id, False, 12, "deadman", transient=True)  # the third: it counts
    assert f.status is Status.FAILED
