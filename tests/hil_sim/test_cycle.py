"""The open-loop cycle on the default plant shows the paper's effects; dt convergence; the CLI."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import pytest

from fbpress.hil_sim.cycle import add_arguments, main, run_open_loop_cycle
from fbpress.hil_sim.plant import PlantConfig, load_plant_config

ROOT = Path(__file__).resolve().parents[2]
CFG = PlantConfig()


@pytest.fixture(scope="module")
def cycle():
    return run_open_loop_cycle(CFG)


@pytest.fixture(scope="module")
def prebuilt():
    return run_open_loop_cycle(CFG, backpressure_prebuild=True)


def test_stages_run_in_order(cycle):
    ev = cycle["event_times_s"]
    assert all(d > 0 for d in cycle["stage_durations_s"].values())
    assert ev["FA_end"] < ev["DT_end"] < ev["tool_contact"] < ev["breakthrough"] < ev["BL_end"] < ev["FR_end"]
    assert ev["BL_end"] < ev["ejection"] < ev["FR_end"]


def test_bl_noload_speed_is_calibrated_at_12_8_ma(cycle):
    assert cycle["bl_noload_speed_mm_s"] == pytest.approx(10.0, abs=1.0)


def test_speed_collapses_when_the_tool_closes(cycle):
    assert cycle["bl_contact_dip_pct"] <= 30.0


def test_source_switches_during_bl_and_each_up_switch_boosts_speed(cycle):
    assert cycle["source_stage_switches"] >= 3
    assert cycle["max_source_stage"] == 5  # 9 MN needs the 155 bar stage
    ratios = cycle["source_switch_speed_ratios"]
    assert len(ratios) >= 3 and min(ratios) > 1.4  # flow ∝ √Δp: 15 → 63 bar roughly doubles it


def test_breakthrough_releases_stored_energy(cycle):
    assert cycle["breakthrough_speed_ratio"] >= 3.0


def test_peak_force_is_the_parts_total(cycle):
    total = cycle["part_total_force_N"]
    assert total == pytest.approx(CFG.part.total_force_N)
    assert abs(cycle["peak_force_N"] - total) <= 0.05 * total
    assert 0.3 < cycle["peak_frame_stretch_mm"] < 0.7  # F/K_j


def test_fr_gravity_fall_overshoots_without_back_pressure(cycle):
    assert 40.0 <= cycle["fr_overshoot_pct"] <= 80.0
    assert 0.015 <= cycle["fr_fast_pressure_near_zero_s"] <= 0.06


def test_prebuilt_back_pressure_cuts_the_overshoot(prebuilt, cycle):
    assert prebuilt["fr_overshoot_pct"] <= 15.0
    assert prebuilt["prebuild_s"] > 0.0
    assert prebuilt["fr_overshoot_pct"] < cycle["fr_overshoot_pct"] / 3


def test_ejection_pushes_the_descent(prebuilt):
    e = prebuilt["ejection_speed_mm_s"]
    assert e["peak"] - e["before"] > 15.0


def test_raw_differentiated_sensor_needs_filtering(cycle):
    # σ = 2 µm per sample at 2 kHz: √2·2 µm / 0.5 ms ≈ 5.7 mm/s, + quantisation
    assert 4.5 < cycle["bl_sensor_speed_rms_error_mm_s"] < 7.5


def test_thick_part_variant_peaks_at_its_own_total():
    cfg = load_plant_config(ROOT / "config/plant.toml", [ROOT / "config/parts/12mm-rm650.toml"])
    r = run_open_loop_cycle(cfg)
    assert abs(r["peak_force_N"] - cfg.part.total_force_N) <= 0.05 * cfg.part.total_force_N
    assert r["stage_durations_s"]["BL"] > run_open_loop_cycle(CFG)["stage_durations_s"]["BL"]


def test_event_times_converge_with_the_step(cycle):
    # against a 1e-5 s reference, halving the step from 2e-4 s to the default 1e-4 s at least halves
    # every event's error (the integrator converges; errors below 0.1 ms are at the reference's own
    # resolution). The events after FR's release (ejection, FR's end) carry the largest error at the
    # default step, ≈ 1 ms: the slide's fall onto empty fast cylinders is the stiffest stretch
    fine = run_open_loop_cycle(CFG, 1e-5)
    coarse = run_open_loop_cycle(CFG, 2e-4)
    a, b, c = cycle["event_times_s"], fine["event_times_s"], coarse["event_times_s"]
    keys = ("FA_end", "DT_end", "tool_contact", "breakthrough", "BL_end", "decompression_end", "ejection", "FR_end")
    for key in keys:
        err, err_coarse = abs(a[key] - b[key]), abs(c[key] - b[key])
        assert err <= max(0.5 * err_coarse, 1e-4), (key, err, err_coarse)
        assert err < 2e-3, key  # and the default step stays within 2 ms of the reference
    assert len(a["source_switches"]) == len(b["source_switches"])
    assert max(abs(x - y) for x, y in zip(a["source_switches"], b["source_switches"], strict=True)) < 1e-3
    assert fine["fr_overshoot_pct"] == pytest.approx(cycle["fr_overshoot_pct"], abs=3.0)


def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_arguments(p)
    return p.parse_args(list(argv))


def test_cli_json(capsys):
    rc = main(_args("--plant", str(ROOT / "config/plant.toml"), "--json"))
    out = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert out["source_stage_switches"] >= 3 and set(out["stage_durations_s"]) == {"FA", "DT", "BL", "FR"}
    assert out["sim_seconds_per_wall_second"] > 0


def test_cli_refuses_a_bad_part_file(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[part]\nthicknes_m = 0.01\n")
    rc = main(_args("--part", str(bad), "--json"))
    err = capsys.readouterr().err
    assert rc == 2
    assert f"{bad}: part.thicknes_m: unknown key (did you mean 'thickness_m'?)" in err
