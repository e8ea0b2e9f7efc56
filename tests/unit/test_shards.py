"""Sub-team coordinators (control/shards.py): the partition is balanced, deterministic and
stable; a shard keeps rows inside it exactly and its share of rows across the cut, and the
shares add up to the joint row (safety across the cut by construction); M = 1 is the joint QP."""

import tomllib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from distrecon.control import shards as S
from distrecon.control.qp import QPAssembler, Rows, build_qp

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


def grid(n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-20, 20, size=(n, 2))


# --- the partition -------------------------------------------------------------------------------

@settings(max_examples=60, deadline=None)
@given(st.integers(1, 120), st.integers(1, 70), st.integers(0, 2**31 - 1), st.sampled_from([1.0, 1e-6, 1e6]))
def test_the_partition_is_balanced_within_one_and_each_robot_has_one_shard(n, m, seed, scale):
    m = min(m, n)
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 2)) * scale
    if seed % 3 == 0:
        p = np.round(p)  # ties on the cut coordinate
    part = S.partition(p, m)
    counts = part.counts()
    assert counts.sum() == n and counts.max() - counts.min() <= 1 and counts.min() >= 1
    assert part.owner.shape == (n,) and part.owner.min() >= 0 and part.owner.max() < m
    again = S.partition(p.copy(), m)
    assert np.array_equal(again.owner, part.owner) and again.tree == part.tree  # deterministic
    # every robot lies in its shard's box (the boxes cover the plane without overlap)
    assert S._inside(part.boxes, part.owner, p, 0.0).all()


def test_the_regions_are_boxes_of_the_team_and_locate_agrees_away_from_ties():
    p = grid(400)
    part = S.partition(p, 8)
    assert np.array_equal(S.locate(part.tree, p), part.owner)  # no two robots share a cut coordinate
    assert S.update(part, p, 100.0) is part  # nothing moved: the same value


def test_a_robot_changes_shard_only_past_the_band():
    p = grid(200)
    part = S.partition(p, 4, band=1.0)
    k = 7
    s = part.owner[k]
    box = part.boxes[s]
    axis = next(a for a in range(2) if np.isfinite(box[a]).any())
    edge = box[axis, 1] if np.isfinite(box[axis, 1]) else box[axis, 0]
    sign = 1.0 if np.isfinite(box[axis, 1]) else -1.0
    q = p.copy()
    q[k, axis] = edge + sign * 0.9  # inside the band: stays
    assert S.update(part, q, 0.1).owner[k] == s
    q[k, axis] = edge + sign * 1.1  # past it: the region that holds it
    moved = S.update(part, q, 0.1)
    assert moved.owner[k] != s and moved.owner[k] == S.locate(part.tree, q)[k]
    assert (np.delete(moved.owner, k) == np.delete(part.owner, k)).all()


def test_a_lopsided_partition_is_cut_afresh_after_recut_after_seconds():
    p = grid(100)
    part = S.partition(p, 4, band=0.5, imbalance=0.1, recut_after=5.0)
    q = p.copy()
    q[part.owner == 0] += 100.0  # a whole shard drives far away: the others take some of its robots
    early = S.update(part, q, 1.0)
    assert early.t_cut == 0.0  # too soon to cut again: hysteresis only
    late = S.update(early, q, 6.0)
    assert late.t_cut == 6.0 and late.counts().max() - late.counts().min() <= 1


@pytest.mark.parametrize("m", [0, 11, -1, 2.5])
def test_more_shards_than_robots_or_not_an_integer_is_refused(m):
    with pytest.raises(ValueError, match="number of shards"):
        S.partition(grid(10), m)


def test_points_that_are_not_finite_are_refused():
    p = grid(10)
    p[3, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        S.partition(p, 2)
    with pytest.raises(ValueError, match="shape"):
        S.update(S.partition(grid(10), 2), grid(9), 0.0)


# --- the cut of the QP ---------------------------------------------------------------------------

def random_rows(rng, n, count, kind="safety", slacked=False, two_sided=False):
    i = rng.integers(0, n, count)
    j = (i + 1 + rng.integers(0, n - 1, count)) % n
    lower = rng.normal(size=count) * 3
    upper = lower + rng.uniform(0.1, 5, count) if two_sided else np.full(count, np.inf)
    return Rows(kind, i, j, rng.normal(size=(count, 2)), rng.normal(size=(count, 2)), lower, upper, slacked,
                np.arange(count), 7.0 if slacked else None)


@settings(max_examples=120, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(2, 12), st.integers(1, 4), st.booleans(), st.booleans(),
       st.sampled_from(S.SPLITS))
def test_the_two_shares_add_up_to_the_joint_row_for_any_velocities_meeting_them(seed, n, m, slacked, two_sided,
                                                                               split):
    """For every cut row: the shares' coefficients are the row's own on each side and their
    bounds add up to the row's (exactly for the half split, to rounding for the nominal one),
    so any u_i, u_j (and slacks) meeting both shares meet the row: checked on random
    velocities projected onto the shares. A row that admits u = 0 has shares that do too."""
    rng = np.random.default_rng(seed)
    m = min(m, n)
    rows = random_rows(rng, n, 20, "reconnect" if slacked else "safety", slacked, two_sided)
    owner = rng.integers(0, m, n)
    u_nom = rng.normal(size=(n, 2)) * rng.choice([0.0, 1.0, 100.0]) if split == "nominal" else None
    shares = {}  # (joint row tag, robot) -> (coef, lower, upper, slacked, weight)
    for shard in range(m):
        robots, out, cut, inside = S.shard_rows([rows], owner, shard, u_nom)
        for r in out:
            for k in range(len(r)):
                if r.j[k] < 0:  # a share: its robot in global indices
                    shares[(int(r.tag[k]), int(robots[r.i[k]]))] = (r.coef_i[k], r.lower[k], r.upper[k], r.slacked,
                                                                     r.weight)
    cross = np.flatnonzero(owner[rows.i] != owner[rows.j])
    assert len(shares) == 2 * len(cross)
    for k in cross:
        a, b = shares[(k, int(rows.i[k]))], shares[(k, int(rows.j[k]))]
        assert np.array_equal(a[0], rows.coef_i[k]) and np.array_equal(b[0], rows.coef_j[k])
        if split == "half":
            assert a[1] + b[1] == rows.lower[k] and a[2] + b[2] == rows.upper[k]  # halves add up exactly
        else:
            assert a[1] + b[1] == pytest.approx(rows.lower[k], rel=1e-12, abs=1e-12)
            assert not two_sided or a[2] + b[2] == pytest.approx(rows.upper[k], rel=1e-12, abs=1e-12)
            assert two_sided or a[2] == b[2] == np.inf
        if rows.lower[k] <= 0:
            assert a[1] <= 0 and b[1] <= 0  # u = 0 meets both shares of a row it meets
        assert a[3] == b[3] == slacked and a[4] == b[4] == rows.weight
        # velocities meeting both shares (a random u moved onto each share's half-plane)
        for _ in range(5):
            u = []
            for coef, lo, hi, *_ in (a, b):
                v = rng.normal(size=2) * 5
                s = coef @ v
                target = np.clip(s, lo, hi)
                v = v + (target - s) * coef / max(coef @ coef, 1e-300)
                u.append(v)
            si, sj = u[0] @ rows.coef_i[k], u[1] @ rows.coef_j[k]
            tol = 1e-9 * (1 + abs(si) + abs(sj) + abs(rows.lower[k]))
            if abs(coef_norm := rows.coef_i[k] @ rows.coef_i[k]) > 1e-12 and rows.coef_j[k] @ rows.coef_j[k] > 1e-12:
                assert si + sj >= rows.lower[k] - tol and coef_norm > 0
                if two_sided:
                    assert si + sj <= rows.upper[k] + tol


def test_a_row_entirely_inside_a_shard_is_kept_exactly():
    rng = np.random.default_rng(3)
    rows = random_rows(rng, 10, 40)
    owner = np.array([0] * 5 + [1] * 5)
    robots, out, cut, inside = S.shard_rows([rows], owner, 0)
    assert list(robots) == [0, 1, 2, 3, 4]
    whole = np.flatnonzero((owner[rows.i] == 0) & (owner[rows.j] == 0))
    kept = out[0]
    assert inside == len(whole) == len(kept) and cut == int(((owner[rows.i] == 0) ^ (owner[rows.j] == 0)).sum())
    assert np.array_equal(robots[kept.i], rows.i[whole]) and np.array_equal(robots[kept.j], rows.j[whole])
    for field in ("coef_i", "coef_j", "lower", "upper", "tag"):
        assert np.array_equal(getattr(kept, field), getattr(rows, field)[whole])
    assert S.cut_rows([rows], owner) == len(np.flatnonzero(owner[rows.i] != owner[rows.j]))


class Recorder(QPAssembler):
    """The controller's assembler, keeping the last tick's rows."""

    def build(self, u_nom, rows, x_l, x_u, slack_weight):
        self.last = (np.array(u_nom), list(rows), np.array(x_l), np.array(x_u), slack_weight)
        return super().build(u_nom, rows, x_l, x_u, slack_weight)


def controller_tick(n=40, ticks=3):
    from distrecon.control.controller import Controller
    from distrecon.control.patrol import team_routes, team_step
    from distrecon.control.unicycle import control_points
    from distrecon.engines.kinematic import KinematicWorld
    from distrecon.world.generate import patrol_world, to_toml
    from distrecon.world.load import parse_world

    world = parse_world(tomllib.loads(to_toml(patrol_world(n, seed=1))))
    ctrl = Controller(world)
    ctrl.assembler = Recorder()
    sim = KinematicWorld(world)
    routes = team_routes(world.robots, world.patrol)
    for k in range(ticks):
        u_nom, _ = team_step(routes, control_points(sim.poses, ctrl.l_robot))
        step = ctrl.step(k * world.control.dt, sim.poses, u_nom)
        sim.step(step.commands, world.control.dt)
    return world, ctrl, control_points(sim.poses, ctrl.l_robot)


def test_one_shard_is_the_joint_problem_entry_for_entry():
    world, ctrl, p = controller_tick()
    u_nom, rows, x_l, x_u, w = ctrl.assembler.last
    part = S.partition(p, 1)
    sp = S.shard_problem(u_nom, rows, x_l, x_u, part.owner, 0)
    assert sp.cut == 0 and sp.inside == sum(len(r) for r in rows)
    mine, joint = build_qp(sp.u_nom, sp.rows, sp.x_l, sp.x_u, w), ctrl.last_problem
    for name, value in joint.__dict__.items():
        if name != "memo":
            assert np.array_equal(np.asarray(getattr(mine, name)), np.asarray(value)), name


def test_shards_of_a_controller_tick_cover_every_row_once_or_as_two_shares():
    world, ctrl, p = controller_tick()
    u_nom, rows, x_l, x_u, w = ctrl.assembler.last
    part = S.partition(p, 4)
    total = sum(len(r) for r in rows)
    cut = S.cut_rows(rows, part.owner)
    assert cut > 0  # the patrol scene is one cluster: a cut must share rows
    sps = [S.shard_problem(u_nom, rows, x_l, x_u, part.owner, s) for s in range(4)]
    assert sum(sp.inside for sp in sps) == total - cut and sum(sp.cut for sp in sps) == 2 * cut
    assert sorted(np.concatenate([sp.robots for sp in sps]).tolist()) == list(range(world.n))
    for sp in sps:
        assert np.array_equal(sp.u_nom, u_nom[sp.robots]) and np.array_equal(sp.x_l, x_l[sp.robots])
        for r in sp.rows:
            assert r.i.max() < len(sp.robots) and r.j.max() < len(sp.robots)


# --- the benchmark -------------------------------------------------------------------------------

def test_a_sharded_closed_loop_breaks_no_joint_hard_row_and_keeps_r_s():
    """The by-construction claim, measured: the sharded commands meet every hard row of the
    joint problem of each tick, and the robots stay R_s apart; M = 1 is the joint answer."""
    from distrecon.studies import shards as study

    world = study._world(60)
    for m, split in ((1, "half"), (3, "half"), (3, "nominal")):
        c = study.cell(world, m, ticks=4, split=split)
        assert c["safety"]["ok"] and c["safety"]["joint_hard_rows_broken_by_sharded_commands"] == 0
        assert c["robots_per_shard"]["max"] - c["robots_per_shard"]["min"] <= 1
        if m == 1:
            assert c["rows_cut_p50"] == 0 and abs(c["deviation"]["mean_control_deviation_vs_joint_percent"]) < 1e-3
        else:
            assert c["rows_cut_p50"] > 0


@pytest.mark.parametrize("argv,expected", [
    (["--sizes", "100", "--shards", "101"], "--shards 101 is more than the robots"),
    (["--shards", "0"], "--shards must be at least 1"),
    (["--sizes", "1"], "--sizes must be 2 to"),
    (["--ticks", "0"], "--ticks must be 1 to"),
    (["--split", "thirds"], "unknown splits thirds"),
    (["--spacing", "nan"], "--spacing must be 1 to 100 m"),
    (["--sizes", "100", "--shards", "8"], "no cell to measure"),
])
def test_bad_bench_shards_input_is_one_line_and_exit_2(argv, expected, capsys):
    from distrecon.cli import main

    assert main(["bench", "shards", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert expected in err and "\n" not in err


def test_a_malformed_shards_list_exits_2():
    from distrecon.cli import main

    with pytest.raises(SystemExit) as info:
        main(["bench", "shards", "--shards", "2,x"])
    assert info.value.code == 2


@settings(max_examples=60, deadline=None)
@given(st.integers(2, 80), st.integers(1, 16), st.integers(0, 2**31 - 1), st.floats(0.0, 5.0),
       st.floats(0.0, 30.0), st.sampled_from([0.1, 3.0, 1e4]))
def test_an_update_keeps_every_robot_in_one_shard_and_the_robots_inside_the_band_where_they_were(
        n, m, seed, band, t, step):
    m = min(m, n)
    rng = np.random.default_rng(seed)
    p = rng.uniform(-10, 10, size=(n, 2))
    part = S.partition(p, m, band=band)
    q = p + rng.normal(size=(n, 2)) * step
    new = S.update(part, q, t)
    assert new.owner.shape == (n,) and new.owner.min() >= 0 and new.owner.max() < m
    if new.t_cut == part.t_cut:  # no new cuts: hysteresis alone
        inside = S._inside(part.boxes, part.owner, q, band)
        assert np.array_equal(new.owner[inside], part.owner[inside])
        assert np.array_equal(new.owner[~inside], S.locate(part.tree, q)[~inside])
    assert S.update(new, q, t).owner.tolist() == S.update(new, q.copy(), t).owner.tolist()  # deterministic


def test_bench_shards_prints_its_cells_as_json_and_says_what_it_skipped(capsys):
    import json

    from distrecon.cli import main

    assert main(["bench", "shards", "--sizes", "40", "--shards", "1,2,4", "--ticks", "2", "--split",
                 "half,nominal"]) == 0
    captured = capsys.readouterr()
    out = json.loads(captured.out)
    assert set(out["cells"]) == {"N=40 M=1", "N=40 M=2", "N=40 M=2 nominal"}
    assert "N / M = 10.0 < 20" in out["skipped"]["N=40 M=4"]
    cell = out["cells"]["N=40 M=2"]
    for key in ("shard_tick_ms", "shard_solve_ms", "shard_build_rows_ms", "shard_tick_with_own_rows_ms"):
        assert cell[key]["samples"] == 2 * 2 and cell[key]["p50_ms"] > 0
    assert cell["safety"]["ok"] and cell["rows_cut_p50"] > 0
    assert next(t for t in out["targets"] if t["cell"] == "every cell")["met"] is True
    assert "N=40 M=2 nominal: shard tick p50" in captured.err  # progress on stderr
