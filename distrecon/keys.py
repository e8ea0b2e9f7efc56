"""Key expressions: the only module that spells them.

Every key lives under `distrecon/<run>/`, so concurrent runs (and parallel tests) never see
each other. Relative keys (`robot/<id>/state`) are also the topics of a trace.

    robot/<id>/state      RobotState     world (or a robot bridge)
    robot/<id>/cmd        Command        coordinator
    robot/<id>/nominal    Nominal        agent <id>
    coord/status          CoordStatus    coordinator
    run/end               RunEnd         world, once its run is over
    node/<name>/status    NodeStatus     every process, about once a second
    alive/<name>          liveliness token of each process (name: world, coordinator,
                          recorder, agent/<id>, ...)
"""

from __future__ import annotations

ROOT = "distrecon"


def state(robot: str) -> str:
    return f"robot/{robot}/state"


def cmd(robot: str) -> str:
    return f"robot/{robot}/cmd"


def nominal(robot: str) -> str:
    return f"robot/{robot}/nominal"


def status() -> str:
    return "coord/status"


def run_end() -> str:
    return "run/end"


def node_status(name: str) -> str:
    return f"node/{name}/status"


def alive(name: str) -> str:
    return f"alive/{name}"


def agent_name(robot: str) -> str:
    return f"agent/{robot}"


def absolute(run: str, relative: str) -> str:
    """The full key of a relative key in run `run`."""
    return f"{ROOT}/{run}/{relative}"


def relative(run: str, key: str) -> str:
    """The relative key (trace topic) of a full key of run `run`."""
    prefix = f"{ROOT}/{run}/"
    if not key.startswith(prefix):
        raise ValueError(f"{key!r} is not under {prefix!r}")
    return key[len(prefix):]


def kind(relative_key: str) -> tuple[str, str | None]:
    """('state', 'r1') for 'robot/r1/state', ('status', None) for 'coord/status'."""
    parts = relative_key.split("/")
    if len(parts) == 3 and parts[0] == "robot":
        return parts[2], parts[1]
    if relative_key == status():
        return "status", None
    if relative_key == run_end():
        return "end", None
    if len(parts) >= 3 and parts[0] == "node" and parts[-1] == "status":
        return "node_status", "/".join(parts[1:-1])
    return relative_key, None
