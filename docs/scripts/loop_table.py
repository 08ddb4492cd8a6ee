"""The closed-loop table of docs/performance.md ("The Table 5.2 loops") from run directories.

    python docs/scripts/loop_table.py /tmp/t52/lmpc /tmp/t52/rti /tmp/t52/nmpc ...

One markdown row per run of each ``cablebench run --out DIR``: status, the controller's
time for step 0 (the initial plan included) and its median, p95 and max over the other
steps, the median of the same steps without the suite's verification of their answers
(``QPResult.verify_time``, absent from traces recorded before it: "-"), the solver's
iterations per step (median / max), the steps whose answer failed the suite's
verification, the whole-run RMSE and the scenario's RMSE windows, and the setup time.
"""
import json
import sys

import numpy as np

from bench.store import Store


def _label(row) -> str:
    opts = json.loads(row.options) if isinstance(row.options, str) and row.options else {}
    extra = f" ({', '.join(f'{k}={v}' for k, v in opts.items())})" if opts else ""
    return f"{row.controller} {row.backend}{extra}"


def _xyz(row, suffix: str) -> str:
    return " / ".join(f"{getattr(row, f'rmse_{a}{suffix}'):.4f}" for a in "xyz")


def main() -> None:
    if len(sys.argv) < 2:
        sys.exit("usage: loop_table.py RUN_DIR [RUN_DIR ...]")
    print("| controller / backend | scenario | status | first step | median | p95 | max (ms) | median without "
          "verification | iterations median / max | unverified | RMSE x / y / z (m), whole run | 10-20 s | 20-30 s "
          "| setup |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for d in sys.argv[1:]:
        store = Store(d)
        for row in store.table().itertuples():
            tr = store.load_trace(row.run_id)
            if tr is None or row.status != "completed":
                print(f"| {_label(row)} | {row.scenario} | {row.status} ({row.message}) | | | | | | | | | | | |")
                continue
            ct = tr["controller_time"] * 1e3
            rest = ct[1:]
            judged = tr.get("solve_verify_time")
            net = "-" if judged is None else f"{np.median(rest - np.nan_to_num(judged[1:] * 1e3)):.1f}"
            it = tr["solve_iterations"]
            it = it[np.isfinite(it)]
            unverified = int(np.sum(~tr["solve_verified"].astype(bool) & (tr["n_solves"] > 0)))
            print(f"| {_label(row)} | {row.scenario} | completed {int(row.n_steps)} | {ct[0] / 1e3:.2f} s "
                  f"| {np.median(rest):.1f} | {np.percentile(rest, 95):.1f} | {rest.max():.0f} | {net} "
                  f"| {np.median(it):.0f} / {it.max():.0f} | {unverified} | {_xyz(row, '')} "
                  f"| {_xyz(row, '_converged')} | {_xyz(row, '_disturbed')} | {row.setup_time:.1f} s |")


if __name__ == "__main__":
    main()
