"""The Fast DDS profile the ROS 2 processes default to: shared memory and loopback UDP only, and never
over a profile the user set."""

from __future__ import annotations

import xml.etree.ElementTree as ET

from ros.launch import FASTDDS_PROFILE, default_discovery

NS = {"dds": "http://www.eprosima.com"}


def test_defaults_keep_dds_on_this_machine_with_shared_memory() -> None:
    env: dict[str, str] = {}
    default_discovery(env)
    assert env == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "FASTDDS_DEFAULT_PROFILES_FILE": str(FASTDDS_PROFILE)}


def test_a_users_own_choices_are_kept() -> None:
    own = {"FASTDDS_DEFAULT_PROFILES_FILE": "/etc/my-dds.xml"}
    default_discovery(own)
    assert own["FASTDDS_DEFAULT_PROFILES_FILE"] == "/etc/my-dds.xml"
    legacy = {"FASTRTPS_DEFAULT_PROFILES_FILE": "/etc/old.xml"}
    default_discovery(legacy)
    assert "FASTDDS_DEFAULT_PROFILES_FILE" not in legacy
    subnet = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}
    default_discovery(subnet)
    assert subnet == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}, "beyond localhost the user's DDS setup rules"


def test_profile_offers_only_shared_memory_and_loopback_udp() -> None:
    root = ET.parse(FASTDDS_PROFILE).getroot()
    transports = {
        d.findtext("dds:transport_id", default="", namespaces=NS): d
        for d in root.iterfind(".//dds:transport_descriptor", NS)
    }
    kinds = {tid: d.findtext("dds:type", default="", namespaces=NS) for tid, d in transports.items()}
    assert sorted(kinds.values()) == ["SHM", "UDPv4"]
    udp = next(d for d in transports.values() if d.findtext("dds:type", namespaces=NS) == "UDPv4")
    assert [a.text for a in udp.iterfind("dds:interfaceWhiteList/dds:address", NS)] == ["127.0.0.1"]
    participant = root.find(".//dds:participant", NS)
    assert participant is not None and participant.get("is_default_profile") == "true"
    assert participant.findtext(".//dds:useBuiltinTransports", namespaces=NS) == "false"
    used = [t.text or "" for t in participant.iterfind(".//dds:userTransports/dds:transport_id", NS)]
    assert sorted(used) == sorted(transports)
