"""CycloneDDS plumbing shared by the `unitree` robot backend and the DDS-speaking sim robot: which network
interface and domain a participant uses, and the QoS of Unitree's low-level topics.

**Interface.** Cyclone picks one network interface by default; on a G1 the robot's computers are on
192.168.123.0/24 behind a wired NIC (`--interface enp2s0`, say), so the interface is named explicitly. The
`loopback` interface is special-cased: the participant talks only to 127.0.0.1, with unicast discovery (Linux's
`lo` has no multicast) and no multicast at all, so tests and `--target sim --transport dds` never put a packet
on a real network.

**QoS.** The command writer is reliable with a history of one: a reliable writer matches both reliable and
best-effort readers (the robot's reader QoS is its own), and with keep-last-1 it never blocks on a slow
reader: only the newest command matters. State readers are best-effort (they match any writer).
"""

from __future__ import annotations

import threading
from typing import Any
from xml.sax.saxutils import quoteattr

from cyclonedds.core import Entity, Policy, Qos
from cyclonedds.domain import Domain, DomainParticipant
from cyclonedds.util import duration

from ufo_core.errors import UfoError

LOOPBACK = "loopback"
#: Unitree's robots use domain 0.
DEFAULT_DOMAIN = 0

COMMAND_WRITER_QOS = Qos(Policy.Reliability.Reliable(duration(milliseconds=2)), Policy.History.KeepLast(1))
STATE_READER_QOS = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(4))
#: The sim's command reader: reliable with room for a burst, so that every command sent on loopback is
#: received and checked (tests count them exactly).
COMMAND_READER_QOS = Qos(Policy.Reliability.Reliable(duration(milliseconds=2)), Policy.History.KeepLast(64))
STATE_WRITER_QOS = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(1))


class DdsError(UfoError):
    """A DDS domain that cannot be joined as asked (a bad interface, a conflicting configuration)."""


def config_xml(interface: str | None) -> str | None:
    """The Cyclone configuration for `interface`: None keeps Cyclone's own choice (or `CYCLONEDDS_URI`)."""
    if interface is None:
        return None
    if interface == LOOPBACK:
        general = ('<Interfaces><NetworkInterface address="127.0.0.1"/></Interfaces>'
                   "<AllowMulticast>false</AllowMulticast>")
        discovery = ("<Discovery><ParticipantIndex>auto</ParticipantIndex>"
                     "<MaxAutoParticipantIndex>30</MaxAutoParticipantIndex>"
                     '<Peers><Peer Address="127.0.0.1"/></Peers></Discovery>')
    else:
        general, discovery = f"<Interfaces><NetworkInterface name={quoteattr(interface)}/></Interfaces>", ""
    return (f'<CycloneDDS xmlns="https://cdds.io/config"><Domain Id="any"><General>{general}</General>'
            f"{discovery}</Domain></CycloneDDS>")


_domains: dict[int, tuple[Domain | None, str | None]] = {}
_lock = threading.Lock()


def participant(domain_id: int, interface: str | None) -> DomainParticipant:
    """A participant of `domain_id` on `interface`. A process configures a domain once (Cyclone's rule), so
    a second participant of the same domain must ask for the same interface (the backend and the sim robot
    share a process in tests)."""
    if not 0 <= domain_id <= 232:
        raise DdsError(f"DDS domain id {domain_id}: use 0 to 232 (Unitree's robots use {DEFAULT_DOMAIN})")
    xml = config_xml(interface)
    with _lock:
        if domain_id in _domains:
            if _domains[domain_id][1] != xml:
                raise DdsError(f"DDS domain {domain_id} is already configured in this process for another "
                               f"interface; use one interface per domain and process (asked for {interface!r})")
        else:
            try:
                _domains[domain_id] = (Domain(domain_id, xml) if xml is not None else None, xml)
            except Exception as exc:  # Cyclone's DDSException for an unknown interface or a bad configuration
                raise DdsError(f"cannot join DDS domain {domain_id} on interface {interface!r} ({exc}): check the "
                               "name with `ip addr` (the NIC on the robot's network, e.g. enp2s0)") from None
    return DomainParticipant(domain_id)


def close(*entities: Any) -> None:
    """Delete DDS entities now, children first (cyclonedds-python keeps every entity alive in a registry, so
    dropping the Python reference does not free it)."""
    for entity in entities:
        if isinstance(entity, Entity):
            entity.__del__()
