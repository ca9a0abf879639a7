"""Shared fixtures: a free TCP port, a bare S7 server with the layout's DBs, and a real-time soft-PLC.

Everything binds 127.0.0.1 and picks its own port, so tests run in parallel with
each other (and with other engineers' runs on this machine) and need no PLC or
network.  Imports of ``hil_sim`` are inside the fixtures: the runtime's own tests
do not pay for them.

Fixtures
--------
free_port
    A TCP port that was free a moment ago (prefer binding port 0 where you can).
s7_server
    :class:`fbpress.hil_sim.s7server.SoftPlcServer` serving the two layout DBs as plain
    byte arrays (no plant, no scan): protocol tests and link tests.
soft_plc
    The whole soft-PLC (plant + PLC scan + S7 server) in real time, in a
    subprocess (``fbpress sim serve``): yields ``(host, port, handle)`` where
    ``handle`` offers ``inject(name, **params)``, ``clear(name=None)``,
    ``set_inputs(**bits)``, ``pulse_reset()``, ``status()``.
soft_plc_factory
    ``start(*serve_args) -> (host, port, handle)`` for a subprocess soft-PLC with
    ``fbpress sim serve`` options (``"--scenario", "freeze:at_s=2"``, ``"--part", FILE``,
    ``"--watchdog", "0.2"`` ...); every one started is stopped at teardown.
soft_plc_thread
    The same in this process (a thread): yields ``(host, port, sim)`` with
    ``sim`` a :class:`fbpress.hil_sim.realtime.RealtimeSim` (same control methods, and
    direct access to ``sim.plant`` / ``sim.plc``).  Shares the GIL with the test.
armed_loop
    ``armed_loop(sim, cfg=None) -> ControlLoop``: the runtime (default config, traces under the
    test's tmp_path) on a :class:`fbpress.hil_sim.lockstep.LockstepSim`, started and armed by a
    ``cycle_start`` edge: the next ticks start a stroke.

Every test is also checked not to leave the default trace directory (``fbpress-data``) in the
working directory: a loop that faults writes a fault trace, and a test must point it at tmp_path.
"""

from __future__ import annotations

import socket
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest


@pytest.fixture(autouse=True)
def _no_traces_in_the_working_directory() -> Iterator[None]:
    default = Path("fbpress-data")  # telemetry.data_dir's default, relative to where pytest runs
    there = default.exists()
    yield
    assert there or not default.exists(), "the test wrote traces to ./fbpress-data: set telemetry.data_dir"


def find_free_port(host: str = "127.0.0.1") -> int:
    """A port nobody was bound to a moment ago (there is a race: prefer port 0 where possible)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


@pytest.fixture
def free_port() -> int:
    return find_free_port()


@dataclass
class ServedDbs:
    """What the ``s7_server`` fixture yields."""

    host: str
    port: int
    server: object  # fbpress.hil_sim.s7server.SoftPlcServer
    plc_to_pc: bytearray
    pc_to_plc: bytearray
    lock_plc_to_pc: threading.Lock
    lock_pc_to_plc: threading.Lock


@pytest.fixture
def s7_server() -> Iterator[ServedDbs]:
    from fbpress.hil_sim.s7server import SoftPlcServer
    from fbpress.runtime.plc.layout import PC_TO_PLC, PLC_TO_PC, blank_plc_to_pc

    srv = SoftPlcServer()
    dbs = ServedDbs(
        "127.0.0.1",
        0,
        srv,
        blank_plc_to_pc(),
        bytearray(PC_TO_PLC.size),
        threading.Lock(),
        threading.Lock(),
    )
    srv.register_db(PLC_TO_PC.db, dbs.plc_to_pc, dbs.lock_plc_to_pc)
    srv.register_db(PC_TO_PLC.db, dbs.pc_to_plc, dbs.lock_pc_to_plc)
    dbs.port = srv.start(0)
    try:
        yield dbs
    finally:
        srv.stop()


@pytest.fixture
def soft_plc() -> Iterator[tuple[str, int, object]]:
    from fbpress.hil_sim.realtime import SoftPlcProcess

    proc = SoftPlcProcess.start()
    try:
        yield proc.host, proc.port, proc
    finally:
        proc.stop()


@pytest.fixture
def soft_plc_factory():
    from fbpress.hil_sim.realtime import SoftPlcProcess

    started: list = []

    def start(*serve_args: str) -> tuple[str, int, object]:
        proc = SoftPlcProcess.start(*serve_args)
        started.append(proc)
        return proc.host, proc.port, proc

    try:
        yield start
    finally:
        for proc in started:
            proc.stop()


@pytest.fixture
def soft_plc_thread() -> Iterator[tuple[str, int, object]]:
    from fbpress.hil_sim.realtime import RealtimeSim

    sim = RealtimeSim()
    sim.start()
    try:
        yield sim.host, sim.port, sim
    finally:
        sim.stop()


@pytest.fixture
def armed_loop(tmp_path):
    from fbpress.runtime.config import PressConfig
    from fbpress.runtime.loop import ControlLoop

    def make(sim, cfg=None):
        d = (cfg or PressConfig()).model_dump()
        d["telemetry"]["data_dir"] = str(tmp_path / "data")
        sim.set_inputs(cycle_start=False)
        loop = ControlLoop(PressConfig.model_validate(d), sim.link, sim.clock)
        loop.start()
        for _ in range(5):
            loop.tick()
        sim.set_inputs(cycle_start=True)  # the rising edge that arms the machine
        return loop

    return make
