"""A real harvest service for the spine tests: re-publishes every stream of robot ``spine`` under robot
``spine-echo``, decoded and re-encoded, so the test process can check what crossed two process boundaries."""

from __future__ import annotations

import logging
import sys
from dataclasses import dataclass

from harvest.v1 import health_pb2
from harvest_core.cli import setup_logging
from harvest_core.config import ServiceConfig, load_config
from harvest_core.keys import STREAMS
from harvest_core.service import ServiceNode, ServiceSpec, run_service
from harvest_core.session import ZenohSettings


@dataclass
class EchoConfig(ServiceConfig):
    echo_robot: str = "spine-echo"


def run(node: ServiceNode, cfg: EchoConfig) -> None:
    pairs = []
    for name, st in STREAMS.items():
        sub = node.subscriber(name, capacity=64)
        pub = node.session.declare_publisher(st.key(cfg.echo_robot))
        pairs.append((sub, pub))
    node.set_state(health_pb2.HEALTH_OK)
    logging.getLogger("spine_echo").info("ready")
    while not node.stopping:
        idle = True
        for sub, pub in pairs:
            item = sub.recv(timeout=0.0)
            if item is not None:
                idle = False
                from harvest_core.pubsub import encoding_for

                pub.put(item.message.SerializeToString(), encoding=encoding_for(type(item.message)))
        if idle:
            node.stop_event.wait(0.002)


SPEC = ServiceSpec("spine-echo", "echo every stream (test peer)", EchoConfig, run)

if __name__ == "__main__":
    setup_logging()
    endpoint = sys.argv[1]
    config = load_config(EchoConfig, "spine-echo", None, ["robot_id=spine"])
    config.zenoh = ZenohSettings(connect=[endpoint])
    run_service(SPEC, config)
