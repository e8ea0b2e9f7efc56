"""Sub-team coordinators (shards): the team cut into M sub-teams by position, and one tick's
joint QP (paper eq. 20-22) cut into one problem per sub-team (docs/design.md, section 8).

    part = partition(p, 8, band=1.0, t=0.0)         # p: (N, 2) control points, m
    part = update(part, p, t)                       # each tick: hysteresis, rebalanced when lopsided
    sp = shard_problem(u_nom, rows, x_l, x_u, part.owner, shard=3)
    problem = QPAssembler().build(sp.u_nom, sp.rows, sp.x_l, sp.x_u, slack_weight)

Rules of this module: pure (no I/O, no clock: the time is passed in, and the same input gives
the same output, bit for bit); a `Partition` is a frozen value, `update` returns a new one.

The partition is a recursive coordinate bisection: the robots are split in two along the
axis of larger spread at the median that gives each half its share of the M shards (sizes
N // M or N // M + 1, the first N % M shards one larger), and each half again, so regions are
axis-aligned boxes and counts are within +-1 when cut. A robot changes shard only once it is
more than `band` metres outside its shard's box; the cuts are made afresh (with the same
hysteresis against the new boxes) when a shard's count strays more than `imbalance` of N / M
from N / M, at most once every `recut_after` seconds.

The cut of the QP: a row whose robots are all in shard I is kept exactly; a pair row
a_i . u_i + a_j . u_j >= b with i in shard I and j elsewhere becomes shard I's *share*
a_i . u_i >= b / 2 (`rows.share`, decentralised barrier certificates), with its slack and
weight if it was slacked; shard J keeps a_j . u_j >= b / 2. For any u_i, u_j meeting both
shares the pair row holds (the shares add up to it), so safety across the cut holds by
construction whenever each shard's QP is solved. The neighbour's velocity is not a variable
of shard I. With M = 1 the shard's problem is the joint problem, entry for entry. A second
split ("nominal", `cut_share`) divides b around the nominal velocities instead of in halves,
clipped so that each share admits u = 0 where the row does; `SPLITS` names both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from distrecon.control.qp import Rows
from distrecon.control.rows import HALF, share

BAND = 1.0  # m: how far past its box a robot goes before it changes shard
IMBALANCE = 0.25  # of N / M: a shard's count further than this from N / M has the cuts made afresh
RECUT_AFTER = 5.0  # s: the least time between two sets of cuts

# A node of the bisection tree: a leaf is a shard index; a split is (axis, cut, low, high):
# points with p[axis] <= cut go low.
Node = int | tuple


@dataclass(frozen=True)
class Partition:
    """Who belongs to which sub-team. m: shards; owner: (N,) int shard of each robot
    (read-only); tree: the bisection (`Node`); boxes: (M, 2, 2) each shard's region
    [[x_lo, x_hi], [y_lo, y_hi]] in m (+-inf at the outside); band (m), imbalance and
    recut_after (s) as in the module's docstring; t_cut: when the cuts were made (s)."""

    m: int
    owner: np.ndarray
    tree: Node
    boxes: np.ndarray
    band: float
    imbalance: float
    recut_after: float
    t_cut: float

    def robots(self, shard: int) -> np.ndarray:
        """The robots of `shard`, ascending (global indices)."""
        return np.flatnonzero(self.owner == shard)

    def counts(self) -> np.ndarray:
        """(M,) robots per shard."""
        return np.bincount(self.owner, minlength=self.m)


def _points(points, n: int | None = None) -> np.ndarray:
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or (n is not None and p.shape[0] != n):
        raise ValueError(f"points must be ({'N' if n is None else n}, 2) m, got shape {p.shape}")
    if not np.isfinite(p).all():
        raise ValueError("points must be finite")
    return p


def shard_sizes(n: int, m: int) -> np.ndarray:
    """(M,) the balanced counts: N // M each, the first N % M shards one more."""
    return np.full(m, n // m) + (np.arange(m) < n % m)


def _bisect(p: np.ndarray, idx: np.ndarray, first: int, sizes: np.ndarray, owner: np.ndarray) -> Node:
    """The subtree over shards first .. first + len(sizes) - 1 holding robots idx; fills owner."""
    if len(sizes) == 1:
        owner[idx] = first
        return first
    half = len(sizes) // 2
    k = int(sizes[:half].sum())
    pts = p[idx]
    axis = int(np.argmax(pts.max(axis=0) - pts.min(axis=0)))  # the longer side; a tie: x
    order = np.lexsort((idx, pts[:, axis]))  # by coordinate, ties by robot index
    low, high = idx[order[:k]], idx[order[k:]]
    cut = 0.5 * (pts[order[k - 1], axis] + pts[order[k], axis])
    return (axis, float(cut), _bisect(p, low, first, sizes[:half], owner),
            _bisect(p, high, first + half, sizes[half:], owner))


def _boxes(tree: Node, m: int) -> np.ndarray:
    boxes = np.empty((m, 2, 2))

    def walk(node, box):
        if isinstance(node, int):
            boxes[node] = box
            return
        axis, cut, low, high = node
        lo, hi = box.copy(), box.copy()
        lo[axis, 1], hi[axis, 0] = cut, cut
        walk(low, lo)
        walk(high, hi)

    walk(tree, np.array([[-math.inf, math.inf], [-math.inf, math.inf]]))
    return boxes


def locate(tree: Node, points: np.ndarray) -> np.ndarray:
    """(N,) the shard whose region holds each point (p[axis] <= cut goes low)."""
    p = _points(points)
    out = np.empty(len(p), np.int64)

    def walk(node, idx):
        if isinstance(node, int):
            out[idx] = node
            return
        axis, cut, low, high = node
        below = p[idx, axis] <= cut
        walk(low, idx[below])
        walk(high, idx[~below])

    walk(tree, np.arange(len(p)))
    return out


def _inside(boxes: np.ndarray, shard: np.ndarray, p: np.ndarray, band: float) -> np.ndarray:
    """(N,) bool: point k within `band` m of the box of shard[k]."""
    b = boxes[shard]
    return ((p >= b[:, :, 0] - band) & (p <= b[:, :, 1] + band)).all(axis=1)


def _check(m: int, n: int, band: float, imbalance: float, recut_after: float) -> None:
    if not (isinstance(m, (int, np.integer)) and 1 <= m <= n):
        raise ValueError(f"the number of shards must be an integer in [1, {n}] (the robots), got {m!r}")
    if not (band >= 0 and math.isfinite(band)):
        raise ValueError(f"band must be finite and >= 0 m, got {band!r}")
    if not (imbalance >= 0 and recut_after >= 0):  # NaN fails; inf: never recut
        raise ValueError("imbalance and recut_after must be >= 0")


def partition(points, m: int, *, band: float = BAND, imbalance: float = IMBALANCE,
              recut_after: float = RECUT_AFTER, t: float = 0.0, previous: np.ndarray | None = None) -> Partition:
    """Cut the team at control points (N, 2) m into m balanced regions at time t (s).

    previous: (N,) the shards the robots had (None: none): a robot within `band` of its old
    shard's new box stays there (the counts may then stray from +-1 by the robots near a cut)."""
    p = _points(points)
    n = len(p)
    _check(m, n, band, imbalance, recut_after)
    m = int(m)
    owner = np.empty(n, np.int64)
    tree = _bisect(p, np.arange(n), 0, shard_sizes(n, m), owner)
    boxes = _boxes(tree, m)
    if previous is not None:
        prev = np.asarray(previous, dtype=np.int64).reshape(n)
        known = (prev >= 0) & (prev < m)
        stay = known.copy()
        stay[known] = _inside(boxes, prev[known], p[known], band)
        owner = np.where(stay, prev, owner)
    owner.flags.writeable = False
    boxes.flags.writeable = False
    return Partition(m, owner, tree, boxes, float(band), float(imbalance), float(recut_after), float(t))


def update(part: Partition, points, t: float) -> Partition:
    """The partition at time t (s) for control points (N, 2) m: a robot more than `band` past
    its shard's box moves to the shard whose region holds it; the cuts are made afresh (with
    the same hysteresis) when a count strays more than `imbalance` N / M from N / M and the
    last cuts are `recut_after` s old. Returns `part` itself when nothing changed."""
    p = _points(points, len(part.owner))
    n, m = len(p), part.m
    if t - part.t_cut >= part.recut_after:
        stray = np.abs(np.bincount(part.owner, minlength=m) - n / m).max()
        if stray > max(1.0, part.imbalance * n / m):
            return partition(p, m, band=part.band, imbalance=part.imbalance, recut_after=part.recut_after, t=t,
                             previous=part.owner)
    stay = _inside(part.boxes, part.owner, p, part.band)
    if stay.all():
        return part
    owner = np.where(stay, part.owner, locate(part.tree, p))
    owner.flags.writeable = False
    return replace(part, owner=owner)


# ------------------------------------------------------------------------------------------------
# The cut of one tick's QP


@dataclass(frozen=True)
class ShardProblem:
    """What shard I solves: robots (n_I,) its global indices, ascending; rows in its local
    indices (robot k of the shard is robots[k]); u_nom, x_l, x_u (n_I, 2) m/s; cut: how many
    of its rows are shares of rows coupling it with another shard; inside: its rows kept
    exactly (pair rows between two of its robots, and its single-robot rows)."""

    shard: int
    robots: np.ndarray
    rows: list[Rows]
    u_nom: np.ndarray
    x_l: np.ndarray
    x_u: np.ndarray
    cut: int
    inside: int


def _take(rows: Rows, mask: np.ndarray) -> Rows:
    return Rows(rows.kind, rows.i[mask], rows.j[mask], rows.coef_i[mask], rows.coef_j[mask], rows.lower[mask],
                rows.upper[mask], rows.slacked, None if rows.tag is None else rows.tag[mask], rows.weight)


SPLITS = ("half", "nominal")


def cut_share(rows: Rows, side: int, u_nom: np.ndarray | None = None, fixed: np.ndarray | None = None) -> Rows:
    """The share of pair rows a_i . u_i + a_j . u_j >= b (<= upper) kept by the robot on `side`
    (0: i, 1: j) when the other robot is in another shard; slack and weight kept. The two
    sides' shares add up to the row, so any u_i, u_j meeting both meet it.

    u_nom None ("half", the share rule): its own term with half of each bound,
    a_i . u_i >= b / 2 (`rows.share`, the local layer's rule).
    u_nom (N, 2) m/s, the team's nominal velocities ("nominal"): the bound split around the
    nominal, with t_i = a_i . u_nom_i and r = t_i + t_j - b the nominal's margin (negative: its
    deficit), b_i = t_i - w_i r, w_i = |a_i|^2 / (|a_i|^2 + |a_j|^2) (1/2 for the pair
    barriers, where a_j = -a_i), clipped to [min(b, 0), max(b, 0)], and b_j = b - b_i. A row the
    nominal meets asks neither robot to leave its nominal; one it misses asks each for what the
    joint QP would ask of it were the row alone (u = u_nom + lambda a, lambda = -r / (|a_i|^2 +
    |a_j|^2)). The clip keeps both shares between 0 and b: a row that admits u = 0 (a barrier
    that holds, b <= 0) has shares that admit it too, so a shard's hard rows stay feasible as
    the joint's do (without it a robot fleeing its neighbour's nominal was asked to move away
    at all costs: measured, a shard took slack where the joint took none). Both shards must be
    given the same u_nom of the pair (the neighbour's stamped nominal). A two-sided row is
    split the same way on each bound (the clip on each bound's own sign).

    fixed: (N,) bool, robots whose velocity is fixed at zero (stale, or uncommanded: their
    shard is gone): a row coupling us with one is ours whole (its term is zero, as in the
    joint problem, where such a robot's bounds are zero), never a share it cannot keep."""
    whole = np.zeros(len(rows), bool) if fixed is None else np.asarray(fixed, bool)[rows.j if side == 0 else rows.i]
    if u_nom is None:
        # rows.py: the one share rule (the local layer's too); the whole row where the partner is fixed
        return share(rows, side, HALF if not whole.any() else np.where(np.asarray(fixed, bool), 1.0, HALF))
    u_nom = np.asarray(u_nom, dtype=float)
    ti = np.einsum("ij,ij->i", rows.coef_i, u_nom[rows.i])
    tj = np.einsum("ij,ij->i", rows.coef_j, u_nom[rows.j])
    ni, nj = np.einsum("ij,ij->i", rows.coef_i, rows.coef_i), np.einsum("ij,ij->i", rows.coef_j, rows.coef_j)
    with np.errstate(invalid="ignore", divide="ignore"):
        wi = np.where(ni + nj > 0, ni / (ni + nj), HALF)

    def split(bound):
        finite = np.isfinite(bound)
        b = np.where(finite, bound, 0.0)
        bi = np.clip(ti - wi * (ti + tj - b), np.minimum(b, 0.0), np.maximum(b, 0.0))
        return np.where(finite & ~whole, bi if side == 0 else b - bi, bound)

    me = rows.i if side == 0 else rows.j
    coef = rows.coef_i if side == 0 else rows.coef_j
    n = len(me)
    return Rows(rows.kind, me, np.full(n, -1), coef, np.zeros((n, 2)), split(rows.lower), split(rows.upper),
                rows.slacked, rows.tag, rows.weight)


def _renumber(rows: Rows, local: np.ndarray) -> Rows:
    j = np.where(rows.j >= 0, local[np.maximum(rows.j, 0)], -1)
    return replace(rows, i=local[rows.i], j=j)


def shard_rows(rows: list[Rows], owner: np.ndarray, shard: int, u_nom: np.ndarray | None = None,
               fixed: np.ndarray | None = None) -> tuple[np.ndarray, list[Rows], int, int]:
    """Shard `shard`'s rows of a tick's joint rows (`qp.Rows`, global robot indices), with the
    robots' shards owner (N,) int: (its robots ascending, its rows in local indices, rows
    shared across the cut, rows kept whole). Group by group, in the joint order: the rows all
    inside the shard, then the shares of the rows whose i is inside, then of those whose j
    is; rows with no robot in the shard are not this shard's. u_nom: (N, 2) m/s for the
    "nominal" split of `cut_share` (None: "half"); fixed: (N,) bool, robots held at zero
    (`cut_share`)."""
    owner = np.asarray(owner, dtype=np.int64)
    mine = owner == shard
    robots = np.flatnonzero(mine)
    local = np.full(len(owner), -1, np.int64)
    local[robots] = np.arange(len(robots))
    out, cut, inside = [], 0, 0
    for r in rows:
        if not len(r):
            continue
        pair = r.j >= 0
        in_i = mine[r.i]
        in_j = np.where(pair, mine[np.maximum(r.j, 0)], True)
        whole = in_i & in_j
        if whole.all():
            out.append(_renumber(r, local))
            inside += len(r)
            continue
        parts = [(_take(r, whole), None), (_take(r, in_i & ~in_j), 0), (_take(r, ~in_i & pair & in_j), 1)]
        for part, side in parts:
            if len(part):
                out.append(_renumber(part if side is None else cut_share(part, side, u_nom, fixed), local))
                if side is None:
                    inside += len(part)
                else:
                    cut += len(part)
    return robots, out, cut, inside


def shard_problem(u_nom: np.ndarray, rows: list[Rows], x_l: np.ndarray, x_u: np.ndarray, owner: np.ndarray,
                  shard: int, split: str = "half", fixed: np.ndarray | None = None) -> ShardProblem:
    """Shard `shard`'s part of one tick: u_nom, x_l, x_u (N, 2) m/s of the whole team, the
    joint rows, the robots' shards owner (N,), how rows across the cut are split (`SPLITS`,
    `cut_share`), fixed (N,) bool the robots held at zero (their rows are ours whole). Its QP is `QPAssembler.build(sp.u_nom, sp.rows, sp.x_l, sp.x_u, slack_weight)`."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
    robots, shard_r, cut, inside = shard_rows(rows, owner, shard, u_nom if split == "nominal" else None, fixed)
    pick = lambda a: np.asarray(a, dtype=float).reshape(-1, 2)[robots]  # noqa: E731
    return ShardProblem(int(shard), robots, shard_r, pick(u_nom), pick(x_l), pick(x_u), cut, inside)


def cut_rows(rows: list[Rows], owner: np.ndarray) -> int:
    """How many pair rows couple robots of two different shards."""
    owner = np.asarray(owner, dtype=np.int64)
    total = 0
    for r in rows:
        pair = r.j >= 0
        total += int((owner[r.i[pair]] != owner[r.j[pair]]).sum())
    return total
