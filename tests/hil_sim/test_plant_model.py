"""The Plant as a whole: rest, actuators, stops, source, slug, sensor, inputs, backends."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fbpress.hil_sim.plant import Plant, PlantConfig, PlantInputs, load_plant_config
from fbpress.hil_sim.plant.backends import numba_available
from fbpress.hil_sim.plant.equations import STATE_NAMES, S

CFG = PlantConfig()


def _run(plant: Plant, u: PlantInputs, seconds: float, every: int = 10):
    """Step for ``seconds`` and return (t, x, v, p_m, p_f) samples."""
    out = []
    for _ in range(round(seconds / plant.dt / every)):
        plant.step(u, every)
        out.append((plant.t, plant.x[0], plant.v[0], plant.p_m[0], plant.p_f[0]))
    return np.array(out)


def test_rest_is_an_equilibrium():
    p = Plant(CFG)
    tr = _run(p, PlantInputs.zeros(1), 0.3)
    assert np.all(tr[:, 1] == 0.0) and np.all(tr[:, 2] == 0.0)
    assert p.source_stage[0] == 1 and p.source_switches[0] == 0
    assert p.p_s[0] == pytest.approx(CFG.source.precharge_Pa[0] * CFG.source.charge_ratio)


def test_pump_lifts_the_slide_at_the_volumetric_speed():
    p = Plant(CFG)
    u = PlantInputs.zeros(1)
    rpm = 600.0
    u.pump_rpm_cmd[:] = rpm
    tr = _run(p, u, 1.5)
    v_kin = CFG.pump.displacement_m3_per_rev * rpm / 60.0 / CFG.fast_cylinder.area_m2
    late = tr[tr[:, 0] > 1.0]
    assert np.mean(late[:, 2]) == pytest.approx(v_kin, rel=0.02)
    # weight carried by the fast cylinder; the open prefill valve lets the main cylinder suck
    assert np.mean(late[:, 4]) * CFG.fast_cylinder.area_m2 == pytest.approx(
        CFG.slide.mass_kg * CFG.slide.gravity_m_s2, rel=0.2
    )
    A_m, v = CFG.main_cylinder.area_m2, late[-1, 2]
    C_pf = CFG.main_cylinder.prefill_rated_flow_m3_s / math.sqrt(CFG.main_cylinder.prefill_rated_dp_Pa)
    assert late[-1, 3] == pytest.approx(-((A_m * v / C_pf) ** 2), rel=0.05)


def test_slide_falls_onto_the_bdc_stop_and_stays_there():
    p = Plant(CFG)
    u = PlantInputs.zeros(1)
    u.pump_rpm_cmd[:] = 1500.0
    _run(p, u, 0.6)
    assert p.x[0] > 0.01
    u.pump_rpm_cmd[:] = -2500.0
    tr = _run(p, u, 1.5)
    assert tr[:, 1].min() == 0.0 and p.x[0] == 0.0 and p.v[0] == 0.0


def test_valve_below_dead_band_passes_nothing():
    p = Plant(CFG)
    u = PlantInputs.zeros(1)
    u.prefill_open[:] = False
    u.valve_mA[:] = 0.9 * CFG.valve.dead_band_mA
    _run(p, u, 0.2)
    assert p.valve_flow_m3_s[0] == 0.0 and p.x[0] == 0.0
    u.valve_mA[:] = 12.8
    _run(p, u, 0.3)
    assert p.valve_flow_m3_s[0] > 0.0 and p.x[0] > 0.0


def test_stage_one_drains_while_the_valve_feeds():
    p = Plant(CFG)
    u = PlantInputs.zeros(1)
    u.prefill_open[:] = False
    u.valve_mA[:] = 40.0
    p_s0 = p.p_s[0]
    _run(p, u, 1.0)
    assert p.source_stage[0] == 1
    assert p.p_s[0] < p_s0  # gas expanded as oil left


def test_decompression_empties_the_main_cylinder():
    p = Plant(CFG)
    u = PlantInputs.zeros(1)
    u.prefill_open[:] = False
    u.valve_mA[:] = 40.0
    while p.x[0] < CFG.tool.touch_position_m + 1e-3:
        p.step(u, 100)
    _run(p, u, 0.2)  # into the tool: pressure builds
    assert p.p_m[0] > 20e5
    u.valve_mA[:] = 0.0
    u.decompress_open[:] = True
    u.forces_cmd[:] = 0.0  # the PLC releases the V-ring/counter with BL's decompression
    tr = _run(p, u, 0.3)
    # down to what holds the slide's weight, which then sinks through the decompression valve
    w = CFG.slide.mass_kg * CFG.slide.gravity_m_s2 / CFG.main_cylinder.area_m2
    assert tr[-1, 3] < 1.1 * w and tr[-1, 2] < 0.0
    assert p.force_process_N[0] == 0.0  # V-ring/counter released, elastic contact unloaded


def test_the_vring_counter_forces_follow_their_setpoint_along_the_valves_ramp():
    p = Plant(CFG)
    u = PlantInputs.zeros(1)
    u.prefill_open[:] = False
    u.valve_mA[:] = 40.0
    while p.x[0] < CFG.tool.touch_position_m + 0.5 * CFG.tool.clamp_travel_m:
        p.step(u, 10)
    u.valve_mA[:] = 0.0  # YB1 closed: the main cylinder holds the slide where it is
    _run(p, u, 0.05)
    assert p.state("h")[0] == 1.0
    ramp = CFG.tool.vring_counter_ramp_s
    u.forces_cmd[:] = 0.4
    _run(p, u, 0.25 * ramp, every=1)
    assert p.state("h")[0] == pytest.approx(0.75, abs=0.01)  # a ramp, not a step
    _run(p, u, ramp, every=1)
    assert p.state("h")[0] == pytest.approx(0.4)  # and it stops at the setpoint
    u.forces_cmd[:] = 1.0
    _run(p, u, ramp, every=1)
    assert p.state("h")[0] == pytest.approx(1.0)
    # out of range is the valve's range, 0..1
    u.forces_cmd[:] = -3.0
    _run(p, u, 1.5 * ramp, every=1)
    assert p.state("h")[0] == 0.0


def test_slug_is_felt_before_the_tool_closes():
    cfg = CFG.with_slug(0.003)
    p = Plant(cfg)
    u = PlantInputs.zeros(1)
    u.pump_rpm_cmd[:] = 400.0  # ≈16 mm/s up
    x_slug = cfg.tool.touch_position_m - 0.003
    while p.x[0] < x_slug - 1e-4 and p.t < 10:
        p.step(u, 10)
    assert p.slug_force_N[0] == 0.0
    for _ in range(300):
        p.step(u, 10)
    assert p.slug_force_N[0] > 50e3
    assert p.x[0] < cfg.tool.touch_position_m and p.force_process_N[0] == 0.0
    p.set_slug_thickness_m(0.0)
    p.step(u, 1)
    assert p.slug_force_N[0] == 0.0


def test_set_slug_thickness_validates():
    p = Plant(CFG)
    with pytest.raises(ValueError, match="slug_thickness_m"):
        p.set_slug_thickness_m(0.07)
    with pytest.raises(ValueError, match="slug_thickness_m"):
        p.set_slug_thickness_m(float("nan"))


def test_ejection_fires_once_going_down():
    p = Plant(CFG)
    u = PlantInputs.zeros(1)
    u.eject_enable[:] = True
    u.pump_rpm_cmd[:] = 1500.0
    while p.x[0] < CFG.ejection.trigger_position_m + 0.005:
        p.step(u, 10)
    assert p.state("ej_timer")[0] == 0.0  # passing up does not fire
    u.pump_rpm_cmd[:] = -1500.0
    fired_at = None
    while p.x[0] > 0.005:
        p.step(u, 1)
        if fired_at is None and p.state("ej_timer")[0] > 0:
            fired_at = p.x[0]
    assert fired_at == pytest.approx(CFG.ejection.trigger_position_m, abs=1e-3)


# ------------------------------------------------------------------ sensor
def _sensor_run(p: Plant, n_samples: int):
    u = PlantInputs.zeros(1)
    u.pump_rpm_cmd[:] = 800.0
    per = round(CFG.sensor.sample_period_s / p.dt)
    xs, ms = [], []
    for _ in range(n_samples):
        xs.append(p.x[0])
        p.step(u, per)
        ms.append(p.sensor_position_m()[0])
    return np.array(xs), np.array(ms)


def test_sensor_is_delayed_quantised_noisy_and_nonlinear():
    p = Plant(CFG, seed=3)
    xs, ms = _sensor_run(p, 3000)
    res = CFG.sensor.resolution_m
    assert np.allclose(ms / res, np.rint(ms / res), atol=1e-6)
    # reading k (taken after step k) is the sample captured at the start of step k: one sample late
    s = CFG.sensor
    err = ms - (xs + s.nonlinearity_m * np.sin(2 * np.pi * xs / s.nonlinearity_period_m))
    moving = xs > 0.002
    q_var = res**2 / 12
    assert np.std(err[moving]) == pytest.approx(math.sqrt(s.noise_std_m**2 + q_var), rel=0.1)
    assert abs(np.mean(err[moving])) < 0.3e-6


def test_sensor_is_deterministic_per_seed_and_per_plant():
    a = _sensor_run(Plant(CFG, seed=5), 200)[1]
    b = _sensor_run(Plant(CFG, seed=5), 200)[1]
    c = _sensor_run(Plant(CFG, seed=6), 200)[1]
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    p = Plant(CFG, seed=5)
    p2 = _sensor_run(p, 100)[1]
    p.reset()
    assert np.array_equal(_sensor_run(p, 100)[1], p2)


# ------------------------------------------------------------------ inputs and construction
def test_bad_inputs_name_the_field_and_step_nothing():
    p = Plant(CFG)
    u = PlantInputs.zeros(1)
    u.valve_mA = np.array([float("nan")])
    with pytest.raises(ValueError, match=r"valve_mA\[0\]"):
        p.step(u)
    u = PlantInputs.zeros(1)
    u.pump_rpm_cmd = np.zeros(2)
    with pytest.raises(ValueError, match="pump_rpm_cmd"):
        p.step(u)
    assert p.t == 0.0
    q = Plant([CFG, CFG], backend="python")
    u2 = PlantInputs.zeros(2)
    u2.eject_enable = np.array([0.0, float("inf")])
    with pytest.raises(ValueError, match=r"eject_enable\[1\]"):
        q.step(u2)


def test_too_large_a_step_is_refused():
    with pytest.raises(ValueError, match="dt"):
        Plant(CFG, dt=2e-3)
    with pytest.raises(ValueError, match="backend"):
        Plant(CFG, backend="fortran")


def test_readings_are_read_only_snapshots():
    p = Plant(CFG)
    x = p.x
    with pytest.raises(ValueError):
        x[0] = 1.0
    assert p.snapshot().shape == (1, len(STATE_NAMES))


# ------------------------------------------------------------------ backends
def _replay(plant: Plant, rows, n_sub: int):
    u = PlantInputs.zeros(plant.P)
    snaps = []
    for rpm, mA, pre, dec, ej, forces in rows:
        u.pump_rpm_cmd[:] = rpm
        u.valve_mA[:] = mA
        u.prefill_open[:] = pre
        u.decompress_open[:] = dec
        u.eject_enable[:] = ej
        u.forces_cmd[:] = forces
        plant.step(u, n_sub)
        snaps.append(plant.snapshot())
    return np.array(snaps)


@pytest.mark.skipif(not numba_available(), reason="numba not installed")
def test_backends_agree_on_a_full_cycle_for_a_population():
    from fbpress.hil_sim.cycle import run_open_loop_cycle

    thick = load_plant_config(None, ["config/parts/12mm-rm650.toml"])
    tr = run_open_loop_cycle(CFG, trace=True)["trace"]
    rows, n_sub = tr["inputs"], tr["n_substeps"]
    pop = _replay(Plant([CFG, thick], backend="numba"), rows, n_sub)
    ref0 = _replay(Plant(CFG, backend="python"), rows, n_sub)[:, 0]
    ref1 = _replay(Plant(thick, backend="python"), rows, n_sub)[:, 0]
    scale = np.maximum(np.abs(ref0).max(axis=0), 1e-9)
    assert np.max(np.abs(pop[:, 0] - ref0) / scale) < 1e-9
    scale1 = np.maximum(np.abs(ref1).max(axis=0), 1e-9)
    assert np.max(np.abs(pop[:, 1] - ref1) / scale1) < 1e-9
    # the replay reproduces the cycle that produced it
    assert np.allclose(ref0[:-1, S["x"]], tr["x"][1:], rtol=0, atol=1e-12)
