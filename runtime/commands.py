"""The runtime's own subcommands: layout (and, as they land, run, check-config, safe-outputs)."""

from __future__ import annotations

import argparse
import json

from runtime import layout


def _cmd_layout(args: argparse.Namespace) -> int:
    doc = layout.layout_json()
    if args.json:
        print(json.dumps(doc, indent=2))
        return 0
    for name, block in doc.items():
        print(f"{name}: DB{block['db']}, {block['size']} bytes (optimized block access OFF)")
        for fname, f in block["fields"].items():
            addr = f"{f['offset']}.{f['bit']}" if f["bit"] is not None else f"{f['offset']}"
            unit = f" [{f['unit']}]" if f["unit"] else ""
            print(f"  {addr:>6}  {f['type']:<5} {fname}{unit}  {f['doc']}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the runtime's subcommands to the ``fbpress`` parser."""
    p = sub.add_parser("layout", help="print the PLC data-block layout (the PC/PLC contract)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=_cmd_layout)
