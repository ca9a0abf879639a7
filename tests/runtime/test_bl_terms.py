"""BL terms beyond the paper: supply-pressure compensation of YB1 and the pump hold (FR back-pressure)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import pytest

from runtime.faults import ControlFaultError, FaultCode
from runtime.phased import PhasedController, PhasedPidConfig
from runtime.pump_hold import PumpHold, PumpHoldConfig
from runtime.supply_compensation import SupplyCompensation, SupplyCompensationConfig

DT = 0.002


@dataclass
class State:
    fast_pressure_Pa: float = 68e5
    main_pressure_Pa: float = 0.0
    supply_pressure_Pa: float = 55e5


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


def test_bad_supply_config_is_refused():
    with pytest.raises(ValueError, match="min_drop_Pa"):
        SupplyCompensationConfig(nominal_drop_Pa=1e5, min_drop_Pa=2e5)
    with pytest.raises(ValueError, match="max_scale"):
        SupplyCompensationConfig(max_scale=0.5)


def test_phased_bl_command_is_the_flow_demand_at_the_measured_drop():
    state = State(main_pressure_Pa=100e5, supply_pressure_Pa=100e5 + 4 * 55e5)
    on = PhasedPidConfig(supply_compensation={"enabled": True, "supply_lag_s": 0.0, "spool_lead_s": 0.0})
    off = PhasedPidConfig()
    a, b = PhasedController(on, state=state), PhasedController(off, state=state)
    ua = a.update("BL", 0.010, 0.010, DT).valve_mA
    ub = b.update("BL", 0.010, 0.010, DT).valve_mA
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


def test_phased_runs_the_pump_in_bl_only_with_the_hold_and_checks_the_release():
    state = State(fast_pressure_Pa=68e5)
    off = PhasedController(PhasedPidConfig(), state=state)
    on = PhasedController(PhasedPidConfig(pump_hold={"enabled": True}), state=state)
    for c in (off, on):
        c.update("DT", 0.020, 0.020, DT)
    assert off.update("BL", 0.010, 0.010, DT).pump_rpm == 0.0
    assert on.update("BL", 0.010, 0.010, DT).pump_rpm > 100.0
    state.fast_pressure_Pa = 20e5  # the hold lost its pressure: the slide must not be dropped into FR
    with pytest.raises(ControlFaultError):
        on.update("FR", -0.001, 0.010, DT)
    off.update("FR", -0.001, 0.010, DT)  # the paper's allocation does not check
