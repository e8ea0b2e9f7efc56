"""The paper's claims, computed from metrics (never written down as results).

Each claim names the policies it needs; `check_claims` evaluates every claim whose policies
were run and says, with the measured numbers, whether it held, and why not when it did not.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field


@dataclass
class Claim:
    id: str
    statement: str
    held: bool | None  # None: not measurable from these runs
    measured: dict = field(default_factory=dict)
    why: str = ""

    def as_dict(self) -> dict:
        return asdict(self)


def _first_edge(m: dict) -> dict | None:
    """The first window's first edge record of a metrics dict."""
    if not m.get("windows") or not m["windows"][0]["edges"]:
        return None
    return m["windows"][0]["edges"][0]


def _reconnected_at(m: dict) -> float:
    e = _first_edge(m)
    return math.inf if e is None or e["connected_at"] is None else float(e["connected_at"])


def _not_measurable(runs: dict[str, dict], policies) -> str:
    """Why these runs cannot be compared ('' if they can): a policy was not run, or a run was cut
    short (Ctrl-C, a crash), which would make a law that had no time look merely slow."""
    absent = [p for p in policies if p not in runs]
    if absent:
        return f"needs the polic{'y' if len(absent) == 1 else 'ies'} {', '.join(policies)}"
    short = [p for p in policies if runs[p].get("run_complete", True) is False]
    return "" if not short else ("the run of " + ", ".join(
        f"{p} ended at {_fmt(runs[p].get('duration_s'))} s" for p in short) + " before its duration")


def _fmt(x) -> str:
    return "never" if x is None or (isinstance(x, float) and math.isinf(x)) else f"{x:.2f}"


def adaptive_reconnects_first(runs: dict[str, dict]) -> Claim:
    """Case study 1: adaptive PT-CBF reconnects before FT-CBF and before PT-CBF with Tp = 15 s."""
    need = ("adaptive_ptcbf", "ftcbf", "ptcbf:15")
    statement = "adaptive PT-CBF reconnects before FT-CBF and before PT-CBF with Tp = 15 s (first window)"
    if why := _not_measurable(runs, need):
        return Claim("C1-first", statement, None, why=why)
    t = {p: _reconnected_at(runs[p]) for p in need}
    held = t["adaptive_ptcbf"] < t["ftcbf"] and t["adaptive_ptcbf"] < t["ptcbf:15"]
    why = "" if held else ("; ".join(f"{p} reconnected at {_fmt(t[p])} s" for p in need) +
                           ": the adaptive law was not the earliest")
    return Claim("C1-first", statement, held, {f"{p}_connected_at_s": (None if math.isinf(v) else v) for p, v in t.items()}, why)


BASELINES = ("ftcbf", "ptcbf:15", "ptcbf:0.5")  # case study 1's


def adaptive_reconnects_before_every_baseline(runs: dict[str, dict]) -> Claim:
    """Case study 1 in the paper's own words: adaptive PT-CBF drives the pair to R_c "earlier
    than the baselines", PT-CBF with Tp = 0.5 s among them (C1-first leaves that one out). A
    short fixed Tp saturates the speed limit with slack, so it may well arrive first: measured,
    not assumed."""
    statement = "adaptive PT-CBF reconnects before every baseline (FT-CBF, PT-CBF 15 s and 0.5 s; first window)"
    need = ("adaptive_ptcbf", *BASELINES)
    if why := _not_measurable(runs, need):
        return Claim("C1-every", statement, None, why=why)
    t = {p: _reconnected_at(runs[p]) for p in need}
    earlier = [p for p in BASELINES if t[p] <= t["adaptive_ptcbf"]]
    held = not earlier
    why = "" if held else "; ".join(f"{p} reconnected at {_fmt(t[p])} s" for p in earlier) + \
        f", adaptive at {_fmt(t['adaptive_ptcbf'])} s"
    return Claim("C1-every", statement, held, {f"{p}_connected_at_s": (None if math.isinf(v) else v)
                                                 for p, v in t.items()}, why)


def ftcbf_weakens_near_the_boundary(runs: dict[str, dict]) -> Claim:
    """Case study 1: "FT-CBF weakens near the boundary and delays reconnection": its closing
    speed over the last 0.5 m before R_c is below the adaptive law's (first window)."""
    statement = "FT-CBF closes more slowly than adaptive PT-CBF over the last 0.5 m before R_c (first window)"
    need = ("adaptive_ptcbf", "ftcbf")
    if why := _not_measurable(runs, need):
        return Claim("C1-boundary", statement, None, why=why)
    v = {p: (_first_edge(runs[p]) or {}).get("closing_speed_near_boundary") for p in need}
    missing = [p for p in need if v[p] is None]
    if missing:
        return Claim("C1-boundary", statement, None,
                     why=f"{', '.join(missing)}: no triggered reconnection reached R_c in the first window")
    held = v["ftcbf"] < v["adaptive_ptcbf"]
    why = "" if held else f"FT-CBF {v['ftcbf']:.3f} m/s >= adaptive {v['adaptive_ptcbf']:.3f} m/s"
    return Claim("C1-boundary", statement, held, {f"{p}_closing_m_s": v[p] for p in need}, why)


def common_trigger(runs: dict[str, dict]) -> Claim:
    """Case study 1 compares the laws from one and the same trigger: the weight (eq. 17) does not
    depend on the law, so every scheduling policy must trigger the first edge at the same tick,
    from the same h_c and with the same weight; otherwise C1's times compare different starts."""
    statement = "every law is triggered at the same time, from the same h_c and weight (first window)"
    laws = [p for p in ("adaptive_ptcbf", *BASELINES) if p in runs]
    if len(laws) < 2:
        return Claim("C1-trigger", statement, None, why="needs two or more of adaptive_ptcbf, " + ", ".join(BASELINES))
    if why := _not_measurable(runs, laws):
        return Claim("C1-trigger", statement, None, why=why)
    edges = {p: _first_edge(runs[p]) for p in laws}
    silent = [p for p in laws if edges[p] is None or edges[p]["triggered_at"] is None]
    if silent:
        return Claim("C1-trigger", statement, None, why=f"{', '.join(silent)}: the first edge never triggered")
    keys = {"triggered_at": "t_s", "h_at_trigger": "h_m2", "weight_at_trigger": "weight"}
    unknown = [f"{p} {k}" for p in laws for k in keys
               if not isinstance(edges[p].get(k), (int, float)) or not math.isfinite(edges[p][k])]
    if unknown:  # older metrics, or a weight of +inf (a trigger at t_max_trigger) written as null
        return Claim("C1-trigger", statement, None, why="not comparable: " + ", ".join(unknown))
    spread = {name: max(abs(edges[p][k] - edges[laws[0]][k]) for p in laws) for k, name in keys.items()}
    held = all(v <= 1e-9 for v in spread.values())
    why = "" if held else "the triggers differ by " + ", ".join(f"{k} {v:.3g}" for k, v in spread.items())
    return Claim("C1-trigger", statement, held,
                 {"laws": laws, "triggered_at_s": edges[laws[0]]["triggered_at"],
                  **{f"spread_{k}": v for k, v in spread.items()}}, why)


def short_ptcbf_misses(runs: dict[str, dict]) -> Claim:
    """Case study 1: PT-CBF with Tp = 0.5 s cannot meet its deadline under the speed limit."""
    statement = "PT-CBF with Tp = 0.5 s cannot meet its deadline under the speed limit"
    if why := _not_measurable(runs, ["ptcbf:0.5"]):
        return Claim("C1-short", statement, None, why=why)
    e = _first_edge(runs["ptcbf:0.5"])
    if e is None or e["triggered_at"] is None:
        return Claim("C1-short", statement, None, why="its edge never triggered")
    held = e["within_tp"] is False and bool(e["slack_used"])
    why = "" if held else (f"within_tp = {e['within_tp']}, slack_used = {e['slack_used']}: the 0.5 s deadline "
                           "was met or the row never needed slack")
    return Claim("C1-short", statement, held, {"triggered_at_s": e["triggered_at"], "connected_at_s": e["connected_at"],
                                               "tp_s": e["tp"], "within_tp": e["within_tp"],
                                               "slack_used": e["slack_used"], "max_slack": e.get("max_slack")}, why)


def every_edge_realised(runs: dict[str, dict]) -> Claim:
    """Case study 2: every required edge is realised in every window (adaptive PT-CBF)."""
    statement = "with adaptive PT-CBF every required edge is realised in every window"
    if why := _not_measurable(runs, ["adaptive_ptcbf"]):
        return Claim("C2-edges", statement, None, why=why)
    m = runs["adaptive_ptcbf"]
    judged = [w for w in m["windows"] if w["satisfied"] is not None]
    missed = [(w["index"], e["edge"]) for w in judged for e in w["edges"]
              if e["connected_at"] is None or e["connected_at"] >= w["deadline"]]
    held = bool(judged) and not missed
    why = "" if held else ("no window was complete" if not judged else
                           "not realised: " + ", ".join(f"{a}-{b} in window {k}" for k, (a, b) in missed))
    return Claim("C2-edges", statement, held, {"windows_judged": len(judged),
                                               "windows_satisfied": sum(1 for w in judged if w["satisfied"])}, why)


def _below_mccst(runs: dict[str, dict], key: str, cid: str, what: str) -> Claim:
    statement = f"adaptive PT-CBF's {what} is below MCCST's"
    if why := _not_measurable(runs, ["adaptive_ptcbf", "mccst"]):
        return Claim(cid, statement, None, why=why)
    if runs["mccst"].get("initially_connected") is False:
        return Claim(cid, statement, None, why="the team starts disconnected: MCCST only maintains connectivity, "
                                               "so the comparison is outside its premise (case study 2 starts connected)")
    a, b = runs["adaptive_ptcbf"].get(key), runs["mccst"].get(key)
    if a is None or b is None:
        return Claim(cid, statement, None, why=f"{key} missing")
    held = a < b
    why = "" if held else f"adaptive {a:.3f} >= MCCST {b:.3f}"
    return Claim(cid, statement, held, {"adaptive_ptcbf": a, "mccst": b, "ratio": (b / a) if a else None}, why)


def mccst_stalls(runs: dict[str, dict]) -> Claim:
    """Case study 2: keeping every link at all times stalls MCCST's robots: they stand still
    (planar speed below 1 mm/s) for a larger share of the run than adaptive PT-CBF's."""
    statement = "MCCST's robots stall: they stand still longer than adaptive PT-CBF's"
    need = ("adaptive_ptcbf", "mccst")
    if why := _not_measurable(runs, need):
        return Claim("C2-stall", statement, None, why=why)
    still = {}
    for p in need:
        per_robot = (runs[p].get("local") or {}).get("stood_still_s")
        duration = runs[p].get("duration_s")
        if not per_robot or not duration:
            return Claim("C2-stall", statement, None, why=f"{p}: stood_still_s missing")
        still[p] = sum(per_robot.values()) / len(per_robot) / duration
    held = still["mccst"] > still["adaptive_ptcbf"]
    why = "" if held else f"MCCST {still['mccst']:.1%} <= adaptive {still['adaptive_ptcbf']:.1%} of the run"
    return Claim("C2-stall", statement, held, {f"{p}_still_fraction": v for p, v in still.items()}, why)


def mccst_stays_connected(runs: dict[str, dict]) -> Claim:
    """Case study 2: "MCCST preserves global connectivity at all times" (the adaptive method
    gives it up between contacts: its fraction is reported beside)."""
    statement = "MCCST keeps the team's communication graph connected at every state"
    if why := _not_measurable(runs, ["mccst"]):
        return Claim("C2-connected", statement, None, why=why)
    if runs["mccst"].get("initially_connected") is False:
        return Claim("C2-connected", statement, None, why="the team starts disconnected: nothing for MCCST to keep")
    frac = runs["mccst"].get("connected_fraction")
    if frac is None:
        return Claim("C2-connected", statement, None, why="connected_fraction missing")
    held = frac >= 1.0
    measured = {"mccst": frac}
    if "adaptive_ptcbf" in runs and runs["adaptive_ptcbf"].get("connected_fraction") is not None:
        measured["adaptive_ptcbf"] = runs["adaptive_ptcbf"]["connected_fraction"]
    return Claim("C2-connected", statement, held, measured, "" if held else f"connected at {frac:.1%} of the states")


CLAIMS = [
    adaptive_reconnects_first,
    adaptive_reconnects_before_every_baseline,
    common_trigger,
    ftcbf_weakens_near_the_boundary,
    short_ptcbf_misses,
    every_edge_realised,
    lambda runs: _below_mccst(runs, "mean_control_deviation", "C2-deviation", "mean control deviation"),
    lambda runs: _below_mccst(runs, "mean_distance_to_target", "C2-target", "mean distance to the patrol target"),
    mccst_stays_connected,
    mccst_stalls,
]


def check_claims(runs: dict[str, dict]) -> list[Claim]:
    """runs: {policy name: metrics dict}. Every claim, held or not or not measurable."""
    return [claim(runs) for claim in CLAIMS]


def claims_markdown(claims: list[Claim], world: str) -> str:
    lines = [f"## The paper's claims, checked on `{world}`", "", "| claim | held | measured |", "|---|---|---|"]
    for c in claims:
        if c.held is None:
            continue
        mark = "yes" if c.held else "**no**"
        measured = ", ".join(f"{k} = {_fmt(v) if isinstance(v, float) else v}" for k, v in c.measured.items())
        lines.append(f"| {c.statement} | {mark} | {measured}{'; ' + c.why if c.why else ''} |")
    skipped = [c for c in claims if c.held is None]
    if skipped:
        lines += ["", "Not measured from these runs: " + "; ".join(f"{c.statement} ({c.why})" for c in skipped)]
    return "\n".join(lines) + "\n"


# --- the sweep's trends (paper Fig. 6) -------------------------------------------------------------

SIGNIFICANCE = 0.05  # a trend is called when Spearman's test gives p below this


def _trend(rows: list[dict], x_key: str, sign: int, cid: str, statement: str) -> Claim:
    """Does the mean control deviation move with x_key in the direction `sign` (+1 rises,
    -1 falls)? Per slice (every other axis fixed: team size or window, and the varied keys) the
    runs are blocked by configuration (generated from the same seed), and Page's trend test asks
    whether, within the blocks, deviation is ordered along x_key the way the claim says (so the
    spread across configurations is not mistaken for, nor hides, the trend); Spearman's rho over
    every run and each value's mean, min and max are reported beside it. A slice whose blocks do
    not all hold every value is tested with one-sided Kendall tests over its runs. Held when every slice with two or
    more values shows the trend at p < SIGNIFICANCE; not held when any shows the opposite one."""
    from scipy.stats import page_trend_test, spearmanr

    other = "window" if x_key == "n_robots" else "n_robots"
    slices: dict[tuple, list[dict]] = {}
    for r in rows:
        if r.get("mean_control_deviation") is None:
            continue
        key = (r[other], tuple(sorted(r.get("vary", {}).items())))
        slices.setdefault(key, []).append(r)
    measured, verdicts = [], []
    for (fixed, vary), group in sorted(slices.items(), key=lambda kv: str(kv[0])):
        xs = sorted({r[x_key] for r in group})
        if len(xs) < 2:
            continue
        y = [r["mean_control_deviation"] for r in group]
        rho = float(spearmanr([r[x_key] for r in group], y)[0]) if len(set(y)) > 1 else 0.0
        blocks = {}
        for r in group:
            blocks.setdefault(r["config"], {})[r[x_key]] = r["mean_control_deviation"]
        full = [b for b in blocks.values() if set(b) == set(xs)]
        if len(xs) >= 3 and len(full) == len(blocks) >= 2:  # Page's test needs 3 treatments
            table = [[b[x] for x in (xs if sign > 0 else xs[::-1])] for b in full]
            up = page_trend_test(table).pvalue  # the claimed order
            down = page_trend_test([row[::-1] for row in table]).pvalue  # the opposite one
            test = "page"
        else:  # one-sided Kendall tests, exact for small samples without ties (3 runs: p >= 1/6)
            x = [r[x_key] * sign for r in group]
            up, down = (_kendall_p(x, y, "greater"), _kendall_p(x, y, "less")) if len(set(y)) > 1 else (1.0, 1.0)
            test = "kendall"
        per_x = [{x_key: v, "mean": float(sum(q) / len(q)), "min": min(q), "max": max(q), "runs": len(q)}
                 for v in xs for q in [[r["mean_control_deviation"] for r in group if r[x_key] == v]]]
        verdict = True if up < SIGNIFICANCE else (False if down < SIGNIFICANCE else None)
        verdicts.append(verdict)
        measured.append({other: fixed, **({"vary": dict(vary)} if vary else {}), "test": test,
                         "p": float(min(up, down)), "spearman_rho": rho, "held": verdict, "values": per_x})
    if not verdicts:
        return Claim(cid, statement, None, why=f"needs two or more values of {x_key} with the rest fixed")
    held = False if False in verdicts else (True if all(v is True for v in verdicts) else None)
    why = "" if held else ("the opposite trend at p < 0.05 in a slice" if held is False
                           else f"not significant at p < {SIGNIFICANCE} in every slice (more configurations?)")
    return Claim(cid, statement, held, {"slices": measured}, why)


def _kendall_p(x, y, alternative: str) -> float:
    from scipy.stats import kendalltau

    p = float(kendalltau(x, y, alternative=alternative, method="auto").pvalue)
    return p if math.isfinite(p) else 1.0  # two runs, or constant x: no test


def sweep_trends(rows: list[dict]) -> list[Claim]:
    """The paper's two sweep results (its Fig. 6), with their spread across configurations:
    deviation rises (only slightly) with the team size and falls with the window length."""
    return [_trend(rows, "n_robots", +1, "S1-size", "control deviation rises with the team size"),
            _trend(rows, "window", -1, "S2-window", "control deviation falls with longer windows")]


def trends_markdown(claims: list[Claim]) -> str:
    lines = ["## The paper's sweep trends", "",
             "Per slice (the other axis fixed), Page's trend test with the configurations as blocks (Kendall's "
             "tau where a configuration lacks a value or there are fewer than three), so the spread across configurations counts; a trend is "
             "called at p < 0.05 (p: the claimed direction's, or the opposite one's when that is smaller). "
             "rho: Spearman over every run of the slice.", "",
             "| claim | held | slice | test | p | rho | mean (min-max) per value |", "|---|---|---|---|---|---|---|"]
    for c in claims:
        mark = {True: "yes", False: "**no**", None: "not shown"}[c.held]
        if not c.measured:
            lines.append(f"| {c.statement} | {mark} ({c.why}) | - | - | - | - | - |")
            continue
        for s in c.measured["slices"]:
            x_key = "n_robots" if "window" in s else "window"
            fixed = ", ".join(f"{k} = {v}" for k, v in s.items() if k in ("window", "n_robots", "vary"))
            values = "; ".join(f"{v[x_key]:g}: {v['mean']:.3f} ({v['min']:.3f}-{v['max']:.3f})" for v in s["values"])
            lines.append(f"| {c.statement} | {mark} | {fixed} | {s['test']} | {s['p']:.3f} | {s['spearman_rho']:.2f} | "
                         f"{values} |")
    return "\n".join(lines) + "\n"
