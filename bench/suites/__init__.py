"""What a sweep runs: run specifications, their stable ids, the named suites, and the QP
problem classes the micro-benchmarks and the qpbenchmark export pose.

Everything here is generic over the registries (``problems.scenarios.SCENARIOS``,
``problems.controllers.CONTROLLERS``, ``solvers.available_backends()``): a controller,
scenario or backend registered elsewhere joins every suite without a change here.

The controller contract this package reads (declared with defaults on
``problems.controllers.base.Controller``):

- ``uses_backend``: an optimisation-based controller, swept over backends;
- ``has_horizon()`` (``uses_horizon``, default ``uses_backend``): its problem has a
  prediction horizon, the constructor's ``horizon`` (the runner passes the spec's);
- ``supported_backends``: a callable ``(installed names) -> names`` or an iterable of names
  or prefixes ending in "/" (e.g. ``("riccati", "osqp", "qpsolvers/")``); None: all;
- ``supported_systems``: system names (``"one"``, ``"two-single"``...) or quad counts it can
  control; None: all;
- ``check_arguments`` / ``accepts_option``: backend, profile, horizon and options checked
  against the declared ``options_schema``.

Validation: :func:`build_specs` (the API behind ``cablebench run``) refuses a bad selection
with a :class:`SpecError` naming the argument, the bad value and what is accepted, before
any run starts; :func:`validate_specs` checks specs made any other way. A value that is
named (a scenario, controller, backend, profile, horizon, option) must apply to at least one
run; combinations that do not apply (a one-quad scenario for a two-quad controller, a
backend of another controller) are left out of a grid.

Seeds: seed 0 is the scenario as the thesis states it; seed s > 0 perturbs the initial state
reproducibly (``numpy.random.default_rng(s)``): the payload (and with it the whole formation)
moves by N(0, 5 cm) per axis and every cable angle by N(0, 2 deg)
(``problems.scenarios.ScenarioInstance.perturbed_start``).

Modules: ``spec`` (RunSpec), ``contract`` (the registries and the controller contract),
``builders`` (the named suites and their constants), ``grid`` (``build_specs``: the CLI's
selection), ``validation`` (SpecError, validate_spec), ``qp_classes`` (the QP problem
classes). Every public name is re-exported here.
"""
from __future__ import annotations

from bench.suites.builders import (BASELINE_DURATION, BASELINE_TIME_LIMIT, DEFAULT_TIME_LIMIT, MPC_LMPC_SCENARIO,
                                   MPC_LONG_HORIZON, MPC_LONG_STEPS, MPC_STEP_BUDGET, SHORT_DURATION, SHORT_HORIZON,
                                   SHORT_TIME_LIMIT, SKIP_AFTER_TIMEOUTS, SUITES, SYSTEM_DURATION,
                                   TABLE_SETUP_ALLOWANCE, TABLE_STEP_BUDGET, skip_after_timeouts, suite)
from bench.suites.contract import (backends_for, controllers, duration_free, installed_backends, n_quads,
                                   representative, scenarios, starts_on_reference, supports, thesis_quads,
                                   usable_backends, uses_horizon)
from bench.suites.grid import build_specs
from bench.suites.qp_classes import game_follower, game_team, lq_tracking, problem_classes
from bench.suites.spec import RunSpec
from bench.suites.validation import FLAGS, RESERVED_OPTIONS, SpecError, validate_spec, validate_specs

__all__ = ["BASELINE_DURATION", "BASELINE_TIME_LIMIT", "DEFAULT_TIME_LIMIT", "FLAGS", "MPC_LMPC_SCENARIO",
           "MPC_LONG_HORIZON", "MPC_LONG_STEPS", "MPC_STEP_BUDGET", "RESERVED_OPTIONS", "SHORT_DURATION",
           "SHORT_HORIZON", "SHORT_TIME_LIMIT", "SKIP_AFTER_TIMEOUTS", "SUITES", "SYSTEM_DURATION",
           "TABLE_SETUP_ALLOWANCE", "TABLE_STEP_BUDGET", "RunSpec", "SpecError", "backends_for",
           "build_specs", "controllers", "duration_free", "game_follower", "game_team", "installed_backends",
           "lq_tracking", "n_quads", "problem_classes", "representative", "scenarios", "skip_after_timeouts",
           "starts_on_reference", "suite", "supports", "thesis_quads", "usable_backends", "uses_horizon",
           "validate_spec", "validate_specs"]
