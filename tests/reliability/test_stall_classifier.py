"""The real-time soak's fault classifier and host-stall probe (``benchmarks/stall_probe.py``).

The classifier is a pure function: synthetic stalls and faults on one clock,
the rule of :func:`stall_probe.stall_explains`.  The probe is checked against
a stall we cause ourselves (SIGSTOP of the probe process), not a timed guess.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path

import pytest

_BENCH = Path(__file__).resolve().parents[2] / "benchmarks"
sys.path.insert(0, str(_BENCH))

import stall_probe  # noqa: E402
from stall_probe import FaultRule, Stall, classify_faults  # noqa: E402

T = 0.002  # 500 Hz
RULE = FaultRule(period_s=T, overrun_cycles=10, stale_cycles=5, io_timeout_s=0.02, watchdog_s=0.1)
TOL = RULE.overrun_cycles * T  # 20 ms of missed deadlines


def fault(t_s: float, name: str = "DEADLINE_OVERRUN") -> dict:
    return {"t_s": t_s, "code": 0, "name": name, "cause": "test"}


def explained(stalls: list[Stall], t_s: float, name: str = "DEADLINE_OVERRUN") -> bool:
    v = classify_faults([fault(t_s, name)], stalls, RULE)
    assert v["faults_total"] == 1 == v["faults_explained_by_host_stall"] + v["faults_unexpected"]
    return v["faults"][0]["explained"]


def gap(start_s: float, length_s: float, cpu: int | None = 0) -> Stall:
    """A probe gap of ``length_s`` (its stop is that less the probe's 1 ms sleep)."""
    return Stall(start_s, start_s + length_s, length_s - 0.001, cpu)


# ----------------------------------------------------------------------------------------
# DEADLINE_OVERRUN
# ----------------------------------------------------------------------------------------
def test_an_overrun_right_after_a_long_enough_stall_is_explained():
    v = classify_faults([fault(100.0)], [gap(100.0 - 0.026, 0.0259)], RULE)
    assert (v["faults_total"], v["faults_explained_by_host_stall"], v["faults_unexpected"]) == (1, 1, 0)
    row = v["faults"][0]
    assert row["explained"] is True and row["need_ms"] == 20.0
    assert row["stopped_ms"] == pytest.approx(25.9, abs=0.01) and row["cpus"] == [0]


def test_a_fault_with_no_stall_is_unexpected():
    v = classify_faults([fault(100.0)], [], RULE)
    assert v["faults_unexpected"] == 1
    assert [r["t_s"] for r in v["unexpected"]] == [100.0]
    assert v["unexpected"][0]["stopped_ms"] == 0.0


def test_a_stall_shorter_than_the_overrun_tolerance_is_unexpected():
    short = TOL - RULE.resolution_s - 0.0002
    assert not explained([gap(100.0 - short, short)], 100.0)
    assert explained([gap(100.0 - TOL, TOL)], 100.0)
    # within the resolution: the loop wakes after the probe, so it lost a little more than the probe saw
    assert explained([gap(100.0 - TOL + 0.0003, TOL - 0.0003)], 100.0)


def test_a_long_stall_outside_the_window_before_the_fault_is_unexpected():
    w = RULE.window_periods * T
    lo = 100.0 - TOL - w
    assert explained([gap(lo, TOL)], 100.0)
    assert not explained([gap(lo - 0.001, TOL)], 100.0)  # 1 ms of it before the window
    assert not explained([gap(lo - 0.1, 0.05)], 100.0)  # long, but over before the window
    assert not explained([gap(100.0 + T + 1e-4, 0.05)], 100.0)  # after the fault


def test_short_stalls_in_a_burst_add_up_inside_the_window():
    # four 6.5 ms gaps with 0.3 ms of run time between them: 26 ms stopped in the 30 ms before the fault
    burst, t = [], 99.972
    for _ in range(4):
        burst.append(gap(t, 0.0065))
        t += 0.0068
    assert all(not explained([b], t + 0.001) for b in burst)
    assert explained(burst, t + 0.001)
    # the same four spread over 60 ms: never 20 ms inside one window
    spread = [gap(99.94 + 0.02 * i, 0.0065) for i in range(4)]
    assert not explained(spread, 100.0)


def test_time_stopped_on_any_cpu_counts_once_and_every_cpu_at_once_is_reported():
    both = [gap(99.975, 0.024, 0), gap(99.976, 0.024, 1)]  # the whole guest stopped
    one_after_other = [gap(99.975, 0.012, 0), gap(99.987, 0.012, 1)]
    v = classify_faults([fault(100.0)], both, RULE)["faults"][0]
    assert v["explained"] and v["stopped_ms"] == pytest.approx(25.0) and v["stopped_all_cpus_ms"] == pytest.approx(23.0)
    v = classify_faults([fault(100.0)], one_after_other, RULE)["faults"][0]
    assert v["explained"] and v["stopped_ms"] == pytest.approx(24.0) and v["stopped_all_cpus_ms"] == 0.0
    assert v["cpus"] == [0, 1]


def _cycles(t_fault: float, intervals_ms: list[float]) -> dict:
    """The soak's record of the cycles up to the fault's (the last interval is the fault cycle's)."""
    iv = list(intervals_ms)
    return {"t0_s": round(t_fault - sum(iv[1:]) * 1e-3, 4), "period_ms": iv}


def test_the_late_run_is_read_back_from_the_cycles_to_the_last_one_on_time():
    on_time = [2.0] * 30
    assert stall_probe.late_run_s(_cycles(100.0, [*on_time, 97.8]), 100.0, T) == pytest.approx(0.0978)
    # two late cycles in a row (a stall, then the re-anchored cycle late again): both belong to the run
    assert stall_probe.late_run_s(_cycles(100.0, [*on_time, 30.0, 12.0]), 100.0, T) == pytest.approx(0.042)
    # the record may end a cycle after the fault: the fault's own cycle is found by its start
    rec = _cycles(100.002, [*on_time, 97.8, 2.0])
    assert stall_probe.late_run_s(rec, 100.0, T) == pytest.approx(0.0978)
    assert stall_probe.late_run_s(_cycles(100.0, on_time), 100.0, T) == 0.0
    assert stall_probe.late_run_s(_cycles(50.0, on_time), 100.0, T) is None  # records from elsewhere
    assert stall_probe.late_run_s(None, 100.0, T) is None


def test_a_long_late_run_is_judged_on_the_stall_inside_all_of_it():
    """A 97.8 ms gap of the loop, the guest stopped for 82 ms of it but only 16.5 in its last 30 ms."""
    t = 100.0
    stalls = [gap(t - 0.0976, 0.050, 0), gap(t - 0.0476, 0.0154, 1), gap(t - 0.028, 0.0165, 0)]
    short = fault(t)
    long_run = {**short, "late_run_s": 0.0978}
    assert not classify_faults([short], stalls, RULE)["faults"][0]["explained"]
    row = classify_faults([long_run], stalls, RULE)["faults"][0]
    assert row["explained"] and row["stopped_ms"] > 80.0
    # the same stalls long before a run that is itself short: still unexpected
    assert not classify_faults([{**short, "late_run_s": 0.022}], stalls, RULE)["faults"][0]["explained"]
    # a run shorter than the tolerance never narrows the window below the old one
    assert classify_faults([{**short, "late_run_s": 0.001}], [gap(t - 0.026, 0.0259)], RULE)["faults"][0]["explained"]


# ----------------------------------------------------------------------------------------
# link, stale data, PLC watchdog, and codes no stall can cause
# ----------------------------------------------------------------------------------------
def test_a_link_timeout_needs_the_io_timeout_stopped_around_the_read():
    t = 50.0
    assert explained([gap(t + 0.001, 0.021)], t, "LINK_TIMEOUT")
    assert not explained([gap(t + 0.001, 0.015)], t, "LINK_TIMEOUT")  # too short
    assert not explained([gap(t - 0.2, 0.1)], t, "LINK_TIMEOUT")  # long, but long before
    v = classify_faults([fault(t, "LINK_TIMEOUT")], [gap(t + 0.001, 0.015), gap(t - 0.2, 0.1)], RULE)
    assert v["faults_unexpected"] == 1


def test_a_link_down_after_a_write_timeout_looks_back_over_the_previous_cycle():
    t = 50.0
    assert explained([gap(t - 0.026, 0.023)], t, "LINK_DOWN")
    assert not explained([gap(t - 0.026, 0.015)], t, "LINK_DOWN")
    assert not explained([gap(t - 0.5, 0.1)], t, "LINK_DOWN")


def test_stale_data_and_the_plc_watchdog_have_their_own_tolerances():
    t = 10.0
    need = (RULE.stale_cycles - 1) * T
    assert explained([gap(t - need - 0.001, need + 0.0005)], t, "STALE_DATA")
    assert not explained([gap(t - need, need - 0.001)], t, "STALE_DATA")
    assert explained([gap(t - 0.101, 0.1005)], t, "PLC_WATCHDOG")
    assert not explained([gap(t - 0.101, 0.09)], t, "PLC_WATCHDOG")


@pytest.mark.parametrize("name", ["POSITION_NAN", "ESTOP", "SENSOR_STUCK", "LINK_PROTOCOL", "INTERNAL"])
def test_codes_a_stall_cannot_produce_are_always_unexpected(name):
    v = classify_faults([fault(10.0, name)], [gap(9.0, 1.0)], RULE)
    assert v["faults_unexpected"] == 1 and "no host stall" in v["faults"][0]["why"]


def test_the_counts_and_the_unexpected_list_agree_with_the_rows():
    stalls = [gap(9.97, 0.03), gap(19.99, 0.006), gap(30.001, 0.028, 1)]
    faults = [fault(10.001), fault(20.001), fault(30.0, "LINK_TIMEOUT"), fault(40.0), fault(41.0, "ESTOP")]
    v = classify_faults(faults, stalls, RULE)
    assert [r["t_s"] for r in v["faults"] if r["explained"]] == [10.001, 30.0]
    assert v["faults_total"] == 5 == v["faults_explained_by_host_stall"] + v["faults_unexpected"]
    assert [r["t_s"] for r in v["unexpected"]] == [20.001, 40.0, 41.0]


# ----------------------------------------------------------------------------------------
# the soft-PLC's own stalls
# ----------------------------------------------------------------------------------------
def plc_stall(start_s: float, length_s: float) -> Stall:
    """The soft-PLC process standing still for ``length_s`` (its lag at the wake: the same)."""
    return Stall(start_s, start_s + length_s, length_s)


def test_a_soft_plc_stall_counts_as_stopped_time_in_a_timing_window():
    # the read waited on a soft-PLC that stood still for the I/O timeout: no probe saw the host stop
    stall = plc_stall(10.0, 0.021)
    v = classify_faults([fault(10.0, "LINK_TIMEOUT")], [], RULE, plc_stalls=[stall])
    row = v["faults"][0]
    assert row["explained"] is True and row["by"] == "soft-PLC" and row["stopped_ms"] == 0.0
    assert row["soft_plc_stopped_ms"] == pytest.approx(21.0, abs=0.01)
    assert v["faults_explained_by_soft_plc_stall"] == 1 == v["faults_explained_by_host_stall"]
    assert not classify_faults([fault(10.0, "LINK_TIMEOUT")], [], RULE, plc_stalls=[plc_stall(10.0, 0.015)])[
        "faults"][0]["explained"]


def test_a_motion_fault_soon_after_the_soft_plc_ran_later_than_the_io_timeout_is_laid_to_it():
    late = plc_stall(9.5, RULE.io_timeout_s + 0.005)  # ended 0.475 s before the fault
    v = classify_faults([fault(10.0, "OVERSPEED")], [], RULE, plc_stalls=[late])
    row = v["faults"][0]
    assert row["explained"] is True and row["by"] == "soft-PLC"
    assert row["soft_plc_stall"] == {"lag_ms": 25.0, "ended_before_fault_s": 0.475}


@pytest.mark.parametrize(
    "stall",
    [plc_stall(9.5, RULE.io_timeout_s - 0.002),  # not later than the PLC may answer
     plc_stall(8.0, 0.5)],  # long, but over more than motion_after_s before the fault
)
def test_a_motion_fault_after_a_short_or_an_old_soft_plc_stall_is_unexpected(stall):
    v = classify_faults([fault(10.0, "FOLLOWING_ERROR")], [], RULE, plc_stalls=[stall])
    assert v["faults_unexpected"] == 1 and v["faults"][0]["by"] is None


def test_a_host_stall_is_still_named_the_host_when_the_soft_plc_stalled_too():
    v = classify_faults([fault(100.0)], [gap(100.0 - 0.026, 0.0259)], RULE, plc_stalls=[plc_stall(99.98, 0.03)])
    assert v["faults"][0]["by"] == "host" and v["faults_explained_by_soft_plc_stall"] == 0


# ----------------------------------------------------------------------------------------
# summaries, clocks, steal
# ----------------------------------------------------------------------------------------
def test_the_stall_summary_histogram_counts_every_stall_once():
    ms = [5.5, 7, 12, 25, 26, 60, 150]
    stalls = [Stall(i, i + x / 1e3, x / 1e3, i % 2) for i, x in enumerate(ms)]
    s = stall_probe.summarize_stalls(stalls, n_cpus=2)
    assert s["count"] == 7 and s["max_ms"] == 150.0
    assert s["histogram_ms"] == {"5-10": 2, "10-20": 1, "20-50": 2, "50-100": 1, ">=100": 1}
    assert sum(s["histogram_ms"].values()) == s["count"]
    assert s["per_cpu"] == {"0": 4, "1": 3}
    assert s["all_cpus"] == 0  # no two of them overlap
    both = [Stall(1.0, 1.03, 0.029, 0), Stall(1.001, 1.031, 0.029, 1), Stall(5.0, 5.01, 0.009, 0)]
    assert stall_probe.summarize_stalls(both, n_cpus=2)["all_cpus"] == 1


@pytest.mark.parametrize("n_cpus", [2, 3])
def test_all_cpus_counts_the_first_cpus_stalls_that_overlap_one_on_every_other_cpu(n_cpus):
    import random

    rnd = random.Random(n_cpus)
    stalls = []
    for _ in range(600):  # dense enough that overlaps, near misses and touching ends all occur
        t = round(rnd.uniform(0.0, 5.0), 3)
        d = rnd.choice([0.001, 0.002, 0.005, 0.02])
        stalls.append(Stall(t, t + d, d - 0.001, rnd.randrange(n_cpus)))

    def overlaps(a, b):
        return a.start_s <= b.end_s and a.end_s >= b.start_s

    expect = sum(
        all(any(o.cpu == c and overlaps(o, s) for o in stalls) for c in range(1, n_cpus))
        for s in stalls if s.cpu == 0
    )  # fmt: skip
    got = stall_probe.summarize_stalls(stalls, n_cpus=n_cpus)["all_cpus"]
    assert got == expect and 0 < expect < sum(s.cpu == 0 for s in stalls)


def test_shifted_puts_a_probe_stall_on_the_loops_clock():
    s = Stall(1000.5, 1000.53, 0.029, 1).shifted(1000.0)
    assert (s.start_s, s.end_s, s.stalled_s, s.cpu) == pytest.approx((0.5, 0.53, 0.029, 1))


def test_steal_ticks_are_read_per_cpu_line_and_turned_into_seconds(tmp_path):
    hz = os.sysconf("SC_CLK_TCK")
    a, b = tmp_path / "a", tmp_path / "b"
    a.write_text("cpu  1 2 3 4 5 6 7 100 0 0\ncpu0 1 2 3 4 5 6 7 60 0 0\nintr 5\n")
    b.write_text(f"cpu  1 2 3 4 5 6 7 {100 + 3 * hz} 0 0\ncpu0 1 2 3 4 5 6 7 {60 + hz} 0 0\nintr 9\n")
    ta, tb = stall_probe.read_steal_ticks(str(a)), stall_probe.read_steal_ticks(str(b))
    assert ta == {"cpu": 100, "cpu0": 60}
    assert stall_probe.steal_seconds(ta, tb) == {"cpu": 3.0, "cpu0": 1.0}
    assert stall_probe.read_steal_ticks(str(tmp_path / "missing")) == {}


# ----------------------------------------------------------------------------------------
# the probe process, against a stall we make
# ----------------------------------------------------------------------------------------
def test_the_probe_records_a_stop_of_its_cpu_time_on_the_monotonic_clock():
    probe = stall_probe.StallProbe(fifo=0, cpus=[sorted(os.sched_getaffinity(0))[0]]).start()
    try:
        pid = probe._procs[0].pid
        os.kill(pid, signal.SIGSTOP)
        t_stopped = time.monotonic()
        # the stall we cause lasts until we send SIGCONT, whenever that is; no timing is asserted beyond it
        time.sleep(0.05)
        t_cont = time.monotonic()
        os.kill(pid, signal.SIGCONT)
        deadline = time.monotonic() + 10.0
        while not any(s.end_s >= t_cont for s in probe.snapshot()) and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        probe.stop()
    s = probe.summary()
    assert s["probes"] == 1 and s["sched_fifo"] is None and s["wakes"] > 0
    covering = [x for x in probe.snapshot() if x.start_s <= t_stopped and x.end_s >= t_cont]
    assert len(covering) == 1, probe.snapshot()
    assert covering[0].stalled_s >= t_cont - t_stopped - 0.001


def test_without_the_privilege_the_probe_runs_at_normal_priority_and_says_so():
    import subprocess

    # This machine may grant SCHED_FIFO; the refusal is made certain by a sched_setscheduler that fails.
    script = str(_BENCH / "stall_probe.py")
    refusing = (
        "import os, runpy, sys\n"
        "def refuse(*a):\n"
        "    raise PermissionError(1, 'Operation not permitted')\n"
        "os.sched_setscheduler = refuse\n"
        f"sys.argv = [{script!r}, *sys.argv[1:]]\n"
        f"runpy.run_path({script!r}, run_name='__main__')\n"
    )
    p = subprocess.Popen([sys.executable, "-c", refusing, "--fifo", "99"], stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, text=True)
    try:
        hello = json.loads(p.stdout.readline())
    finally:
        p.stdin.close()
        assert p.wait(10) == 0
    assert hello["event"] == "ready" and hello["sched_fifo"] is None
    assert "SCHED_FIFO 99 not permitted" in hello["note"] and "normal priority" in hello["note"]


def test_soak_classify_reads_a_saved_result_back(tmp_path):
    import soak

    saved = {
        "stalls_raw": [[9.97, 9.999, 0.028, 0], [20.0, 20.006, 0.005, 1]],
        # merge_periods: a key of an earlier rule, ignored when read back
        "classifier_rule": {"period_s": T, "overrun_cycles": 10, "stale_cycles": 5, "io_timeout_s": 0.02,
                            "watchdog_s": 0.1, "window_periods": 5, "merge_periods": 2},
        "fault_classification": [{**fault(10.0), "explained": False}, {**fault(20.007), "explained": True}],
        "host_stalls": {"cpus": [0, 1]},
    }
    path = tmp_path / "r.json"
    path.write_text(json.dumps(saved))
    out = soak.reclassify(str(path))
    assert [r["explained"] for r in out["fault_classification"]] == [True, False]
    assert out["faults_unexpected"] == 1 and out["host_stalls"]["count"] == 2
    # the soft-PLC's stalls, saved beside the probes', are read back too
    saved["soft_plc_stalls_raw"] = [[19.985, 20.006, 0.021]]
    path.write_text(json.dumps(saved))
    out = soak.reclassify(str(path))
    assert [r["explained"] for r in out["fault_classification"]] == [True, True]
    assert out["faults_explained_by_soft_plc_stall"] == 1
    with pytest.raises(SystemExit):
        soak.main(["classify", str(tmp_path / "missing.json")])


def test_all_cpus_time_counts_the_probed_cpus_not_only_those_in_the_given_stalls():
    """A soak classifies against the stalls near its faults only: the CPUs probed must be given."""
    only_cpu0 = [gap(0.970, 0.025, cpu=0)]
    derived = classify_faults([fault(1.0)], only_cpu0, RULE)["faults"][0]
    given = classify_faults([fault(1.0)], only_cpu0, RULE, cpus=[0, 1])["faults"][0]
    assert derived["stopped_all_cpus_ms"] == pytest.approx(25.0, abs=0.01)  # CPU 1 unseen: "every CPU" = CPU 0
    assert given["stopped_all_cpus_ms"] == 0.0  # CPU 1 was probed and did not stop
    assert given["explained"] and derived["explained"]  # the rule itself counts any CPU


class _FakeProbeProcess:
    def __init__(self, lines: list[str]) -> None:
        self.stdout = iter(lines)


def test_the_probe_keeps_stalls_in_a_fixed_array_and_finds_those_near_a_time():
    probe = stall_probe.StallProbe(cpus=[0], capacity=3)
    lines = [json.dumps({"start_s": t, "end_s": t + 0.002, "stalled_s": 0.001}) for t in (1.0, 5.0, 9.0, 13.0)]
    probe._read(_FakeProbeProcess([*lines, json.dumps({"event": "done", "wakes": 7})]), cpu=0)
    assert (probe.count, probe.dropped, probe.max_s) == (4, 1, 0.001)
    assert [s.start_s for s in probe.snapshot()] == [1.0, 5.0, 9.0]  # the fourth did not fit
    assert [s.start_s for s in probe.near([5.5], margin_s=1.0)] == [5.0]
    assert [s.start_s for s in probe.near([1.0, 9.0], margin_s=0.1)] == [1.0, 9.0]
    assert probe.near([], margin_s=1.0) == [] and probe.done == [{"cpu": 0, "event": "done", "wakes": 7}]
    assert all(s.cpu == 0 for s in probe.snapshot())


def test_soak_classify_reads_the_live_file_back_as_the_saved_result(tmp_path):
    """The live file (a header, then a fault per line with the gaps near it) classifies as the saved result."""
    import soak

    rule = {"period_s": T, "overrun_cycles": 10, "stale_cycles": 5, "io_timeout_s": 0.02, "watchdog_s": 0.1,
            "window_periods": 5}
    stalls = [[9.97, 9.999, 0.028, 0], [20.0, 20.006, 0.005, 1]]
    faults = [{**fault(10.0), "explained": False}, {**fault(20.007), "explained": True}]
    saved = tmp_path / "r.json"
    saved.write_text(json.dumps({"stalls_raw": stalls, "classifier_rule": rule, "fault_classification": faults,
                                 "host_stalls": {"cpus": [0, 1]}}))
    live = tmp_path / "live.json"
    lines = [{"classifier_rule": rule, "host_stalls": {"cpus": [0, 1]}}]
    # each fault's line carries the gaps within 1 s of it (the first one both: a gap near two faults is in both)
    lines += [{"fault": faults[0], "stalls_raw": stalls[:1]}, {"fault": faults[1], "stalls_raw": stalls}]
    live.write_text("".join(json.dumps(x) + "\n" for x in lines))
    a, b = soak.reclassify(str(saved)), soak.reclassify(str(live))
    assert [r["explained"] for r in b["fault_classification"]] == [True, False]
    assert a["fault_classification"] == b["fault_classification"]
    assert b["host_stalls"]["count"] == 2  # the gap listed twice counts once
