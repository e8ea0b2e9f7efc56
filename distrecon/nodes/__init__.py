"""Process shells: the event loop, liveliness, counters and clocks around each core.

    base.py         Node (inbox, decoder, counters, liveliness, status), Clock, RunClock
    world.py        the world process (an engine behind the world contract)
    agent.py        agent processes (one or several robots)
    coordinator.py  the coordinator process
    channel.py      the channel process
    recorder.py     the recorder process (the trace)
"""
