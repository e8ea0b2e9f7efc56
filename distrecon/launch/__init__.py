"""Starting runs: in one process (`run.py`), as processes over Zenoh (`up.py`), or laid out for
several hosts (`deploy.py`). All read the process table (`protocol.processes`)."""
