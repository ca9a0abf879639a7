"""Continuous mode (``fbpress sim serve --auto-cycle``): the soft-PLC starts each stroke, the runtime records them."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys

import numpy as np
import pytest

from fbpress.runtime.config import PressConfig, preset_path
from fbpress.runtime.loop import ControlLoop
from fbpress.runtime.stroke.stages import Stage

pytest.importorskip("fbpress.hil_sim.plant")
from fbpress.hil_sim.autocycle import AutoCycle
from fbpress.hil_sim.lockstep import LockstepSim


def _stage_runs(stage: np.ndarray) -> list[int]:
    return [int(stage[0])] + [int(b) for a, b in itertools.pairwise(stage) if a != b]


def _config(tmp_path, **plc) -> PressConfig:
    d = PressConfig().model_dump()
    d["telemetry"]["data_dir"] = str(tmp_path / "data")
    d["plc"].update(plc)
    return PressConfig.model_validate(d)


def test_lockstep_auto_cycle_runs_strokes_with_the_pause_between_them(tmp_path):
    auto = AutoCycle(pause_s=0.3)
    sim = LockstepSim(seed=0, auto_cycle=auto)  # cycle_start starts high: AutoCycle must give the edge itself
    loop = ControlLoop(_config(tmp_path), sim.link, sim.clock)
    stats = loop.run(strokes=3, duration_s=20.0)
    assert stats.strokes == 3 and stats.faults == []
    assert auto.pulses == 3
    traces = sorted((tmp_path / "data").glob("stroke-*.csv"))
    assert len(traces) == 3
    rec = loop.ring.buf[: loop.ring.cursor]
    runs = _stage_runs(rec["stage"])
    one = [Stage.FA, Stage.DT, Stage.BL, Stage.FR, Stage.IDLE]
    assert runs == [Stage.IDLE, *one, *one, *one]
    # IDLE between two strokes lasts at least the pause (the runtime's IDLE → start after the pulse)
    idle = rec["stage"] == Stage.IDLE
    t = rec["t_s"]
    starts = np.flatnonzero(~idle[1:] & idle[:-1]) + 1
    lands = np.flatnonzero(idle[1:] & ~idle[:-1]) + 1
    gaps = t[starts[1:]] - t[lands[:-1]]
    assert len(gaps) == 2 and (gaps >= 0.3).all() and (gaps < 0.3 + 0.1).all(), gaps
    for path in traces:
        data = np.genfromtxt(path, delimiter=",", names=True)
        assert set(_stage_runs(data["stage"])) >= {Stage.FA, Stage.DT, Stage.BL, Stage.FR}


def test_no_pulse_while_the_runtime_is_not_idle_or_the_pc_is_not_alive():
    class _Plc:
        def __init__(self) -> None:
            self.cmd = type("C", (), {"stage": 0})()
            self.pc_alive = False
            self.inputs: list[bool] = []

        def set_inputs(self, cycle_start: bool) -> None:
            self.inputs.append(cycle_start)

    plc, auto = _Plc(), AutoCycle(pause_s=0.1)
    for k in range(500):  # PC never alive: held low
        auto.after_scan(k * 1e-3, plc)
    assert plc.inputs == [False] and auto.pulses == 0
    plc.pc_alive, plc.cmd.stage = True, int(Stage.FAULT)
    for k in range(500, 1000):
        auto.after_scan(k * 1e-3, plc)
    assert auto.pulses == 0
    plc.cmd.stage = int(Stage.IDLE)
    for k in range(1000, 1099):  # 99 ms IDLE: not yet
        auto.after_scan(k * 1e-3, plc)
    assert auto.pulses == 0
    auto.after_scan(1.101, plc)
    assert auto.pulses == 1 and plc.inputs[-1] is True
    plc.cmd.stage = int(Stage.FA)
    auto.after_scan(1.102, plc)
    assert plc.inputs[-1] is False


@pytest.mark.realtime
def test_fbpress_run_records_n_strokes_against_sim_serve_auto_cycle(tmp_path, soft_plc_factory):
    from fbpress.hil_sim.faults.rig import rig_config
    from fbpress.hil_sim.faults.service import as_production_service, write_service_config
    from fbpress.runtime.config import load_config

    # as on the press: the soft-PLC answers as an S7-1200 does and the service runs the preset made for
    # that link, with its own supervision (the loop measures the link and picks its rate)
    host, port, proc = soft_plc_factory("--auto-cycle", "--pause", "0.3", "--watchdog", "0.5", "--s7-timing", "s7-1200")
    preset = load_config(preset_path("s7-1200"))
    cfg = rig_config(preset, tmp_path / "data", host=host, port=port)
    cfg = as_production_service(cfg)  # SCHED_FIFO where allowed, as systemd runs it
    conf = write_service_config(cfg, tmp_path / "press.toml")
    r = subprocess.run(
        [sys.executable, "-m", "fbpress.runtime.cli", "run", "--config", str(conf), "--strokes", "2",
         "--duration", "40"],
        capture_output=True, text=True, timeout=100,
    )
    log = "\n".join(line for line in (r.stdout + r.stderr).splitlines() if "transition" in line or "stopped" in line)
    assert r.returncode == 0, log[-3000:]
    traces = sorted((tmp_path / "data").glob("stroke-*.csv"))
    assert len(traces) == 2, log[-3000:]
    for path in traces:
        data = np.genfromtxt(path, delimiter=",", names=True)
        assert set(_stage_runs(data["stage"])) >= {Stage.FA, Stage.DT, Stage.BL, Stage.FR}
        assert (data["fault_code"] == 0).all()
    status = proc.status()
    assert status["s7_timing"] == "s7-1200" and status["server"]["timed"] > 0  # answered on the preset's timing
    assert status["auto_cycle"]["pulses"] >= 2
    json.dumps(status)
