"""The control loop on the soft-PLC in lockstep: strokes, stage sequence, faults end safe, no resume without reset.

Deterministic: simulated clock, seeded plant.  Fault detection is counted in
loop cycles (the loop's own periods), measured from the PLC scan at which the
fault was injected to the first cycle that wrote the safe output.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from fbpress.runtime.config import PressConfig
from fbpress.runtime.faults import FaultCode
from fbpress.runtime.loop import ControlLoop
from fbpress.runtime.stroke.stages import Stage

pytest.importorskip("fbpress.hil_sim.plant")
from fbpress.hil_sim.lockstep import LockstepSim


class Harness:
    """A loop on a lockstep soft-PLC, single-stepped by the test."""

    def __init__(self, tmp_path, scenario=None, seed=0, **cfg_update) -> None:
        self.sim = LockstepSim(scenario=scenario, seed=seed)
        d = PressConfig().model_dump()
        d["telemetry"]["data_dir"] = str(tmp_path / "data")
        for k, v in cfg_update.items():
            d[k] = v
        self.cfg = PressConfig.model_validate(d)
        self.sim.set_inputs(cycle_start=False)
        self.loop = ControlLoop(self.cfg, self.sim.link, self.sim.clock)
        self.loop.start()
        self.ticks(5)
        self.sim.set_inputs(cycle_start=True)  # the rising edge that arms the machine

    def ticks(self, n: int) -> None:
        for _ in range(n):
            self.loop.tick()

    def until(self, pred, max_s: float) -> bool:
        n = int(max_s * self.cfg.loop.rate_hz)
        for _ in range(n):
            if pred():
                return True
            self.loop.tick()
        return pred()

    @property
    def stage(self) -> Stage:
        return self.loop.machine.stage

    def plc_command(self):
        """What the PLC last received from the PC (decoded pc_to_plc)."""
        from fbpress.runtime.plc.layout import PcToPlc, decode_pc_to_plc

        return decode_pc_to_plc(bytes(self.sim.plc.pc_to_plc), PcToPlc())

    def records(self) -> np.ndarray:
        return self.loop.ring.buf[: self.loop.ring.cursor]


def _assert_safe(cmd) -> None:
    assert cmd.pump_speed_rpm == 0.0 and cmd.valve_current_mA == 0.0
    assert not (cmd.k_fa or cmd.k_dt or cmd.k_bl or cmd.k_fr or cmd.controller_active)


def test_one_stroke_runs_every_stage_in_order_and_writes_its_trace(tmp_path):
    h = Harness(tmp_path)
    assert h.until(lambda: h.loop.stats.strokes == 1, max_s=8.0), h.stage
    h.ticks(3)
    h.loop.stop()
    st = h.records()["stage"]
    runs = [int(st[0])] + [int(b) for a, b in itertools.pairwise(st) if a != b]
    assert runs[:6] == [Stage.IDLE, Stage.FA, Stage.DT, Stage.BL, Stage.FR, Stage.IDLE]
    assert h.loop.stats.faults == []
    w = h.loop.writer
    assert w.strokes_written == 1 and w.records_lost == 0
    summary = w.summaries[-1]
    assert {"FA", "DT", "FR"} <= summary.keys() and ("BL_load" in summary or "BL" in summary)
    trace = (tmp_path / "data" / "stroke-0000001.csv").read_text().splitlines()
    assert trace[0].split(",")[:3] == ["t_s", "stage", "position_m"]
    assert len(trace) - 1 == summary["records"]


def test_k_s_bits_follow_the_stage(tmp_path):
    h = Harness(tmp_path)
    seen = {}
    for _ in range(int(5.0 * h.cfg.loop.rate_hz)):
        h.loop.tick()
        c = h.plc_command()
        seen.setdefault(Stage(c.stage), (c.k_fa, c.k_dt, c.k_bl, c.k_fr, c.controller_active))
        if h.loop.stats.strokes:
            break
    assert seen[Stage.FA] == (True, False, False, False, True)
    assert seen[Stage.DT] == (False, True, False, False, True)
    assert seen[Stage.BL] == (False, False, True, False, True)
    assert seen[Stage.FR] == (False, False, False, True, True)
    assert seen[Stage.IDLE][4] is False


@pytest.mark.parametrize(
    ("scenario", "code"),
    [
        ("nan:stage=FA,after_s=0.1", FaultCode.POSITION_NAN),
        ("spike:stage=FA,after_s=0.1,magnitude_mm=5,duration_s=0.003", FaultCode.SPEED_IMPLAUSIBLE),
        ("stuck:stage=FA,after_s=0.1", FaultCode.SENSOR_STUCK),
        ("heartbeat-freeze:stage=FA,after_s=0.1", FaultCode.STALE_DATA),
        ("estop:stage=BL,after_s=0.05", FaultCode.ESTOP),
    ],
)
def test_data_faults_end_in_fault_with_safe_outputs_and_do_not_resume(tmp_path, scenario, code):
    h = Harness(tmp_path, scenario=scenario)
    assert h.until(lambda: h.stage == Stage.FAULT, max_s=5.0), h.stage
    assert h.loop.machine.fault_code == code
    h.ticks(1)
    _assert_safe(h.plc_command())
    assert h.plc_command().fault_code == int(code)
    # cycle_start is still high: nothing moves again by itself
    h.ticks(int(1.0 * h.cfg.loop.rate_hz))
    assert h.stage == Stage.FAULT
    _assert_safe(h.plc_command())
    assert not any(r["stage"] in (1, 2, 3, 4) for r in h.records()[-400:])


def test_data_fault_is_caught_within_two_periods(tmp_path):
    """NaN at a known plant time: the first safe block is written within 2 loop periods of the PLC reporting it."""
    h = Harness(tmp_path, scenario="nan:stage=FA,after_s=0.1")
    written_at = []
    fault_seen_at = []
    for _ in range(int(3.0 * h.cfg.loop.rate_hz)):
        h.loop.tick()
        if h.sim.scenarios.active_names() and not fault_seen_at:
            fault_seen_at.append(h.sim.t)
        if fault_seen_at and h.plc_command().fault_code:
            written_at.append(h.sim.t)
            break
    assert fault_seen_at and written_at
    assert written_at[0] - fault_seen_at[0] <= 2.0 / h.cfg.loop.rate_hz + 1e-9


def test_reset_and_a_new_cycle_start_are_both_needed_after_a_fault(tmp_path):
    h = Harness(tmp_path, scenario="heartbeat-freeze:at_s=0.005,duration_s=0.1")
    # the freeze hits while IDLE at BDC, right after arming
    assert h.until(lambda: h.stage == Stage.FAULT, max_s=2.0)
    h.ticks(100)  # heartbeat back, data healthy again
    assert h.stage == Stage.FAULT
    h.sim.pulse_reset(0.05)
    assert h.until(lambda: h.stage == Stage.IDLE, max_s=1.0)
    h.ticks(250)  # cycle_start is still high: no edge, no motion
    assert h.stage == Stage.IDLE
    h.sim.set_inputs(cycle_start=False)
    h.ticks(5)
    h.sim.set_inputs(cycle_start=True)
    assert h.until(lambda: h.stage == Stage.FA, max_s=0.5)


def test_slug_in_dt_returns_to_bdc_and_halts(tmp_path):
    h = Harness(tmp_path, scenario="slug:thickness_m=0.003")
    assert h.until(lambda: h.stage == Stage.SLUG_RETURN, max_s=3.0), h.stage
    assert h.until(lambda: h.stage == Stage.HALT, max_s=5.0), h.stage
    assert float(h.sim.plant.x[0]) < 0.002
    h.ticks(250)
    assert h.stage == Stage.HALT
    _assert_safe(h.plc_command())


def test_link_drop_mid_stroke_faults_reconnects_and_writes_safe(tmp_path):
    h = Harness(tmp_path, scenario="link-drop:stage=DT,after_s=0.05")
    assert h.until(lambda: h.stage == Stage.FAULT, max_s=3.0), h.stage
    assert h.loop.machine.fault_code == FaultCode.LINK_DOWN
    assert h.until(lambda: h.loop.stats.reconnects >= 1, max_s=2.0)
    h.ticks(2)
    _assert_safe(h.plc_command())
    assert h.stage == Stage.FAULT


def test_reload_is_applied_at_idle_not_mid_stroke(tmp_path):
    h = Harness(tmp_path)
    assert h.until(lambda: h.stage == Stage.DT, max_s=2.0)
    d = h.cfg.model_dump()
    d["control"]["FA"]["gains"]["Kp"] = h.cfg.control.FA.gains.Kp * 0.5 + 1.0
    new = PressConfig.model_validate(d)
    before = h.loop.controller
    h.loop.request_reload(new)
    h.ticks(50)
    assert h.loop.controller is before  # still mid-stroke
    assert h.until(lambda: h.loop.stats.strokes == 1, max_s=6.0)
    assert h.loop.cfg is new and h.loop.controller is not before


class _Refusing:
    """The loop's controller, except that every motion update raises ``exc`` (as a controller refusing its inputs)."""

    def __init__(self, real, exc: Exception) -> None:
        self.real, self.exc = real, exc

    def update(self, stage, target, speed, dt, position_m=float("nan"), *, state=None, ff_target_m_s=None):
        if stage is not None:
            raise self.exc
        return self.real.update(stage, target, speed, dt, position_m, state=state, ff_target_m_s=ff_target_m_s)

    def end_stroke(self, completed):
        self.real.end_stroke(completed)


def test_a_controller_error_latches_fault(tmp_path):
    """An exception in the controller update ends in FAULT INTERNAL, not in motion resuming next cycle."""
    h = Harness(tmp_path)
    assert h.until(lambda: h.stage == Stage.FA, max_s=1.0)
    real = h.loop.controller

    h.loop.chain.controller = _Refusing(real, ValueError("speed_m_s: not finite"))
    h.ticks(2)
    _assert_safe(h.plc_command())
    h.loop.chain.controller = real
    h.ticks(50)
    assert h.stage == Stage.FAULT and h.loop.machine.fault_code == FaultCode.INTERNAL
    _assert_safe(h.plc_command())


def test_a_control_fault_is_published_with_its_own_code(tmp_path):
    """A controller that finds the press unfit (ControlFaultError) faults with that code, not INTERNAL."""
    from fbpress.runtime.faults import ControlFaultError

    h = Harness(tmp_path)
    assert h.until(lambda: h.stage == Stage.FA, max_s=1.0)
    real = h.loop.controller

    exc = ControlFaultError(FaultCode.BACKPRESSURE_TIMEOUT, "fast pressure not built")
    h.loop.chain.controller = _Refusing(real, exc)
    h.ticks(1)
    cmd = h.plc_command()
    _assert_safe(cmd)
    assert cmd.fault_code == int(FaultCode.BACKPRESSURE_TIMEOUT)
    h.loop.chain.controller = real
    h.ticks(50)
    assert h.stage == Stage.FAULT and h.loop.machine.fault_code == FaultCode.BACKPRESSURE_TIMEOUT


def test_learning_learns_from_completed_strokes_and_a_reload_starts_afresh(tmp_path):
    h = Harness(tmp_path, learning={"enabled": True})
    lrn = h.loop.controller.learning
    assert lrn is not None and all(t.is_zero for t in lrn.tables.values())
    assert h.until(lambda: h.loop.stats.strokes == 2, max_s=8.0)
    assert lrn.strokes_learnt == 2 and lrn.strokes_rejected == 0
    assert not any(t.is_zero for t in lrn.tables.values())
    h.loop.request_reload(h.cfg.model_copy(deep=True))  # a new config (a new part): new, empty tables
    assert h.until(lambda: h.loop.controller.learning is not lrn, max_s=2.0)
    assert all(t.is_zero for t in h.loop.controller.learning.tables.values())


def test_a_write_that_times_out_is_published_as_link_timeout_not_link_down(tmp_path):
    """A PLC that freezes between the cycle's read and its write: the fault names the time-out."""
    from fbpress.runtime.plc.link import LinkTimeoutError

    h = Harness(tmp_path)
    assert h.until(lambda: h.stage == Stage.FA, max_s=1.0)
    link = h.loop.link
    real_write = link.write_block
    calls = {"n": 0}

    def write_times_out_once(data):
        calls["n"] += 1
        if calls["n"] == 1:
            raise LinkTimeoutError("no answer within io_timeout_s (test)")
        return real_write(data)

    link.write_block = write_times_out_once
    h.ticks(3)
    assert h.stage == Stage.FAULT and h.loop.machine.fault_code == FaultCode.LINK_TIMEOUT
    assert h.loop.stats.faults[-1][1] == int(FaultCode.LINK_TIMEOUT)


def _hold_one_read_in_fr(h: Harness, stale: bool) -> tuple[float, dict]:
    """In FR at speed, hold the next read up 15 ms (the PLC scans on), then tick 3 cycles.

    ``stale``: the held answer carries the data of its request (the next
    one is then 15 scans newer); else it carries the data of its answer.
    Returns the position before, and the read count.
    """
    assert h.until(lambda: h.stage == Stage.FR and h.loop.estimator.speed_m_s < -0.12, max_s=10.0)
    link, sim = h.loop.link, h.sim
    real_read = link.read_block
    calls = {"n": 0}

    def read():
        calls["n"] += 1
        data = bytes(real_read()) if stale else None
        if calls["n"] == 1:
            sim.advance(0.015)
        return data if stale else real_read()

    link.read_block = read
    x0 = h.loop.inputs.position_m
    h.ticks(3)
    return x0, calls


def test_a_slow_but_fresh_answer_is_not_a_position_spike(tmp_path):
    """The PLC answers one read 15 ms late with a fresh sample (FR, ≈ 150 mm/s): 2.5 mm more travel, no fault.

    The position-step check judges the step over the time between the two
    samples (the PLC's heartbeat), not the 2 ms between the two cycle starts.
    """
    h = Harness(tmp_path)
    x0, calls = _hold_one_read_in_fr(h, stale=False)
    assert calls["n"] >= 1
    assert h.loop.inputs.position_m < x0 - 0.0025  # the late sample did carry the extra travel
    assert h.stage == Stage.FR, (h.stage, h.loop.machine.fault_code)
    assert all(code != int(FaultCode.SPEED_IMPLAUSIBLE) for _, code, _ in h.loop.stats.faults)
    # a real spike of the same size within one sample interval is still caught
    from fbpress.runtime.stroke.supervision import Supervisor

    sup = Supervisor(h.cfg.supervision)
    st = h.loop.hw.state
    sup.check_data(st, -0.15, -0.15, 0.002)
    x = st.position_m
    st.position_m = x - 0.003
    try:
        assert sup.check_data(st, -0.15, -0.15, 0.002) == FaultCode.SPEED_IMPLAUSIBLE
    finally:
        st.position_m = x


def test_a_stale_answer_then_a_fresh_one_is_not_a_position_spike(tmp_path):
    """One read is held up 15 ms and answers with the sample of its request; the next, at once, is 15 ms newer.

    The two samples are 15 PLC scans apart although their answers arrived
    within a cycle (docs/reliability.md, "Sample interval").  The heartbeat says how far
    apart they are, and the PC's clock agrees once it is taken from the first
    one's request to the second one's answer: no fault, and the speed estimate
    stays near the slide's speed.
    """
    h = Harness(tmp_path)
    _, calls = _hold_one_read_in_fr(h, stale=True)
    assert calls["n"] >= 2
    assert h.stage == Stage.FR, (h.stage, h.loop.machine.fault_code)
    assert h.loop.stats.faults == []
    v_true = float(h.sim.plant.v[0])
    assert abs(h.loop.estimator.speed_m_s - v_true) < 0.2 * abs(v_true), (h.loop.estimator.speed_m_s, v_true)
