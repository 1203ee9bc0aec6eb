"""Typed subscribers over a real router: what is not a message never reaches a handler."""

from __future__ import annotations

from harvest.v1 import joint_pb2
from harvest_core.keys import stream
from harvest_core.pubsub import TypedPublisher, TypedSubscriber, encoding_for
from tests.helpers import wait_matching, wait_until


def test_an_empty_payload_is_not_a_message(client_session):
    """The attack: an empty payload parsed as a default GripperCommand (width 0) and closed the gripper."""
    st = stream("gripper_command")
    key = st.key("pubsub")
    handled: list = []
    sub = TypedSubscriber(client_session, key, st.message, st.delivery, on_message=handled.append)
    pub = TypedPublisher(client_session, key, st.message, st.delivery)
    try:
        wait_matching(client_session, key)
        client_session.put(key, b"", encoding=encoding_for(joint_pb2.GripperCommand))
        pub.put(joint_pb2.GripperCommand(width_m=0.05, command_id=7))
        wait_until(lambda: handled, 5.0, "the real command")
        assert [h.message.command_id for h in handled] == [7]
        assert sub.counters.received == 2 and sub.counters.malformed == 1
        assert sub.counters.drop_reasons["empty"] == 1
    finally:
        sub.close()
        pub.close()
