"""`cablebench report`: a Markdown report with PNG figures from a results store.

Contents, in order: the sweep and its statuses; the environment; for each thesis table the
thesis' RMSE beside the suite's; per-scenario solver comparison tables; Dolan-More
performance profiles of time and of accuracy with shifted geometric means; per-step
solve-time distributions; 3-D and top-view payload trajectories; every failure with its
status.

Definitions used below (also printed in the report):

- a *problem* is one closed-loop task: (scenario, controller, profile, horizon, duration,
  steps, seed); the *solvers* compared on it are the backends that ran it. A run repeated
  (``--repeats``) is one entry of its problem: the repeat that fared worst, with its times
  the medians over the repeats (``comparison.fold_repeats``);
- a run *succeeds* when it completed (no error, divergence, timeout or crash) and none of
  its solves failed, by the suite's verdict (``n_failures``, ``bench.metrics``): a step's
  solve fails unless the suite's verification accepted it and no fallback was applied,
  whatever status the solver claimed. The solver's statuses are shown as its claim;
- every ranking sorts by the fraction of failed solves (``failure_fraction``: a run that did
  not complete counts as 100 %), then by time;
- *time* is the median per-step solve time the solver reports (and, for the worst-case
  profile, the slowest step); *accuracy* is the run's worst KKT residual,
  max(primal residual, dual residual, duality gap) over its steps;
- shifted geometric mean: sgm = exp(mean(log(t + s))) - s with s = ``SHIFT`` = 1 ms, failures
  counted at ``FAIL_FACTOR`` x the slowest success on the same problem (at least one control
  period). qpbenchmark shifts by 10 s, which suits cold solves of seconds; for solves of
  0.01-10 ms it turns the mean arithmetic (log(t + s) ~ log s + t / s), dominated by the
  slowest problems. 1 ms is 5 % of the 20 ms control period: ratios between fast solvers
  survive, differences far below what matters for real-time control are damped.

Modules: ``document`` (``write_report``: the summary, contents, then ``DETAIL_SECTIONS``),
one module per section family (``summary``, ``environment``, ``thesis``, ``comparison``,
``profiles``, ``steps``, ``trajectories``, ``failures``), their shared helpers (``cells``:
table cells; ``runs``: the verdict on one run) and ``drawing`` (what the sections share and
the pool the figures render in). Every public name is re-exported here.
"""
from __future__ import annotations

from bench.report.cells import md_table
from bench.report.comparison import (KIND_GROUPS, NATIVE_QP, PROBLEM_KEYS, TIME_COLUMNS, backend_kind, base_backend,
                                     comparison_table, family, fold_repeats, problems, refused, section_comparison)
from bench.report.document import DETAIL_SECTIONS, anchor, contents, write_report
from bench.report.environment import section_environment
from bench.report.failures import section_failures
from bench.report.profiles import (FAIL_FACTOR, PROFILE_METRICS, SGM_METRICS, SHIFT, profile_ratios,
                                   section_profiles, sgm_data, sgm_table, shifted_geomean)
from bench.report.runs import ACCURACY_FLOOR, accuracy, failure_fraction, rank_key, succeeded
from bench.report.steps import SINGLES_PER_FIGURE, section_steps
from bench.report.summary import TOP, best_backends, section_summary
from bench.report.thesis import (CONSTRAINT_TOL, MIN_COMMON, canonical, section_thesis, table_run, thesis_tables,
                                 thesis_verdicts)
from bench.report.trajectories import section_trajectories

__all__ = ["ACCURACY_FLOOR", "CONSTRAINT_TOL", "DETAIL_SECTIONS", "FAIL_FACTOR", "KIND_GROUPS", "MIN_COMMON",
           "NATIVE_QP", "PROBLEM_KEYS", "PROFILE_METRICS", "SGM_METRICS", "SHIFT", "SINGLES_PER_FIGURE",
           "TIME_COLUMNS", "TOP", "accuracy", "anchor", "backend_kind", "base_backend", "best_backends", "canonical",
           "comparison_table", "contents", "failure_fraction", "family", "fold_repeats", "md_table", "problems",
           "profile_ratios", "rank_key", "refused", "section_comparison", "section_environment", "section_failures",
           "section_profiles", "section_steps", "section_summary", "section_thesis", "section_trajectories",
           "sgm_data", "sgm_table", "shifted_geomean", "succeeded", "table_run", "thesis_tables", "thesis_verdicts",
           "write_report"]
