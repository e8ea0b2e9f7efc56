"""The joint QP (paper eq. 20-22): build a plain problem, then solve it with PIQP.

    min_{u, s}  sum_i ||u_i - u_nom_i||^2 + W sum_k s_k
    s.t.        coef_i . u_i + coef_j . u_j + s_k >= lower      reconnection and hold rows (slacked)
                coef_i . u_i + coef_j . u_j       >= lower      safety and obstacle rows (never slacked)
                lower <= coef_i . u_i <= upper                  speed polygon and wheel rows
                x_l <= u <= x_u,  s >= 0                        box bound and arena walls

The decision vector is z = [u_0x, u_0y, ..., u_{N-1}y, s_0, ..., s_{S-1}] (m/s, row units).
Slack enters linearly (an exact penalty): it stays zero whenever the rows can be met and the
penalty W exceeds their multipliers, so "slack used" really means "the row could not be met".

PIQP's failure modes are silent (docs/design.md, section 1.4): a wrong dimension can segfault
or solve an old problem, NaN in h_u reads as +inf, a changed sparse pattern returns garbage.
Hence `validate()` runs before every call, the sparse matrix is built from an explicit pattern
that keeps structural zeros (two robots on one axis), and `Solver` updates PIQP's setup only
while the pattern is byte-identical to the last one (any change, or a failed solve: a fresh
setup); `solve` sets up afresh every time.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np
import piqp
import scipy.sparse as sp

from distrecon.errors import DistreconError

KINDS = ("safety", "obstacle", "reconnect", "hold", "speed", "wheel", "wall")
BARRIER_KINDS = ("safety", "obstacle", "reconnect", "hold", "wall")
# barriers that are hard while they hold and become slacked recovery rows once violated
RECOVERY_KINDS = ("safety", "obstacle", "wall")
VIOLATION_TOL = 1e-9  # barrier units: a barrier held at 0 to rounding (a capped radius) still holds
_CODE = {k: i for i, k in enumerate(KINDS)}
_BARRIER_CODES = np.array([_CODE[k] for k in BARRIER_KINDS])
_RECOVERY_CODES = np.array([_CODE[k] for k in RECOVERY_KINDS])
_IS_BARRIER = np.isin(np.arange(len(KINDS)), _BARRIER_CODES)  # row code -> is a barrier row
_IS_RECOVERY = np.isin(np.arange(len(KINDS)), _RECOVERY_CODES)  # row code -> may be a recovery row


class QPError(DistreconError, RuntimeError):
    """A problem that must not reach the solver. Carries it so it can be replayed offline."""

    def __init__(self, message: str, problem: "QPProblem"):
        super().__init__(message)
        self.problem = problem


@dataclass(frozen=True)
class Rows:
    """Linear rows  lower <= coef_i . u_i + coef_j . u_j (+ s) <= upper.

    i, j: (R,) robot indices (j = -1 for a single-robot row); coef_i, coef_j: (R, 2);
    lower, upper: (R,) (+-inf where one-sided); slacked: one slack per row, costing `weight`
    per row unit (None: the problem's slack weight); the slack relaxes the lower bound, so a
    slacked row is one-sided (upper = +inf: every slacked kind, reconnect, hold and recovery, is).
    kind names the rows in reports: safety, obstacle, reconnect, hold, speed, wheel, wall.
    tag: (R,) int, a caller's label per row (e.g. the union-edge index), -1 if none.
    """

    kind: str
    i: np.ndarray
    j: np.ndarray
    coef_i: np.ndarray
    coef_j: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    slacked: bool = False
    tag: np.ndarray | None = None
    weight: float | None = None

    def __len__(self) -> int:
        return len(self.i)


def cbf_rows(kind: str, pairs: np.ndarray, grads: tuple[np.ndarray, np.ndarray],
             decay: np.ndarray, *, slacked: bool = False, tag: np.ndarray | None = None,
             weight: float | None = None) -> Rows:
    """Rows for `dh + decay >= 0` on pairs (P, 2) with barrier gradients (grad_i, grad_j)."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    n = len(pairs)
    return Rows(kind, pairs[:, 0], pairs[:, 1], np.asarray(grads[0], float).reshape(n, 2),
                np.asarray(grads[1], float).reshape(n, 2), -np.asarray(decay, float).reshape(n),
                np.full(n, np.inf), slacked, None if tag is None else np.asarray(tag, np.int64), weight)


def split_violated(rows: Rows, h: np.ndarray, recovery_weight: float) -> list[Rows]:
    """Barrier rows as (hard rows where h >= 0, slacked recovery rows where h < 0).

    A row whose barrier already holds admits u = 0 (its demand -decay(h) <= 0) and stays hard.
    One whose barrier is violated (a delayed or glitched state, a margin that grew) demands
    motion back toward the safe set that the robots may not be able to give together with
    their other rows; as a slacked row with a large penalty it asks for that motion as fast
    as the limits allow and can never make the QP infeasible."""
    bad = np.asarray(h) < -VIOLATION_TOL
    if not bad.any():
        return [rows]

    def pick(mask, slacked, weight):
        return Rows(rows.kind, rows.i[mask], rows.j[mask], rows.coef_i[mask], rows.coef_j[mask],
                    rows.lower[mask], rows.upper[mask], slacked, None if rows.tag is None else rows.tag[mask],
                    weight)

    return [pick(~bad, rows.slacked, rows.weight), pick(bad, True, recovery_weight)]


def single_rows(kind: str, robots: np.ndarray, coef: np.ndarray, lower: np.ndarray,
                upper: np.ndarray) -> Rows:
    """Rows lower <= coef . u_i <= upper on single robots."""
    robots = np.asarray(robots, dtype=np.int64).reshape(-1)
    n = len(robots)
    return Rows(kind, robots, np.full(n, -1), np.asarray(coef, float).reshape(n, 2),
                np.zeros((n, 2)), np.asarray(lower, float).reshape(n),
                np.asarray(upper, float).reshape(n))


@dataclass
class QPProblem:
    """A QP in PIQP's form: min 1/2 z'Pz + q'z  s.t.  h_l <= Gz <= h_u,  x_l <= z <= x_u.

    P is diagonal (p_diag); G is given by its explicit pattern (g_row, g_col, g_val), entries
    kept even where the value is 0. row_code (KINDS[code]), row_tag and row_robots label the rows;
    slack_of_row is the index in z of each row's slack, -1 for hard rows.
    """

    n_robots: int
    n_slack: int
    p_diag: np.ndarray
    q: np.ndarray
    g_row: np.ndarray
    g_col: np.ndarray
    g_val: np.ndarray
    h_l: np.ndarray
    h_u: np.ndarray
    x_l: np.ndarray
    x_u: np.ndarray
    row_code: np.ndarray  # (m,) int8, the kind of each row: KINDS[code]
    row_tag: np.ndarray
    row_robots: np.ndarray  # (m, 2) int
    slack_of_row: np.ndarray
    # what depends only on the structure (the arrays above but q, g_val and the bounds), worked
    # out once and shared by the problems a QPAssembler builds on the same structure
    memo: dict = field(default_factory=dict, repr=False, compare=False)

    def count_rows(self, mask: np.ndarray | None = None) -> dict[str, int]:
        """Rows per kind (where mask is true)."""
        if mask is None and "counts" in self.memo:
            return dict(self.memo["counts"])
        codes = self.row_code if mask is None else self.row_code[mask]
        counts = np.bincount(codes, minlength=len(KINDS))
        out = {k: int(c) for k, c in zip(KINDS, counts) if c}
        if mask is None:
            self.memo["counts"] = dict(out)
        return out

    @property
    def n_vars(self) -> int:
        return 2 * self.n_robots + self.n_slack

    @property
    def n_rows(self) -> int:
        return len(self.h_l)

    def validate(self) -> None:
        """Raise QPError unless every array has the right shape and is free of NaN
        (and of inf where a bound must be finite). Every tick: a few whole-array checks that
        imply all of `_check_each`'s (NaN fails every comparison), which runs only when one of
        them fails, to name the problem (~25 reductions: 0.1 ms of a 0.9 ms tick at N = 5)."""
        if self._plainly_valid():
            return
        self._check_each()

    def _plainly_valid(self) -> bool:
        """True only if every check of `_check_each` passes (False may still be valid)."""
        n, m = self.n_vars, self.n_rows
        if not (self.p_diag.shape == self.q.shape == self.x_l.shape == self.x_u.shape == (n,)
                and self.h_u.shape == self.row_code.shape == (m,) and self.h_l.shape == (m,)
                and self.g_row.shape == self.g_col.shape == self.g_val.shape):
            return False
        structure = (self.p_diag, self.g_row, self.g_col, self.row_code)
        checked = self.memo.get("structure_checked")
        if checked is None or any(a is not b for a, b in zip(structure, checked[0])):  # new, or an array replaced
            self.memo["structure_checked"] = checked = (structure, self._structure_plainly_valid(),
                                                        _IS_BARRIER[self.row_code])
        if not checked[1]:
            return False
        with np.errstate(invalid="ignore"):
            return (bool(np.isfinite(np.concatenate((self.q, self.g_val))).all())
                    and bool((np.concatenate((self.x_l, self.h_l)) <= np.concatenate((self.x_u, self.h_u))).all())
                    and bool((self.h_l < np.inf).all()) and bool((self.h_u > -np.inf).all())
                    and bool((self.h_l[checked[2]] > -np.inf).all()))

    def _structure_plainly_valid(self) -> bool:
        """The checks on what a QPAssembler shares between ticks: row kinds, P, the pattern."""
        n, m = self.n_vars, self.n_rows
        if m and not (0 <= int(self.row_code.min()) and int(self.row_code.max()) < len(KINDS)):
            return False
        with np.errstate(invalid="ignore"):
            if not (bool(np.isfinite(self.p_diag).all()) and bool((self.p_diag >= 0).all())):
                return False
        if m and len(self.g_row):
            return (0 <= int(self.g_row.min()) and int(self.g_row.max()) < m
                    and 0 <= int(self.g_col.min()) and int(self.g_col.max()) < n)
        return True

    def _check_each(self) -> None:
        """Each check on its own, raising QPError naming the first that fails."""
        n, m = self.n_vars, self.n_rows
        checks = [
            (self.p_diag.shape == (n,) and self.q.shape == (n,), "cost shapes"),
            (self.x_l.shape == (n,) and self.x_u.shape == (n,), "variable bound shapes"),
            (self.h_u.shape == (m,) and self.row_code.shape == (m,), "row bound shapes"),
            (self.g_row.shape == self.g_col.shape == self.g_val.shape, "pattern shapes"),
            (np.all(np.isfinite(self.p_diag)) and np.all(np.isfinite(self.q)), "finite cost"),
            (np.all(np.isfinite(self.g_val)), "finite row coefficients"),
            (not np.any(np.isnan(self.h_l)) and not np.any(np.isnan(self.h_u)), "NaN-free row bounds"),
            (not np.any(self.h_l == np.inf) and not np.any(self.h_u == -np.inf), "satisfiable row bounds"),
            (not np.any(np.isnan(self.x_l)) and not np.any(np.isnan(self.x_u)), "NaN-free variable bounds"),
            (np.all(self.p_diag >= 0), "convex cost"),
            (np.all(self.x_l <= self.x_u) and np.all(self.h_l <= self.h_u), "consistent bounds"),
            (bool(np.isfinite(self.h_l[np.isin(self.row_code, _BARRIER_CODES)]).all()),
             "finite barrier rows (an infinite bound would drop the row silently)"),
        ]
        if m:
            checks.append((self.g_row.min(initial=0) >= 0 and self.g_row.max(initial=0) < m
                           and self.g_col.min(initial=0) >= 0 and self.g_col.max(initial=0) < n,
                           "pattern indices in range"))
        for ok, what in checks:
            if not ok:
                raise QPError(f"invalid QP ({what}); refusing to call the solver", self)

    def g_dense(self) -> np.ndarray:
        G = np.zeros((self.n_rows, self.n_vars), order="F")
        G[self.g_row, self.g_col] = self.g_val
        return G

    def g_csc(self) -> sp.csc_matrix:
        """G as CSC built directly from the pattern: explicit zeros survive (scipy's
        constructors would drop them and change the pattern)."""
        order = np.lexsort((self.g_row, self.g_col))
        counts = np.bincount(self.g_col, minlength=self.n_vars)
        indptr = np.concatenate(([0], np.cumsum(counts))).astype(np.int64)
        return sp.csc_matrix((self.g_val[order], self.g_row[order].astype(np.int64), indptr),
                             shape=(self.n_rows, self.n_vars))

    def rows_at(self, z: np.ndarray) -> np.ndarray:
        """G z, (m,) in row units, for a decision vector z (n_vars,)."""
        return np.bincount(self.g_row, weights=self.g_val * z[self.g_col], minlength=self.n_rows)

    def binding_at(self, gz: np.ndarray) -> np.ndarray:
        """(m,) bool: the rows met with equality (within 1e-6, relative) where G z = gz."""
        tol = 1e-6 * np.maximum(1.0, np.abs(np.where(np.isfinite(self.h_l), self.h_l, 0.0)))
        return ((gz - self.h_l) <= tol) | ((self.h_u - gz) <= tol)

    def tagged_slack(self, slack: np.ndarray, kinds: tuple[str, ...], n_tags: int) -> np.ndarray:
        """(n_tags,) the slack (row units) of the rows of `kinds` by their tag (an edge's index)."""
        rows = np.flatnonzero(np.array([k in kinds for k in KINDS])[self.row_code] & (self.row_tag >= 0))  # no isin
        return np.bincount(self.row_tag[rows], weights=slack[rows], minlength=n_tags).astype(float)  # int if none

    def recovering(self) -> list[int]:
        """The robots with a recovery row, ascending (the structure's: memoised)."""
        if "recovering" not in self.memo:
            rr = self.row_robots[self.recovery_mask()]
            self.memo["recovering"] = sorted(set(rr[:, 0].tolist()) | set(rr[rr[:, 1] >= 0, 1].tolist()))
        return self.memo["recovering"]

    def recovery_mask(self) -> np.ndarray:
        """(m,) bool: the recovery rows (slacked safety, obstacle and wall rows). Read-only."""
        if "recovery" not in self.memo:
            mask = (self.slack_of_row >= 0) & _IS_RECOVERY[self.row_code]  # a lookup: np.isin cost ~20 us a tick
            mask.flags.writeable = False
            self.memo["recovery"] = mask
        return self.memo["recovery"]

    def clusters(self) -> list[np.ndarray]:
        """The robots coupled by rows, as connected components (each an array of robot
        indices, ascending): the problem separates into one independent QP per cluster."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        pair = self.row_robots[:, 1] >= 0
        a, b = self.row_robots[pair, 0], self.row_robots[pair, 1]
        n = self.n_robots
        graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n))
        count, label = connected_components(graph, directed=False)
        return [np.flatnonzero(label == c) for c in range(count)]

    def restrict(self, robots: np.ndarray) -> "QPProblem":
        """The sub-problem of a cluster (`clusters`): its robots' variables, its rows and their
        slacks, renumbered. Rows that couple a robot outside `robots` must not exist."""
        robots = np.asarray(robots, dtype=np.int64)
        n = self.n_robots
        keep_robot = np.zeros(n, bool)
        keep_robot[robots] = True
        rr = self.row_robots
        keep_row = keep_robot[rr[:, 0]] & ((rr[:, 1] < 0) | keep_robot[np.maximum(rr[:, 1], 0)])
        col_map = np.full(self.n_vars, -1, np.int64)
        u_cols = (2 * robots[:, None] + np.arange(2)).reshape(-1)
        col_map[u_cols] = np.arange(len(u_cols))
        slacks = self.slack_of_row[keep_row]
        slacks = slacks[slacks >= 0]
        col_map[slacks] = len(u_cols) + np.arange(len(slacks))
        row_map = np.full(self.n_rows, -1, np.int64)
        row_map[keep_row] = np.arange(int(keep_row.sum()))
        entry = keep_row[self.g_row]
        cols = np.concatenate([u_cols, slacks])
        robot_map = np.full(n, -1, np.int64)
        robot_map[robots] = np.arange(len(robots))
        sub_rr = rr[keep_row]
        sub_rr = np.stack([robot_map[sub_rr[:, 0]], np.where(sub_rr[:, 1] >= 0, robot_map[np.maximum(sub_rr[:, 1], 0)],
                                                             -1)], axis=1)
        sor = self.slack_of_row[keep_row]
        return QPProblem(len(robots), len(slacks), self.p_diag[cols], self.q[cols], row_map[self.g_row[entry]],
                         col_map[self.g_col[entry]], self.g_val[entry], self.h_l[keep_row], self.h_u[keep_row],
                         self.x_l[cols], self.x_u[cols], self.row_code[keep_row], self.row_tag[keep_row], sub_rr,
                         np.where(sor >= 0, col_map[np.maximum(sor, 0)], -1))

    def save(self, path) -> None:
        """Write the problem to an .npz for offline replay."""
        np.savez(path, **{k: np.asarray(v) for k, v in self.__dict__.items() if k != "memo"})


def build_qp(u_nom: np.ndarray, rows: list[Rows], x_l: np.ndarray, x_u: np.ndarray,
             slack_weight: float) -> QPProblem:
    """Assemble the joint QP. u_nom: (N, 2) m/s; x_l, x_u: (N, 2) bounds on u (m/s).

    Variables z = [u_1x, u_1y, ..., u_Nx, u_Ny, s_1, ..., s_S]: one slack per slacked row, in
    row order. The groups of rows are joined first and G's entries made for all of them at
    once (a handful of numpy calls per tick, not a dozen per group): for every row its
    coef_i on u_i, for a pair row its coef_j on u_j, for a slacked row 1 on its slack."""
    return QPAssembler().build(u_nom, rows, x_l, x_u, slack_weight)


@dataclass(frozen=True)
class _Structure:
    """What a problem's rows fix apart from their numbers (see QPAssembler); read-only arrays."""

    n_slack: int
    p_diag: np.ndarray
    g_row: np.ndarray
    g_col: np.ndarray
    row_code: np.ndarray
    row_tag: np.ndarray
    row_robots: np.ndarray
    slack_of_row: np.ndarray
    pair: np.ndarray  # (m,) bool, the rows on two robots
    q_slack: np.ndarray  # (S,) the slacks' weights
    memo: dict


def _structure(nu: int, rows: list[Rows], ri: np.ndarray, rj: np.ndarray, slack_weight: float) -> _Structure:
    lengths = [len(r) for r in rows]
    code = np.repeat(np.array([_CODE[r.kind] for r in rows], dtype=np.int8), lengths)
    tag = np.concatenate([r.tag if r.tag is not None else np.full(len(r), -1) for r in rows] or [np.zeros(0)])
    tag = tag.astype(np.int64)
    slacked = np.repeat(np.array([r.slacked for r in rows], dtype=bool), lengths)
    weight = np.repeat(np.array([float(slack_weight if r.weight is None else r.weight) for r in rows]), lengths)
    m = len(ri)
    n_slack = int(slacked.sum())
    slack_of_row = np.full(m, -1, np.int64)
    slack_of_row[slacked] = nu + np.arange(n_slack)
    row = np.arange(m, dtype=np.int64)
    pair = rj >= 0
    g_row = np.concatenate([row, row, row[pair], row[pair], row[slacked]])
    g_col = np.concatenate([2 * ri, 2 * ri + 1, 2 * rj[pair], 2 * rj[pair] + 1, slack_of_row[slacked]])
    p_diag = np.concatenate([np.full(nu, 2.0), np.zeros(n_slack)])
    arrays = (p_diag, g_row, g_col, code, tag, np.stack([ri, rj], axis=1), slack_of_row, pair, weight[slacked])
    for a in arrays:
        a.flags.writeable = False  # shared by the problems of later ticks
    return _Structure(n_slack, *arrays, memo={})


class QPAssembler:
    """`build_qp` for a caller that builds one problem a tick (the controller). What depends
    only on the rows' structure (their kinds, robots, slacks, weights and tags: the pattern of
    G, P, the rows' labels, and the checks and counts on them) is made once per structure and
    shared, read-only, by the problems of later ticks until the structure changes; at N = 5 it
    changes on few ticks (the Verlet list keeps the pairs, an edge's state changes rarely).
    Each tick's numbers (q, G's values, the bounds) are new. The problem is the same, entry
    for entry, as a fresh `build_qp` makes."""

    def __init__(self):
        self._key: tuple | None = None
        self._structure: _Structure | None = None

    def build(self, u_nom: np.ndarray, rows: list[Rows], x_l: np.ndarray, x_u: np.ndarray,
              slack_weight: float) -> QPProblem:
        u_nom = np.asarray(u_nom, dtype=float)
        n = u_nom.shape[0]
        nu = 2 * n
        rows = [r for r in rows if len(r)]
        if rows:
            ri = np.concatenate([r.i for r in rows]).astype(np.int64)
            rj = np.concatenate([r.j for r in rows]).astype(np.int64)
            coef_i = np.concatenate([r.coef_i for r in rows]).astype(float).reshape(-1, 2)
            coef_j = np.concatenate([r.coef_j for r in rows]).astype(float).reshape(-1, 2)
            h_l = np.concatenate([r.lower for r in rows]).astype(float)
            h_u = np.concatenate([r.upper for r in rows]).astype(float)
        else:
            ri = rj = np.zeros(0, np.int64)
            coef_i = coef_j = np.zeros((0, 2))
            h_l = h_u = np.zeros(0)
        key = (nu, float(slack_weight), ri.tobytes(), rj.tobytes(),
               tuple((r.kind, len(r), r.slacked, r.weight, None if r.tag is None else np.asarray(r.tag).tobytes())
                     for r in rows))
        if key != self._key:
            self._key, self._structure = key, _structure(nu, rows, ri, rj, slack_weight)
        st = self._structure
        g_val = np.concatenate([coef_i.T.ravel(), coef_j[st.pair].T.ravel(), np.ones(st.n_slack)])
        q = np.concatenate([-2.0 * u_nom.reshape(-1), st.q_slack])
        xl = np.concatenate([np.asarray(x_l, float).reshape(-1), np.zeros(st.n_slack)])
        xu = np.concatenate([np.asarray(x_u, float).reshape(-1), np.full(st.n_slack, np.inf)])
        return QPProblem(n, st.n_slack, st.p_diag, q, st.g_row, st.g_col, g_val, h_l, h_u, xl, xu, st.row_code,
                         st.row_tag, st.row_robots, st.slack_of_row, st.memo)


@dataclass
class QPSolution:
    """What one solve returns. u: (N, 2) m/s (zeros when not ok, but for the clusters a
    fallback solved); slack: (m,) per row (0 for hard rows); binding: (m,) bool, rows met with
    equality; times in ms; problem: kept when not ok, for replay. `rows.solve_with_fallback`
    adds the robots it braked, the clusters it solved alone, and a refused problem's error."""

    ok: bool
    status: str
    u: np.ndarray
    slack: np.ndarray
    binding: np.ndarray
    solve_ms: float
    iterations: int
    backend: str
    problem: QPProblem | None = field(default=None, repr=False)
    braked: list[int] = field(default_factory=list)
    clusters: int = 0
    error: str = ""

    def in_team(self, robots: np.ndarray, n: int) -> "QPSolution":
        """This solution of a sub-team's problem (robot k of it is robots[k] of a team of n) in
        the team's indices: u (n, 2), zero for the robots not solved for; braked renumbered."""
        u = np.zeros((n, 2))
        u[robots] = self.u
        return replace(self, u=u, braked=[int(robots[i]) for i in self.braked])


_STATUS = {
    piqp.PIQP_SOLVED: "solved",
    piqp.PIQP_MAX_ITER_REACHED: "max_iter",
    piqp.PIQP_PRIMAL_INFEASIBLE: "primal_infeasible",
    piqp.PIQP_DUAL_INFEASIBLE: "dual_infeasible",
    piqp.PIQP_NUMERICS: "numerics",
    piqp.PIQP_UNSOLVED: "unsolved",
    piqp.PIQP_INVALID_SETTINGS: "invalid_settings",
}


def _diag_csc(d: np.ndarray) -> sp.csc_matrix:
    n = len(d)
    return sp.csc_matrix((d.astype(float), np.arange(n), np.arange(n + 1)), shape=(n, n))


class Solver:
    """PIQP with its setup reused: while a problem has exactly the previous one's sparsity
    pattern (the same rows on the same pairs), only the numbers are updated, which skips the
    symbolic factorisation. Any change of pattern or size is a fresh setup (PIQP's update
    silently misbehaves on a changed pattern or dimension, docs/design.md, section 1.4)."""

    def __init__(self, dense: bool, eps_abs: float = 1e-8, eps_rel: float = 1e-9, max_iter: int = 250):
        self.dense = dense
        self.settings = (eps_abs, eps_rel, max_iter)
        self._solver = None
        self._pattern: tuple | None = None
        self._arrays: tuple | None = None  # the read-only pattern arrays the pattern was taken from
        self.setups = 0
        self.updates = 0

    def _new(self):
        solver = piqp.DenseSolver() if self.dense else piqp.SparseSolver()
        solver.settings.eps_abs, solver.settings.eps_rel, solver.settings.max_iter = self.settings
        # one thread: solves are small, processes share two cores, and a fixed reduction order
        # makes a solve bit-for-bit reproducible (num_threads = 0 picks a count at run time)
        solver.settings.num_threads = 1
        return solver

    def solve(self, problem: QPProblem) -> tuple[int, np.ndarray, float]:
        """(PIQP status, z, iterations) for a validated problem."""
        m = problem.n_rows
        if self.dense:
            G = problem.g_dense() if m else None
        else:
            G = problem.g_csc() if m else None
        # P = diag(p_diag) is a function of the pattern (2 per velocity, 0 per slack): an update keeps it;
        # a QPAssembler's problems of one structure share these very arrays (read-only)
        arrays = (problem.g_row, problem.g_col, problem.p_diag)
        same = self._arrays is not None and all(a is b for a, b in zip(arrays, self._arrays))
        pattern = self._pattern if same else (problem.n_vars, m, *(a.tobytes() for a in arrays))
        hl, hu = (problem.h_l, problem.h_u) if m else (None, None)
        if self._solver is not None and pattern == self._pattern:
            self._solver.update(c=problem.q, G=G, h_l=hl, h_u=hu, x_l=problem.x_l, x_u=problem.x_u)
            self.updates += 1
        else:
            P = np.diag(problem.p_diag).copy(order="F") if self.dense else _diag_csc(problem.p_diag)
            self._solver = self._new()
            self._solver.setup(P=P, c=problem.q, G=G, h_l=hl, h_u=hu, x_l=problem.x_l, x_u=problem.x_u)
            self._pattern = pattern
            self.setups += 1
        self._arrays = arrays if all(not a.flags.writeable for a in arrays) else None
        status = self._solver.solve()
        if status != piqp.PIQP_SOLVED:
            self._solver, self._pattern, self._arrays = None, None, None  # never update from a failed state
            return status, np.zeros(0), 0
        result = self._solver.result
        return status, np.asarray(result.x, dtype=float).reshape(-1), int(result.info.iter)


def solve(problem: QPProblem, *, dense: bool, eps_abs: float = 1e-8, eps_rel: float = 1e-9,
          max_iter: int = 250, solver: Solver | None = None) -> QPSolution:
    """Solve with PIQP (dense or sparse; through `solver` to reuse its setup). Raises QPError for
    an invalid problem; a solver failure returns ok=False with zero velocities, and keeps the
    problem for replay."""
    problem.validate()
    n, m = problem.n_vars, problem.n_rows
    start = time.perf_counter()
    solver = solver if solver is not None and solver.dense == dense else Solver(dense, eps_abs, eps_rel, max_iter)
    status, z, iters = solver.solve(problem)
    solve_ms = (time.perf_counter() - start) * 1e3
    name = _STATUS.get(status, str(status))
    backend = "piqp_dense" if dense else "piqp_sparse"
    if status != piqp.PIQP_SOLVED or z.shape != (n,) or not np.all(np.isfinite(z)):
        zero = np.zeros((problem.n_robots, 2))
        return QPSolution(False, name, zero, np.zeros(m), np.zeros(m, bool), solve_ms, iters,
                          backend, problem)
    u = z[: 2 * problem.n_robots].reshape(-1, 2)
    slack = np.where(problem.slack_of_row >= 0, z[np.maximum(problem.slack_of_row, 0)], 0.0)
    slack = np.maximum(slack, 0.0)
    return QPSolution(True, name, u, slack, problem.binding_at(problem.rows_at(z)), solve_ms, iters, backend)
