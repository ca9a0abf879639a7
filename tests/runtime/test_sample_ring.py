"""The PLC's position ring: every 1 ms sample reaches the estimator at any poll rate; another layout is refused."""

from __future__ import annotations

import pytest

from fbpress.runtime.chain import ControlChain
from fbpress.runtime.config import PressConfig
from fbpress.runtime.faults import FaultCode
from fbpress.runtime.plc.hardware import PressState
from fbpress.runtime.plc.layout import LAYOUT_VERSION, RING_SLOTS, LayoutVersionError, ring_slot, ring_stamp
from fbpress.runtime.stroke.estimator import VelocityEstimator

TICK = 1e-3


class RecordingEstimator(VelocityEstimator):
    """The estimator, noting every sample it is given."""

    def __init__(self, config) -> None:
        super().__init__(config)
        self.taken: list[tuple[float, float]] = []

    def update(self, position_m: float, dt: float) -> float:
        self.taken.append((position_m, dt))
        return super().update(position_m, dt)


class RingPlc:
    """A PLC that samples x(h) = h µm at every heartbeat h and keeps the ring, as the layout says."""

    def __init__(self, heartbeat: int, fill_ring: bool = True) -> None:
        self.hb = heartbeat
        self.fill_ring = fill_ring
        self.state = PressState(auto_mode=False)
        self._write()

    @staticmethod
    def position(h: int) -> float:
        return 0.01 + (h % 100_000) * 1e-6

    def _write(self) -> None:
        s = self.state
        s.plc_heartbeat = ((self.hb + 2**31) & 0xFFFFFFFF) - 2**31  # as the DINT reads
        s.position_m = self.position(self.hb)
        if self.fill_ring:
            i = ring_slot(s.plc_heartbeat)
            s.ring_stamp[i] = ring_stamp(s.plc_heartbeat)
            s.ring_position_m[i] = s.position_m

    def scan(self, n: int = 1) -> None:
        for _ in range(n):
            self.hb += 1
            self._write()


def _chain(start_hb: int, fill_ring: bool = True) -> tuple[ControlChain, RingPlc, RecordingEstimator]:
    chain = ControlChain(PressConfig())
    est = RecordingEstimator(chain.config.estimator)
    chain.estimator = est
    plc = RingPlc(start_hb, fill_ring)
    t = start_hb * TICK
    chain.anchor(t)
    chain.start_sampling(plc.state, t, t)
    return chain, plc, est


def _poll(chain: ControlChain, plc: RingPlc, ticks: int) -> None:
    plc.scan(ticks)
    t = plc.hb * TICK  # PC clock = PLC clock here: the answer comes the instant the PLC sampled
    chain.sense(plc.state, t, t, t, ticks * TICK, True, FaultCode.NONE)


@pytest.mark.parametrize("ticks", [1, 2, 5, 13, 20, RING_SLOTS])
def test_every_sample_reaches_the_estimator_at_any_poll_period(ticks):
    chain, plc, est = _chain(1000)
    first = plc.hb
    for _ in range(10):
        _poll(chain, plc, ticks)
        assert chain.samples == ticks
    # every heartbeat since the start, in order, each one tick after the one before
    assert [x for x, _ in est.taken] == pytest.approx([RingPlc.position(h) for h in range(first + 1, plc.hb + 1)])
    assert [dt for _, dt in est.taken] == pytest.approx([TICK] * len(est.taken))


def test_a_poll_slower_than_the_ring_gets_its_last_samples_and_the_gap_in_the_first_interval():
    chain, plc, est = _chain(5000)
    before = plc.hb
    _poll(chain, plc, RING_SLOTS + 8)
    assert chain.samples == RING_SLOTS
    assert [x for x, _ in est.taken] == pytest.approx(
        [RingPlc.position(h) for h in range(plc.hb - RING_SLOTS + 1, plc.hb + 1)]
    )
    # the first sample the ring still held is 9 ticks after the last one taken: its interval says so
    assert est.taken[0][1] == pytest.approx((plc.hb - RING_SLOTS + 1 - before) * TICK)
    assert [dt for _, dt in est.taken[1:]] == pytest.approx([TICK] * (RING_SLOTS - 1))


@pytest.mark.parametrize("start", [2**16 - 40, 2**15 - 40, 2**31 - 40])
def test_the_16_bit_stamp_and_the_32_bit_heartbeat_wrap_without_losing_a_sample(start):
    chain, plc, est = _chain(start)
    first = plc.hb
    for _ in range(8):
        _poll(chain, plc, 13)
    assert len(est.taken) == plc.hb - first == 8 * 13
    assert [x for x, _ in est.taken] == pytest.approx([RingPlc.position(h) for h in range(first + 1, plc.hb + 1)])
    assert [dt for _, dt in est.taken] == pytest.approx([TICK] * len(est.taken))


def test_a_slot_whose_stamp_is_not_its_heartbeats_is_skipped_and_its_time_goes_to_the_next_sample():
    # a PLC that does not fill the ring: every cycle still gives its own sample, over the whole interval
    chain, plc, est = _chain(1000, fill_ring=False)
    for _ in range(4):
        _poll(chain, plc, 7)
        assert chain.samples == 1
    assert [dt for _, dt in est.taken] == pytest.approx([7 * TICK] * 4)
    # one overwritten slot among good ones: skipped, the sample after it spans two ticks
    chain, plc, est = _chain(2000)
    plc.scan(5)
    bad = plc.hb - 2
    plc.state.ring_stamp[ring_slot(bad)] = ring_stamp(bad - RING_SLOTS)
    t = plc.hb * TICK
    chain.sense(plc.state, t, t, t, 5 * TICK, True, FaultCode.NONE)
    assert chain.samples == 4
    assert [dt for _, dt in est.taken] == pytest.approx([TICK, TICK, 2 * TICK, TICK])


def test_the_soft_plc_fills_the_ring_every_scan():
    pytest.importorskip("fbpress.hil_sim.plant")
    from fbpress.hil_sim.lockstep import LockstepSim

    sim = LockstepSim(seed=0)
    seen = {}
    for _ in range(RING_SLOTS + 10):
        sim.step_scans(1)
        rep = sim.report()
        seen[rep.plc_heartbeat] = rep.slide_position_mm
    rep = sim.report()
    for h in range(rep.plc_heartbeat - RING_SLOTS + 1, rep.plc_heartbeat + 1):
        i = ring_slot(h)
        assert rep.ring_stamp[i] == ring_stamp(h)
        assert rep.ring_position_mm[i] == seen[h]


def test_the_loop_refuses_a_plc_of_another_layout_version_naming_both_and_writes_nothing(tmp_path):
    pytest.importorskip("fbpress.hil_sim.plant")
    from fbpress.hil_sim.lockstep import LockstepSim
    from fbpress.runtime.loop import ControlLoop

    sim = LockstepSim(seed=0)
    sim.plc.report.layout_version = LAYOUT_VERSION - 1  # the PLC program of the last release
    sim.step_scans(1)
    d = PressConfig().model_dump()
    d["telemetry"]["data_dir"] = str(tmp_path / "data")
    loop = ControlLoop(PressConfig.model_validate(d), sim.link, sim.clock)
    refused = rf"PLC serves layout {LAYOUT_VERSION - 1}\b.*this PC speaks layout {LAYOUT_VERSION}\b"
    with pytest.raises(LayoutVersionError, match=refused):
        loop.run(duration_s=0.1)
    assert bytes(sim.plc.pc_to_plc) == bytes(len(sim.plc.pc_to_plc))  # not even a safe block went to it
    assert not sim.link.connected


def test_the_s7_link_names_a_layout_1_plc_by_its_24_byte_block():
    from fbpress.hil_sim.s7server import SoftPlcServer
    from fbpress.runtime.plc.layout import PC_TO_PLC
    from fbpress.runtime.plc.s7link import S7Link

    srv = SoftPlcServer()
    srv.register_db(10, bytearray(24))
    srv.register_db(11, bytearray(PC_TO_PLC.size))
    port = srv.start(0)
    try:
        link = S7Link("127.0.0.1", port)
        refused = rf"PLC serves layout 1 \(24-byte block\).*layout {LAYOUT_VERSION}"
        with pytest.raises(LayoutVersionError, match=refused):
            link.connect()
        assert not link.connected
    finally:
        srv.stop()


class SpikyRingPlc(RingPlc):
    """The ring PLC with a +5 mm reading on the heartbeats in ``spiky`` (a 3 ms glitch between two reads)."""

    def __init__(self, heartbeat: int, spiky: set[int]) -> None:
        self.spiky = spiky
        super().__init__(heartbeat)

    def _write(self) -> None:
        super()._write()
        if self.hb in self.spiky:
            i = ring_slot(self.state.plc_heartbeat)
            self.state.ring_position_m[i] += 5e-3


@pytest.mark.parametrize("ticks", [2, 13])
def test_a_spike_between_two_reads_is_implausible_at_any_poll_period_and_never_reaches_the_estimator(ticks):
    chain = ControlChain(PressConfig())
    est = RecordingEstimator(chain.config.estimator)
    chain.estimator = est
    start = 1000
    spiky = {start + 3 * ticks + 1, start + 3 * ticks + 2, start + 3 * ticks + 3}  # inside one poll interval
    plc = SpikyRingPlc(start, spiky)
    t = start * TICK
    chain.anchor(t)
    chain.start_sampling(plc.state, t, t)
    faults, fed = [], []
    for _ in range(5):
        plc.scan(ticks)
        t = plc.hb * TICK
        chain.sense(plc.state, t, t, t, ticks * TICK, True, FaultCode.NONE)
        faults.append(chain.fault)
        fed.append(len(est.taken))
    assert FaultCode.SPEED_IMPLAUSIBLE in faults
    k = faults.index(FaultCode.SPEED_IMPLAUSIBLE)
    assert k == 3  # the cycle whose ring holds the spike's first sample
    # up to that cycle's verdict the estimator took no spiky sample (after it the chain is faulted)
    assert max(x for x, _ in est.taken[: fed[k]]) < RingPlc.position(plc.hb) + 1e-9
