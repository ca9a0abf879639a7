"""``fbpress sim`` and ``fbpress bench``: registered through the ``fbpress.commands`` entry points."""

from __future__ import annotations

import argparse
import sys


def _not_yet(args: argparse.Namespace) -> int:
    print(f"fbpress {args.command}: not available yet in this build", file=sys.stderr)
    return 2


def register_sim(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sim", help="the soft-PLC: serve S7 or run one open-loop cycle")
    p.set_defaults(func=_not_yet)


def register_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="HIL bench: Table 9 and Figures 17/20 on the soft-PLC")
    p.set_defaults(func=_not_yet)
