"""What a ROS 2 process on rmw_cyclonedds_cpp puts on the wire, for the test's own processes
(written from rmw_cyclonedds_cpp's create_readwrite_qos, not taken from graphloc): topic
``rt/<name>``, keep-last history, reliability, durability, XCDR1 only."""

from __future__ import annotations

import os

from cyclonedds.domain import DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.qos import Policy, Qos
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic


def qos(reliable: bool = True, depth: int = 10, transient_local: bool = False) -> Qos:
    history = Policy.History.KeepLast(depth)
    policies = [history, Policy.DataRepresentation(use_cdrv0_representation=True),
                Policy.Reliability.Reliable(max_blocking_time=10**8) if reliable
                else Policy.Reliability.BestEffort]
    if transient_local:
        policies += [Policy.Durability.TransientLocal,
                     Policy.DurabilityService(0, history, -1, -1, -1)]
    else:
        policies.append(Policy.Durability.Volatile)
    return Qos(*policies)


SENSOR_PUB = qos(reliable=True, depth=10)  # most drivers publish reliable, depth 10
TF_STATIC_PUB = qos(reliable=True, depth=1, transient_local=True)  # StaticBroadcasterQoS
CLOCK_PUB = qos(reliable=False, depth=1)  # rclcpp ClockQoS
LISTEN = qos(reliable=True, depth=100)  # ros2 topic echo's default-ish reader


class Participant:
    """One participant on ROS_DOMAIN_ID; topics by ROS name."""

    def __init__(self) -> None:
        self.dp = DomainParticipant(int(os.environ.get("ROS_DOMAIN_ID", "0")))
        self.topics: dict[str, Topic] = {}

    def topic(self, name: str, cls: type) -> Topic:
        key = f"rt/{name.lstrip('/')}"
        if key not in self.topics:
            self.topics[key] = Topic(self.dp, key, cls)
        return self.topics[key]

    def writer(self, name: str, cls: type, q: Qos = SENSOR_PUB) -> DataWriter:
        return DataWriter(self.dp, self.topic(name, cls), qos=q)

    def reader(self, name: str, cls: type, q: Qos = LISTEN, listener=None) -> DataReader:  # noqa: ANN001
        return DataReader(self.dp, self.topic(name, cls), qos=q, listener=listener)
