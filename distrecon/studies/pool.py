"""Independent runs in a process pool, as many at a time as there are cores, with progress.

One failing run does not lose the others: `pool_map` returns each job's result or the
exception it raised (logged), and `failed` names the ones that raised.
"""

from __future__ import annotations

import logging
import os
from concurrent.futures import ProcessPoolExecutor, as_completed

from tqdm import tqdm

log = logging.getLogger(__name__)


def pool_map(jobs: list[tuple], desc: str, workers: int | None, progress: bool) -> list:
    """jobs: (function, *args) each, the last argument naming the run's directory. Returns the
    results in job order, an exception where a job raised."""
    workers = workers or os.cpu_count() or 1
    results: list = [None] * len(jobs)
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs))) as pool:
        futures = {pool.submit(*job): k for k, job in enumerate(jobs)}
        with tqdm(total=len(jobs), desc=desc, unit="run", disable=not progress) as bar:
            for f in as_completed(futures):
                k = futures[f]
                try:
                    results[k] = f.result()
                except Exception as exc:  # noqa: BLE001 - reported with the run it belongs to
                    log.error("%s: run %s failed: %s", desc, jobs[k][-1], exc)
                    results[k] = exc
                bar.update(1)
    return results


def failed(names, results: list) -> dict[str, str]:
    """name -> error, for the jobs (named in order) that raised."""
    return {str(name): f"{type(r).__name__}: {r}" for name, r in zip(names, results) if isinstance(r, Exception)}
