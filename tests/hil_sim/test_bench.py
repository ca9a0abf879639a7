"""``fbpress bench`` in lockstep: one stroke of open loop and PID, the table, JSON, CSV traces and PNGs.

One bench run (module fixture) is checked from several sides: the JSON's shape,
the files it names, the CSV columns, the figures recomputed independently from
the CSV, the Table-9 rows with the paper's values.  Faults and an unavailable
controller are provoked on purpose and must be reported, never hidden.
"""

from __future__ import annotations

import csv
import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from fbpress.hil_sim.bench.report import PAPER_TABLE9, TRACE_COLUMNS
from fbpress.hil_sim.bench.suite import BenchError, BenchOptions, run_bench
from fbpress.runtime.stroke.profile import ProfileConfig, SpeedProfile
from fbpress.runtime.stroke.stages import Stage
from fbpress.runtime.telemetry.metrics import response_metrics, stroke_windows

STAGE_KEYS = ("FA", "DT", "BL_noload", "BL_load", "FR")
METRICS = ("settling_s", "overshoot_pct", "steady_min_pct", "steady_max_pct", "rms_error_mm_s")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def bench(tmp_path_factory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("bench-out")
    doc = run_bench(BenchOptions(controllers=("open-loop", "pid"), strokes=1, out=out, progress=False))
    return doc, out


def _is_num_or_none(x) -> bool:
    return x is None or (isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x))


def test_json_has_the_documented_shape(bench):
    doc, out = bench
    assert set(doc["controllers"]) == {"open-loop", "pid"}
    for c in doc["controllers"].values():
        assert c["available"] is True
        assert isinstance(c["strokes"], int) and isinstance(c["faults"], int)
        assert c["attempted"] == 1 and 0 <= c["strokes"] <= 1
        for block in ("stages", "stages_est"):
            assert set(STAGE_KEYS) <= set(c[block])
            for k in STAGE_KEYS:
                assert set(METRICS) <= set(c[block][k])
                assert all(_is_num_or_none(c[block][k][m]) for m in METRICS)
    assert set(doc["loop"]) >= {"rate_hz", "late_cycle_pct", "compute_p99_us"}
    # the default link (s7-1200) with its preset's rate_hz = "auto": the rate the link carries, below the
    # ceiling; lockstep keeps exact deadlines, so every cycle made one exchange
    assert doc["bench"]["s7_timing"] == "s7-1200" and "runtime preset s7-1200" in doc["bench"]["config"]
    assert 50.0 < doc["loop"]["rate_hz"] < doc["loop"]["nominal_rate_hz"]
    assert doc["loop"]["rate_hz"] == pytest.approx(doc["link"]["rate_hz"], rel=0.01)
    assert doc["loop"]["late_cycle_pct"] == 0.0
    assert doc["loop"]["compute_p99_us"] > 0
    # The file holds exactly the returned document (and is strict JSON: no NaN).
    text = (out / "bench.json").read_text()
    assert json.loads(text) == doc
    assert "NaN" not in text


def test_every_named_file_exists_traces_and_pngs(bench):
    doc, out = bench
    assert all(Path(p).parent == out for p in doc["traces"] + doc["plots"])
    names = sorted(Path(p).name for p in doc["traces"])
    assert names == ["open-loop-stroke1.csv", "pid-stroke1.csv"]
    assert len(doc["plots"]) == 2
    for p in doc["plots"]:
        assert Path(p).read_bytes()[:8] == PNG_MAGIC
    assert Path(doc["table"]).is_file()


def _read_csv(path: Path) -> tuple[list[str], dict[str, np.ndarray], list[str]]:
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    header, body = rows[0], rows[1:]
    stages = [r[1] for r in body]
    cols = {h: np.array([float(r[i]) for r in body]) for i, h in enumerate(header) if h != "stage"}
    return header, cols, stages


def test_trace_columns_and_content(bench):
    doc, _ = bench
    outcome = {s["trace"]: s["outcome"] for c in doc["controllers"].values() for s in c["per_stroke"]}
    for p in doc["traces"]:
        header, cols, stages = _read_csv(Path(p))
        assert tuple(header) == TRACE_COLUMNS
        assert cols["t_s"][0] == 0.0 and np.all(np.diff(cols["t_s"]) > 0)
        assert stages[0] == "FA" and set(stages) <= {s.name for s in Stage}
        if outcome[p] == "completed":  # a whole stroke, landed
            assert {"DT", "BL", "FR"} <= set(stages) and stages[-1] == "IDLE"
        else:  # a fault ends the trace in FAULT (or HALT)
            assert stages[-1] in ("FAULT", "HALT")
        assert all(np.isfinite(v).all() for v in cols.values())


def test_true_speed_is_the_plants_motion_at_the_sample(tmp_path):
    # The recorded true speed must be the derivative of the true motion at the same instants:
    # compare it with the difference quotient of the measured position (noise 2 µm, 2 ms steps).
    # On the ideal link: on one that takes time the sample is older than the cycle's t_s by a varying
    # age, and a difference quotient over t_s is not the speed at the samples.
    doc = run_bench(
        BenchOptions(controllers=("pid",), strokes=1, out=tmp_path, progress=False, plots=False, s7_timing="ideal")
    )
    _, cols, _ = _read_csv(Path(doc["traces"][0]))
    t, x, v = cols["t_s"], cols["position_m"], cols["speed_true_m_s"]
    dq = np.diff(x) / np.diff(t)
    mid = 0.5 * (v[1:] + v[:-1])
    assert np.sqrt(np.mean((dq - mid) ** 2)) < 0.1 * np.sqrt(np.mean(v**2))
    shifted = 0.5 * (v[6:] + v[5:-1])  # 10 ms off: a misaligned truth would fit worse
    assert np.sqrt(np.mean((dq[:-5] - shifted) ** 2)) > np.sqrt(np.mean((dq - mid) ** 2))


def _stroke_csv(stroke: dict) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The stroke's CSV columns and stage codes, cut at the first FAULT/HALT (as the bench judges it)."""
    _, cols, stages = _read_csv(Path(stroke["trace"]))
    st = np.array([int(Stage[s]) for s in stages])
    stop = np.flatnonzero(np.isin(st, (int(Stage.FAULT), int(Stage.HALT))))
    n = int(stop[0]) if stop.size else len(st)
    return {k: v[:n] for k, v in cols.items()}, st[:n]


def test_figures_recomputed_from_the_csv_match_the_json(bench):
    doc, _ = bench
    profile = SpeedProfile(ProfileConfig())
    compared = 0
    for name in ("open-loop", "pid"):
        stroke = doc["controllers"][name]["per_stroke"][0]
        cols, st = _stroke_csv(stroke)
        win = stroke_windows(cols["t_s"], cols["position_m"], st, profile)
        for key in ("FA", "DT", "FR"):
            for speed, block in (("speed_true_m_s", "stages"), ("speed_est_m_s", "stages_est")):
                got = stroke[block][key]
                if key not in win or win[key][1] >= len(st) or win[key][1] - win[key][0] < 2:
                    assert got["rms_error_mm_s"] is None  # not reached or cut short: not measured
                    continue
                a, b = win[key]
                m = response_metrics(
                    cols["t_s"][a:b],
                    cols[speed][a:b],
                    profile.plateau(Stage[key]),
                    reference_m_s=cols["target_m_s"][a:b],
                )
                assert got["rms_error_mm_s"] == pytest.approx(m.rms_error_mm_s, rel=1e-6)
                assert got["overshoot_pct"] == pytest.approx(m.overshoot_pct, rel=1e-6, abs=1e-9)
                if m.settled:
                    assert got["settling_s"] == pytest.approx(m.settling_s, abs=1e-9)
                else:
                    assert got["settling_s"] is None and got["steady_min_pct"] is None
                compared += 1
        # one stroke: the aggregate is that stroke
        assert doc["controllers"][name]["stages"]["FA"]["rms_error_mm_s"] == stroke["stages"]["FA"]["rms_error_mm_s"]
    assert compared >= 2  # FA at least, for both controllers


def test_bl_is_split_at_the_plants_tool_contact(bench):
    doc, _ = bench
    touch = 0.060  # tool.touch_position_m of the bundled plant
    for c in doc["controllers"].values():
        stroke = c["per_stroke"][0]
        cols, st = _stroke_csv(stroke)
        bl = np.flatnonzero(st == int(Stage.BL))
        tc = stroke["contact_t_s"]
        if tc is None:  # no contact seen: BL not reached, or the slide never got to the tool in BL
            assert bl.size == 0 or cols["position_m"][bl].max() < touch + 0.0005
            assert stroke["stages"]["BL_load"]["rms_error_mm_s"] is None
            continue
        i = int(np.searchsorted(cols["t_s"], tc - 1e-9))
        assert i in bl
        # contact is where the slide reaches the tool, within what the BTL7 reading lags the truth
        assert cols["position_m"][i] == pytest.approx(touch, abs=0.0005)
        assert np.all(cols["position_m"][bl[0] : i] < touch + 0.0005)


def test_table_has_table9_rows_with_the_paper_values_and_a_fuzzy_row(bench):
    doc, _ = bench
    md = Path(doc["table"]).read_text()
    for r in PAPER_TABLE9:
        line = next(x for x in md.splitlines() if x.startswith(f"| {r['row']} |"))
        assert f"{r['settling_s']:.2f}" in line and f"{r['overshoot_pct']:.2f}" in line and r["steady"] in line
    fuzzy = next(x for x in md.splitlines() if x.startswith("| BL blanking (fuzzy adaptive PID) |"))
    assert "not run" in fuzzy
    fa = next(x for x in md.splitlines() if x.startswith("| FA (PID) |"))
    rms = doc["controllers"]["pid"]["stages"]["FA"]["rms_error_mm_s"]
    assert (f"| {rms:.2f} |" if rms is not None else "not measured") in fa


def test_rms_ratio_is_open_loop_over_pid(bench):
    doc, _ = bench
    c = doc["controllers"]
    ratio = doc["rms_ratio_open_loop_to_pid"]
    for k in ("FA", "DT", "BL", "FR"):
        a, b = c["open-loop"]["stages"][k]["rms_error_mm_s"], c["pid"]["stages"][k]["rms_error_mm_s"]
        if a is None or b is None:
            assert ratio[k] is None
        else:
            assert ratio[k] == pytest.approx(a / b)
    if any(ratio[k] is None for k in ("FA", "DT", "BL")):
        assert doc["acceptance"]["met"] is None
    else:
        assert doc["acceptance"]["met"] is all(ratio[k] >= 3.0 for k in ("FA", "DT", "BL"))


def test_fuzzy_not_available_is_reported_not_replaced(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "fbpress.runtime.control.fuzzy_pid", None)  # import fails: module absent
    doc = run_bench(BenchOptions(controllers=("fuzzy",), strokes=1, out=tmp_path, progress=False))
    f = doc["controllers"]["fuzzy"]
    assert f["available"] is False and "fuzzy" in f["reason"]
    assert f["strokes"] == 0 and all(f["stages"][k]["rms_error_mm_s"] is None for k in STAGE_KEYS)
    assert doc["traces"] == []
    md = (tmp_path / "table9.md").read_text()
    row = next(x for x in md.splitlines() if x.startswith("| BL blanking (fuzzy adaptive PID) |"))
    assert "not available" in row


def test_a_faulted_stroke_is_counted_and_its_cut_window_not_measured(tmp_path):
    # FA may last only 0.2 s: the stroke faults in FA, far above BDC, and the bench says so.
    cfg = tmp_path / "press.toml"
    cfg.write_text("[stages.time_limit_s]\nfa_s = 0.2\n")
    doc = run_bench(
        BenchOptions(
            controllers=("open-loop",), strokes=2, config=cfg, out=tmp_path / "o", progress=False, plots=False,
            s7_timing="ideal",  # the defaults' 500 Hz under the file: FA's 0.2 s to within a cycle
        )
    )
    c = doc["controllers"]["open-loop"]
    outcomes = [s["outcome"] for s in c["per_stroke"]]
    assert c["strokes"] == 0 and c["faults"] == outcomes.count("fault") >= 1
    s = c["per_stroke"][0]
    assert s["outcome"] == "fault" and "time limit" in s["cause"]
    assert s["not_measured"]["FA"] == "cut short by the fault"
    assert c["stages"]["FA"]["strokes_measured"] == 0 and c["stages"]["FA"]["rms_error_mm_s"] is None
    # every attempt faults in FA, far above BDC: the bench re-homes the slide (a fresh plant) and goes on
    assert c["attempted"] == 2 and outcomes == ["fault", "fault"] and c["aborted"] is None
    assert c["rehomes"] == 1
    assert [s["stroke"] for s in c["per_stroke"]] == [1, 2]
    t = [f["t_s"] for f in c["fault_log"]]
    assert t == sorted(t)  # the sessions are joined on one time axis
    for s in c["per_stroke"]:  # and each attempt's records are its own: FA entry to the fault
        _, cols, stages = _read_csv(Path(s["trace"]))
        assert stages[0] == "FA" and stages[-1] == "FAULT" and set(stages) == {"FA", "FAULT"}
        assert cols["t_s"][-1] == pytest.approx(0.2, abs=0.01)
    assert doc["acceptance"]["met"] is None
    md = (tmp_path / "o" / "table9.md").read_text()
    assert "fault — stage time limit exceeded" in md


def test_bad_options_are_refused_before_anything_is_written(tmp_path):
    out = tmp_path / "never"
    bad = tmp_path / "bad.toml"
    bad.write_text("[loop]\nrate_hz = 500.0\nspeed = 3\n")
    with pytest.raises(BenchError, match=r"bad\.toml: loop\.speed: unknown key"):
        run_bench(BenchOptions(config=bad, out=out, progress=False))
    with pytest.raises(BenchError, match="--strokes"):
        run_bench(BenchOptions(strokes=0, out=out, progress=False))
    with pytest.raises(BenchError, match="--controller"):
        run_bench(BenchOptions(controllers=("pi",), out=out, progress=False))
    assert not out.exists()


def test_cli_exit_codes_and_json_on_stdout(tmp_path, capsys):
    from fbpress.runtime.cli import main

    with pytest.raises(SystemExit) as e:
        main(["bench", "--strokes", "0"])
    assert e.value.code == 2
    assert "--strokes" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text("bl_controller = 'lqr'\n")
    assert main(["bench", "--config", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert "bl_controller" in capsys.readouterr().err
    rc = main(
        ["bench", "--controller", "open-loop", "--strokes", "1", "--out", str(tmp_path / "j"), "--json", "--no-plots"]
    )
    assert rc == 0
    cap = capsys.readouterr()
    doc = json.loads(cap.out)
    assert doc["controllers"]["open-loop"]["attempted"] == 1
    assert "open loop / PID rms" in cap.err  # the summary goes to stderr with --json
