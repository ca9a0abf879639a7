"""SIGTERM / SIGKILL to the service mid-stroke, then the service restarts (as systemd would)."""

from __future__ import annotations

import signal
import time
from collections.abc import Callable

from fbpress.hil_sim.faults.cases.common import (
    STROKE_WAIT_S,
    Ctx,
    Outcome,
    finish,
    prelude,
    recover,
    wait_stage,
    wait_writer,
    watch_plant,
)
from fbpress.hil_sim.faults.records import TraceCheck, check_traces
from fbpress.hil_sim.faults.rig import FAULT_STAGES, LockstepRig, is_block_safe, rig_config
from fbpress.runtime.faults import FaultCode
from fbpress.runtime.stroke.stages import MOTION_STAGES, Stage


def service_signal(sig: int) -> Callable[[Ctx], Outcome]:
    def run(ctx: Ctx) -> Outcome:
        return _signal_lockstep(ctx, sig) if ctx.mode == "lockstep" else _signal_realtime(ctx, sig)

    return run


def _signal_lockstep(ctx: Ctx, sig: int) -> Outcome:
    """SIGTERM: the handler's ``request_stop``, then what ``run()`` does; SIGKILL: the loop just ceases to exist."""
    out = Outcome()
    rig = LockstepRig(ctx.cfg, seed=ctx.seed, s7_timing=ctx.s7_timing)
    first = rig.loop
    dead_s = float(ctx.params.get("restart_after_s", 1.0))
    try:
        stage = Stage[str(ctx.params.get("stage", "BL"))]
        after_s = float(ctx.params.get("after_s", 0.2))
        if not (prelude(ctx, rig, out) and wait_stage(rig, stage, after_s, STROKE_WAIT_S, out)):
            return out
        out.onset = t_sig = rig.now()
        expected = first.stats.strokes
        if sig == signal.SIGTERM:
            hb0 = rig.plc_block().pc_heartbeat
            first.request_stop()
            first.stop()  # run() checks the request after the cycle, then stops: safe block, flush, disconnect
            blk = rig.plc_block()
            if is_block_safe(blk) and blk.fault_code == FaultCode.SHUTDOWN:
                out.detected = out.safe = rig.now()
                out.safe_cycles = blk.pc_heartbeat - hb0  # the PC's blocks from the signal to the safe one
            out.fault_code = blk.fault_code
            before = check_traces(ctx.data_dir, range(1, expected + 1), list(first.writer.summaries))
            out.records_lost, out.strokes_lost = first.writer.records_lost, first.writer.strokes_lost
        else:
            # Nothing more from this process: no safe block, no flush; the kernel closes its socket.
            rig.sim.link.close()
            before = check_traces(ctx.data_dir, range(1, expected + 1))
            out.strokes_lost = len(before.missing)
            out.records_lost = 0 if not before.missing else None
        rig.sim.advance(dead_s)  # the service is down (systemd's RestartSec)
        watch_plant(rig, out, rig.plant_response(t_sig, rig.plant_time()), stage.name)  # lockstep: one clock
        trips = [m.t for m in rig.plc_moments() if m.what == "pc_watchdog_tripped" and m.value and m.t > t_sig]
        off = [m.t for m in rig.plc_moments() if m.what == "outputs_live" and not m.value and m.t >= t_sig]
        out.plc_safe = off[0] if off else None
        out.extra["plc_watchdog_tripped_after_ms"] = round((trips[0] - t_sig) * 1e3, 3) if trips else None
        if sig == signal.SIGKILL:
            out.detected = trips[0] if trips else None
            out.safe = out.plc_safe
        out.traces, out.strokes_completed = before, expected
        # the service restarts; cycle_start has stayed high on the PLC all along: no new edge
        rig.loop = rig.new_loop()
        row0 = len(rig.trace)
        rig.loop.start()
        rig.run_for(ctx.hold_s)
        tr = rig.trace
        out.resumed = any(tr.moving(i) for i in range(row0, len(tr)))
        code_after = tr.mcode[-1] if len(tr) > row0 else None
        out.extra["fault_code_after_restart"] = code_after
        out.extra["stage_after_restart"] = rig.stage.name
        if sig == signal.SIGKILL:
            out.fault_code = code_after
        recover(ctx, rig, out)
        _first_run_records(ctx, rig, out, expected, before)
    finally:
        if rig.loop is not first and sig == signal.SIGKILL:
            first.writer.close()  # the dead loop's writer thread (a real kill takes it with the process)
        finish(ctx, rig, out, records=False)
    return out


def _first_run_records(ctx: Ctx, rig, out: Outcome, expected: int, before: TraceCheck, *, stroke=None) -> None:
    """After the restarted service completed a stroke: are the first run's traces still the same files?"""
    if ctx.params.get("stroke_after_restart", True):
        if stroke is None:
            n = rig.loop.stats.strokes
            rig.run_until(lambda: rig.loop.stats.strokes > n or rig.stage in FAULT_STAGES, max_s=STROKE_WAIT_S)
            out.extra["strokes_after_restart"] = rig.loop.stats.strokes - n
            wait_writer(rig.loop.writer, rig.loop.stats.strokes, rig)
        else:
            out.extra["strokes_after_restart"] = stroke()
    out.extra["first_run_strokes"] = expected
    out.extra["first_run_traces_at_stop"] = len(before.intact)
    after = check_traces(ctx.data_dir, range(1, expected + 1))
    overwritten = [s for s in before.intact if after.digests.get(s) != before.digests.get(s)]
    out.extra["first_run_traces_overwritten"] = overwritten
    if overwritten:
        out.errors.append(
            f"the restarted service overwrote the first run's trace(s) of stroke(s) {overwritten} "
            "(stroke numbering restarts at 1 in every process)"
        )
    if before.missing:
        out.notes.append(f"stroke(s) {before.missing} completed but had no trace when the service ended")


def _service_state(last, svc) -> str:
    """What the service was doing when a wait ran out: its block's stage, fault and strokes, its last moves."""
    if last is None:
        return "no block read from the PLC"
    pc = last.pc
    stage = Stage(pc.stage).name if pc.stage in Stage._value2member_map_ else pc.stage
    fault = FaultCode(pc.fault_code).name if pc.fault_code in FaultCode._value2member_map_ else pc.fault_code
    moves = [
        f"{e.get('source')}→{e.get('target')} ({e.get('cause')}, x {e.get('position_mm')} mm, "
        f"v {e.get('speed_mm_s')} mm/s)"
        for e in svc.events()
        if e.get("event") == "stage_transition"
    ]
    return (
        f"stage {stage}, fault {fault}, strokes {pc.stroke_count}, heartbeat {pc.pc_heartbeat}; "
        f"the service's last transitions: {moves[-4:]}"
    )


def _after_on_plc_clock(plc, sample, seconds: float, t_sig: float, tick_s: float) -> None:
    """Return once ``seconds`` have passed since the signal on the wall clock and on the PLC's own.

    The PLC's watchdog counts its own scans: a soft-PLC starved by a busy host runs them late, and what it
    does 0.3 s after a kill is judged on its heartbeat (from ``sample``'s, the last block read before the
    signal), not on a wall clock it fell behind (at most 10 s more).
    """
    time.sleep(max(0.0, seconds - (time.monotonic() - t_sig)))
    if sample is None:
        return
    ticks, deadline = round(seconds / tick_s), time.monotonic() + 10.0
    while (plc.status()["plc_heartbeat"] - sample.plc.plc_heartbeat) % 2**32 < ticks:
        if time.monotonic() > deadline:
            return
        time.sleep(0.02)


def _signal_realtime(ctx: Ctx, sig: int) -> Outcome:
    from fbpress.hil_sim.faults.rig import _epoch, _parse_log
    from fbpress.hil_sim.faults.service import S7Monitor, ServiceProcess, as_production_service, write_service_config
    from fbpress.hil_sim.realtime import SoftPlcProcess

    out = Outcome()
    timing = () if ctx.s7_timing is None else ("--s7-timing", ctx.s7_timing)
    plc = SoftPlcProcess.start("--seed", str(ctx.seed), "--log-format", "json", *timing)
    offsets = [time.time() - time.monotonic()]
    cfg = rig_config(ctx.cfg, ctx.data_dir, host=plc.host, port=plc.port)
    cfg = as_production_service(cfg)
    conf = write_service_config(cfg, ctx.work_dir / "press.toml")
    mon = S7Monitor(cfg).start()
    services: list[ServiceProcess] = []
    try:
        plc.set_inputs(cycle_start=False)
        svc = ServiceProcess(conf, ctx.work_dir / "service-1.log")
        services.append(svc)
        # cycling, past the link measurement of its first connection: a cycle_start edge during that
        # would reach a loop that has not seen the level low yet
        cycling = cfg.loop.link_probe_exchanges + 5
        if mon.wait_for(lambda s: s.pc.pc_heartbeat > cycling, max_s=30.0) is None:
            out.errors.append("the service did not start cycling against the PLC within 30 s")
            return out
        plc.set_inputs(cycle_start=True)
        n = ctx.strokes_before
        mid = mon.wait_for(lambda s: s.pc.stroke_count >= n and s.pc.stage == Stage.BL, max_s=n * STROKE_WAIT_S + 5)
        if mid is None:
            last = mon.latest()
            out.prelude_failed = True
            out.errors.append(f"never reached BL of stroke {n + 1}: {_service_state(last, svc)}")
            return out
        time.sleep(0.2)
        pre = mon.latest()
        if pre is None or pre.pc.stage != Stage.BL or pre.pc.fault_code:
            out.prelude_failed = True
            out.errors.append(f"not in BL when signalling: {pre.pc if pre else None}")
            return out
        expected = pre.pc.stroke_count if pre else 0
        mon.fast(0.5)
        # a sample taken in fast mode just before the signal: the block the PLC held then (cycles below)
        t_fast = time.monotonic()
        before_sig = mon.wait_for(lambda s: s.t > t_fast + 0.002, max_s=0.5)
        out.onset = t_sig = svc.signal(sig)
        rc = svc.wait(15.0)
        out.extra["exit_code"] = rc
        _after_on_plc_clock(plc, before_sig, 0.3, t_sig, cfg.plc.heartbeat_period_s)
        if sig == signal.SIGTERM:
            seen = mon.since(t_sig - 0.05)
            i = next(
                (k for k, x in enumerate(seen)
                 if x.t >= t_sig and is_block_safe(x.pc) and x.pc.fault_code == FaultCode.SHUTDOWN),
                None,
            )
            s = None if i is None else seen[i]
            # the block landed between the previous read and this one: report the later (an upper bound)
            out.detected = out.safe = s.t if s else None
            out.fault_code = s.pc.fault_code if s else None
            if i:
                out.extra["safe_resolution_ms"] = round((s.t - seen[i - 1].t) * 1e3, 3)
                # the service's cycles from the signal to its safe block, by its heartbeat (each cycle writes
                # one more), counted from the last block seen before the signal; the cycles it may have run
                # between that sample and the signal are not its reaction: the bound allows for them
                before_sig = [x for x in seen[:i] if x.t < t_sig]
                if before_sig:
                    out.safe_cycles = s.pc.pc_heartbeat - before_sig[-1].pc.pc_heartbeat
                    out.extra["monitor_lag_s"] = t_sig - before_sig[-1].t
            if rc != 0:
                out.errors.append(f"SIGTERM: exit code {rc}, expected 0")
        status = plc.status()
        out.extra["plc_outputs_live_after"] = status["outputs_live"]
        out.extra["slide_speed_after_mm_s"] = round(status["v_m_s"] * 1e3, 3)
        if status["outputs_live"]:
            out.resumed = True
            out.errors.append("the PLC's outputs are live after the service ended")
        chosen = [e for e in svc.events() if e.get("event") == "loop_rate_chosen"]
        if chosen:  # the period the service ran at (rate_hz = "auto"): the bounds follow it
            out.extra["period_s"] = 1.0 / float(chosen[0]["rate_hz"])
        summaries = [e for e in svc.events() if e.get("event") == "stroke_summary"]
        out.extra["summaries_logged"] = len(summaries)
        before = check_traces(ctx.data_dir, range(1, expected + 1), summaries)
        out.traces, out.strokes_completed = before, expected
        out.strokes_lost = len(before.missing)
        out.records_lost = 0 if not before.missing else None
        if len(summaries) < expected:
            out.errors.append(f"{expected} strokes completed, {len(summaries)} summaries logged")
        # the service restarts (systemd); cycle_start still high on the PLC
        h_old = mon.latest().pc.pc_heartbeat
        svc2 = ServiceProcess(conf, ctx.work_dir / "service-2.log")
        services.append(svc2)
        up = mon.wait_for(lambda s: 0 < s.pc.pc_heartbeat < h_old, max_s=30.0)  # its heartbeat counts from 1
        if up is None:
            out.errors.append("the restarted service did not come up within 30 s")
            return out
        if cfg.loop.link_probe_exchanges:
            # its first blocks are the link measurement's safe blocks (on an S7-1200's timing ≈ 1 s of them):
            # what it says of the PLC comes with its first cycle, after the measurement
            deadline = time.monotonic() + 30.0
            while not any(e.get("event") == "plc_link_measured" for e in svc2.events()):
                if time.monotonic() > deadline:
                    out.errors.append("the restarted service did not measure the link within 30 s")
                    return out
                time.sleep(0.05)
        time.sleep(ctx.hold_s)
        window = mon.since(up.t)
        out.resumed = out.resumed or any(
            x.pc.controller_active or Stage(x.pc.stage) in MOTION_STAGES for x in window
        )
        last = window[-1] if window else up
        out.extra["fault_code_after_restart"] = last.pc.fault_code
        out.extra["stage_after_restart"] = Stage(last.pc.stage).name
        if sig == signal.SIGKILL:
            out.fault_code = last.pc.fault_code
        t_reset = time.monotonic()
        plc.pulse_reset(0.05)
        idle = mon.wait_for(lambda s: s.t > t_reset and s.pc.stage == Stage.IDLE, max_s=3.0)
        plc.set_inputs(cycle_start=False)
        time.sleep(0.05)
        plc.set_inputs(cycle_start=True)
        moved = mon.wait_for(lambda s: Stage(s.pc.stage) in MOTION_STAGES, max_s=2.0)
        start_mm = (cfg.stages.bdc_m + cfg.stages.bdc_hysteresis_m) * 1e3
        x_mm = mon.latest().plc.slide_position_mm
        if moved is not None:
            out.recovers = True
        elif idle is not None and x_mm > start_mm:
            out.recovers = True
            out.notes.append(f"after reset: IDLE, waiting only for the slide (x = {x_mm:.2f} mm > {start_mm:.2f} mm)")
        else:
            out.recovers = False
            out.notes.append(
                f"no start after reset + cycle_start (IDLE reached: {idle is not None}, x = {x_mm:.2f} mm)"
            )

        def one_stroke() -> int:
            done = mon.wait_for(
                lambda s: s.pc.stroke_count >= 1 and s.pc.stage == Stage.IDLE, max_s=STROKE_WAIT_S
            )
            time.sleep(0.3)  # the writer thread writes the trace after the landing cycle
            return 1 if done else 0

        if moved is None:
            out.notes.append("no stroke after the restart (the slide stays up): the overwrite check runs in lockstep")
        _first_run_records(ctx, None, out, expected, before, stroke=one_stroke if moved else lambda: 0)
        svc2.signal(signal.SIGTERM)
        svc2.wait(15.0)
        time.sleep(0.05)
        last = mon.latest()
        out.final_safe = None if last is None else is_block_safe(last.pc)
    finally:
        for s in services:
            if s.proc.poll() is None:
                s.signal(signal.SIGTERM)
                s.wait(10.0)
        mon.stop()
        offsets.append(time.time() - time.monotonic())
        plc.stop()
    if out.onset is not None:
        off = sum(offsets) / len(offsets)
        events = [e for e in _parse_log(plc.log_text()) if e.get("event") == "pc_watchdog_tripped"]
        trips = [(_epoch(e["timestamp"]) - off, float(e.get("stalled_s", 0.0))) for e in events]
        trips = [(t, stalled) for t, stalled in trips if t > out.onset]
        out.extra["plc_watchdog_tripped_after_ms"] = round((trips[0][0] - out.onset) * 1e3, 3) if trips else None
        # how long the PC heartbeat stood still as the PLC counted it (its own stalls not charged to the PC)
        out.extra["plc_watchdog_stalled_ms"] = round(trips[0][1] * 1e3, 3) if trips else None
        if sig == signal.SIGKILL:
            out.detected = out.safe = out.plc_safe = trips[0][0] if trips else None
        elif trips and out.safe is not None:
            # The PLC logs how long the PC heartbeat had stood still when its watchdog tripped: the scan
            # that last saw it change is the one that applied the service's last block, the safe one.
            out.extra["monitor_saw_safe_after_ms"] = round((out.safe - out.onset) * 1e3, 3)
            out.detected = out.safe = out.plc_safe = trips[0][0] - trips[0][1]
        else:
            out.plc_safe = out.safe
    return out
