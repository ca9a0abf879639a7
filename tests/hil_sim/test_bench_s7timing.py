"""``fbpress bench --s7-timing``: the link's figures in the JSON and the table, and what an S7-1200's timing does today.

In lockstep the link's figures are the model's (the loop's clock is the simulation's), so they are
judged against the model run on the loop's own request pattern; under ``ideal`` the bench is the
bench it always was (one new sample per cycle, reads that take no time).  Under ``s7-1200`` today's
runtime cannot keep its 500 Hz: the report must say so (a fault, and the exchange rate the link gave).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fbpress.hil_sim.bench import cli as bench_cli
from fbpress.hil_sim.bench.suite import BenchError, BenchOptions, default_config, run_bench
from fbpress.hil_sim.s7timing import probe_statistics
from fbpress.runtime.config import preset_path

ROOT = Path(__file__).resolve().parents[2]
LINK_KEYS = {"preset", "rate_hz", "read_ms_p50", "read_ms_p99", "write_ms_p50", "write_ms_p99", "samples_per_cycle"}


def _bench(tmp_path, timing: str, config=None) -> dict:
    opts = BenchOptions(
        controllers=("pid",), strokes=1, out=tmp_path, progress=False, plots=False, s7_timing=timing, config=config
    )
    return run_bench(opts)


def test_the_default_timing_is_one_constant_and_it_is_s7_1200():
    assert bench_cli.DEFAULT_S7_TIMING == "s7-1200"
    assert BenchOptions().s7_timing == bench_cli.DEFAULT_S7_TIMING


def test_without_a_config_the_bench_runs_the_one_that_fits_the_link():
    assert default_config("ideal") is None  # the built-in defaults, 500 Hz
    for timing in ("s7-1200", "s7-1200-busy", "s7-1500"):
        assert default_config(timing) == preset_path("s7-1200")


def test_ideal_reports_every_sample_of_a_cycle_and_instant_answers(tmp_path):
    doc = _bench(tmp_path, "ideal")
    link = doc["link"]
    assert set(link) >= LINK_KEYS and link == doc["controllers"]["pid"]["link"]
    assert link["preset"] == "ideal" and doc["bench"]["s7_timing"] == "ideal"
    # the PLC's ring: every 1 ms sample of a 2 ms cycle reaches the PC
    assert link["samples_per_cycle"] == pytest.approx(2.0, rel=0.01)
    assert link["read_ms_p50"] == link["read_ms_p99"] == link["write_ms_p99"] == 0.0
    assert link["rate_hz"] == pytest.approx(500.0, rel=0.01) and link["errors"] == 0
    assert doc["controllers"]["pid"]["strokes"] == 1 and doc["controllers"]["pid"]["faults"] == 0
    table = (tmp_path / "table9.md").read_text()
    assert "## PLC link" in table and "S7 timing **ideal**" in table


def test_on_an_s7_1200_link_the_runtime_refuses_500_hz_and_auto_runs(tmp_path):
    # ≈ 10 ms per exchange: the runtime measures it on connecting and refuses a 2 ms period, naming the key
    with pytest.raises(BenchError, match=r"s7-1200: the runtime refuses to start: loop\.rate_hz: 500 Hz"):
        _bench(tmp_path / "out", "s7-1200", config=ROOT / "config" / "press.toml")
    assert not (tmp_path / "out").exists()
    # rate_hz = "auto": the rate the link carries, and the link as the loop saw it
    auto = tmp_path / "auto.toml"
    auto.write_text('[loop]\nrate_hz = "auto"\n')
    doc = _bench(tmp_path / "auto", "s7-1200", config=auto)
    link = doc["link"]
    assert link["preset"] == "s7-1200"
    read, write = probe_statistics("s7-1200", seconds=120.0)
    assert link["read_ms_p50"] == pytest.approx(1e3 * np.median(read), rel=0.25)
    assert link["write_ms_p50"] == pytest.approx(1e3 * np.median(write), rel=0.25)
    assert link["rate_hz"] < 1e3 / (link["read_ms_p50"] + link["write_ms_p50"])  # a period holds the exchange
    # one read per cycle still brings every 1 ms sample of it (the ring)
    assert link["samples_per_cycle"] == pytest.approx(1e3 / link["rate_hz"], rel=0.02)
    assert "S7 timing **s7-1200**" in (tmp_path / "auto" / "table9.md").read_text()


def test_a_bad_timing_is_refused_before_anything_runs(tmp_path):
    with pytest.raises(BenchError, match=r"--s7-timing: .*neither a preset"):
        _bench(tmp_path / "out", "s7-300")
    bad = tmp_path / "bad.toml"
    bad.write_text('[presets.x]\nkind = "scan"\nscan_s = 0.005\n')
    with pytest.raises(BenchError, match=r"presets\.x\.comm_share: Field required"):
        _bench(tmp_path / "out", str(bad))
    assert not (tmp_path / "out").exists()
