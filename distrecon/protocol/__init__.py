"""The wire, spelled once: what crosses a process boundary and what a trace holds.

    keys.py       key expressions (the only module that spells them)
    schemas.py    message schemas: encode, decode, validate, JSON schemas
    processes.py  the process table: names, roles, who waits for whom
    trace.py      trace files (MCAP): writer, reader, the meta record
"""
