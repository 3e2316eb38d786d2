"""``petc reproduce``: the paper's tables and figures rebuilt, its claims checked.

One command runs, in parallel worker processes, the iiwa comparison
(``docs/paper-map.md`` §6A: the proposed law ``iiwa14_paper`` against the re-implemented
baselines ``iiwa14_chen2023`` and ``iiwa14_wang2022``) and the four FR3 cases
(§6B: ``fr3_paper_h1``, ``fr3_paper_h2``, ``fr3_paper_h1_payload``,
``fr3_paper_h2_payload``), each as ``simulate(load_preset(name),
duration=...)``, and writes into one folder:

- ``report.md``: per method the steady-state RMSE per joint (deg, deg/s),
  the transmission % and the mean / min / max inter-event time, each with
  the paper's figure beside ours, a sentence on every difference of more than
  a factor 2 (pointing to ``docs/paper-map.md`` §7 where it explains it), the FR3
  tables likewise, and the paper's four claims checked one by one
  (:func:`check_claims`);
- ``iiwa_comparison.csv`` (:data:`IIWA_COLUMNS`, one row per method that
  ran) and ``fr3_cases.csv`` (:data:`FR3_COLUMNS`);
- ``<preset>.npz``: the run record of every run (``server.engine.record``);
- ``<preset>_states.png``: q, dq and u against time per joint, with the
  limits and T marked; ``iiwa_error_norms.png`` and ``fr3_error_norms.png``:
  ||e|| and ||de|| on a log scale, every method on one axis;
  ``iiwa_events.png`` and ``fr3_events.png``: the event raster and the
  inter-event-time histogram.

    result = reproduce("out/reproduce", quick=True)
    print(result.files, [c.line() for c in result.claims])

A preset that is not shipped (``load_preset`` raises "unknown preset") is
skipped and reported as not available; a run that fails is reported with
its error. Nothing is tuned: every run is the preset as shipped.
The command line is ``petc reproduce`` (``server/cli/``).

===============  ==============================================================
module           holds
===============  ==============================================================
``cases``        the cases (:class:`Case`, :data:`IIWA_CASES`,
                 :data:`FR3_CASES`), the plan, one run in a worker
``figures``      the states figure of a run and the combined figures
``claims``       the paper's four claims (:class:`Claim`, :func:`check_claims`)
``differences``  ours against the paper's figures, each difference explained
                 (:func:`differences`)
``report``       the CSVs and ``report.md`` (:func:`write_csvs`,
                 :func:`write_report`, :class:`ReproduceResult`)
``driver``       :func:`reproduce`: the runs in worker processes, then the outputs
===============  ==============================================================
"""

from server.studies.reproduce.cases import (
    FAILED,
    FIGURE_RATE_HZ,
    FR3_CASES,
    IIWA_CASES,
    NOT_AVAILABLE,
    OK,
    PROPOSED_LABEL,
    QUICK_DURATION_S,
    Case,
)
from server.studies.reproduce.claims import CLAIM_STATEMENTS, FALSE, NOT_CHECKED, TRUE, Claim, check_claims
from server.studies.reproduce.differences import differences
from server.studies.reproduce.driver import reproduce
from server.studies.reproduce.report import FR3_COLUMNS, IIWA_COLUMNS, N_JOINTS, ReproduceResult, write_csvs, write_report

__all__ = [
    "IIWA_CASES",
    "FR3_CASES",
    "QUICK_DURATION_S",
    "FIGURE_RATE_HZ",
    "IIWA_COLUMNS",
    "FR3_COLUMNS",
    "N_JOINTS",
    "PROPOSED_LABEL",
    "OK",
    "NOT_AVAILABLE",
    "FAILED",
    "TRUE",
    "FALSE",
    "NOT_CHECKED",
    "Case",
    "Claim",
    "CLAIM_STATEMENTS",
    "ReproduceResult",
    "reproduce",
    "check_claims",
    "differences",
    "write_csvs",
    "write_report",
]
