"""BL terms beyond the paper: supply-pressure compensation of YB1 and the pump hold (FR back-pressure)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest

from fbpress.runtime.control.phased import PhasedController, PhasedPidConfig
from fbpress.runtime.control.pump_hold import PumpHold, PumpHoldConfig
from fbpress.runtime.control.supply_compensation import SupplyCompensation, SupplyCompensationConfig
from fbpress.runtime.faults import ControlFaultError, FaultCode
from fbpress.runtime.stroke.stages import Stage

DT = 0.002


@dataclass
class State:
    fast_pressure_Pa: float = 68e5
    main_pressure_Pa: float = 0.0
    supply_pressure_Pa: float = 55e5
    source_stage: int = 0


# ---------------------------------------------------------------------------
# supply compensation
# ---------------------------------------------------------------------------
def test_scale_is_the_valve_flow_law_bounded():
    c = SupplyCompensation(SupplyCompensationConfig(enabled=True, supply_lag_s=0.0, filter_s=0.0), bias_mA=0.5)
    for drop, want in ((55e5, 1.0), (4 * 55e5, 0.5), (55e5 / 4, 2.0), (100 * 55e5, 0.33), (1e3, 3.0)):
        c.reset(drop, 0.0)
        assert c.update(drop, 0.0, DT) == pytest.approx(want, rel=1e-9)
    c.reset(4 * 55e5, 0.0)
    c.update(4 * 55e5, 0.0, DT)
    # the dead band passes no flow at any pressure: only the part above the bias is scaled
    assert c.apply(10.5, 40.0) == pytest.approx(0.5 + 10.0 * 0.5)
    assert c.apply(0.3, 40.0) == 0.3
    c.reset(1e3, 0.0)
    c.update(1e3, 0.0, DT)
    assert c.apply(30.0, 40.0) == 40.0  # clamped to the valve's range


def test_a_source_switch_is_met_at_the_final_drop_not_chased():
    """The inlet follows the new accumulator as a first-order lag: its final value is predicted at once."""
    tau = 0.010
    cfg = SupplyCompensationConfig(enabled=True, supply_lag_s=tau, filter_s=0.0, spool_lead_s=0.0)
    c = SupplyCompensation(cfg, bias_mA=0.5)
    p_m, p0, p1 = 85e5, 100e5, 150e5
    c.reset(p0, p_m)
    c.update(p0, p_m, DT)
    # exact first-order lag sampled at DT: the backward difference underestimates the rate by ≈ DT/(2τ)
    ps = p1 + (p0 - p1) * math.exp(-DT / tau)
    s_pred = c.update(ps, p_m, DT)
    s_final = math.sqrt(55e5 / (p1 - p_m))
    s_now = math.sqrt(55e5 / (ps - p_m))
    assert abs(s_pred - s_final) < 0.25 * abs(s_now - s_final)
    # without the prediction the scale only follows the pressure
    c0 = SupplyCompensation(cfg.model_copy(update={"supply_lag_s": 0.0}), bias_mA=0.5)
    c0.reset(p0, p_m)
    assert c0.update(ps, p_m, DT) == pytest.approx(s_now)


def test_spool_lead_has_unit_dc_gain_and_leads_a_step():
    cfg = SupplyCompensationConfig(enabled=True, supply_lag_s=0.0, filter_s=0.0, spool_lead_s=0.006, spool_lag_s=0.002)
    c = SupplyCompensation(cfg, bias_mA=0.0)
    c.reset(55e5, 0.0)
    c.update(55e5, 0.0, DT)
    assert c.apply(10.0, 40.0, DT) == pytest.approx(10.0)
    first = c.apply(20.0, 40.0, DT)
    assert 20.0 < first <= 10.0 + 10.0 * (0.006 + DT) / (0.002 + DT) + 1e-9
    for _ in range(200):
        last = c.apply(20.0, 40.0, DT)
    assert last == pytest.approx(20.0, abs=1e-6)


def _preview(h: float = 0.008) -> SupplyCompensation:
    cfg = SupplyCompensationConfig(
        enabled=True, supply_lag_s=0.0, filter_s=0.0, spool_lead_s=0.0, preview_s=h, reading_age_s=0.0
    )
    return SupplyCompensation(cfg, bias_mA=0.5)


def _hold_stage(c: SupplyCompensation, stage: int, p_s: float, p_m: float, seconds: float = 0.05) -> None:
    for _ in range(round(seconds / DT)):
        c.update(p_s, p_m, DT, stage)


def _scale(drop: float) -> float:
    return math.sqrt(55e5 / drop)


def _ramp(c: SupplyCompensation, stage: int, p_s: float, p_m: float, rate: float, until) -> list[tuple[float, float]]:
    """Main pressure ramping at ``rate`` from ``p_m``: (p_m, scale) per cycle while ``until(p_m)`` is false."""
    out = []
    while not until(p_m):
        p_m += rate * DT
        out.append((p_m, c.update(p_s, p_m, DT, stage)))
    return out


def test_preview_moves_the_valve_towards_the_drop_after_a_foreseen_up_switch():
    """Main pressure rising at 450 bar/s towards the PLC's rule p_k − p_m < 15 bar: the switch is met early."""
    h, rate = 0.008, 450e5
    c = _preview(h)
    _hold_stage(c, 2, 95e5, 0.0)  # stage 2 seen (a stroke before): its gas pressure is remembered
    _hold_stage(c, 1, 50e5, 0.0)
    seen = _ramp(c, 1, 50e5, 0.0, rate, lambda pm: pm > 35e5)
    inside = 0
    for pm, s in seen:
        if pm < 20e5:
            continue  # the rate filter settling on the ramp
        margin = 50e5 - pm - 15e5
        if margin >= rate * h:  # outside the horizon: the measured drop
            assert s == pytest.approx(_scale(50e5 - pm))
            continue
        t = max(margin, 0.0) / rate
        after = _scale(95e5 - (pm + rate * t))
        assert s == pytest.approx(t / h * _scale(50e5 - pm) + (1 - t / h) * after, rel=1e-4)
        inside += 1
    assert inside >= 3
    assert seen[-1][1] == pytest.approx(_scale(95e5 - seen[-1][0]), rel=1e-4)  # at the rule: the drop after it
    assert seen[-1][1] < 0.6 * _scale(50e5 - seen[-1][0])  # the spool is sent closing before the switch
    assert c.previewed == inside


def test_no_preview_without_the_stage_memory_or_the_stage():
    rate, near = 450e5, lambda pm: pm > 34e5  # ends 1 bar from the rule: inside any horizon
    c = _preview(0.008)
    _hold_stage(c, 1, 50e5, 20e5)
    for pm, s in _ramp(c, 1, 50e5, 20e5, rate, near):
        assert s == pytest.approx(_scale(50e5 - pm))  # stage 2 never seen
    d = _preview(0.008)
    _hold_stage(d, 2, 95e5, 0.0)
    _hold_stage(d, 1, 50e5, 20e5)
    for pm, s in _ramp(d, 0, 50e5, 20e5, rate, near):
        assert s == pytest.approx(_scale(50e5 - pm))  # stage unknown (0)
    off = _preview(0.0)
    _hold_stage(off, 2, 95e5, 0.0)
    _hold_stage(off, 1, 50e5, 20e5)
    for pm, s in _ramp(off, 1, 50e5, 20e5, rate, near):
        assert s == pytest.approx(_scale(50e5 - pm))  # preview_s = 0: off
    assert c.previewed == d.previewed == off.previewed == 0


def test_preview_foresees_a_down_switch_on_a_falling_main_pressure():
    """Stage 4 left at 190 bar; main falling at 300 bar/s: the PLC goes back when 190 − p_m > 45 bar."""
    h, rate = 0.010, -300e5
    c = _preview(h)
    _hold_stage(c, 4, 190e5, 170e5)
    _hold_stage(c, 5, 245e5, 185e5)
    seen = _ramp(c, 5, 245e5, 185e5, rate, lambda pm: 45e5 - (190e5 - pm) < 0.0)
    inside = 0
    for pm, s in seen:
        if pm > 160e5:
            continue  # the rate filter settling on the ramp
        margin = 45e5 - (190e5 - pm)
        if margin >= -rate * h:
            assert s == pytest.approx(_scale(245e5 - pm))
            continue
        t = max(margin, 0.0) / -rate
        after = _scale(190e5 - (pm + rate * t))  # 45 bar: the drop the rule switches at
        assert s == pytest.approx(t / h * _scale(245e5 - pm) + (1 - t / h) * after, rel=1e-4)
        assert s > _scale(245e5 - pm)  # the valve opens before the drop falls
        inside += 1
    assert inside >= 3


def test_a_foreseen_switch_that_does_not_come_is_dropped_after_a_horizon():
    """The PLC's rule is not the configured one: past the predicted time the valve goes back to the measured drop."""
    h, rate = 0.008, 450e5
    c = _preview(h)
    _hold_stage(c, 2, 95e5, 0.0)
    _hold_stage(c, 1, 50e5, 0.0)
    seen = _ramp(c, 1, 50e5, 0.0, rate, lambda pm: pm > 42e5)  # 7 bar past the rule (scale still < max)
    past = [(pm, sc) for pm, sc in seen if 50e5 - pm - 15e5 <= -rate * (h + 2 * DT)]
    assert past and all(sc == pytest.approx(_scale(50e5 - pm)) for pm, sc in past)
    # ... and a new stage (the switch, late) starts the preview afresh
    c.update(93e5, 36e5, DT, 2)
    assert c.update(93e5, 36e5, DT, 2) == pytest.approx(_scale(95e5 - 36e5))  # stage 2's remembered pressure


def test_every_bl_entry_waits_for_a_settled_inlet_again():
    c = _preview(0.008)
    _hold_stage(c, 2, 95e5, 0.0)
    _hold_stage(c, 1, 50e5, 0.0)
    c.reset(80e5, 0.0)  # the next BL: the inlet reads 80 bar in stage 1, not yet settled there
    for _ in range(3):
        c.update(80e5, 0.0, DT, 1)
    assert c._gas[1] == 50e5  # not overwritten before the settle time
    _hold_stage(c, 1, 80e5, 0.0)
    assert c._gas[1] == 80e5


def test_reading_age_brings_the_prediction_forward():
    """The PLC applies its rule to a main pressure newer than the PC's reading: the preview starts earlier."""
    rate = 450e5
    scales = {}
    for age in (0.0, 0.004):
        cfg = SupplyCompensationConfig(
            enabled=True, supply_lag_s=0.0, filter_s=0.0, spool_lead_s=0.0, preview_s=0.008, reading_age_s=age
        )
        c = SupplyCompensation(cfg, bias_mA=0.5)
        _hold_stage(c, 2, 95e5, 0.0)
        _hold_stage(c, 1, 50e5, 10e5)
        scales[age] = _ramp(c, 1, 50e5, 10e5, rate, lambda pm: pm > 35e5)
    first = {age: next(pm for pm, s in seen if s < _scale(50e5 - pm) - 1e-9) for age, seen in scales.items()}
    assert first[0.004] == pytest.approx(first[0.0] - rate * 0.004, abs=rate * DT)


def test_a_switch_to_a_known_stage_is_met_at_its_remembered_pressure_at_once():
    c = _preview(0.008)
    _hold_stage(c, 3, 125e5, 60e5)
    _hold_stage(c, 2, 93e5, 60e5)
    # the PLC reports stage 3 while the inlet is still at stage 2's pressure (it follows with a 10 ms lag)
    assert c.update(93e5, 78e5, DT, 3) == pytest.approx(_scale(125e5 - 78e5))


def test_bad_supply_config_is_refused():
    with pytest.raises(ValueError, match="min_drop_Pa"):
        SupplyCompensationConfig(nominal_drop_Pa=1e5, min_drop_Pa=2e5)
    with pytest.raises(ValueError, match="max_scale"):
        SupplyCompensationConfig(max_scale=0.5)


def test_phased_bl_command_is_the_flow_demand_at_the_measured_drop():
    state = State(main_pressure_Pa=100e5, supply_pressure_Pa=100e5 + 4 * 55e5)
    on = PhasedPidConfig(supply_compensation={"enabled": True, "supply_lag_s": 0.0, "spool_lead_s": 0.0})
    off = PhasedPidConfig()
    a, b = PhasedController(on, measured_pressures=True), PhasedController(off, measured_pressures=True)
    ua = a.update(Stage.BL, 0.010, 0.010, DT, state=state).valve_mA
    ub = b.update(Stage.BL, 0.010, 0.010, DT, state=state).valve_mA
    bias = off.actuators.valve_bias_mA
    assert ua - bias == pytest.approx(0.5 * (ub - bias), rel=0.05)  # 4× the drop: half the opening


# ---------------------------------------------------------------------------
# pump hold
# ---------------------------------------------------------------------------
def _hold(**kw) -> PumpHold:
    return PumpHold(PumpHoldConfig(enabled=True, **kw), 68e5, 52e5, 14700.0, 2500.0, 50_000.0)


def test_pump_follows_the_slide_and_trims_the_pressure():
    h = _hold()
    h.reset(150.0)
    n = h.update(0.010, 68e5, DT)
    assert n == pytest.approx(147.0)  # at the hold pressure: just the flow that follows 10 mm/s
    n = h.update(0.010, 63e5, DT)
    assert n == pytest.approx(147.0 + 2e-4 * 5e5)  # 5 bar short: 100 rpm more


def test_back_pressure_not_built_in_time_faults_and_is_not_released_into_fr():
    h = _hold(build_timeout_s=0.1, tolerance_Pa=10e5)
    h.reset(0.0)
    for _ in range(49):  # 0.098 s: still building, no fault
        h.check_build(30e5, DT)
        h.update(0.010, 30e5, DT)
    with pytest.raises(ControlFaultError) as exc:
        h.check_build(30e5, DT)
    assert exc.value.code == FaultCode.BACKPRESSURE_TIMEOUT
    h.reset(0.0)
    for _ in range(100):  # built: no fault however long BL lasts
        h.check_build(60e5, DT)
    h.check_release(50e5)  # within tolerance of (m·g − F_b)/A_f: released
    with pytest.raises(ControlFaultError, match="not released into FR"):
        h.check_release(40e5)


def test_a_dip_shorter_than_dip_time_s_after_the_build_is_no_fault_a_lasting_one_is():
    h = _hold(build_timeout_s=0.1, tolerance_Pa=10e5, dip_time_s=0.05)
    h.reset(0.0)
    for _ in range(100):  # built
        h.check_build(66e5, DT)
    for _ in range(2):  # two breakthrough-like dips 12 bar short, 0.048 s each, 0.01 s apart
        for _ in range(24):
            h.check_build(56e5, DT)
        for _ in range(5):
            h.check_build(66e5, DT)
    for _ in range(24):  # the same dip 0.002 s longer: the 25th short cycle is one too many
        h.check_build(56e5, DT)
    with pytest.raises(ControlFaultError, match=r"short of the hold pressure for 0\.050 s"):
        h.check_build(56e5, DT)


def test_phased_runs_the_pump_in_bl_only_with_the_hold_and_checks_the_release():
    state = State(fast_pressure_Pa=68e5)
    off = PhasedController(PhasedPidConfig(), measured_pressures=True)
    on = PhasedController(PhasedPidConfig(pump_hold={"enabled": True}), measured_pressures=True)
    for c in (off, on):
        c.update(Stage.DT, 0.020, 0.020, DT, state=state)
    assert off.update(Stage.BL, 0.010, 0.010, DT, state=state).pump_rpm == 0.0
    assert on.update(Stage.BL, 0.010, 0.010, DT, state=state).pump_rpm > 100.0
    state.fast_pressure_Pa = 20e5  # the hold lost its pressure: the slide must not be dropped into FR
    with pytest.raises(ControlFaultError):
        on.update(Stage.FR, -0.001, 0.010, DT, state=state)
    off.update(Stage.FR, -0.001, 0.010, DT, state=state)  # the paper's allocation does not check


def test_with_plc_damping_the_hold_hands_its_pressure_trim_to_the_plc_unless_limited():
    # the PLC then runs n − K·(p_f(now) − p_f(sample)) = n_ff + K·(p_hold − p_f(now)) every millisecond
    state = State(fast_pressure_Pa=66e5)
    cfg = PhasedPidConfig(pump_hold={"enabled": True}, pressure_feedback={"plc_damping": True})
    ctl = PhasedController(cfg, measured_pressures=True)
    ctl.update(Stage.DT, 0.020, 0.020, DT, state=state)
    for _ in range(50):  # past the slew limit's run-in: the trim is unclamped
        ctl.update(Stage.BL, 0.010, 0.010, DT, state=state)
    assert ctl.damping_rpm_per_Pa == cfg.pump_hold.gain_rpm_per_Pa
    assert ctl.damping_ref_Pa == 66e5
    # a command cut by the slew limit: the PLC must not add a correction the PC could not make
    state.fast_pressure_Pa = 0.0  # asks for +K × 68 bar at once, far beyond one cycle's slew
    ctl.update(Stage.BL, 0.010, 0.010, DT, state=state)
    assert ctl.damping_rpm_per_Pa == 0.0
    # without plc_damping, nothing goes to the PLC
    plain = PhasedController(PhasedPidConfig(pump_hold={"enabled": True}), measured_pressures=True)
    plain.update(Stage.DT, 0.020, 0.020, DT, state=state)
    plain.update(Stage.BL, 0.010, 0.010, DT, state=state)
    assert plain.damping_rpm_per_Pa == 0.0
