"""The S7 timing model on simulated time: slots, FIFO service, jitter, stalls, replay; the lockstep link on it.

Each statistic is judged against what the model's definition implies (a closed form for an
isolated request, counts for a queue, the mean of an exponential, binomial bounds for rates and
quantiles), with tolerances from the sample sizes; nothing here touches the wall clock.
"""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from fbpress.hil_sim.lockstep import LockstepSim
from fbpress.hil_sim.s7timing import EmpiricalModel, IdealModel, ScanModel, make_model, model_for, probe_statistics
from fbpress.runtime.plc.layout import PC_TO_PLC, PcToPlc, PlcToPc, decode_plc_to_pc, encode_pc_to_plc
from fbpress.runtime.plc.link import LinkTimeoutError
from fbpress.runtime.plc.timing import BUILTIN_PRESETS, EmpiricalTiming, RoundTrips, ScanTiming

SCAN = ScanTiming(scan_s=0.005, comm_share=0.2, read_service_s=0.0004, write_service_s=0.0006)
"""No jitter, no stalls: every answer time follows from the slots alone."""


def _isolated_rtt(spec: ScanTiming, phase_s: float, work_s: float) -> float:
    """Round trip of a request arriving ``phase_s`` into a scan at an idle PLC (the model's definition)."""
    program = (1.0 - spec.comm_share) * spec.scan_s
    if phase_s < program:  # waits for the slot
        return program - phase_s + work_s
    room = spec.scan_s - phase_s
    return work_s if work_s <= room else work_s + program  # served now, or carried over into the next slot


def test_ideal_answers_at_once():
    m = IdealModel()
    s = m.serve("read", 1.25)
    assert m.ideal and (s.t_service, s.t_answer) == (1.25, 1.25)
    assert model_for(None)[0] == "ideal" and model_for("ideal")[1].ideal


@pytest.mark.parametrize("kind", ["read", "write"])
def test_an_isolated_request_is_answered_in_the_next_slot_with_room(kind):
    work = SCAN.read_service_s if kind == "read" else SCAN.write_service_s
    for phase in np.linspace(0.0, SCAN.scan_s, 101, endpoint=False):
        m = ScanModel(SCAN, seed=7)
        begin = m.slot_start - (1.0 - SCAN.comm_share) * SCAN.scan_s  # the first scan's start
        t = begin + SCAN.scan_s + phase  # in the second scan
        s = m.serve(kind, t)
        assert s.t_answer - t == pytest.approx(_isolated_rtt(SCAN, phase, work), abs=1e-12), phase
        assert s.t_service == s.t_answer  # no jitter


def test_requests_queue_in_arrival_order_and_carry_over_into_the_next_slot():
    m = ScanModel(SCAN, seed=1)
    slot = SCAN.comm_share * SCAN.scan_s  # 1 ms: two 0.4 ms reads fit, the third carries over
    s0 = m.slot_start
    done = [m.serve("read", s0).t_answer for _ in range(6)]
    w = SCAN.read_service_s
    expected = []
    for i in range(6):
        total = (i + 1) * w
        k = math.ceil(total / slot - 1e-9) - 1  # slots filled before the one it ends in
        expected.append(s0 + k * SCAN.scan_s + (total - k * slot))
    assert done == pytest.approx(expected, abs=1e-12)
    assert np.all(np.diff(done) > 0)


def test_a_scan_holds_what_its_slot_has_room_for():
    # back-to-back reads that each fill most of a slot: one per scan, whatever the scan's phase
    spec = BUILTIN_PRESETS["s7-1200"].model_copy(update={"jitter_s": 0.0, "stall_probability": 0.0})
    m = ScanModel(spec, seed=3)
    t, answers = 0.0, []
    for _ in range(200):
        t = m.serve("read", t).t_answer + 1e-4
        answers.append(t)
    assert np.diff(answers) == pytest.approx(np.full(199, spec.scan_s), abs=1e-12)


def test_jitter_is_exponential_with_the_configured_mean():
    spec = SCAN.model_copy(update={"jitter_s": 0.001})
    m = ScanModel(spec, seed=11)
    t, j = 0.0, []
    for _ in range(20_000):
        s = m.serve("read", t)
        j.append(s.t_answer - s.t_service)
        t = s.t_answer
    j = np.array(j)
    n = len(j)
    assert j.mean() == pytest.approx(0.001, abs=4 * 0.001 / math.sqrt(n))  # sd of an exponential = its mean
    tail = np.mean(j > 0.001 * math.log(100))  # P(J > mean · ln 100) = 1 %
    assert tail == pytest.approx(0.01, abs=4 * math.sqrt(0.01 * 0.99 / n))


def test_stalls_come_at_their_rate_and_stretch_the_scans():
    spec = SCAN.model_copy(update={"stall_probability": 0.05, "stall_min_s": 0.01, "stall_max_s": 0.03})
    m = ScanModel(spec, seed=5)
    t = 0.0
    while t < 200.0:
        t = m.serve("read", t).t_answer + 0.002
    n, p = m.scans, spec.stall_probability
    assert m.stalls / n == pytest.approx(p, abs=4 * math.sqrt(p * (1 - p) / n))
    # mean scan = scan_s + p · mean stall: the timeline's span over its scans
    span_per_scan = t / n
    assert span_per_scan == pytest.approx(spec.scan_s + p * 0.02, rel=0.05)


def test_the_same_seed_gives_the_same_answers_and_another_seed_others():
    spec = BUILTIN_PRESETS["s7-1200"]

    def run(seed):
        m, t, out = make_model(spec, seed=seed), 0.0, []
        for k in range(500):
            s = m.serve("read" if k % 2 else "write", t)
            out.append((s.t_service, s.t_answer))
            t = s.t_answer + 1e-4
        return out

    assert run(3) == run(3) and run(3) != run(4)


def test_an_empirical_timing_replays_its_quantiles():
    trips = RoundTrips(p=[0.0, 0.5, 0.9, 0.99, 1.0], rtt_s=[0.002, 0.005, 0.007, 0.012, 0.040])
    m = EmpiricalModel(EmpiricalTiming(read=trips), seed=2)
    n = 40_000
    rtt = np.array([(lambda s: s.t_answer - 1.0)(m.serve("write", 1.0)) for _ in range(n)])  # writes: read's
    for q in (0.5, 0.99):
        band = 4 * math.sqrt(q * (1 - q) / n)  # the sample quantile's probability, within 4 sd
        lo, hi = trips.quantile(q - band), trips.quantile(q + band)
        assert lo <= np.quantile(rtt, q) <= hi, q
    assert rtt.min() >= 0.002 and rtt.max() <= 0.040


# --------------------------------------------------------------------------
# the lockstep link on the model
# --------------------------------------------------------------------------


def _block(**fields) -> bytearray:
    buf = bytearray(PC_TO_PLC.size)
    encode_pc_to_plc(PcToPlc(**fields), buf)
    return buf


def test_a_lockstep_read_takes_the_models_time_and_sees_the_data_at_its_service(fake_plant_class):
    # a 4.7 ms scan: the service instants wander across the PLC's 1 ms scans and the 0.1 ms substeps
    spec = SCAN.model_copy(update={"scan_s": 0.0047, "jitter_s": 0.002})
    sim = LockstepSim(plant=fake_plant_class(), s7_timing=spec, seed=9)
    twin = make_model(spec, seed=9)  # the same timeline
    sim.link.connect()
    sim.advance(0.0123)
    for _ in range(300):
        t = sim.t
        expect = twin.serve("read", t)
        hb = decode_plc_to_pc(sim.link.read_block(), PlcToPc()).plc_heartbeat
        assert expect.t_answer <= sim.t < expect.t_answer + sim.dt  # the substep at or after the answer
        assert hb == math.floor(expect.t_service / 0.001 + 1e-6) + 1  # the last scan before its service
        sim.advance(0.0017)


def test_a_lockstep_write_lands_at_its_service_and_a_late_one_still_lands(fake_plant_class):
    spec = SCAN.model_copy(update={"stall_probability": 1.0, "stall_min_s": 0.03, "stall_max_s": 0.03})
    sim = LockstepSim(plant=fake_plant_class(), s7_timing=spec, seed=4, io_timeout_s=0.02)
    twin = make_model(spec, seed=4)
    sim.link.connect()
    t = sim.t
    expect = twin.serve("write", t)
    assert expect.t_answer - t > 0.02  # every scan stalls 30 ms: the answer comes after the time-out
    with pytest.raises(LinkTimeoutError, match="S7 timing"):
        sim.link.write_block(_block(pc_heartbeat=5, stage=2))
    assert sim.t == pytest.approx(t + 0.02) and not sim.link.connected and sim.link.timeouts == 1
    assert bytes(sim.plc.pc_to_plc) == bytes(PC_TO_PLC.size)  # not served yet
    sim.run_until(expect.t_service - 1e-4)
    assert bytes(sim.plc.pc_to_plc) == bytes(PC_TO_PLC.size)
    sim.run_until(expect.t_service + 1e-4)
    assert bytes(sim.plc.pc_to_plc) == bytes(_block(pc_heartbeat=5, stage=2))  # the PLC served it after all


def test_latency_still_adds_a_fixed_time(fake_plant):
    sim = LockstepSim(plant=fake_plant, latency_s=0.003, s7_timing="ideal")
    sim.link.connect()
    sim.link.read_block()
    assert sim.t == pytest.approx(0.003)


# --------------------------------------------------------------------------
# the presets reproduce what their sources say
# --------------------------------------------------------------------------


def test_the_s7_1200_preset_reproduces_its_figures():
    # config/s7-timing.toml: probe pattern (read + write per cycle at 500 Hz) median ≈ 5.0 ms, p99 ≈ 8.9 ms;
    # back to back ≈ 5 ms per request (its sources: ≈ 5 ms per round trip, 5.7-6.0 ms per read)
    read, write = probe_statistics("s7-1200", seconds=120.0, rate_hz=500.0, write=True)
    for x in (read, write):
        x = np.asarray(x) * 1e3
        assert 4.8 <= np.median(x) <= 5.2
        assert 8.0 <= np.percentile(x, 99) <= 9.8
    assert 4.5 <= 1e3 * (np.sum(read) + np.sum(write)) / (len(read) + len(write)) <= 6.0
    single, _ = probe_statistics("s7-1200", seconds=120.0, rate_hz=47.0, write=False)  # not a multiple of the scan
    assert 4.0 <= 1e3 * np.median(single) <= 4.6


def test_the_s7_1500_preset_answers_within_about_a_millisecond():
    read, write = probe_statistics("s7-1500", seconds=60.0)
    assert np.percentile(read, 99) < 0.0015 and np.percentile(write, 99) < 0.0015
    assert 0.0003 < np.median(read) < np.median(write) < 0.0010


def test_sim_serve_refuses_an_unknown_timing():
    r = subprocess.run(
        [sys.executable, "-m", "fbpress.runtime.cli", "sim", "serve", "--port", "0", "--s7-timing", "s7-300"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "s7-300" in r.stderr and "neither a preset" in r.stderr


@pytest.mark.parametrize("command", [("sim", "serve"), ("bench",)], ids=" ".join)
def test_the_s7_timing_help_names_every_builtin_preset(command):
    """The help lists the presets by hand (the CLI does not import the schema to stay fast): it must list them all."""
    import argparse
    import re

    from fbpress.runtime.cli import build_parser

    parser, _ = build_parser()
    for name in command:
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = sub.choices[name]
    (action,) = [a for a in parser._actions if "--s7-timing" in a.option_strings]
    listed = re.search(r"a preset \(([^;]+);", action.help).group(1).split(", ")
    assert sorted(listed) == sorted(BUILTIN_PRESETS) and len(set(listed)) == len(listed)
