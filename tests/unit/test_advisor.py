"""The parameter advisor (control.advisor): candidates at c = c_max / margin, their deadlines."""

import pytest
from helpers import two_robot_dict, world_from

from distrecon.control import reach
from distrecon.control.advisor import advise, current, with_parameters
from distrecon.control.feasibility import analyse, check_edge
from distrecon.control.laws import adaptive_tp


def test_each_candidate_sits_at_the_margin_below_the_speed_limit_and_its_deadline_is_eq_15():
    world = world_from(two_robot_dict(speed=1.0, mode="periodic", length=30.0, t_max_trigger=None))
    ranked = advise(world, margin=1.25, rhos=(0.5, 0.9), alphas=(1.0, 3.0), ms=(2, 4))
    assert len(ranked) == 8
    for k in ranked:
        tuned = with_parameters(world, k.c, k.rho, k.alpha, k.m)
        # the demand grows with c, the capacity does not: at c_max / 1.25 the ratio is 1.25
        assert check_edge(tuned, 0, 1, n_sep=80, n_time=200).worst_ratio == pytest.approx(1.25, rel=1e-6)
        assert k.tp_max == pytest.approx(adaptive_tp(reach.h_max(world), k.c, k.rho, k.alpha))
        assert analyse(tuned).edges[0].feasible
    fitting = [k.tp_max for k in ranked if k.window_ok]
    assert fitting == sorted(fitting) and ranked[0].window_ok


def test_the_best_candidate_guarantees_a_shorter_deadline_than_the_shipped_parameters():
    """patrol5-like: rho = 0.9 makes the deadline nearly independent of the distance (|h|^0.1)."""
    world = world_from(two_robot_dict(speed=1.25, mode="periodic", length=30.0, t_max_trigger=None, rho=0.9,
                                      alpha=0.5, c=0.5))
    best, mine = advise(world)[0], current(world)
    assert mine.c == 0.5 and mine.rho == 0.9
    assert best.tp_max < mine.tp_max and best.over_floor < mine.over_floor


def test_nothing_to_tune_without_a_union_graph():
    world = world_from(two_robot_dict(), reconnection__union_graph=[])
    with pytest.raises(ValueError, match="nothing to tune"):
        advise(world)
