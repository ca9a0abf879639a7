"""LockstepSim with the real plant model: a full open-loop stroke through the soft-PLC, determinism, slug, watchdog."""

from __future__ import annotations

import pytest

from fbpress.hil_sim.lockstep import LockstepSim
from fbpress.hil_sim.stroke_client import OpenLoopStroker

PERIOD = 2e-3


def _run(sim: LockstepSim, stroker: OpenLoopStroker, until_s: float, stop=None) -> list:
    """Cycle the stroker at 500 Hz until ``until_s`` (or ``stop(report)``); returns the reports."""
    reports = []
    while sim.t < until_s:
        rep = stroker.cycle(sim.t)
        reports.append((sim.t, stroker.stage, rep.slide_position_mm, rep.main_pressure_bar, rep.slug_detected))
        if stop is not None and stop(rep):
            break
        sim.clock.sleep_until(sim.t + PERIOD)
    return reports


@pytest.fixture(scope="module")
def stroke():
    sim = LockstepSim(seed=0)
    sim.link.connect()
    st = OpenLoopStroker(sim.link)
    reports = _run(sim, st, 4.0, stop=lambda rep: st.strokes >= 1)
    return sim, st, reports


def test_open_loop_stroke_goes_through_every_stage(stroke):
    _sim, st, reports = stroke
    assert st.strokes == 1
    assert st.stages_seen[:5] == ["FA", "DT", "BL", "FR", "IDLE"]
    top = max(p for _, _, p, _, _ in reports)
    assert top >= st.s.bl_end_mm


def test_prefill_closes_in_bl_so_main_pressure_builds(stroke):
    _, _, reports = stroke
    p_bl = max(pm for _, stage, _, pm, _ in reports if stage == "BL")
    p_fa = max(pm for _, stage, _, pm, _ in reports if stage == "FA")
    assert p_bl > 50.0, "BL needs the main cylinder sealed"
    assert p_fa < 5.0, "prefill open in FA: main cylinder at tank pressure"


def test_no_slug_no_die_protection(stroke):
    _, _, reports = stroke
    assert not any(slug for *_, slug in reports)


def test_same_seed_is_deterministic_and_seed_changes_the_noise():
    def blocks(seed: int) -> list[bytes]:
        sim = LockstepSim(seed=seed)
        sim.link.connect()
        st = OpenLoopStroker(sim.link)
        out = []
        while sim.t < 0.5:
            st.cycle(sim.t)
            out.append(sim.link.read_block()[4:8])  # the position bytes
            sim.clock.sleep_until(sim.t + PERIOD)
        return out

    a = blocks(1)
    assert a == blocks(1)
    assert a != blocks(2)


def test_slug_on_the_die_is_seen_in_dt():
    sim = LockstepSim(scenario="slug:thickness_m=0.003")
    sim.link.connect()
    st = OpenLoopStroker(sim.link)
    reports = _run(sim, st, 3.0, stop=lambda rep: rep.slug_detected)
    _t, stage, pos, _, slug = reports[-1]
    assert slug and stage == "DT"
    touch_mm = sim.plant_config.tool.touch_position_m * 1e3
    assert pos < touch_mm - 2.0, "detected on the slug, before the tool closes"


def test_watchdog_stops_the_press_when_the_pc_stalls_mid_stroke():
    sim = LockstepSim()
    sim.link.connect()
    st = OpenLoopStroker(sim.link)
    _run(sim, st, 1.0, stop=lambda rep: st.stage == "FA" and rep.slide_position_mm > 20.0)
    assert sim.plant.v[0] > 0.05, "rising fast in FA"
    rpm = sim.plc.outputs.pump_rpm_cmd
    sim.advance(sim.plc.config.watchdog_timeout_s + 0.001)  # no more PC cycles
    assert sim.report().pc_watchdog_tripped
    sim.advance(rpm / sim.plc.config.stop_pump_decel_rpm_s)  # the stop ramp
    sim.advance(0.3)
    assert abs(sim.plant.v[0]) < 0.01, "the slide has stopped"
    # at rest in balance on the fast cylinders: their pressure carries the slide's weight, and the damped pump
    # only makes up their leakage
    balance = sim.plc.slide
    assert sim.plant.p_f[0] == pytest.approx(balance.weight_N / balance.fast_area_m2, rel=0.02)
    assert abs(sim.plc.outputs.pump_rpm_cmd) < 0.01 * rpm


def test_part_scenario_merges_the_part_file_into_the_plant_config():
    from pathlib import Path

    part = Path(__file__).resolve().parents[2] / "config" / "parts" / "12mm-rm650.toml"
    sim = LockstepSim(scenario=f"part:file={part}")
    assert sim.plant_config.part.thickness_m == pytest.approx(0.012)
    assert LockstepSim().plant_config.part.thickness_m != pytest.approx(0.012)


def test_a_bad_part_file_is_refused_naming_the_file(tmp_path):
    from fbpress.hil_sim.plant import PlantConfigError

    bad = tmp_path / "bad.toml"
    bad.write_text("[part]\nthickness_mm = 3\n")
    with pytest.raises(PlantConfigError, match=r"bad\.toml"):
        LockstepSim(scenario=f"part:file={bad}")


def test_back_to_back_strokes_do_not_drain_the_accumulator_source():
    # the charging pumps must give back what a stroke takes (≈ 5.5 l), else a long run blanks on an empty
    # source: the stages' gas volume at each stroke's start must not keep growing
    sim = LockstepSim(seed=0)
    sim.link.connect()
    st = OpenLoopStroker(sim.link)

    def gas_l() -> float:
        return 1e3 * sum(float(sim.plant.state(f"vg{k}")[0]) for k in range(1, 6))

    starts = []
    while st.strokes < 4 and sim.t < 16.0:
        st.cycle(sim.t)
        if st.strokes == len(starts):
            starts.append(gas_l())
        sim.clock.sleep_until(sim.t + PERIOD)
    assert st.strokes == 4
    # after the first stroke settles the charge, each stroke returns to the same charge (60 l/min: +2.9 l)
    assert max(starts[2:]) - starts[1] < 0.3
