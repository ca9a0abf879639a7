"""fbpress.runtime.control.phased: stage selection, feed-forward, bumpless hand-over, safe outputs."""

from __future__ import annotations

import math

import pytest
from pydantic import ValidationError

from fbpress.runtime.control.phased import (
    PAPER_TABLE4,
    ActuatorConfig,
    PhasedController,
    PhasedPidConfig,
    StageController,
    paper_gains,
    table4_config,
)
from fbpress.runtime.control.pid import Pid, PidConfig
from fbpress.runtime.stroke.stages import Stage

DT = 0.002


def run(ctl: PhasedController, stage, target, speeds):
    """Run cycles with a fixed target and a sequence of measured speeds; return the last outputs (copied)."""
    for s in speeds:
        out = ctl.update(stage, target, s, DT)
    return out.pump_rpm, out.valve_mA


def test_pump_feedforward_is_the_flow_of_the_target_speed():
    a = ActuatorConfig(pump_leakage_m3_s=2e-4)
    ctl = PhasedController(PhasedPidConfig(actuators=a))
    for stage, v in ((Stage.FA, 0.15), (Stage.DT, 0.02), (Stage.FR, -0.15)):
        assert ctl.feedforward_for(stage, v) == pytest.approx(60.0 * (0.0245 * v + 2e-4) / 100e-6)
    assert ctl.feedforward_for(Stage.FA, 0.15) == pytest.approx(2205.0 + 120.0)


def test_valve_feedforward_is_bias_plus_gain():
    # (the default bias is no longer 12.8 mA: the bias is given here explicitly)
    ctl = PhasedController(PhasedPidConfig(actuators=ActuatorConfig(valve_bias_mA=12.8, valve_ff_mA_per_m_s=300.0)))
    assert ctl.feedforward_for(Stage.BL, 0.01) == pytest.approx(12.8 + 3.0)


def test_default_valve_feedforward_is_the_measured_no_load_line():
    ctl = PhasedController(PhasedPidConfig())
    assert ctl.feedforward_for(Stage.BL, 0.0) == pytest.approx(0.55)  # the 0.5 mA dead band
    assert ctl.feedforward_for(Stage.BL, 0.010) == pytest.approx(12.8)  # ≈ 10 mm/s at 12.8 mA


def test_start_from_rest_begins_at_feedforward_plus_p():
    ctl = PhasedController(PhasedPidConfig())
    out = ctl.update(Stage.FA, 0.05, 0.045, DT)
    kp = ctl.controllers[Stage.FA].gains[0]
    assert out.pump_rpm == pytest.approx(ctl.feedforward_for(Stage.FA, 0.05) + kp * 0.005)
    assert out.valve_mA == 0.0


def test_first_command_after_a_start_is_slew_limited_around_the_feedforward():
    ctl = PhasedController(PhasedPidConfig())
    out = ctl.update(Stage.FA, 0.05, 0.0, DT)  # Kp·e = 695 rpm, more than 50 000 rpm/s · 2 ms
    assert out.pump_rpm == pytest.approx(ctl.feedforward_for(Stage.FA, 0.05) + 50_000.0 * DT)


def test_same_actuator_switches_carry_the_integral_over_unless_the_pump_reverses():
    ctl = PhasedController(PhasedPidConfig())
    # FA with a persistent error so the integral and the P and D action are far from zero
    last = run(ctl, Stage.FA, 0.15, [0.10 + 0.0001 * k for k in range(200)])
    fa = ctl.controllers[Stage.FA]
    integral, held = fa.i_term, fa.p_term + fa.d_term
    assert abs(held) > 50.0  # FA's last command holds a large P and D action (≈ 75 rpm)
    # FA -> DT with a different target and speed: DT starts from FA's integral with its own P action on
    # its own error; FA's P and D action (on the end of FA's ramp) are not carried into DT
    out = ctl.update(Stage.DT, 0.02, 0.03, DT)
    kp_dt = ctl.controllers[Stage.DT].gains[0]
    expected = integral + ctl.feedforward_for(Stage.DT, 0.02) + kp_dt * (0.02 - 0.03)
    assert out.pump_rpm == pytest.approx(expected, abs=1e-6)
    assert out.pump_rpm != pytest.approx(last[0], abs=1.0)
    assert out.valve_mA == 0.0
    # DT -> FR (slug: back to BDC) reverses the pump: it is not continued but restarted as after an
    # actuator change (the premise of continuity changed: the DT command drove the slide onto the slug)
    last = run(ctl, Stage.DT, 0.02, [0.015] * 50)
    assert last[0] > ctl.feedforward_for(Stage.DT, 0.02)  # DT's integral has pushed up
    out = ctl.update(Stage.FR, 0.0, 0.02, DT)
    kp = ctl.controllers[Stage.FR].gains[0]
    assert out.pump_rpm == pytest.approx(ctl.feedforward_for(Stage.FR, 0.0) + kp * (0.0 - 0.02), abs=1e-9)
    assert out.pump_rpm < 0.0  # the first command of a slug return does not drive the slide up


@pytest.mark.parametrize("handover", ["integral_zero", "bumpless"])
def test_actuator_change_starts_from_feedforward_and_rests_the_other(handover):
    ctl = PhasedController(PhasedPidConfig(handover=handover))
    run(ctl, Stage.DT, 0.02, [0.015] * 100)
    assert ctl.outputs.pump_rpm > 0.0
    # DT -> BL: valve from its feed-forward, pump at rest
    out = ctl.update(Stage.BL, 0.01, 0.012, DT)
    ff = ctl.feedforward_for(Stage.BL, 0.01)
    kp_bl = ctl.controllers[Stage.BL].gains[0]
    expected = ff if handover == "bumpless" else ff + kp_bl * (0.01 - 0.012)
    assert out.valve_mA == pytest.approx(expected, abs=1e-9)
    assert out.pump_rpm == 0.0
    assert ctl.controllers[Stage.BL].d_term == 0.0  # no derivative kick
    # BL -> FR: pump from its feed-forward, valve at rest
    run(ctl, Stage.BL, 0.01, [0.008] * 100)
    assert ctl.outputs.valve_mA > 0.0
    out = ctl.update(Stage.FR, -0.02, 0.0, DT)
    ff = ctl.feedforward_for(Stage.FR, -0.02)
    kp_fr = ctl.controllers[Stage.FR].gains[0]
    expected = ff if handover == "bumpless" else ff + kp_fr * (-0.02)
    assert out.pump_rpm == pytest.approx(expected, abs=1e-9)
    assert out.valve_mA == 0.0


def test_inactive_actuator_stays_at_rest_in_every_stage():
    ctl = PhasedController(PhasedPidConfig())
    for stage, target in ((Stage.FA, 0.15), (Stage.DT, 0.02), (Stage.BL, 0.01), (Stage.FR, -0.15)):
        for k in range(20):
            out = ctl.update(stage, target, target * 0.9 + 0.001 * k, DT)
            if stage == Stage.BL:
                assert out.pump_rpm == 0.0 and 0.0 <= out.valve_mA <= 40.0
            else:
                assert out.valve_mA == 0.0 and -2500.0 <= out.pump_rpm <= 2500.0


def test_none_gives_safe_outputs_and_resets_every_controller():
    ctl = PhasedController(PhasedPidConfig())
    run(ctl, Stage.FA, 0.15, [0.05] * 300)  # integral wound up
    out = ctl.update(None, 0.0, 0.0, DT)
    assert (out.pump_rpm, out.valve_mA) == (0.0, 0.0)
    assert ctl.stage is None
    fresh = PhasedController(PhasedPidConfig())
    a = [ctl.update(Stage.FA, 0.05, 0.04 + 0.001 * k, DT).pump_rpm for k in range(5)]
    b = [fresh.update(Stage.FA, 0.05, 0.04 + 0.001 * k, DT).pump_rpm for k in range(5)]
    assert a == pytest.approx(b)


def test_safe_is_the_same_as_stage_none():
    ctl = PhasedController(PhasedPidConfig())
    run(ctl, Stage.BL, 0.01, [0.0] * 10)
    out = ctl.safe()
    assert (out.pump_rpm, out.valve_mA, ctl.stage) == (0.0, 0.0, None)


def test_outputs_object_is_reused():
    ctl = PhasedController(PhasedPidConfig())
    assert ctl.update(Stage.FA, 0.1, 0.1, DT) is ctl.update(Stage.FA, 0.1, 0.1, DT) is ctl.outputs


@pytest.mark.parametrize(
    ("args", "word"),
    [
        (("XX", 0.1, 0.1, DT), "unknown stage"),
        ((Stage.FA, math.nan, 0.1, DT), "target_m_s"),
        ((Stage.FA, 0.1, math.inf, DT), "speed_m_s"),
        ((Stage.FA, 0.1, 0.1, 0.0), "dt"),
    ],
)
def test_bad_input_raises_without_changing_anything(args, word):
    ctl = PhasedController(PhasedPidConfig())
    run(ctl, Stage.DT, 0.02, [0.019] * 10)
    before = (ctl.outputs.pump_rpm, ctl.outputs.valve_mA, ctl.stage)
    with pytest.raises(ValueError, match=word):
        ctl.update(*args)
    assert (ctl.outputs.pump_rpm, ctl.outputs.valve_mA, ctl.stage) == before


class RecordingController:
    """A BL drop-in that records what the phased controller asks of it."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def reset(self, output: float, setpoint: float, measurement: float) -> None:
        self.calls.append(("reset", output, setpoint, measurement))

    def update(self, setpoint: float, measurement: float, dt: float, feedforward: float) -> float:
        self.calls.append(("update", setpoint, measurement, dt, feedforward))
        return 99.0


def test_bl_controller_drop_in():
    bl = RecordingController()
    assert isinstance(bl, StageController)
    ctl = PhasedController(PhasedPidConfig(), bl_controller=bl)
    run(ctl, Stage.DT, 0.02, [0.02] * 5)
    bl.calls.clear()
    out = ctl.update(Stage.BL, 0.01, 0.011, DT)
    assert out.valve_mA == 99.0 and out.pump_rpm == 0.0
    assert bl.calls[0] == ("reset", 0.0, 0.011, 0.011)  # integral_zero hand-over
    assert bl.calls[1] == ("update", 0.01, 0.011, DT, pytest.approx(12.8))
    ctl.update(Stage.BL, 0.01, 0.011, DT)
    assert [c[0] for c in bl.calls] == ["reset", "update", "update"]


def test_table4_preset_is_table4_scaled_to_actuator_full_scale():
    # (the shipped defaults are no longer Table 4: the paper's gains are the table4_config() preset)
    cfg = table4_config()
    for stage, scale in (("FA", 25.0), ("DT", 25.0), ("FR", 25.0), ("BL", 0.4)):
        g = getattr(cfg, stage).gains
        kp, ki, kd = PAPER_TABLE4[stage]
        assert (g.Kp, g.Ki, g.Kd) == pytest.approx((kp * scale, ki * scale, kd * scale))
    assert cfg.FA.gains.Kp == pytest.approx(13_897.5)
    assert paper_gains("BL", 40.0) == cfg.BL.gains
    assert not (cfg.pressure_feedback.enabled or cfg.preload.enabled or cfg.compression_feedforward.enabled)
    assert cfg.actuators.valve_bias_mA == 12.8 and cfg.actuators.valve_ff_mA_per_m_s == 0.0


def test_config_rejects_limits_beyond_the_actuators():
    with pytest.raises(ValidationError, match=r"FA\.output_min/output_max"):
        PhasedPidConfig(FA=PidConfig(output_min=-3000.0, output_max=3000.0))
    with pytest.raises(ValidationError, match=r"BL\.output_min/output_max"):
        PhasedPidConfig(BL=PidConfig(output_min=-1.0, output_max=40.0))
    with pytest.raises(ValidationError, match="valve_bias_mA"):
        ActuatorConfig(valve_bias_mA=41.0)
    with pytest.raises(ValidationError, match="extra"):
        PhasedPidConfig(XX=PidConfig())


def test_pid_satisfies_the_stage_controller_protocol():
    assert isinstance(Pid(PidConfig()), StageController)


def test_safe_every_cycle_at_rest_resets_only_once():
    bl = RecordingController()
    ctl = PhasedController(PhasedPidConfig(), bl_controller=bl)
    ctl.update(Stage.BL, 0.01, 0.01, DT)
    bl.calls.clear()
    for _ in range(5):
        ctl.update(None, 0.0, 0.0, DT)
    calls = [c for c in bl.calls if c[0] == "reset"]
    assert calls == [("reset", 0.0, 0.0, 0.0)]
    # and after motion again, the next safe() resets again
    ctl.update(Stage.BL, 0.01, 0.01, DT)
    bl.calls.clear()
    ctl.safe()
    assert [c[0] for c in bl.calls] == ["reset"]
