"""Sans-IO process logic: messages in, messages out, no transport, clock or engine of its own.

A process X is `cores/X.py` (its logic, unit-tested alone) plus `nodes/X.py` (its loop,
liveliness, counters and clock); the in-process runner (`launch.run`) drives the same cores.

    agent.py        a robot's agent: nominal patrol, data store and exchange messages
    exchange.py     bulk data: stores, beacons, bundles, in-sync reports
    coordinator.py  what the base knows of every robot, delay prediction, one control tick
    ticks.py        the run's ticks: which a state may claim, which the realtime coordinator computes now
    world.py        the world's command gate and watchdog
    channel.py      the lockstep channel: half ticks, deliveries, the mesh
    links.py        the link model: loss, bursts, delay, bandwidth, outages, partitions
"""
