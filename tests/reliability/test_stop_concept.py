"""The stop concept judged by what the press does (lockstep, the real plant model).

Every fault of the stop matrix in every motion stage must end in a stop whose plant response holds
the figures of ``docs/reliability.md`` ("The stop"); a hung PC in FA must stop the slide well short
of the tool; the PC's watchdog request is what its period and link make it.
"""

from __future__ import annotations

import pytest

from fbpress.hil_sim.faults.matrix import STOP_AFTER_S, STOP_FAULTS, resolve_case, run_case
from fbpress.hil_sim.faults.response import StopLimits
from fbpress.hil_sim.lockstep import LockstepSim
from fbpress.runtime.plc.layout import PcToPlc, decode_pc_to_plc
from fbpress.runtime.stroke.stages import Stage

COMBOS = [(f, st) for f in STOP_FAULTS for st in STOP_AFTER_S]


@pytest.mark.parametrize(("fault", "stage"), COMBOS, ids=[f"{f}-{s}" for f, s in COMBOS])
def test_every_fault_in_every_stage_ends_in_a_safe_stop(fault, stage):
    doc = run_case(resolve_case(fault, stage), stage=stage, after_s=STOP_AFTER_S[stage])
    r = doc["plant_response"]
    assert r is not None and doc["fault_stage"] == stage
    lim = StopLimits()
    failed = {k: v for k, v in doc["checks"].items() if not v}
    assert not failed, (failed, r, doc["errors"])
    # the figures themselves, as the acceptance states them
    assert not r["relief_opened"]
    assert r["prefill_opened_at_bar"] is None or r["prefill_opened_at_bar"] <= lim.prefill_max_bar
    assert r["max_main_pressure_drop_bar_per_ms"] <= min(lim.main_drop_bar_per_ms, doc["stop_decompression_bar_per_ms"])
    if stage in ("DT", "BL"):
        assert r["travel_after_fault_mm"] <= lim.travel_mm


def test_a_stop_at_frs_start_holds_the_slide_on_the_main_cylinder_while_the_fast_cylinders_are_empty():
    # 20 ms into FR the slide still rises from BL on the decompressing main cylinder and the fast cylinders are
    # empty: a stop that opened the prefill (or only ramped the pump) let the slide fall at ~ -210 mm/s, 6 mm
    doc = run_case(resolve_case("estop", "FR"), stage="FR", after_s=0.02)
    r, lim = doc["plant_response"], StopLimits()
    assert doc["fault_stage"] == "FR" and all(doc["checks"].values()), (doc["checks"], r)
    assert r["travel_after_fault_mm"] <= lim.travel_mm
    assert abs(r["peak_speed_mm_s"]) <= max(abs(r["speed_at_fault_mm_s"]), lim.peak_speed_floor_mm_s)


def test_a_pc_that_hangs_in_fa_stops_the_slide_well_before_the_tool(armed_loop):
    sim = LockstepSim()
    loop = armed_loop(sim)
    for _ in range(5000):
        if loop.machine.stage is Stage.FA and sim.plant.x[0] >= 0.042:
            break
        loop.tick()
    assert loop.machine.stage is Stage.FA and 0.040 <= sim.plant.x[0] <= 0.045
    assert sim.plant.v[0] > 0.08, "still fast: the case that matters"
    # The loop stops cycling (hung, no safe block): only the PLC can stop the press now.
    top = float(sim.plant.x[0])
    for _ in range(1500):
        sim.advance(1e-3)
        top = max(top, float(sim.plant.x[0]))
    touch = sim.plant_config.tool.touch_position_m
    assert sim.report().pc_watchdog_tripped
    assert touch - top >= 0.008, f"stopped {1e3 * (touch - top):.1f} mm before the tool"
    assert abs(sim.plant.v[0]) < 0.002


def test_the_pc_asks_for_a_watchdog_of_its_own_overrun_tolerance_and_the_plc_keeps_it(armed_loop):
    sim = LockstepSim()
    loop = armed_loop(sim)
    cfg = loop.cfg
    with sim.plc.lock_pc_to_plc:
        blk = decode_pc_to_plc(bytes(sim.plc.pc_to_plc), PcToPlc())
    t = loop.link_timing
    want_s = cfg.supervision.overrun_cycles * loop.period + t.write_p99_s + cfg.plc.heartbeat_period_s
    assert blk.watchdog_ms == pytest.approx(want_s * 1e3, abs=1.0)
    assert sim.plc.watchdog_s == pytest.approx(blk.watchdog_ms * 1e-3)
    assert sim.plc.watchdog_s < sim.plc.config.watchdog_timeout_s  # shorter than the PLC's fixed longest
    # a PC that stops writing trips it after that, not after the PLC's longest
    t0 = sim.t
    while not sim.report().pc_watchdog_tripped and sim.t - t0 < 1.0:
        sim.advance(1e-3)
    assert sim.t - t0 == pytest.approx(sim.plc.watchdog_s, abs=loop.period + 2e-3)


def test_a_ring_tape_keeps_the_last_scans_in_time_order():
    from types import SimpleNamespace

    import numpy as np

    from fbpress.hil_sim.faults.response import PlantTape

    plant = SimpleNamespace(x=np.zeros(1), v=np.zeros(1), p_m=np.zeros(1), p_f=np.zeros(1))
    outs = SimpleNamespace(prefill_open=True, decompress_open=False)
    tape = PlantTape(plant, 280e5, 250e5, keep_s=0.010, scan_s=1e-3)
    for k in range(25):
        plant.x[0] = k * 1e-3
        tape.note(k * 1e-3, outs, True)
    w = tape.window(0.0, 1.0)
    np.testing.assert_allclose(w["t_s"], np.arange(15, 25) * 1e-3)  # the last 10 scans, oldest first
    np.testing.assert_allclose(w["x_m"], w["t_s"])
