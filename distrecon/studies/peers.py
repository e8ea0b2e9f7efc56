"""The far ends of `bench`'s round-trip measurements, each a process of its own:

    python -m distrecon.studies.peers pong HUB RUN   answers every `ping` with a `pong`
    python -m distrecon.studies.peers echo HUB RUN   decodes states, says `echo/done` per tick

Only `studies.bench` starts them (loopback, its own run id); they stop on SIGTERM.
"""

from __future__ import annotations

import sys
import threading

import msgpack

from distrecon.protocol import schemas
from distrecon.stopping import stop_on_signals
from distrecon.transport.zenoh_bus import SessionOptions, ZenohBus


def _pong(hub: str, run: str) -> int:
    """The other end of `zenoh_round_trip`."""
    stop = threading.Event()
    stop_on_signals(stop)
    with ZenohBus(SessionOptions(connect=(hub,)), run) as bus:
        bus.subscribe("ping", lambda key, data: bus.publish("pong", data))
        bus.token("alive/pong")
        stop.wait()
    return 0


def _echo(hub: str, run: str) -> int:
    """The other end of `messages`: decodes what arrives, says done once a tick is complete."""
    stop = threading.Event()
    stop_on_signals(stop)
    decoder = schemas.Decoder([f"r{i + 1}" for i in range(1000)])
    seen: dict[str, int] = {}
    with ZenohBus(SessionOptions(connect=(hub,)), run) as bus:
        def on(key, data):
            n = key.split("/")[1]
            if key.endswith("/team"):
                for msg in msgpack.unpackb(data, raw=False)["states"]:
                    decoder.check(msg)
                bus.publish("echo/done", b"")
                return
            decoder.decode(data)
            seen[n] = seen.get(n, 0) + 1
            if seen[n] == int(n):
                seen[n] = 0
                bus.publish("echo/done", b"")
        bus.subscribe("bench/**", on)
        bus.token("alive/echo")
        stop.wait()
    return 0


def main(argv: list[str]) -> int:
    if len(argv) == 3 and argv[0] in ("pong", "echo"):
        return (_pong if argv[0] == "pong" else _echo)(argv[1], argv[2])
    print("usage: python -m distrecon.studies.peers pong|echo HUB RUN", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
