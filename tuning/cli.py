"""Offline tools' subcommands, registered through the ``fbpress.commands`` entry points."""

from __future__ import annotations

import argparse
import sys


def _not_yet(args: argparse.Namespace) -> int:
    print(f"fbpress {args.command}: not available yet in this build", file=sys.stderr)
    return 2


def _stub(name: str, help_: str):
    def register(sub: argparse._SubParsersAction) -> None:
        p = sub.add_parser(name, help=help_)
        p.set_defaults(func=_not_yet)

    return register


register_excite = _stub("excite", "run the identification experiment (YB1 sine/PRBS in BL)")
register_identify = _stub("identify", "fit ARX models, choose the order by AIC/FPE")
register_tune = _stub("tune", "GA tuning of the per-stage PID gains; writes a config file")
register_fuzzy = _stub("fuzzy", "evaluate or plot the fuzzy-adaptive PID rule base")
