"""Pairwise barrier functions and their rows, vectorised over pairs.

Single-integrator form, x_dot_i = u_i, positions p (N, 2) in m, velocities u (N, 2) in m/s.
For a pair (i, j) with d = p_i - p_j:

    safety         h_s = ||d||^2 - R_s^2      grad_i h_s =  2 d,  grad_j h_s = -2 d   (paper eq. 2)
    communication  h_c = R_c^2 - ||d||^2      grad_i h_c = -2 d,  grad_j h_c =  2 d   (paper eq. 4)

so dh/dt = grad_i . u_i + grad_j . u_j. A CBF row `dh + b >= 0` is the linear row
`grad_i . u_i + grad_j . u_j >= -b` (built by `distrecon.control.qp.cbf_rows`).
"""

from __future__ import annotations

import numpy as np


def pair_offsets(p: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """d = p_i - p_j for every pair. p: (N, 2) m; pairs: (P, 2) int. Returns (P, 2) m."""
    return p[pairs[:, 0]] - p[pairs[:, 1]]


def squared_distances(d: np.ndarray) -> np.ndarray:
    """||d_k||^2 for offsets d (P, 2) m: (P,) m^2."""
    return np.einsum("ij,ij->i", d, d)


# Each function below takes the positions p (N, 2) and the pairs (P, 2); `d`, the pairs'
# offsets pair_offsets(p, pairs), may be passed instead of recomputing them (the controller
# computes them once per set of pairs and tick).

def safety_h(p: np.ndarray, pairs: np.ndarray, radius: float, d: np.ndarray | None = None) -> np.ndarray:
    """h_s = ||p_i - p_j||^2 - R_s^2 for every pair, (P,) m^2. >= 0 means safe."""
    d = pair_offsets(p, pairs) if d is None else d
    return squared_distances(d) - radius**2


def comm_h(p: np.ndarray, pairs: np.ndarray, radius: float, d: np.ndarray | None = None) -> np.ndarray:
    """h_c = R_c^2 - ||p_i - p_j||^2 for every pair, (P,) m^2. >= 0 means in range."""
    d = pair_offsets(p, pairs) if d is None else d
    return radius**2 - squared_distances(d)


def safety_grad(p: np.ndarray, pairs: np.ndarray, d: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(grad_i h_s, grad_j h_s), each (P, 2) m."""
    d = pair_offsets(p, pairs) if d is None else d
    return 2.0 * d, -2.0 * d


def comm_grad(p: np.ndarray, pairs: np.ndarray, d: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(grad_i h_c, grad_j h_c), each (P, 2) m."""
    d = pair_offsets(p, pairs) if d is None else d
    return -2.0 * d, 2.0 * d


def comm_h_dot(p: np.ndarray, u: np.ndarray, pairs: np.ndarray, d: np.ndarray | None = None) -> np.ndarray:
    """dh_c/dt = -2 (p_i - p_j) . (u_i - u_j) under velocities u (N, 2). (P,) m^2/s."""
    d = pair_offsets(p, pairs) if d is None else d
    du = u[pairs[:, 0]] - u[pairs[:, 1]]
    return -2.0 * np.einsum("ij,ij->i", d, du)


def class_k(h: np.ndarray, gamma: float, form: str) -> np.ndarray:
    """The extended class-K term: gamma h (linear) or gamma h^3 (cubic, as in the Robotarium)."""
    h = np.asarray(h, dtype=float)
    if form == "linear":
        return gamma * h
    if form == "cubic":
        return gamma * h**3
    raise ValueError(f"unknown class-K form {form!r}")


def cull_distance(closing_speed: float, radius: float, gamma: float, form: str) -> float:
    """Distance beyond which a safety row can never bind (m).

    The row grad . u >= -kappa(h) with ||grad|| = 2 ||d|| holds for every admissible u when
    kappa(||d||^2 - r^2) >= 2 ||d|| v, v the largest closing speed (2 a for a pair of robots with
    speed bound a; a for a robot and a static obstacle). Linear kappa has the closed form
    ||d|| >= (v + sqrt(v^2 + gamma^2 r^2)) / gamma (docs/design.md, section 1.1, with v = 2a); the cubic
    form is solved by bisection (its residual is increasing beyond the root).
    """
    v, r = float(closing_speed), float(radius)
    if form == "linear":
        return (v + np.sqrt(v * v + gamma * gamma * r * r)) / gamma

    def residual(d: float) -> float:
        return float(class_k(d * d - r * r, gamma, form)) - 2.0 * d * v

    lo, hi = r, max(2.0 * r, 1.0)
    while residual(hi) < 0:
        hi *= 2.0
    for _ in range(100):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if residual(mid) < 0 else (lo, mid)
    return hi
