"""RMSE windows of a scenario (Table 5.2's converged and disturbed parts) against a direct
computation on the trace's time axis, and the validation of the windows."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bench.metrics import run_metrics
from bench.sim import simulate
from problems.controllers import make_controller
from problems.scenarios import SCENARIOS


def test_window_rmse_equals_a_direct_computation_on_the_time_axis():
    # from a start 0.3 m off the reference: the LQR tracks it (from Table 5.2's far start it
    # flies quad 1 down to the payload's level within 0.34 s, and the run ends as diverged)
    sc = dataclasses.replace(SCENARIOS["t5.2-eight"], duration=1.0, disturbances=(), start=(0.3, 0.0, 0.0),
                             rmse_windows=(("early", 0.0, 0.4), ("late", 0.5, 1.0)))
    inst = sc.build()
    trace = simulate(inst, make_controller("lqr", inst))
    row = run_metrics(inst, trace)
    err = trace.x[:, 0:6:2] - trace.x_ref[:, 0:6:2]
    for name, t0, t1 in sc.rmse_windows:
        mask = (trace.t >= t0 - 1e-9) & (trace.t <= t1 + 1e-9)
        want = np.sqrt(np.mean(err[mask] ** 2, axis=0))
        got = [row[f"rmse_{a}_{name}"] for a in "xyz"]
        np.testing.assert_allclose(got, want, rtol=1e-12)
    assert row["rmse_x_early"] != pytest.approx(row["rmse_x_late"])  # the windows differ
    # a run that stops before a window ends reports NaN for it, not a partial RMSE
    short = run_metrics(inst, simulate(inst, make_controller("lqr", inst), n_steps=30))
    assert np.isnan(short["rmse_x_late"]) and np.isfinite(short["rmse_x_early"])
    # so does a window past a shortened scenario's end (the suites shorten Table 5.2 runs)
    cut = dataclasses.replace(sc, duration=0.6).build()
    assert np.isnan(run_metrics(cut, simulate(cut, make_controller("lqr", cut)))["rmse_x_late"])


@pytest.mark.parametrize("window", [("w", 0.5, 0.2), ("w", -1.0, 1.0), ("w", 1.0)])
def test_bad_windows_are_refused(window):
    with pytest.raises(ValueError, match="rmse_windows"):
        dataclasses.replace(SCENARIOS["t5.2-eight"], rmse_windows=(window,))
