"""FuzzyPid: a Pid whose gains follow the Mamdani rule base every cycle."""

from __future__ import annotations

import math

import numpy as np
import pytest

from runtime.fuzzy import FuzzyConfig, MamdaniEvaluator
from runtime.fuzzy_pid import FuzzyPid
from runtime.pid import Pid, PidConfig, PidGains

# BL of Table 4 in SI (× 0.4 mA), YB1 limits
BL = PidConfig(
    gains=PidGains(Kp=1770.90 * 0.4, Ki=0.016 * 0.4, Kd=49.83 * 0.4),
    output_min=0.0,
    output_max=40.0,
    slew_per_s=40.0 / 0.03,
)


def _all_ze() -> FuzzyConfig:
    row = " ".join(["ZE"] * 7)
    return FuzzyConfig(rules={"dkp": [row] * 7, "dki": [row] * 7, "dkd": [row] * 7})


def _signal(n: int = 400, seed: int = 1) -> list[tuple[float, float, float]]:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.002
    sp = 0.008 + 0.002 * (t > 0.3)
    meas = 0.008 * (1 - np.exp(-t / 0.05)) + 0.003 * np.sin(2 * np.pi * 7 * t) + rng.normal(0, 3e-4, n)
    dt = 0.002 * (1 + 0.2 * rng.uniform(-1, 1, n))  # measured periods jitter
    return list(zip(sp.tolist(), meas.tolist(), dt.tolist(), strict=True))


def test_all_zero_rules_reduce_to_the_plain_pid():
    """ΔK ≡ 0 (every rule says ZE): the fuzzy PID is the BL PID, cycle for cycle."""
    f = FuzzyPid(BL, _all_ze())
    p = Pid(BL)
    f.reset(12.8, 0.008, 0.0)
    p.reset(12.8, 0.008, 0.0)
    for sp, m, dt in _signal():
        assert f.update(sp, m, dt, 12.8) == pytest.approx(p.update(sp, m, dt, 12.8), abs=1e-9)
        assert f.gains == pytest.approx(p.gains, abs=1e-12)


def test_gains_follow_the_rule_base():
    """Each cycle: K = K0 + si·ΔK(e·k_e, ec·k_ec), with ec = −d(measurement)/dt (raw quotient here)."""
    cfg = FuzzyConfig(ec_filter_s=0.0)
    f = FuzzyPid(BL, cfg)
    ev = MamdaniEvaluator(cfg)
    base = BL.gains.Kp, BL.gains.Ki, BL.gains.Kd
    f.reset(10.0, 0.008, 0.006)
    m_prev = 0.006
    kps = set()
    for sp, m, dt in _signal(100):
        f.update(sp, m, dt, 12.8)
        e_u = (sp - m) * cfg.quantisation.e_per_m_s
        ec_u = -(m - m_prev) / dt * cfg.quantisation.ec_per_m_s2
        d = ev.evaluate(e_u, ec_u)
        want = [max(0.0, b + 0.4 * x) for b, x in zip(base, d, strict=True)]
        assert f.gains == pytest.approx(want, rel=1e-12, abs=1e-15)
        assert f.e_universe == pytest.approx(e_u) and f.ec_universe == pytest.approx(ec_u)
        m_prev = m
        kps.add(f.gains[0])
    assert len(kps) > 50  # the schedule really moved


def test_ec_from_error_sees_setpoint_steps_ec_from_measurement_does_not():
    f_meas = FuzzyPid(BL, FuzzyConfig())
    f_err = FuzzyPid(BL, FuzzyConfig(ec_source="error"))
    for f in (f_meas, f_err):
        f.reset(10.0, 0.008, 0.008)
        f.update(0.008, 0.008, 0.002, 12.8)
        f.update(0.010, 0.008, 0.002, 12.8)  # setpoint step, measurement still
    assert f_meas.ec_m_s2 == 0.0
    assert f_err.ec_m_s2 == pytest.approx(0.002 / (0.005 + 0.002))


def test_bumpless_reset_with_fuzzy_gains_active():
    f = FuzzyPid(BL, FuzzyConfig())
    f.reset(17.3, 0.010, 0.004)
    # the hand-over state really has a non-zero ΔKp·e, so a base-gain preload would bump
    assert abs((f.gains[0] - BL.gains.Kp) * 0.006) > 0.01
    assert f.update(0.010, 0.004, 0.002) == pytest.approx(17.3, abs=1e-12)
    assert f.pid.gains == (BL.gains.Kp, BL.gains.Ki, BL.gains.Kd)  # base restored after the preload


def test_phased_controller_hands_over_to_fuzzy_bl():
    phased = pytest.importorskip("runtime.phased")
    cfg = phased.PhasedPidConfig()
    fz = FuzzyPid(cfg.BL, FuzzyConfig())
    pc = phased.PhasedController(cfg, bl_controller=fz)
    pc.update("DT", 0.02, 0.019, 0.002)
    out = pc.update("BL", 0.008, 0.012, 0.002)
    assert out.pump_rpm == 0.0
    assert pc.controllers["BL"] is fz
    assert out.valve_mA == pytest.approx(fz.output)
    assert fz.gains != (cfg.BL.gains.Kp, cfg.BL.gains.Ki, cfg.BL.gains.Kd)
    assert fz.ec_m_s2 == 0.0  # the hand-over reset (error 0) does not make ec spike


def test_gain_limits_keep_gains_non_negative_and_bounded():
    # ΔKp universe far wider than Kp0: the rule base asks for negative Kp at large positive e
    wide = FuzzyConfig(universes={"dkp": [-6000.0, -4000.0, -2000.0, 0.0, 2000.0, 4000.0, 6000.0]})
    f = FuzzyPid(BL, wide)
    f.reset(0.0, 0.0, 0.0)
    f.update(0.02, 0.0, 0.002)  # e_u = 1.2 → clipped to PB: ΔKp ≈ NM…NB
    assert f.delta_gains[0] < -BL.gains.Kp
    assert f.gains[0] == 0.0
    capped = FuzzyConfig(
        universes={"dkp": [-6000.0, -4000.0, -2000.0, 0.0, 2000.0, 4000.0, 6000.0]},
        gain_limits={"Kp_min": 100.0, "Kp_max": 900.0, "Kd_max": 1.0},
    )
    g = FuzzyPid(BL, capped)
    g.reset(0.0, 0.0, 0.0)
    g.update(0.02, 0.0, 0.002)
    assert g.gains[0] == 100.0 and g.gains[2] == 1.0
    g.update(-0.02, 0.0, 0.002)  # e = NB, ec = 0 → ΔKp positive
    assert g.gains[0] == 900.0


def test_output_limits_and_anti_windup_are_the_pids():
    cfg = BL.model_copy(update={"gains": PidGains(Kp=300.0, Ki=2000.0, Kd=0.0), "slew_per_s": None})
    f = FuzzyPid(cfg, FuzzyConfig())
    f.reset(0.0, 0.0, 0.0)
    for _ in range(2000):  # 4 s far below target: output pinned at 40 mA
        u = f.update(0.02, 0.0, 0.002)
    assert u == 40.0 and f.saturated
    # error reverses: with back-calculation the output leaves the limit within a few cycles
    cycles = 0
    while f.update(0.0, 0.005, 0.002) >= 40.0 and cycles < 50:
        cycles += 1
    assert cycles < 10


@pytest.mark.parametrize(
    ("args", "name"),
    [
        ((math.nan, 0.0, 0.002, 0.0), "setpoint"),
        ((0.0, math.inf, 0.002, 0.0), "measurement"),
        ((0.0, 0.0, 0.002, math.nan), "feedforward"),
        ((0.0, 0.0, 0.0, 0.0), "dt"),
        ((0.0, 0.0, -0.002, 0.0), "dt"),
        ((0.0, 0.0, math.nan, 0.0), "dt"),
    ],
)
def test_bad_input_raises_and_changes_nothing(args, name):
    f = FuzzyPid(BL, FuzzyConfig())
    twin = FuzzyPid(BL, FuzzyConfig())
    for c in (f, twin):
        c.reset(12.0, 0.008, 0.005)
        c.update(0.008, 0.006, 0.002, 12.8)
    with pytest.raises(ValueError, match=name):
        f.update(*args)
    assert f.update(0.008, 0.007, 0.002, 12.8) == twin.update(0.008, 0.007, 0.002, 12.8)
    assert f.gains == twin.gains and f.ec_m_s2 == twin.ec_m_s2


def test_reset_refuses_non_finite():
    f = FuzzyPid(BL, FuzzyConfig())
    with pytest.raises(ValueError, match="measurement"):
        f.reset(0.0, 0.0, math.nan)
