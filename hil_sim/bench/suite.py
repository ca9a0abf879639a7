"""The HIL bench: the paper's Table 9 and Figures 17/20 reproduced on the soft-PLC, ours beside the paper's.

:func:`run_bench` runs each selected controller for N strokes through the runtime's own control
loop (:mod:`fbpress.hil_sim.bench.runner`), measures every stage on the true and the estimated speed
(:mod:`fbpress.hil_sim.bench.metrics`) and writes ``table9.md``, ``bench.json``, one CSV trace per
attempted stroke and the PNG figures (:mod:`fbpress.hil_sim.bench.report`,
:mod:`fbpress.hil_sim.bench.plots`).  Everything is validated before anything runs, and files are
written only once every run has finished.  Outputs and JSON shape: docs/bench.md.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from fbpress.hil_sim.bench.cli import DEFAULT_S7_TIMING
from fbpress.hil_sim.bench.runner import (
    CONTROLLERS,
    LEARNING_CONTROLLERS,
    PAPER_CONTROLLERS,
    Attempt,
    ControllerRun,
    ControllerUnavailableError,
    controller_config,
    run_lockstep,
    run_realtime,
    strokes_for,
)
from fbpress.runtime.plc.link_timing import LinkRateError

__all__ = ["CONTROLLERS", "BenchError", "BenchOptions", "run_bench"]

Mode = Literal["lockstep", "realtime"]

MAX_STROKES = 100


class BenchError(ValueError):
    """Options, config or plant that the bench cannot use (the message names the option, file or key)."""


@dataclass(frozen=True)
class BenchOptions:
    """What ``fbpress bench`` runs.

    Attributes
    ----------
    controllers : sequence of str
        Any of :data:`~fbpress.hil_sim.bench.runner.CONTROLLERS` (report order is kept).
    strokes : int
        Strokes attempted per controller (1..100).
    mode : {"lockstep", "realtime"}
        Simulated clock in this process, or the soft-PLC in its own process over S7.
    plant : Path, optional
        Plant TOML; None = built-in defaults (identical to ``config/plant.toml``).
    parts : sequence of Path
        Part files (``config/parts/*.toml``) merged over the plant, in order;
        the merged plant is written to ``plant-merged.toml`` in ``out`` and run.
    config : Path, optional
        Runtime TOML; None = the one that fits ``s7_timing`` (:func:`default_config`).
    out : Path
        Output directory (created).
    seed : int
        Sensor-noise seed of the plant.
    progress : bool
        Show a tqdm progress bar on stderr.
    plots : bool
        Write the PNGs.
    s7_timing : str
        How the soft-PLC answers S7 requests: a preset (``ideal``, ``s7-1200``, ``s7-1500``) or a
        timing file (``FILE``, ``FILE:NAME``); default :data:`fbpress.hil_sim.bench.cli.DEFAULT_S7_TIMING`.
    """

    controllers: Sequence[str] = CONTROLLERS
    strokes: int = 3
    mode: Mode = "lockstep"
    plant: Path | None = None
    parts: Sequence[Path] = ()
    config: Path | None = None
    out: Path = Path("bench-out")
    seed: int = 0
    progress: bool = True
    plots: bool = True
    s7_timing: str = DEFAULT_S7_TIMING


def default_config(s7_timing: str) -> Path | None:
    """The runtime config the bench runs when none is given, for the link it runs on.

    On the ideal link the built-in defaults (500 Hz; None); on any other — a preset or a
    probed PLC — the runtime preset ``s7-1200`` (``rate_hz = "auto"``: the rate the measured link
    carries, and what hides its delay). The defaults' 2 ms period fits no S7 link (the runtime
    refuses it, naming ``loop.rate_hz``).
    """
    from fbpress.runtime.config import preset_path

    return None if s7_timing == "ideal" else preset_path("s7-1200")


def _config_path(opts: BenchOptions) -> Path | None:
    return opts.config if opts.config is not None else default_config(opts.s7_timing)


def _config_label(opts: BenchOptions) -> str:
    """What the report names as the config: the file given, or the default and why it was chosen."""
    if opts.config is not None:
        return str(opts.config)
    path = default_config(opts.s7_timing)
    if path is None:
        return "built-in defaults (= config/press.toml)"
    return f"runtime preset {path.stem} (runtime/presets/{path.name}; the default on --s7-timing {opts.s7_timing})"


def _merged_plant(opts: BenchOptions) -> Path:
    """The plant with the part files merged, written as one TOML (what ran, kept with the results)."""
    import tomlkit

    from fbpress.hil_sim.plant import load_plant_config

    cfg = load_plant_config(opts.plant, overrides=list(opts.parts))

    def _drop_none(x: Any) -> Any:
        return {k: _drop_none(v) for k, v in x.items() if v is not None} if isinstance(x, dict) else x

    opts.out.mkdir(parents=True, exist_ok=True)
    path = opts.out / "plant-merged.toml"
    head = f"# fbpress bench: plant {opts.plant or '(built-in defaults)'} + parts {', '.join(map(str, opts.parts))}\n"
    path.write_text(head + tomlkit.dumps(_drop_none(cfg.model_dump(mode="json"))))
    return path


def _validate(opts: BenchOptions):
    from fbpress.runtime.config import ConfigError, load_config

    unknown = [c for c in opts.controllers if c not in CONTROLLERS]
    if unknown or not opts.controllers:
        raise BenchError(f"--controller: {', '.join(unknown) or '(none)'} not one of {', '.join(CONTROLLERS)}, all")
    if not 1 <= opts.strokes <= MAX_STROKES:
        raise BenchError(f"--strokes: must be 1..{MAX_STROKES}, got {opts.strokes}")
    if opts.mode not in ("lockstep", "realtime"):
        raise BenchError(f"mode: must be lockstep or realtime, got {opts.mode!r}")
    try:
        config = load_config(_config_path(opts))
    except ConfigError as exc:
        raise BenchError(f"--config: {exc}") from None
    try:
        from fbpress.hil_sim.plant import load_plant_config

        load_plant_config(opts.plant)
    except ValueError as exc:  # PlantConfigError names file and key
        raise BenchError(f"--plant: {exc}") from None
    if opts.parts:
        try:
            load_plant_config(opts.plant, overrides=list(opts.parts))
        except (ValueError, OSError) as exc:
            raise BenchError(f"--part: {exc}") from None
    if opts.out.exists() and not opts.out.is_dir():
        raise BenchError(f"--out: {opts.out} exists and is not a directory")
    from fbpress.runtime.plc.timing import resolve_timing

    try:
        resolve_timing(opts.s7_timing)
    except ValueError as exc:  # a bad timing file names its file and key (TomlError is a ValueError)
        raise BenchError(f"--s7-timing: {exc}") from None
    return config


def run_bench(opts: BenchOptions, *, log=None) -> dict[str, Any]:
    """Run the bench and write its outputs; returns the JSON document.

    Parameters
    ----------
    opts : BenchOptions
        What to run and where to write.
    log : callable, optional
        ``log(str)`` for progress notes that are not the progress bar (default: silent).

    Returns
    -------
    dict
        The document written to ``bench.json`` (see ``docs/bench.md``).

    Raises
    ------
    BenchError
        Bad options, config or plant file (before anything ran or was written).
    """
    from fbpress.hil_sim.bench import plots as bench_plots
    from fbpress.hil_sim.bench import report as bench_report

    config = _validate(opts)
    wanted = [c for c in CONTROLLERS if c in opts.controllers]
    unavailable: dict[str, str] = {}
    runnable = []
    for name in wanted:
        try:
            controller_config(config, name)
            runnable.append(name)
        except ControllerUnavailableError as exc:
            unavailable[name] = str(exc)

    bar = None
    if opts.progress:
        from tqdm import tqdm

        bar = tqdm(total=sum(strokes_for(n, opts.strokes) for n in runnable), unit="stroke", desc="bench", leave=False)

    plant = opts.plant
    if opts.parts:
        plant = _merged_plant(opts)
    runs: list[ControllerRun] = []
    wall0 = time.perf_counter()
    try:
        for name in runnable:
            if bar is not None:
                bar.set_description(f"{opts.mode} {name}")

            def on_attempt(a: Attempt, _name: str = name) -> None:
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix_str(f"stroke {a.number}: {a.outcome}")

            run = run_lockstep if opts.mode == "lockstep" else run_realtime
            n = strokes_for(name, opts.strokes)
            try:
                r = run(config, name, n, plant=plant, seed=opts.seed, on_attempt=on_attempt, s7_timing=opts.s7_timing)
            except LinkRateError as exc:
                # the runtime measured the link and refused the config's rate: nothing ran, nothing is written
                raise BenchError(f"--s7-timing {opts.s7_timing}: the runtime refuses to start: {exc}") from None
            if bar is not None:
                # strokes the bench gave up on still count as done for the bar
                bar.update(max(0, n - len(r.attempts)))
            runs.append(r)
    finally:
        if bar is not None:
            bar.close()
    wall = time.perf_counter() - wall0

    out = opts.out
    out.mkdir(parents=True, exist_ok=True)
    traces: dict[str, list[str | None]] = {}
    strokes_cols: dict[str, list[dict]] = {}
    for r in runs:
        traces[r.controller] = []
        strokes_cols[r.controller] = []
        for a in r.attempts:
            cols = bench_report.stroke_arrays(r, a.first, a.end)
            strokes_cols[r.controller].append(cols)
            if len(cols["t_s"]) == 0:
                traces[r.controller].append(None)
                continue
            p = bench_report.write_trace_csv(out / f"{r.controller}-stroke{a.number}.csv", cols)
            traces[r.controller].append(str(p))

    json_path = out / "bench.json"
    table_path = out / "table9.md"
    settings = {
        "mode": opts.mode,
        "strokes_requested": opts.strokes,
        "controllers_requested": wanted,
        "plant": (str(opts.plant) if opts.plant else "built-in defaults (= config/plant.toml)")
        + (f" + part {', '.join(map(str, opts.parts))} (merged: {plant})" if opts.parts else ""),
        "parts": [str(p) for p in opts.parts],
        "config": _config_label(opts),
        "seed": opts.seed,
        "s7_timing": opts.s7_timing,
        "wall_s": wall,
        "json": str(json_path),
    }
    doc = bench_report.build_document(
        runs, unavailable, settings=settings, traces=traces, plots=[], table_path=str(table_path)
    )
    if opts.plots and runs:
        # the plots read the figures (the learning rows' per-stroke rms), the document then lists them
        doc["plots"] = _plots(runs, strokes_cols, out, opts.mode, bench_plots, bench_report, doc)
    import json

    bench_report.write_text(json_path, json.dumps(doc, indent=1, allow_nan=False) + "\n")
    bench_report.write_text(table_path, bench_report.markdown(doc))
    return doc


def _pick(run: ControllerRun, strokes: list[dict], last: bool = False) -> tuple[int, dict] | None:
    # The first completed stroke (the figure shows a stroke, not a fault), else the first attempted;
    # ``last``: the last completed one (a learning row, after it learnt).
    order = range(len(run.attempts) - 1, -1, -1) if last else range(len(run.attempts))
    for i in order:
        if run.attempts[i].outcome == "completed" and len(strokes[i]["t_s"]):
            return i, strokes[i]
    return (0, strokes[0]) if strokes and len(strokes[0]["t_s"]) else None


def _plots(runs, strokes_cols, out: Path, mode: str, bench_plots, bench_report, doc=None) -> list[str]:
    from fbpress.hil_sim.bench.metrics import contact_time
    from fbpress.runtime.stroke.profile import SpeedProfile
    from fbpress.runtime.stroke.stages import Stage

    chosen: dict[str, dict] = {}
    numbers: dict[str, int] = {}
    contact: dict[str, float | None] = {}
    for r in runs:
        p = _pick(r, strokes_cols[r.controller], last=r.controller in LEARNING_CONTROLLERS)
        if p is None:
            continue
        i, cols = p
        chosen[r.controller] = cols
        numbers[r.controller] = r.attempts[i].number
        contact[r.controller] = contact_time(cols["t_s"], cols["stage"], cols["true_position_m"], r.contact_position_m)
    paths: list[str] = []
    paper = {k: v for k, v in chosen.items() if k in PAPER_CONTROLLERS}
    if paper:
        which = ", ".join(f"{k} stroke {numbers[k]}" for k in paper)
        paths.append(str(bench_plots.plot_fig17(paper, out / "fig17-speed-displacement.png", f"{mode}; {which}")))
    bl = {k: v for k, v in chosen.items() if k in ("pid", "fuzzy")}
    if bl:
        target = SpeedProfile(runs[0].config.profile).plateau(Stage.BL)
        which = ", ".join(f"{k} stroke {numbers[k]}" for k in bl)
        paths.append(str(bench_plots.plot_fig20(bl, contact, out / "fig20-bl-load.png", target, f"{mode}; {which}")))
    rows = ((doc or {}).get("beyond_paper") or {}).get("rows") or {}
    if "fuzzy" in chosen and "best" in chosen and "best" in rows:
        target = SpeedProfile(runs[0].config.profile).plateau(Stage.BL)
        fz = doc["controllers"]["fuzzy"]["per_stroke"]
        fz_rms = [s["stroke_rms_mm_s"] for s in fz if s["outcome"] == "completed" and s["stroke_rms_mm_s"] is not None]
        ref = float(np.median(fz_rms)) if fz_rms else None
        which = f"fuzzy stroke {numbers['fuzzy']}, best stroke {numbers['best']}"
        paths.append(
            str(
                bench_plots.plot_beyond(
                    chosen["fuzzy"], chosen["best"], contact, rows["best"]["per_stroke"], ref,
                    out / "beyond-best-vs-fuzzy.png", target, f"{mode}; {which}",
                )
            )
        )
    return paths
