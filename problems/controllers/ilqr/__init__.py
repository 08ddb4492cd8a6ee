r"""Iterative LQR (thesis section 4.3, eqs. 4.6-4.22): offline over the whole scenario
("ilqr") and receding-horizon ("ilqr_rh").

The problem
-----------
On the controllers' discrete model x_{k+1} = F(x_k, u_k) (:class:`problems.discrete.
DiscreteModel`: RK4 over one sample, exact AD Jacobians), minimise the tracking cost of
eq. (4.7) over a horizon of N steps from a fixed x_0::

    J = 1/2 (x_N - xr_N)'Qf(x_N - xr_N)
        + 1/2 sum_{k<N} (x_k - xr_k)'Q(x_k - xr_k) + (u_k - ur_k)'R(u_k - ur_k)

with the scenario's Q, R, Qf and full-state reference (xr_k, ur_k) = ``inst.state_ref``.
The thesis writes u_k'R u_k; here ``ur_k`` is the reference input (the hover trim, or the
quasi-static input in "quasi_static" reference mode). Penalising u itself would pull the
thrust towards zero against gravity; with ur = trim the two readings differ only by which
input costs nothing, and (u - ur)'R(u - ur) is what the LQR of section 4.2 minimises too.

One iteration (Gauss-Newton iLQR: first-order dynamics, exact quadratic cost)
-----------------------------------------------------------------------------
1. Linearise F along the nominal (x̄_k, ū_k): A_k, B_k (eq. 4.8), all N samples in one
   batched AD call.
2. The LQ subproblem in deviations δx_k = x_k - x̄_k, δu_k = u_k - ū_k (eq. 4.9): cost
   ``1/2 (x̄_k + δx_k - xr_k)'Q(...) + 1/2 (ū_k + δu_k - ur_k)'R(...)`` (a
   :func:`solvers.lq.tracking_lq` about the shifted references xr - x̄, ur - ū), dynamics
   δx_{k+1} = A_k δx_k + B_k δu_k, δx_0 = 0. Its constant is the nominal's true cost.
   Eqs. (4.10)-(4.21) are the Riccati solution of exactly this problem (the costate sweep
   S_k, v_k); we hand the LQ problem to a backend instead, through one
   ``solvers.open_session(backend, settings)`` per plan (offline) or per controller
   (receding horizon): default ``riccati``; any QP backend solves the same problem, so
   ILQR is also a solver benchmark. QP backends are warm-started with a zero primal (the
   nominal itself) and the previous solve's dynamics multipliers (the costates, which
   converge with the iterates; shifted by one stage in receding horizon), option
   ``qp_warm_start``. A failed solve (one the suite's verification does not accept,
   ``base.verified``, or an exception) is recorded in the history and ends the
   iterations; the last nominal is kept (the controllers' fallback, reported as
   ``info["fallback"] = "nominal"``). Nothing is raised.
3. Time-varying feedback gains K_k of the same subproblem (backward Riccati pass on A_k,
   B_k, Q, R, Qf, eq. 4.17 up to the sign): ``K_k = -(R + B_k'S_{k+1}B_k)^-1 B_k'S_{k+1}A_k``,
   so that ``u = ū + K (x - x̄)`` (note the sign: K here is the negated thesis K).
   The backend gives the open-loop step, the gains are a property of the subproblem.
4. Line search on the TRUE nonlinear cost, closed loop:
   ``u_k = ū_k + α δu_k + K_k (x_k - x̄_k - α δx_k)`` rolled out on F from x_0, α = 1, 1/2,
   ... until Armijo ``J(α) <= J̄ + c1 α D`` holds, D = ∇J̄'(δx, δu) the directional
   derivative (the closed-loop rollout has derivative (δx, δu) at α = 0). The accepted
   rollout is the next nominal (eq. 4.22, u* = ū + δu, damped and with feedback).
Stop after ``iterations`` iterations, or when the relative cost decrease falls below
``tol``, or when no descent direction is left (|D| <= tol |J|), or when the line search
fails, or when a solve fails. At a fixed point the LQ step is zero, which is the
first-order optimality condition of the NLP: ILQR converges to a local optimum of the same
problem a direct NLP solve would find (a test checks it against IPOPT).

The first nominal is the LQR of section 4.2 in closed loop on the model
(u = ur_k - K_lqr (x - xr_k), the gain of :class:`problems.controllers.lqr.LQRController`):
the thesis' "when the iteration loops once, the ILQR controller becomes an LQR controller".
Counting convention (documented choice): ``iterations`` counts LQ solves after that
nominal; history entry 0 is the LQR nominal. ``iterations=0`` tracks the LQR nominal
with the constant LQR gain, which is exactly the ``lqr`` controller (tested).

Controllers
-----------
``ilqr`` (offline): in ``setup`` plan over the whole scenario (N = ``inst.n_steps``,
2000 for the 40 s thesis runs, or option ``plan_steps``) from ``inst.x0``, then track on the plant with
``u = ū_k + K_k (x - x̄_k)`` (K_k the gains of the last backward pass: the policy that
generated the final nominal; past the plan the last sample is held). Planning time is
``setup_time``. The planning solves are reported at step 0 (``ControlOutput.results`` of
step 0, so ``run_metrics``' solve statistics are those of the planning solves; per-step
tracking makes no solve), step 0's ``info`` carries the per-iteration history, and
``controller.plan`` the whole :class:`ILQRSolution`.

``ilqr_rh`` (receding horizon): every step a few iterations (option ``iterations``,
default 2) over the controller's horizon N (``self.horizon``: the constructor's
``horizon``, default ``scenario.horizon``) from the measured state, warm-started from the
previous step's policy shifted by one sample (the appended last stage uses the LQR law),
apply the first input. ``results`` holds that step's solves.

Options (``ILQR_SCHEMA``, ``ILQR_RH_SCHEMA``): ``iterations`` (ilqr: 4, the thesis'
number; ilqr_rh: 2), ``tol`` (1e-6), ``converge`` (False; True: iterate to convergence, at
most ``max_iterations`` = 50), ``plan_steps`` (ilqr only: the plan's length, default the
whole scenario), ``model_substeps`` (1), ``c1`` (1e-4), ``max_backtracks`` (10),
``threads`` (2: the Jacobians' CasADi map runs on this many threads), ``qp_warm_start``
(True), ``terminal`` ("scenario": the scenario's Qf, eq. 4.7; "lqr": the DARE solution P
of the LQR, the usual receding-horizon tail cost, which a 1 s horizon with Qf = Q lacks).

Modules
-------
:mod:`.results` (:class:`ILQRSolution`, :class:`IterationRecord`), :mod:`.evaluator`
(batched Jacobians and rollouts), :mod:`.algorithm` (:class:`ILQR`), :mod:`.planning`
(options, :func:`make_ilqr`, :func:`plan_scenario`), :mod:`.controllers` (the two
controllers).
"""
from __future__ import annotations

from .algorithm import ILQR
from .controllers import ILQRController, ILQRRHController
from .evaluator import _EVALUATORS, _Evaluator, evaluator
from .planning import (
    ILQR_RH_SCHEMA,
    ILQR_SCHEMA,
    _check_backend,
    _fallback,
    _iterations,
    _schema,
    make_ilqr,
    plan_info,
    plan_scenario,
)
from .results import ILQRSolution, IterationRecord

__all__ = ["ILQR", "ILQRSolution", "IterationRecord", "ILQRController", "ILQRRHController",
           "plan_scenario", "ILQR_SCHEMA", "ILQR_RH_SCHEMA"]
