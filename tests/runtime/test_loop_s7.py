"""The control loop over S7 against the soft-PLC in its own process, in real time: link faults.

Each test drives the loop cycle by cycle on the wall clock (``tick``) and
acts on the soft-PLC between cycles.  Times are measured on the loop's own
monotonic clock from the moment the fault is known to be in place (the
process is dead, the freeze is confirmed by the soft-PLC) to the first cycle
that reports the fault.
"""

from __future__ import annotations

import time

import pytest

from fbpress.runtime.clock import MonotonicClock
from fbpress.runtime.config import PressConfig
from fbpress.runtime.faults import FaultCode
from fbpress.runtime.loop import ControlLoop
from fbpress.runtime.plc.layout import PC_TO_PLC, PcToPlc, decode_pc_to_plc
from fbpress.runtime.plc.s7link import S7Link
from fbpress.runtime.stroke.stages import Stage

pytestmark = pytest.mark.realtime
S7_1200 = ("--s7-timing", "s7-1200")


def _loop(host, port, tmp_path) -> ControlLoop:
    d = PressConfig().model_dump()
    # the soft-PLC answers on S7-1200 timing (S7_1200 below): the loop runs at the rate the link carries,
    # with the s7-1200 preset's I/O time-out (its modelled communication stalls are not a lost link)
    d["loop"]["rate_hz"] = "auto"
    d["plc"].update(host=host, port=port, reconnect_initial_s=0.05, reconnect_max_s=0.2, io_timeout_s=0.08)
    d["telemetry"]["data_dir"] = str(tmp_path / "data")
    # CI machines are noisy: deadline overruns and a soft-PLC (a Python process) that stalls for tens of ms
    # (a stale heartbeat) are not what these tests are about; the link faults are
    d["supervision"]["overrun_cycles"] = 100
    d["supervision"]["stale_cycles"] = 100
    cfg = PressConfig.model_validate(d)
    p = cfg.plc
    link = S7Link(p.host, p.port, io_timeout_s=p.io_timeout_s, connect_timeout_s=p.connect_timeout_s)
    loop = ControlLoop(cfg, link, MonotonicClock())
    loop.start()
    return loop


def _ticks_for(loop: ControlLoop, seconds: float) -> None:
    end = loop.clock.now() + seconds
    while loop.clock.now() < end:
        loop.tick()


def _first_fault_time(loop: ControlLoop, max_s: float) -> float | None:
    end = loop.clock.now() + max_s
    while loop.clock.now() < end:
        t = loop.clock.now()
        loop.tick()
        if loop.machine.stage == Stage.FAULT:
            return t
    return None


def _read_pc_to_plc(host: str, port: int) -> PcToPlc:
    link = S7Link(host, port)
    link.connect()
    try:
        data = link._require().db_read(PC_TO_PLC.db, 0, PC_TO_PLC.size)
    finally:
        link.close()
    return decode_pc_to_plc(bytes(data), PcToPlc())


def test_killed_plc_is_detected_within_one_period(soft_plc_factory, tmp_path):
    host, port, proc = soft_plc_factory(*S7_1200)
    loop = _loop(host, port, tmp_path)
    try:
        _ticks_for(loop, 0.3)
        assert loop.link.connected and loop.machine.stage == Stage.IDLE, loop.stats.faults
        proc.proc.kill()
        proc.proc.wait()
        t_dead = loop.clock.now()
        t_fault = _first_fault_time(loop, 1.0)
        assert t_fault is not None
        assert loop.machine.fault_code == FaultCode.LINK_DOWN
        assert t_fault - t_dead <= loop.period + 1e-3, (t_fault - t_dead) * 1e3
    finally:
        loop.stop()


def test_frozen_plc_is_detected_within_three_periods_plus_timeout(soft_plc_factory, tmp_path):
    host, port, proc = soft_plc_factory(*S7_1200)
    loop = _loop(host, port, tmp_path)
    try:
        _ticks_for(loop, 0.3)
        proc.inject("freeze")
        while "freeze" not in proc.status()["faults"]:
            time.sleep(0.0005)
        t_frozen = loop.clock.now()
        t_fault = _first_fault_time(loop, 2.0)
        assert t_fault is not None
        assert loop.machine.fault_code == FaultCode.LINK_TIMEOUT
        bound = 3 * loop.period + loop.cfg.plc.io_timeout_s
        # the cycle that times out reports at its end: t_fault is its start
        assert t_fault - t_frozen <= bound, ((t_fault - t_frozen) * 1e3, bound * 1e3)
        # while frozen, every reconnect attempt is bounded too: the loop keeps cycling
        n = loop.stats.cycles
        _ticks_for(loop, 0.5)
        assert loop.stats.cycles - n > 0.5 * 0.5 / loop.period
        # thawed: reconnect, the PLC gets the safe block, and the press stays in FAULT
        proc.clear("freeze")
        _ticks_for(loop, 1.0)
        assert loop.link.connected and loop.machine.stage == Stage.FAULT
        cmd = _read_pc_to_plc(host, port)
        assert (cmd.pump_speed_rpm, cmd.valve_current_mA, cmd.controller_active) == (0.0, 0.0, False)
        assert cmd.fault_code == int(FaultCode.LINK_TIMEOUT)
    finally:
        loop.stop()


def test_restarted_plc_is_reconnected_within_2s_and_motion_waits_for_the_plc(soft_plc_factory, tmp_path):
    host, port, proc = soft_plc_factory(*S7_1200)
    loop = _loop(host, port, tmp_path)
    try:
        _ticks_for(loop, 0.3)
        n0 = loop.stats.reconnects
        proc.inject("restart", downtime_s=0.3)
        t_fault = _first_fault_time(loop, 2.0)
        assert t_fault is not None
        end = t_fault + 2.0 + 0.3
        while loop.stats.reconnects == n0 and loop.clock.now() < end:
            loop.tick()
        assert loop.stats.reconnects > n0, "not reconnected within 2 s of the server's return"
        # cycle_start is still high on the PLC; the runtime must not move by itself
        _ticks_for(loop, 1.0)
        assert loop.machine.stage == Stage.FAULT
        assert proc.status()["outputs_live"] is False
        # the PLC asks: reset, then a new cycle_start edge
        proc.pulse_reset(0.05)
        _ticks_for(loop, 0.3)
        assert loop.machine.stage == Stage.IDLE
        proc.set_inputs(cycle_start=False)
        _ticks_for(loop, 0.05)
        proc.set_inputs(cycle_start=True)
        _ticks_for(loop, 0.2)
        assert loop.machine.stage in (Stage.FA, Stage.DT), loop.stats.faults
    finally:
        loop.stop()
