"""Tune a preset's gains for the best trade-off: a multi-objective optuna study of closed-loop runs.

The paper's question is a trade-off: fewer transmissions (the trigger,
eq:petc_mechanism, checked every h) against tracking error, under the state,
input and barrier constraints that must hold (eq:petc_control_policy keeps
||xi|| < omega; eq:petc_saturation_function keeps u in its box). A study
searches the gains with optuna (NSGA-II by default, its TPE as an option);
each trial is one closed-loop run of the preset with the trial's settings on
the compiled loop, or one run per robust-tuning scenario, the worst kept.

    space = build_space(preset)                    # from the schema's metadata
    cfg = TuneConfig(preset=preset, space=space, trials=200, out=Path("out/tune"))
    result = run_study(cfg)                        # local worker processes
    write_outputs(result)                          # trials.csv, pareto.csv, pareto.png, pareto/*.yaml

The pieces, one module each:

- :mod:`~server.studies.tune.space`: the search space (:class:`Dim`,
  :func:`build_space`) from the schema's field metadata
  (``server.schema.paths.field_meta``), narrowed or widened by a space file
  (:func:`load_space_file`). h is searched as whole multiples of
  ``simulation.dt``; the per-joint K as one scale of the preset's K.
- :mod:`~server.studies.tune.objectives`: :data:`OBJECTIVES` by name,
  :data:`CONSTRAINTS` (optuna's convention: feasible when every value is
  <= 0, so infeasible trials are kept and shown apart), the error cap
  (:class:`ErrorCap`, ``--max-rmse``) one of them.
- :mod:`~server.studies.tune.scenarios`: robust tuning's :class:`Scenario`
  (one plant condition; a trial's worst over them is kept).
- :mod:`~server.studies.tune.pools`: :class:`LocalPool` (worker processes)
  and :class:`RayPool` (Ray tasks), both running :func:`evaluate`.
- :mod:`~server.studies.tune.study`: :class:`TuneConfig` and
  :func:`run_study`. The study asks a whole population, the workers run it,
  and the results are told in trial-number order, so for a seed the trials
  are the same on either pool, with any number of workers. The study is kept
  in an optuna storage (a journal file, or SQLite for a ``.db`` path): an
  interrupted study keeps its finished trials and a rerun with the same
  settings resumes it.
- :mod:`~server.studies.tune.results`: :class:`TuneResult`, every trial as a
  row and the feasible Pareto front.
- :mod:`~server.studies.tune.outputs` and
  :mod:`~server.studies.tune.figures`: trials.csv, pareto.csv, pareto.png,
  pareto/*.yaml, the front as a table and as the dashboard's summary.
- :mod:`~server.studies.tune.job`: :class:`TuneJob`, one study in the
  background, which the dashboard's Tune tab and ``/api/tune`` run.
- :mod:`~server.studies.tune.errors`: :class:`TuneError`, bad input named in
  its message.

The command line is ``petc tune`` (server/cli/study_commands.py). Every public name of the
modules above is re-exported here: import them from :mod:`server.studies.tune`.
"""

from server.studies.tune.errors import TuneError as TuneError
from server.studies.tune.figures import figure as figure
from server.studies.tune.figures import figure_rgb as figure_rgb
from server.studies.tune.figures import front_plotly as front_plotly
from server.studies.tune.figures import paper_point as paper_point
from server.studies.tune.figures import plot as plot
from server.studies.tune.job import TuneJob as TuneJob
from server.studies.tune.job import default_root as default_root
from server.studies.tune.objectives import CONSTRAINTS as CONSTRAINTS
from server.studies.tune.objectives import OBJECTIVES as OBJECTIVES
from server.studies.tune.objectives import ErrorCap as ErrorCap
from server.studies.tune.objectives import Objective as Objective
from server.studies.tune.objectives import constraint_values as constraint_values
from server.studies.tune.objectives import parse_max_rmse as parse_max_rmse
from server.studies.tune.objectives import parse_objectives as parse_objectives
from server.studies.tune.outputs import format_front as format_front
from server.studies.tune.outputs import pareto_presets as pareto_presets
from server.studies.tune.outputs import setting_text as setting_text
from server.studies.tune.outputs import summary as summary
from server.studies.tune.outputs import trial_preset as trial_preset
from server.studies.tune.outputs import write_outputs as write_outputs
from server.studies.tune.pools import LocalPool as LocalPool
from server.studies.tune.pools import RayPool as RayPool
from server.studies.tune.pools import evaluate as evaluate
from server.studies.tune.pools import make_pool as make_pool
from server.studies.tune.results import TuneResult as TuneResult
from server.studies.tune.results import collect as collect
from server.studies.tune.results import first_choice as first_choice
from server.studies.tune.results import importances as importances
from server.studies.tune.scenarios import Scenario as Scenario
from server.studies.tune.scenarios import has_noise as has_noise
from server.studies.tune.scenarios import load_scenario as load_scenario
from server.studies.tune.scenarios import scenario_of as scenario_of
from server.studies.tune.space import DEFAULT_FIELDS as DEFAULT_FIELDS
from server.studies.tune.space import LOG_DECADES as LOG_DECADES
from server.studies.tune.space import OPEN_FLOOR as OPEN_FLOOR
from server.studies.tune.space import TUNABLE_SECTIONS as TUNABLE_SECTIONS
from server.studies.tune.space import Dim as Dim
from server.studies.tune.space import build_space as build_space
from server.studies.tune.space import load_space_file as load_space_file
from server.studies.tune.space import searchable_fields as searchable_fields
from server.studies.tune.space import settings_of as settings_of
from server.studies.tune.study import STUDY_NAME as STUDY_NAME
from server.studies.tune.study import TuneConfig as TuneConfig
from server.studies.tune.study import cap_of as cap_of
from server.studies.tune.study import open_study as open_study
from server.studies.tune.study import run_study as run_study
from server.studies.tune.study import start_params as start_params
from server.studies.tune.study import working_copy as working_copy

# The list the single module had (its documented API), unchanged; the other names above are re-exported too.
__all__ = [
    "CONSTRAINTS",
    "DEFAULT_FIELDS",
    "OBJECTIVES",
    "OPEN_FLOOR",
    "Dim",
    "LocalPool",
    "Objective",
    "RayPool",
    "Scenario",
    "TuneConfig",
    "TuneError",
    "TuneJob",
    "TuneResult",
    "build_space",
    "evaluate",
    "load_scenario",
    "load_space_file",
    "parse_objectives",
    "pareto_presets",
    "plot",
    "run_study",
    "searchable_fields",
    "summary",
    "trial_preset",
    "working_copy",
    "write_outputs",
]
