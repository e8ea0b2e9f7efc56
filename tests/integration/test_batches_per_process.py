"""A lockstep tick under `up` puts one message per receiving process (docs/design.md,
"Batches"): the channel's deliveries to the five agents of one process travel as one batch
(keys.receiver_group), the agents' messages for the channel as one, and the coordinator's
status with its commands. The receivers still see every message one by one: the trace's facts
and parity with `run` are test_runtime.py's."""

from __future__ import annotations

import collections
import threading

import pytest
from runtime_helpers import UpRun

from distrecon.protocol import keys
from distrecon.transport.zenoh_bus import SessionOptions, ZenohBus

pytestmark = pytest.mark.slow


def test_a_lockstep_tick_sends_each_process_one_batch(tmp_path):
    with UpRun("patrol5.toml", tmp_path / "up", "--engine", "kinematic", "--duration", "10", "--no-report") as up:
        manifest = up.manifest()
        assert manifest["batch"] and "agents/r1.r5" in manifest["processes"]
        # a session that does not unpack batches sees the envelopes, and whatever goes out alone
        plain = ZenohBus(SessionOptions(connect=(manifest["hub"],)), manifest["run"])
        seen: collections.Counter[str] = collections.Counter()
        lock = threading.Lock()

        def count(key: str, payload: bytes) -> None:
            with lock:
                seen[key] += 1

        with plain:
            for pattern in (keys.aux_batch() + "/**", keys.aux_tick(keys.agent_dest("*")), keys.status(),
                            keys.nominal("*"), "mesh/**"):
                plain.subscribe(pattern, count)
            code, _, stderr = up.wait()
        assert code == 0, stderr
    ticks = seen[keys.aux_batch("to/world")]  # the channel's downlink, one batch a tick
    assert ticks >= 50, seen  # most of the run's 200 ticks were seen
    # the five agents' deliveries: one batch a tick for their process, none per agent (but the
    # first tick's, before the channel heard the process's status)
    assert seen[keys.aux_batch(keys.receiver_group("agents/r1.r5"))] >= ticks - 1
    per_agent = sum(n for key, n in seen.items() if key.startswith(keys.aux_batch("to/agent/")))
    alone = sum(n for key, n in seen.items() if key.startswith("aux/agent/"))
    assert per_agent + alone <= 5, seen
    # what the agents publish for the channel: one batch a tick, nothing alone
    assert seen[keys.aux_batch(keys.receiver_group(keys.CHANNEL))] >= ticks - 1
    assert not any(key.startswith("mesh/") or key.endswith("/nominal") for key in seen), seen
    # the coordinator's status inside its commands' batch, never alone
    assert seen[keys.aux_batch("cmd")] >= ticks and seen[keys.status()] == 0, seen
