"""control.pressure_terms and their use in the phased controller: damping, washout, pre-load, compression."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from fbpress.runtime.control.phased import ActuatorConfig, PhasedController, PhasedPidConfig
from fbpress.runtime.control.pid import PidGains
from fbpress.runtime.control.pressure_terms import (
    CompressionFeedforward,
    CompressionFeedforwardConfig,
    PreloadConfig,
    PressureFeedback,
    PressureFeedbackConfig,
)
from fbpress.runtime.stroke.stages import Stage

DT = 0.002
A_F = 0.0245
MASS = 15000.0
G = 9.81


@dataclass
class State:
    """A stand-in for fbpress.runtime.plc.hardware.PressState (the state interface)."""

    fast_pressure_Pa: float = 0.0
    main_pressure_Pa: float = 0.0


# ---------------------------------------------------------------------------
# A linear fast circuit: pump (first-order lag) → oil spring → slide mass.
# ---------------------------------------------------------------------------
def fast_circuit(term, n_cmd_ff: float, t_end: float = 1.0, h: float = 1e-4, damping_N_s_m: float = 30e3):
    """Euler simulation at 10 kHz with a 500 Hz controller; returns (t, v) sampled at the controller rate.

    ``term(p, dt) -> rpm`` is added to the constant command ``n_cmd_ff``; the slide starts at rest at
    its hold pressure, so the command step excites the 11 Hz oil-column mode.
    """
    c_h = 0.011 / 1.18e9  # V/E of the fast circuit [m³/Pa]
    q_per_rpm = 1e-4 / 60.0
    v, p, n = 0.0, MASS * G / A_F, 0.0
    cmd = n_cmd_ff
    steps = round(DT / h)
    ts, vs = [], []
    for k in range(round(t_end / DT)):
        cmd = n_cmd_ff + term(p, DT)
        for _ in range(steps):
            n += h * (cmd - n) / 0.005
            a = (A_F * p - MASS * G - damping_N_s_m * v) / MASS
            v += h * a
            p += h * (q_per_rpm * n - A_F * v) / c_h
        ts.append((k + 1) * DT)
        vs.append(v)
    return np.array(ts), np.array(vs)


def decay_ratio(t: np.ndarray, v: np.ndarray, v_end: float) -> float:
    """Ratio of the second to the first overshoot peak of v around v_end (small = well damped)."""
    e = v - v_end
    peaks = [abs(e[i]) for i in range(1, len(e) - 1) if abs(e[i]) >= abs(e[i - 1]) and abs(e[i]) > abs(e[i + 1])]
    return peaks[1] / peaks[0] if len(peaks) > 1 and peaks[0] > 0 else 0.0


def test_pressure_feedback_damps_the_oil_column_mode_and_leaves_no_offset():
    n_ff = 60.0 * A_F * 0.05 / 1e-4  # 50 mm/s
    t, v_open = fast_circuit(lambda p, dt: 0.0, n_ff)
    fb = PressureFeedback(PressureFeedbackConfig(load_model=False), MASS, A_F)
    fb.prime(MASS * G / A_F, 0.05)
    t, v_fb = fast_circuit(lambda p, dt: fb.update(p, 0.05, dt), n_ff)
    v_end = 0.05  # the pump is a flow source: it sets the steady speed
    assert decay_ratio(t, v_open, v_end) > 0.5  # lightly damped without the term: it still rings after 1 s
    late = t > 0.2
    ringing_open = np.sqrt(np.mean((v_open[late] - v_end) ** 2))
    ringing_fb = np.sqrt(np.mean((v_fb[late] - v_end) ** 2))
    assert ringing_fb < 0.1 * ringing_open  # with it the ringing has died out
    assert v_fb.max() - v_end < 0.3 * (v_open.max() - v_end)  # and the first overshoot is much smaller
    # washout: once the motion is steady the term has gone, the speed is the feed-forward's
    assert abs(fb.output_rpm) < 1.0
    assert v_fb[-1] == pytest.approx(0.05, rel=0.01)


def test_disabled_pressure_feedback_is_zero():
    fb = PressureFeedback(PressureFeedbackConfig(enabled=False), MASS, A_F)
    fb.prime(0.0, 0.0)
    assert fb.update(5e6, 0.1, DT) == 0.0


def test_load_model_keeps_the_term_quiet_on_a_commanded_ramp():
    """A pressure that rises exactly as the load model says (inertia + friction) is not fed back."""
    cfg = PressureFeedbackConfig(acceleration_filter_s=0.0)
    fb = PressureFeedback(cfg, MASS, A_F, viscous_N_s_per_m=50e3, drag_N_s2_per_m2=6.4e5)
    p0 = MASS * G / A_F
    fb.prime(p0, 0.0)
    bare = PressureFeedback(PressureFeedbackConfig(load_model=False), MASS, A_F)
    bare.prime(p0, 0.0)
    a = 1.5
    worst = worst_bare = 0.0
    for k in range(1, 60):
        v = a * k * DT
        p = p0 + (MASS * a + 50e3 * v + 6.4e5 * v * abs(v)) / A_F
        worst = max(worst, abs(fb.update(p, v, DT)))
        worst_bare = max(worst_bare, abs(bare.update(p, v, DT)))
    assert worst < 1e-6 * cfg.gain_rpm_per_Pa * p0 + 1e-6
    assert worst_bare > 100.0  # without the model the same ramp is braked by hundreds of rpm


def test_prime_sets_the_pressure_the_term_regulates_to():
    fb = PressureFeedback(PressureFeedbackConfig(), MASS, A_F)
    fb.prime(5.2e6, 0.0)
    u = fb.update(0.0, 0.0, DT)  # fast cylinders empty: push oil in
    assert u == pytest.approx(3.5e-4 * 5.2e6 * fb.config.washout_s / (fb.config.washout_s + DT), rel=1e-9)


def test_compression_feedforward_is_the_compression_flow_as_a_speed():
    c = CompressionFeedforward(
        CompressionFeedforwardConfig(enabled=True, filter_s=0.005, fraction=1.0), 0.059, 1.2e9, 0.48
    )
    c.reset(0.0)
    rate = 5e7  # 500 bar/s
    for k in range(1, 200):
        v = c.update(rate * k * DT, DT)
    assert v == pytest.approx(0.059 / 1.2e9 * rate / 0.48, rel=1e-6)
    off = CompressionFeedforward(CompressionFeedforwardConfig(enabled=False), 0.059, 1.2e9, 0.48)
    assert off.update(1e7, DT) == 0.0


# ---------------------------------------------------------------------------
# In the phased controller
# ---------------------------------------------------------------------------
def test_without_a_state_interface_the_controller_is_the_plain_phased_pid():
    plain = PhasedController(
        PhasedPidConfig(
            pressure_feedback=PressureFeedbackConfig(enabled=False),
            preload=PreloadConfig(enabled=False),
            compression_feedforward=CompressionFeedforwardConfig(enabled=False),
        ),
        measured_pressures=True,
    )
    st = State()
    no_state = PhasedController(PhasedPidConfig())
    assert not no_state.pressure_terms_active and plain.pressure_terms_active
    steps = [(Stage.FA, 0.05, 0.04)] * 5 + [(Stage.DT, 0.02, 0.03)] * 5 + [(Stage.BL, 0.01, 0.012)] * 5
    for stage, target, speed in steps:
        a, b = plain.update(stage, target, speed, DT, state=st), no_state.update(stage, target, speed, DT)
        assert (a.pump_rpm, a.valve_mA) == (b.pump_rpm, b.valve_mA)


def test_fa_from_rest_preloads_up_to_break_away_then_hands_the_ramp_to_the_speed_loop():
    st = State(fast_pressure_Pa=0.0)
    cfg = PhasedPidConfig()
    ctl = PhasedController(cfg, measured_pressures=True)
    a = cfg.actuators
    p_pre = a.hold_up_Pa + cfg.preload.margin_Pa
    n = [ctl.update(Stage.FA, 0.0, 0.0, DT, state=st).pump_rpm for _ in range(40)]
    assert ctl.preloading
    # the pump runs up at its slew limit, never beyond its range, never backwards
    assert n[0] == pytest.approx(cfg.FA.slew_per_s * DT)
    assert np.all(np.diff(n) >= 0) and max(n) <= a.pump_max_rpm
    # near the pre-load pressure the pressure loop asks for little: gain × remaining pressure
    st.fast_pressure_Pa = p_pre - 1e5
    for _ in range(100):
        u = ctl.update(Stage.FA, 0.0, 0.0, DT, state=st).pump_rpm
    assert u == pytest.approx(cfg.preload.gain_rpm_per_Pa * 1e5)
    # the ramp starts (target > 0): the speed loop keeps what the pre-load held above the feed-forward
    # of the slide's speed, and the ramp's feed-forward and the P action act at once (a target that
    # leads the slide, as the command for when it acts does)
    ff = ctl.feedforward_for
    kp = ctl.controllers[Stage.FA].gains[0]
    u2 = ctl.update(Stage.FA, 0.006, 0.004, DT, state=st).pump_rpm
    assert not ctl.preloading
    expected = u + ff(Stage.FA, 0.006) - ff(Stage.FA, 0.004) + kp * (0.006 - 0.004)
    assert u2 == pytest.approx(expected, abs=1e-6)
    assert u2 > u + 10.0  # not held at the pre-load's last command for a cycle


def test_preload_is_skipped_when_disabled_or_fa_is_entered_moving():
    st = State(fast_pressure_Pa=0.0)
    ctl = PhasedController(PhasedPidConfig(preload=PreloadConfig(enabled=False)), measured_pressures=True)
    ctl.update(Stage.FA, 0.0, 0.0, DT, state=st)
    assert not ctl.preloading
    ctl = PhasedController(PhasedPidConfig(), measured_pressures=True)
    ctl.update(Stage.FR, -0.05, -0.05, DT, state=st)
    ctl.update(Stage.FA, 0.0, 0.0, DT, state=st)  # FR → FA: same actuator, continuing
    assert not ctl.preloading


def test_fr_entry_pushes_oil_in_when_the_fast_cylinders_are_empty():
    st = State(fast_pressure_Pa=0.0, main_pressure_Pa=8e6)
    cfg = PhasedPidConfig(FR=PhasedPidConfig().FR.model_copy(update={"gains": PidGains(), "slew_per_s": None}))
    ctl = PhasedController(cfg, measured_pressures=True)
    ctl.update(Stage.BL, 0.01, 0.01, DT, state=st)
    out = ctl.update(Stage.FR, 0.01, 0.01, DT, state=st)
    k = cfg.pressure_feedback.gain_rpm_per_Pa
    tau = cfg.pressure_feedback.washout_s
    assert ctl.pressure_rpm == pytest.approx(k * cfg.actuators.hold_down_Pa * tau / (tau + DT), rel=1e-3)
    assert out.pump_rpm == pytest.approx(ctl.feedforward_for(Stage.FR, 0.01) + ctl.pressure_rpm)
    measured = PhasedController(
        PhasedPidConfig(pressure_feedback=PressureFeedbackConfig(fr_prime="measured")), measured_pressures=True
    )
    measured.update(Stage.BL, 0.01, 0.01, DT, state=st)
    measured.update(Stage.FR, 0.01, 0.01, DT, state=st)
    assert abs(measured.pressure_rpm) < 1.0


def test_bl_compression_feedforward_opens_on_rising_and_closes_on_falling_main_pressure():
    st = State(main_pressure_Pa=1e5)
    cfg = PhasedPidConfig(
        BL=PhasedPidConfig().BL.model_copy(update={"gains": PidGains(), "slew_per_s": None}),
        compression_feedforward=CompressionFeedforwardConfig(enabled=True),
    )
    ctl = PhasedController(cfg, measured_pressures=True)
    ref = PhasedController(cfg)  # no state: no compression term
    for k in range(200):
        st.main_pressure_Pa = 1e5 + 5e7 * k * DT  # 500 bar/s: the load builds up
        u = ctl.update(Stage.BL, 0.01, 0.01, DT, state=st).valve_mA
        u0 = ref.update(Stage.BL, 0.01, 0.01, DT).valve_mA
    a = cfg.actuators
    extra = (
        cfg.compression_feedforward.fraction
        * a.valve_ff_mA_per_m_s
        * a.main_oil_volume_m3
        / a.oil_bulk_modulus_Pa
        * 5e7
        / a.main_cylinder_area_m2
    )
    assert u - u0 == pytest.approx(extra, rel=1e-3)
    for _ in range(5):  # breakthrough: the main pressure collapses (≈ 4000 bar/s on the plant)
        st.main_pressure_Pa -= 8e5
        u = ctl.update(Stage.BL, 0.01, 0.01, DT, state=st).valve_mA
    assert u == 0.0


@pytest.mark.parametrize("field", ["fast_pressure_Pa", "main_pressure_Pa"])
def test_a_non_finite_pressure_raises_and_changes_nothing(field):
    st = State(fast_pressure_Pa=6e6, main_pressure_Pa=1e6)
    cfg = PhasedPidConfig(compression_feedforward=CompressionFeedforwardConfig(enabled=True))
    ctl = PhasedController(cfg, measured_pressures=True)
    stage = Stage.FA if field == "fast_pressure_Pa" else Stage.BL
    ctl.update(stage, 0.02, 0.02, DT, state=st)
    before = (ctl.outputs.pump_rpm, ctl.outputs.valve_mA, ctl.stage, ctl.pressure_rpm)
    setattr(st, field, math.nan)
    with pytest.raises(ValueError, match=field):
        ctl.update(stage, 0.02, 0.02, DT, state=st)
    assert (ctl.outputs.pump_rpm, ctl.outputs.valve_mA, ctl.stage, ctl.pressure_rpm) == before


def test_a_pressure_no_active_term_uses_is_not_read():
    st = State(fast_pressure_Pa=math.nan, main_pressure_Pa=math.nan)
    cfg = PhasedPidConfig(compression_feedforward=CompressionFeedforwardConfig(enabled=False))
    ctl = PhasedController(cfg, measured_pressures=True)
    assert ctl.update(Stage.BL, 0.01, 0.01, DT, state=st).valve_mA > 0.0
    with pytest.raises(ValueError, match="fast_pressure_Pa"):
        ctl.update(Stage.FR, -0.05, -0.05, DT, state=st)


def test_hold_pressures_follow_the_press_data():
    a = ActuatorConfig(slide_mass_kg=10000.0, breakaway_force_N=10e3, fast_cylinder_area_m2=0.02)
    assert a.hold_up_Pa == pytest.approx((10000.0 * 9.81 + 10e3) / 0.02)
    assert a.hold_down_Pa == pytest.approx((10000.0 * 9.81 - 10e3) / 0.02)


def test_compressibility_feedforward_delivers_the_flow_the_load_pressure_change_compresses():
    """While the commanded acceleration builds up, the load pressure rises; the pump gets V/E of its rate."""
    k = 0.011 / 1.2e9 * 60.0 / 1e-4  # rpm per (Pa/s)
    cfg = PressureFeedbackConfig(acceleration_filter_s=0.0)
    fb = PressureFeedback(cfg, MASS, A_F, rpm_per_Pa_s=k)
    fb.prime(MASS * G / A_F, 0.0)
    jerk = 30.0  # m/s³: the acceleration ramps up, the inertia pressure with it
    v = a = 0.0
    for _ in range(20):
        a += jerk * DT
        v += a * DT
        p = MASS * G / A_F + MASS * a / A_F  # the fast pressure follows the load exactly
        fb.update(p, v, DT)
    assert fb.compression_rpm == pytest.approx(k * MASS * jerk / A_F, rel=0.02)
    assert abs(fb.feedback_rpm) < 1e-6 * fb.compression_rpm + 1e-9  # the feedback itself stays quiet
    off = PressureFeedback(PressureFeedbackConfig(compressibility_feedforward=False), MASS, A_F, rpm_per_Pa_s=k)
    off.prime(0.0, 0.0)
    off.update(0.0, 0.01, DT)
    assert off.compression_rpm == 0.0
