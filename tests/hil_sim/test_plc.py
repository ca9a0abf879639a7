"""The emulated PLC program (fbpress.hil_sim.plc) on a fake plant, stepped in lockstep."""

from __future__ import annotations

import math

import pytest

from fbpress.hil_sim.lockstep import LockstepSim
from fbpress.hil_sim.plc import PlcConfig, SlideBalance, SoftPlc
from fbpress.runtime.plc.layout import PcToPlc

PERIOD = 2e-3  # the runtime's default 500 Hz


class FakePc:
    """Writes pc_to_plc like the runtime: heartbeat +1 every cycle."""

    def __init__(self, sim: LockstepSim, **fields) -> None:
        self.sim = sim
        self.cmd = PcToPlc(controller_active=True, **fields)

    def run(self, duration_s: float, beat: bool = True, **fields) -> None:
        for k, v in fields.items():
            setattr(self.cmd, k, v)
        end = self.sim.t + duration_s
        while self.sim.t < end - 1e-9:
            if beat:
                self.cmd.pc_heartbeat += 1
            self.sim.command(self.cmd)
            self.sim.advance(PERIOD)


def test_heartbeat_counts_scans(fake_sim):
    before = fake_sim.report().plc_heartbeat
    fake_sim.step_scans(7)
    assert fake_sim.report().plc_heartbeat - before == 7
    assert fake_sim.plc.scans == 8  # the scan at t = 0 plus seven


def test_live_pc_commands_reach_the_plant(fake_sim, fake_plant):
    pc = FakePc(fake_sim, pump_speed_rpm=1000.0, k_fa=True)
    pc.run(0.02)
    assert fake_sim.plc.outputs_live
    assert fake_plant.last_inputs["pump_rpm_cmd"] == 1000.0


def test_commands_of_a_pc_never_seen_alive_are_not_applied(fake_sim, fake_plant):
    pc = FakePc(fake_sim, pump_speed_rpm=1000.0)
    pc.run(0.3, beat=False)
    assert fake_plant.last_inputs["pump_rpm_cmd"] == 0.0
    assert not fake_sim.report().pc_watchdog_tripped  # never armed: nothing to trip


def test_watchdog_trips_when_heartbeat_stalls_forces_safe_and_latches_until_reset(fake_sim, fake_plant):
    timeout = fake_sim.plc.config.watchdog_timeout_s
    pc = FakePc(fake_sim, pump_speed_rpm=1500.0, valve_current_mA=12.0, k_fa=True)
    pc.run(0.05)
    assert fake_plant.last_inputs["pump_rpm_cmd"] == 1500.0
    last_beat = fake_sim.t - PERIOD  # the last write happened one period ago

    # PC stalls: same block rewritten, heartbeat frozen.
    pc.run(timeout - 0.005, beat=False)
    assert not fake_sim.report().pc_watchdog_tripped, "tripped before the time-out"
    assert fake_plant.last_inputs["pump_rpm_cmd"] == 1500.0
    pc.run(0.01, beat=False)
    rep = fake_sim.report()
    assert rep.pc_watchdog_tripped
    assert fake_sim.t - last_beat <= timeout + 0.01 + 1e-9
    assert fake_plant.last_inputs["valve_mA"] == 0.0  # YB1 closes at once: the hold
    decel = fake_sim.plc.config.stop_pump_decel_rpm_s
    assert 0.0 < fake_plant.last_inputs["pump_rpm_cmd"] < 1500.0, "the pump decelerates, it is not held"
    pc.run(1500.0 / decel, beat=False)
    assert fake_plant.last_inputs["pump_rpm_cmd"] == 0.0

    # The PC comes back: still latched, still safe.
    pc.run(0.2)
    assert fake_sim.report().pc_watchdog_tripped
    assert fake_plant.last_inputs["pump_rpm_cmd"] == 0.0

    # Operator reset: cleared, and the live PC drives again.
    fake_sim.pulse_reset(0.01)
    pc.run(0.05)
    assert not fake_sim.report().pc_watchdog_tripped
    assert fake_plant.last_inputs["pump_rpm_cmd"] == 1500.0


def test_watchdog_timeout_is_configurable(fake_plant):
    sim = LockstepSim(plant=fake_plant, plc_config=PlcConfig(watchdog_timeout_s=0.02))
    pc = FakePc(sim, pump_speed_rpm=500.0)
    pc.run(0.02)
    pc.run(0.015, beat=False)
    assert not sim.report().pc_watchdog_tripped
    pc.run(0.01, beat=False)
    assert sim.report().pc_watchdog_tripped
    pc.run(500.0 / sim.plc.config.stop_pump_decel_rpm_s, beat=False)
    assert fake_plant.last_inputs["pump_rpm_cmd"] == 0.0


@pytest.mark.parametrize(
    ("rpm", "mA", "want_rpm", "want_mA"),
    [
        (9999.0, 55.0, 2500.0, 40.0),
        (-9999.0, -3.0, -2500.0, 0.0),
        (math.nan, math.nan, 0.0, 0.0),
        (math.inf, math.inf, 0.0, 0.0),
        (-1234.5, 12.8, -1234.5, 12.8),
    ],
)
def test_commands_are_clamped_and_non_finite_becomes_zero(fake_sim, fake_plant, rpm, mA, want_rpm, want_mA):
    FakePc(fake_sim, pump_speed_rpm=rpm, valve_current_mA=mA).run(0.01)
    assert fake_plant.last_inputs["pump_rpm_cmd"] == pytest.approx(want_rpm, rel=1e-6)
    assert fake_plant.last_inputs["valve_mA"] == pytest.approx(want_mA, rel=1e-6)


def test_pump_limit_comes_from_the_plant_unless_configured(fake_plant):
    sim = LockstepSim(plant=fake_plant, plc_config=PlcConfig(pump_max_rpm=1000.0))
    FakePc(sim, pump_speed_rpm=2000.0).run(0.01)
    assert fake_plant.last_inputs["pump_rpm_cmd"] == 1000.0


def test_missing_pump_limit_is_refused():
    with pytest.raises(ValueError, match="pump_max_rpm"):
        SoftPlc(PlcConfig())


def test_controller_inactive_forces_safe(fake_sim, fake_plant):
    pc = FakePc(fake_sim, pump_speed_rpm=800.0)
    pc.run(0.01)
    assert fake_plant.last_inputs["pump_rpm_cmd"] == 800.0
    pc.run(0.002, controller_active=False)  # a stroke ended on purpose (no fault code): 0 as commanded
    assert fake_plant.last_inputs["pump_rpm_cmd"] == 0.0
    pc.run(0.01, controller_active=True)
    assert fake_plant.last_inputs["pump_rpm_cmd"] == 800.0
    pc.run(0.01, controller_active=False, fault_code=21)  # the PC's hold block after a fault: the stop ramp
    decel = fake_sim.plc.config.stop_pump_decel_rpm_s
    assert fake_plant.last_inputs["pump_rpm_cmd"] == pytest.approx(800.0 - decel * 0.01, abs=decel * 2e-3)
    pc.run(800.0 / decel, controller_active=False)
    assert fake_plant.last_inputs["pump_rpm_cmd"] == 0.0


def test_estop_forces_safe_and_latches_until_released_and_reset(fake_sim, fake_plant):
    pc = FakePc(fake_sim, pump_speed_rpm=800.0, k_fa=True)
    pc.run(0.01)
    fake_sim.set_inputs(estop=True)
    pc.run(0.01)
    rep = fake_sim.report()
    assert rep.estop and rep.fault_latched
    assert 0.0 < fake_plant.last_inputs["pump_rpm_cmd"] < 800.0  # decelerating along the stop ramp
    assert fake_plant.last_inputs["valve_mA"] == 0.0

    fake_sim.pulse_reset(0.005)  # reset while the chain is still open: no effect
    pc.run(0.01)
    assert fake_sim.report().fault_latched

    fake_sim.set_inputs(estop=False)
    pc.run(0.01)
    assert fake_sim.report().fault_latched and not fake_sim.report().estop
    assert fake_plant.last_inputs["pump_rpm_cmd"] == 0.0

    fake_sim.pulse_reset(0.005)
    pc.run(0.01)
    assert not fake_sim.report().fault_latched
    assert fake_plant.last_inputs["pump_rpm_cmd"] == 800.0


def test_unknown_operator_input_is_refused_whole(fake_sim):
    with pytest.raises(KeyError, match="estopp"):
        fake_sim.set_inputs(estop=True, estopp=True)
    assert not fake_sim.plc.inputs.estop


def test_operator_inputs_are_reported(fake_sim):
    fake_sim.set_inputs(auto_mode=False, cycle_start=False)
    fake_sim.step_scans(1)
    rep = fake_sim.report()
    assert (rep.auto_mode, rep.cycle_start) == (False, False)
    fake_sim.set_inputs(auto_mode=True, cycle_start=True)
    fake_sim.step_scans(1)
    rep = fake_sim.report()
    assert (rep.auto_mode, rep.cycle_start) == (True, True)


def test_prefill_closed_only_in_bl_and_eject_only_in_fr(fake_sim, fake_plant):
    pc = FakePc(fake_sim)
    seen = {}
    for stage in ("k_fa", "k_dt", "k_bl", "k_fr"):
        flags = {s: s == stage for s in ("k_fa", "k_dt", "k_bl", "k_fr")}
        pc.run(0.006, **flags)
        seen[stage] = (fake_plant.last_inputs["prefill_open"], fake_plant.last_inputs["eject_enable"])
    assert seen == {
        "k_fa": (True, False),
        "k_dt": (True, False),
        "k_bl": (False, False),
        "k_fr": (True, True),
    }


def test_decompression_opens_at_bl_to_fr_edge_until_pressure_is_low(fake_sim, fake_plant):
    pc = FakePc(fake_sim, k_bl=True)
    fake_plant.p_m[0] = 200e5
    pc.run(0.01)
    assert not fake_plant.last_inputs["decompress_open"]
    pc.run(0.01, k_bl=False, k_fr=True)
    assert fake_plant.last_inputs["decompress_open"]
    assert not fake_plant.last_inputs["prefill_open"], "prefill waits until the main cylinder is decompressed"
    fake_plant.p_m[0] = fake_sim.plc.config.decompress_done_Pa * 0.5
    pc.run(0.004)
    assert not fake_plant.last_inputs["decompress_open"]
    assert fake_plant.last_inputs["prefill_open"]


def test_decompression_ends_on_timeout(fake_sim, fake_plant):
    timeout = fake_sim.plc.config.decompress_timeout_s
    pc = FakePc(fake_sim, k_bl=True)
    fake_plant.p_m[0] = 200e5
    pc.run(0.01)
    pc.run(timeout - 0.01, k_bl=False, k_fr=True)
    assert fake_plant.last_inputs["decompress_open"]
    pc.run(0.02)
    assert not fake_plant.last_inputs["decompress_open"]


def test_no_decompression_when_fr_does_not_follow_bl(fake_sim, fake_plant):
    pc = FakePc(fake_sim, k_dt=True)
    fake_plant.p_m[0] = 200e5
    pc.run(0.01)
    pc.run(0.01, k_dt=False, k_fr=True)
    assert not fake_plant.last_inputs["decompress_open"]


def test_slug_detected_in_dt_only_and_latched(fake_sim, fake_plant):
    thr = fake_sim.plc.config.slug_force_threshold_N
    pc = FakePc(fake_sim, k_fa=True)
    fake_plant.slug_force_N[0] = 2 * thr
    pc.run(0.01)
    assert not fake_sim.report().slug_detected, "die protection only watches DT"
    fake_plant.slug_force_N[0] = 0.5 * thr
    pc.run(0.01, k_fa=False, k_dt=True)
    assert not fake_sim.report().slug_detected
    fake_plant.slug_force_N[0] = 2 * thr
    pc.run(0.004)
    assert fake_sim.report().slug_detected
    fake_plant.slug_force_N[0] = 0.0
    pc.run(0.01, k_dt=False, k_fr=True)
    assert fake_sim.report().slug_detected, "latched until reset"
    fake_sim.pulse_reset(0.005)
    pc.run(0.01)
    assert not fake_sim.report().slug_detected


def test_values_are_reported_in_plc_units(fake_sim, fake_plant):
    fake_plant.x[0] = 0.0425
    fake_plant.p_m[0] = 250e5
    fake_plant.p_f[0] = 12.5e5
    fake_plant.p_s[0] = 95e5
    fake_plant.source_stage[0] = 3
    fake_sim.step_scans(1)
    rep = fake_sim.report()
    assert rep.slide_position_mm == pytest.approx(42.5, rel=1e-6)
    assert rep.main_pressure_bar == pytest.approx(250.0, rel=1e-6)
    assert rep.fast_pressure_bar == pytest.approx(12.5, rel=1e-6)
    assert rep.supply_pressure_bar == pytest.approx(95.0, rel=1e-6)
    assert rep.source_stage == 3


def test_custom_db_numbers_and_bad_config_are_named():
    from pydantic import ValidationError

    assert PlcConfig(db_plc_to_pc=20, db_pc_to_plc=21).db_pc_to_plc == 21
    with pytest.raises(ValidationError, match="watchdog_timeout_s"):
        PlcConfig(watchdog_timeout_s=-1)
    with pytest.raises(ValidationError, match="extra"):
        PlcConfig(watchdog_timeout=0.2)


def test_the_prefill_opens_only_below_its_interlock_pressure_whatever_the_bits(fake_sim, fake_plant):
    lim = fake_sim.plc.config.prefill_open_max_Pa
    pc = FakePc(fake_sim, k_bl=True)
    pc.run(0.01)
    assert not fake_plant.last_inputs["prefill_open"]
    fake_plant.p_m[0] = 2.0 * lim  # the main cylinder under pressure
    pc.run(0.01, k_bl=False, k_fa=True)  # a PC asking for the prefill (FA bits) at once
    assert not fake_plant.last_inputs["prefill_open"], "opened against the main pressure"
    assert fake_sim.plc.prefill_locked
    fake_plant.p_m[0] = 0.5 * lim
    pc.run(0.01)
    assert fake_plant.last_inputs["prefill_open"]
    fake_plant.p_m[0] = 2.0 * lim  # once open it stays open (the slide may be pushing oil out through it)
    pc.run(0.01)
    assert fake_plant.last_inputs["prefill_open"]


SLIDE = SlideBalance(main_area_m2=0.48, fast_area_m2=0.0245, weight_N=147e3)  # the default plant's


def test_a_stop_in_bl_holds_the_main_cylinder_then_decompresses_it_and_keeps_the_prefill_shut(fake_sim, fake_plant):
    cfg = fake_sim.plc.config
    fake_sim.plc.slide = SLIDE
    pc = FakePc(fake_sim, k_bl=True, valve_current_mA=20.0)
    pc.run(0.05)
    fake_plant.p_m[0] = 150e5
    pc.run(0.01, controller_active=False)  # the PC's hold block, K_s bits cleared
    u = fake_plant.last_inputs
    assert u["valve_mA"] == 0.0 and not u["prefill_open"] and not u["decompress_open"], "hold first"
    pc.run(cfg.stop_hold_s)
    assert fake_plant.last_inputs["decompress_open"] and not fake_plant.last_inputs["prefill_open"]
    fake_plant.p_m[0] = 0.5 * cfg.decompress_done_Pa
    pc.run(0.01)
    assert not fake_plant.last_inputs["decompress_open"] and not fake_plant.last_inputs["prefill_open"]


def test_the_vring_counter_are_released_with_bls_decompression_and_rearmed_in_the_next_fa(fake_sim, fake_plant):
    pc = FakePc(fake_sim, k_bl=True)
    fake_plant.p_m[0] = 200e5
    pc.run(0.01)
    assert fake_plant.last_inputs["forces_cmd"] == 1.0, "the tool works in BL"
    pc.run(0.01, k_bl=False, k_fr=True)
    assert fake_plant.last_inputs["decompress_open"] and fake_plant.last_inputs["forces_cmd"] == 0.0
    fake_plant.p_m[0] = 0.0
    pc.run(0.05)
    assert fake_plant.last_inputs["forces_cmd"] == 0.0, "released for the rest of the stroke"
    pc.run(0.01, k_fr=False)
    assert fake_plant.last_inputs["forces_cmd"] == 0.0
    pc.run(0.004, k_fa=True)
    assert fake_plant.last_inputs["forces_cmd"] == 1.0, "the next stroke's FA re-arms them"


def test_a_stop_under_load_lowers_the_vring_counter_with_the_net_force_then_releases(fake_sim, fake_plant):
    cfg = fake_sim.plc.config
    fake_sim.plc.slide = SLIDE
    pc = FakePc(fake_sim, k_bl=True, valve_current_mA=20.0)
    fake_plant.p_m[0], fake_plant.p_f[0] = 160e5, 40e5
    pc.run(0.05)
    pc.run(cfg.stop_hold_s - 0.004, controller_active=False)
    u = fake_plant.last_inputs
    assert not u["decompress_open"] and u["forces_cmd"] == 1.0, "the hold keeps every force"
    pc.run(0.006)
    assert fake_plant.last_inputs["decompress_open"] and fake_plant.last_inputs["forces_cmd"] == 1.0
    net0 = SLIDE.net_N(160e5, 40e5)
    # the decompression: the forces follow what they hold, main and fast cylinders less the weight, down;
    # below decompress_done_Pa it goes on while the cylinders still lift more than the weight
    for p in (120e5, 40e5, 8e5, 0.5 * cfg.decompress_done_Pa):
        fake_plant.p_m[0] = p
        pc.run(0.002)
        assert fake_plant.last_inputs["decompress_open"]
        assert fake_plant.last_inputs["forces_cmd"] == pytest.approx(SLIDE.net_N(p, 40e5) / net0)
    fake_plant.p_m[0] = 0.5e5  # the cylinders now lift less than the slide weighs: nothing left to hold
    pc.run(0.004)
    assert SLIDE.net_N(0.5e5, 40e5) < 0.0
    assert not fake_plant.last_inputs["decompress_open"] and fake_plant.last_inputs["forces_cmd"] == 0.0
    fake_plant.p_m[0] = 20e5  # released until the next FA, whatever the main pressure does
    pc.run(0.01)
    assert fake_plant.last_inputs["forces_cmd"] == 0.0


def test_a_stop_with_nothing_to_decompress_releases_after_the_hold(fake_sim, fake_plant):
    cfg = fake_sim.plc.config
    pc = FakePc(fake_sim, k_dt=True)
    pc.run(0.02)
    pc.run(cfg.stop_hold_s - 0.004, controller_active=False)
    assert fake_plant.last_inputs["forces_cmd"] == 1.0
    pc.run(0.008)
    assert not fake_plant.last_inputs["decompress_open"] and fake_plant.last_inputs["forces_cmd"] == 0.0


def test_the_pump_is_capped_near_the_tool_whoever_commands(fake_sim, fake_plant):
    cfg = fake_sim.plc.config
    pc = FakePc(fake_sim, k_dt=True, pump_speed_rpm=2000.0)
    pc.run(0.01)
    assert fake_plant.last_inputs["pump_rpm_cmd"] == 2000.0
    fake_plant.x[0] = cfg.tool_zone_start_m + 1e-3
    pc.run(0.01)
    assert fake_plant.last_inputs["pump_rpm_cmd"] == cfg.tool_zone_max_pump_rpm
    pc.run(0.01, pump_speed_rpm=-2000.0)  # downwards is never capped
    assert fake_plant.last_inputs["pump_rpm_cmd"] == -2000.0


def test_the_command_preview_ramps_from_its_heartbeat_for_its_length_then_holds(fake_sim, fake_plant):
    pc = FakePc(fake_sim, pump_speed_rpm=1000.0, valve_current_mA=10.0, k_fa=True)
    pc.run(0.02)  # the PC alive, the outputs live
    hb = fake_sim.report().plc_heartbeat
    pc.cmd.pc_heartbeat += 1
    # from 3 ticks ahead, +20000 rpm/s and -100 mA/s for 10 ms, written once (no new block follows)
    c = pc.cmd
    c.pump_rpm_per_s, c.valve_mA_per_s, c.preview_start_hb, c.preview_ms = 20000.0, -100.0, hb + 3, 10
    fake_sim.command(pc.cmd)
    seen = []
    for _ in range(16):
        fake_sim.step_scans(1)
        out = fake_sim.plc.outputs  # what this scan drives
        seen.append((fake_sim.report().plc_heartbeat - hb, out.pump_rpm_cmd, out.valve_mA))
    for ticks, rpm, ma in seen:
        t = min(max(ticks - 3, 0), 10) * 1e-3
        assert rpm == pytest.approx(1000.0 + 20000.0 * t) and ma == pytest.approx(10.0 - 100.0 * t), (ticks, rpm, ma)
    assert seen[-1][1] == pytest.approx(1200.0)  # held after preview_ms
    # a block without a preview plays its commands as they are
    pc.run(0.004, pump_rpm_per_s=20000.0, preview_ms=0)
    assert fake_sim.plc.outputs.pump_rpm_cmd == 1000.0


def test_the_plc_side_damping_takes_the_gain_times_the_fast_pressure_rise_off_the_pump(fake_sim, fake_plant):
    # 2 rpm/bar about 60 bar: each scan plays 1000 − 2 × (p_f − 60 bar), whatever the block's age
    pc = FakePc(fake_sim, pump_speed_rpm=1000.0, k_fa=True, damping_rpm_per_bar=2.0, damping_ref_bar=60.0)
    for p_bar, want in ((60.0, 1000.0), (65.0, 990.0), (52.5, 1015.0)):
        fake_plant.p_f[0] = p_bar * 1e5
        pc.run(0.004)
        assert fake_sim.plc.outputs.pump_rpm_cmd == pytest.approx(want), p_bar
    # with a preview both play: the ramp adds to the damped command
    fake_plant.p_f[0] = 65e5
    hb = fake_sim.report().plc_heartbeat
    pc.cmd.pc_heartbeat += 1
    pc.cmd.pump_rpm_per_s, pc.cmd.preview_start_hb, pc.cmd.preview_ms = 10000.0, hb, 10
    fake_sim.command(pc.cmd)
    fake_sim.step_scans(5)
    ticks = fake_sim.report().plc_heartbeat - hb
    assert fake_sim.plc.outputs.pump_rpm_cmd == pytest.approx(990.0 + 10000.0 * ticks * 1e-3)
    # gain 0 (every block the PC sends outside FA/DT/FR's speed and pre-load loops): the command as it is
    pc.run(0.004, damping_rpm_per_bar=0.0, preview_ms=0)
    assert fake_sim.plc.outputs.pump_rpm_cmd == 1000.0
