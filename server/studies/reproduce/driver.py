"""``reproduce()``: every case run in worker processes, then the CSVs, the figures and ``report.md``.

The runs share a pool of worker processes (``server.studies._pool.mp_context``), the slow
pure-Python baselines first; the claims are checked
(:mod:`server.studies.reproduce.claims`) and the outputs written
(:mod:`server.studies.reproduce.report`, :mod:`server.studies.reproduce.figures`)
once every run is back.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

from server.studies._pool import mp_context
from server.studies.reproduce.cases import FAILED, OK, Case, _plan, _run_case
from server.studies.reproduce.claims import check_claims
from server.studies.reproduce.figures import _combined_figures
from server.studies.reproduce.report import ReproduceResult, write_csvs, write_report

_PRELOAD = ("server.engine.simulation", "matplotlib.figure", "matplotlib.backends.backend_agg")
"""What the workers import once, in the forkserver: the simulator, and the figure code each run draws with."""


def reproduce(
    out: str | os.PathLike[str] = "out/reproduce",
    *,
    quick: bool = False,
    jobs: int | None = None,
    progress: Callable[[float], None] | None = None,
) -> ReproduceResult:
    """Run every case, then write the CSVs, the figures and ``report.md`` into ``out``.

    ``quick`` shortens the runs to :data:`QUICK_DURATION_S`; otherwise each
    runs for its preset's ``simulation.duration``. ``jobs`` worker processes
    (default ``os.cpu_count()``; 1 runs in this process) share the runs, the
    slow pure-Python baselines first. ``progress(fraction)`` is called as
    runs finish. Raises ``ValueError`` for ``jobs < 1`` and ``OSError`` when
    ``out`` cannot be written.
    """
    if jobs is not None and jobs < 1:
        raise ValueError(f"jobs = {jobs}: allowed: a whole number >= 1")
    t0 = time.perf_counter()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cases = _plan(quick)
    todo = [c for c in cases if c.status == OK]
    todo.sort(key=lambda c: (c.role != "baseline", c.family != "iiwa"))  # the slow runs first
    n_jobs = max(1, min(jobs or os.cpu_count() or 1, len(todo) or 1))
    steps = len(todo) + 1  # + the report and the combined figures

    def take(c: Case, r: dict[str, Any]) -> None:
        c.wall_s = float(r.get("wall_s", math.nan))
        if "error" in r:
            c.status, c.note = FAILED, r["error"]
            return
        c.metrics, c.series, c.files = r["metrics"], r["series"], r["files"]

    args = [(c.preset, c.duration_s, str(out), c.label) for c in todo]
    if n_jobs == 1 or len(todo) <= 1:
        for i, (c, a) in enumerate(zip(todo, args)):
            take(c, _run_case(*a))
            if progress is not None:
                progress((i + 1) / steps)
    else:
        with ProcessPoolExecutor(max_workers=n_jobs, mp_context=mp_context(_PRELOAD)) as pool:
            futures = {pool.submit(_run_case, *a): c for c, a in zip(todo, args)}
            pending = set(futures)
            done_n = 0
            try:
                while pending:
                    done, pending = wait(pending, return_when=FIRST_COMPLETED)
                    for fut in done:
                        take(futures[fut], fut.result())
                        done_n += 1
                    if progress is not None:
                        progress(done_n / steps)
            except BaseException:
                for fut in pending:
                    fut.cancel()
                raise
    claims = check_claims(cases)
    files: list[Path] = []
    files += write_csvs(cases, out)
    files += _combined_figures(cases, out)
    for c in cases:
        files += [Path(f) for f in c.files]
    files.insert(0, out / "report.md")
    result = ReproduceResult(
        out=out, cases=cases, claims=claims, files=files, quick=quick, jobs=n_jobs, wall_s=time.perf_counter() - t0
    )
    write_report(result, out / "report.md")
    result.wall_s = time.perf_counter() - t0
    if progress is not None:
        progress(1.0)
    return result
