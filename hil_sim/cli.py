"""``fbpress sim``: registered through the ``fbpress.commands`` entry point (placeholder until it lands)."""

from __future__ import annotations

import argparse
import sys


def _not_yet(args: argparse.Namespace) -> int:
    print("fbpress sim: not available yet in this build", file=sys.stderr)
    return 2


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="the soft-PLC: serve S7 or run one open-loop cycle")
    p.set_defaults(func=_not_yet)
