"""When the control loop reads, acts and writes under an S7 answer timing: the GA's view of the link.

On a real S7-1200 a read answers milliseconds after it was sent, with data from a scan before its
answer, and a write lands milliseconds after the command was computed; ``rate_hz = "auto"`` picks the
loop's period from the link measured at start. :class:`LoopTimeline` replays the lockstep bench's
loop (:class:`fbpress.runtime.loop.ControlLoop` on :class:`fbpress.hil_sim.lockstep.LockstepLink`)
on the same timing model with the same seed: its start-up exchanges and link measurement (so the
same period and write delay), then, per cycle, its deadline, the read's request and answer times,
and the PLC scans where the read took its data, where the chain's command was computed and where
the write lands. The timeline depends on the timing only, not on what the presses do, so one
timeline serves every candidate of a population (:mod:`fbpress.tuning.tune.sim`).

A link time-out (an answer later than the I/O bound) faults the loop; the GA models a healthy link
only and raises :class:`TimelineError` there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

from fbpress.hil_sim.s7timing import model_for
from fbpress.runtime.config import PressConfig
from fbpress.runtime.plc.link_timing import LinkTiming, check_rate, fastest_rate_hz

__all__ = ["CycleTiming", "LoopTimeline", "TimelineError", "timeline_for"]


class TimelineError(Exception):
    """The timing makes the loop time out (the GA models a healthy link only)."""


@dataclass(frozen=True, slots=True)
class CycleTiming:
    """One cycle of the loop on the timeline (times on the simulated clock [s], scans as PLC scan indices)."""

    t_start: float
    """The cycle's start (the loop clock)."""
    t_s: float
    """The cycle's time as the chain gets it (since the loop started)."""
    dt: float
    """The measured period since the previous cycle."""
    lateness: float
    """What deadline supervision is told."""
    t_request: float
    """The read was sent."""
    t_answer: float
    """The read's answer was back: the chain computes the command now."""
    read_scan: int
    """The read's data are those of this scan."""
    act_scan: int
    """The last scan before the command was computed (the target changes after it)."""
    write_scan: int
    """The first scan that sees this cycle's write."""


class LoopTimeline:
    """The lockstep loop's timing under an S7 timing (see the module docstring).

    Parameters
    ----------
    config : PressConfig
        The runtime config (``loop`` and ``supervision`` decide the period and the deadlines).
    timing : str or S7Timing or None
        As ``LockstepSim(s7_timing=...)``: a preset name or timing file, a timing, or None (ideal).
    seed : int
        Seed of the timing's random parts (the bench seeds them with its ``--seed``).
    dt : float
        Plant substep [s] (the lockstep clock stops on whole substeps).
    scan_period_s : float
        PLC scan period [s].
    io_timeout_s : float, optional
        The lockstep link's bound on an answer (default ``config.plc.io_timeout_s``, as the bench).

    Attributes
    ----------
    period_s : float
        The loop's period (``rate_hz``, or the one ``"auto"`` chose from the measured link).
    write_delay_s, read_delay_s : float
        The chain's ``write_delay_s`` and ``read_delay_s`` (the measured p50s; 0 without a link measurement).
    link : LinkTiming or None
        The start-up measurement.
    start_request, start_answer : float
        The start-up read that starts the estimator (``ControlChain.start_sampling``).
    start_scan : int
        Its data's scan.
    """

    def __init__(
        self,
        config: PressConfig,
        timing=None,
        *,
        seed: int = 0,
        dt: float = 1e-4,
        scan_period_s: float = 1e-3,
        io_timeout_s: float | None = None,
    ) -> None:
        self.label, self._model = model_for(timing, seed=seed)
        self._dt = dt
        self._per_scan = round(scan_period_s / dt)
        self._io_timeout = config.plc.io_timeout_s if io_timeout_s is None else io_timeout_s
        self._k = 0  # the lockstep clock, in substeps
        self.cycles: list[CycleTiming] = []
        lc = config.loop
        # ControlLoop._after_connect: the layout-version read, the safe block, the link measurement
        self._read()
        self._write()
        self.period_s = lc.period_s
        self.write_delay_s = self.read_delay_s = 0.0
        self.link: LinkTiming | None = None
        if lc.link_probe_exchanges:
            reads, writes = [], []
            for _ in range(lc.link_probe_exchanges):
                t0 = self.now
                self._write()
                t1 = self.now
                self._read()
                reads.append(self.now - t1)
                writes.append(t1 - t0)
            self.link = LinkTiming(tuple(reads), tuple(writes))
            fit = {"compute_s": lc.compute_budget_s, "overrun_cycles": config.supervision.overrun_cycles}
            fastest = fastest_rate_hz(
                self.link, margin=lc.rate_margin, **fit, max_hz=lc.rate_max_hz, tick_s=config.plc.heartbeat_period_s
            )
            self.write_delay_s = self.link.write_p50_s
            self.read_delay_s = self.link.read_p50_s
            if lc.rate_hz == "auto":
                self.period_s = 1.0 / fastest
            else:
                check_rate(lc.rate_hz, self.link, **fit, fastest_hz=fastest)
        self.start_request = self.now
        self.start_scan = self._read()
        self.start_answer = self.now
        # ControlLoop.start: the deadlines start here
        self._t0 = self._deadline = self._last_t = self.now
        self._carried = 0.0

    @property
    def now(self) -> float:
        return self._k * self._dt

    def __getitem__(self, c: int) -> CycleTiming:
        """Cycle ``c`` (0: the loop's first), computed on demand."""
        while len(self.cycles) <= c:
            self._cycle()
        return self.cycles[c]

    # ------------------------------------------------------------------
    def _serve(self, kind: str) -> tuple[int, int]:
        """One request at the clock's time: (substep of its service, substep of its answer)."""
        t = self.now
        served = self._model.serve(kind, t)
        if served.t_answer - t > self._io_timeout:
            raise TimelineError(
                f"the S7 timing ({self.label}) answers a {kind} sent at t = {t:.4f} s after "
                f"{(served.t_answer - t) * 1e3:.1f} ms, beyond the {self._io_timeout * 1e3:.0f} ms I/O bound: the "
                "loop would fault there (tune with another seed)"
            )
        # LockstepSim.run_to_service, then run_until (the clock never goes back)
        k_service = max(self._k, math.floor(served.t_service / self._dt + 1e-6))
        self._k = max(k_service, math.ceil(served.t_answer / self._dt - 1e-6))
        return k_service, self._k

    def _read(self) -> int:
        """A read: the scan whose data it returns (the last one at or before its service)."""
        k_service, _ = self._serve("read")
        return k_service // self._per_scan

    def _write(self) -> int:
        """A write: the first scan after its service sees it."""
        k_service, _ = self._serve("write")
        return k_service // self._per_scan + 1

    def _sleep_until(self, t: float) -> None:
        self._k = max(self._k, max(0, math.ceil(t / self._dt - 1e-6)))

    def _cycle(self) -> None:
        """ControlLoop.tick's timing: the cycle, then the next deadline and the sleep to it."""
        period = self.period_s
        t_start = self.now
        lateness = max(t_start - self._deadline, self._carried)
        self._carried = 0.0
        dt = t_start - self._last_t if self.cycles else period
        self._last_t = t_start
        t_request = self.now
        read_scan = self._read()
        t_answer = self.now
        act_scan = self._k // self._per_scan
        write_scan = self._write()
        self.cycles.append(
            CycleTiming(t_start, t_start - self._t0, dt, lateness, t_request, t_answer, read_scan, act_scan, write_scan)
        )
        if t_start - self._deadline > period:
            self._deadline = t_start
        self._deadline += period
        now = self.now
        if now > self._deadline + period:
            self._carried = now - self._deadline
            self._deadline = now
        self._sleep_until(self._deadline)


def _key(config: PressConfig) -> str:
    """The parts of a config the timeline depends on (the gains do not enter it)."""
    return config.model_dump_json(include={"loop", "supervision", "plc"})


@lru_cache(maxsize=8)
def _cached(key: str, timing, seed: int, dt: float, scan_period_s: float) -> LoopTimeline:
    return LoopTimeline(PressConfig.model_validate_json(key), timing, seed=seed, dt=dt, scan_period_s=scan_period_s)


def timeline_for(config: PressConfig, timing=None, *, seed: int = 0, dt: float = 1e-4, scan_period_s: float = 1e-3):
    """The :class:`LoopTimeline` of ``config`` under ``timing`` (one per process and key: they grow on demand)."""
    try:
        hash(timing)
    except TypeError:
        return LoopTimeline(config, timing, seed=seed, dt=dt, scan_period_s=scan_period_s)
    return _cached(_key(config), timing, seed, dt, scan_period_s)
