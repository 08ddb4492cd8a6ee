"""The controller contract (problems.controllers.base, issue 11 item 3): declared option
schemas whose defaults are what setup uses, arguments refused before setup, the horizon a
constructor argument (never the scenario's field), and solves applied only when the
suite's verification accepts them (a failed solve falls back and says so in ``info``)."""
from __future__ import annotations

import numpy as np
import pytest

import solvers
from problems.controllers import CONTROLLERS, make_controller
from problems.controllers.options import Option, OptionError
from problems.scenarios import get_scenario
from solvers.backends import Backend, RawSolution
from solvers.lq import game as G
from solvers.registry import factory
from solvers.types import Status

MINE = ("pd", "lqr", "game", "ilqr", "ilqr_rh", "pd_planner")
# controllers whose modules still parse options ad hoc: strict expected failures, so the
# list must shrink as each declares its schema
UNDECLARED: set[str] = set()


@pytest.fixture(scope="module")
def eight():
    return get_scenario("t4.3-eight").build()


@pytest.fixture(scope="module")
def star():
    return get_scenario("t6.1-star").build()


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.xfail(
    strict=True, reason="options not declared yet")) if n in UNDECLARED else n for n in CONTROLLERS])
def test_every_controller_declares_its_options(name):
    schema = CONTROLLERS[name].options_schema
    assert schema is not None
    for key, opt in schema.items():
        assert isinstance(opt, Option) and opt.help, key
        assert opt.coerce(opt.default) == opt.default or opt.default is None, key  # defaults pass their rule
        assert key not in ("horizon", "backend", "settings", "N"), key  # constructor arguments, not options


def test_pd_defaults_are_the_documented_tuning(eight):
    """Outer loop wn = 1 rad/s, zeta = 1; inner wn = 10 rad/s, zeta = 0.8 (pd.py docstring):
    kp = wn^2, kd = 2 zeta wn."""
    pd = make_controller("pd", eight)
    assert (pd.kp, pd.kd, pd.kp_att, pd.kd_att) == (1.0, 2.0, 100.0, 16.0)
    assert pd.options == {"wn": 1.0, "zeta": 1.0, "wn_att": 10.0, "zeta_att": 0.8, "feedforward": "auto"}
    assert pd.feedforward == ("none" if eight.scenario.reference_mode == "hover" else "acceleration")
    fast = make_controller("pd", eight, wn="2")  # a CLI string, typed by the schema
    assert fast.kp == 4.0 and isinstance(fast.options["wn"], float)


@pytest.mark.parametrize("name, options, text", [
    ("pd", {"wn": -1.0}, "wn=-1.0"),
    ("pd", {"wn": "fast"}, "wn='fast'"),
    ("pd", {"gain": 1}, "unknown options ['gain']"),
    ("lqr", {"wn": 1.0}, "its options are: none"),
    ("game", {"follower": "nobody"}, "one of 'best_response', 'team'"),
    ("game", {"Q2": [1.0, 2.0]}, "26"),
    ("game", {"R22": [[1, 0], [0, 1]]}, "4 x 4"),
    ("game", {"model_substeps": 0}, ">= 1"),
    ("ilqr", {"terminal": "dare"}, "'scenario', 'lqr'"),
    ("ilqr", {"iterations": 2.5}, "iterations=2.5"),
    ("ilqr", {"c1": 0.0}, "> 0"),
    ("ilqr_rh", {"plan_steps": 10}, "unknown options ['plan_steps']"),
    ("pd_planner", {"wn": 0.0, "iterations": 1}, "wn=0.0"),
])
def test_bad_options_are_refused_without_a_scenario(name, options, text):
    with pytest.raises(OptionError) as exc:
        CONTROLLERS[name].check_arguments(options=options)
    assert f"controller {name!r}" in str(exc.value) and text in str(exc.value), str(exc.value)


@pytest.mark.parametrize("name", ["pd", "lqr"])
def test_controllers_without_a_problem_refuse_a_backend_a_profile_and_a_horizon(name, eight):
    cls = CONTROLLERS[name]
    assert not cls.uses_backend and not cls.has_horizon()
    for kwargs, text in ((dict(backend="osqp"), "do not pass a backend"),
                         (dict(settings="high"), "accuracy profile"), (dict(horizon=10), "no prediction horizon"),
                         (dict(options={"N": 10}), "unknown options ['N']")):
        with pytest.raises(ValueError, match=text.replace("[", r"\[").replace("]", r"\]")):
            cls.check_arguments(**kwargs)
    assert make_controller(name, eight).horizon is None


def test_the_horizon_is_a_constructor_argument(eight, star):
    sc = get_scenario("t4.3-eight")
    rh = make_controller("ilqr_rh", eight, horizon=7, iterations=0)
    assert rh.horizon == rh.N == 7 and eight.scenario.horizon == sc.horizon == 50  # the scenario is untouched
    assert make_controller("ilqr_rh", eight, N=9, iterations=0).horizon == 9  # the thesis' name, an alias
    assert make_controller("ilqr_rh", eight, iterations=0).horizon == sc.horizon  # default: the scenario's
    game = make_controller("game", star, horizon=12)
    assert game.horizon == game.N == 12 and game.game_at(0, star.x0).N == 12
    for bad in (0, -3, 2.5, True, "abc"):
        with pytest.raises(ValueError, match="positive integer"):
            CONTROLLERS["ilqr_rh"].check_arguments(horizon=bad)
    with pytest.raises(ValueError, match="disagree"):
        CONTROLLERS["game"].check_arguments(horizon=10, options={"N": 11})
    with pytest.raises(ValueError, match="accuracy profile"):
        CONTROLLERS["game"].check_arguments(settings="nope")
    for offline in ("ilqr", "pd_planner"):  # they plan over the scenario: plan_steps, no horizon
        assert not CONTROLLERS[offline].has_horizon()
        with pytest.raises(ValueError, match="no prediction horizon"):
            CONTROLLERS[offline].check_arguments(horizon=30)
    assert len(make_controller("ilqr", eight, plan_steps=12, iterations=0).plan.U) == 12


def test_a_horizon_past_the_reference_end_holds_its_last_sample(star):
    """A horizon longer than what is left of the reference (here 3 x the scenario's, at the
    last step) is served from the instance, which holds the last reference sample."""
    h, k = 3 * star.scenario.horizon, star.n_steps - 1
    game = make_controller("game", star, horizon=h)
    g = game.game_at(k, star.x0)
    X = star.state_ref[0] - game.x_eq
    assert g.N == h and len(g.r1) == h + 1 and len(X) == k + 2  # the reference ends one sample after k
    np.testing.assert_array_equal(g.r1[:2], X[k:])
    np.testing.assert_array_equal(g.r1[2:], np.tile(X[-1], (h - 1, 1)))  # the rest: the last sample, held
    out = game(k, star.x0)
    assert out.info["fallback"] == "" and np.all(np.isfinite(out.u))


# ---- solves applied only when verified ----------------------------------------------------------
def _scripted(fail: dict[int, set[int]], mode: str):
    """An LQ backend class that answers through ``riccati`` except on the calls
    ``fail[role]`` (role: the order sessions are opened in, e.g. the game's team session
    0, follower 1), where it claims "optimal" with a NaN x (``mode="nan"``) or the wrong
    answer x = 0 (``mode="zero"``)."""

    class Scripted(Backend):
        accepts = "lq"
        opened: list = []

        def __init__(self, name, profile, time_limit=None):
            super().__init__(name, profile, time_limit)
            self.inner = factory("riccati")("riccati", profile, time_limit)
            self.role, self.calls = len(Scripted.opened), 0
            Scripted.opened.append(self)

        def solve(self, problem, warm):
            k, self.calls = self.calls, self.calls + 1
            if k in fail.get(self.role, ()):
                n = problem.N * (problem.nx + problem.nu)
                return RawSolution(Status.OPTIMAL, x=np.full(n, np.nan) if mode == "nan" else np.zeros(n))
            return self.inner.solve(problem, warm)

    return Scripted


@pytest.fixture
def scripted():
    names = []

    def make(fail: dict[int, set[int]], mode: str = "nan") -> str:
        name = f"test/scripted-{len(names)}"
        solvers.register(name, _scripted(fail, mode), replace=True)
        names.append(name)
        return name

    yield make
    for n in names:
        solvers.unregister(n)


@pytest.mark.parametrize("mode", ["nan", "zero"])
def test_game_falls_back_on_a_claimed_optimum_it_cannot_verify(star, scripted, mode):
    """Team solves 1 and 2 fail (step 0 succeeds): steps 1, 2 apply step 0's team plan
    shifted (the recursion's plan, computed independently), step 3 solves again."""
    ctl = make_controller("game", star, horizon=10, backend=scripted({0: {1, 2}}, mode))
    ref = make_controller("game", star, horizon=10)  # the recursions: the same problem solved exactly
    x0 = star.x0
    out0 = ctl(0, x0)
    assert out0.info["fallback"] == "" and all(r.success() for r in out0.results)
    team0 = G.solve_team(ref.game_at(0, x0))
    for k in (1, 2):
        out = ctl(k, x0)
        assert out.info["fallback"] == "plan" and out.info["status"] == "optimal"  # the claim, kept
        assert len(out.results) == 1 and not out.results[0].success()
        np.testing.assert_allclose(out.u, ctl.u_eq + np.concatenate([team0.U1[k], team0.U2[k]]), atol=1e-6)
    out3 = ctl(3, x0)
    assert out3.info["fallback"] == "" and len(out3.results) == 2
    np.testing.assert_allclose(out3.u, ref(3, x0).u, atol=1e-6)


def test_game_falls_back_to_the_trim_before_any_plan_and_to_the_team_move(star, scripted):
    first = make_controller("game", star, horizon=10, backend=scripted({0: {0}}))
    out = first(0, star.x0)
    assert out.info["fallback"] == "trim" and np.array_equal(out.u, first.u_eq)
    # a failed follower solve: the follower plays u2^t, the incentive's target, so the step
    # applies the team's first move (what follower="team" computes without a follower solve)
    follower = make_controller("game", star, horizon=10, backend=scripted({1: {0}}))
    out = follower(0, star.x0)
    assert out.info["fallback"] == "team" and [r.success() for r in out.results] == [True, False]
    team = make_controller("game", star, horizon=10, follower="team")
    np.testing.assert_allclose(out.u, team(0, star.x0).u, atol=1e-6)


@pytest.mark.parametrize("mode", ["nan", "zero"])
def test_ilqr_keeps_the_nominal_when_a_solve_is_not_verified(eight, scripted, mode):
    """Every ILQR solve fails: the plans stay the LQR nominal (what iterations=0 computes),
    and every step says it applied the fallback."""
    from bench.sim import simulate

    offline = make_controller("ilqr", eight, backend=scripted({0: {0}}, mode), plan_steps=20)
    nominal = make_controller("ilqr", eight, plan_steps=20, iterations=0)
    assert offline.plan.stop_reason == "solve_failed"
    np.testing.assert_array_equal(offline.plan.U, nominal.plan.U)
    tr = simulate(eight, offline, n_steps=5)
    assert tr.status == "completed" and np.all(tr.step_info["fallback"] == 1.0)
    rh = make_controller("ilqr_rh", eight, horizon=15, backend=scripted({0: set(range(100))}, mode))
    rh_nominal = make_controller("ilqr_rh", eight, horizon=15, iterations=0)
    out = rh(0, eight.x0)
    assert out.info["fallback"] == "nominal" and out.info["status"] == "optimal"
    np.testing.assert_allclose(out.u, rh_nominal(0, eight.x0).u, atol=1e-12)
    planner = make_controller("pd_planner", eight, backend=scripted({0: {0}}, mode), plan_steps=20)
    assert planner(0, eight.x0).info["fallback"] == "nominal"
