"""The DDS side of the ROS 2 node: participant, QoS profiles, readers and writers, as
rmw_cyclonedds_cpp makes them (rmw_node.cpp ``create_readwrite_qos``).

QoS. rmw maps a ROS profile to DDS one to one: history keep-last N, reliability, durability
(transient-local also sets the durability service to the same history), autodispose off,
and USER_DATA ``typehash=RIHS01_...;``. Its type support offers XCDR1 only, so our writers
do too (an XCDR2 writer would not be understood), and our readers accept only XCDR1, the
encoding rosbags decodes. The profiles are those of rclcpp and tf2_ros:

- sensor topics: SensorDataQoS, best effort: matches reliable and best-effort drivers;
- /tf_static: reliable, transient local (tf2 StaticListenerQoS / StaticBroadcasterQoS):
  a late joiner still gets the mounts; a volatile or best-effort static publisher is
  incompatible, in ROS 2 as here, and reported;
- /tf: reliable, volatile, depth 100 (DynamicListenerQoS / DynamicBroadcasterQoS);
- /clock: best effort, keep last 1 (ClockQoS);
- odometry/filtered and /diagnostics: rclcpp's default, reliable, volatile, keep last 10.

Network. ``ROS_DOMAIN_ID`` picks the domain. CYCLONEDDS_URI, when set, configures Cyclone
DDS as it does rmw_cyclonedds. Otherwise ``localhost=True`` (the node's ``--localhost``, or
ROS_LOCALHOST_ONLY=1, or ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) binds the loopback
interface with multicast off and 127.0.0.1 as the only peer: nothing leaves the machine.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Mapping
from typing import Any

# ddspy_take: the call under DataReader.take(), which always decodes with the binding's own
# (slow) machinery; this one hands back the CDR bytes (the binding version is pinned).
from cyclonedds._clayer import ddspy_take
from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsPublication
from cyclonedds.core import (
    DDSException,
    InstanceState,
    Listener,
    ReadCondition,
    SampleState,
    ViewState,
    WaitSet,
)
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.qos import Policy, Qos
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from graphloc.errors import ConfigError, GraphlocError
from graphloc.ros.dds_types import dds_topic_name, dds_type, type_hash_user_data

MAX_DOMAIN_ID = 232  # Cyclone's (and the ROS 2 port formula's) largest domain

LOOPBACK_CONFIG = (
    '<CycloneDDS><Domain Id="any"><General><Interfaces><NetworkInterface name="lo"/>'
    "</Interfaces><AllowMulticast>false</AllowMulticast></General><Discovery>"
    "<ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>32"
    '</MaxAutoParticipantIndex><Peers><Peer address="127.0.0.1"/></Peers></Discovery>'
    "</Domain></CycloneDDS>"
)

TYPE_CONSISTENCY = "TYPE_CONSISTENCY"  # how Cyclone reports a writer of another type
# DDS QoS policy ids (dds_qos_policy_id_t) -> the name ROS 2 tools print.
POLICY_NAMES = {2: "DURABILITY", 4: "DEADLINE", 6: "OWNERSHIP", 8: "LIVELINESS",
                11: "RELIABILITY", 12: "DESTINATION_ORDER", 13: "HISTORY",
                24: TYPE_CONSISTENCY, 25: "DATA_REPRESENTATION"}

_ALL_SAMPLES = SampleState.Any | ViewState.Any | InstanceState.Any


def localhost_requested(env: Mapping[str, str] | None = None) -> bool:
    """Did the ROS 2 environment ask for localhost-only discovery?"""
    env = os.environ if env is None else env
    return (env.get("ROS_LOCALHOST_ONLY") == "1"
            or env.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "").upper() == "LOCALHOST")


def domain_id(env: Mapping[str, str] | None = None) -> int:
    """``ROS_DOMAIN_ID`` (0 when unset), 0 to 232 as Cyclone takes it, or a ConfigError."""
    env = os.environ if env is None else env
    text = env.get("ROS_DOMAIN_ID", "0") or "0"
    if not (text.strip().isdigit() and int(text) <= MAX_DOMAIN_ID):
        raise ConfigError(f"must be a whole number from 0 to {MAX_DOMAIN_ID}, not {text!r}",
                          key="ROS_DOMAIN_ID")
    return int(text)


def participant(domain: int, localhost: bool) -> tuple[DomainParticipant, str]:
    """A participant as rmw makes one (USER_DATA ``enclave=/;``), and what configured it."""
    keep: list[Any] = []
    if os.environ.get("CYCLONEDDS_URI"):
        how = "CYCLONEDDS_URI"
    elif localhost:
        how = "loopback only (lo, no multicast, peer 127.0.0.1)"
    else:
        how = "Cyclone DDS defaults"
    try:
        if how.startswith("loopback"):
            keep.append(Domain(domain, LOOPBACK_CONFIG))
        dp = DomainParticipant(domain, qos=Qos(Policy.Userdata(data=b"enclave=/;")))
    except DDSException as exc:
        raise GraphlocError(f"cannot join DDS domain {domain} ({how}): {exc}",
                            os.environ.get("CYCLONEDDS_URI")) from None
    dp._graphloc_domain = keep  # type: ignore[attr-defined]  # the Domain entity must live as long as the participant
    return dp, how


def ros_qos(reliable: bool, depth: int, transient_local: bool = False,
            ros_type: str | None = None, writer: bool = False, ignore_local: bool = False) -> Qos:
    """A ROS 2 QoS profile as rmw_cyclonedds_cpp's create_readwrite_qos spells it
    (``ignore_local``: rmw's ignore_local_publications)."""
    history = Policy.History.KeepLast(depth)
    policies = [
        history,
        Policy.Reliability.Reliable(max_blocking_time=10**9) if reliable
        else Policy.Reliability.BestEffort,
        Policy.DataRepresentation(use_cdrv0_representation=True),
    ]
    if transient_local:
        policies += [Policy.Durability.TransientLocal,
                     Policy.DurabilityService(cleanup_delay=0, history=history,
                                              max_samples=-1, max_instances=-1,
                                              max_samples_per_instance=-1)]
    else:
        policies.append(Policy.Durability.Volatile)
    if writer:
        policies.append(Policy.WriterDataLifecycle(autodispose=False))
    if ignore_local:
        policies.append(Policy.IgnoreLocal.Participant)
    if ros_type is not None:
        policies.append(Policy.Userdata(data=type_hash_user_data(ros_type)))
    return Qos(*policies)


# SensorDataQoS's depth is 5, but history is not matched (not request-offered): it is this
# reader's queue. 1000 holds 4 s of an 8x replay's IMU: on a loaded machine the test saw the
# reading thread kept away long enough to lose 57 IMU messages with a depth of 100.
SENSOR_DATA = {"reliable": False, "depth": 1000}
TF_STATIC = {"reliable": True, "depth": 100, "transient_local": True}
TF = {"reliable": True, "depth": 100}
CLOCK = {"reliable": False, "depth": 1}  # only the newest time matters
DEFAULT = {"reliable": True, "depth": 10}


class _IncompatibleQos(Listener):
    """Reports publishers whose QoS cannot match a reader (rare: a Cyclone thread may call
    into Python for it; data never does, see Endpoints.spin)."""

    def __init__(self, on_incompatible: Callable[[str], None]):
        super().__init__()
        self.on_incompatible = on_incompatible

    def on_requested_incompatible_qos(self, reader: DataReader, status: Any) -> None:
        self.on_incompatible(POLICY_NAMES.get(status.last_policy_id,
                                              f"policy {status.last_policy_id}"))


class Endpoints:
    """The participant's topics, readers and writers (entities must be kept alive)."""

    def __init__(self, dp: DomainParticipant):
        self.dp = dp
        self._topics: dict[str, Topic] = {}
        self._keep: list[Any] = []
        self._readers: list[tuple[DataReader, Callable[[bytes], None]]] = []

    def _topic(self, ros_topic: str, ros_type: str) -> Topic:
        name = dds_topic_name(ros_topic)
        if name not in self._topics:
            self._topics[name] = Topic(self.dp, name, dds_type(ros_type))
        return self._topics[name]

    def reader(self, ros_topic: str, ros_type: str, profile: dict[str, Any],
               on_bytes: Callable[[bytes], None],
               on_incompatible: Callable[[str], None]) -> DataReader:
        listener = _IncompatibleQos(on_incompatible)
        r = DataReader(self.dp, self._topic(ros_topic, ros_type),
                       qos=ros_qos(ros_type=ros_type, **profile), listener=listener)
        self._keep += [r, listener]
        self._readers.append((r, on_bytes))
        return r

    def spin(self, stop: threading.Event) -> None:
        """Hand every sample's CDR bytes to its reader's ``on_bytes``, in this thread, until
        ``stop``. Not a data listener: that runs in Cyclone's receive thread, which would
        then wait for the GIL while the estimator holds it, and a best-effort sample sent
        meanwhile is lost in the socket (11 of the husky's 11,865 IMU messages at 8x). The
        reader's history holds them instead (``SENSOR_DATA``'s depth)."""
        ws = WaitSet(self.dp)
        conditions = [ReadCondition(r, _ALL_SAMPLES) for r, _ in self._readers]
        for c in conditions:
            ws.attach(c)
        while not stop.is_set():
            ws.wait(100_000_000)  # ns; releases the GIL
            for r, on_bytes in self._readers:
                while True:
                    samples = ddspy_take(r._ref, _ALL_SAMPLES, 64)
                    if isinstance(samples, int) or not samples:  # error code, or empty
                        break
                    for data, info in samples:
                        if info.valid_data:
                            on_bytes(data)

    def writer(self, ros_topic: str, ros_type: str, profile: dict[str, Any]) -> DataWriter:
        w = DataWriter(self.dp, self._topic(ros_topic, ros_type),
                       qos=ros_qos(ros_type=ros_type, writer=True, **profile))
        self._keep.append(w)
        return w

    def publications(self) -> BuiltinDataReader:
        """A reader of discovered writers (DCPSPublication): a publisher of another type
        never matches our reader, so only discovery sees it. Polled: the binding does not
        hand a builtin reader to its listener."""
        r = BuiltinDataReader(self.dp, BuiltinTopicDcpsPublication)
        self._keep.append(r)
        return r


def new_publications(reader: BuiltinDataReader) -> list[tuple[str, str]]:
    """(DDS topic, DDS type) of the writers discovered since the last call."""
    return [(ep.topic_name, ep.type_name) for ep in reader.take(N=256)
            if getattr(ep, "topic_name", None)]
