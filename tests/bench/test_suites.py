"""What the named suites run, per-run time limits, horizons in the store, and the QP problem
classes (checked against a second formulation)."""
from __future__ import annotations

import dataclasses
from collections import Counter

import numpy as np
import pytest

from bench import suites as S
from bench.runner import execute_run, hard_deadline
from bench.suites import RunSpec


@pytest.fixture(scope="module")
def default_suite():
    return S.suite("default")


def test_default_suite_covers_every_controller_on_both_systems_once(default_suite):
    specs = default_suite
    assert len({s.run_id for s in specs}) == len(specs)
    ctrls, scs = S.controllers(), S.scenarios()
    quads = {(s.controller, S.n_quads(scs[s.scenario].system)) for s in specs}
    for c, cls in ctrls.items():
        for n in (1, 2):
            sc = S.representative(n, c)
            if sc is not None and S.supports(cls, sc):
                assert (c, n) in quads, (c, n)
    # part 2 (2 s, default backend, not a table scenario's own run) only where no table or sweep runs it
    table_or_sweep = Counter((s.controller, S.n_quads(scs[s.scenario].system)) for s in specs
                             if s.time_limit == S.SHORT_TIME_LIMIT or
                             (scs[s.scenario].table and s.controller in scs[s.scenario].controllers))
    system_runs = [s for s in specs if s.time_limit == S.DEFAULT_TIME_LIMIT and not
                   (scs[s.scenario].table and s.controller in scs[s.scenario].controllers)]
    assert system_runs
    for s in system_runs:
        assert (s.controller, S.n_quads(scs[s.scenario].system)) not in table_or_sweep, s.label()


def test_default_suite_sweeps_every_backend_on_a_start_on_the_reference(default_suite):
    sweep = [s for s in default_suite if s.time_limit == S.SHORT_TIME_LIMIT]
    installed = S.installed_backends()
    ctrls = S.controllers()
    for c, cls in ctrls.items():
        mine = [s for s in sweep if s.controller == c]
        if not cls.uses_backend or not cls.sweep_in_default:
            assert not mine, c
            continue
        assert sorted(s.backend for s in mine) == sorted(S.backends_for(cls, installed)), c
        assert len({s.scenario for s in mine}) == 1
        sc = S.scenarios()[mine[0].scenario]
        assert S.starts_on_reference(sc), (c, sc.name)
        assert all(s.horizon == (S.SHORT_HORIZON if S.uses_horizon(cls) else None) for s in mine)
    assert not S.starts_on_reference(S.scenarios()["t5.2-spiral"])  # starts 1.8 m away
    assert S.starts_on_reference(S.scenarios()["t5.1-eight"])  # names (0, 0, 0): the eight's first point


def test_default_suite_runs_every_table_at_full_duration(default_suite):
    """Every thesis table's controllers (nmpc by its declared stand-in nmpc_rti) at the
    scenario's full duration, default backend, with a per-step time limit."""
    ctrls = S.controllers()
    tables = {(s.scenario, s.controller): s for s in default_suite if s.n_steps is None and s.duration is None
              and s.backend is None and s.horizon is None}
    for sc in S.scenarios().values():
        if not sc.table:
            continue
        for c in sc.controllers:
            ran = ctrls[c].table_stand_in or c
            spec = tables.get((sc.name, ran))
            assert spec is not None, (sc.name, c)
            assert spec.time_limit == S.TABLE_SETUP_ALLOWANCE + S.TABLE_STEP_BUDGET * round(sc.duration / sc.dt)
    assert ("t5.2-spiral", "nmpc_rti") in tables and ("t5.2-spiral", "nmpc") not in tables
    thesis = S.suite("thesis")
    assert {("t5.2-spiral", "nmpc"), ("t5.2-spiral", "nmpc_rti")} <= {(s.scenario, s.controller) for s in thesis}


def test_time_limit_is_not_part_of_the_run_id():
    a = RunSpec("t4.2-three-doors", "lqr")
    assert dataclasses.replace(a, time_limit=3.0).run_id == a.run_id == "38137458ebfd"
    assert RunSpec.from_dict(dataclasses.replace(a, time_limit=3.0).to_dict()).time_limit == 3.0
    assert hard_deadline(None) is None and hard_deadline(4.0) == 6.0 and hard_deadline(30.0) == 36.0


def test_worker_cpu_time_from_proc_matches_the_process_clock():
    import os
    import time

    from bench.runner import process_cpu_time

    t0 = time.process_time()
    while time.process_time() - t0 < 0.3:  # burn some CPU so both clocks move
        sum(i * i for i in range(10_000))
    cpu = process_cpu_time(os.getpid())
    if cpu is None:
        pytest.skip("no /proc on this system: the hard deadline falls back to wall time")
    assert abs(cpu - time.process_time()) < 0.05  # two readings of one counter (clock ticks of 10 ms)


def test_a_spec_time_limit_ends_the_run_as_a_timeout():
    spec = RunSpec("t4.2-three-doors", "lqr", n_steps=50, time_limit=1e-9)
    row = execute_run(spec, keep_trace=False)["row"]
    assert row["status"] == "timeout" and row["time_limit"] == 1e-9 and row["n_steps"] == 0
    row = execute_run(spec, time_limit=99.0, keep_trace=False)["row"]  # the spec's own limit wins
    assert row["status"] == "timeout"
    row = execute_run(dataclasses.replace(spec, time_limit=None), time_limit=99.0, keep_trace=False)["row"]
    assert row["status"] == "completed" and row["n_steps"] == 50


def test_offline_planners_record_no_horizon_receding_horizon_ones_do():
    assert not S.uses_horizon(S.controllers()["ilqr"]) and not S.uses_horizon(S.controllers()["pd_planner"])
    assert S.uses_horizon(S.controllers()["ilqr_rh"])
    rows = {c: execute_run(RunSpec("t4.3-eight", c, horizon=h, duration=0.1), keep_trace=False)["row"]
            for c, h in (("ilqr", None), ("ilqr_rh", 6))}
    assert rows["ilqr"]["status"] == rows["ilqr_rh"]["status"] == "completed"
    assert rows["ilqr"]["horizon"] is None and rows["ilqr_rh"]["horizon"] == 6
    # a horizon for a controller without one is refused, by the API and by the controller
    with pytest.raises(S.SpecError, match="no prediction horizon") as exc:
        S.build_specs(scenario="t4.3-eight", controller="ilqr", horizon="10,20")
    assert exc.value.field == "horizon" and exc.value.for_cli().startswith("--horizon 10:")
    bad = RunSpec("t4.3-eight", "ilqr", horizon=6, duration=0.1)
    with pytest.raises(S.SpecError, match="no prediction horizon"):
        S.validate_spec(bad)
    row = execute_run(bad, keep_trace=False)["row"]
    assert row["status"] == "error" and "no prediction horizon" in row["message"]
    # in a grid the horizons go to the controllers that have one
    specs = S.build_specs(scenario="t4.3-eight", controller="ilqr,ilqr_rh", horizon="10,20")
    assert sorted((s.controller, s.horizon) for s in specs) == [("ilqr", None), ("ilqr_rh", 10), ("ilqr_rh", 20)]


def test_a_horizon_longer_than_the_scenarios_runs_to_the_end():
    """The spec's horizon reaches the controller (not the scenario): a receding-horizon
    controller predicting 3 x the scenario's horizon past a 0.1 s reference runs on the held
    last sample, and the row records the horizon it used."""
    sc = S.scenarios()["t4.3-eight"]
    h = 3 * sc.horizon
    row = execute_run(RunSpec("t4.3-eight", "ilqr_rh", horizon=h, duration=0.1, options=(("iterations", 1),)),
                      keep_trace=False)["row"]
    assert row["status"] == "completed" and row["n_steps"] == 5 and row["horizon"] == h
    assert S.scenarios()["t4.3-eight"].horizon == sc.horizon  # the registry's scenario is untouched


def test_the_runner_passes_the_horizon_to_the_controller_not_the_scenario(monkeypatch):
    """A probe controller sees the registry's scenario (its horizon unchanged) and the
    spec's horizon as its constructor argument; the row stores the horizon it used."""
    from problems.controllers import CONTROLLERS, ControlOutput, Controller

    seen = []

    class Probe(Controller):
        name, description, uses_horizon, options_schema = "probe", "records what it is given", True, {}

        def setup(self):
            seen.append((self.inst.scenario.horizon, self.horizon))

        def control(self, k, x):
            return ControlOutput(u=np.asarray(self.inst.trim.u, float))

    monkeypatch.setitem(CONTROLLERS, "probe", Probe)
    sc = S.scenarios()["t4.2-three-doors"]
    for h, used in ((None, sc.horizon), (7, 7), (3 * sc.horizon, 3 * sc.horizon)):
        row = execute_run(RunSpec(sc.name, "probe", horizon=h, n_steps=2), keep_trace=False)["row"]
        assert row["status"] == "completed" and row["horizon"] == used, row.get("message")
        assert seen.pop() == (sc.horizon, used)


@pytest.mark.parametrize("kwargs, field, text", [
    (dict(scenario="nope", controller="lqr"), "scenario", "unknown scenario"),
    (dict(scenario="t4.2-three-doors", controller="nope"), "controller", "unknown controller"),
    (dict(scenario="t4.2-three-doors", controller="game"), "controller", "2-quad"),
    (dict(scenario="t4.3-eight", controller="lmpc", backend="nope"), "backend", "not a backend"),
    (dict(scenario="t4.3-eight", controller="lmpc", backend="casadi/ipopt"), "backend", "not a backend"),
    (dict(scenario="t4.2-three-doors", controller="pd", backend="osqp"), "backend", "no optimisation problem"),
    (dict(scenario="t4.2-three-doors", controller="pd", settings="high"), "settings", "no optimisation problem"),
    (dict(scenario="t4.3-eight", controller="lmpc", settings="nope"), "settings", "unknown accuracy profile"),
    (dict(scenario="t4.3-eight", controller="lmpc", horizon=0), "horizon", ">= 1"),
    (dict(scenario="t4.3-eight", controller="lmpc", horizon="2.5"), "horizon", "not an integer"),
    (dict(scenario="t4.2-three-doors", controller="lqr", n_steps=0), "n_steps", ">= 1"),
    (dict(scenario="t4.2-three-doors", controller="lqr", duration=-1.0), "duration", "> 0"),
    (dict(scenario="t4.2-three-doors", controller="lqr", duration=0.001), "duration", "one control step"),
    (dict(scenario="t4.2-three-doors", controller="lqr", seeds="0,-1"), "seeds", ">= 0"),
    (dict(scenario="t4.2-three-doors", controller="lqr", repeats=0), "repeats", ">= 1"),
    (dict(scenario="t4.2-three-doors", controller="lqr", substeps=0), "substeps", ">= 1"),
    (dict(scenario="t4.2-three-doors", controller="pd", options={"wn": -1}), "options", "wn=-1"),
    (dict(scenario="t4.2-three-doors", controller="pd", options={"nope": 1}), "options", "no selected controller"),
    (dict(scenario="t4.3-eight", controller="ilqr_rh", options={"horizon": 5}), "options", "not a controller option"),
    (dict(scenario="t4.3-eight", controller="ilqr_rh", horizon=5, options={"N": 7}), "options", "given twice"),
    (dict(scenario="t4.3-eight", controller="ilqr_rh", options={"N": 0}), "options", ">= 1"),
    (dict(scenario="t6.1-star", controller="game", options={"Q2": [1, 2]}), "options", "26"),
    (dict(suite_name="baseline", scenario="t6.1-star"), "scenario", "not in suite"),
])
def test_build_specs_refuses_a_bad_selection(kwargs, field, text):
    with pytest.raises(S.SpecError) as exc:
        S.build_specs(kwargs.pop("suite_name", None), **kwargs)
    assert exc.value.field == field and text in str(exc.value), str(exc.value)


def test_grids_leave_out_what_does_not_apply_and_options_go_where_declared():
    specs = S.build_specs(scenario="t4.2-three-doors,t6.1-star", controller="game,pd", backend="riccati",
                          options={"wn": 2.0, "follower": "team"})
    got = sorted((s.scenario, s.controller, s.backend, s.options) for s in specs)
    assert got == [("t4.2-three-doors", "pd", None, (("wn", 2.0),)),
                   ("t6.1-star", "game", "riccati", (("follower", "team"),)),
                   ("t6.1-star", "pd", None, (("wn", 2.0),))]
    # option N is the horizon's other name: one run, one run_id
    assert S.build_specs(scenario="t4.3-eight", controller="ilqr_rh,pd", options={"N": 7}) == \
        S.build_specs(scenario="t4.3-eight", controller="ilqr_rh,pd", horizon=7)
    # every spec of every named suite passes the same validation
    for name in S.SUITES:
        S.validate_specs(S.suite(name))


def test_mpc_suite_is_the_chapter_5_study():
    specs = S.suite("mpc")
    assert len({s.run_id for s in specs}) == len(specs)
    ctrls, installed = S.controllers(), S.installed_backends()
    lmpc_b = S.backends_for(ctrls["lmpc"], installed)
    n50 = [s for s in specs if s.controller == "lmpc" and s.scenario == S.MPC_LMPC_SCENARIO and s.horizon is None
           and s.backend in lmpc_b]
    n200 = [s for s in specs if s.controller == "lmpc" and s.horizon == S.MPC_LONG_HORIZON]
    assert sorted(s.backend for s in n50) == sorted(lmpc_b) and all(s.n_steps is None for s in n50)
    assert sorted(s.backend for s in n200) == sorted(lmpc_b)
    assert all(s.n_steps == S.MPC_LONG_STEPS and s.scenario == S.MPC_LMPC_SCENARIO for s in n200)
    assert S.scenarios()[S.MPC_LMPC_SCENARIO].horizon == 50
    for sc in ("t5.2-spiral", "t5.2-eight"):
        got = {s.backend for s in specs if s.scenario == sc and s.controller == "nmpc"}
        assert set(S.backends_for(ctrls["nmpc"], installed)) <= got
        assert {"lmpc", "nmpc_rti"} <= {s.controller for s in specs if s.scenario == sc}
        assert all(s.n_steps is None and s.duration is None for s in specs if s.scenario == sc)
    for s in specs:
        sc = S.scenarios()[s.scenario]
        planned = s.n_steps or round(sc.duration / sc.dt)
        assert s.time_limit == pytest.approx(S.MPC_STEP_BUDGET * planned)
    assert S.skip_after_timeouts("mpc") == 1 and S.skip_after_timeouts("default") == S.SKIP_AFTER_TIMEOUTS
    assert S.skip_after_timeouts(None) is None and S.skip_after_timeouts("thesis") is None


@pytest.fixture(scope="module")
def classes():
    from problems.scenarios import get_scenario

    out = {}
    for name, c in S.problem_classes().items():
        inst = get_scenario(c["scenario"]).build()
        out[name] = (inst, c["builder"](inst, horizon=c["horizon"]))
    return out


def test_problem_classes_cover_lq_tracking_the_lmpc_and_the_game(classes):
    assert {"lq-tracking-one", "lq-tracking-two", "lmpc-soft-two", "game-team-two", "game-follower-two"} <= \
        set(classes)
    inst, lq = classes["lmpc-soft-two"]
    qp = lq.compile("sparse")
    n_rotors = 4 * inst.system.n_quads
    assert lq.N == inst.scenario.horizon and qp.n_slack > 0  # soft state bounds: slack variables
    assert lq.D.shape[-2] == 2 * n_rotors  # rotor rows lo <= G u <= hi, as [G; -G]


def test_lmpc_class_agrees_in_both_forms_and_two_solvers(classes):
    """Second formulation: the sparse QP (interior point) and the condensed QP (another
    solver) of the same LQ problem reach the same optimal first input and cost."""
    from solvers import solve

    _, lq = classes["lmpc-soft-two"]
    sparse, condensed = lq.compile("sparse"), lq.compile("condensed")
    a = solve(sparse.problem(), "qpsolvers/clarabel", "high")
    b = solve(condensed.problem(), "qpsolvers/piqp", "high")
    assert a.success("high") and b.success("high")
    (Xa, Ua), (Xb, Ub) = sparse.unpack(a.x), condensed.unpack(b.x)
    assert np.max(np.abs(Ua - Ub)) < 1e-4 * max(1.0, np.max(np.abs(Ua)))
    assert lq.cost(Xa, Ua) == pytest.approx(lq.cost(Xb, Ub), rel=1e-6)


def test_game_classes_match_the_game_recursions(classes):
    """The team QP through a QP backend equals the team recursion (eqs. 6.11-6.24); the
    follower QP's optimum is the team input u2^t, which is what the incentive is for."""
    from solvers.lq import game as G
    from problems.controllers import make_controller
    from solvers import solve

    inst, team_lq = classes["game-team-two"]
    ctl = make_controller("game", inst)
    g = ctl.game_at(0, inst.x0)
    team = G.solve_team(g)
    qp = team_lq.compile("sparse")
    r = solve(qp.problem(), "qpsolvers/clarabel", "high")
    assert r.success("high")
    X, U = qp.unpack(r.x)
    scale = max(1.0, np.max(np.abs(team.lq.U)))
    assert np.max(np.abs(U - team.lq.U)) < 1e-5 * scale
    _, follower_lq = classes["game-follower-two"]
    fq = follower_lq.compile("sparse")
    r2 = solve(fq.problem(), "qpsolvers/clarabel", "high")
    assert r2.success("high")
    _, U2 = fq.unpack(r2.x)
    assert np.max(np.abs(U2 - team.lq.U[:, 4:])) < 1e-4 * scale


def test_mpc_suite_filtered_to_a_few_backends_and_truncated():
    specs = S.build_specs("mpc", backend="osqp,casadi/ipopt", n_steps=20)
    assert specs and all(s.n_steps == 20 for s in specs)
    assert {s.backend for s in specs} <= {"osqp", "casadi/ipopt", None}
    assert {(s.controller, s.horizon) for s in specs if s.scenario == S.MPC_LMPC_SCENARIO and s.backend == "osqp"} \
        == {("lmpc", None), ("lmpc", S.MPC_LONG_HORIZON)}
    assert {s.scenario for s in specs if s.controller == "nmpc" and s.backend == "casadi/ipopt"} >= \
        {"t5.2-spiral", "t5.2-eight"}
    assert all(s.time_limit for s in specs)  # the suite's limits survive the selection
