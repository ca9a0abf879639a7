"""``fbpress tune``: registered through the ``fbpress.commands`` entry point (placeholder until it lands)."""

from __future__ import annotations

import argparse
import sys


def _not_yet(args: argparse.Namespace) -> int:
    print("fbpress tune: not available yet in this build", file=sys.stderr)
    return 2


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("tune", help="GA tuning of the per-stage PID gains; writes a config file")
    p.set_defaults(func=_not_yet)
