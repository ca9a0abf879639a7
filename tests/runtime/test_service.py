"""The service under a fake systemd: READY/WATCHDOG/STATUS/STOPPING, safe outputs on stop, live reload.

The plant is a kinematic stand-in (slide speed = the actuator command through
the controller's own feed-forward model), so these tests depend on the
service's behaviour, not on how well the loop is tuned.  Three kinds:

* ``fbpress run`` / ``fbpress safe-outputs`` as subprocesses against a
  real-time soft-PLC on a free loopback port, with ``$NOTIFY_SOCKET`` pointing
  at a socket this test reads (what systemd would see);
* the :class:`~fbpress.runtime.service.Service` in this process on the lockstep
  soft-PLC, where a test hook can hang the loop or send SIGHUP at an exact
  point of a stroke;
* the reload checks on their own.
"""

from __future__ import annotations

import gc
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import structlog
import tomlkit
from structlog.testing import capture_logs

from fbpress.hil_sim.lockstep import LockstepSim
from fbpress.hil_sim.plc import PlcConfig
from fbpress.runtime.config import PressConfig, defaults_toml, load_config
from fbpress.runtime.faults import FaultCode
from fbpress.runtime.plc.layout import PcToPlc, decode_pc_to_plc
from fbpress.runtime.sdnotify import Notifier
from fbpress.runtime.service import (
    LIVE_SECTIONS,
    RESTART_ONLY_SECTIONS,
    Service,
    check_reload,
    config_changes,
    write_safe_block,
)
from fbpress.runtime.stroke.stages import MOTION_STAGES, Stage

REPO = Path(__file__).resolve().parents[2]


# ----------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------
class KinematicPlant:
    """Slide speed = pump flow / fast-cylinder area, or YB1 current on the 12.8 mA = 10 mm/s line; a stop at BDC.

    It matches the phased controller's feed-forward exactly, so strokes
    complete whatever the PID gains are; 1 µm sensor noise keeps the
    stuck-sensor check quiet while the slide rests on BDC.
    """

    P = 1
    pump_max_rpm = 2500.0

    def __init__(self, dt: float = 1e-4, seed: int = 0) -> None:
        self.dt = dt
        self.m_s_per_rpm = 1e-4 / 60.0 / 0.0245
        self.m_s_per_mA = 0.01 / 12.8
        self.rng = np.random.default_rng(seed)
        self.reset()

    def zero_inputs(self) -> SimpleNamespace:
        return SimpleNamespace(
            pump_rpm_cmd=np.zeros(1),
            valve_mA=np.zeros(1),
            prefill_open=np.ones(1, dtype=bool),
            decompress_open=np.zeros(1, dtype=bool),
            eject_enable=np.zeros(1, dtype=bool),
            forces_cmd=np.ones(1),
        )

    def reset(self) -> None:
        self.t = 0.0
        self.x = np.zeros(1)
        self.v = np.zeros(1)
        self.p_m = np.zeros(1)
        self.p_f = np.zeros(1)
        self.p_s = np.full(1, 35e5)
        self.source_stage = np.ones(1, dtype=int)
        self.slug_force_N = np.zeros(1)

    def step(self, u, n: int = 1) -> None:
        v = float(u.pump_rpm_cmd[0]) * self.m_s_per_rpm + float(u.valve_mA[0]) * self.m_s_per_mA
        x = self.x[0] + v * n * self.dt
        if x <= 0.0:
            x, v = 0.0, 0.0
        self.x[0], self.v[0] = x, v
        self.t += n * self.dt

    def sensor_position_m(self) -> np.ndarray:
        return self.x + self.rng.normal(0.0, 1e-6, 1)


class FakeSystemd:
    """The receiving end of ``$NOTIFY_SOCKET`` (an abstract socket): every datagram, with its arrival time."""

    def __init__(self) -> None:
        self.name = f"fbpress-test-{uuid.uuid4().hex}"
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind("\0" + self.name)
        self.sock.settimeout(0.05)
        self.messages: list[tuple[float, str]] = []
        self._cond = threading.Condition()
        self._stop = False
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @property
    def env(self) -> dict[str, str]:
        return {"NOTIFY_SOCKET": "@" + self.name}

    def _run(self) -> None:
        while not self._stop:
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            with self._cond:
                self.messages.append((time.monotonic(), data.decode()))
                self._cond.notify_all()

    def wait_for(self, pred, timeout_s: float, what: str = "", *, fail: bool = True):
        """Wait until ``pred(messages)`` is truthy and return it; on time-out fail (or return None)."""
        with self._cond:
            ok = self._cond.wait_for(lambda: pred(self.messages), timeout_s)
            if ok:
                return pred(self.messages)
        if fail:
            raise AssertionError(f"timed out waiting for {what}; got {[m for _, m in self.messages][-12:]}")
        return None

    def index(self, text: str, start: int = 0) -> int | None:
        """Index of the first message at or after ``start`` with ``text`` as one of its lines."""
        for i in range(start, len(self.messages)):
            if text in self.messages[i][1].splitlines():
                return i
        return None

    def lines(self, start: int = 0, end: int | None = None) -> list[str]:
        with self._cond:
            return [line for _, m in self.messages[start:end] for line in m.splitlines()]

    def close(self) -> None:
        self._stop = True
        self._thread.join(2.0)
        self.sock.close()


def count_line(text: str, start: int = 0):
    return lambda msgs: sum(text in m.splitlines() for _, m in msgs[start:])


def first_line(text: str, start: int = 0):
    return lambda msgs: next((i + 1 for i in range(start, len(msgs)) if text in msgs[i][1].splitlines()), None)


def wait_until(cond, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while True:
        value = cond()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.005)


def pc_block(sim) -> PcToPlc:
    """What the PC last wrote, read from the soft-PLC's own DB bytes."""
    with sim.plc.lock_pc_to_plc:
        raw = bytes(sim.plc.pc_to_plc)
    return decode_pc_to_plc(raw, PcToPlc())


def assert_safe(block: PcToPlc, code: FaultCode | None) -> None:
    assert block.pump_speed_rpm == 0.0 and block.valve_current_mA == 0.0
    assert not (block.k_fa or block.k_dt or block.k_bl or block.k_fr)
    assert not block.controller_active
    if code is not None:
        assert block.fault_code == int(code)


# Moderate gains, no derivative: with the kinematic plant every stroke completes
# at any loop rate, whatever the shipped (tuned) defaults are.
GAINS = {"FA": 3000.0, "DT": 3000.0, "BL": 100.0, "FR": 3000.0}
FA_KP_1, FA_KP_2 = GAINS["FA"], 4000.0


def write_config(path: Path, *, port: int = 102, fa_kp: float = FA_KP_1, edit=None) -> Path:
    """The full default config (``defaults_toml``) with the values these tests need; ``edit(doc)`` changes more."""
    doc = tomlkit.parse(defaults_toml())
    doc["plc"]["port"] = port
    doc["plc"]["io_timeout_s"] = 0.1
    doc["plc"]["connect_timeout_s"] = 0.2
    doc["loop"]["rate_hz"] = 100.0
    doc["loop"]["gc_freeze"] = False
    # Generous: the real-time soft-PLC shares this busy 2-core machine.
    doc["supervision"]["stale_cycles"] = 100
    doc["supervision"]["overrun_cycles"] = 100
    doc["telemetry"]["write_traces"] = False
    doc["telemetry"]["data_dir"] = str(path.parent / "strokes")
    for stage, kp in GAINS.items():
        doc["control"][stage]["gains"]["Kp"] = kp
        doc["control"][stage]["gains"]["Ki"] = 0.0
        doc["control"][stage]["gains"]["Kd"] = 0.0
    doc["control"]["FA"]["gains"]["Kp"] = fa_kp
    # The kinematic test plant is no press: motion supervision would judge P-only gains on it.
    for key in ("following_band_m_s", "overspeed_m_s"):
        for stage in doc["supervision"][key]:
            doc["supervision"][key][stage] = 5.0
    if edit is not None:
        edit(doc)
    path.write_text(tomlkit.dumps(doc), encoding="utf-8")
    return path


def spawn(args: list[str], tmp_path: Path, env: dict[str, str] | None = None) -> tuple[subprocess.Popen, Path]:
    err = tmp_path / f"stderr-{uuid.uuid4().hex[:6]}.log"
    proc = subprocess.Popen(
        [sys.executable, "-m", "fbpress.runtime.cli", *args],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=err.open("w"),
        env={**os.environ, **(env or {})},
        cwd=REPO,
    )
    return proc, err


@pytest.fixture
def process_state():
    """The loop sets the interpreter's switch interval and gc state: put them back for the next tests."""
    interval = sys.getswitchinterval()
    yield
    sys.setswitchinterval(interval)
    gc.enable()


@pytest.fixture(autouse=True)
def default_structlog():
    """structlog as shipped: another test's ``logs.configure`` (level filter, a closed stream) must not leak in."""
    saved = structlog.get_config()
    structlog.reset_defaults()
    yield
    structlog.configure(**saved)


# ----------------------------------------------------------------------
# fbpress run / safe-outputs against the real-time soft-PLC (subprocesses)
# ----------------------------------------------------------------------
@pytest.mark.realtime
def test_run_under_fake_systemd_ready_watchdog_status_reload_and_stop(tmp_path, free_port):
    from fbpress.hil_sim.realtime import RealtimeSim

    systemd = FakeSystemd()
    cfg = write_config(tmp_path / "press.toml", port=free_port)
    proc, err = spawn(["run", "--config", str(cfg)], tmp_path, {**systemd.env, "WATCHDOG_USEC": "1500000"})
    sim = None
    try:
        # No PLC yet: the loop cycles (pings, extends the start timeout) but is not READY.
        systemd.wait_for(count_line("WATCHDOG=1"), 30, "first WATCHDOG while the PLC is absent")
        systemd.wait_for(
            lambda m: sum(x.startswith("EXTEND_TIMEOUT_USEC=") for _, x in m) >= 2, 10, "start-timeout extensions"
        )
        assert systemd.index("READY=1") is None
        assert any("PLC unreachable" in line for line in systemd.lines() if line.startswith("STATUS="))

        sim = RealtimeSim(plant=KinematicPlant(), port=free_port, plc_config=PlcConfig(watchdog_timeout_s=1.0))
        sim.start()
        ready = systemd.wait_for(first_line("READY=1"), 20, "READY=1 after the PLC came up")
        block = pc_block(sim)
        assert block.pc_heartbeat > 0, "READY before the PC wrote to the PLC"
        # Inactive-safe; in FAULT LINK_DOWN, since the PLC was missing at start.
        assert_safe(block, None)
        assert block.stage == Stage.FAULT and block.fault_code == FaultCode.LINK_DOWN

        # Periodic pings from the running loop, never further apart than WatchdogSec.
        systemd.wait_for(lambda m: count_line("WATCHDOG=1", ready)(m) >= 3, 10, "3 WATCHDOG after READY")
        pings = [t for t, m in systemd.messages if "WATCHDOG=1" in m.splitlines()]
        assert max(np.diff(pings)) < 1.5
        status = systemd.wait_for(
            lambda m: next((x for _, x in m[ready:] if x.startswith("STATUS=") and "PLC connected" in x), None),
            5,
            "STATUS with the PLC connected",
        )
        assert status.startswith("STATUS=FAULT, fault 10 LINK_DOWN, strokes 0")

        # SIGHUP with a broken file: RELOADING=1 then READY=1 again, every error in the log, config kept.
        def broken(doc):
            doc["control"]["FA"]["gains"]["Kp"] = -1.0
            doc["loop"]["bogus"] = 1

        good = cfg.read_text()
        write_config(cfg, port=free_port, edit=broken)
        mark = len(systemd.messages)
        proc.send_signal(signal.SIGHUP)
        systemd.wait_for(first_line("RELOADING=1", mark), 10, "RELOADING=1")
        again = systemd.wait_for(first_line("READY=1", mark), 10, "READY=1 after the reload")
        assert "REJECTED (2 errors" in systemd.messages[again - 1][1]
        cfg.write_text(good)

        # Operator reset, a stroke (rising edge of cycle_start), and a stop while the PC commands motion.
        sim.pulse_reset(0.1)
        wait_until(lambda: pc_block(sim).stage == Stage.IDLE, 10, "the reset to clear the LINK_DOWN fault")
        sim.set_inputs(cycle_start=False)
        hb = pc_block(sim).pc_heartbeat
        wait_until(lambda: pc_block(sim).pc_heartbeat > hb + 5, 10, "the PC to see cycle_start off")
        sim.set_inputs(cycle_start=True)
        wait_until(lambda: pc_block(sim).controller_active, 10, "the stroke to start")
        mark = len(systemd.messages)
        proc.send_signal(signal.SIGTERM)
        systemd.wait_for(first_line("STOPPING=1", mark), 10, "STOPPING=1")
        assert proc.wait(15) == 0
        assert_safe(pc_block(sim), FaultCode.SHUTDOWN)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        if sim is not None:
            sim.stop()
        systemd.close()
    log = err.read_text()
    assert '"reload_rejected"' in log
    assert "control.FA.gains.Kp" in log and "loop.bogus: unknown key" in log


@pytest.mark.realtime
def test_safe_outputs_command_after_the_service_was_killed(tmp_path, free_port):
    from fbpress.hil_sim.realtime import RealtimeSim

    sim = RealtimeSim(
        plant=KinematicPlant(), port=free_port, plc_config=PlcConfig(watchdog_timeout_s=5.0, cycle_start=False)
    )
    sim.start()
    cfg = write_config(tmp_path / "press.toml", port=free_port)
    proc, _ = spawn(["run", "--config", str(cfg)], tmp_path)
    try:
        # cycling, past the link measurement of its first connection (a cycle_start edge during it is not seen)
        cycling = PressConfig().loop.link_probe_exchanges + 5
        wait_until(lambda: pc_block(sim).pc_heartbeat > cycling, 30, "the service to run")
        sim.set_inputs(cycle_start=True)
        wait_until(lambda: pc_block(sim).controller_active, 10, "the stroke to start")
        proc.kill()  # no handler runs: the PLC keeps the last, active block
        proc.wait()
        assert pc_block(sim).controller_active
        # What systemd's ExecStopPost= does, with the variables it sets.
        env = {"SERVICE_RESULT": "signal", "EXIT_CODE": "killed", "EXIT_STATUS": "KILL"}
        helper, err = spawn(["safe-outputs", "--config", str(cfg)], tmp_path, env)
        assert helper.wait(30) == 0
        assert_safe(pc_block(sim), FaultCode.SHUTDOWN)
        log = err.read_text()
        assert '"safe_outputs_written"' in log and '"service_result": "signal"' in log
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        sim.stop()


def test_safe_outputs_reports_an_unreachable_plc(free_port):
    cfg = load_config(None).model_copy(update={"plc": load_config(None).plc.model_copy(update={"port": free_port})})
    with capture_logs() as logs:
        t0 = time.monotonic()
        assert write_safe_block(cfg, attempts=2, retry_delay_s=0.0) == 1
    assert time.monotonic() - t0 < 2 * (cfg.plc.connect_timeout_s + 2 * cfg.plc.io_timeout_s) + 1.0
    events = [e["event"] for e in logs]
    assert events == ["safe_outputs_attempt_failed", "safe_outputs_attempt_failed", "safe_outputs_not_written"]
    with pytest.raises(ValueError, match="attempts"):
        write_safe_block(cfg, attempts=0)


# ----------------------------------------------------------------------
# the Service in-process on the lockstep soft-PLC
# ----------------------------------------------------------------------
def lockstep_service(tmp_path, *, notifier=None, observer=None, cycle_start=False, **cfg_kw):
    path = write_config(tmp_path / "press.toml", **cfg_kw)
    sim = LockstepSim(plant=KinematicPlant(), plc_config=PlcConfig(cycle_start=cycle_start))
    svc = Service(
        load_config(path), path, link=sim.link, clock=sim.clock, notifier=notifier or Notifier({}), observer=observer
    )
    return svc, sim, path


def test_a_hung_loop_stops_pinging_while_the_socket_stays_open(tmp_path, process_state):
    systemd = FakeSystemd()
    stall, release = threading.Event(), threading.Event()

    def hook(loop):
        if stall.is_set():
            stall.clear()
            # Markers through the service's own socket bracket the hang exactly.
            svc.notifier.notify("X-TEST=stalled")
            release.wait(30)
            svc.notifier.notify("X-TEST=released")

    svc, _sim, _ = lockstep_service(
        tmp_path, notifier=Notifier({**systemd.env, "WATCHDOG_USEC": "100000"}), observer=hook
    )
    runner = threading.Thread(target=svc.run, daemon=True)
    runner.start()
    try:
        ready = systemd.wait_for(first_line("READY=1"), 10, "READY=1")
        systemd.wait_for(lambda m: count_line("WATCHDOG=1", ready)(m) >= 3, 10, "pings of a healthy loop")
        stall.set()
        stalled = systemd.wait_for(first_line("X-TEST=stalled"), 10, "the hook to hang the loop")
        # Ten ping intervals: a loop that is alive would have pinged ten times.
        assert systemd.wait_for(first_line("WATCHDOG=1", stalled), 0.5, fail=False) is None
        assert svc.notifier.enabled
        release.set()
        released = systemd.wait_for(first_line("X-TEST=released", stalled), 10, "the hook to return")
        assert systemd.lines(stalled, released - 1) == [], "nothing may be sent while the loop hangs"
        systemd.wait_for(first_line("WATCHDOG=1", released), 5, "pings once the loop runs again")
    finally:
        release.set()
        svc.request_stop()
        runner.join(20)
        systemd.close()
    assert not runner.is_alive()
    assert "STOPPING=1" in systemd.lines()


def _record(log, loop):
    log.append((loop.stats.strokes, loop.machine.stage, loop.controller.controllers[Stage.FA].gains[0], loop.cfg))


@pytest.fixture
def handlers_restored():
    before = {s: signal.getsignal(s) for s in (signal.SIGHUP, signal.SIGTERM, signal.SIGINT)}
    yield
    for s, h in before.items():
        signal.signal(s, h)


def test_sighup_with_a_valid_file_changes_the_gains_at_the_next_stroke_not_mid_stroke(
    tmp_path, process_state, handlers_restored
):
    seen: list = []
    status_after_reload = []

    def hook(loop):
        _record(seen, loop)
        if loop.stats.cycles == 3:
            sim.set_inputs(cycle_start=True)
        if loop.machine.stage is Stage.BL and loop.stats.strokes == 0 and not status_after_reload:
            write_config(path, fa_kp=FA_KP_2)
            signal.raise_signal(signal.SIGHUP)
            assert svc.wait_reloads(1, 10)
            status_after_reload.append(svc.status_line())

    svc, sim, path = lockstep_service(tmp_path, observer=hook)
    cfg1 = svc.loop.cfg
    svc.install_signal_handlers()
    with capture_logs() as logs:
        stats = svc.run(strokes=2, duration_s=30)
    assert stats.strokes == 2, f"strokes did not complete: {stats.faults}"
    assert svc.reloads[-1].accepted and svc.reloads[-1].changed == ("control.FA.gains.Kp",)
    assert "new config waits for IDLE" in status_after_reload[0]
    first = [s for s in seen if s[0] == 0]
    second = [s for s in seen if s[0] == 1]
    reload_at = next(i for i, s in enumerate(first) if s[1] is Stage.BL)
    assert any(s[1] is Stage.FR for s in first[reload_at:]), "the reload must come before the end of stroke 1"
    assert {s[2] for s in first} == {FA_KP_1} and all(s[3] is cfg1 for s in first)
    assert {s[2] for s in second} == {FA_KP_2} and all(s[3] is not cfg1 for s in second)
    assert second[0][1] is Stage.IDLE and any(s[1] is Stage.FA for s in second)
    events = [e["event"] for e in logs]
    assert events.count("reload_accepted") == 1 and events.count("config_applied") == 1
    applied = next(e for e in logs if e["event"] == "reload_applied")
    assert applied["strokes"] == 1


def test_sighup_with_a_broken_file_changes_nothing_and_logs_every_error(tmp_path, process_state, handlers_restored):
    seen: list = []
    sent = []

    def broken(doc):
        doc["profile"]["fa_speed_m_s"] = "fast"
        doc["profile"]["no_such_key"] = 1

    def hook(loop):
        _record(seen, loop)
        if loop.stats.cycles == 3:
            sim.set_inputs(cycle_start=True)
        if loop.machine.stage is Stage.BL and not sent:
            sent.append(True)
            write_config(path, fa_kp=-5.0, edit=broken)
            signal.raise_signal(signal.SIGHUP)
            assert svc.wait_reloads(1, 10)

    svc, sim, path = lockstep_service(tmp_path, observer=hook)
    cfg1 = svc.loop.cfg
    svc.install_signal_handlers()
    with capture_logs() as logs:
        stats = svc.run(strokes=2, duration_s=30)
    assert stats.strokes == 2, f"strokes did not complete: {stats.faults}"
    result = svc.reloads[-1]
    assert not result.accepted
    keys = ("control.FA.gains.Kp", "profile.fa_speed_m_s", "profile.no_such_key")
    assert len(result.errors) == 3
    for key, line in zip(keys, sorted(result.errors), strict=True):
        assert line.startswith(f"{path}: {key}: ")
    assert all(s[3] is cfg1 and s[2] == FA_KP_1 for s in seen)
    assert any(s[0] == 1 and s[1] in MOTION_STAGES for s in seen), "the next stroke ran on the old config"
    rejected = [e for e in logs if e["event"] == "reload_rejected"]
    assert len(rejected) == 1 and sorted(rejected[0]["errors"]) == sorted(result.errors)
    assert not any(e["event"] in ("config_applied", "reload_applied") for e in logs)


def test_sighup_while_idle_applies_before_the_next_stroke_starts(tmp_path, process_state, handlers_restored):
    seen: list = []

    def hook(loop):
        _record(seen, loop)
        if loop.stats.cycles == 2:
            write_config(path, fa_kp=FA_KP_2)
            signal.raise_signal(signal.SIGHUP)
            assert svc.wait_reloads(1, 10)
        if loop.stats.cycles == 10:
            sim.set_inputs(cycle_start=True)

    svc, sim, path = lockstep_service(tmp_path, observer=hook)
    svc.install_signal_handlers()
    stats = svc.run(strokes=1, duration_s=30)
    assert stats.strokes == 1, f"stroke did not complete: {stats.faults}"
    motion = [s for s in seen if s[1] in MOTION_STAGES]
    assert motion and {s[2] for s in motion} == {FA_KP_2}
    assert seen[2][2] == FA_KP_1  # the cycle that asked for the reload still ran on the old config


def test_reload_of_a_start_up_section_is_refused_as_a_whole(tmp_path):
    path = write_config(tmp_path / "press.toml")
    running = load_config(path)
    write_config(path, fa_kp=FA_KP_2, edit=lambda doc: doc["plc"].__setitem__("io_timeout_s", 0.05))
    new, result = check_reload(running, str(path))
    assert new is None and not result.accepted
    assert result.errors == (
        f"{path}: plc.io_timeout_s: changed from 0.1 to 0.05; [plc] is read at start-up only "
        "(restart the service to apply it)",
    )
    assert set(result.changed) == {"plc.io_timeout_s", "control.FA.gains.Kp"}


def test_reload_without_changes_or_without_a_file(tmp_path):
    path = write_config(tmp_path / "press.toml")
    running = load_config(path)
    new, result = check_reload(running, str(path))
    assert new is None and result.accepted and result.changed == () and result.errors == ()
    svc = Service(running, None, link=LockstepSim(plant=KinematicPlant()).link, notifier=Notifier({}))
    with capture_logs() as logs:
        result = svc.reload()
    assert not result.accepted and "built-in defaults" in result.errors[0]
    assert logs[0]["event"] == "reload_rejected"


def test_config_changes_names_dotted_keys_and_every_section_is_classified():
    a = load_config(None)
    b = a.model_copy(update={"bl_controller": "fuzzy"})
    assert config_changes(a, b) == {"bl_controller": ("pid", "fuzzy")}
    assert config_changes(a, a) == {}
    # A new section must be classified: a start-up-only one taken for live would be "applied" without effect.
    assert set(type(a).model_fields) <= set(LIVE_SECTIONS) | set(RESTART_ONLY_SECTIONS)
    assert not set(LIVE_SECTIONS) & set(RESTART_ONLY_SECTIONS)
