"""The GA costs a candidate on the chain the press runs: one evaluation against the lockstep ``ControlLoop``.

The loop's run is scored here independently, scan by scan on the plant's true speed (the
criterion, the overshoot and the saturation of the tuning config), and must give the cost
``StageEvaluator`` gives the same gains from the same stage entry — on an ideal link at the
configured rate, and on the ``s7-1200`` timing at the rate ``rate_hz = "auto"`` picks there (the
read's data from a scan before its answer, the write landing milliseconds after the command).
A cycle's target counts from the moment its command is computed (the read's answer) to the next
cycle's.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fbpress.hil_sim.lockstep import LockstepSim
from fbpress.hil_sim.plant import PlantConfig
from fbpress.runtime.config import PressConfig, load_config, preset_path
from fbpress.runtime.loop import ControlLoop
from fbpress.runtime.stroke.stages import Stage
from fbpress.tuning.tune.sim import ARM_CYCLES, StageEvaluator, reference_stroke

CASES = {"ideal": ("ideal", 500.0, "none", False), "s7-1200": ("s7-1200", "auto", "none", False),
         "s7-1200-plc-damping": ("s7-1200", "auto", "feedforward", True), "s7-1200-preset": ("s7-1200",)}
"""Each run's S7 timing, ``loop.rate_hz``, ``control.preview`` (the PLC ramping the commands between blocks)
and ``control.pressure_feedback.plc_damping`` (the PLC damping the pump on the fast pressure every scan),
on the defaults' gains; ``s7-1200-preset``: ``runtime/presets/s7-1200.toml`` as shipped (those three, the
estimator's lead and the gains tuned for them)."""


@pytest.fixture(scope="module", params=list(CASES))
def case(request) -> str:
    return request.param


@pytest.fixture(scope="module")
def timing(case) -> str:
    return CASES[case][0]


PRESET = preset_path("s7-1200")


@pytest.fixture(scope="module")
def config(tmp_path_factory, case) -> PressConfig:
    d = (load_config(PRESET) if case == "s7-1200-preset" else PressConfig()).model_dump()
    d["telemetry"]["data_dir"] = str(tmp_path_factory.mktemp("data"))
    if case != "s7-1200-preset":
        _, d["loop"]["rate_hz"], d["control"]["preview"], d["control"]["pressure_feedback"]["plc_damping"] = CASES[case]
    # the stage's own cost: the next stage's term needs a second run per candidate and adds nothing here
    d["tuning"]["handover_weight"] = 0.0
    d["tuning"]["overshoot_weight"] = 1.5
    d["tuning"]["saturation_weight"] = 0.5
    return PressConfig.model_validate(d)


@pytest.fixture(scope="module")
def loop_run(config, timing):
    """One lockstep ControlLoop stroke: per cycle (when it computed, stage, target, commands); per scan (t, v)."""
    sim = LockstepSim(PlantConfig(), seed=0, s7_timing=timing, io_timeout_s=config.plc.io_timeout_s)
    scans: list[tuple[float, float]] = []
    plc_scan = sim.plc.scan

    def scan(t, plant):  # every PLC scan, after the plant has been integrated up to t
        scans.append((t, float(plant.v[0])))
        return plc_scan(t, plant)

    sim.plc.scan = scan
    answered: list[float] = []
    read_block = sim.link.read_block

    def read():  # the chain computes the cycle's command when the read's answer is back
        data = read_block()
        answered.append(sim.t)
        return data

    sim.link.read_block = read
    sim.set_inputs(cycle_start=False)
    loop = ControlLoop(config, sim.link, sim.clock)
    cycles: list[tuple[float, int, float, float, float]] = []
    loop.observer = lambda lp: cycles.append(
        (answered[-1], int(lp.machine.stage), lp.chain.target_m_s, lp.cmd.pump_rpm, lp.cmd.valve_mA)
    )
    loop.start()
    # cycle_start rises at the loop's ARM_CYCLES + 1-th cycle, as in tuning: set after the 4th cycle, an
    # ideal read of the 5th sees the scan before it; a read served later than its arrival sees it at the 5th
    for _ in range(ARM_CYCLES - 1 if timing == "ideal" else ARM_CYCLES):
        loop.tick()
    sim.set_inputs(cycle_start=True)
    while loop.stats.strokes < 1 and len(cycles) < 10_000:
        loop.tick()
    loop.stop()
    assert loop.stats.strokes == 1 and not loop.stats.faults
    assert (loop.period == 1.0 / 500.0) == (timing == "ideal")  # "auto" picked a slower rate on the S7-1200
    return np.array(cycles), np.array(scans)


@pytest.fixture(scope="module")
def ref(config, timing):
    """The tuning's reference stroke with the config's gains: the stage entries every candidate starts from
    (deterministic for the case; computed once per case, not once per stage)."""
    return reference_stroke(config, PlantConfig(), noise_seed=0, timing=timing)


def _loop_cost(config: PressConfig, stage: str, cycles: np.ndarray, scans: np.ndarray) -> float:
    """The tuning cost of ``stage`` in the loop's run: criterion × (1 + w_o · overshoot + w_s · saturation)."""
    code = int(Stage[stage])
    t_c, st, target, pump, valve = cycles.T
    inside = np.flatnonzero(st == code)
    first, last = int(inside[0]), int(inside[-1])
    assert np.all(st[first : last + 1] == code)  # one stretch
    t0 = t_c[first]
    tc = config.tuning
    weigh = {"itae": lambda t, e: (t - t0) * abs(e), "iae": lambda t, e: abs(e), "ise": lambda t, e: e * e}
    criterion = weigh[tc.criterion]  # the config's (the preset tunes on ISE)
    pid = getattr(config.control, stage)
    u = valve if stage == "BL" else pump
    sat = np.mean((u[first : last + 1] <= pid.output_min) | (u[first : last + 1] >= pid.output_max))
    plateau = _plateau(config, stage)
    direction = math.copysign(1.0, plateau)
    dts = _scan_period(scans)
    J, peak = 0.0, -math.inf
    for k in range(first, last + 1):
        # the scans this cycle's target holds for: after its command was computed, up to the next one's
        for t, v in scans[(scans[:, 0] > t_c[k] + 1e-12) & (scans[:, 0] <= t_c[k + 1] + 1e-12)]:
            e = target[k] - v
            J += criterion(t, e) * dts
            peak = max(peak, direction * (v - plateau))
    overshoot = max(peak, 0.0) / abs(plateau)
    return J * (1.0 + tc.overshoot_weight * overshoot + tc.saturation_weight * sat)


def _plateau(config: PressConfig, stage: str) -> float:
    from fbpress.runtime.stroke.profile import SpeedProfile

    return SpeedProfile(config.profile).plateau(Stage[stage])


def _scan_period(scans: np.ndarray) -> float:
    d = np.diff(scans[:, 0])
    assert np.allclose(d, d[0], rtol=0, atol=1e-12)
    return float(d[0])


@pytest.mark.parametrize("stage", ["FA", "DT", "BL", "FR"])
def test_a_candidates_cost_is_the_cost_of_the_control_loop_with_its_gains(config, loop_run, ref, timing, stage):
    cycles, scans = loop_run
    ev = StageEvaluator(config, PlantConfig(), ref.entries[stage], timing=timing)
    g = getattr(config.control, stage).gains
    ga = ev.evaluate(np.array([[g.Kp, g.Ki, g.Kd]]))
    assert ga.finished[0]
    loop = _loop_cost(config, stage, cycles, scans)
    assert loop > 0.0
    assert abs(ga.cost[0] - loop) <= 1e-9 * loop, (ga.cost[0], loop)


def test_the_comparison_sees_other_gains(config, loop_run, ref, timing):
    """The same scoring tells another candidate apart: the check above is not blind."""
    cycles, scans = loop_run
    ev = StageEvaluator(config, PlantConfig(), ref.entries["FA"], timing=timing)
    g = config.control.FA.gains
    other = ev.evaluate(np.array([[g.Kp * 0.5, g.Ki * 0.5, g.Kd]]))
    loop = _loop_cost(config, "FA", cycles, scans)
    assert abs(other.cost[0] - loop) > 1e-3 * loop
