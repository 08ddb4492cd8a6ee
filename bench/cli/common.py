"""What every `cablebench` subcommand shares: the runs directory, :class:`UsageError`, the
one-line argparse parser, the argparse types of numbers and KEY=VALUE options, and the checks
of results directories and output paths.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import tempfile
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

RUNS_DIR = Path("results") / "runs"


class UsageError(Exception):
    """A bad command-line input found after parsing: its message names the flag and value."""


class _Parser(argparse.ArgumentParser):
    """argparse's errors on one line (the usage is one ``--help`` away), exit code 2."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def _int_at_least(low: int):
    def integer(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer; accepted: an integer >= {low}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"{text} is out of range; accepted: an integer >= {low}")
        return value
    return integer


def _ints_at_least(low: int):
    """Comma-separated integers >= low ("10,20")."""
    one = _int_at_least(low)

    def integers(text: str) -> list[int]:
        parts = [p.strip() for p in text.split(",") if p.strip()]
        if not parts:
            raise argparse.ArgumentTypeError(f"{text!r} names no value; accepted: integers >= {low}, comma-separated")
        return [one(p) for p in parts]
    return integers


def _number(low: float, *, strict: bool):
    bound = f"{'>' if strict else '>='} {low:g}"

    def number(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number; accepted: a number {bound}") from None
        if not math.isfinite(value) or value < low or (strict and value == low):
            raise argparse.ArgumentTypeError(f"{text} is out of range; accepted: a finite number {bound}")
        return value
    return number


def _key_value(text: str) -> tuple[str, object]:
    """KEY=VALUE, VALUE as JSON (a bare word stays a string)."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise argparse.ArgumentTypeError(f"{text!r} is not KEY=VALUE; accepted: KEY=VALUE with a JSON value, "
                                         "e.g. wn=1.5 or soft=true")
    try:
        return key.strip(), json.loads(raw)
    except json.JSONDecodeError:
        return key.strip(), raw


def _check_store(name: str, path: Path, hint: str = "") -> None:
    """``path`` must be a results directory holding at least one run."""
    from bench.store import Store

    if not path.exists():
        raise UsageError(f"{name} {path}: no such directory{hint}")
    if not path.is_dir():
        raise UsageError(f"{name} {path}: is a file; accepted: a results directory written by `cablebench run`")
    if not Store(path).rows():
        raise UsageError(f"{name} {path}: holds no runs (no rows/*.json, no runs.csv); accepted: a results "
                         f"directory written by `cablebench run`{hint}")


def _check_writable(name: str, path: Path, *, file: bool = False) -> None:
    """``path`` must be a directory (``file``: a file) that exists or can be created: not
    an existing file (directory), under a directory this process can write (probed with a
    temporary directory that is removed at once, so nothing is left behind)."""
    kind = "file" if file else "directory"
    if path.exists() and (path.is_dir() if file else not path.is_dir()):
        raise UsageError(f"{name} {path}: is a {'directory' if file else 'file'}; accepted: a {kind} path")
    anc = Path(os.path.abspath(path if path.exists() and not file else path.parent))
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise UsageError(f"{name} {path}: {anc} is a file; accepted: a {kind} path under a directory")
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".cablebench-probe-", dir=anc))
    except OSError as exc:
        raise UsageError(f"{name} {path}: cannot write in {anc} ({exc.strerror}); accepted: a writable "
                         f"{kind} path") from None


def _version() -> str:
    try:
        return version("cablebench")
    except PackageNotFoundError:  # running from a source tree without install
        return "0+unknown"


def repo_results() -> Path:
    """results/ of the source tree this package runs from (editable install), else ./results."""
    here = Path(__file__).resolve().parents[2] / "results"  # bench/cli/common.py -> the tree
    return here if (here / "baselines").is_dir() else Path("results")
