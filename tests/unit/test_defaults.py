"""Every default of a world file is written once, in `world.model`'s dataclasses: a key a file
leaves out loads as its field's default, and `world.load` reads the default from the field
(changing the field changes what a world without the key loads to)."""

import dataclasses

import pytest

from distrecon.world import model
from distrecon.world.load import from_dict

BASE = {"duration": 10.0, "arena": {"x": [-2, 2], "y": [-2, 2]}, "communication": {"range": 2.5},
        "safety": {"radius": 0.4, "gamma": 2.0}, "control": {"rate": 20.0},
        "robots": [{"id": "a", "start": [-1, 0, 0], "dynamics": "single_integrator", "speed_limit": 1.0},
                   {"id": "b", "start": [1, 0, 0], "dynamics": "single_integrator", "speed_limit": 1.0}]}
# every optional table given, and empty: each of its keys takes its default
EMPTY = dict(BASE, patrol={}, runtime={}, nominal={}, pybullet={}, data={}, local={},
             channel={"uplink": {"burst": {}}, "downlink": {}},
             reconnection={"policy": "nominal", "phi": {}, "hold": {}, "window": {"mode": "periodic", "length": 10.0}})


def test_tables_left_empty_load_as_the_dataclasses_defaults():
    w = from_dict(EMPTY)
    assert w.seed == 0 and w.engine == "kinematic"
    assert w.safety == model.Safety(radius=0.4, gamma=2.0)
    assert w.control == model.Control(rate=20.0)
    assert (w.patrol, w.runtime, w.nominal, w.pybullet, w.data, w.local) == (
        model.Patrol(), model.Runtime(), model.Nominal(), model.PyBulletOptions(), model.DataConfig(),
        model.LocalLayer())
    assert w.channel == model.ChannelConfig(uplink=model.LinkConfig(burst=model.Burst()))
    r = w.reconnection
    assert (r.phi, r.hold, r.window) == (model.Phi(), model.Hold(), model.Window(mode="periodic", length=10.0))
    assert (r.accept_infeasible, r.reach, r.reach_margin, r.replan, r.lost_after, r.order) == (
        False, "task", None, "none", 1.0, "weights")
    # the tables left out entirely: the same world (but for the burst model an empty table switches on)
    assert from_dict(BASE) == dataclasses.replace(w, channel=model.ChannelConfig())


# a field of each table (a default the loader once restated) and another value it may take
CHANGED = [(model.Control, "dense_max_robots", 3), (model.Control, "polygon_sides", 16),
           (model.Runtime, "cmd_timeout", 0.75), (model.Runtime, "max_unsolved_share", 0.5),
           (model.Patrol, "arrive_radius", 0.3), (model.LinkConfig, "reorder_delay", 0.2),
           (model.Burst, "loss_bad", 0.5), (model.ChannelConfig, "queue_limit", 99),
           (model.DataConfig, "item_period", 3.0), (model.LocalLayer, "after", 0.1),
           (model.PyBulletOptions, "physics_rate", 480.0), (model.Phi, "gain", 0.7),
           (model.Hold, "dwell", 2.0), (model.Reconnection, "lost_after", 2.0), (model.Window, "start", 1.0),
           (model.Safety, "class_k", "cubic"), (model.World, "seed", 7)]


@pytest.mark.parametrize("cls,name,value", CHANGED, ids=lambda v: getattr(v, "__name__", str(v)))
def test_the_loader_reads_each_default_from_its_field(monkeypatch, cls, name, value):
    assert name in {f.name for f in dataclasses.fields(cls)}
    monkeypatch.setattr(cls, name, value)  # the class attribute: the field's default as the loader reads it
    w = from_dict(EMPTY)
    where = {model.Control: w.control, model.Runtime: w.runtime, model.Patrol: w.patrol,
             model.LinkConfig: w.channel.uplink, model.Burst: w.channel.uplink.burst, model.ChannelConfig: w.channel,
             model.DataConfig: w.data, model.LocalLayer: w.local, model.PyBulletOptions: w.pybullet,
             model.Phi: w.reconnection.phi, model.Hold: w.reconnection.hold, model.Reconnection: w.reconnection,
             model.Window: w.reconnection.window, model.Safety: w.safety, model.World: w}[cls]
    assert getattr(where, name) == value
