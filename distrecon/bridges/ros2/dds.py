"""ROS 2 over DDS (Cyclone DDS): the robot's side of `distrecon bridge ros2 --style dds` and of
`fake-ros2-robot --style dds`, with no Zenoh and no other process on the robot.

Rules of this module: it owns every DDS entity (one participant per bus, its topics, writers,
readers and listeners); it speaks the bridge's ros_bus interface (`publish_absolute`,
`subscribe_absolute` on the dds keys of codec.py, `<DDS topic>#<DDS type>`), so that the bridge
and the fake robot are the same code on every style; payloads cross it as CDR bytes (the
codec's, through rosbags), each turned into its DDS type of dds_types.py and back, whose bytes
the unit tests hold equal to rosbags'. Cyclone's listener threads only enqueue (the caller's
callback) and record; the caller's loop acts.

The configuration: `config` (Cyclone XML, as CYCLONEDDS_URI takes it), else the environment's
CYCLONEDDS_URI, else codec.LOOPBACK_CYCLONE_CONFIG (loopback only, multicast off). QoS: writers
`writer_qos`, readers `reader_qos` (the bridge's: ROS 2's default for commands, best effort for
measurements, which matches either kind of publisher); a remote endpoint whose QoS cannot be
matched is recorded by Cyclone's offered/requested-incompatible-QoS status and told in one line
(`problems`), naming the topic and the policy.
"""

from __future__ import annotations

import logging
import os
import random
import socket
import threading
import time
from typing import Callable

from distrecon.bridges.ros2 import codec as ros2
from distrecon.bridges.ros2.dds_types import BY_DDS_NAME

try:
    from cyclonedds.builtin import BuiltinDataReader, BuiltinTopicDcpsPublication, BuiltinTopicDcpsSubscription
    from cyclonedds.core import DDSException, Listener, Policy, Qos
    from cyclonedds.domain import Domain, DomainParticipant
    from cyclonedds.internal import InvalidSample
    from cyclonedds.pub import DataWriter
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
except ImportError as exc:  # the `dds` extra
    raise ImportError("the DDS bridge needs Cyclone DDS: pip install 'distrecon[dds]'") from exc

log = logging.getLogger(__name__)

# DDS's QoS policy ids (dds_qos_policy_id_t), as the incompatible-QoS statuses name the last one
POLICY_NAMES = {1: "USER_DATA", 2: "DURABILITY", 3: "PRESENTATION", 4: "DEADLINE", 5: "LATENCY_BUDGET",
                6: "OWNERSHIP", 7: "OWNERSHIP_STRENGTH", 8: "LIVELINESS", 9: "TIME_BASED_FILTER", 10: "PARTITION",
                11: "RELIABILITY", 12: "DESTINATION_ORDER", 13: "HISTORY", 14: "RESOURCE_LIMITS", 15: "ENTITY_FACTORY",
                16: "WRITER_DATA_LIFECYCLE", 17: "READER_DATA_LIFECYCLE", 18: "TOPIC_DATA", 19: "GROUP_DATA",
                20: "TRANSPORT_PRIORITY", 21: "LIFESPAN", 22: "DURABILITY_SERVICE", 23: "PROPERTY",
                24: "TYPE_CONSISTENCY_ENFORCEMENT", 25: "DATA_REPRESENTATION"}
MATCH_POLL = 0.05  # s between looks at the match counts while waiting for the robot's endpoints
TAKES_PER_EVENT = 64  # samples taken per data-available event at most (readers keep 10; the rest: the next event)

# the DDSI-RTPS default port mapping (Cyclone's too): a participant of index i in domain d binds
# the unicast ports PB + DG d + D1 + PG i (discovery) and PB + DG d + D3 + PG i (user data)
PB, DG, PG, D1, D3 = 7400, 250, 2, 10, 11

_domains: dict[int, Domain] = {}  # domain id -> the process's Domain (one per id, made before any participant)
_domains_lock = threading.Lock()


def _domain(domain: int, config: str | None) -> None:
    """Configure this process's DDS domain once: config, else CYCLONEDDS_URI, else loopback.
    ValueError (one line) for a config Cyclone would ignore (no <Domain> for `domain`) or abort
    the process on (a peer it cannot resolve): checked here, before Cyclone reads it."""
    with _domains_lock:
        if domain in _domains:
            return  # configured already
        uri = os.environ.get("CYCLONEDDS_URI", "").strip()
        if config is not None:
            ros2.check_cyclone_xml(config, domain, "--dds-config")
        elif uri:
            ros2.check_cyclone_uri(uri, domain)
            return  # configured by Cyclone itself from the environment
        try:
            _domains[domain] = Domain(domain, config=config or ros2.LOOPBACK_CYCLONE_CONFIG)
        except DDSException as exc:
            raise ValueError(f"Cyclone DDS refused its configuration for domain {domain}: {exc}") from None


def to_cyclone(qos: ros2.DdsQos) -> Qos:
    """A codec DdsQos as Cyclone's Qos (infinite blocking for a reliable writer is never reached:
    keep last never blocks)."""
    reliability = (Policy.Reliability.Reliable(max_blocking_time=100_000_000) if qos.reliability == "reliable"
                   else Policy.Reliability.BestEffort)
    durability = Policy.Durability.TransientLocal if qos.durability == "transient_local" else Policy.Durability.Volatile
    return Qos(reliability, durability, Policy.History.KeepLast(qos.depth))


class DdsBus:
    """One DDS participant in a ROS_DOMAIN_ID, with the ros_bus interface of the bridge.

    domain: the DDS domain (ROS_DOMAIN_ID); config: Cyclone XML or None (see the module);
    writer_qos, reader_qos: of every writer and reader made here."""

    def __init__(self, domain: int, config: str | None = None, writer_qos: ros2.DdsQos = ros2.COMMAND_QOS,
                 reader_qos: ros2.DdsQos = ros2.MEASURED_QOS):
        ros2.check_domain_id(domain)
        _domain(domain, config)
        self.domain, self.writer_qos, self.reader_qos = domain, writer_qos, reader_qos
        try:
            self.participant = DomainParticipant(domain)
        except DDSException as exc:  # CYCLONEDDS_URI's config, or no interface of it on this host
            raise ValueError(f"Cyclone DDS could not join domain {domain} (CYCLONEDDS_URI "
                             f"{os.environ.get('CYCLONEDDS_URI', 'unset')!r}): {exc}") from None
        self.topics: dict[str, Topic] = {}
        self.writers: dict[str, DataWriter] = {}
        self.readers: dict[str, DataReader] = {}
        self._lock = threading.Lock()  # the QoS problems (Cyclone's listener threads write them)
        self._entities = threading.RLock()  # get-or-make of topics, writers, readers: one of each per key
        self._problems: list[str] = []  # one line each, in the order seen
        self._told: set[tuple[str, str, str]] = set()  # (key, direction, policy) recorded once
        self.undecodable = 0  # samples Cyclone received that no DDS type of ours could read
        self._builtin: dict[str, BuiltinDataReader] = {}

    # --- the ros_bus interface ---------------------------------------------------------------------

    def publish_absolute(self, key: str, payload: bytes, attachment: bytes | None = None) -> None:
        """Write the CDR `payload` on the key's topic (the writer made on first use, by one
        thread: a second writer made beside it by another thread, e.g. a robot's echo from
        Cyclone's listener thread, would drop the first, and deleting a writer from a listener
        thread deadlocks Cyclone's receive thread)."""
        writer = self.writers.get(key)
        if writer is None:
            with self._entities:
                writer = self.writers.get(key) or self._writer(key)
        writer.write(writer.data_type.deserialize(payload))

    def subscribe_absolute(self, key: str, callback: Callable[[str, bytes, bytes | None], None]) -> None:
        """callback(key, CDR bytes, None) for every sample on the key's topic, from Cyclone's
        thread; a sample our DDS type cannot read is counted (`undecodable`) and handed on as
        b"" (the bridge counts it as CDR it refused)."""
        with self._entities:
            topic = self._topic(key)

        def on_data(reader):
            for _ in range(TAKES_PER_EVENT):  # bounded: a reader that keeps failing never holds Cyclone's thread
                try:
                    samples = reader.take(N=1)
                except Exception:  # noqa: BLE001 - the robot's bytes: counted, never raised in Cyclone's thread
                    self.undecodable += 1
                    callback(key, b"", None)
                    continue
                if not samples:
                    return
                if not isinstance(samples[0], InvalidSample):  # InvalidSample: a writer left (no data)
                    callback(key, samples[0].serialize(), None)

        with self._entities:
            if key in self.readers:
                raise ValueError(f"{key} is subscribed already on this bus")
            self.readers[key] = DataReader(self.participant, topic, qos=to_cyclone(self.reader_qos),
                                           listener=self._listener(key, on_data))

    def zid(self) -> str:
        return str(self.participant.guid)

    # --- matching ------------------------------------------------------------------------------------

    def matched(self, key: str) -> int:
        """How many remote endpoints the key's writer (subscriptions) or reader (publishers) matches."""
        if key in self.writers:
            return self.writers[key].get_publication_matched_status().current_count
        if key in self.readers:
            return self.readers[key].get_subscription_matched_status().current_count
        raise KeyError(key)

    def problems(self) -> list[str]:
        """The QoS mismatches seen so far, one line each (topic, policy, what this side has)."""
        with self._lock:
            return list(self._problems)

    def others(self, key: str) -> list[str]:
        """Type names of remote endpoints on the key's topic name with another type than the key's
        (subscriptions for a writer of ours, publications for a reader), as DDS discovery saw them."""
        topic, type_name = ros2.split_dds_key(key)
        kind = BuiltinTopicDcpsSubscription if key in self.writers else BuiltinTopicDcpsPublication
        name = "sub" if key in self.writers else "pub"
        reader = self._builtin.get(name)
        if reader is None:
            reader = self._builtin[name] = BuiltinDataReader(self.participant, kind)
        mine = self.participant.guid
        return sorted({e.type_name for e in reader.read(N=1000)
                       if e.topic_name == topic and e.type_name != type_name and e.participant_key != mine})

    def wait_matched(self, keys: list[str], timeout: float, stop: threading.Event | None = None) -> str | None:
        """Wait (at most timeout s) until every key matches a remote endpoint. None when they
        do; otherwise the reason in one line: the first QoS mismatch (at once: QoS does not
        change), a remote endpoint of another type name (at once), or what never appeared."""
        deadline = time.monotonic() + timeout
        while True:
            missing = [k for k in keys if self.matched(k) == 0]
            if not missing:
                return None
            for k in missing:  # first: another type (Cyclone also tells it as TYPE_CONSISTENCY_ENFORCEMENT)
                if other := self.others(k):
                    topic, type_name = ros2.split_dds_key(k)
                    what = "subscribes to" if k in self.writers else "publishes"
                    return (f"the robot {what} {topic} as {', '.join(other)}, this side as {type_name} "
                            "(DDS matches no other type: --cmd-type, or the robot's message type)")
            mine = [p for p in self.problems() if any(f" {ros2.split_dds_key(k)[0]} " in p for k in missing)]
            if mine:
                return mine[0]
            if time.monotonic() >= deadline or (stop is not None and stop.is_set()):
                parts = [f"no {'subscription' if k in self.writers else 'publisher'} of {ros2.split_dds_key(k)[0]} "
                         f"({ros2.split_dds_key(k)[1]})" for k in missing]
                return (f"{'; '.join(parts)} on DDS domain {self.domain} within {timeout:g} s "
                        "(check ROS_DOMAIN_ID / --domain-id, --namespace, the Cyclone config's interface and peers, "
                        "and `cyclonedds ls` on the robot)")
            time.sleep(MATCH_POLL)  # polling Cyclone's match counts with a deadline

    # --- entities ------------------------------------------------------------------------------------

    def _topic(self, key: str) -> Topic:
        if key not in self.topics:
            name, type_name = ros2.split_dds_key(key)
            if type_name not in BY_DDS_NAME:
                raise ValueError(f"no DDS type {type_name!r} here (types: {', '.join(sorted(BY_DDS_NAME))})")
            self.topics[key] = Topic(self.participant, name, BY_DDS_NAME[type_name])
        return self.topics[key]

    def _writer(self, key: str) -> DataWriter:
        topic = self._topic(key)
        self.writers[key] = DataWriter(self.participant, topic, qos=to_cyclone(self.writer_qos),
                                       listener=self._listener(key, None))
        return self.writers[key]

    def _listener(self, key: str, on_data) -> Listener:
        bus = self

        class _Listener(Listener):
            def on_offered_incompatible_qos(self, writer, status):
                bus._incompatible(key, "subscription", "requests", status.last_policy_id, bus.writer_qos, "offers")

            def on_requested_incompatible_qos(self, reader, status):
                bus._incompatible(key, "publisher", "offers", status.last_policy_id, bus.reader_qos, "requests")

            def on_data_available(self, reader):
                if on_data is not None:
                    on_data(reader)

        return _Listener()

    def _incompatible(self, key: str, remote: str, verb: str, policy_id: int, qos: ros2.DdsQos, ours: str) -> None:
        """Record a QoS mismatch once per (key, side, policy), as one line."""
        topic, type_name = ros2.split_dds_key(key)
        policy = POLICY_NAMES.get(policy_id, f"policy {policy_id}")
        with self._lock:
            if (key, remote, policy) in self._told:
                return
            self._told.add((key, remote, policy))
            self._problems.append(f"a {remote} on {topic} ({type_name}) {verb} a {policy} this side cannot match "
                                  f"(this side {ours} {qos})")

    def close(self) -> None:
        """Delete the participant (and everything made in it): the robot sees this side leave."""
        self.participant.__del__()  # dds_delete: the participant and every entity in it

    def __enter__(self) -> "DdsBus":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def domain_ports(domain: int) -> list[int]:
    """The unicast ports the participants of a domain bind on a host (indices below
    codec.DDS_MAX_PARTICIPANTS)."""
    return [PB + DG * domain + d + PG * i for i in range(ros2.DDS_MAX_PARTICIPANTS) for d in (D1, D3)]


def _port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))  # conflicts with a participant bound to any address too
        except OSError:
            return False
    return True


def free_domain(low: int = 100, share: tuple[int, int] = (0, 1)) -> int:
    """A ROS_DOMAIN_ID in low..232 whose ports no participant on this host has bound, for tests
    and benchmarks on loopback (others starting at the same time pick another with a high
    probability). share (k, n): only the domains d with d % n == k (n processes that must never
    pick the same one). RuntimeError if there is none."""
    k, n = share
    candidates = [d for d in range(low, ros2.DOMAIN_ID_MAX + 1) if d % n == k]
    random.shuffle(candidates)
    for domain in candidates:
        if all(_port_free(p) for p in domain_ports(domain)):
            return domain
    raise RuntimeError(f"no free DDS domain in {low}..{ros2.DOMAIN_ID_MAX} on this host")
