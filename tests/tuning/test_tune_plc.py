"""The vectorised PLC output logic of the tuner agrees with the soft-PLC, scan by scan."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fbpress.hil_sim.plc import PlcConfig, SoftPlc
from fbpress.runtime.plc.layout import PcToPlc
from fbpress.tuning.tune.plc import KS_BL, KS_FR, KS_NONE, PopulationPlc, ks_code

_STAGES = (None, "FA", "DT", "BL", "FR")


class _Readings:
    """The plant quantities the soft-PLC reads (one plant)."""

    def __init__(self) -> None:
        self.x = np.zeros(1)
        self.p_m = np.zeros(1)
        self.p_f = np.zeros(1)
        self.p_s = np.zeros(1)
        self.source_stage = np.ones(1, dtype=int)
        self.slug_force_N = np.zeros(1)

    def sensor_position_m(self) -> np.ndarray:
        return self.x


def _scenario(rng: np.random.Generator, n: int):
    """Stage sequence with BL → FR edges, pressures crossing the decompression and interlock thresholds,
    positions crossing the tool zone, odd commands; the PC inactive only where it is in operation (IDLE)."""
    stages, t_stage = [], []
    while len(stages) < n:
        s = _STAGES[rng.integers(len(_STAGES))] if rng.random() < 0.5 else "BL"
        k = int(rng.integers(1, 40))
        stages += [s] * k
        if s == "BL":
            stages += ["FR"] * int(rng.integers(1, 600))  # FR after BL: the decompression runs
        t_stage.append(k)
    stages = stages[:n]
    p_m = np.clip(np.cumsum(rng.normal(0.0, 0.6e5, n)) + 10e5, -0.5e5, 250e5)
    pump = rng.uniform(-3200.0, 3200.0, n)
    valve = rng.uniform(-5.0, 45.0, n)
    odd = rng.random(n)
    pump[odd < 0.02] = math.nan
    valve[(odd > 0.02) & (odd < 0.04)] = math.inf
    x = np.clip(np.cumsum(rng.normal(0.0, 1e-3, n)) + 0.05, 0.0, 0.1)
    # the PLC-side damping: a gain (0 in some blocks) about a reference, against the fast pressure
    damp = rng.choice([0.0, 2.0, 3.5, 35.0], n)
    damp_ref = np.round(rng.uniform(0.0, 120.0, n))
    p_f = rng.uniform(0.0, 130e5, n)
    # Inactive as the runtime is: in IDLE before the first stroke or after a landing (FR), never mid-stroke
    # (that is a fault, and the soft-PLC's stop, which a tuning run never meets).
    active, last = np.ones(n, dtype=bool), None
    for k, st in enumerate(stages):
        if st is None and last in (None, "FR"):
            active[k] = rng.random() > 0.5
            if not active[k]:
                p_m[k] = min(p_m[k], 1e5)  # landed: the main cylinder is at tank pressure
        last = st if st is not None else last
    return stages, p_m, pump, valve, active, x, damp, damp_ref, p_f


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_outputs_equal_the_soft_plc_for_three_presses_with_their_own_inputs(seed):
    rng = np.random.default_rng(seed)
    n, P = 3000, 3
    cfg = PlcConfig()
    runs = [_scenario(rng, n) for _ in range(P)]
    plcs = [SoftPlc(cfg, pump_max_rpm=2500.0) for _ in range(P)]
    readings = [_Readings() for _ in range(P)]
    pop = PopulationPlc(P, cfg, pump_max_rpm=2500.0)
    dt = cfg.scan_period_s
    n_decompress = 0
    for k in range(n):
        t = k * dt
        ks = np.zeros(P, dtype=np.int8)
        pump, valve, active, p_m = np.zeros(P), np.zeros(P), np.zeros(P, dtype=bool), np.zeros(P)
        x_m, k_damp, ref, p_f = np.zeros(P), np.zeros(P), np.zeros(P), np.zeros(P)
        for i, (stages, pm, pu, va, ac, xs, dk, dr, pf) in enumerate(runs):
            s = stages[k]
            cmd = PcToPlc(
                pc_heartbeat=k + 1,
                pump_speed_rpm=pu[k],
                valve_current_mA=va[k],
                k_fa=s == "FA",
                k_dt=s == "DT",
                k_bl=s == "BL",
                k_fr=s == "FR",
                controller_active=bool(ac[k]),
                damping_rpm_per_bar=dk[k],
                damping_ref_bar=dr[k],
            )
            plcs[i].write_command(cmd)
            readings[i].p_m[0] = pm[k]
            readings[i].p_f[0] = pf[k]
            # the GA's blocks in the runtime's SI units, as PressHardware.write converts them
            k_damp[i], ref[i], p_f[i] = dk[k] / 1e5, dr[k] * 1e5, pf[k]
            readings[i].x[0] = xs[k]
            ks[i] = ks_code(cmd.k_fa, cmd.k_dt, cmd.k_bl, cmd.k_fr)
            pump[i], valve[i], active[i], p_m[i], x_m[i] = pu[k], va[k], ac[k], pm[k], xs[k]
        zero = np.zeros(P)
        preview = (zero, zero, np.zeros(P, dtype=np.int64), zero, k_damp, ref)
        pop.scan(t, ks, pump, valve, active, p_m, x_m, preview, k, p_f)
        for i in range(P):
            out = plcs[i].scan(t, readings[i])
            if k == 0:
                continue  # the soft-PLC's watchdog needs one heartbeat change before commands are live
            assert out.pump_rpm_cmd == pop.pump_rpm_cmd[i], (k, i)
            assert out.valve_mA == pop.valve_mA[i], (k, i)
            assert out.prefill_open == bool(pop.prefill_open[i]), (k, i)
            assert out.decompress_open == bool(pop.decompress_open[i]), (k, i)
            assert out.eject_enable == bool(pop.eject_enable[i]), (k, i)
            assert out.forces_cmd == pop.forces_cmd[i], (k, i)
            n_decompress += out.decompress_open
    assert n_decompress > 0  # the scenarios did exercise the decompression


def test_decompression_ends_on_low_pressure_and_the_prefill_stays_shut_meanwhile():
    cfg = PlcConfig()
    pop = PopulationPlc(1, cfg, pump_max_rpm=2500.0)
    one = np.ones(1, dtype=bool)

    def scan(t, ks, p_m):
        pop.scan(t, np.array([ks], dtype=np.int8), np.zeros(1), np.zeros(1), one, np.array([p_m]))

    scan(0.0, KS_BL, 150e5)
    assert not pop.prefill_open[0] and not pop.decompress_open[0]
    scan(0.001, KS_FR, 150e5)
    assert pop.decompress_open[0] and not pop.prefill_open[0] and pop.eject_enable[0]
    scan(0.002, KS_FR, cfg.decompress_done_Pa / 2)
    assert not pop.decompress_open[0] and pop.prefill_open[0]
    scan(0.003, KS_NONE, 0.0)
    assert pop.prefill_open[0] and not pop.eject_enable[0]


def test_state_round_trip_puts_every_press_in_the_state_of_one():
    pop = PopulationPlc(2, PlcConfig(), pump_max_rpm=2500.0)
    pop.scan(0.0, np.array([KS_BL, KS_NONE], dtype=np.int8), np.zeros(2), np.zeros(2), np.ones(2, bool), np.zeros(2))
    pop.scan(0.001, np.array([KS_FR, KS_NONE], dtype=np.int8), np.zeros(2), np.zeros(2), np.ones(2, bool),
             np.full(2, 100e5))
    s0 = pop.state(0)
    other = PopulationPlc(3, PlcConfig(), pump_max_rpm=2500.0)
    other.load(s0)
    assert all(other.state(i) == s0 for i in range(3))
    assert s0["decompress_open"] and s0["last_stage"] == KS_FR


def test_missing_pump_limit_is_an_error_that_names_it():
    with pytest.raises(ValueError, match="pump_max_rpm"):
        PopulationPlc(1, PlcConfig())
