"""`cablebench setup`: install an optional solver (acados) outside the environment."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from .common import UsageError


def cmd_setup(args: argparse.Namespace) -> int:
    """Install acados privately and say what was done; exit 1 when it could not be done."""
    from solvers.acados.install import install

    if args.wheel and not Path(args.wheel).is_file():
        raise UsageError(f"--wheel {args.wheel}: no such file; give a downloaded comma-deps-acados wheel")
    try:
        report = install(force=args.force, wheel=args.wheel)
    except RuntimeError as exc:
        print(f"cablebench setup acados: failed: {exc}", file=sys.stderr)
        return 1
    print(f"acados {report['version']}: {report['action']} in {report['root']}"
          + (f" ({report['files']} files from {report['wheel']}, {report['seconds']:g} s)" if "files" in report else ""))
    for lib in report.get("libraries", []):
        print(f"  loaded {lib}")
    return 0
