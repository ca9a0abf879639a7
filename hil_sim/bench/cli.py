"""``fbpress bench``: the paper's Table 9 and Figures 17/20 on the soft-PLC (registered via ``fbpress.commands``).

Heavy imports (numpy, the plant, matplotlib) happen when the command runs, so
``fbpress --help`` stays fast.  Details: ``docs/bench.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

_CONTROLLER_CHOICES = ("open-loop", "pid", "fuzzy", "prebuild", "supply", "ilc", "best", "paper", "all")

DEFAULT_S7_TIMING = "s7-1200"
"""The bench's S7 answer timing when ``--s7-timing`` is not given (also ``BenchOptions.s7_timing``'s default):
the PLC the runtime is made for."""


def _bounded(kind: type, lo: float, hi: float, what: str):
    """An argparse type: ``kind`` (int or float) within ``lo..hi``, named ``what`` in its error."""

    def parse(text: str):
        try:
            v = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not {what}: {text!r}") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"must be {lo:g}..{hi:g}, got {v:g}")
        return v

    return parse


_strokes = _bounded(int, 1, 100, "a whole number")
_seconds = _bounded(float, 0.0, 10.0, "a number of seconds")


def _cmd_fault(args: argparse.Namespace) -> int:
    """``fbpress bench --fault NAME [--stage ST] [--after S]``: one case of the fault matrix."""
    from fbpress.hil_sim.faults.matrix import CASES, format_table, resolve_case, run_case

    if args.after is not None and args.stage is None:
        print("fbpress bench: --after needs --stage (when in that stage the fault fires)", file=sys.stderr)
        return 2
    try:
        name = resolve_case(args.fault, args.stage)
    except KeyError as exc:
        print(f"fbpress bench: {exc.args[0]}", file=sys.stderr)
        return 2
    case = CASES[name]
    mode = "realtime" if args.realtime else "lockstep"
    if mode not in case.modes:
        print(f"fbpress bench: fault case {name!r} runs only in {', '.join(case.modes)}", file=sys.stderr)
        return 2
    where = {} if args.stage is None else {"stage": args.stage}
    if args.after is not None:
        where["after_s"] = args.after
    if args.config and len(args.config) > 1:
        print("fbpress bench: --fault takes one --config", file=sys.stderr)
        return 2
    doc = run_case(name, mode=mode, seed=args.seed, config=args.config[0] if args.config else None, **where)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tag = name if args.stage is None or name.endswith(f"-{args.stage}") else f"{name}-{args.stage}"
    path = out / f"fault-{tag}-{mode}.json"
    path.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n")
    if args.json:
        print(json.dumps(doc, indent=1, allow_nan=False))
    print(format_table([doc]), file=sys.stderr if args.json else sys.stdout)
    return 0 if doc.get("passed") else 1


def _cmd_bench(args: argparse.Namespace) -> int:
    from fbpress.runtime.telemetry import logs

    # The runtime logs every stage transition at info; the bench's output is its table.
    logs.configure("console", args.log_level, stream=sys.stderr)
    if args.fault:
        return _cmd_fault(args)

    from fbpress.hil_sim.bench.report import summary
    from fbpress.hil_sim.bench.runner import CONTROLLERS, PAPER_CONTROLLERS
    from fbpress.hil_sim.bench.suite import BenchError, BenchOptions, run_bench

    groups = {"all": CONTROLLERS, "paper": PAPER_CONTROLLERS}
    configs = args.config or [None]
    if len(configs) > 1:
        return _cmd_compare(args, configs, groups.get(args.controller, (args.controller,)))
    opts = BenchOptions(
        controllers=groups.get(args.controller, (args.controller,)),
        strokes=args.strokes,
        mode="realtime" if args.realtime else "lockstep",
        plant=Path(args.plant) if args.plant else None,
        parts=tuple(Path(p) for p in args.part),
        config=Path(configs[0]) if configs[0] else None,
        out=Path(args.out),
        seed=args.seed,
        progress=not args.no_progress and sys.stderr.isatty(),
        plots=not args.no_plots,
        s7_timing=args.s7_timing,
    )
    try:
        doc = run_bench(opts)
    except BenchError as exc:
        print(f"fbpress bench: {exc}", file=sys.stderr)
        return 2
    except RuntimeError as exc:  # the real-time soft-PLC did not start
        print(f"fbpress bench: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(doc, indent=1, allow_nan=False))
        print(summary(doc), file=sys.stderr)
    else:
        print(summary(doc))
    return 0


def _label(path: str, taken: set[str]) -> str:
    """A short unique name for a config file in the side-by-side table and its output subdirectory."""
    base = Path(path).stem or "config"
    name, k = base, 2
    while name in taken:
        name, k = f"{base}-{k}", k + 1
    taken.add(name)
    return name


def _cmd_compare(args: argparse.Namespace, configs: list[str], controllers: tuple[str, ...]) -> int:
    """``fbpress bench --config A --config B ...``: the same bench (plant, seed, strokes) per config, side by side.

    Each config's full bench goes to ``OUT/<config name>/``; printed is one table of every
    controller's rms per stage and config, and (``--json``) ``{"configs": {name: document}}``.
    """
    from fbpress.hil_sim.bench.suite import BenchError, BenchOptions, run_bench

    taken: set[str] = set()
    labels = [_label(c, taken) for c in configs]
    docs: dict[str, dict] = {}
    for label, cfg in zip(labels, configs, strict=True):
        opts = BenchOptions(
            controllers=controllers, strokes=args.strokes, mode="realtime" if args.realtime else "lockstep",
            plant=Path(args.plant) if args.plant else None, parts=tuple(Path(p) for p in args.part),
            config=Path(cfg), out=Path(args.out) / label, seed=args.seed,
            progress=not args.no_progress and sys.stderr.isatty(), plots=not args.no_plots, s7_timing=args.s7_timing,
        )
        try:
            docs[label] = run_bench(opts)
        except BenchError as exc:
            print(f"fbpress bench: {exc}", file=sys.stderr)
            return 2
        except RuntimeError as exc:
            print(f"fbpress bench: {exc}", file=sys.stderr)
            return 1
    keys = ("FA", "DT", "BL_noload", "BL_load", "BL_break", "FR")
    width = max(len(f"{c} [{lb}]") for c in controllers for lb in labels) + 2
    lines = [f"fbpress bench: {len(configs)} configs side by side, plant "
             f"{docs[labels[0]]['bench']['plant']}, seed {args.seed}, {args.strokes} stroke(s) each", "",
             "rms speed error on the plant's true speed, mm/s",
             f"{'':<{width}}" + "".join(f"{k:>10}" for k in keys) + f"{'strokes':>9}{'faults':>7}"]
    for name in controllers:
        for label in labels:
            c = docs[label]["controllers"].get(name)
            row = f"{name + ' [' + label + ']':<{width}}"
            if c is None or not c["available"]:
                lines.append(row + "not available" + (f": {c['reason']}" if c else ""))
                continue
            for k in keys:
                s = c["stages"].get(k)
                row += f"{s['rms_error_mm_s']:>10.2f}" if s and s["strokes_measured"] else f"{'—':>10}"
            lines.append(row + f"{c['strokes']:>5}/{c['attempted']:<3}{c['faults']:>7}")
    lines += ["", *(f"[{lb}] = {cfg}: full bench in {Path(args.out) / lb}" for lb, cfg in zip(labels, configs,
                                                                                             strict=True))]
    text = "\n".join(lines)
    if args.json:
        print(json.dumps({"configs": docs}, indent=1, allow_nan=False))
        print(text, file=sys.stderr)
    else:
        print(text)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``fbpress bench`` to the ``fbpress`` parser."""
    p = sub.add_parser(
        "bench",
        help="HIL bench: Table 9 and Figures 17/20 on the soft-PLC",
        description="Run the runtime through N strokes per controller on the soft-PLC and write Table 9 "
        "(ours beside the paper's), a JSON of every figure, per-stroke CSV traces and Fig. 17/20-style plots.",
    )
    p.add_argument(
        "--controller",
        choices=_CONTROLLER_CHOICES,
        default="all",
        help="controller(s) to run: one, 'paper' (open-loop, pid, fuzzy) or 'all' (default; adds prebuild, supply, "
        "ilc and best, the rows beyond the paper — the learning rows run at least 10 strokes)",
    )
    p.add_argument("--strokes", type=_strokes, default=3, metavar="N", help="strokes per controller (default 3)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", action="store_true", help="simulated clock, in this process (default)")
    mode.add_argument(
        "--realtime",
        action="store_true",
        help="soft-PLC in its own process, runtime over S7 on the wall clock, as in production",
    )
    p.add_argument("--plant", metavar="FILE", help="plant TOML (default: built-in, = config/plant.toml)")
    p.add_argument(
        "--part",
        metavar="FILE",
        action="append",
        default=[],
        help="part file merged over the plant (config/parts/*.toml; repeatable)",
    )
    p.add_argument("--config", metavar="FILE", action="append",
                   help="runtime TOML (default: the runtime preset s7-1200, runtime/presets/s7-1200.toml, on any "
                   "--s7-timing but ideal; the built-in defaults, = config/press.toml, on ideal); repeat it to run "
                   "the same bench once per config and print them side by side (OUT/<config name>/ each)")
    p.add_argument("--out", metavar="DIR", default="bench-out", help="output directory (default ./bench-out)")
    p.add_argument("--json", action="store_true", help="print the JSON document on stdout (summary on stderr)")
    p.add_argument("--seed", type=int, default=0, help="plant sensor-noise seed (default 0)")
    p.add_argument(
        "--s7-timing",
        metavar="PRESET|FILE",
        default=DEFAULT_S7_TIMING,
        help="how the soft-PLC answers S7 reads and writes: a preset (ideal, s7-1200, s7-1200-busy, s7-1500; "
        f"config/s7-timing.toml), a timing file from fbpress probe, or FILE:NAME (default {DEFAULT_S7_TIMING})",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the PNGs")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--log-level", default="warning", help="runtime log level on stderr (default warning)")
    p.add_argument(
        "--fault",
        metavar="NAME",
        help="run one case of the fault matrix instead (plc-kill, sensor-nan, estop-BL, ...; docs/reliability.md) "
        "and report fault, detected_after_ms, safe_after_ms, fault_code, resumed_without_reset, records_lost and "
        "the plant_response (lockstep); short names estop, spike, plc-freeze, heartbeat-freeze, sigkill, link-drop",
    )
    p.add_argument(
        "--stage", choices=("FA", "DT", "BL", "FR"), help="--fault: fire it in this stage instead of its own"
    )
    p.add_argument("--after", type=_seconds, metavar="S", help="--fault --stage: this long into the stage, s")
    p.set_defaults(func=_cmd_bench)
