"""The feed-forward's lead over P1's own lag (``control.actuators.pump_lag_s``)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError

from fbpress.hil_sim.lockstep import LockstepSim
from fbpress.runtime.config import PressConfig, load_config, preset_path
from fbpress.runtime.control.phased import PhasedController, PhasedPidConfig
from fbpress.runtime.loop import ControlLoop
from fbpress.runtime.stroke.stages import Stage

PRESET = preset_path("s7-1200")
LAG = 0.005


def _stroke(tmp_path, lag_s: float, run_strokes) -> list[tuple]:
    """One lockstep stroke of the s7-1200 preset on its timing with ``pump_lag_s``; a row per cycle."""
    d = load_config(PRESET).model_dump()
    d["telemetry"]["data_dir"] = str(tmp_path)
    d["control"]["actuators"]["pump_lag_s"] = lag_s
    cfg = PressConfig.model_validate(d)
    sim = LockstepSim(seed=0, s7_timing="s7-1200", io_timeout_s=cfg.plc.io_timeout_s)
    loop = ControlLoop(cfg, sim.link, sim.clock)
    rows: list[tuple] = []

    def observe(lp: ControlLoop) -> None:
        ch = lp.chain
        rows.append((
            lp.machine.stage, ch.target_m_s, ch.command_target_m_s, ch.feedforward_target_m_s,
            lp.controller.feedforward, lp.controller.preloading, lp.cmd.pump_rpm, float(sim.plant.v[0]),
        ))

    loop.observer = observe
    run_strokes(sim, loop, 1, max_cycles=2000)
    assert loop.stats.strokes == 1 and not loop.stats.faults
    return rows, cfg


@pytest.fixture(scope="module")
def strokes(tmp_path_factory, run_strokes):
    return {lag: _stroke(tmp_path_factory.mktemp(f"lag{lag}"), lag, run_strokes) for lag in (0.0, LAG)}


def test_the_pumps_feedforward_looks_its_lag_ahead_along_the_ramp(strokes):
    rows, cfg = strokes[LAG]
    accel = cfg.profile.fa_accel_m_s2
    ctl = PhasedController(cfg.control)
    fa = [r for r in rows if r[0] is Stage.FA and not r[5]]
    # FA's ramp at its constant acceleration: the feed-forward's target is accel × lag ahead of the PID's
    ramp = [r for r in fa if r[2] > 0.04 and r[3] < 0.11 and r[3] > r[2]]
    assert len(ramp) >= 3
    for r in ramp:
        assert r[3] - r[2] == pytest.approx(accel * LAG, rel=1e-6)
        assert r[4] == pytest.approx(ctl.feedforward_for(Stage.FA, r[3]), rel=1e-9)
    # on a plateau there is nothing to lead
    dt = [r for r in rows if r[0] is Stage.DT and r[2] == cfg.profile.dt_speed_m_s]
    assert len(dt) > 10 and all(r[3] == r[2] for r in dt)
    # YB1's stage: the pump is not what moves the slide, no lead
    bl = [r for r in rows if r[0] is Stage.BL]
    assert bl and all(r[3] == r[2] for r in bl)


def test_the_preload_before_lift_off_is_not_led(strokes):
    off, _ = strokes[0.0]
    on, _ = strokes[LAG]
    pre_on = [r for r in on if r[0] is Stage.FA and r[5]]
    assert pre_on and all(r[3] == r[2] == 0.0 for r in pre_on)
    # nothing differs until FA's ramp starts: the same commands cycle for cycle
    n = next(i for i, r in enumerate(on) if r[0] is Stage.FA and not r[5])
    assert [r[6] for r in on[:n]] == [r[6] for r in off[:n]]


def test_the_lead_moves_the_slide_earlier_along_the_ramp(strokes):
    def ramp_up(rows, cfg) -> list[tuple]:
        # FA's ramp up (not its deceleration), from the ramp's start
        fa = [r for r in rows if r[0] is Stage.FA and not r[5]]
        return fa[: next(i for i, r in enumerate(fa) if r[1] == cfg.profile.fa_speed_m_s)]

    lagging, cfg = strokes[0.0]
    led, _ = strokes[LAG]
    a, b = ramp_up(lagging, cfg), ramp_up(led, cfg)
    n = min(len(a), len(b))
    assert n >= 5
    # the same cycles of both strokes (the link's timing and the profile's clock do not depend on the
    # commands): along the ramp the led slide is faster by a good part of accel × lag
    assert [r[1] for r in a[:n]] == [r[1] for r in b[:n]]
    ahead = np.mean([rb[7] - ra[7] for ra, rb in zip(a[:n], b[:n], strict=True)])
    assert ahead > cfg.profile.fa_accel_m_s2 * LAG / 3


def test_a_non_finite_feedforward_target_is_refused_and_changes_nothing():
    ctl = PhasedController(PhasedPidConfig(), measured_pressures=False)
    ctl.update(Stage.DT, 0.02, 0.02, 0.002, ff_target_m_s=0.021)
    assert ctl.feedforward == pytest.approx(ctl.feedforward_for(Stage.DT, 0.021))
    before = (ctl.outputs.pump_rpm, ctl.feedforward, ctl.stage)
    with pytest.raises(ValueError, match="ff_target_m_s"):
        ctl.update(Stage.DT, 0.02, 0.02, 0.002, ff_target_m_s=math.nan)
    assert (ctl.outputs.pump_rpm, ctl.feedforward, ctl.stage) == before


@pytest.mark.parametrize("value", [-0.001, 0.06, math.inf])
def test_pump_lag_is_bounded(value):
    with pytest.raises(ValidationError, match="pump_lag_s"):
        PhasedPidConfig.model_validate({"actuators": {"pump_lag_s": value}})
