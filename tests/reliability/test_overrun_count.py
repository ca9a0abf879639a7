"""DEADLINE_OVERRUN counts each missed deadline once.

``supervision.overrun_cycles`` = N means "N consecutive deadlines missed; a
cycle n periods late misses n": one stall shorter than N periods must not
fault the press, one longer must.  The loop runs on the lockstep soft-PLC
with a clock whose next sleep overshoots once by the stall (a stop of the PC
while the loop waits for its deadline, as the soak's probes measured).

The trap this guards against: if the late cycle reported its lateness and
``ControlLoop.tick`` then advanced the deadline by one period only, it would
still be far behind and carry ``now − deadline`` to the next cycle as well, so
one 12.5 ms stall at 500 Hz would count 6 + 5 = 11 ≥ 10 and fault — half the
configured tolerance.  ``ControlLoop.tick`` therefore anchors the next deadline
one period after a late cycle's start, so the carry holds only time lost inside
the cycle.
"""

from __future__ import annotations

import pytest

from fbpress.hil_sim.lockstep import LockstepSim
from fbpress.runtime.config import PressConfig
from fbpress.runtime.faults import FaultCode
from fbpress.runtime.loop import ControlLoop


class StallOnceClock:
    """The simulator's clock; ``stall_s`` makes the next ``sleep_until`` return that much late."""

    def __init__(self, inner) -> None:
        self.inner, self.stall_s = inner, 0.0

    def now(self) -> float:
        return self.inner.now()

    def sleep_until(self, t: float) -> None:
        stall, self.stall_s = self.stall_s, 0.0
        self.inner.sleep_until(t + stall)


def overruns_after_one_stall(stall_s: float, data_dir) -> tuple[list[int], int, ControlLoop]:
    sim = LockstepSim(seed=0)
    clock = StallOnceClock(sim.clock)
    d = PressConfig().model_dump()
    d["telemetry"]["data_dir"] = str(data_dir)  # a fault writes its trace
    loop = ControlLoop(PressConfig.model_validate(d), sim.link, clock)
    loop.start()
    try:
        for _ in range(50):
            loop.tick()
        assert not loop.stats.faults and loop.stats.late_cycles == 0  # a healthy start, or the test means nothing
        clock.stall_s = stall_s
        for _ in range(50):
            loop.tick()
    finally:
        loop.stop()
    codes = [c for _, c, _ in loop.stats.faults]
    return codes, loop.stats.late_cycles, loop


@pytest.mark.parametrize("fraction", [0.6, 0.9])
def test_one_stall_shorter_than_the_overrun_tolerance_does_not_fault(fraction, tmp_path):
    cfg = PressConfig()
    tolerance_s = cfg.supervision.overrun_cycles / cfg.loop.rate_hz
    codes, late, _ = overruns_after_one_stall(fraction * tolerance_s, tmp_path)
    assert FaultCode.DEADLINE_OVERRUN not in codes
    assert FaultCode.PLC_WATCHDOG not in codes  # the PLC's watchdog tolerates what the PC does
    assert late == 1  # one stall, one late cycle


def test_one_stall_longer_than_the_overrun_tolerance_faults(tmp_path):
    cfg = PressConfig()
    tolerance_s = cfg.supervision.overrun_cycles / cfg.loop.rate_hz
    codes, late, loop = overruns_after_one_stall(1.1 * tolerance_s, tmp_path)
    # the PLC's watchdog is the PC's own tolerance (+ a write and a scan): either may be read first
    assert len(codes) == 1 and codes[0] in (FaultCode.DEADLINE_OVERRUN, FaultCode.PLC_WATCHDOG)
    assert late >= 1
    assert loop.cmd.controller_active is False  # the safe block went out
