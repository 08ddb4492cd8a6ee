"""`cablebench list`: the systems, backends, scenarios, controllers (with their options) and
suites this installation has.
"""
from __future__ import annotations

import argparse


def cmd_list(args: argparse.Namespace) -> int:
    """Print the systems, backends, scenarios and controllers (with their options) this
    installation has."""
    from bench.catalog import catalog

    for section, rows in catalog().items():
        if args.what and section != args.what:
            continue
        print(f"{section}:")
        for row in rows:
            name, description = row[0], row[1]
            print(f"  {name:<28} {description}")
            for key, text in (row[2] if len(row) > 2 else []):
                print(f"      {key:<24} {text}")
    if args.what in (None, "suites"):
        from bench.suites import SUITES

        print("suites:")
        for name, description in SUITES.items():
            print(f"  {name:<28} {description}")
    return 0
