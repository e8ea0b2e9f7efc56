"""A Zenoh router process (`distrecon router`): what multi-host runs connect to; zenohd is not
needed. It holds no run logic: it routes, and with `distrecon deploy`'s config it checks
credentials and access rules."""

from __future__ import annotations

import json
import logging
import threading

from distrecon.errors import UsageError
from distrecon.stopping import stop_on_signals
from distrecon.transport.zenoh_bus import SessionOptions, ZenohBus

log = logging.getLogger(__name__)

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def serve(listen: list[str] | None = None, config_file: str | None = None) -> int:
    """Run a router until SIGINT or SIGTERM. listen: endpoints (default DEFAULT_LISTEN, loopback);
    config_file: a Zenoh config used as is (its mode must be router)."""
    options = SessionOptions(mode="router", listen=tuple(listen or [DEFAULT_LISTEN]), config_file=config_file)
    conf = options.config()
    if json.loads(conf.get_json("mode")) != "router":
        raise UsageError(f"{config_file}: mode is {conf.get_json('mode')}, not router")
    stop = threading.Event()
    stop_on_signals(stop)
    with ZenohBus(options, "router"):
        log.info("zenoh router listening on %s%s; Ctrl-C to stop", ", ".join(json.loads(conf.get_json("listen/endpoints"))),
                 ", access control on" if "true" in conf.get_json("access_control/enabled") else "")
        stop.wait()
    return 0
