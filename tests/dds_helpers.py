"""DDS test helpers: a domain id no one on this host uses, so that tests (and anything else on
the host speaking DDS) never meet. Every DDS participant of the tests runs on the loopback-only
Cyclone config (codec.LOOPBACK_CYCLONE_CONFIG, the default of DdsBus without CYCLONEDDS_URI)."""

from __future__ import annotations

import random
import socket

from distrecon.bridges.ros2.codec import DDS_MAX_PARTICIPANTS, DOMAIN_ID_MAX

# Cyclone's (and the DDSI-RTPS specification's) default port mapping: PB + DG * domain + d1 (d3)
# + PG * participant index are a participant's unicast discovery (user) ports
PB, DG, PG, D1, D3 = 7400, 250, 2, 10, 11


def domain_ports(domain: int) -> list[int]:
    """The unicast ports the participants of a domain bind on this host (indices 0..max-1)."""
    return [PB + DG * domain + d + PG * i for i in range(DDS_MAX_PARTICIPANTS) for d in (D1, D3)]


def _free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))  # conflicts with a participant bound to any address too
        except OSError:
            return False
    return True


def free_domain(low: int = 100) -> int:
    """A ROS_DOMAIN_ID in low..232 whose ports are all free on this host (tests running at the
    same time pick another one, with a high probability; none of them ever leaves loopback)."""
    candidates = list(range(low, DOMAIN_ID_MAX + 1))
    random.shuffle(candidates)
    for domain in candidates:
        if all(_free(p) for p in domain_ports(domain)):
            return domain
    raise RuntimeError(f"no free DDS domain in {low}..{DOMAIN_ID_MAX} on this host")
