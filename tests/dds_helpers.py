"""DDS test helpers: a domain id no one on this host uses, so that tests (and anything else on
the host speaking DDS) never meet. Every DDS participant of the tests runs on the loopback-only
Cyclone config (codec.LOOPBACK_CYCLONE_CONFIG, the default of DdsBus without CYCLONEDDS_URI)."""

from __future__ import annotations


def free_domain() -> int:
    """A ROS_DOMAIN_ID no participant on this host uses (dds.free_domain)."""
    from distrecon.bridges.ros2.dds import free_domain as free

    return free()
