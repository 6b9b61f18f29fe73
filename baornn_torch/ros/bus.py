"""The DDS side of a ROS 2 system: one participant, ROS-named topics, ROS 2's QoS profiles.

By default all traffic stays on this machine: the shipped Cyclone DDS configuration
(``baornn_torch/data/dds/loopback.xml``) binds the loopback interface, allows no multicast and
discovers its peers by unicast at 127.0.0.1, probing each participant's port there every second for as
long as it runs (a robot driver started or restarted at any time is found within a second or two).
To that file :func:`dds_config` adds this machine's own addresses as unicast-only interfaces: ROS 2's
default middleware, Fast DDS, advertises a machine's network addresses even under
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, and Cyclone reaches an advertised address only through an
interface of its own. A packet to one's own address never leaves the machine. ``CYCLONEDDS_URI`` set in
the environment replaces all of it (a lab network), and ``ros.domain_id`` is the ROS_DOMAIN_ID both
sides must share.
"""

from __future__ import annotations

import os
import socket
import struct
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

from ..errors import ConfigError, require

LOOPBACK_CONFIG = Path(__file__).resolve().parent.parent / "data" / "dds" / "loopback.xml"
#: for the ROS 2 side on Fast DDS, to keep its own traffic on loopback (FASTRTPS_DEFAULT_PROFILES_FILE)
FASTDDS_LOOPBACK_PROFILE = LOOPBACK_CONFIG.with_name("fastdds_loopback.xml")
CYCLONE_NS = "https://cdds.io/config"
#: ROS_DOMAIN_ID's range as Cyclone DDS maps it onto UDP ports (ROS 2 documents 0-101 for every OS, 0-232 on Linux)
DOMAIN_IDS = range(0, 233)
_SIOCGIFADDR = 0x8915  # Linux's ioctl for an interface's IPv4 address


def host_addresses() -> list[str]:
    """This machine's own IPv4 addresses, loopback's left out (those Fast DDS advertises in its
    discovery): one per interface that has one, in the kernel's order; none where they cannot be read."""
    addresses = []
    try:
        names = [name for _, name in socket.if_nameindex()]
    except OSError:
        return addresses
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:  # no packet is sent: an ioctl per interface
        for name in names:
            try:
                import fcntl

                raw = fcntl.ioctl(probe.fileno(), _SIOCGIFADDR, struct.pack("256s", name[:15].encode()))
            except (OSError, ImportError):
                continue  # no IPv4 address, or not Linux
            address = socket.inet_ntoa(raw[20:24])
            if not address.startswith("127.") and address not in addresses:
                addresses.append(address)
    return addresses


def loopback_config(addresses: list[str]) -> str:
    """The shipped loopback configuration as XML text, with each of ``addresses`` (this machine's own)
    added as an interface of unicast only: Cyclone then reaches a local Fast DDS participant at the
    addresses it advertises, and still sends no multicast and probes no peer but 127.0.0.1."""
    ET.register_namespace("", CYCLONE_NS)
    root = ET.parse(LOOPBACK_CONFIG).getroot()
    interfaces = root.find(f".//{{{CYCLONE_NS}}}Interfaces")
    for address in addresses:
        ET.SubElement(
            interfaces, f"{{{CYCLONE_NS}}}NetworkInterface", {"address": address, "multicast": "false", "presence_required": "false"}
        )
    return ET.tostring(root, encoding="unicode")


def _import_cyclonedds():
    try:
        import cyclonedds  # noqa: F401
    except ImportError as exc:
        raise ConfigError("the ROS 2 node needs the cyclonedds package: pip install 'baornn_torch[ros]'") from exc


def dds_config() -> str:
    """The Cyclone DDS configuration in use: ``CYCLONEDDS_URI`` where set, else the shipped loopback file
    with this machine's own addresses (:func:`loopback_config`), set into the environment here as XML
    text, before any participant exists, so Cyclone reads it."""
    uri = os.environ.get("CYCLONEDDS_URI")
    if not uri:
        uri = loopback_config(host_addresses())
        os.environ["CYCLONEDDS_URI"] = uri
    return uri


def describe_config(uri: str) -> str:
    """One line for the start's report: the user's file, or the shipped one and the addresses it adds."""
    if not uri.lstrip().startswith("<"):
        return uri
    root = ET.fromstring(uri)
    addresses = [i.get("address") for i in root.iter(f"{{{CYCLONE_NS}}}NetworkInterface")]
    own = [a for a in addresses if a != "127.0.0.1"]
    return f"loopback ({LOOPBACK_CONFIG.name}" + (f"; unicast to this machine's {', '.join(own)} too)" if own else ")")


class QoSProfile:
    """ROS 2's QoS profiles as Cyclone DDS policies."""

    @staticmethod
    def default():
        """rmw_qos_profile_default: reliable, volatile, keep-last 10 (commands, joint states, status)."""
        from cyclonedds.qos import Policy, Qos
        from cyclonedds.util import duration

        return Qos(Policy.Reliability.Reliable(duration(milliseconds=100)), Policy.Durability.Volatile, Policy.History.KeepLast(10))

    @staticmethod
    def sensor_data():
        """rmw_qos_profile_sensor_data: best-effort, volatile, keep-last 5 (streamed points, the measured tool).
        A best-effort reader matches a reliable writer too."""
        from cyclonedds.qos import Policy, Qos

        return Qos(Policy.Reliability.BestEffort, Policy.Durability.Volatile, Policy.History.KeepLast(5))


PROFILES = {"default": QoSProfile.default, "sensor_data": QoSProfile.sensor_data}


def qos(name: str, what: str):
    """The QoS profile ``name`` (default | sensor_data) for the config key ``what``."""
    require(name in PROFILES, ConfigError, f"{what} must be one of {sorted(PROFILES)}, got {name!r}")
    return PROFILES[name]()


def check_topic(name: str, what: str) -> str:
    """A ROS 2 topic name: absolute, of letters, digits, ``_`` and ``/``."""
    ok = isinstance(name, str) and name.startswith("/") and len(name) > 1 and all(c.isalnum() or c in "_/" for c in name)
    require(
        ok and "//" not in name and not name.endswith("/"),
        ConfigError,
        f"{what} must be an absolute ROS 2 topic name like /joint_states, got {name!r}",
    )
    return name


class Bus:
    """One DDS participant in ROS 2's domain ``domain_id``, with ROS-named readers and writers."""

    def __init__(self, domain_id: int) -> None:
        _import_cyclonedds()
        require(
            isinstance(domain_id, int) and domain_id in DOMAIN_IDS,
            ConfigError,
            f"ros.domain_id must be a whole number in 0..232 (ROS_DOMAIN_ID), got {domain_id!r}",
        )
        from cyclonedds.domain import DomainParticipant

        self.config = describe_config(dds_config())
        self.domain_id = domain_id
        self.participant = DomainParticipant(domain_id)
        self._topics = {}

    def _topic(self, name: str, kind):
        from cyclonedds.topic import Topic

        from .messages import dds_topic_name

        key = dds_topic_name(name)
        if key not in self._topics:
            self._topics[key] = Topic(self.participant, key, kind)
        return self._topics[key]

    def writer(self, topic: str, kind, profile: str = "default"):
        """A writer of ``kind`` on the ROS topic ``topic``."""
        from cyclonedds.pub import DataWriter

        return DataWriter(self.participant, self._topic(topic, kind), qos(profile, f"the QoS of {topic}"))

    def reader(self, topic: str, kind, profile: str = "default"):
        """A reader of ``kind`` on the ROS topic ``topic``."""
        from cyclonedds.sub import DataReader

        return DataReader(self.participant, self._topic(topic, kind), qos(profile, f"the QoS of {topic}"))

    def waitset(self, *readers):
        """A wait set that wakes when any of ``readers`` has data."""
        from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet

        waitset = WaitSet(self.participant)
        for reader in readers:
            waitset.attach(ReadCondition(reader, SampleState.Any | ViewState.Any | InstanceState.Any))
        return waitset


#: the longest one wait on the bus blocks [s]: Python runs a signal's handler only once the DDS call returns, so
#: a program in a longer wait (the sim in lockstep, waiting up to sim.lockstep_timeout for its command) would not
#: stop when told to (a sim sent SIGINT after its node had ended took 30 s to stop)
WAIT_SLICE_S = 0.1


def wait_for_data(waitset, seconds: float) -> None:
    """Block until a reader of ``waitset`` has data or ``seconds`` pass, at most :data:`WAIT_SLICE_S` (the
    callers loop until what they wait for has come)."""
    waitset.wait(max(1, int(min(seconds, WAIT_SLICE_S) * 1e9)))


class RateLimitedLog:
    """One stderr line per problem, each distinct kind at most once a second (with how many were left out)."""

    def __init__(self, program: str, clock) -> None:
        self.program, self.clock, self._last, self._skipped = program, clock, {}, {}

    def __call__(self, kind: str, line: str) -> None:
        now = self.clock()
        if now - self._last.get(kind, -1e9) < 1.0:
            self._skipped[kind] = self._skipped.get(kind, 0) + 1
            return
        skipped = self._skipped.pop(kind, 0)
        more = f" ({skipped} more like it in the last second)" if skipped else ""
        print(f"{self.program}: {line}{more}", file=sys.stderr, flush=True)
        self._last[kind] = now
