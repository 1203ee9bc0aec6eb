"""Heartbeat sender and robot-side watchdog (harvest_core.heartbeat) on an injected clock."""

from __future__ import annotations

import pytest

from harvest.v1 import health_pb2
from harvest_core.heartbeat import HeartbeatSender, HeartbeatWatchdog, heartbeat_problem


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_the_sender_beats_at_most_once_per_period_and_feeds_local_listeners():
    clock, sent, local = Clock(), [], []
    hb = HeartbeatSender("arm", "r1", 0.05, sent.append, clock=clock)
    hb.add_listener(lambda: local.append(clock.t))
    assert hb.beat()  # the first is always due
    clock.t += 0.01
    assert not hb.beat()  # called from every loop iteration: rate-limited
    assert hb.beat(force=True)
    clock.t += 0.051
    assert hb.beat()
    assert [m.header.seq for m in sent] == [1, 2, 3] and len(local) == 3  # from 1: junk carries 0
    assert all(isinstance(m, health_pb2.Heartbeat) and m.service == "arm" for m in sent)
    assert sent[0].header.robot_id == "r1" and sent[0].period_s == pytest.approx(0.05)


def test_a_failing_publisher_is_a_missed_beat_not_an_exception():
    def broken(_msg):
        raise RuntimeError("session closed")

    assert HeartbeatSender("arm", "r1", 0.05, broken).beat()


def test_the_watchdog_is_armed_by_the_first_beat():
    clock = Clock()
    wd = HeartbeatWatchdog("arm", 0.5, clock=clock)
    clock.t += 60.0
    assert wd.check() is None and not wd.armed  # nobody ever commanded: a sim on its own is not stopped
    wd.beat()
    assert wd.armed and wd.check() is None


def test_the_watchdog_trips_once_after_its_period_and_recovers_on_the_next_beat():
    clock = Clock()
    wd = HeartbeatWatchdog("arm", 0.5, clock=clock)
    wd.beat()
    clock.t += 0.5
    assert wd.check() is None  # exactly one period: not yet
    clock.t += 0.02
    why = wd.check()
    assert why is not None and "no heartbeat from arm for 0.520 s" in why and "watchdog 0.5 s" in why
    assert wd.tripped and wd.trips == 1 and wd.last_reason == why
    clock.t += 5.0
    assert wd.check() is None and wd.trips == 1  # one stop per loss, not one per loop
    wd.beat()
    assert not wd.tripped and wd.check() is None
    clock.t += 0.6
    assert wd.check() is not None and wd.trips == 2


def test_a_lost_liveliness_token_trips_at_once_armed_or_not():
    clock = Clock()
    wd = HeartbeatWatchdog("arm", 0.5, clock=clock)
    wd.lose("the liveliness token of arm disappeared")
    assert wd.check() == "the liveliness token of arm disappeared" and wd.tripped
    wd.beat()  # a restarted commander
    assert not wd.tripped
    wd.lose("gone again")
    wd.lose("and again")
    assert wd.check() == "and again" and wd.check() is None and wd.trips == 2


def _beat(seq: int, identity: str = "a" * 32, service: str = "arm", robot: str = "r1") -> health_pb2.Heartbeat:
    msg = health_pb2.Heartbeat(service=service, period_s=0.05, session_id=identity)
    msg.header.robot_id, msg.header.seq = robot, seq
    return msg


def test_the_sender_names_its_session():
    sent: list = []
    HeartbeatSender("arm", "r1", 0.05, sent.append, identity="ab12" * 8).beat()
    assert sent[0].session_id == "ab12" * 8 and heartbeat_problem(sent[0], "arm", "r1") is None


def test_a_beat_without_an_identity_or_a_counter_does_not_feed_the_watchdog():
    """The attack: any parseable junk on heartbeat/arm kept the robot-side watchdog fed."""
    clock = Clock()
    wd = HeartbeatWatchdog("arm", 0.5, clock=clock)
    junk = {
        "no_identity": _beat(1, identity=""),
        "no_counter": _beat(0),
        "wrong_service": _beat(1, service="localiser"),
        "wrong_robot": _beat(1, robot="other"),
    }
    for reason, msg in junk.items():
        assert wd.beat_message(msg, "r1") == reason
    assert wd.beat_message(health_pb2.Heartbeat(), "r1") == "wrong_robot"  # an empty payload parses as this
    assert not wd.armed and wd.beats == 0
    assert wd.beat_message(_beat(1), "r1") is None and wd.armed
    clock.t += 0.4
    for msg in junk.values():
        wd.beat_message(msg, "r1")
    clock.t += 0.2
    assert "no heartbeat from arm" in (wd.check() or "")  # junk between real beats fed nothing


def test_a_counter_that_does_not_increase_is_a_conflict_that_stops_the_robot():
    """A replayed beat, or a second sender copying the commander's session id, goes back on its counter."""
    clock = Clock()
    wd = HeartbeatWatchdog("arm", 0.5, clock=clock)
    for seq in (1, 2, 3):
        assert wd.beat_message(_beat(seq), "r1") is None
        clock.t += 0.05
    assert wd.beat_message(_beat(3), "r1") == "stale_counter"
    why = wd.check()
    assert why is not None and "went from 3 to 3" in why and wd.tripped
    assert wd.beat_message(_beat(4), "r1") == "conflict"  # the next real beat does not end it at once
    clock.t += 0.9
    assert wd.beat_message(_beat(5), "r1") == "conflict"  # 0.9 s: still inside the 1 s window
    clock.t += 1.01
    assert wd.beat_message(_beat(6), "r1") is None and not wd.tripped  # alone and increasing for the window


def test_a_second_identity_blinds_nothing_it_stops_the_robot():
    """The attack: a second client declaring alive/arm and beating heartbeat/arm kept the watchdog fed after the
    real arm was killed; the robot went on 585 mrad. Now the second sender trips the watchdog at once, and a
    killed commander's silence trips it whatever the other beats."""
    clock = Clock()
    wd = HeartbeatWatchdog("arm", 0.5, clock=clock)
    real, fake = "a" * 32, "f" * 32
    assert wd.beat_message(_beat(1, real), "r1") is None and wd.identity == real
    clock.t += 0.05
    assert wd.beat_message(_beat(1, fake), "r1") == "second_identity"
    why = wd.check()
    assert why is not None and "two senders beat for arm" in why and wd.tripped and wd.conflicts == 1
    # the real arm is killed; the fake goes on beating: nothing it sends feeds the watchdog until it has
    # beaten alone for the whole window, and the robot stays stopped meanwhile
    for seq in range(2, 20):
        clock.t += 0.05
        assert wd.beat_message(_beat(seq, fake), "r1") is not None
        assert wd.tripped
    assert wd.check() is None  # one stop per loss


def test_a_restarted_commander_is_followed_once_the_old_one_is_silent():
    clock = Clock()
    wd = HeartbeatWatchdog("arm", 0.5, clock=clock)
    assert wd.beat_message(_beat(7, "a" * 32), "r1") is None
    clock.t += 0.6
    assert wd.check() is not None  # the old arm died
    clock.t += 2.0  # a restart takes seconds
    assert wd.beat_message(_beat(1, "b" * 32), "r1") is None and not wd.tripped and wd.identity == "b" * 32
    wd.beat()  # in-process beats (the Franka backend's watchdog) need no identity
    assert wd.beats == 3


@pytest.mark.parametrize("period", [0.0, -1.0])
def test_periods_must_be_positive(period):
    with pytest.raises(ValueError):
        HeartbeatWatchdog("arm", period)
    with pytest.raises(ValueError):
        HeartbeatSender("arm", "r", period)


def test_a_commander_watched_over_zenoh(router_endpoint):
    """ServiceNode.heartbeat / watch_commander: beats over a router keep the watchdog quiet, their absence trips
    it, and the commander's liveliness token going trips it at once."""
    import threading

    from harvest_core.config import ServiceConfig
    from harvest_core.service import ServiceNode
    from harvest_core.session import ZenohSettings, open_session
    from tests.helpers import is_alive, wait_until

    cfg = ServiceConfig(robot_id="hb", zenoh=ZenohSettings(connect=[router_endpoint]))
    robot_s, commander_s = open_session(cfg.zenoh), open_session(cfg.zenoh)
    robot, commander = ServiceNode("sim", cfg, robot_s), ServiceNode("arm", cfg, commander_s)
    try:
        watchdog = robot.watch_commander("arm", 0.3)
        sender = commander.heartbeat(0.02)
        stop = threading.Event()

        def loop() -> None:
            while not stop.wait(0.02):
                sender.beat()

        th = threading.Thread(target=loop, daemon=True)
        th.start()
        wait_until(lambda: watchdog.beats >= 10, 10.0, "beats received")
        assert watchdog.check() is None
        stop.set()
        th.join()
        why = wait_until(watchdog.check, 5.0, "the watchdog tripped")
        assert "no heartbeat from arm" in why
        # the silence is printed to the millisecond: 0.3004 s reads "0.300"
        assert 0.3 <= float(why.split(" for ")[1].split(" s")[0]) < 1.0
        sender.beat(force=True)
        wait_until(lambda: not watchdog.tripped, 5.0, "re-armed by a beat")
        commander._presence = True
        commander.set_state(health_pb2.HEALTH_OK)  # declares the liveliness token
        wait_until(lambda: is_alive(robot_s, "hb", "arm"), 5.0, "the commander's token seen")
        commander.close()  # ... and undeclares it
        why = wait_until(watchdog.check, 5.0, "tripped by the lost token")
        assert why == "the liveliness token of arm disappeared"
        assert robot.counters_for("harvest/hb/heartbeat/arm").received >= 11
    finally:
        robot.close()
        commander.close()
        robot_s.close()
        commander_s.close()
