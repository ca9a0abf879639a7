"""``fbpress bench``: registered through the ``fbpress.commands`` entry point (placeholder until it lands)."""

from __future__ import annotations

import argparse
import sys


def _not_yet(args: argparse.Namespace) -> int:
    print("fbpress bench: not available yet in this build", file=sys.stderr)
    return 2


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="HIL bench: Table 9 and Figures 17/20 on the soft-PLC")
    p.set_defaults(func=_not_yet)
