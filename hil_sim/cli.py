"""``fbpress sim``: the soft-PLC from the command line (registered through the ``fbpress.commands`` entry point).

``fbpress sim serve``
    Plant + PLC scan in real time, S7 on ``--host:--port`` (foreground; prints
    ``{"event": "listening", "port": N}`` as its first stdout line; SIGTERM /
    SIGINT stop it cleanly; control lines on stdin, see ``docs/soft-plc.md``).
``fbpress sim cycle``
    One open-loop cycle of the plant (``fbpress.hil_sim.cycle``).

Heavy imports (numpy, the plant, snap7) happen when a subcommand runs, so
``fbpress --help`` stays fast.
"""

from __future__ import annotations

import argparse
import sys


def _add_serve_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--port", type=int, default=102, help="TCP port (102 like a real PLC; 0 picks a free port)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    p.add_argument("--plant", metavar="FILE", help="plant TOML (default: built-in defaults)")
    p.add_argument(
        "--part", metavar="FILE", action="append", default=[], help="part-variant TOML merged on top (repeatable)"
    )
    p.add_argument(
        "--scenario",
        metavar="SPEC",
        action="append",
        default=[],
        help="fault scenario NAME[:key=value,...] (repeatable), e.g. 'freeze:at_s=5,duration_s=0.5'; "
        "names: part slug noise-burst spike nan stuck heartbeat-freeze link-drop freeze restart estop",
    )
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds (default: run until signalled)")
    p.add_argument("--seed", type=int, default=0, help="seed of sensor and scenario noise (default 0)")
    p.add_argument("--dt", type=float, default=1e-4, metavar="S", help="plant substep, s (default 1e-4)")
    p.add_argument("--watchdog", type=float, default=0.1, metavar="S", help="PC heartbeat watchdog, s (default 0.1)")
    p.add_argument("--db-plc-to-pc", type=int, metavar="N", help="DB number of plc_to_pc (default: layout)")
    p.add_argument("--db-pc-to-plc", type=int, metavar="N", help="DB number of pc_to_plc (default: layout)")
    p.add_argument("--no-auto", action="store_true", help="start with auto_mode and cycle_start off")
    p.add_argument(
        "--auto-cycle",
        action="store_true",
        help="continuous mode: pulse cycle_start after each return to BDC, so `fbpress run --strokes N` runs N strokes",
    )
    p.add_argument(
        "--pause",
        type=float,
        default=1.0,
        metavar="S",
        help="with --auto-cycle: time at BDC (runtime IDLE) before the next start, s (default 1; "
        "longer lets the accumulator source recharge between strokes)",
    )
    p.add_argument(
        "--s7-timing",
        metavar="PRESET|FILE",
        default="ideal",
        help="when READ/WRITE requests are answered: a preset (ideal, s7-1200, s7-1200-busy, s7-1500; "
        "config/s7-timing.toml), a timing file (e.g. from fbpress probe), or FILE:NAME (default ideal: at once)",
    )
    p.add_argument(
        "--control",
        choices=("stdio", "none"),
        default="stdio",
        help="read control lines (inject/clear/set/reset/status/stop) on stdin (default stdio)",
    )
    p.add_argument("--log-format", choices=("auto", "json", "console"), default="auto", help="log format on stderr")
    p.add_argument(
        "--log-level", choices=("debug", "info", "warning", "error"), default="info", help="log level (default info)"
    )


def _cmd_serve(args: argparse.Namespace) -> int:
    from fbpress.runtime.telemetry import logs

    logs.configure(args.log_format, args.log_level)

    from fbpress.hil_sim.autocycle import AutoCycle
    from fbpress.hil_sim.plc import PlcConfig
    from fbpress.hil_sim.realtime import RealtimeSim, serve_as_process
    from fbpress.hil_sim.scenarios import Part, ScenarioError, as_specs

    try:
        from fbpress.hil_sim.plant import PlantConfigError
    except ImportError as exc:
        print(f"fbpress sim serve: the plant model is not available in this build ({exc})", file=sys.stderr)
        return 2
    try:
        plc_kwargs: dict = {"watchdog_timeout_s": args.watchdog}
        if args.db_plc_to_pc is not None:
            plc_kwargs["db_plc_to_pc"] = args.db_plc_to_pc
        if args.db_pc_to_plc is not None:
            plc_kwargs["db_pc_to_plc"] = args.db_pc_to_plc
        if args.no_auto:
            plc_kwargs.update(auto_mode=False, cycle_start=False)
        specs = as_specs(args.scenario) + [Part(file=f) for f in args.part]
        sim = RealtimeSim(
            args.plant,
            host=args.host,
            port=args.port,
            scenario=specs,
            seed=args.seed,
            dt=args.dt,
            plc_config=PlcConfig(**plc_kwargs),
            s7_timing=args.s7_timing,
            auto_cycle=AutoCycle(args.pause) if args.auto_cycle else None,
        )
    except (ScenarioError, PlantConfigError, ValueError) as exc:
        print(f"fbpress sim serve: {exc}", file=sys.stderr)
        return 2

    try:
        final = serve_as_process(sim, duration_s=args.duration, control=args.control == "stdio")
    except OSError as exc:  # PortInUseError, or e.g. EACCES for a port below 1024
        print(f"fbpress sim serve: cannot serve on {args.host}:{args.port}: {exc}", file=sys.stderr)
        return 2
    return 1 if final.get("runner_error") else 0


def _cmd_cycle(args: argparse.Namespace) -> int:
    try:
        from fbpress.hil_sim import cycle
    except ImportError as exc:
        print(f"fbpress sim cycle: not available in this build (fbpress.hil_sim.cycle: {exc})", file=sys.stderr)
        return 2
    parser = argparse.ArgumentParser(prog="fbpress sim cycle", description="one open-loop cycle of the plant")
    cycle.add_arguments(parser)
    return int(cycle.main(parser.parse_args(args.cycle_args)) or 0)


def _no_subcommand(args: argparse.Namespace) -> int:
    print("fbpress sim: choose a subcommand: serve, cycle (see fbpress sim --help)", file=sys.stderr)
    return 2


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``fbpress sim`` and its subcommands to the ``fbpress`` parser."""
    p = sub.add_parser("sim", help="the soft-PLC: serve S7 or run one open-loop cycle")
    p.set_defaults(func=_no_subcommand)
    simsub = p.add_subparsers(dest="sim_command", metavar="SUBCOMMAND")
    serve = simsub.add_parser("serve", help="plant + S7-1200 emulation in real time, served over S7")
    _add_serve_arguments(serve)
    serve.set_defaults(func=_cmd_serve)
    cyc = simsub.add_parser(
        "cycle",
        help="one open-loop cycle of the plant model (options: fbpress sim cycle --help)",
        add_help=False,
        prefix_chars="\0",  # pass every option through to fbpress.hil_sim.cycle's own parser
    )
    cyc.add_argument("cycle_args", nargs=argparse.REMAINDER)
    cyc.set_defaults(func=_cmd_cycle)
