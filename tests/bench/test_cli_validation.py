"""Every bad command-line input is refused before any run starts (issue 11, item 3).

Each case runs ``bench.cli.main(argv)`` in-process from an empty working directory and
asserts: exit code 2, one line on stderr naming the flag (or positional argument) and the
bad value, no traceback, nothing on stdout, and no file or directory created or changed
anywhere under the working directory. No case reaches a run: validation comes first.

The same cases, run as ``python -m bench.cli`` against another source tree, give the
before/after table of the issue's closing note (``compare_cli_cases`` below).
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import pytest

RUN_LQR = ["run", "--scenario", "t4.2-three-doors", "--controller", "lqr", "--steps", "5", "--quiet"]
RUN_PD = ["run", "--scenario", "t4.2-three-doors", "--controller", "pd", "--steps", "5", "--quiet"]
RUN_LMPC = ["run", "--scenario", "t4.3-eight", "--controller", "lmpc", "--backend", "osqp", "--steps", "3",
            "--quiet"]
RUN_GAME = ["run", "--scenario", "t6.1-star", "--controller", "game", "--steps", "3", "--quiet"]
RUN_ILQR = ["run", "--scenario", "t4.3-eight", "--controller", "ilqr", "--duration", "0.2", "--quiet"]
UNWRITABLE = "/proc/cablebench-no-such-dir/out"  # mkdir fails here even for root


@dataclass(frozen=True)
class Case:
    """argv with placeholders {file} (a regular file), {empty} (an empty directory), {store}
    (a results directory holding one run), {missing} (a path that does not exist), {tmp};
    ``flag`` and ``value`` must both appear in the one-line error."""

    id: str
    argv: tuple[str, ...]
    flag: str
    value: str

    def args(self, paths: dict[str, str]) -> list[str]:
        return [a.format(**paths) for a in self.argv]


def _c(id: str, argv: list[str], flag: str, value: str) -> Case:
    return Case(id, tuple(argv), flag, value)


def _with(base: list[str], flag: str, value: str) -> list[str]:
    """``base`` with ``flag`` set to ``value`` (replacing the flag's value if base has it)."""
    out = list(base)
    if flag in out:
        out[out.index(flag) + 1] = value
        return out
    return out + [flag, value]


CASES: list[Case] = [
    # ---- run: numbers -----------------------------------------------------------------
    _c("run --duration -1", _with(RUN_LQR, "--duration", "-1"), "--duration", "-1"),
    _c("run --duration 0", _with(RUN_LQR, "--duration", "0"), "--duration", "0"),
    _c("run --duration nan", _with(RUN_LQR, "--duration", "nan"), "--duration", "nan"),
    _c("run --duration abc", _with(RUN_LQR, "--duration", "abc"), "--duration", "abc"),
    _c("run --duration 0.001 (under one step)", _with(RUN_LQR, "--duration", "0.001"), "--duration", "0.001"),
    _c("run --steps -3", _with(RUN_LQR, "--steps", "-3"), "--steps", "-3"),
    _c("run --steps 0", _with(RUN_LQR, "--steps", "0"), "--steps", "0"),
    _c("run --steps 2.5", _with(RUN_LQR, "--steps", "2.5"), "--steps", "2.5"),
    _c("run --seed -1", _with(RUN_LQR, "--seed", "-1"), "--seed", "-1"),
    _c("run --seed 0,-2", _with(RUN_LQR, "--seed", "0,-2"), "--seed", "-2"),
    _c("run --seed abc", _with(RUN_LQR, "--seed", "abc"), "--seed", "abc"),
    _c("run --repeats 0", _with(RUN_LQR, "--repeats", "0"), "--repeats", "0"),
    _c("run --substeps 0", _with(RUN_LQR, "--substeps", "0"), "--substeps", "0"),
    _c("run --workers 0", RUN_LQR + ["--executor", "processes", "--workers", "0"], "--workers", "0"),
    _c("run --time-limit -1", _with(RUN_LQR, "--time-limit", "-1"), "--time-limit", "-1"),
    _c("run --time-limit inf", _with(RUN_LQR, "--time-limit", "inf"), "--time-limit", "inf"),
    _c("run --skip-after-timeouts -1", _with(RUN_LQR, "--skip-after-timeouts", "-1"), "--skip-after-timeouts", "-1"),
    # ---- run: horizon -------------------------------------------------------------------
    _c("run --horizon 0", _with(RUN_LMPC, "--horizon", "0"), "--horizon", "0"),
    _c("run --horizon -5", _with(RUN_LMPC, "--horizon", "-5"), "--horizon", "-5"),
    _c("run --horizon abc", _with(RUN_LMPC, "--horizon", "abc"), "--horizon", "abc"),
    _c("run --horizon 2.5", _with(RUN_LMPC, "--horizon", "2.5"), "--horizon", "2.5"),
    _c("run --horizon for pd (none)", _with(RUN_PD, "--horizon", "10"), "--horizon", "10"),
    _c("run --horizon for ilqr (offline plan)", _with(RUN_ILQR, "--horizon", "10"), "--horizon", "10"),
    # ---- run: names -----------------------------------------------------------------------
    _c("run --scenario nope", _with(RUN_LQR, "--scenario", "nope"), "--scenario", "nope"),
    _c("run --controller nope", _with(RUN_LQR, "--controller", "nope"), "--controller", "nope"),
    _c("run game on a one-quad scenario", _with(RUN_GAME, "--scenario", "t4.2-three-doors"), "--controller", "game"),
    _c("run --backend nope", _with(RUN_LMPC, "--backend", "nope"), "--backend", "nope"),
    _c("run --backend for pd (none)", _with(RUN_PD, "--backend", "osqp"), "--backend", "osqp"),
    _c("run --backend of another controller", _with(RUN_LMPC, "--backend", "casadi/ipopt"), "--backend",
       "casadi/ipopt"),
    _c("run --settings nope", _with(RUN_LMPC, "--settings", "nope"), "--settings", "nope"),
    _c("run --settings for pd (none)", _with(RUN_PD, "--settings", "high"), "--settings", "high"),
    _c("run --suite nope", ["run", "--suite", "nope"], "--suite", "nope"),
    _c("run --executor nope", RUN_LQR + ["--executor", "nope"], "--executor", "nope"),
    # ---- run: options -----------------------------------------------------------------------
    _c("run --option unknown (lmpc)", RUN_LMPC + ["--option", "nope=1"], "--option", "nope"),
    _c("run --option malformed (lmpc)", RUN_LMPC + ["--option", "nope"], "--option", "nope"),
    _c("run --option N=0 (lmpc)", RUN_LMPC + ["--option", "N=0"], "--option", "N=0"),
    _c("run --option N disagrees with --horizon", RUN_LMPC + ["--horizon", "5", "--option", "N=7"], "--option",
       "N=7"),
    _c("run --option horizon= (a flag)", RUN_LMPC + ["--option", "horizon=5"], "--option", "horizon"),
    _c("run --option unknown (pd)", RUN_PD + ["--option", "nope=1"], "--option", "nope"),
    _c("run --option malformed (pd)", RUN_PD + ["--option", "wn"], "--option", "wn"),
    _c("run --option out of range (pd)", RUN_PD + ["--option", "wn=-1"], "--option", "wn=-1"),
    _c("run --option wrong type (pd)", RUN_PD + ["--option", "wn=fast"], "--option", "fast"),
    _c("run --option unknown (lqr: has none)", RUN_LQR + ["--option", "gain=2"], "--option", "gain"),
    _c("run --option unknown (game)", RUN_GAME + ["--option", "nope=1"], "--option", "nope"),
    _c("run --option bad choice (game)", RUN_GAME + ["--option", "follower=nobody"], "--option", "nobody"),
    _c("run --option bad choice (ilqr)", RUN_ILQR + ["--option", "terminal=dare"], "--option", "dare"),
    # ---- run: output directory ---------------------------------------------------------------
    _c("run --out a file", RUN_LQR + ["--out", "{file}"], "--out", "{file}"),
    _c("run --out under a file", RUN_LQR + ["--out", "{file}/sub"], "--out", "{file}/sub"),
    _c("run --out unwritable", RUN_LQR + ["--out", UNWRITABLE], "--out", UNWRITABLE),
    # ---- report ---------------------------------------------------------------------------------
    _c("report on an empty directory", ["report", "{empty}"], "DIR", "{empty}"),
    _c("report on a missing directory", ["report", "{missing}"], "DIR", "{missing}"),
    _c("report --out a file", ["report", "{store}", "--out", "{file}"], "--out", "{file}"),
    _c("report --max-figures -1", ["report", "{store}", "--max-figures", "-1"], "--max-figures", "-1"),
    # ---- check ----------------------------------------------------------------------------------
    _c("check with a missing baseline file", ["check", "{store}", "--baseline", "{missing}.csv"], "--baseline",
       "{missing}.csv"),
    _c("check on a missing run directory", ["check", "{missing}"], "DIR", "{missing}"),
    _c("check on an empty directory", ["check", "{empty}"], "DIR", "{empty}"),
    # ---- export ---------------------------------------------------------------------------------
    _c("export a missing run directory", ["export", "{missing}", "{tmp}/exp"], "RUN_DIR", "{missing}"),
    _c("export an empty directory", ["export", "{empty}", "{tmp}/exp"], "RUN_DIR", "{empty}"),
    _c("export OUT a file", ["export", "{store}", "{file}"], "OUT", "{file}"),
    _c("export OUT unwritable", ["export", "{store}", UNWRITABLE], "OUT", UNWRITABLE),
    _c("export --steps 0", ["export", "{tmp}/exp", "--scenario", "t4.3-eight", "--steps", "0"], "--steps", "0"),
    _c("export --every 0", ["export", "{tmp}/exp", "--scenario", "t4.3-eight", "--every", "0"], "--every", "0"),
    _c("export --per-run 0", ["export", "{tmp}/exp", "--scenario", "t4.3-eight", "--per-run", "0"], "--per-run",
       "0"),
    _c("export --max-runs 0", ["export", "{store}", "{tmp}/exp", "--max-runs", "0"], "--max-runs", "0"),
    _c("export --scenario nope", ["export", "{tmp}/exp", "--scenario", "nope"], "--scenario", "nope"),
    _c("export --controller nope", ["export", "{tmp}/exp", "--scenario", "t4.3-eight", "--controller", "nope"],
       "--controller", "nope"),
    _c("export --backend nope", ["export", "{tmp}/exp", "--scenario", "t4.3-eight", "--controller", "lmpc",
                                 "--backend", "nope"], "--backend", "nope"),
    _c("export --settings nope", ["export", "{store}", "{tmp}/exp", "--settings", "nope"], "--settings", "nope"),
    _c("export --qpbenchmark missing", ["export", "{store}", "{tmp}/exp", "--qpbenchmark", "no-such-qpbenchmark"],
       "--qpbenchmark", "no-such-qpbenchmark"),
    _c("export RUN_DIR with --scenario", ["export", "{store}", "{tmp}/exp", "--scenario", "t4.3-eight"],
       "--scenario", "t4.3-eight"),
    # ---- list -----------------------------------------------------------------------------------
    _c("list nope", ["list", "nope"], "what", "nope"),
]


def make_paths(tmp: Path) -> dict[str, str]:
    """The placeholders' files: a regular file, an empty directory, a results directory
    holding one stored row (no run is made), and a path that does not exist."""
    from bench.store import Store

    (tmp / "afile").write_text("not a directory\n")
    (tmp / "empty").mkdir()
    store = Store(tmp / "store")
    store.add({"run_id": "000000000000", "scenario": "t4.2-three-doors", "controller": "lqr", "backend": "",
               "settings": "default", "horizon": None, "seed": 0, "repeat": 0, "status": "completed",
               "n_steps": 5, "n_steps_planned": 5, "n_failures": 0, "rmse_x": 0.01, "rmse_y": 0.01,
               "rmse_z": 0.01, "spec": '{"controller":"lqr","n_steps":5,"scenario":"t4.2-three-doors"}'})
    store.write_table()
    return {"file": str(tmp / "afile"), "empty": str(tmp / "empty"), "store": str(tmp / "store"),
            "missing": str(tmp / "missing"), "tmp": str(tmp)}


def snapshot(root: Path) -> dict[str, tuple]:
    """Every path under ``root`` with its size and modification time."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            st = p.stat()
            out[str(p.relative_to(root))] = (st.st_size if p.is_file() else -1, st.st_mtime_ns)
    return out


def _undeclared(controller: str) -> bool:
    from problems.controllers import CONTROLLERS

    return CONTROLLERS[controller].options_schema is None


def _params():
    """Cases that need a controller's declared schema are strict expected failures while
    the controller declares none (its options pass through unchecked until it does)."""
    for c in CASES:
        needs = "lmpc" if c.id == "run --option unknown (lmpc)" else None
        marks = [pytest.mark.xfail(_undeclared(needs), strict=True,
                                   reason=f"{needs} declares no options_schema yet")] if needs else []
        yield pytest.param(c, id=c.id, marks=marks)


def _no_run(*args, **kwargs):
    raise AssertionError("a run was started: the validation let a bad input through")


@pytest.mark.parametrize("case", list(_params()))
def test_bad_input_is_refused_before_anything_runs(case, tmp_path, monkeypatch, capsys):
    import bench.export
    import bench.report
    import bench.runner
    from bench.cli import main

    for module, name in ((bench.runner, "run_sweep"), (bench.report, "write_report"), (bench.export, "export")):
        monkeypatch.setattr(module, name, _no_run)
    paths = make_paths(tmp_path)
    monkeypatch.chdir(tmp_path)
    before = snapshot(tmp_path)
    try:
        code = main(case.args(paths))
    except SystemExit as exc:  # argparse's own errors
        code = exc.code
    out, err = capsys.readouterr()
    assert code == 2, (code, err)
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err and out == "", (out, err)
    assert case.flag in lines[0], lines[0]
    assert case.value.format(**paths) in lines[0], lines[0]
    assert snapshot(tmp_path) == before  # nothing written: no store, no report, no export


def test_a_good_input_still_runs(tmp_path, monkeypatch, capsys):
    """The validation refuses nothing valid: the same selection with the bad value fixed runs."""
    from bench.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(RUN_PD + ["--option", "wn=1.5", "--out", str(tmp_path / "r")]) == 0
    assert (tmp_path / "r" / "runs.csv").is_file()
    assert "completed: 1" in capsys.readouterr().out


def test_a_failed_check_is_exit_1_and_a_usage_error_exit_2(tmp_path, monkeypatch, capsys):
    """Exit 1 is kept for a regression: a baseline that disagrees with the run."""
    from bench.cli import main

    paths = make_paths(tmp_path)
    monkeypatch.chdir(tmp_path)
    base = tmp_path / "baseline.csv"
    assert main(["check", paths["store"], "--baseline", str(base), "--update"]) == 0
    text = base.read_text().replace("0.01", "0.02")
    base.write_text(text)
    assert main(["check", paths["store"], "--baseline", str(base)]) == 1
    assert main(["check", paths["store"], "--baseline", str(tmp_path / "nope.csv")]) == 2
    capsys.readouterr()


def compare_cli_cases(source_tree: str, workdir: str, timeout: float = 300.0) -> list[dict]:
    """Run every case as ``python -m bench.cli`` with ``source_tree`` first on PYTHONPATH, each
    in a fresh directory under ``workdir``: exit code, traceback, files written, first line
    of stderr. (The before/after table: once with the committed tree, once with this one.)"""
    import subprocess
    import sys
    import tempfile

    rows = []
    for case in CASES:
        tmp = Path(tempfile.mkdtemp(dir=workdir))
        paths = make_paths(tmp)
        before = snapshot(tmp)
        env = dict(os.environ, PYTHONPATH=source_tree)
        try:
            r = subprocess.run([sys.executable, "-m", "bench.cli", *case.args(paths)], cwd=tmp, env=env,
                               capture_output=True, text=True, timeout=timeout)
            code, text = r.returncode, r.stderr + r.stdout
        except subprocess.TimeoutExpired:
            code, text = "timeout", ""
        after = snapshot(tmp)
        written = sorted(k for k in after if after[k] != before.get(k))
        err = [line for line in text.splitlines() if line.strip()]
        last = next((line for line in reversed(err) if "Error" in line or "error" in line), err[-1] if err else "")
        rows.append({"case": case.id, "exit": code, "traceback": "Traceback" in text,
                     "written": len(written), "names_flag": case.flag in text, "message": last[:160]})
    return rows
