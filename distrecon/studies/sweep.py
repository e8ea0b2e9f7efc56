"""`distrecon sweep`: control deviation against team size, window length and any numeric world
key, on generated worlds.

Each setting (n robots, window T, the values of the varied keys, configuration c) is a world from
`world.generate.patrol_world` with the template world's method and robot parameters and the
varied keys laid over it as overrides (`world.overrides`, checked like the file), run in process;
a sweep directory holds `runs/n<n>-T<T>[-<key>=<value>...]-c<c>/` (each with its world.toml),
sweep.json (one row per run, failures marked, `vary` holding the varied values), `figures/` and
`report.md` (`analysis.pages.redraw_sweep`).
"""

from __future__ import annotations

import itertools
import json
import tomllib
from pathlib import Path

from distrecon.analysis.pages import redraw_sweep
from distrecon.errors import RunFailure
from distrecon.studies.pool import failed, pool_map
from distrecon.world.generate import patrol_world, to_toml
from distrecon.world.load import load_world, parse_world
from distrecon.world.model import World
from distrecon.world.reader import WorldError
from distrecon.world.overrides import apply as apply_overrides


def sweep_world(template: World, n: int, window: float, config: int, engine: str, vary: dict | None = None) -> dict:
    """A generated world of n robots with the template's method and robots' parameters, and the
    overrides `vary` (dotted keys -> values) laid over it."""
    d = patrol_world(n, seed=config, union="tree", spacing=3.0, window=window, windows=2,
                     rate=template.control.rate, name=f"sweep-n{n}-T{window:g}-c{config}")
    rc = template.reconnection
    d["reconnection"].update({"c": rc.c, "rho": rc.rho, "alpha": rc.alpha, "m": rc.m, "policy": str(rc.policy)})
    d["communication"]["range"] = template.comm_range
    d["safety"] = {"radius": template.safety.radius, "gamma": template.safety.gamma, "class_k": template.safety.class_k}
    d["engine"] = engine
    return apply_overrides(d, vary or {}, f"sweep world n={n} T={window:g}")


def _sweep_one(world_text: str, out: str) -> dict:
    from distrecon.launch.run import run

    world = parse_world(tomllib.loads(world_text), source=str(Path(out) / "world.toml"))
    (Path(out)).mkdir(parents=True, exist_ok=True)
    (Path(out) / "world.toml").write_text(world_text)
    m = run(world, out, world_text=world_text)
    return {"n_robots": world.n, "window": world.reconnection.window.length,
            "mean_control_deviation": m["mean_control_deviation"], "windows_satisfied": m["windows_satisfied"],
            "windows_judged": m["windows_judged"], "safety_ok": m["safety_ok"],
            "mean_distance_to_target": m["mean_distance_to_target"], "qp_p50_ms": m["qp"]["p50_ms"]}


def _refuse_short_windows(settings: list, jobs: list) -> None:
    """WorldError, before any run, naming the settings whose window cannot hold the deadline
    (a trigger at t_max_trigger = T - Tp_max must still reconnect inside the window): such runs
    would measure a schedule the theorem does not cover (every edge forced at the window start)."""
    from distrecon.control.feasibility import analyse

    short = []
    for (n, T, combo, c), (_, text, _) in zip(settings, jobs):
        f = analyse(parse_world(tomllib.loads(text), source="sweep", check_assets=False))
        if not f.window_ok and (n, T) not in {s[:2] for s in short}:
            short.append((n, T, f.tp_max))
    if short:
        raise WorldError("sweep --windows", "", "windows longer than Tp_max, so that a trigger at t_max_trigger "
                         "can still reconnect inside its window: "
                         + "; ".join(f"n = {n}, T = {T:g} s < Tp_max = {tp:.2f} s" for n, T, tp in short), has_got=False)


def combinations(vary: dict[str, list]) -> list[dict]:
    """Every combination of the varied keys' values ([{}] when nothing is varied)."""
    keys = sorted(vary)
    return [dict(zip(keys, values)) for values in itertools.product(*(vary[k] for k in keys))]


def _run_name(n: int, T: float, combo: dict, c: int) -> str:
    extra = "".join(f"-{k.replace('*', 'all')}={v:g}" for k, v in combo.items())
    return f"n{n}-T{T:g}{extra}-c{c}"


def sweep(world_path: str, robots: list[int], windows: list[float], configs: int, out: Path, *,
          engine: str = "kinematic", vary: dict[str, list] | None = None, workers=None, progress=False) -> dict:
    """Run every setting (robots x windows x combinations of `vary` x configs); WorldError before
    any run starts when a varied key or value does not make a valid world."""
    template = load_world(world_path)
    combos = combinations(vary or {})
    for combo in combos:  # a bad key or value is the user's error, found before the first run
        setting = f"sweep --robots {robots[0]} --windows {windows[0]:g}" + (
            f" --vary {', '.join(f'{k}={v:g}' for k, v in combo.items())}" if combo else "")
        parse_world(sweep_world(template, robots[0], windows[0], 0, engine, combo), source=setting, check_assets=False)
    settings = [(n, T, combo, c) for n in robots for T in windows for combo in combos for c in range(configs)]
    jobs = [(_sweep_one, to_toml(sweep_world(template, n, T, c, engine, combo)),
             str(out / "runs" / _run_name(n, T, combo, c))) for n, T, combo, c in settings]
    _refuse_short_windows(settings, jobs)
    out.mkdir(parents=True, exist_ok=True)
    results = pool_map(jobs, "sweep", workers, progress)
    rows = []
    for (n, T, combo, c), result, job in zip(settings, results, jobs):
        run = str(Path(job[-1]).relative_to(out))
        row = {"n_robots": n, "window": T, "error": failed([run], [result])[run]} \
            if isinstance(result, Exception) else result
        rows.append({**row, "config": c, "run": run, **({"vary": combo} if combo else {})})
    (out / "sweep.json").write_text(json.dumps(rows, indent=2) + "\n")
    result = redraw_sweep(out)
    bad = failed((job[-1] for job in jobs), results)
    if bad:
        raise RunFailure(f"sweep: {len(bad)} of {len(jobs)} runs failed ({'; '.join(bad.values())}); "
                         f"sweep.json marks them")
    return result
