"""The service around the loop: signals, systemd notification, live reload, safe outputs.

``fbpress run`` ends here.  SIGTERM/SIGINT stop the loop at the end of the
current cycle (which writes the safe output, then disconnects).  SIGHUP
re-reads the config file: a valid one is applied at the next IDLE, an invalid
one is logged with every error and the running config stays.  READY=1 is sent
once the PLC is connected and the safe block written; WATCHDOG=1 only from
the loop itself, so a hung loop stops pinging and systemd restarts it.
"""

from __future__ import annotations

import signal
import time

import structlog

from runtime import logs
from runtime.clock import MonotonicClock
from runtime.config import ConfigError, PressConfig, load_config
from runtime.faults import FaultCode
from runtime.hardware import PressCommand, PressHardware
from runtime.link import LinkError
from runtime.loop import ControlLoop
from runtime.s7link import S7Link
from runtime.sdnotify import Notifier


def make_link(cfg: PressConfig) -> S7Link:
    p = cfg.plc
    return S7Link(
        p.host, p.port, p.rack, p.slot, p.db_plc_to_pc, p.db_pc_to_plc,
        io_timeout_s=p.io_timeout_s, connect_timeout_s=p.connect_timeout_s,
    )


class _Watchdog:
    """Called by the loop after every cycle: watchdog pings and STATUS lines, rate-limited."""

    def __init__(self, notifier: Notifier) -> None:
        self.n = notifier
        self.interval = (notifier.watchdog_s or 0.0) / 2.0
        self._next_ping = 0.0
        self._next_status = 0.0
        self.ready_sent = False

    def __call__(self, loop: ControlLoop) -> None:
        now = loop.clock.now()
        if not self.ready_sent and loop.link.connected:
            self.ready_sent = self.n.notify("READY=1")
        if self.interval and now >= self._next_ping:
            self.n.notify("WATCHDOG=1")
            self._next_ping = now + self.interval
        if now >= self._next_status:
            st = loop.machine.stage
            self.n.notify(f"STATUS=stage {st.name}, strokes {loop.stats.strokes}, fault {int(loop.cmd.fault_code)}")
            self._next_status = now + 1.0


def run_service(
    cfg: PressConfig, config_path: str | None = None, strokes: int | None = None, duration_s: float | None = None
) -> int:
    """Run the controller against the configured PLC until stopped."""
    logs.configure(cfg.logging.format, cfg.logging.level)
    log = structlog.get_logger("fbpress.service")
    notifier = Notifier()
    watchdog = _Watchdog(notifier) if notifier.enabled else None
    loop = ControlLoop(cfg, make_link(cfg), MonotonicClock(), observer=watchdog)

    def on_stop(signum, _frame):
        log.info("stop_requested", signal=signal.Signals(signum).name)
        loop.request_stop()

    def on_hup(_signum, _frame):
        if config_path is None:
            log.warning("reload_ignored", reason="running on built-in defaults, no file to re-read")
            return
        notifier.notify(f"RELOADING=1\nMONOTONIC_USEC={int(time.monotonic() * 1e6)}")
        try:
            new = load_config(config_path)
        except ConfigError as exc:
            log.error("reload_rejected", file=config_path, errors=exc.errors)
        else:
            loop.request_reload(new)
            log.info("reload_accepted", file=config_path, applied="at next IDLE")
        notifier.notify("READY=1")

    signal.signal(signal.SIGTERM, on_stop)
    signal.signal(signal.SIGINT, on_stop)
    signal.signal(signal.SIGHUP, on_hup)
    log.info("service_starting", plc=f"{cfg.plc.host}:{cfg.plc.port}", rate_hz=cfg.loop.rate_hz)
    try:
        stats = loop.run(strokes=strokes, duration_s=duration_s)
    finally:
        notifier.notify("STOPPING=1")
        notifier.close()
    log.info("service_stopped", strokes=stats.strokes, faults=len(stats.faults), late_cycles=stats.late_cycles)
    return 0


def write_safe_outputs(cfg: PressConfig) -> int:
    """Connect, write the safe output block once, disconnect (systemd ``ExecStopPost=``).

    Returns 0 when the block landed, 1 when the PLC could not be reached (the
    PLC's own heartbeat watchdog is then the backstop).
    """
    logs.configure(cfg.logging.format, cfg.logging.level)
    log = structlog.get_logger("fbpress.safe_outputs")
    link = make_link(cfg)
    try:
        link.connect()
        hw = PressHardware(link)
        state = hw.read()
        hw.pc_heartbeat = 0
        cmd = PressCommand()
        cmd.make_safe(FaultCode.SHUTDOWN)
        hw.write(cmd)
        log.info("safe_outputs_written", plc=f"{cfg.plc.host}:{cfg.plc.port}", plc_heartbeat=state.plc_heartbeat)
        return 0
    except LinkError as exc:
        log.error("safe_outputs_not_written", error=str(exc))
        return 1
    finally:
        link.close()
