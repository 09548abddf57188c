"""Evaluation on recordings: strategies × loss profiles × trials × seeds, parameter sweeps.

* :mod:`.methods` — :class:`Method` (filter + strategy + settings) and its text form ``STRATEGY[@FILTER]``;
* :mod:`.trials` — :class:`TrialSource` (BROAD file or in-memory trial), loading and resampling per process;
* :mod:`.runner` — :class:`Cell` (one run), its key, the loss-seed derivation, :func:`run_cell`;
* :mod:`.parallel` — :class:`CellStore` (JSON lines, resumable) and :func:`execute` (serial, processes, Dask);
* :mod:`.grid` — sweep grids over recovery and filter parameters;
* :mod:`.summaries` — per-trial and per-group means, event curves, the goal check, CSV/JSON, tables;
* :mod:`.plots` — RMSE vs loss, error around loss events, heat maps (PNG);
* :mod:`.report` — ``summary.md`` of an evaluation or a sweep, the goal table;
* :mod:`.synthetic` — a noise-free constant-rotation trial with known answers, a BROAD-layout writer;
* :mod:`.study` — :func:`run_evaluation`, all of the above in one call.

``wsnmocap eval`` and ``wsnmocap sweep`` (:mod:`wsnmocap.cli.evaluate`) are
thin wrappers; docs/evaluation.md has the BROAD results.

Quaternions are Hamilton, scalar first ``[w, x, y, z]``, sensor→ENU.
"""

from .grid import GRID_PARAMS, apply_point, expand, grid_methods, parse_axis
from .methods import FILTER_PARAMS, SETTINGS_PARAMS, Method, default_strategies, parse_method, parse_methods
from .parallel import CellStore, ExecutionReport, execute
from .runner import Cell, EvalOptions, loss_seed, parse_profiles, parse_seeds, plan_cells, run_cell
from .study import CELLS_FILE, EvaluationResult, run_evaluation
from .summaries import event_curves, goal_check, per_group, per_trial
from .trials import TrialSource, group_order, parse_rate, resolve_trials

__all__ = [
    "CELLS_FILE",
    "FILTER_PARAMS",
    "GRID_PARAMS",
    "SETTINGS_PARAMS",
    "Cell",
    "CellStore",
    "EvalOptions",
    "EvaluationResult",
    "ExecutionReport",
    "Method",
    "TrialSource",
    "apply_point",
    "default_strategies",
    "event_curves",
    "execute",
    "expand",
    "goal_check",
    "grid_methods",
    "group_order",
    "loss_seed",
    "parse_axis",
    "parse_method",
    "parse_methods",
    "parse_profiles",
    "parse_rate",
    "parse_seeds",
    "per_group",
    "per_trial",
    "plan_cells",
    "resolve_trials",
    "run_cell",
    "run_evaluation",
]
