"""Chapter 5's scenarios: constrained LMPC against saturated LQR (section 5.4.1) and the
disturbed LMPC/NMPC runs of Table 5.2, plus a three-quad LMPC run beyond the thesis.

Line numbers (Lnnn) refer to shared/thesis/000_c8bdb83aa30415df.txt; docs/thesis_scenarios.md
(section 2) has the extraction. Readings, written down where they are used:

System and operating point (L1150): alpha1 = alpha2 = 90 deg, beta1 = 45, beta2 = -45 deg
in the "single" convention of eq. 3.2 (both quads above the payload, on either side in x):
system "two-single" with cable_angles_deg=((90, 45), (90, -45)). The trim is computed (each
quad tilts 9.46 deg towards the payload), not "Euler angles zero".

Weights (L1154-1156): Q = Qf as printed, completed with ones (21 entries for 26 states);
R read as thrust 0.01, torques 0.1 per quad (14 entries for 8 inputs; see the package
docstring). The LMPC penalises the deviation from the trim input, not the absolute u.

Horizons (L1150): the thesis predicts 900 steps with a 120-step control horizon
(``THESIS_HORIZON``, ``THESIS_CONTROL_HORIZON``; pass ``N=900, Nc=120`` to the controller).
The scenarios default to N = 50 (1 s), the horizon the suite's closed-loop timings use.

Duration: 30 s everywhere ("the tracking time is up to 30s", L1150; the eight's chapter-5
duration is not printed, and the disturbance of Table 5.2 starts at 20 s).

Rotor limits: 700 rad/s on all eight rotors (L1158), i.e. 0 <= f_i <= 2.73 N per rotor
(``problems.actuators``); the plant saturates every controller at the rotors, the LMPC
also constrains them. "LQR with saturated inputs" is the existing "lqr" controller on the
saturating plant.

State constraints, section 5.4.1 (L1160, L1183, L1219):
- "x_k <= -0.5" (spiral) and "x_k <= -0.4" (eight) cannot be read literally: the spiral
  reference starts at x = 1 and the plant at x = 0, the eight at x = 0, so both would start
  infeasible and the payload could never "closely track the desired spiral path" (L1162).
  We read a sign typo: a wall **x >= -0.5** (spiral) and **x >= -0.4** (eight), which the
  reference crosses (spiral x = cos in [-1, 1]; eight x = sin in [-1, 1]): the LMPC must
  flatten the far side of every turn against the wall, "the x direction constraint is
  clearly observed" (L1219), while the saturated LQR, which knows no state constraint,
  follows the reference through it. (The other way to make it feasible, an offset to
  x <= 0.5, would keep the payload away from the reference's printed start (1, 0, 0).)
- "88 deg <= alpha1 = alpha2 <= 92 deg, 40 deg <= beta1 = beta2 <= 50 deg" (L1160) with
  beta2 = -45 deg at the operating point (L1150): read as the same bounds on each angle
  about its own operating value, +-2 deg on alpha and +-5 deg on beta: alpha1, alpha2 in
  [88, 92], beta1 in [40, 50] and **beta2 in [-50, -40]** (the mirror image; beta2 in
  [40, 50] would exclude the operating point by 85 deg). "alpha1 = alpha2" is a shorthand
  for "both", not an equality constraint.
- the spiral's period is not printed (references.py chose 10 s): with alpha held within
  +-2 deg of 90 deg the cables can give the payload at most g tan(2 deg) = 0.34 m/s^2
  across the formation (y), less than the 0.39 m/s^2 a 10 s unit-radius turn needs, so
  the printed angle band would make the printed spiral untrackable (measured: the LMPC
  overshoots in y by over 1 m). Section 5.4.1's spiral uses ``SPIRAL_PERIOD_541`` = 15 s
  (0.18 m/s^2, two turns in 30 s): the band is still active (the approach from (0, 0, 0)
  saturates it), the spiral is trackable. Table 5.2 prints no such band (70..100 deg) and
  keeps the 10 s spiral.
- the eight (L1219) prints only the payload bounds ("including x <= -0.4 and
  -1.0 <= y <= 1.0"): those two are used; with the unit-amplitude eight y = sin(2wt) the y
  bounds are touched at the lobe tips.

Table 5.2 (L1231-1295), both trajectories:
- start (-1, 1.5, 0) (L1237), at rest in the trim formation;
- reference: the same spiral (start (1, 0, 0)) and eight (start (0, 0, 0)) as in 5.4.1.
  L1233/L1237 contradict each other on the reference start ("start away from (0, 0, 0)"
  vs "moves closer to the desired starting point (0, 0, 0)"); the printed box
  -1 <= x <= 1, -1.4 <= y <= 1.7 encloses exactly the unit-radius spiral centred at the
  origin, so the 5.4.1 spiral is kept;
- constraints as printed (L1235): -1 <= x <= 1, -1.4 <= y <= 1.7, 70 <= alpha1, alpha2 <= 100,
  20 <= beta1 <= 70, -70 <= beta2 <= -20, |phi|, |theta|, |psi| <= 20 deg for both quads;
- the disturbance "added to the system thrust 1.5 ... from time 20s" (L1233): read as
  **+1.5 N added to the thrust Fz of each quad** (``Disturbance("thrust", 1.5, start=20,
  quad=None)``) from t = 20 s to the end. Why: the text says *added* (additive, not a
  factor), *the system thrust* (the thrust input of the system, both quads, not one), no
  unit but the thrust is in N, and the size is plausible: 25 % of the 5.97 N per-quad trim
  thrust, a step the controllers must reject with the 10.9 N a quad can give. It is applied
  after the rotor saturation (an external force along each body z axis), so it is a true
  model mismatch the LMPC does not know. A multiplicative reading (x1.5, +3 N per quad at
  trim) would need a new Disturbance kind.
- "the changes of the model parameters are considered and same external disturbances are
  applied" (L1144), with no parameter or size printed: read as a **payload 20 % heavier in
  the plant than in every controller's model** (0.24 kg against Table 4.1's 0.2 kg,
  ``T52_PLANT``): the parameter a transport task least controls, and a size that shifts the
  hover thrust by 2.8 % per quad, well inside the rotor limits. The plant starts from the
  model's trim, so it sags at first; the controllers keep Table 4.1's model. The
  ``-nominal`` variants (no table) run the same scenarios without the mismatch.
- ``thesis`` holds Table 5.2's RMSE for "nmpc" and "lmpc" (x, y, z in m). The thesis does
  not state its RMSE window; its values (mm) cannot include the ~1.8 m approach from the
  start point, so compare the converged part too (see docs/thesis_scenarios.md section 6).

Section 5.4.1's LMPC-vs-LQR RMSE (Table 5.1) is missing from the thesis (cited L1921 with
"0.0012 (m) using LMPC"): those scenarios carry no thesis values. Their claim is about
constraints ("the x direction constraint is clearly observed", L1219, against the LQR that
knows none), so the report judges Table 5.1 by constraint satisfaction on the plant
(``keeps_constraints``): the LMPC completes within the state bounds, the saturated LQR
leaves them or diverges.
"""
from dataclasses import replace

from problems.scenarios.base import SCENARIOS, Disturbance, Scenario, register
from problems.scenarios.ch4 import Q_TWO, R_TWO

THESIS_HORIZON = 900  # L1150: "prediction horizon is selected as 900 steps"
THESIS_CONTROL_HORIZON = 120  # L1150: "and the control horizon as 120 steps"

CABLES = ((90.0, 45.0), (90.0, -45.0))  # L1150, "single" convention
ANGLES_541 = {"alpha1": (88.0, 92.0), "alpha2": (88.0, 92.0),
              "beta1": (40.0, 50.0), "beta2": (-50.0, -40.0)}  # L1160, our reading of beta2
BOUNDS_T52 = {
    "xP": (-1.0, 1.0), "yP": (-1.4, 1.7),
    "alpha1": (70.0, 100.0), "alpha2": (70.0, 100.0),
    "beta1": (20.0, 70.0), "beta2": (-70.0, -20.0),
    **{f"{a}{k}": (-20.0, 20.0) for k in (1, 2) for a in ("phi", "theta", "psi")},
}  # L1235
SPIRAL_PERIOD_541 = 15.0  # s: the +-2 deg alpha band allows at most g tan(2 deg) = 0.34 m/s^2 in y
THRUST_DISTURBANCE = Disturbance("thrust", 1.5, start=20.0, quad=None)  # L1233, our reading
# Table 5.2's RMSE window is not printed: its mm-level values cannot include the ~1.8 m
# approach, so the suite reports, beside the whole run, the converged undisturbed part and
# the disturbed part (our choice of windows: 10 s settles the approach in every run measured)
T52_WINDOWS = (("converged", 10.0, 20.0), ("disturbed", 20.0, 30.0))
T52_PLANT = {"payload_mass": 0.24}  # L1144 "changes of the model parameters", our reading
# Table 5.2's LMPC keeps its cables taut as the NMPC does (a reading beyond the thesis, whose
# plant has rigid links): from the far start, with the heavier payload, every LMPC without the
# rows slackens a cable at step 28-30 and leaves the model's domain; the rows, relinearised
# along the last plan with a floor of 0.3 x the trim tension, keep both loops taut for 1500
# steps (measured; problems/controllers/lmpc.py has the alternatives that failed). The same
# for both controllers of the table: the NMPC's tension rows are on by default.
T52_CONTROLLER_OPTIONS = {"lmpc": {"cable_tension": True, "tension_rows": "plan", "tension_floor": 0.3}}

_COMMON = dict(system="two-single", cable_angles_deg=CABLES, duration=30.0, Q=Q_TWO, R=R_TWO,
               horizon=50)

register(Scenario(
    name="t5.1-spiral",
    description="Section 5.4.1: two quads on the spiral from (0,0,0), wall x >= -0.5, "
                "cable angles +-2/+-5 deg, rotor limits; LMPC vs saturated LQR",
    reference="spiral", reference_params={"period": SPIRAL_PERIOD_541}, start=(0.0, 0.0, 0.0),
    state_bounds={"xP": (-0.5, None), **ANGLES_541},
    controllers=("lmpc", "lqr"), table="5.1", keeps_constraints=("lmpc",), **_COMMON,
))
register(Scenario(
    name="t5.1-eight",
    description="Section 5.4.1: two quads on the eight from (0,0,0), wall x >= -0.4, "
                "-1 <= y <= 1, rotor limits; LMPC vs saturated LQR",
    reference="eight", start=(0.0, 0.0, 0.0),
    state_bounds={"xP": (-0.4, None), "yP": (-1.0, 1.0)},
    controllers=("lmpc", "lqr"), table="5.1", keeps_constraints=("lmpc",), **_COMMON,
))
register(Scenario(
    name="t5.2-spiral",
    description="Table 5.2: two quads on the spiral from (-1,1.5,0), box and angle constraints, "
                "+1.5 N thrust disturbance on each quad from 20 s; NMPC vs LMPC",
    reference="spiral", start=(-1.0, 1.5, 0.0), state_bounds=BOUNDS_T52,
    disturbances=(THRUST_DISTURBANCE,), controllers=("nmpc", "lmpc"), table="5.2",
    thesis={"nmpc": (0.0052, 0.0032, 0.00152), "lmpc": (0.0054, 0.0042, 0.00331)},
    rmse_windows=T52_WINDOWS, plant_params=T52_PLANT, controller_options=T52_CONTROLLER_OPTIONS,
    **_COMMON,
))
register(Scenario(
    name="t5.2-eight",
    description="Table 5.2: two quads on the eight from (-1,1.5,0), box and angle constraints, "
                "+1.5 N thrust disturbance on each quad from 20 s; NMPC vs LMPC",
    reference="eight", start=(-1.0, 1.5, 0.0), state_bounds=BOUNDS_T52,
    disturbances=(THRUST_DISTURBANCE,), controllers=("nmpc", "lmpc"), table="5.2",
    thesis={"nmpc": (0.00125, 0.00172, 0.00241), "lmpc": (0.0024, 0.0073, 0.0027)},
    rmse_windows=T52_WINDOWS, plant_params=T52_PLANT, controller_options=T52_CONTROLLER_OPTIONS,
    **_COMMON,
))
for _name in ("t5.2-spiral", "t5.2-eight"):  # the same without the model mismatch (no table)
    _base = SCENARIOS[_name]
    register(replace(_base, name=f"{_name}-nominal", table="", thesis={}, plant_params={},
                     description=_base.description + "; no model mismatch (plant = model)"))
# beyond the thesis: three quads (azel convention, cables at 45 deg elevation, 120 deg apart),
# section 5.4.1's spiral, start and wall; weights extended per quad as for two. See
# THREE_CABLE_BANDS for the cable-angle bounds and why they are needed.
THREE_AZIMUTHS = {1: 180.0, 2: -60.0, 3: 60.0}  # deg, the computed trim of system "three"
THREE_ELEVATION = 45.0  # deg
#: Cable-angle bounds of the three-quad LMPC scenario: section 5.4.1's two bands, by role,
#: about each cable's operating angles: +-5 deg on the elevation (the angle that tilts the
#: cable towards or away from the payload's vertical, beta's role in 5.4.1) and +-2 deg on
#: the azimuth (the sideways swing, alpha's role). Why bounds at all: the thesis' LMPC
#: bounds the cable angles to keep the plant where its linearisation about the trim holds.
#: Without them (attitudes only, as first registered) the LMPC from (0, 0, 0), 1 m off
#: the reference, drove quad 1's thrust to its lower limit and cable 1 below the
#: horizontal: its one-step prediction error reached 0.43 (m, rad) within 50 steps and the
#: plant diverged at step 85 (the LQR, knowing no bounds, at step 250). With the bands the
#: prediction error stays below 3e-3 and the LMPC completes (measured, N = 50, piqp). The
#: horizontal force the payload needs comes from the elevations (three in-plane directions
#: 120 deg apart span the plane), so the +-2 deg azimuth band does not cap it the way
#: alpha's band caps the two-quad case across its formation: the 10 s spiral is kept.
THREE_CABLE_BANDS = {
    **{f"alpha{k}": (a - 2.0, a + 2.0) for k, a in THREE_AZIMUTHS.items()},
    **{f"beta{k}": (THREE_ELEVATION - 5.0, THREE_ELEVATION + 5.0) for k in THREE_AZIMUTHS},
}
register(Scenario(
    name="x5-three-spiral",
    description="Beyond the thesis: three quads on the spiral from (0,0,0), wall x >= -0.5, "
                "cable angles +-2 (azimuth) / +-5 (elevation) deg, attitudes within +-20 deg, "
                "rotor limits; LMPC and NMPC vs saturated LQR",
    system="three", reference="spiral", start=(0.0, 0.0, 0.0), duration=30.0,
    Q=(100, 1, 100, 1, 100, 1) + (1,) * 30, R=(0.01, 0.1, 0.1, 0.1) * 3,
    state_bounds={"xP": (-0.5, None), **THREE_CABLE_BANDS,
                  **{f"{a}{k}": (-20.0, 20.0) for k in (1, 2, 3) for a in ("phi", "theta")}},
    controllers=("lmpc", "nmpc", "lqr"), table="", horizon=50,
    # the LMPC keeps its cables taut here too, with Table 5.2's rows (a reading beyond the
    # thesis, like the scenario): without them, since slack cables end a run
    # (problems.domain), every LMPC backend slackens cable 1 at step 1 (tension -0.32 N with
    # piqp and riccati+piqp: quad 1's thrust driven towards its lower limit from the start
    # at rest) and the run ends at step 2; with them the tensions stay >= 0.28 N (measured,
    # N = 50)
    controller_options=T52_CONTROLLER_OPTIONS,
))
