"""The `cablebench` command line: list what the suite has, run scenarios, report, check."""
from __future__ import annotations

import argparse
import sys
from importlib.metadata import PackageNotFoundError, version


def _version() -> str:
    try:
        return version("cablebench")
    except PackageNotFoundError:  # running from a source tree without install
        return "0+unknown"


def cmd_list(args: argparse.Namespace) -> int:
    """Print the systems, backends, scenarios and controllers this installation has."""
    from bench.catalog import catalog

    for section, rows in catalog().items():
        if args.what and section != args.what:
            continue
        print(f"{section}:")
        for name, description in rows:
            print(f"  {name:<28} {description}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cablebench", description=__doc__)
    parser.add_argument("--version", action="version", version=f"cablebench {_version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("list", help="list systems, backends, scenarios and controllers")
    p.add_argument("what", nargs="?", choices=["systems", "backends", "scenarios", "controllers"],
                   help="only this section")
    p.set_defaults(func=cmd_list)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
