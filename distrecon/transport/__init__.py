"""The transport: the only package that imports zenoh.

    bus.py        the Bus protocol nodes see (RawBus for bridges), MemoryBus (a fake), Inbox
    zenoh_bus.py  SessionOptions (loopback, multicast off by default) and ZenohBus
    router.py     a Zenoh router process
"""
