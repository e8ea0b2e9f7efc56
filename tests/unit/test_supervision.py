"""`up`'s decisions as pure functions, known answers: the process plan (launch.plan.plan), whether
a child's exit fails the run (exit_verdict) and whether it is restarted (restart_decision),
time passed in."""

import sys
from pathlib import Path

import pytest

from distrecon.launch.plan import AGENT_GULP, OFF_PATH_NICE, RECORDER_GULP, ProcessSpec, plan
from distrecon.launch.supervision import EARLY_EXIT_GRACE, GiveUp, Restart, exit_verdict, restart_decision
from distrecon.world.load import load_world
from distrecon.world.model import Runtime

ROOT = Path(__file__).resolve().parents[2]
PY = (sys.executable, "-m", "distrecon")
HUB = ["--connect", "tcp/127.0.0.1:7447"]


@pytest.fixture(scope="module")
def patrol5():
    return load_world(ROOT / "worlds" / "patrol5.toml")


def test_the_plan_of_a_lockstep_run(patrol5):
    specs = plan(patrol5, "patrol5.toml", "run-1", lambda name: HUB, Path("/o"), "lockstep", {})
    gulp = f"{min(0.05, RECORDER_GULP * patrol5.control.dt):g}"
    common = ("--clock", "lockstep")
    after = ("--announce-after", "recorder", "--run", "run-1", *HUB)
    agents = tuple(a for r in ("r1", "r2", "r3", "r4", "r5") for a in ("--robot", r))
    assert specs == [
        ProcessSpec("recorder", PY + ("recorder", "patrol5.toml", "--out", "/o", *common, "--run", "run-1", *HUB,
                                      "--gulp", gulp), Path("/o/logs/recorder.log"), announces=("recorder",)),
        ProcessSpec("coordinator", PY + ("coordinator", "patrol5.toml", "--batch-commands", *common, *after),
                    Path("/o/logs/coordinator.log"), restartable=True, resumes=True, announces=("coordinator",)),
        ProcessSpec("channel", PY + ("channel", "patrol5.toml", *common, *after), Path("/o/logs/channel.log"),
                    restartable=True, announces=("channel",)),
        ProcessSpec("agents/r1.r5", PY + ("agent", "patrol5.toml", *agents, *common, *after),
                    Path("/o/logs/agents-r1.r5.log"), restartable=True,
                    announces=("agent/r1", "agent/r2", "agent/r3", "agent/r4", "agent/r5")),
        ProcessSpec("world", PY + ("world", "patrol5.toml", "--require", "recorder", *common, "--run", "run-1", *HUB),
                    Path("/o/logs/world.log"), restartable=True, resumes=True, announces=("world",))]


def test_the_plan_with_a_router_faults_overrides_and_real_time(patrol5):
    specs = plan(patrol5, "w.toml", "r", lambda name: [f"--for-{name}"], Path("/o"), "realtime",
                 {"control.rate": 10.0}, faults="/abs/loss10.toml", router=["--listen", "tcp/127.0.0.1:7447"])
    router, recorder, *_, agents, world = specs
    assert router == ProcessSpec("router", PY + ("router", "--listen", "tcp/127.0.0.1:7447"), Path("/o/logs/router.log"))
    assert world.argv[-5:] == ("--for-world", "--faults", "/abs/loss10.toml", "--set", "control.rate=10.0")
    assert agents.nice == OFF_PATH_NICE and agents.argv[-2:] == ("--gulp", f"{AGENT_GULP * patrol5.control.dt:g}")
    assert [s.nice for s in specs if s is not agents] == [0] * 5


def test_the_plan_without_a_world_or_channel(patrol5):
    names = [s.name for s in plan(patrol5, "w.toml", "r", lambda n: [], Path("/o"), "realtime", {},
                                  without=frozenset({"world", "channel"}))]
    assert names == ["recorder", "coordinator", "agents/r1.r5"]
    deployed = plan(patrol5, "w.toml", "r", lambda n: [], Path("/o"), "realtime", {}, deployed=True)
    assert [s.name for s in deployed if s.name.startswith("agent")] == [f"agent/r{k}" for k in range(1, 6)]


def test_the_plan_of_sharded_coordinators(patrol5):
    """up --shards M: a process per shard, logged as its user (coordinator-<i>.log), restarted
    and resumed as the coordinator; M = 1 is the plan of today's run, spec for spec."""
    direct = load_world(ROOT / "worlds" / "patrol5.toml", overrides={"runtime.aux": "direct"})
    specs = plan(direct, "w.toml", "r", lambda name: HUB, Path("/o"), "lockstep", {}, shards=2)
    shards = [s for s in specs if s.name.startswith("coordinator")]
    assert [(s.name, s.log_path, s.announces) for s in shards] == [
        ("coordinator/0", Path("/o/logs/coordinator-0.log"), ("coordinator/0",)),
        ("coordinator/1", Path("/o/logs/coordinator-1.log"), ("coordinator/1",))]
    assert all(s.restartable and s.resumes for s in shards)
    assert [s.argv[3:7] for s in shards] == [("coordinator", "w.toml", "--shard", f"{i}/2") for i in range(2)]
    assert specs[-1].name == "world" and specs[-1].argv[3:9] == ("world", "w.toml", "--require", "recorder", "--shards", "2")
    assert plan(patrol5, "w.toml", "r", lambda name: HUB, Path("/o"), "lockstep", {}, shards=1) == \
        plan(patrol5, "w.toml", "r", lambda name: HUB, Path("/o"), "lockstep", {})


@pytest.mark.parametrize("returncode,ended,first_seen,now,verdict", [
    (0, True, 10.0, 10.0, "expected"),  # the run ended: a clean exit is the end of it
    (0, False, 10.0, 10.0, "wait"),  # clean, before up saw run/end: it may be on its way
    (0, False, 10.0, 10.0 + EARLY_EXIT_GRACE - 1e-6, "wait"),
    (0, False, 10.0, 10.0 + EARLY_EXIT_GRACE, "failed"),  # no run/end came in time
    (1, True, 10.0, 10.0, "failed"),  # an error exit is one even after the end
    (-9, False, 10.0, 10.0, "failed"),  # killed
])
def test_exit_verdict(returncode, ended, first_seen, now, verdict):
    assert exit_verdict(returncode, ended, first_seen, now) == verdict


ON_FAILURE = Runtime(restart="on-failure", max_restarts=3, restart_delay=0.0)


@pytest.mark.parametrize("runtime,restartable,restarts,ended,answer", [
    (Runtime(), True, 0, False, GiveUp("runtime.restart is 'never'")),  # the default never restarts
    (ON_FAILURE, True, 0, False, Restart(at=100.0, count=1)),  # no delay: now
    (Runtime(restart="on-failure", restart_delay=1.5), True, 2, False, Restart(at=101.5, count=3)),
    (ON_FAILURE, True, 3, False, GiveUp("restarted 3 times already (runtime.max_restarts)")),
    (Runtime(restart="on-failure", max_restarts=0), True, 0, False,
     GiveUp("restarted 0 times already (runtime.max_restarts)")),
    (ON_FAILURE, False, 0, False, GiveUp("not a restartable process")),  # the recorder, the router
    (ON_FAILURE, True, 0, True, GiveUp("the run has ended")),
])
def test_restart_decision(runtime, restartable, restarts, ended, answer):
    assert restart_decision(runtime, restartable, restarts, ended, now=100.0) == answer


def test_a_process_dying_again_and_again_is_restarted_max_restarts_times():
    rt, restarts, answers = Runtime(restart="on-failure", max_restarts=2, restart_delay=0.5), 0, []
    for now in (10.0, 20.0, 30.0):
        answer = restart_decision(rt, True, restarts, False, now)
        answers.append(answer)
        restarts = answer.count if isinstance(answer, Restart) else restarts
    assert answers == [Restart(10.5, 1), Restart(20.5, 2), GiveUp("restarted 2 times already (runtime.max_restarts)")]
