"""Chapter 6's scenarios: the incentive Stackelberg game against LQR (Table 6.1).

Line numbers (Lnnn) refer to shared/thesis/000_c8bdb83aa30415df.txt; docs/thesis_scenarios.md
(section 3) has the extraction. Readings, written down where they are used:

System and operating point (L1595): alpha1 = 45, alpha2 = 135 deg, beta1 = beta2 = 0 in the
"single" convention of eq. 3.2 (rho = [-sin b, -cos a cos b, sin a cos b]: both quads above
the payload, on either side in y): system "two-single" with
cable_angles_deg=((45, 0), (135, 0)). The trim is computed (each quad tilts 9.46 deg).

Players (L1352, "the first quadrotor is a leader"): leader = quad 1, u1 = [Fz1, Mx1, My1, Mz1];
follower = quad 2, u2 = [Fz2, Mx2, My2, Mz2] (inputs 0-3 and 4-7).

Weights (L1597-1609), diagonal in the state order of L1595, which is ours:

- Q1 (the leader's, the team's): 25 entries printed for 26 states. Kept in the printed order
  for states 1..25 and completed with 0.1146 for the 26th (dpsi2): every other quad-2 entry
  but two is 0.1146, and every angle-rate weight is 0.1146 (the package's "missing entries
  are 1" rule would make dpsi2 the largest quad-2 weight by 9x). The printed entries do not
  repeat per quad (the two 0.2865 are 5 apart, not 10): no other completion is more faithful.
- Q2 (the follower's): 28 entries printed for 26 states. Read as two spurious 1e-4 entries,
  one in each run of 1e-4: the first run has nine 1e-4 between (alpha1, dalpha1) and the
  second (573, 6) pair, eight states (beta1 .. dpsi1) need them; the trailing run has eight
  where seven states (dbeta2 .. dpsi2) remain. Dropping one from each puts the second
  (573, 6) on (alpha2, dalpha2), the same as the first on (alpha1, dalpha1), and 115 on
  beta2 (docs/thesis_scenarios.md 3.2 reaches the same reading).
- R11 (leader's cost, leader's input) = R22 (follower's cost, follower's input) =
  diag(1, .01, .01, .01); R12 (leader's cost, follower's input) = R21 (follower's cost,
  leader's input) = diag(.1, .001, .001, .001): 4 entries each for [Fz, Mx, My, Mz].
- The scenario's Q and R are the team's: Q = Qf = Q1, R = blkdiag(R11, R12) (J1 of eq. 6.5).
  The comparison LQR (single decision maker, its weights not printed, L1662) uses them:
  it is the infinite-horizon regulator of the same cost J1. The follower's Q2, R21, R22
  are also the game controller's own defaults on every scenario (``CH6_Q2``, ``CH6_R21``,
  ``CH6_R22`` in problems/controllers/game.py, the same values); these scenarios carry
  them explicitly (``Scenario.controller_options["game"]``, ``GAME_OPTIONS`` below;
  options given to the controller override them).

References (L1591-1595), 30 s at 0.02 s ("the time vector of the three trajectories is
started from the initial zero operating point", L1591); no payload start is named, so the
package's rule applies (the run starts on the reference's first full-state sample):
- star: ``problems.references.star`` defaults (three-pointed star, six segments, z = 0.1 t);
- eight: x = 0.1 t sin(0.3 t) as printed (growing amplitude, 0.3 rad/s, z = 0.1 t); the
  printed y* = x* is a line, so y = 0.05 t sin(0.6 t) (the lemniscate of
  ``problems.references.eight`` with aspect 0.5: 0.96 m/s, 0.57 m/s^2 peak, within the
  feasibility bounds; aspect 1 would reach 1.59 m/s);
- circle-square: ``problems.references.circle_square`` defaults (no RMSE printed).

Horizon: not printed (the game's sums run to N-1, N unstated); the receding-horizon game
uses the suite's N = 50 (1 s) by default (option ``N`` of the controller).

``thesis`` holds Table 6.1's RMSE (L1653-1658) for "game" and "lqr" (x, y, z in m). The
thesis does not state its RMSE window; the metrics here cover the whole run.
"""
import math

from problems.scenarios.base import Scenario, register

CABLES = ((45.0, 0.0), (135.0, 0.0))  # L1595, "single" convention

# L1597, 25 printed entries + dpsi2 = 0.1146 (see above)
Q1 = (100, 1.4286, 100, 0.5882, 10, 1.4286,
      5.7296, 5.7296, 1.1459, 0.1146, 0.1146, 0.1146, 1.1459, 0.1146, 0.1146, 0.1146,  # quad 1
      0.1146, 0.2865, 0.1146, 0.1146, 0.1146, 0.1146, 0.2865, 0.1146, 0.1146, 0.1146)  # quad 2
# L1599, 28 printed entries less one spurious 1e-4 in each run (see above)
Q2 = (1000, 143, 33, 0.0001, 100, 0.1,
      573, 6, 0.0001, 0.0001, 0.0001, 0.0001, 0.0001, 0.0001, 0.0001, 0.0001,  # quad 1
      573, 6, 115, 0.0001, 0.0001, 0.0001, 0.0001, 0.0001, 0.0001, 0.0001)  # quad 2
R11 = (1.0, 0.01, 0.01, 0.01)  # L1603
R12 = (0.1, 0.001, 0.001, 0.001)  # L1605
R21 = (0.1, 0.001, 0.001, 0.001)  # L1607
R22 = (1.0, 0.01, 0.01, 0.01)  # L1609
assert len(Q1) == len(Q2) == 26

EIGHT = dict(size=0.0, amplitude_rate=0.1, period=2 * math.pi / 0.3, aspect=0.5)

# the follower's cost J2 (eq. 6.26) for the game controller: its Q2, R21, R22 options
GAME_OPTIONS = {"game": {"Q2": Q2, "R21": R21, "R22": R22}}

_COMMON = dict(system="two-single", duration=30.0, Q=Q1, R=R11 + R12, cable_angles_deg=CABLES,
               controllers=("game", "lqr"), table="6.1", controller_options=GAME_OPTIONS)

register(Scenario(
    name="t6.1-star",
    description="Table 6.1: two quads on the star, incentive Stackelberg game vs LQR",
    reference="star",
    thesis={"game": (0.0053, 0.0009, 0.0011), "lqr": (0.0124, 0.0373, 0.0132)},
    **_COMMON,
))
register(Scenario(
    name="t6.1-eight",
    description="Table 6.1: two quads on the growing eight, incentive Stackelberg game vs LQR",
    reference="eight", reference_params=EIGHT,
    thesis={"game": (0.00136, 0.0054, 0.0028), "lqr": (0.0154, 0.0142, 0.0331)},
    **_COMMON,
))
register(Scenario(
    name="t6.1-circle-square",
    description="Section 6.4: two quads on the circle-square, game vs LQR (figures only)",
    reference="circle_square",
    **_COMMON,
))
