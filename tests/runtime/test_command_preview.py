"""The command preview: what the PC writes into pc_to_plc for the PLC to ramp between two blocks."""

from __future__ import annotations

import math

import pytest

from fbpress.hil_sim.lockstep import LockstepSim
from fbpress.runtime.config import PressConfig, load_config, preset_path
from fbpress.runtime.loop import ControlLoop
from fbpress.runtime.plc.layout import PcToPlc, decode_pc_to_plc
from fbpress.runtime.stroke.stages import Stage

PRESET = preset_path("s7-1200")


def _s7_loop(tmp_path, base: PressConfig, **keys) -> tuple[LockstepSim, ControlLoop]:
    """A lockstep loop on the s7-1200 timing at rate_hz = "auto", with ``keys`` ("section.key": value) set."""
    d = base.model_dump()
    d["telemetry"]["data_dir"] = str(tmp_path)
    d["loop"]["rate_hz"] = "auto"
    for path, value in keys.items():
        *parents, leaf = path.split(".")
        node = d
        for p in parents:
            node = node[p]
        node[leaf] = value
    cfg = PressConfig.model_validate(d)
    sim = LockstepSim(seed=0, s7_timing="s7-1200", io_timeout_s=cfg.plc.io_timeout_s)
    return sim, ControlLoop(cfg, sim.link, sim.clock)


def _one_stroke(sim: LockstepSim, loop: ControlLoop, rows: list) -> None:
    """Arm, start one stroke, run it to its landing (``rows``: what the observer collects, a bound)."""
    sim.set_inputs(cycle_start=False)
    loop.start()
    for _ in range(5):
        loop.tick()
    sim.set_inputs(cycle_start=True)  # a start is a rising edge
    while loop.stats.strokes < 1 and len(rows) < 2000:
        loop.tick()
    loop.stop()
    assert loop.stats.strokes == 1 and not loop.stats.faults


def _stroke(tmp_path, preview: str) -> list[tuple]:
    """One lockstep stroke on the s7-1200 timing: per cycle (stage, target, read heartbeat, age, block)."""
    # the preview with the gains tuned for it (the s7-1200 preset): the 500 Hz gains with it are a following
    # error on this timing (motion supervision), and these tests are about the blocks, not the gains
    base = load_config(PRESET) if preview != "none" else PressConfig()
    sim, loop = _s7_loop(tmp_path, base, **{"control.preview": preview})
    rows: list[tuple] = []

    def observe(lp: ControlLoop) -> None:
        block = decode_pc_to_plc(bytes(lp.hw._buf_out), PcToPlc())  # what this cycle wrote
        ch = lp.chain
        rows.append((lp.machine.stage, ch.target_m_s, lp.hw.state.plc_heartbeat, ch._age_s, ch.write_delay_s, block))

    loop.observer = observe
    _one_stroke(sim, loop, rows)
    return rows, loop


def test_in_a_ramp_the_block_carries_the_feedforwards_rate_from_where_it_lands(tmp_path):
    rows, loop = _stroke(tmp_path, "feedforward")
    ctl, cfg = loop.controller, loop.cfg
    assert cfg.control.pressure_feedback.plc_damping  # the preset: the PLC damps, below
    tick = cfg.plc.heartbeat_period_s
    a = cfg.control.actuators
    accel = cfg.profile.fa_accel_m_s2
    # FA's ramp at its constant acceleration: the pump feed-forward moves at (d ff / d v) × fa_accel
    rate = (ctl.feedforward_for(Stage.FA, 1.0) - ctl.feedforward_for(Stage.FA, 0.0)) * accel
    gain = cfg.control.pressure_feedback.gain_rpm_per_Pa

    def load_rate(v: float) -> float:  # d/dt of the load model (c_v·v + k_pf·v²)/A_f at constant acceleration
        return (a.viscous_friction_N_s_per_m + 2.0 * a.prefill_drag_N_s2_per_m2 * v) * accel / a.fast_cylinder_area_m2

    fa = [r for r in rows if r[0] is Stage.FA]
    first_plateau = next(i for i, r in enumerate(fa) if abs(r[1] - cfg.profile.fa_speed_m_s) < 1e-9)
    mid = [r for r in fa[:first_plateau] if 0.04 < r[1] < 0.11]  # the ramp up, not the deceleration
    assert len(mid) >= 3
    for _, target, hb, age, write_delay, block in mid:
        # the PLC damps the fast pressure's change since the sample; the pressure the motion needs rises
        # with the friction along the ramp: the block adds gain × that rate, so the PLC regulates about
        # the pressure's course instead of braking the ramp (the command is for a target a lead ahead
        # of the recorded one, at most lead_max_s of the ramp)
        extra = block.pump_rpm_per_s - rate
        lo, hi = gain * load_rate(target), gain * load_rate(target + accel * cfg.estimator.lead_max_s)
        assert lo * 0.99 <= extra <= hi * 1.01
        assert extra > 0.05 * rate  # not negligible beside the feed-forward's own rate
        assert block.valve_mA_per_s == 0.0
        assert block.preview_ms == round(cfg.control.preview_max_s * 1e3)
        assert block.preview_start_hb == hb + round((age + write_delay) / tick)
        assert write_delay > 0.0  # measured at start on the S7-1200's timing
    # on the plateau the feed-forward and the load stand still: no ramp — but for the plateau's last
    # blocks, whose command (a lead ahead) and load rate (a period further) already see the deceleration
    plateau = [r for r in rows if r[0] is Stage.FA and abs(r[1] - cfg.profile.fa_speed_m_s) < 1e-9]
    ahead = math.ceil((cfg.estimator.lead_max_s + loop.chain.period) / loop.chain.period)
    assert len(plateau) > ahead + 3
    assert all(abs(r[5].pump_rpm_per_s) < 1e-6 * abs(rate) for r in plateau[:-ahead])
    assert plateau[-1][5].pump_rpm_per_s < -0.1 * rate  # the deceleration's ramp down, seen ahead
    # outside a motion stage the block is safe: no preview
    idle = [r for r in rows if r[0] is Stage.IDLE]
    assert idle and all(r[5].preview_ms == 0 and r[5].pump_rpm_per_s == 0.0 for r in idle)


def test_without_the_preview_every_block_holds(tmp_path):
    rows, _ = _stroke(tmp_path, "none")
    assert all(r[5].preview_ms == 0 and r[5].pump_rpm_per_s == 0.0 and r[5].valve_mA_per_s == 0.0 for r in rows)


def test_with_plc_damping_each_block_carries_the_pressure_loops_gain_and_the_pressure_it_used(tmp_path):
    keys = {"control.preview": "feedforward", "control.pressure_feedback.plc_damping": True}
    sim, loop = _s7_loop(tmp_path, PressConfig(), **keys)
    cfg = loop.cfg
    rows: list[tuple] = []
    loop.observer = lambda lp: rows.append((
        lp.machine.stage, lp.controller.preloading, lp.hw.state.fast_pressure_Pa,
        decode_pc_to_plc(bytes(lp.hw._buf_out), PcToPlc()),
    ))
    _one_stroke(sim, loop, rows)
    fb = cfg.control.pressure_feedback.gain_rpm_per_Pa * 1e5
    pre = cfg.control.preload.gain_rpm_per_Pa * 1e5
    speed_loop = [r for r in rows if r[0] in (Stage.FA, Stage.DT, Stage.FR) and not r[1]]
    preload = [r for r in rows if r[0] is Stage.FA and r[1] and r[3].damping_rpm_per_bar != 0.0]
    assert len(speed_loop) > 30 and preload
    for stage, _, p_f, block in speed_loop:
        assert block.damping_rpm_per_bar == pytest.approx(fb, rel=1e-6), stage
        assert block.damping_ref_bar == pytest.approx(p_f / 1e5, rel=1e-6), stage
    assert all(r[3].damping_rpm_per_bar == pytest.approx(pre, rel=1e-6) for r in preload)
    # YB1's stage and the safe blocks: nothing for the PLC to damp
    assert all(r[3].damping_rpm_per_bar == 0.0 for r in rows if r[0] in (Stage.BL, Stage.IDLE))


def test_the_loop_builds_the_learning_for_the_period_and_the_link_it_measured(tmp_path):
    _, loop = _s7_loop(tmp_path, PressConfig(), **{"learning.enabled": True})
    cfg = loop.cfg
    loop.start()
    loop.tick()
    ch, timing = loop.chain, loop.link_timing
    assert (ch.write_delay_s, ch.read_delay_s) == (timing.write_p50_s, timing.read_p50_s)
    assert ch.read_delay_s > 0.003 and ch.write_delay_s > 0.003  # an S7-1200's milliseconds
    tables = ch.controller.learning.tables
    for stage, t in tables.items():
        want = round((cfg.learning.lead_s[stage] + ch.write_delay_s + ch.read_delay_s) / loop.period)
        assert t.lag == max(1, want), stage
    loop.stop()
