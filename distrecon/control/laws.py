"""Reconnection laws: the time-varying decay term b of a reconnection row dh_c + b >= 0.

With s = t - tau the time since the edge was triggered at tau and h = h_c(x):

    adaptive PT-CBF (paper eq. 13)  b = c mu(s) sign(h) |h|^rho
        mu(s) = (Tp / (Tp - s))^m + alpha                                       (eq. 14)
        Tp    = |h(tau)|^(1-rho) / (c (1 - rho) (1 + alpha))   fixed at the trigger (eq. 15)
    PT-CBF, fixed Tp (eq. 11)       b = c mu(s) h,   same mu with a user-given Tp
    FT-CBF (eq. 12)                 b = c sign(h) |h|^rho,   bound T_FT = |h(tau)|^(1-rho) / (c (1-rho))

The blow-up of mu near Tp is capped: mu(s) = min(mu(s), mu_cap) and mu(s) = mu_cap for s >= Tp.
Past the cap the row only asks for more than any speed limit can give, which the row's slack
absorbs (and reports); the cap keeps inf and NaN out of the QP. With the default mu_cap = 1e4
and m = 2 the cap is reached at s = 0.99 Tp.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from distrecon.world.policy import Policy


def adaptive_tp(h_tau: float | np.ndarray, c: float, rho: float, alpha: float):
    """Tp of the adaptive PT-CBF (eq. 15), s. h_tau: h_c at the trigger, m^2."""
    return np.abs(h_tau) ** (1.0 - rho) / (c * (1.0 - rho) * (1.0 + alpha))


def ft_bound(h_tau: float | np.ndarray, c: float, rho: float):
    """T_FT, the FT-CBF convergence bound (Lemma 2), s."""
    return np.abs(h_tau) ** (1.0 - rho) / (c * (1.0 - rho))


def mu_integral(s: np.ndarray | float, tp: float, alpha: float, m: int):
    """integral_0^s mu(r) dr = alpha s + Tp / (m - 1) ((Tp / (Tp - s))^(m-1) - 1), for s < Tp."""
    s = np.asarray(s, dtype=float)
    return alpha * s + tp / (m - 1) * ((tp / (tp - s)) ** (m - 1) - 1.0)


@dataclass(frozen=True)
class ReconnectionLaw:
    """One of the scheduled reconnection laws with its parameters. All methods are vectorised:
    h, s and tp may be arrays of the same shape."""

    kind: str  # adaptive_ptcbf | ptcbf | ftcbf
    c: float
    rho: float
    alpha: float
    m: int
    mu_cap: float
    fixed_tp: float | None = None  # s, ptcbf only

    @classmethod
    def for_policy(cls, policy: Policy, c: float, rho: float, alpha: float, m: int,
                   mu_cap: float) -> "ReconnectionLaw":
        if not policy.schedules:
            raise ValueError(f"policy {policy} has no reconnection law")
        return cls(policy.kind, c, rho, alpha, m, mu_cap, policy.tp)

    def tp(self, h_tau):
        """The deadline after the trigger that this law promises (s): Tp, Tp fixed, or T_FT."""
        if self.kind == "adaptive_ptcbf":
            return adaptive_tp(h_tau, self.c, self.rho, self.alpha)
        if self.kind == "ptcbf":
            return np.broadcast_to(float(self.fixed_tp), np.shape(h_tau)).astype(float) + 0.0
        return ft_bound(h_tau, self.c, self.rho)

    def mu(self, s, tp):
        """mu(s) of eq. 14 with the blow-up capped at mu_cap (dimensionless)."""
        s = np.asarray(s, dtype=float)
        tp = np.maximum(np.asarray(tp, dtype=float), 1e-9)  # Tp = 0 (h = 0 at the trigger) is not a deadline
        # (Tp / (Tp - s))^m + alpha <= mu_cap  <=>  Tp - s >= Tp (mu_cap - alpha)^(-1/m)
        gap_min = tp * (self.mu_cap - self.alpha) ** (-1.0 / self.m)
        gap = np.maximum(tp - s, gap_min)
        return np.minimum((tp / gap) ** self.m + self.alpha, self.mu_cap)

    def decay(self, h, s, tp):
        """b(h, s) of the row dh_c + b >= 0 (m^2/s)."""
        h = np.asarray(h, dtype=float)
        if self.kind == "adaptive_ptcbf":
            return self.c * self.mu(s, tp) * np.sign(h) * np.abs(h) ** self.rho
        if self.kind == "ptcbf":
            return self.c * self.mu(s, tp) * h
        return self.c * np.sign(h) * np.abs(h) ** self.rho

    def trigger_demand(self, h):
        """c mu(0) |h|^rho, the spatial effort term of the weight (eq. 17), m^2/s."""
        return self.c * (1.0 + self.alpha) * np.abs(np.asarray(h, dtype=float)) ** self.rho
