"""A fault's own trace: the stroke it ended (or the time before it) and the press's response after it."""

from __future__ import annotations

import numpy as np
import pytest

from fbpress.runtime.config import PressConfig
from fbpress.runtime.faults import FaultCode
from fbpress.runtime.loop import ControlLoop
from fbpress.runtime.stroke.stages import Stage

pytest.importorskip("fbpress.hil_sim.plant")
from fbpress.hil_sim.lockstep import LockstepSim


def _loop(tmp_path, scenario=None, **telemetry) -> tuple[ControlLoop, LockstepSim]:
    sim = LockstepSim(scenario=scenario, seed=0)
    d = PressConfig().model_dump()
    d["telemetry"].update(data_dir=str(tmp_path / "data"), **telemetry)
    loop = ControlLoop(PressConfig.model_validate(d), sim.link, sim.clock)
    return loop, sim


def _read(path) -> np.ndarray:
    return np.genfromtxt(path, delimiter=",", names=True)


def _run_until_fault_then(loop: ControlLoop, seconds_after: float, arm: LockstepSim | None = None) -> float:
    """Tick to the first fault, then ``seconds_after`` more; the fault's loop time (the trace's t_s)."""
    loop.start()
    if arm is not None:
        for _ in range(5):
            loop.tick()
        arm.set_inputs(cycle_start=True)
    for _ in range(int(10.0 / loop.period)):
        loop.tick()
        if loop.machine.stage == Stage.FAULT:
            break
    assert loop.machine.stage == Stage.FAULT, loop.machine.stage
    t_fault = loop.ring.buf[loop.ring.cursor - 1]["t_s"]
    for _ in range(int(seconds_after / loop.period)):
        loop.tick()
    loop.stop()
    return float(t_fault)


def test_a_fault_mid_stroke_is_traced_from_the_strokes_start_through_its_tail(tmp_path):
    loop, sim = _loop(tmp_path, scenario="estop:stage=BL,after_s=0.05", fault_tail_s=0.5)
    sim.set_inputs(cycle_start=False)
    t_fault = _run_until_fault_then(loop, 1.0, arm=sim)
    data = tmp_path / "data"
    assert sorted(p.name for p in data.glob("*.csv")) == ["fault-0000001.csv"]  # no stroke trace: none completed
    rec = _read(data / "fault-0000001.csv")
    stages = rec["stage"].astype(int)
    assert stages[0] == Stage.FA  # the stroke's first cycle
    assert {Stage.FA, Stage.DT, Stage.BL} <= set(stages) and stages[-1] == Stage.FAULT
    # every cycle in between, none missing (the ring's records in order)
    all_t = loop.ring.buf[: loop.ring.cursor]["t_s"]
    first = int(np.flatnonzero(np.isclose(all_t, rec["t_s"][0]))[0])
    assert np.allclose(rec["t_s"], all_t[first : first + len(rec)])
    # the tail: the fault's code from the fault on, and at least fault_tail_s of it
    faulted = rec["fault_code"] != 0
    assert (rec["fault_code"][faulted] == int(FaultCode.ESTOP)).all()
    assert rec["t_s"][faulted][0] == pytest.approx(t_fault, abs=loop.period)
    assert 0.5 - 1e-6 <= rec["t_s"][-1] - t_fault < 0.5 + 2 * loop.period
    w = loop.writer
    assert (w.faults_written, w.faults_lost, w.strokes_written, w.records_lost) == (1, 0, 0, 0)
    (event,) = w.fault_events  # what the log's fault_trace event says, kept for the soak and the tests
    assert event["trace"] == str(data / "fault-0000001.csv") and event["fault_name"] == "ESTOP"
    assert event["stage_before"] == "BL" and event["stroke_in_progress"] is True


def test_a_fault_outside_a_stroke_is_traced_from_fault_history_s_before_it(tmp_path):
    loop, _ = _loop(tmp_path, scenario="heartbeat-freeze:at_s=1.5,duration_s=0.2", fault_history_s=0.4,
                    fault_tail_s=0.2)  # fmt: skip
    t_fault = _run_until_fault_then(loop, 0.5)
    rec = _read(tmp_path / "data" / "fault-0000001.csv")
    assert set(rec["stage"].astype(int)) == {Stage.IDLE, Stage.FAULT}
    assert t_fault - rec["t_s"][0] == pytest.approx(0.4, abs=2 * loop.period)
    assert 0.2 - 1e-6 <= rec["t_s"][-1] - t_fault < 0.2 + 2 * loop.period


def test_stopped_inside_the_tail_the_trace_holds_what_there_is(tmp_path):
    loop, _ = _loop(tmp_path, scenario="heartbeat-freeze:at_s=0.5,duration_s=0.2", fault_tail_s=5.0)
    t_fault = _run_until_fault_then(loop, 0.3)
    rec = _read(tmp_path / "data" / "fault-0000001.csv")
    assert 0.25 < rec["t_s"][-1] - t_fault < 0.35
    assert loop.writer.faults_written == 1


def test_no_fault_trace_when_switched_off_and_numbering_goes_on_after_a_restart(tmp_path):
    loop, _ = _loop(tmp_path, scenario="heartbeat-freeze:at_s=0.5,duration_s=0.2", fault_traces=False)
    _run_until_fault_then(loop, 0.2)
    assert list((tmp_path / "data").glob("fault-*.csv")) == []
    for _ in range(2):  # two services one after the other on the same directory
        loop, _ = _loop(tmp_path, scenario="heartbeat-freeze:at_s=0.5,duration_s=0.2", fault_tail_s=0.1)
        _run_until_fault_then(loop, 0.2)
    assert sorted(p.name for p in (tmp_path / "data").glob("fault-*.csv")) == ["fault-0000001.csv",
                                                                               "fault-0000002.csv"]  # fmt: skip


def test_a_fault_trace_the_ring_no_longer_holds_is_counted_lost_never_half_written(tmp_path):
    loop, _ = _loop(tmp_path, scenario="heartbeat-freeze:at_s=0.5,duration_s=0.2", fault_tail_s=0.2)
    loop.writer.fault_done(7, 0, loop.ring.capacity + 10, {"fault_code": 1})  # older than the ring holds
    loop.ring.cursor = loop.ring.capacity + 20
    loop.writer.start()
    loop.writer.close()
    assert (loop.writer.faults_written, loop.writer.faults_lost) == (0, 1)
    assert "trace" not in loop.writer.fault_events[0] and "ring overwritten" in loop.writer.fault_events[0]["reason"]
    assert not (tmp_path / "data").exists() or list((tmp_path / "data").glob("fault-*")) == []
