"""Real-time soft-PLC over S7: in a thread (RealtimeSim) and as ``fbpress sim serve`` in a subprocess.

These assert behaviour (heartbeat advances, faults act on the server, the
watchdog trips over S7), waiting on conditions with generous deadlines; speed
and clock-drift figures are measured by ``benchmarks/realtime_clock.py``, not here.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fbpress.hil_sim.realtime import RealtimeSim, SoftPlcProcess
from fbpress.runtime.plc.layout import PC_TO_PLC, PcToPlc, PlcToPc, decode_plc_to_pc, encode_pc_to_plc
from fbpress.runtime.plc.link import LinkError
from fbpress.runtime.plc.s7link import S7Link

pytestmark = pytest.mark.realtime


def wait_for(cond, timeout_s: float = 5.0, what: str = "condition"):
    """Poll ``cond`` until it returns a truthy value; fail after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = cond()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


def _link(host: str, port: int) -> S7Link:
    link = S7Link(host, port, io_timeout_s=0.2, connect_timeout_s=2.0)
    link.connect()
    return link


def _report(link: S7Link) -> PlcToPc:
    return decode_plc_to_pc(link.read_block(), PlcToPc())


def _try_read(link: S7Link) -> bool:
    try:
        if not link.connected:
            link.connect()
        link.read_block()
        return True
    except LinkError:
        return False


def _fails(link: S7Link) -> bool:
    try:
        link.read_block()
        return False
    except LinkError:
        return True


def test_thread_sim_serves_a_running_plc(soft_plc_thread):
    host, port, sim = soft_plc_thread
    link = _link(host, port)
    first = _report(link).plc_heartbeat
    wait_for(lambda: _report(link).plc_heartbeat > first + 20, what="plc_heartbeat to advance")
    rep = _report(link)
    assert rep.auto_mode and rep.cycle_start  # sim serve defaults
    st = sim.status()
    assert st["t_s"] > 0 and st["wakes"] > 0 and st["runner_error"] is None
    assert st["server"]["read"] >= 2
    link.close()


def test_thread_sim_watchdog_trips_over_s7_when_the_pc_stops(soft_plc_thread):
    host, port, sim = soft_plc_thread
    link = _link(host, port)
    cmd = PcToPlc(controller_active=True, pump_speed_rpm=0.0)
    buf = bytearray(PC_TO_PLC.size)
    for _ in range(20):
        cmd.pc_heartbeat += 1
        encode_pc_to_plc(cmd, buf)
        link.write_block(buf)
        time.sleep(0.005)
    wait_for(lambda: sim.plc.pc_alive, what="the PLC to see the PC alive")
    assert not _report(link).pc_watchdog_tripped
    # The PC stops writing: the PLC must trip on its own.
    wait_for(lambda: _report(link).pc_watchdog_tripped, what="pc_watchdog_tripped")
    assert not sim.plc.outputs_live
    sim.pulse_reset(0.02)
    wait_for(lambda: not _report(link).pc_watchdog_tripped, what="reset to clear the latch")
    link.close()


def test_thread_sim_freeze_then_thaw(soft_plc_thread):
    host, port, sim = soft_plc_thread
    link = _link(host, port)
    sim.inject("freeze")
    sim.wait_transport()
    wait_for(lambda: _fails(link), what="reads to time out on a frozen server")
    with pytest.raises(LinkError):  # the handshake is not answered either
        S7Link(host, port, io_timeout_s=0.2, connect_timeout_s=0.3).connect()
    sim.clear("freeze")
    wait_for(lambda: _try_read(link), what="reconnect after thaw")
    link.close()


def test_thread_sim_link_drop_and_restart(soft_plc_thread):
    host, port, sim = soft_plc_thread
    link = _link(host, port)
    sim.inject("link-drop")
    wait_for(lambda: _fails(link), what="the dropped link to fail")
    assert _try_read(link), "reconnects at once after a drop"
    sim.inject("restart", downtime_s=0.3)
    wait_for(lambda: not sim.server.running, what="the server to go down")
    assert not _try_read(link)
    wait_for(lambda: sim.server.running, what="the server to come back")
    assert sim.server.port == port
    wait_for(lambda: _try_read(link), what="reconnect on the same port")
    link.close()


def test_thread_sim_scenario_from_constructor_fires(fake_plant):
    with RealtimeSim(plant=fake_plant, scenario="estop:at_s=0.05") as sim:
        link = _link(sim.host, sim.port)
        wait_for(lambda: _report(link).estop, what="estop at 50 ms")
        assert _report(link).fault_latched
        link.close()


def test_subprocess_soft_plc_is_controllable(soft_plc):
    host, port, handle = soft_plc
    link = _link(host, port)
    first = _report(link).plc_heartbeat
    wait_for(lambda: _report(link).plc_heartbeat > first + 10, what="plc_heartbeat in the subprocess")
    handle.inject("estop")
    wait_for(lambda: _report(link).estop, what="injected estop")
    handle.clear("estop")
    wait_for(lambda: not _report(link).estop, what="estop cleared")
    assert _report(link).fault_latched
    handle.pulse_reset()
    wait_for(lambda: not _report(link).fault_latched, what="reset")
    handle.set_inputs(auto_mode=False)
    wait_for(lambda: not _report(link).auto_mode, what="auto_mode off")
    with pytest.raises(RuntimeError, match="unknown scenario"):
        handle.inject("wobble")
    st = handle.status()
    assert st["t_s"] > 0 and st["runner_error"] is None
    link.close()


def test_serve_refuses_a_bad_scenario_with_exit_code_2():
    r = subprocess.run(
        [sys.executable, "-m", "fbpress.runtime.cli", "sim", "serve", "--port", "0", "--scenario", "spike:magnitude=3"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "magnitude" in r.stderr


def test_serve_refuses_a_port_in_use(s7_server):
    r = subprocess.run(
        [sys.executable, "-m", "fbpress.runtime.cli", "sim", "serve", "--port", str(s7_server.port), "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=60,
        stdin=subprocess.DEVNULL,
    )
    assert r.returncode == 2
    assert "already in use" in r.stderr


def test_serve_stops_cleanly_on_sigterm():
    proc = SoftPlcProcess.start("--control", "none")
    t0 = time.monotonic()
    proc.proc.terminate()
    assert proc.proc.wait(timeout=10) == 0
    assert time.monotonic() - t0 < 10
    assert "realtime_sim_stopped" in proc.log_text()


def test_thread_sim_serves_configured_db_numbers(fake_plant):
    from fbpress.hil_sim.plc import PlcConfig

    with RealtimeSim(plant=fake_plant, plc_config=PlcConfig(db_plc_to_pc=20, db_pc_to_plc=21)) as sim:
        link = S7Link(sim.host, sim.port, db_plc_to_pc=20, db_pc_to_plc=21, io_timeout_s=0.2)
        link.connect()
        link.write_block(bytes(PC_TO_PLC.size))
        assert _report(link).auto_mode
        link.close()
        with pytest.raises(LinkError):  # the layout's default DB numbers are not served
            S7Link(sim.host, sim.port, io_timeout_s=0.2).connect()


def test_subprocess_factory_passes_serve_options(soft_plc_factory):
    host, port, _handle = soft_plc_factory("--scenario", "estop:at_s=0.05", "--no-auto")
    link = _link(host, port)
    wait_for(lambda: _report(link).estop, what="scenario estop from the command line")
    rep = _report(link)
    assert not rep.auto_mode and not rep.cycle_start
    link.close()


def test_the_soft_plc_records_each_stall_of_its_own_process_on_the_monotonic_clock(soft_plc_factory):
    # a stall we cause: SIGSTOP of the soft-PLC's process; the plant stands still from the stop at the latest
    # and has caught up only after the continue, so its recorded stall spans both and is at least that late
    _host, _port, handle = soft_plc_factory()
    wait_for(lambda: handle.status()["t_s"] > 0.2, what="the soft-PLC running")
    pid = handle.proc.pid
    os.kill(pid, signal.SIGSTOP)
    wait_for(lambda: Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] == "T", what="stopped")
    t_stop = time.monotonic()  # the process is stopped by now
    time.sleep(0.3)
    t_cont = time.monotonic()  # and still stopped then
    os.kill(pid, signal.SIGCONT)
    # its runner sees the stall at its first wake after the continue and records it once it has caught up,
    # before its next wake; its status answers may come before either
    seen = wait_for(lambda: (st := handle.status())["max_lag_s"] >= t_cont - t_stop and st, what="the stall")
    wait_for(lambda: handle.status()["wakes"] > seen["wakes"], what="the wake after its catch-up")
    final = handle.stop()
    spans = [e for e in final["lag_episodes"] if e[0] <= t_stop and e[1] >= t_cont]
    assert len(spans) == 1, final["lag_episodes"]
    assert spans[0][2] >= t_cont - t_stop - 1e-3
    assert final["lag_episodes_total"] == len(final["lag_episodes"])
