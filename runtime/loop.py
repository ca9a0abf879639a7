"""The fixed-rate control loop: read → chain → write → record.

This is ros2_control's ``read(); update(); write()`` for one press.  Each cycle, top to bottom:

1. **read** the ``plc_to_pc`` block (one request) into SI state;
2. **chain** (:class:`~fbpress.runtime.chain.ControlChain`, the same code GA tuning evaluates):
   estimate the speed, supervise data and timing, step the stage machine (every transition
   logged with its cause), run the phased controller or the safe output;
3. **write** the ``pc_to_plc`` block (one request);
4. **record** the cycle in the telemetry ring; hand a finished stroke to the writer thread; with
   ``opcua.feed`` on, send the cycle's state to the plant-floor server (one non-blocking datagram,
   :mod:`fbpress.runtime.telemetry.feed`).

Deadlines are absolute (``t0 + k·period``), so jitter never accumulates; the
measured period, not the nominal one, goes to the estimator and controllers.
A link failure ends the cycle in FAULT with the safe output (written as soon
as the link allows); reconnection happens between cycles, with bounded
back-off, never inside one.  After any fault, motion resumes only after a PLC
reset and a new ``cycle_start`` (the stage machine enforces it).
"""

from __future__ import annotations

import gc
import math
import os
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import structlog

from fbpress.runtime.chain import ControlChain
from fbpress.runtime.clock import Clock
from fbpress.runtime.config import PressConfig, config_digest
from fbpress.runtime.faults import FaultCode
from fbpress.runtime.plc.hardware import PressCommand, PressHardware
from fbpress.runtime.plc.layout import LayoutVersionError
from fbpress.runtime.plc.link import Link, LinkError, LinkProtocolError, LinkTimeoutError
from fbpress.runtime.plc.link_timing import LinkTiming, check_rate, fastest_rate_hz, pc_watchdog_s
from fbpress.runtime.stroke.stages import Stage
from fbpress.runtime.telemetry import feed
from fbpress.runtime.telemetry.traces import Ring, StrokeWriter

Observer = Callable[["ControlLoop"], None]


@dataclass
class LoopStats:
    """Counters the service reports (and the bench and tests read)."""

    cycles: int = 0
    late_cycles: int = 0  # started more than one period after their deadline
    strokes: int = 0
    faults: list[tuple[float, int, str]] = field(default_factory=list)  # (t, code, cause)
    transitions: int = 0
    reconnects: int = 0
    compute_s: np.ndarray = field(default_factory=lambda: np.zeros(0))  # per-cycle compute, filled at the end


def _link_fault(exc: LinkError) -> FaultCode:
    if isinstance(exc, LinkTimeoutError):
        return FaultCode.LINK_TIMEOUT
    if isinstance(exc, LinkProtocolError):
        return FaultCode.LINK_PROTOCOL
    return FaultCode.LINK_DOWN


class ControlLoop:
    """The runtime's cycle, over any :class:`~fbpress.runtime.plc.link.Link` and :class:`~fbpress.runtime.clock.Clock`.

    Parameters
    ----------
    config : PressConfig
        The validated config.
    link : Link
        S7 link in production, the soft-PLC's lockstep link in tests and the bench.
    clock : Clock
        Wall clock in production, simulated clock in lockstep.
    observer : callable, optional
        Called after every cycle with the loop (the bench records the plant's
        true speed through it).  None in production.
    bl_controller : StageController, optional
        Overrides the BL controller (else built from ``config.bl_controller``).
    """

    def __init__(
        self,
        config: PressConfig,
        link: Link,
        clock: Clock,
        *,
        observer: Observer | None = None,
        bl_controller=None,
    ) -> None:
        self.log = structlog.get_logger("fbpress.loop")
        self.clock = clock
        self.link = link
        self.observer = observer
        self.hw = PressHardware(link)
        self.cmd = PressCommand()
        self.ring = Ring(config.telemetry.ring_cycles)
        self.stats = LoopStats()
        self._stop_requested = False
        self._pending_config: PressConfig | None = None
        self.cfg = config
        self.period = config.loop.period_s  # until the link is measured (rate_hz = "auto")
        self.link_timing: LinkTiming | None = None
        self.chain = ControlChain(config, bl_controller=bl_controller)
        self.writer = StrokeWriter(self.ring, config.telemetry, summarize=self._summarize, on_summary=self._publish)
        self._compute = np.zeros(config.telemetry.ring_cycles, dtype=np.float32)
        self.feed: feed.FeedSender | None = None  # the loop thread's socket to fbpress opcua
        self.summary_feed: feed.FeedSender | None = None  # the writer thread's
        self._set_feed()
        self._set_watchdog()

    # ------------------------------------------------------------------
    # configuration (initial, and live reload at IDLE)
    # ------------------------------------------------------------------
    # the chain's parts, as the service, the bench and the tests read them
    machine = property(lambda self: self.chain.machine)
    controller = property(lambda self: self.chain.controller)
    estimator = property(lambda self: self.chain.estimator)
    profile = property(lambda self: self.chain.profile)
    supervisor = property(lambda self: self.chain.supervisor)
    inputs = property(lambda self: self.chain.inputs)

    def request_reload(self, config: PressConfig) -> None:
        """Apply ``config`` at the next IDLE (between strokes), never mid-stroke."""
        self._pending_config = config

    def request_stop(self) -> None:
        """Finish the current cycle, write safe outputs, disconnect (signal-safe)."""
        self._stop_requested = True

    # ------------------------------------------------------------------
    # run
    # ------------------------------------------------------------------
    def start(self) -> None:
        """Start-up: scheduling, writer thread, first connection, then freeze the heap."""
        self._realtime_setup()
        self.writer.start()
        # Heap work first: once connected, the PLC's heartbeat watchdog is
        # armed and a 100 ms collection would trip it before the first cycle.
        if self.cfg.loop.gc_freeze:
            gc.collect()
            gc.freeze()
        gc.disable()
        self.chain.anchor(self.clock.now())
        self._connect(first=True)
        t0 = self.clock.now()
        self._t0 = t0
        self._deadline = t0
        self._last_t = t0
        self._stroke_first = -1
        self._next_reconnect = t0
        self._backoff = self.cfg.plc.reconnect_initial_s

    def run(self, strokes: int | None = None, duration_s: float | None = None) -> LoopStats:
        """Run cycles until ``strokes`` strokes completed, ``duration_s`` passed, or a stop request.

        Raises
        ------
        fbpress.runtime.plc.link_timing.LinkRateError
            The PLC link, measured on the first connection, cannot carry ``loop.rate_hz`` (the
            outputs are safe and the link closed by then).
        fbpress.runtime.plc.layout.LayoutVersionError
            The PLC serves another layout version (nothing was written to it; the link is closed).
        """
        try:
            self.start()
            t0 = self._t0
            while not self._stop_requested:
                if strokes is not None and self.stats.strokes >= strokes:
                    break
                if duration_s is not None and self._deadline - t0 >= duration_s:
                    break
                self.tick()
        finally:
            stats = self.stop()
        return stats

    def tick(self) -> None:
        """One cycle, then wait for the next absolute deadline (public for tests and the bench)."""
        self.cycle()
        if self._cycle_start - self._deadline > self.period:
            # This cycle started late and has counted every deadline it missed: the next one is a
            # period after its start, or the same stall would be counted again through the carry.
            self._deadline = self._cycle_start
        self._deadline += self.period
        now = self.clock.now()
        if now > self._deadline + self.period:
            # Hopelessly behind (a stall): re-anchor instead of firing a burst
            # of catch-up cycles, but carry the lateness to the next cycle so
            # the supervisor still counts every deadline the stall missed.
            self._carried_lateness = now - self._deadline
            self._deadline = now
        self.clock.sleep_until(self._deadline)

    def stop(self) -> LoopStats:
        """End a run driven by :meth:`tick`: safe outputs, disconnect, flush the writer."""
        gc.enable()
        self._shutdown()
        n = min(self.stats.cycles, len(self._compute))
        self.stats.compute_s = self._compute[:n].astype(np.float64)
        return self.stats

    # ------------------------------------------------------------------
    # one cycle
    # ------------------------------------------------------------------
    def cycle(self) -> None:
        """One read → chain → write → record pass (public for tests that single-step)."""
        if self._pending_config is not None and self.machine.stage is Stage.IDLE:
            # A reload requested while the press already stands in IDLE: apply
            # it before this cycle can start a stroke (never inside one).
            self._reload_now()
        clock, cmd, chain = self.clock, self.cmd, self.chain
        t_start = clock.now()
        self._cycle_start = t_start
        lateness = max(t_start - self._deadline, self._carried_lateness)
        self._carried_lateness = 0.0
        dt = t_start - self._last_t if self.stats.cycles else self.period
        self._last_t = t_start
        io_s = 0.0
        fault = chain.timing_fault(lateness)
        if lateness > self.period:
            self.stats.late_cycles += 1

        # 1. read
        state = self.hw.state
        link_ok = self.link.connected and self._connect_thread is None
        t_io = t_read = t_start
        if not link_ok:
            # a write that failed last cycle names its cause (LINK_TIMEOUT on a frozen PLC), else the link is down
            fault = fault or self._write_fault or FaultCode.LINK_DOWN
            self._write_fault = FaultCode.NONE
            self._maybe_reconnect(t_start)
        else:
            t_io = clock.now()
            try:
                state = self.hw.read()
            except LinkError as exc:
                link_ok = False
                fault = _link_fault(exc)
                self._on_link_lost(t_start, exc)
            except ValueError:
                fault = FaultCode.LINK_PROTOCOL
            t_read = clock.now()
            io_s += t_read - t_io

        # 2. chain: estimate → supervise → stage machine → controller (switching at the cycle boundary)
        res = chain.sense(state, t_start - self._t0, t_io, t_read, dt, link_ok, fault)
        if res.transitioned:
            self._on_transition(res)
        chain.act(state, dt, cmd)
        if chain.controller_error is not None:
            self.log.error(
                "controller_error", error=chain.controller_error, stage=res.stage.name,
                fault_code=int(chain.internal_fault),
            )
        cmd.stroke_count = self.stats.strokes

        # 3. write
        if link_ok:
            t_io = clock.now()
            try:
                self.hw.write(cmd)
            except LinkError as exc:
                self._write_fault = _link_fault(exc)
                self._on_link_lost(t_start, exc)
            io_s += clock.now() - t_io

        # 4. record
        self._record(t_start, res.stage, state, chain.speed_m_s, dt, io_s)
        if self.observer is not None:
            self.observer(self)

    # ------------------------------------------------------------------
    _stroke_done: tuple[int, int] | None = None
    _fault_trace: tuple[int, int, float, dict] | None = None  # (fault number, first record, t of the fault, facts)
    _connect_thread: threading.Thread | None = None
    _connect_error: BaseException | None = None
    _carried_lateness = 0.0
    _cycle_start = 0.0
    _write_fault: FaultCode = FaultCode.NONE

    def _record(self, t_start, stage, state, speed, dt, io_s) -> None:
        cmd = self.cmd
        compute = self.clock.now() - t_start - io_s
        # One structured-row assignment from a tuple: ~8x cheaper than 14 field writes.
        self.ring.write(
            (
                t_start - self._t0, int(stage), state.position_m, speed, self.chain.target_m_s, cmd.pump_rpm,
                cmd.valve_mA,
                state.main_pressure_Pa, state.fast_pressure_Pa, state.supply_pressure_Pa, dt, compute, io_s,
                cmd.fault_code,
            )
        )
        self._compute[self.stats.cycles % len(self._compute)] = compute
        self.stats.cycles += 1
        fd = self.feed
        if fd is not None:
            st = self.stats
            flags = (
                (feed.LINK_CONNECTED if self.link.connected else 0)
                | (feed.CONTROLLER_ACTIVE if cmd.controller_active else 0)
                | (feed.K_FA if cmd.k_fa else 0) | (feed.K_DT if cmd.k_dt else 0)
                | (feed.K_BL if cmd.k_bl else 0) | (feed.K_FR if cmd.k_fr else 0)
            )  # fmt: skip
            controller = 0 if not cmd.controller_active else (self._bl_kind if stage == Stage.BL else 1)
            fd.send_cycle(
                t_start, int(stage), flags, int(cmd.fault_code), controller, st.cycles, st.late_cycles, st.strokes,
                len(st.faults), self.writer.records_lost, self._config_sha256, t_start - self._t0, compute, io_s, dt,
                state.position_m, speed, self.chain.target_m_s, cmd.pump_rpm, cmd.valve_mA,
            )  # fmt: skip
        if self._stroke_done is not None:
            stroke, first = self._stroke_done
            self._stroke_done = None
            self.writer.stroke_done(stroke, first, self.ring.cursor)
        ft = self._fault_trace
        if ft is not None and t_start - self._t0 - ft[2] >= self.cfg.telemetry.fault_tail_s:
            self._hand_fault_trace()

    def _hand_fault_trace(self) -> None:
        """The pending fault's records, up to the last one committed, to the writer."""
        fault, first, _, facts = self._fault_trace
        self._fault_trace = None
        self.writer.fault_done(fault, first, self.ring.cursor, facts)

    def _start_fault_trace(self, res) -> None:
        """Open the trace of the fault just latched: from its stroke's start, or ``fault_history_s`` before it."""
        tc = self.cfg.telemetry
        if self._fault_trace is not None:  # a second fault inside the first one's tail: that one ends here
            self._hand_fault_trace()
        if not tc.fault_traces:
            return
        in_stroke = self._stroke_first >= 0
        if in_stroke:
            first = self._stroke_first
        else:
            first = max(0, self.ring.cursor - math.ceil(tc.fault_history_s / self.period))
        # never more than the ring holds once the tail is in (the writer would find it overwritten)
        tail = math.ceil(tc.fault_tail_s / self.period) + 1
        first = max(first, self.ring.cursor + tail - self.ring.capacity)
        t_fault = self._cycle_start - self._t0  # the trace's own time base (t_s of its records)
        facts = {
            "fault_code": int(res.fault_code),
            "fault_name": getattr(res.fault_code, "name", str(res.fault_code)),
            "cause": res.cause,
            "stage_before": res.source.name,
            "stroke_in_progress": in_stroke,
            "t_fault_s": round(t_fault, 4),
        }
        self._fault_trace = (len(self.stats.faults), first, t_fault, facts)

    def _on_transition(self, res) -> None:
        self.stats.transitions += 1
        src, dst = res.source, res.stage
        if dst == Stage.FA:
            if self._fault_trace is not None:  # reset and a new stroke inside the tail: the tail ends here
                self._hand_fault_trace()
            self._stroke_first = self.ring.cursor
        elif dst == Stage.IDLE and src == Stage.FR and self._stroke_first >= 0:
            self.stats.strokes += 1
            # The landing cycle is recorded at the end of this cycle: hand the
            # span to the writer only once that record is committed.
            self._stroke_done = (self.stats.strokes, self._stroke_first)
            self._stroke_first = -1
            self._log_learning(self.controller.end_stroke(completed=True))
            if self._pending_config is not None:
                self._reload_now()
            # Between strokes: young-generation collection only, never mid-stroke.
            gc.collect(0)
        elif dst in (Stage.FAULT, Stage.HALT):
            if self._stroke_first >= 0:
                self._log_learning(self.controller.end_stroke(completed=False))
            self.stats.faults.append((self.inputs.t_s, int(res.fault_code), res.cause))
            self._start_fault_trace(res)
            self._stroke_first = -1
            if self.feed is not None:
                self.feed.send_fault(self.clock.now(), int(res.fault_code), len(self.stats.faults), self.inputs.t_s,
                                     res.cause)  # fmt: skip
        elif dst == Stage.IDLE and self._pending_config is not None:
            self._reload_now()
        self.log.info(
            "stage_transition",
            source=src.name,
            target=dst.name,
            cause=res.cause,
            fault_code=int(res.fault_code),
            position_mm=round(self.inputs.position_m * 1e3, 3),
            speed_mm_s=round(self.inputs.speed_m_s * 1e3, 2),
        )

    def _log_learning(self, summary: dict | None) -> None:
        if summary is not None:
            self.log.info("learning_update", **summary)

    def _reload_now(self) -> None:
        cfg, self._pending_config = self._pending_config, None
        speed, pos = self.estimator.speed_m_s, self.estimator.position_m
        self.cfg = cfg
        self.chain.configure(cfg, self.period)
        self._set_watchdog()
        self._set_feed()
        self.estimator.reset(pos, speed)
        self.log.info("config_applied", at="IDLE")

    # ------------------------------------------------------------------
    # link supervision (between cycles)
    # ------------------------------------------------------------------
    def _connect(self, first: bool = False) -> bool:
        """Connect in this thread (start-up, and links whose connect cannot block)."""
        try:
            self.link.connect()
        except LinkError as exc:
            self.log.warning("plc_connect_failed", error=str(exc), first=first)
            return False
        return self._after_connect(first)

    def _after_connect(self, first: bool) -> bool:
        self.supervisor.reset()
        self.log.info("plc_connected", first=first)
        try:
            # A PLC of another layout version is refused before anything is written to it (its
            # pc_to_plc may mean something else): LayoutVersionError ends the run, naming both.
            self.hw.read()
            # Whatever was there before: the PLC sees a safe block first.
            self.cmd.make_safe(self.machine.fault_code)
            self.hw.write(self.cmd)
            if self.link_timing is None and self.cfg.loop.link_probe_exchanges:
                self._fit_rate(self._measure_link(self.cfg.loop.link_probe_exchanges))
            t_request = self.clock.now()
            state = self.hw.read()
            self.chain.start_sampling(state, t_request, self.clock.now())
        except LayoutVersionError as exc:
            self.link.close()
            self.log.error("plc_layout_refused", error=str(exc))
            raise
        except (LinkError, ValueError) as exc:  # ValueError: a block of the wrong size
            self.link.close()
            self.log.warning("plc_first_exchange_failed", error=str(exc))
            return False
        return True

    def _measure_link(self, n: int) -> LinkTiming:
        """``n`` safe-block writes, each followed by a read, timed one by one (before the first cycle)."""
        clock, hw, cmd = self.clock, self.hw, self.cmd
        write_s, read_s = [], []
        for _ in range(n):
            t0 = clock.now()
            hw.write(cmd)
            t1 = clock.now()
            hw.read()
            read_s.append(clock.now() - t1)
            write_s.append(t1 - t0)
        return LinkTiming(tuple(read_s), tuple(write_s))

    def _fit_rate(self, timing: LinkTiming) -> None:
        """The loop rate for the measured link: 'auto' picks it, a number must fit (else LinkRateError)."""
        lc = self.cfg.loop
        fit = {"compute_s": lc.compute_budget_s, "overrun_cycles": self.cfg.supervision.overrun_cycles}
        fastest = fastest_rate_hz(
            timing, margin=lc.rate_margin, **fit, max_hz=lc.rate_max_hz, tick_s=self.cfg.plc.heartbeat_period_s
        )
        self.link_timing = timing
        # the estimator predicts to when a command acts: a write's typical delay is part of it
        self.log.info("plc_link_measured", fastest_rate_hz=round(fastest, 3), **timing.summary())
        if lc.rate_hz == "auto":
            self.period = 1.0 / fastest
            self.log.info("loop_rate_chosen", rate_hz=round(fastest, 3))
        else:
            check_rate(lc.rate_hz, timing, **fit, fastest_hz=fastest)
        # before the first cycle (nothing has run on the provisional period yet): what depends on the
        # period and the link's delays is built for them; the estimator predicts to when a command acts
        self.chain.fit_link(
            self.period, timing.write_p50_s if timing.write_s else 0.0, timing.read_p50_s if timing.read_s else 0.0
        )
        if self.cfg.loop.gc_freeze:
            # what fit_link rebuilt (and the garbage it left) joins the frozen start-up heap: no collection
            # of it at the first landing (gc.freeze moves lists, it does not collect)
            gc.freeze()
        self._set_watchdog()
        self.log.info("pc_watchdog_requested", watchdog_ms=round(self.hw.watchdog_s * 1e3, 3))

    def _set_feed(self) -> None:
        """Open, re-target or close the feed to fbpress opcua for the config in force (start-up, reload at IDLE)."""
        oc = self.cfg.opcua
        self._config_sha256 = config_digest(self.cfg)
        self._bl_kind = 2 if self.cfg.bl_controller == "fuzzy" else 1
        want = oc.channel if oc.feed else None
        have = None if self.feed is None else self.feed.path
        if want is not None and str(want) == have:
            return
        for old in (self.feed, self.summary_feed):
            if old is not None:
                old.close()
        self.feed = self.summary_feed = None
        if want is not None:
            # two sockets: the loop's and the writer thread's never share one (no lock on the hot path)
            self.feed, self.summary_feed = feed.FeedSender(want), feed.FeedSender(want)

    def _publish(self, summary: dict) -> None:
        """The writer thread: a stroke's summary to fbpress opcua (non-blocking, like every feed send)."""
        sf = self.summary_feed
        if sf is not None:
            sf.send_summary(self.clock.now(), summary)

    def _set_watchdog(self) -> None:
        """The PLC's PC watchdog for the period and link in force (a write may take the I/O timeout until measured)."""
        t = self.link_timing
        self.hw.watchdog_s = pc_watchdog_s(
            self.period,
            overrun_cycles=self.cfg.supervision.overrun_cycles,
            write_p99_s=self.cfg.plc.io_timeout_s if t is None else t.write_p99_s,
            plc_tick_s=self.cfg.plc.heartbeat_period_s,
        )

    def _on_link_lost(self, t: float, exc: LinkError) -> None:
        self.link.close()
        self.log.error("plc_link_lost", error=str(exc), kind=type(exc).__name__)
        # one attempt at once (a dropped connection to a live PLC is back within a cycle or two, and the PLC
        # gets the safe block that much sooner), then the doubling back-off
        self._next_reconnect = t
        self._backoff = self.cfg.plc.reconnect_initial_s

    def _maybe_reconnect(self, t: float) -> None:
        """Reconnect between cycles with doubling back-off.

        A link whose ``connect`` can block (S7: up to ``connect_timeout_s``
        against a half-open PLC) is connected from a helper thread, so the
        loop keeps its rate — and its watchdog pings — meanwhile; the link is
        handed back to the loop only once that thread has finished.
        """
        th = self._connect_thread
        if th is not None:
            if th.is_alive():
                return
            self._connect_thread = None
            ok = self._connect_error is None and self._after_connect(False)
            if self._connect_error is not None:
                self.log.warning("plc_connect_failed", error=str(self._connect_error), first=False)
        elif t < self._next_reconnect:
            return
        elif getattr(self.link, "connect_may_block", False):
            self._connect_error = None
            self._connect_thread = threading.Thread(target=self._connect_in_thread, name="fbpress-connect", daemon=True)
            self._connect_thread.start()
            return
        else:
            ok = self._connect()
        if ok:
            self.stats.reconnects += 1
            self._backoff = self.cfg.plc.reconnect_initial_s
        else:
            self._backoff = min(self._backoff * 2.0, self.cfg.plc.reconnect_max_s)
        self._next_reconnect = self.clock.now() + self._backoff

    def _connect_in_thread(self) -> None:
        try:
            self.link.connect()
        except LinkError as exc:
            self._connect_error = exc
        except Exception as exc:  # never let the helper thread die silently
            self._connect_error = exc

    # ------------------------------------------------------------------
    def _realtime_setup(self) -> None:
        lc = self.cfg.loop
        sys.setswitchinterval(lc.switch_interval_s)
        if lc.cpu_affinity:
            try:
                os.sched_setaffinity(0, lc.cpu_affinity)
            except (OSError, AttributeError) as exc:
                self.log.warning("cpu_affinity_not_set", error=str(exc))
        if lc.sched_fifo:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(lc.sched_priority))
            except (OSError, AttributeError) as exc:
                self.log.warning("sched_fifo_not_set", error=str(exc))
        if lc.lock_memory:
            try:
                import ctypes

                libc = ctypes.CDLL("libc.so.6", use_errno=True)
                if libc.mlockall(3) != 0:  # MCL_CURRENT | MCL_FUTURE
                    raise OSError(ctypes.get_errno(), "mlockall failed")
            except OSError as exc:
                self.log.warning("mlockall_failed", error=str(exc))

    def _shutdown(self) -> None:
        """Safe outputs, then disconnect; flush the writer."""
        self.cmd.make_safe(FaultCode.SHUTDOWN)
        if self._connect_thread is not None:
            self._connect_thread.join(self.cfg.plc.connect_timeout_s + 1.0)
            self._connect_thread = None
        if self.link.connected:
            try:
                self.hw.write(self.cmd)
            except LinkError as exc:
                self.log.error("safe_output_on_shutdown_failed", error=str(exc))
        self.link.close()
        if self._fault_trace is not None:  # stopped inside a fault's tail: what there is of it
            self._hand_fault_trace()
        self.writer.close()
        fd = {}
        if self.feed is not None:
            f, s = self.feed, self.summary_feed
            fd = {"feed_sent": f.sent + s.sent, "feed_dropped": f.dropped + s.dropped,
                  "feed_unconnected": f.unconnected + s.unconnected, "feed_errors": f.errors + s.errors}  # fmt: skip
            f.close()
            s.close()
        self.log.info(
            "loop_stopped",
            cycles=self.stats.cycles,
            strokes=self.stats.strokes,
            late_cycles=self.stats.late_cycles,
            records_lost=self.writer.records_lost,
            **fd,
        )

    def _summarize(self, rec: np.ndarray) -> dict:
        from fbpress.runtime.telemetry.stroke_summary import summarize_stroke

        return summarize_stroke(rec, self.chain.profile, main_area_m2=self.cfg.control.actuators.main_cylinder_area_m2)
