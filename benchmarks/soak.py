"""Soak: the runtime loop for thousands of strokes (lockstep) or tens of minutes (real time) on the soft-PLC.

What it reports:

* strokes completed, cycles, late cycles (started more than one period after
  their deadline), faults (each with time, code and cause);
* resident memory of this process (``VmRSS``) after warm-up (``_WARMUP_STROKES``
  strokes and the telemetry ring written through twice, so every page of it is
  resident), at every progress line and at the end of the run (before the
  loop's shutdown), and the growth in percent (the real-time mode adds the
  soft-PLC process's);
* records: rows of completed strokes handed to the trace writer (expected)
  against rows written to disk and rows lost, strokes written against strokes
  completed, and a check of the newest trace files on disk.

A fault is logged, counted, and cleared the way an operator would (reset,
then a new ``cycle_start`` edge), so one fault does not end the soak.  Modes:

``lockstep``
    Simulated clock, in this process, as fast as the plant computes
    (default 10,000 strokes).
``realtime``
    ``fbpress sim serve`` in its own process, the loop here over S7 on the
    wall clock, as in production (default 1,800 s); ``--loop-cpu`` pins this
    process to one CPU as the systemd unit pins the service, and the soft-PLC
    to the others (``--plc-cpus``; off by default, see "Placement" in
    docs/reliability.md).  A host-stall probe per
    CPU (:mod:`stall_probe`, ``SCHED_FIFO`` above the loop) records every
    gap of the machine; each fault is then classified as explained by a
    measured stall or unexpected (the rule: :func:`stall_probe.fault_window`;
    the soft-PLC's own stalls, from each of its processes, count too:
    :func:`stall_probe.classify_faults`), and the soft-PLC's lag is sampled
    every ``--plc-lag-every-s`` seconds.

Usage::

    .venv/bin/python benchmarks/soak.py lockstep [--strokes 10000] [--seed 0] [--json]
    .venv/bin/python benchmarks/soak.py realtime [--duration 1800] [--fifo 50] [--json]
    .venv/bin/python benchmarks/soak.py classify RESULT.json   # a saved realtime run, classified again
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import faulthandler
import json
import os
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from stall_probe import FaultRule, Stall, StallProbe, classify_faults, late_run_s

from fbpress.runtime.config import PressConfig, load_config
from fbpress.runtime.faults import FaultCode
from fbpress.runtime.loop import ControlLoop
from fbpress.runtime.stroke.stages import Stage
from fbpress.runtime.telemetry import logs
from fbpress.runtime.telemetry.traces import RECORD_DTYPE

_WARMUP_STROKES = 20


def rss_kib(pid: int | str = "self") -> int:
    """Resident set size of a process from ``/proc/PID/status``, KiB (0 if unreadable)."""
    try:
        with open(f"/proc/{pid}/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


class RecordCounter:
    """Counts the rows of every completed stroke as the loop hands it to the writer (the expected records)."""

    def __init__(self, loop: ControlLoop) -> None:
        self.strokes = 0
        self.records = 0
        self._inner = loop.writer.stroke_done
        loop.writer.stroke_done = self._stroke_done  # instance attribute: the loop calls it through self.writer

    def _stroke_done(self, stroke: int, first: int, end: int) -> None:
        self.strokes += 1
        self.records += end - first
        self._inner(stroke, first, end)


def check_newest_traces(data_dir: Path, summaries, n: int = 5) -> dict:
    """The newest ``n`` trace files: header as the record layout, rows = the summary's record count."""
    names = list(RECORD_DTYPE.names)
    by_trace = {s.get("trace"): s for s in summaries if "trace" in s}
    files = sorted(data_dir.glob("stroke-*.csv"))
    checked, problems = 0, []
    for path in files[-n:]:
        lines = path.read_text(encoding="ascii").splitlines()
        if lines[0].split(",") != names:
            problems.append(f"{path.name}: header {lines[0]!r}")
        s = by_trace.get(str(path))
        if s is not None and s["records"] != len(lines) - 1:
            problems.append(f"{path.name}: {len(lines) - 1} rows, summary says {s['records']}")
        checked += 1
    return {"files_on_disk": len(files), "checked": checked, "problems": problems}


def _config(args, data_dir: Path) -> PressConfig:
    cfg = load_config(args.config) if args.config else PressConfig()
    d = cfg.model_dump()
    d["telemetry"]["data_dir"] = str(data_dir)
    return PressConfig.model_validate(d)


def _warm(loop: ControlLoop) -> bool:
    """Past warm-up: enough strokes, and the ring written through twice (all of it resident)."""
    return loop.stats.strokes >= _WARMUP_STROKES and loop.ring.cursor >= 2 * loop.ring.capacity


def _summary(loop: ControlLoop, counter: RecordCounter, data_dir: Path, rss: dict, wall_s: float, extra: dict) -> dict:
    st, w = loop.stats, loop.writer
    rss_growth = 100.0 * (rss["end_kib"] - rss["warm_kib"]) / rss["warm_kib"] if rss["warm_kib"] else None
    if rss["samples_kib"]:
        rss["samples_min_kib"], rss["samples_max_kib"] = min(rss["samples_kib"]), max(rss["samples_kib"])
        rss["samples_kib"] = rss["samples_kib"][-10:]  # the last few; min/max cover them all
    return {
        **extra,
        "wall_s": round(wall_s, 1),
        "strokes": st.strokes,
        "strokes_per_s": round(st.strokes / wall_s, 2) if wall_s > 0 else None,
        "cycles": st.cycles,
        "late_cycles": st.late_cycles,
        "late_cycle_pct": round(100.0 * st.late_cycles / max(st.cycles, 1), 4),
        "faults": [{"t_s": round(t, 3), "code": c, "name": FaultCode(c).name, "cause": why} for t, c, why in st.faults],
        "reconnects": st.reconnects,
        "rss_kib": rss,
        "rss_growth_pct": None if rss_growth is None else round(rss_growth, 2),
        "records": {
            "strokes_completed": st.strokes,
            "strokes_handed_to_writer": counter.strokes,
            "strokes_written": w.strokes_written,
            "strokes_lost": w.strokes_lost,
            "expected": counter.records,
            "written": w.records_written,
            "lost": w.records_lost,
            "written_equals_expected": w.records_written == counter.records and w.strokes_written == st.strokes,
            "fault_traces_written": w.faults_written,
            "fault_traces_lost": w.faults_lost,
        },
        "traces": check_newest_traces(data_dir, list(w.summaries)),
    }


def _progress(loop: ControlLoop, t0: float, note: str = "", samples: list | None = None) -> None:
    st = loop.stats
    if samples is not None and _warm(loop):
        samples.append(rss_kib())
    print(
        f"[soak] {time.perf_counter() - t0:8.1f} s  strokes {st.strokes:6d}  cycles {st.cycles:9d}  "
        f"late {st.late_cycles:5d}  faults {len(st.faults):3d}  rss {rss_kib() / 1024:7.1f} MiB {note}",
        file=sys.stderr,
        flush=True,
    )


def soak_lockstep(args, data_dir: Path) -> dict:
    """``args.strokes`` strokes on the lockstep soft-PLC; faults cleared by reset + a new cycle_start edge."""
    from fbpress.hil_sim.lockstep import LockstepSim

    cfg = _config(args, data_dir)
    sim = LockstepSim(
        seed=args.seed, io_timeout_s=cfg.plc.io_timeout_s, connect_timeout_s=cfg.plc.connect_timeout_s,
        s7_timing=args.s7_timing,
    )
    sim.set_inputs(cycle_start=False)
    loop = ControlLoop(cfg, sim.link, sim.clock)
    counter = RecordCounter(loop)
    rss = {"start_kib": rss_kib(), "warm_kib": 0, "end_kib": 0, "after_stop_kib": 0, "samples_kib": []}
    t0 = time.perf_counter()
    loop.start()
    try:
        for _ in range(5):
            loop.tick()
        sim.set_inputs(cycle_start=True)
        next_report = args.report_every
        while loop.stats.strokes < args.strokes:
            loop.tick()
            if loop.machine.stage in (Stage.FAULT, Stage.HALT):
                _progress(loop, t0, f"FAULT {loop.machine.fault_code.name}: reset + new cycle_start")
                _recover_lockstep(sim, loop)
            if not rss["warm_kib"] and _warm(loop):
                rss["warm_kib"] = rss_kib()
            if loop.stats.strokes >= next_report:
                _progress(loop, t0, samples=rss["samples_kib"])
                next_report += args.report_every
        rss["end_kib"] = rss_kib()
    finally:
        loop.stop()
    wall = time.perf_counter() - t0
    rss["after_stop_kib"] = rss_kib()
    extra = {"mode": "lockstep", "seed": args.seed, "rate_hz": cfg.loop.rate_hz, "sim_s": round(sim.t, 1),
             "s7_timing": args.s7_timing}
    return _summary(loop, counter, data_dir, rss, wall, extra)


def _recover_lockstep(sim, loop: ControlLoop) -> None:
    sim.clear()
    sim.pulse_reset(0.05)
    for _ in range(int(0.5 / loop.period)):
        loop.tick()
        if loop.machine.stage is Stage.IDLE:
            break
    sim.set_inputs(cycle_start=False)
    for _ in range(5):
        loop.tick()
    sim.set_inputs(cycle_start=True)


class _SoftPlc:
    """The soft-PLC process of a real-time soak; replaced by a cold-started one when the slide must go back to BDC."""

    def __init__(self, args) -> None:
        self.args = args
        self.finals: list[dict] = []
        self.seeds: list[int] = []  # each process's (--seed + its index)
        self.proc = self._start(port=0)
        self.host, self.port = self.proc.host, self.proc.port

    def _start(self, port: int):
        from fbpress.hil_sim.realtime import SoftPlcProcess

        # A child inherits the affinity of the thread that forks it: fork from the soft-PLC's CPUs, then back
        # (the respawn runs in a helper thread, the mask is per thread).
        mine = os.sched_getaffinity(0)
        if self.args.plc_cpus:
            os.sched_setaffinity(0, self.args.plc_cpus)
        # Each process its own seed (still one run per --seed): the answer timing is deterministic for a seed,
        # and a respawned soft-PLC with the same one would replay the same stall sequence from its start — with
        # seed 0 the first modelled stall comes 49 s after it, so processes that live 10 s never had one.
        seed = self.args.seed + len(self.seeds)
        self.seeds.append(seed)
        try:
            proc = SoftPlcProcess.start(
                "--seed", str(seed), "--log-level", "warning", "--s7-timing", self.args.s7_timing, port=port
            )
        finally:
            os.sched_setaffinity(0, mine)
        if self.args.fifo:
            _fifo_threads(proc.proc.pid, max(1, self.args.fifo - 10))
        return proc

    def respawn(self) -> None:
        self.finals.append(self.proc.stop() or {})
        self.proc = self._start(port=self.port)

    def stop(self) -> None:
        self.finals.append(self.proc.stop() or {})


def _fifo_threads(pid: int, prio: int) -> None:
    for tid in os.listdir(f"/proc/{pid}/task"):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(int(tid), os.SCHED_FIFO, os.sched_param(prio))


def soak_realtime(args, data_dir: Path) -> dict:
    """``args.duration`` seconds against ``fbpress sim serve`` over S7 on the wall clock.

    A fault mid-stroke leaves the slide up, and the soft-PLC has no manual mode to bring it down:
    the recovery then replaces the soft-PLC by a cold-started one (plant at rest on BDC), as an
    operator would jog the slide down, before the reset and the new cycle_start edge.
    """
    from fbpress.runtime.clock import MonotonicClock
    from fbpress.runtime.plc.s7link import S7Link

    all_cpus = sorted(os.sched_getaffinity(0))  # probed, wherever the loop and the soft-PLC are pinned
    if args.loop_cpu is not None:
        # The whole soak process, before it starts a thread, so that every thread of it (trace writer, probe
        # readers, sampler) runs on the loop's CPU, as the systemd unit's CPUAffinity= does: a thread holding
        # the GIL is then never preempted by the soft-PLC (FIFO, catching up after a host stall) while the
        # loop waits for it (docs/reliability.md, "Placement").
        os.sched_setaffinity(0, {args.loop_cpu})
    plc = _SoftPlc(args)
    cfg = _config(args, data_dir)
    d = cfg.model_dump()
    d["plc"].update(host=plc.host, port=plc.port)
    cfg = PressConfig.model_validate(d)
    p = cfg.plc
    link = S7Link(p.host, p.port, io_timeout_s=p.io_timeout_s, connect_timeout_s=p.connect_timeout_s)
    loop = ControlLoop(cfg, link, MonotonicClock())
    counter = RecordCounter(loop)
    rss = {"start_kib": rss_kib(), "warm_kib": 0, "end_kib": 0, "after_stop_kib": 0, "samples_kib": []}
    plc_rss = {"warm_kib": 0, "end_kib": 0}
    helper: threading.Thread | None = None
    recoveries = {"resets": 0, "plc_respawns": 0}
    bdc_start = cfg.stages.bdc_m + cfg.stages.bdc_hysteresis_m
    probe_fifo = args.probe_fifo if args.probe_fifo is not None else min(99, (args.fifo or 50) + 10)
    probe = StallProbe(fifo=probe_fifo, cpus=all_cpus, threshold_s=args.stall_threshold_ms * 1e-3).start()
    lag = _PlcLagSampler(plc, args.sample_every_s, ask_plc=args.ask_plc_lag)
    rule = FaultRule(
        period_s=cfg.loop.period_s,  # the nominal rate's; the period the loop picks replaces it at start
        overrun_cycles=cfg.supervision.overrun_cycles,
        stale_cycles=cfg.supervision.stale_cycles,
        io_timeout_s=cfg.plc.io_timeout_s,
        watchdog_s=_PLC_WATCHDOG_S,
    )
    provisional = {"note": ""}

    def fault_rows() -> list[dict]:
        # the loop stamps faults relative to its start on time.monotonic, the probes' clock
        rows = []
        for i, (t, c, why) in enumerate(list(loop.stats.faults)):
            row = {"t_s": t, "code": c, "name": FaultCode(c).name, "cause": why}
            run = late_run_s(fault_cycles.get(i), t, rule.period_s)
            if run is not None:
                row["late_run_s"] = round(run, 5)
            rows.append(row)
        return rows

    def classify_so_far(stalls, plc_stalls=()) -> dict:
        """The faults so far against ``stalls`` (every stall: for the end of the run) and the soft-PLC's."""
        return classify_faults(fault_rows(), [s.shifted(loop._t0) for s in stalls], rule, cpus=probe.cpus,
                               plc_stalls=[s.shifted(loop._t0) for s in plc_stalls])

    # The provisional classification runs in this process beside the loop, every sample: each fault is
    # classified once, when its window is surely in (the probes report within a sample), against the stalls
    # near it alone, and the live file grows by that fault's line. Classifying every fault again at every
    # sample (and rewriting the whole live file) grew with the run until it held the GIL for a loop
    # exchange longer than the PLC's PC watchdog: a fault at every sample that the next sample classified.
    settled_s, near_s = 2.0, 1.0  # a fault is classified this long after it, against the stalls this near it
    live = {"rows": [], "explained": 0}
    if args.live_json:
        Path(args.live_json).write_text("", encoding="utf-8")

    def provisional_note() -> None:
        rows = fault_rows()
        now = loop.clock.now() - loop._t0
        new = [r for r in rows[len(live["rows"]):] if now - r["t_s"] >= settled_s]
        if new:
            near = [s.shifted(loop._t0) for s in probe.near([r["t_s"] + loop._t0 for r in new], margin_s=near_s)]
            v = classify_faults(new, near, rule, cpus=probe.cpus)
            live["rows"].extend(v["faults"])
            live["explained"] += v["faults_explained_by_host_stall"]
            if args.live_json:  # one line per fault (and a header first), for `soak.py classify` mid-run
                with open(args.live_json, "a", encoding="utf-8") as fh:
                    if fh.tell() == 0:
                        head = {"classifier_rule": dataclasses.asdict(rule),
                                "host_stalls": {"cpus": probe.cpus}}
                        fh.write(json.dumps(head) + "\n")
                    for f in v["faults"]:
                        lo, hi = f["t_s"] - near_s, f["t_s"] + near_s
                        mine = [[x.start_s, x.end_s, x.stalled_s, x.cpu] for x in near
                                if x.end_s >= lo and x.start_s <= hi]
                        fh.write(json.dumps({"fault": f, "stalls_raw": mine}) + "\n")
        n = len(live["rows"])
        provisional["note"] = (f"stalls {probe.count} (max {probe.max_s * 1e3:.0f} ms)  "
                               f"explained {live['explained']}  unexpected {n - live['explained']}"
                               + (f"  (+{len(rows) - n} to classify)" if len(rows) > n else ""))

    lag.on_sample = provisional_note
    fault_cycles: dict[int, dict] = {}  # index in loop.stats.faults -> the cycles before it
    # SIGTERM/SIGINT end the soak early, with its report (a shell's background job ignores SIGINT: set it)
    stop_signal: list[int] = []
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda signum, _f: stop_signal.append(signum))
    t0 = time.perf_counter()
    try:
        plc.proc.set_inputs(cycle_start=False)
        loop.start()
        rule = dataclasses.replace(rule, period_s=loop.period)  # rate_hz = "auto": the loop picked it on the link
        lag.start(loop._t0)
        if args.fifo:
            # this (the loop's) thread only: the writer thread, started in start(), stays SCHED_OTHER
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.fifo))
        t_end = loop.clock.now() + args.duration
        next_report = time.perf_counter() + args.report_every_s
        armed = False
        recovering = False
        helper_done = 0.0
        while loop.clock.now() < t_end and not stop_signal:
            loop.tick()
            if not armed and loop.stats.cycles > 50:
                plc.proc.set_inputs(cycle_start=True)  # one blocking call, before any stroke
                armed = True
            stage = loop.machine.stage
            if len(loop.stats.faults) > len(fault_cycles):  # a new fault: the cycles before it, while in the ring
                snap = _cycles_before_fault(loop)
                for i in range(len(fault_cycles), len(loop.stats.faults)):
                    fault_cycles[i] = snap
            if stage in (Stage.FAULT, Stage.HALT) and not recovering:
                respawn = loop.inputs.position_m > bdc_start
                _progress(loop, t0, f"FAULT {loop.machine.fault_code.name}: {'new soft-PLC, ' if respawn else ''}"
                          "reset + new cycle_start")
                recovering = True
                recoveries["resets"] += 1
                recoveries["plc_respawns"] += int(respawn)
                # Operator actions over the control pipe run beside the loop, never inside a cycle.
                helper = threading.Thread(target=_recover_realtime, args=(plc, respawn), daemon=True)
                helper.start()
            elif recovering and helper is not None and not helper.is_alive():
                if not helper_done:
                    helper_done = time.perf_counter()
                # still in FAULT 3 s after the operator's actions: the reset was missed (the link was
                # down at that moment, say), so try again
                if stage not in (Stage.FAULT, Stage.HALT) or time.perf_counter() - helper_done > 3.0:
                    recovering = False
                    helper_done = 0.0
            if not rss["warm_kib"] and _warm(loop):
                rss["warm_kib"] = rss_kib()
                plc_rss["warm_kib"] = rss_kib(plc.proc.proc.pid)
            if time.perf_counter() >= next_report:
                _progress(loop, t0, provisional["note"], samples=rss["samples_kib"])
                next_report += args.report_every_s
        plc_rss["end_kib"] = rss_kib(plc.proc.proc.pid)
        rss["end_kib"] = rss_kib()
    finally:
        # the wind-down (loop, sampler, probes, recovery helper, soft-PLC) must end: if it does not, every
        # thread's stack goes to stderr each minute, so the place it waits is named
        faulthandler.dump_traceback_later(60.0, repeat=True)
        loop.stop()
        lag.stop()
        probe.stop()
        if helper is not None:
            helper.join(30.0)
        plc.stop()
        faulthandler.cancel_dump_traceback_later()
    wall = time.perf_counter() - t0
    rss["after_stop_kib"] = rss_kib()
    lags = [f.get("max_lag_s") for f in plc.finals if f.get("max_lag_s") is not None]
    t_loop0 = loop._t0
    all_stalls = probe.snapshot()  # after the run's RSS readings: every stall, for the result
    # every soft-PLC process's own stalls (its final status; the live classification has not seen them)
    plc_stalls = [Stall(a, b, lag) for f in plc.finals for a, b, lag in f.get("lag_episodes") or ()]
    verdict = classify_so_far(all_stalls, plc_stalls)
    traces = {e["fault"]: e.get("trace") for e in loop.writer.fault_events}  # the runtime's trace of each fault
    extra = {
        "mode": "realtime",
        "seed": args.seed,
        "s7_timing": args.s7_timing,
        "rate_hz": cfg.loop.rate_hz,
        "period_ms": round(loop.period * 1e3, 3),
        "duration_s": args.duration,
        "sched_fifo": args.fifo or None,
        "loop_cpu": args.loop_cpu,
        "plc_cpus": sorted(args.plc_cpus) if args.plc_cpus else None,
        "supervision": {
            "overrun_cycles": cfg.supervision.overrun_cycles,
            "stale_cycles": cfg.supervision.stale_cycles,
            "io_timeout_s": cfg.plc.io_timeout_s,
            "config": args.config or "built-in defaults",
        },
        "load_average": _loadavg(),
        "faults_total": verdict["faults_total"],
        "faults_explained_by_host_stall": verdict["faults_explained_by_host_stall"],
        "faults_explained_by_soft_plc_stall": verdict["faults_explained_by_soft_plc_stall"],
        "faults_unexpected": verdict["faults_unexpected"],
        "unexpected_faults": verdict["unexpected"],
        "fault_classification": [{**f, "cycles_before": fault_cycles.get(i), "trace": traces.get(i + 1)}
                                 for i, f in enumerate(verdict["faults"])],
        "stopped_early_by_signal": stop_signal[0] if stop_signal else None,
        "classifier_rule": dataclasses.asdict(rule),
        "host_stalls": probe.summary(t_loop0),
        "stalls_raw": [[round(x.start_s - t_loop0, 5), round(x.end_s - t_loop0, 5), round(x.stalled_s, 5), x.cpu]
                       for x in all_stalls],
        "soft_plc_stalls_raw": [[round(x.start_s - t_loop0, 5), round(x.end_s - t_loop0, 5), round(x.stalled_s, 5)]
                                for x in plc_stalls],
        "recoveries": recoveries,
        "soft_plc": {
            "processes": len(plc.finals),
            "seeds": plc.seeds,
            "rss_kib": plc_rss,
            "max_lag_s": max(lags) if lags else None,
            "max_lag_s_per_process": [None if x is None else round(x, 4) for x in lags],
            "last": {k: (plc.finals[-1] if plc.finals else {}).get(k)
                     for k in ("drift_pct", "max_lag_s", "lag_p99_s", "runner_error")},
            "lag_samples": lag.summary(),
        },
    }
    return _summary(loop, counter, data_dir, rss, wall, extra)


def _cycles_before_fault(loop: ControlLoop, n: int = 40) -> dict:
    """The loop's last ``n`` cycles as recorded (interval, compute, I/O, ms) and the CPU it runs on.

    Taken when the soak first sees FAULT (one cycle after it): whether the
    cycles before a fault were late one by one or all at once, and whether
    I/O or compute took the time, is what tells a stall from a slow loop.
    """
    c = loop.ring.cursor
    rec = loop.ring.copy_span(max(0, c - n), c)
    cpu = None
    with contextlib.suppress(OSError, IndexError, ValueError):
        cpu = int(Path("/proc/thread-self/stat").read_text(encoding="ascii").rsplit(")", 1)[1].split()[36])
    if rec is None or not len(rec):
        return {"loop_cpu": cpu}
    return {
        "loop_cpu": cpu,
        "t0_s": round(float(rec["t_s"][0]), 4),
        "period_ms": [round(float(x) * 1e3, 2) for x in rec["period_s"]],
        "compute_ms": [round(float(x) * 1e3, 2) for x in rec["compute_s"]],
        "io_ms": [round(float(x) * 1e3, 2) for x in rec["io_s"]],
        "stage": [int(x) for x in rec["stage"]],
    }


_PLC_WATCHDOG_S = 0.1  # fbpress sim serve's --watchdog default, which the soak does not change


def _loadavg() -> list[float] | None:
    try:
        return [float(x) for x in Path("/proc/loadavg").read_text(encoding="ascii").split()[:3]]
    except OSError:
        return None


class _PlcLagSampler:
    """The load average every ``every_s`` seconds, and the soft-PLC's scan lag if ``ask_plc`` (beside the loop).

    Asking the soft-PLC is off by default: its ``status`` sorts the 2-minute
    lag window (120,000 samples, ~18 ms) holding its GIL, so its S7 handler
    answers that late and the loop sees a 20 ms read (LINK_TIMEOUT,
    DEADLINE_OVERRUN) that the soak itself caused.  The per-process figures
    come from the final status of each soft-PLC process instead.
    """

    def __init__(self, plc: _SoftPlc, every_s: float, ask_plc: bool) -> None:
        self.plc, self.every_s, self.ask_plc = plc, every_s, ask_plc
        self.samples: list[dict] = []
        self.on_sample = None  # called in this thread before each sample (the provisional classification)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self, t0: float) -> None:
        self._t0 = t0
        if self.every_s > 0:
            self._thread = threading.Thread(target=self._run, name="soak-plc-lag", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self.every_s):
            if self.on_sample is not None:
                with contextlib.suppress(Exception):  # a provisional figure for the progress line only
                    self.on_sample()
            st: dict = {}
            if self.ask_plc:
                try:
                    st = self.plc.proc.status()
                except (RuntimeError, OSError, ValueError):
                    st = {}  # respawning: the next sample will see the new process
            self.samples.append({
                "t_s": round(time.monotonic() - self._t0, 1),
                "max_lag_s": st.get("max_lag_s"),
                "lag_p99_s": st.get("lag_p99_s"),
                "load_1min": (_loadavg() or [None])[0],
            })

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(15.0)

    def summary(self) -> dict:
        p99 = [s["lag_p99_s"] for s in self.samples if s["lag_p99_s"] is not None]
        mx = [s["max_lag_s"] for s in self.samples if s["max_lag_s"] is not None]
        load = [s["load_1min"] for s in self.samples if s["load_1min"] is not None]
        return {
            "samples": len(self.samples),
            "every_s": self.every_s,
            "max_lag_s": max(mx) if mx else None,
            "lag_p99_s_max": max(p99) if p99 else None,
            "lag_p99_s_median": sorted(p99)[len(p99) // 2] if p99 else None,
            "load_1min_min": min(load) if load else None,
            "load_1min_max": max(load) if load else None,
            "load_1min_mean": round(sum(load) / len(load), 2) if load else None,
            "raw": self.samples,
        }


def _recover_realtime(plc: _SoftPlc, respawn: bool) -> None:
    with contextlib.suppress(RuntimeError):
        if respawn:
            plc.respawn()  # the loop reconnects by itself (back-off), in FAULT LINK_DOWN
            time.sleep(1.5)
        plc.proc.clear()
        plc.proc.set_inputs(cycle_start=False)
        plc.proc.pulse_reset(0.05)
        time.sleep(0.3)
        plc.proc.set_inputs(cycle_start=True)


def reclassify(path: str) -> dict:
    """Classify the faults of a saved real-time soak JSON again, from its raw stalls (the rule may have changed)."""
    from stall_probe import summarize_stalls

    text = Path(path).read_text(encoding="utf-8")
    try:
        d = json.loads(text)
    except json.JSONDecodeError:
        # the live file (--live-json): a header line, then a line per fault with the stalls near it
        lines = [json.loads(x) for x in text.splitlines() if x.strip()]
        d = {**lines[0], "fault_classification": [x["fault"] for x in lines[1:]],
             "stalls_raw": sorted({tuple(s) for x in lines[1:] for s in x["stalls_raw"]})}
    stalls = [Stall(a, b, c, cpu) for a, b, c, cpu in d["stalls_raw"]]
    plc_stalls = [Stall(a, b, c) for a, b, c in d.get("soft_plc_stalls_raw", ())]
    known = FaultRule.__dataclass_fields__
    rule = FaultRule(**{k: v for k, v in d["classifier_rule"].items() if k in known})
    faults = []
    for f in d["fault_classification"]:
        row = {k: f[k] for k in ("t_s", "code", "name", "cause")}
        run = late_run_s(f.get("cycles_before"), f["t_s"], rule.period_s)
        if run is not None:
            row["late_run_s"] = round(run, 5)
        faults.append(row)
    v = classify_faults(faults, stalls, rule, cpus=d["host_stalls"].get("cpus"), plc_stalls=plc_stalls)
    return {
        "faults_total": v["faults_total"],
        "faults_explained_by_host_stall": v["faults_explained_by_host_stall"],
        "faults_explained_by_soft_plc_stall": v["faults_explained_by_soft_plc_stall"],
        "faults_unexpected": v["faults_unexpected"],
        "unexpected_faults": v["unexpected"],
        "fault_classification": v["faults"],
        "host_stalls": summarize_stalls(stalls, len(d["host_stalls"]["cpus"])),
    }


def _placement(ap: argparse.ArgumentParser, args) -> None:
    """Resolve ``--loop-cpu`` / ``--plc-cpus`` against the CPUs this process may use (None: not pinned)."""
    avail = sorted(os.sched_getaffinity(0))
    if args.loop_cpu == -1:
        args.loop_cpu = None
    elif args.loop_cpu not in avail:
        ap.error(f"--loop-cpu {args.loop_cpu}: not one of this process's CPUs {avail}")
    if args.plc_cpus is None:
        rest = [c for c in avail if c != args.loop_cpu]
        args.plc_cpus = set(rest) if args.loop_cpu is not None and rest else None
    else:
        try:
            cpus = {int(x) for x in args.plc_cpus.split(",") if x.strip()}
        except ValueError:
            ap.error(f"--plc-cpus {args.plc_cpus!r}: not a comma-separated list of CPU numbers")
        if not cpus or not cpus <= set(avail):
            ap.error(f"--plc-cpus {args.plc_cpus!r}: not a non-empty subset of this process's CPUs {avail}")
        args.plc_cpus = cpus


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mode", choices=("lockstep", "realtime", "classify"))
    ap.add_argument("result", nargs="?", help="classify: a saved realtime --json output")
    ap.add_argument("--strokes", type=int, default=10_000, help="lockstep: strokes to run (default 10000)")
    ap.add_argument("--duration", type=float, default=1800.0, help="realtime: seconds to run (default 1800)")
    ap.add_argument("--seed", type=int, default=0, help="plant sensor-noise seed (default 0)")
    ap.add_argument("--config", default=None, help="runtime TOML (default: built-in defaults)")
    ap.add_argument("--s7-timing", default="ideal", metavar="PRESET|FILE",
                    help="how the soft-PLC answers S7 reads and writes, as fbpress bench --s7-timing (default ideal); "
                    "with a slow link the config needs loop.rate_hz = 'auto' (runtime/presets/s7-1200.toml)"),
    ap.add_argument("--data-dir", default=None, help="trace directory (default: a temporary one, removed)")
    ap.add_argument("--report-every", type=int, default=500, help="lockstep: progress line every N strokes")
    ap.add_argument("--report-every-s", type=float, default=60.0, help="realtime: progress line every S seconds")
    ap.add_argument(
        "--fifo", type=int, default=0, metavar="PRIO",
        help="realtime: run the loop thread at SCHED_FIFO PRIO (as the systemd unit does) and the soft-PLC's "
        "threads at PRIO-10 (needs root or CAP_SYS_NICE; default 0: off)",
    )
    ap.add_argument(
        "--probe-fifo", type=int, default=None, metavar="PRIO",
        help="realtime: SCHED_FIFO priority of the host-stall probes (default: the loop's + 10, or 60; "
        "0: normal priority; falls back to normal priority, and says so, when not permitted)",
    )
    ap.add_argument("--stall-threshold-ms", type=float, default=0.5,
                    help="realtime: record probe gaps longer than the 1 ms sleep plus this (default 0.5: a vCPU "
                    "taken away in pieces of a few ms is seen too)")
    ap.add_argument("--sample-every-s", type=float, default=10.0,
                    help="realtime: sample the load average (and the provisional classification) every S seconds")
    ap.add_argument("--live-json", default=None, metavar="PATH",
                    help="realtime: append each fault, classified, with the stalls near it to PATH (JSON lines; "
                    "for classify during or after an interrupted run)")
    ap.add_argument("--ask-plc-lag", action="store_true",
                    help="realtime: also ask the soft-PLC for its lag at each sample (perturbs it: its status call "
                    "holds its GIL ~18 ms; default: its lag only from each process's final status)")
    ap.add_argument(
        "--loop-cpu", type=int, default=-1, metavar="CPU",
        help="realtime: pin this process (the loop and all its threads) to CPU, as the systemd unit's CPUAffinity= "
        "does (default -1: not pinned; on a 2-vCPU VM a soft-PLC left one vCPU fails when that vCPU runs slow; "
        "docs/reliability.md, Placement)",
    )
    ap.add_argument(
        "--plc-cpus", default=None, metavar="LIST",
        help="realtime: CPUs of the soft-PLC process, comma-separated (default: all but --loop-cpu, when pinned)",
    )
    ap.add_argument("--json", action="store_true", help="one-line JSON (default: indented)")
    args = ap.parse_args(argv)
    _placement(ap, args)
    if args.mode == "classify":
        if not args.result:
            ap.error("classify needs the path of a saved realtime result")
        try:
            out = reclassify(args.result)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            ap.error(f"{args.result}: not a saved realtime soak result ({type(exc).__name__}: {exc})")
        print(json.dumps(out, indent=None if args.json else 2))
        return 0
    logs.configure("console", "warning")
    with contextlib.ExitStack() as stack:
        if args.data_dir:
            data_dir = Path(args.data_dir)
        else:
            data_dir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="fbpress-soak-")))
        os.umask(0o027)
        out = soak_lockstep(args, data_dir) if args.mode == "lockstep" else soak_realtime(args, data_dir)
    print(json.dumps(out, indent=None if args.json else 2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
