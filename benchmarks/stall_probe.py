"""Host-stall probe and fault classifier for the real-time soak.

A real-time soak on a shared VM sees timing faults that the runtime did not
cause: the hypervisor stops the guest's CPUs for tens of milliseconds.  This
module turns "the machine stalled" from a judgement by eye into a measurement,
and decides for every fault of a soak whether a measured stall explains it.

The probe
---------
One probe process per CPU the soak may use, pinned to that CPU, at
``SCHED_FIFO`` above the loop's priority (normal priority when not permitted,
and the summary says so).  Each sleeps ``sleep_s`` (1 ms) in a loop on
``CLOCK_MONOTONIC`` (``time.monotonic``, the clock of the loop's fault
timestamps) and records every wake whose gap to the previous wake exceeds the
sleep by more than ``threshold_s`` (0.5 ms: a hypervisor often takes a vCPU
away in pieces of 1-5 ms, which a coarser threshold would not see, and on
this machine the probes then record ≈ 1 gap a second per CPU).  Separate processes, not threads of
the soak: a probe thread would share the loop's GIL, and a GIL hold in the
soak process would then pass for a host stall.  A stall on a probe's CPU
stops the probe there, whatever runs on it.

The classifier
--------------
:func:`classify_faults` is a pure function of the faults, the stalls and the
supervision settings; :func:`fault_window` holds the rule, documented there.
"""

from __future__ import annotations

import argparse
import bisect
import contextlib
import itertools
import json
import math
import os
import select
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

#: Lower edges of the stall histogram, ms (the last bucket is open).
HISTOGRAM_EDGES_MS = (5.0, 10.0, 20.0, 50.0, 100.0)

_TIMING_CODES = {"DEADLINE_OVERRUN"}
_READ_CODES = {"LINK_TIMEOUT"}
_WRITE_CODES = {"LINK_DOWN"}
_STALE_CODES = {"STALE_DATA"}
_WATCHDOG_CODES = {"PLC_WATCHDOG"}


@dataclass(frozen=True)
class Stall:
    """One gap in a probe's 1 ms sleep loop, on ``CLOCK_MONOTONIC`` seconds.

    ``start_s`` is the probe's last wake before the gap, ``end_s`` its first
    wake after it: between them nothing shows that the CPU ran, which is how
    the loop's lateness is measured too (deadline to the next cycle start),
    and what the classifier uses.  ``stalled_s`` is the gap minus the nominal
    sleep, a lower bound on the stop itself (the histogram's figure).
    """

    start_s: float
    end_s: float
    stalled_s: float
    cpu: int | None = None

    def shifted(self, t0: float) -> Stall:
        """The same stall on a clock whose zero is ``t0`` (the loop's fault times are relative to its start)."""
        return Stall(self.start_s - t0, self.end_s - t0, self.stalled_s, self.cpu)


def stopped_s(stalls: Iterable[Stall], lo: float, hi: float) -> float:
    """Time in ``[lo, hi]`` during which at least one probe was inside a gap (the measure of their union)."""
    spans = sorted((max(s.start_s, lo), min(s.end_s, hi)) for s in stalls if s.end_s > lo and s.start_s < hi)
    total, cur_a, cur_b = 0.0, None, None
    for a, b in spans:
        if cur_b is None or a > cur_b:
            if cur_b is not None:
                total += cur_b - cur_a
            cur_a, cur_b = a, b
        else:
            cur_b = max(cur_b, b)
    if cur_b is not None:
        total += cur_b - cur_a
    return total


def stopped_everywhere_s(stalls: Sequence[Stall], lo: float, hi: float, cpus: Iterable[int]) -> float:
    """Time in ``[lo, hi]`` during which the probe of every CPU in ``cpus`` was inside a gap (the whole guest)."""
    cpus = list(cpus)
    if not cpus:
        return 0.0
    # intersect the per-CPU unions: sweep over every gap edge
    edges = sorted({lo, hi, *(x for s in stalls if s.end_s > lo and s.start_s < hi
                              for x in (max(s.start_s, lo), min(s.end_s, hi)))})
    total = 0.0
    for a, b in itertools.pairwise(edges):
        mid = 0.5 * (a + b)
        if all(any(s.cpu == c and s.start_s <= mid <= s.end_s for s in stalls) for c in cpus):
            total += b - a
    return total


@dataclass(frozen=True)
class FaultRule:
    """The supervision settings a stall must beat to cause each kind of fault.

    Parameters
    ----------
    period_s : float
        Loop period (1 / ``loop.rate_hz``).
    overrun_cycles : int
        ``supervision.overrun_cycles``.
    stale_cycles : int
        ``supervision.stale_cycles``.
    io_timeout_s : float
        ``plc.io_timeout_s``.
    watchdog_s : float
        The PLC's PC-heartbeat watchdog (the soft-PLC's ``--watchdog``, 0.1 s).
    window_periods : int
        "A few periods": how much further back than the tolerance itself the
        window before a fault reaches (the fault is detected up to a few
        cycles after the time was lost, and the probe's resolution is 1 ms).
    resolution_s : float
        How much less than the tolerance the probes may have seen stopped:
        after a stop the probe wakes first (it has the higher priority) and
        the loop a little later, so the loop's lost time is the stop plus
        its own wake-up (0.1-0.3 ms measured), which the probes cannot see.
    motion_after_s : float
        How long after a stall of the soft-PLC's own process a motion fault
        is still laid to it (:func:`classify_faults`): the motion checks
        judge the slide over a few cycles, well under a second.
    """

    period_s: float
    overrun_cycles: int
    stale_cycles: int
    io_timeout_s: float
    watchdog_s: float = 0.1
    window_periods: int = 5
    resolution_s: float = 0.0005
    motion_after_s: float = 1.0


def fault_window(
    code: str, t_fault_s: float, rule: FaultRule, late_run_s: float | None = None
) -> tuple[float, float, float] | None:
    """``(lo, hi, need)``: a fault ``code`` at ``t_fault_s`` is explained by the host when the probes were
    stopped for at least ``need`` seconds within ``[lo, hi]``; None for a code no stall can produce.

    The rule, with ``T`` the period, ``W = window_periods × T`` and "stopped"
    meaning inside a probe gap on any CPU (:func:`stopped_s`).  The loop stamps
    a fault with the start of the cycle that detected it; ``+T`` after it
    covers the probe waking a little after the loop:

    ========================  ==================================  ====================================
    fault                     window                              stopped at least
    ========================  ==================================  ====================================
    ``DEADLINE_OVERRUN``      ``[t − R − W, t + T]``               ``overrun_cycles × T``
    ``LINK_TIMEOUT``          ``[t − W, t + io_timeout_s + W]``   ``io_timeout_s`` (the read's bound)
    ``LINK_DOWN``             ``[t − io_timeout_s − 2T − W, t+T]``  ``io_timeout_s`` (the write before)
    ``STALE_DATA``            ``[t − stale_cycles·T − W, t + T]``  ``(stale_cycles − 1) × T``
    ``PLC_WATCHDOG``          ``[t − watchdog_s − W, t + T]``     ``watchdog_s``
    anything else             —                                   never (sensor, E-stop, protocol ...)
    ========================  ==================================  ====================================

    The test is ``stopped ≥ need − resolution_s``.  ``DEADLINE_OVERRUN``
    counts every deadline of a run of late cycles (a
    cycle ``n`` periods late misses ``n``), so the stopped time may come in
    several pieces (a hypervisor often stops a vCPU many times in a burst,
    each stop shorter than the tolerance) — but it must add up to the
    tolerance inside the run of late cycles that ended in the fault: ``R`` is
    that run's length (``late_run_s``, :func:`late_run_s`, from the loop's
    records) and at least ``overrun_cycles × T``.  A window of only
    ``overrun_cycles × T`` would cut a long run in two: a 97.8 ms gap of the
    loop with 85 ms of it stopped would be judged on its last 30 ms alone
    (docs/reliability.md, "Host stalls").
    """
    T, w, t = rule.period_s, rule.window_periods * rule.period_s, t_fault_s
    if code in _TIMING_CODES:
        run = max(rule.overrun_cycles * T, late_run_s or 0.0)
        return t - run - w, t + T, rule.overrun_cycles * T
    if code in _READ_CODES:
        return t - w, t + rule.io_timeout_s + w, rule.io_timeout_s
    if code in _WRITE_CODES:
        return t - rule.io_timeout_s - 2 * T - w, t + T, rule.io_timeout_s
    if code in _STALE_CODES:
        return t - rule.stale_cycles * T - w, t + T, (rule.stale_cycles - 1) * T
    if code in _WATCHDOG_CODES:
        return t - rule.watchdog_s - w, t + T, rule.watchdog_s
    return None


def late_run_s(cycles_before: dict | None, t_fault_s: float, period_s: float) -> float | None:
    """Length of the run of late cycles that ends with the cycle stamped ``t_fault_s``, from the loop's records.

    ``cycles_before`` is the soak's record of the cycles before a fault
    (``t0_s``: the first one's start on the faults' clock; ``period_ms``: each
    cycle's start minus the previous one's).  A cycle started more than a
    period after its deadline — the previous start plus a period once the
    loop is late — is one whose interval exceeds two periods; the run is the
    sum of those intervals back from the fault's cycle to the last cycle on
    time.  None when the records do not reach the fault's cycle.
    """
    if not cycles_before or "t0_s" not in cycles_before:
        return None
    iv = [x * 1e-3 for x in cycles_before.get("period_ms") or []]
    if not iv:
        return None
    # starts of the recorded cycles (the first interval is the first cycle's own, before t0_s)
    starts, t = [], cycles_before["t0_s"]
    for k, x in enumerate(iv):
        if k:
            t += x
        starts.append(t)
    # the fault's cycle: its start is the fault's stamp (rounded to 0.1 ms in the record)
    k = min(range(len(starts)), key=lambda j: abs(starts[j] - t_fault_s))
    if abs(starts[k] - t_fault_s) > 0.5 * period_s + 1e-3:
        return None
    run = 0.0
    while k >= 0 and iv[k] > 2.0 * period_s:
        run += iv[k]
        k -= 1
    return run


def classify_faults(
    faults: Iterable[dict],
    stalls: Sequence[Stall],
    rule: FaultRule,
    cpus: Iterable[int] | None = None,
    plc_stalls: Sequence[Stall] = (),
) -> dict:
    """Split a soak's faults into "explained by a host stall" and "unexpected" (rule: :func:`fault_window`).

    The soft-PLC stands in for the PLC and the press, and its process stalls
    on a busy host as any other does (an S7-1200 and a press never do): while
    it stands still the PC talks to a press whose time has stopped, then
    catches up in a burst.  Its stalls (``plc_stalls``, the process's own
    record, :meth:`fbpress.hil_sim.realtime.RealtimeSim.lag_episodes`) count
    as stopped time in every window of :func:`fault_window` like the probes'
    gaps; and a fault no host stall can cause (a motion fault: the slide too
    fast, the wrong way, off its target) is laid to the soft-PLC when its
    process was later than ``io_timeout_s`` — later than the configuration
    lets the PLC answer — within ``motion_after_s`` before the fault.

    Parameters
    ----------
    faults : iterable of dict
        Each with ``t_s`` (the loop's fault time, on the stalls' clock) and
        ``name`` (the :class:`fbpress.runtime.faults.FaultCode` name), and optionally
        ``late_run_s`` (:func:`late_run_s`); other keys are kept.
    stalls : sequence of Stall
        Every gap the probes recorded, on the same clock as ``t_s``.
    rule : FaultRule
        The settings the soak ran with.
    cpus : iterable of int, optional
        The probed CPUs (for the time stopped on every CPU at once); default:
        those with a stall in ``stalls`` — give them when ``stalls`` holds
        only the stalls near the faults.
    plc_stalls : sequence of Stall, optional
        The soft-PLC process's stalls on the same clock (``stalled_s``: how
        late it was).

    Returns
    -------
    dict
        ``faults_total``, ``faults_explained_by_host_stall``,
        ``faults_explained_by_soft_plc_stall`` (of those, the ones only the
        soft-PLC's stalls explain), ``faults_unexpected``, ``unexpected``
        (those rows) and ``faults``: each fault with ``explained``, the
        window, the time stopped in it on any CPU and on every CPU at once
        (ms), the CPUs whose probes stopped in it, the soft-PLC's time
        stopped in it, and the soft-PLC's worst stall of the second before it
        (``soft_plc_stall``; ``ended_before_fault_s`` < 0: still running then).
    """
    cpus = sorted(cpus) if cpus is not None else sorted({s.cpu for s in stalls if s.cpu is not None})
    plc_stalls = sorted(plc_stalls, key=lambda s: s.end_s)
    ends = [s.end_s for s in plc_stalls]
    out = []
    for f in faults:
        t = f["t_s"]
        win = fault_window(f["name"], t, rule, f.get("late_run_s"))
        row = {**f}
        # the soft-PLC's stalls that ended in the second before the fault (or were still running at it)
        recent = [s for s in plc_stalls[bisect.bisect_left(ends, t - rule.motion_after_s):]
                  if s.start_s < t + rule.period_s]
        worst = max(recent, key=lambda s: s.stalled_s, default=None)
        if worst is not None:
            row["soft_plc_stall"] = {"lag_ms": round(worst.stalled_s * 1e3, 2),
                                     "ended_before_fault_s": round(t - worst.end_s, 4)}
        if win is None:
            late = worst is not None and worst.stalled_s >= rule.io_timeout_s
            row.update(explained=late, by="soft-PLC" if late else None,
                       why=None if late else "no host stall can cause this code")
        else:
            lo, hi, need = win
            inside = [s for s in stalls if s.end_s > lo and s.start_s < hi]
            plc_in = [s for s in plc_stalls if s.end_s > lo and s.start_s < hi]
            host = stopped_s(inside, lo, hi)
            got = stopped_s([*inside, *plc_in], lo, hi)
            ok = got >= need - rule.resolution_s
            row.update(
                explained=ok,
                by="host" if host >= need - rule.resolution_s else ("soft-PLC" if ok else None),
                window_s=[round(lo, 4), round(hi, 4)],
                need_ms=round(need * 1e3, 2),
                stopped_ms=round(host * 1e3, 2),
                stopped_all_cpus_ms=round(stopped_everywhere_s(inside, lo, hi, cpus) * 1e3, 2) if cpus else None,
                cpus=sorted({s.cpu for s in inside} - {None}),
                soft_plc_stopped_ms=round(stopped_s(plc_in, lo, hi) * 1e3, 2),
            )
        out.append(row)
    unexpected = [r for r in out if not r["explained"]]
    return {
        "faults_total": len(out),
        "faults_explained_by_host_stall": len(out) - len(unexpected),
        "faults_explained_by_soft_plc_stall": sum(1 for r in out if r.get("by") == "soft-PLC"),
        "faults_unexpected": len(unexpected),
        "unexpected": unexpected,
        "faults": out,
    }


def summarize_stalls(stalls: Sequence[Stall], n_cpus: int | None = None) -> dict:
    """Count, max and p99 of the stalls (ms), a histogram, and how many hit every CPU at once.

    ``all_cpus`` counts stalls of one CPU's probe that overlap a stall of every
    other probe (the whole guest stopped); it needs ``n_cpus``.
    """
    ms = sorted(s.stalled_s * 1e3 for s in stalls)
    hist = {}
    for i, lo in enumerate(HISTOGRAM_EDGES_MS):
        hi = HISTOGRAM_EDGES_MS[i + 1] if i + 1 < len(HISTOGRAM_EDGES_MS) else math.inf
        label = f"{lo:g}-{hi:g}" if math.isfinite(hi) else f">={lo:g}"
        hist[label] = sum(lo <= x < hi for x in ms)
    out = {
        "count": len(ms),
        "max_ms": round(ms[-1], 2) if ms else 0.0,
        "p99_ms": round(ms[min(len(ms) - 1, int(0.99 * len(ms)))], 2) if ms else 0.0,
        "median_ms": round(ms[len(ms) // 2], 2) if ms else 0.0,
        "histogram_ms": hist,
    }
    cpus = sorted({s.cpu for s in stalls if s.cpu is not None})
    out["per_cpu"] = {str(c): sum(s.cpu == c for s in stalls) for c in cpus}
    if n_cpus and n_cpus > 1:
        lead = cpus[0] if cpus else None
        first = [s for s in stalls if s.cpu == lead]
        others = [_Overlaps([o for o in stalls if o.cpu == c]) for c in range(n_cpus) if c != lead]
        out["all_cpus"] = sum(all(o.any_with(s) for o in others) for s in first)
    return out


class _Overlaps:
    """Whether any of one CPU's stalls overlaps a given one: O(log n) per question.

    A 30-minute soak records some 10⁵ stalls per CPU; asking every stall against every other
    one would take hours at the end of the run.  Sorted by start with a running maximum of the
    ends, "some stall starting by ``s.end_s`` ends at or after ``s.start_s``" is one bisection.
    """

    def __init__(self, stalls: Sequence[Stall]) -> None:
        ordered = sorted(stalls, key=lambda x: x.start_s)
        self._starts = [x.start_s for x in ordered]
        self._max_end = list(itertools.accumulate((x.end_s for x in ordered), max))

    def any_with(self, s: Stall) -> bool:
        k = bisect.bisect_right(self._starts, s.end_s)  # those starting at or before s ends
        return k > 0 and self._max_end[k - 1] >= s.start_s


def read_steal_ticks(path: str = "/proc/stat") -> dict[str, int]:
    """Steal ticks (USER_HZ) per ``cpu`` line of ``/proc/stat`` (``cpu`` = all CPUs); empty if unreadable."""
    out: dict[str, int] = {}
    with contextlib.suppress(OSError):
        for line in Path(path).read_text(encoding="ascii").splitlines():
            f = line.split()
            if f and f[0].startswith("cpu") and len(f) > 8:
                out[f[0]] = int(f[8])
    return out


def steal_seconds(start: dict[str, int], end: dict[str, int]) -> dict[str, float]:
    """Steal time between two :func:`read_steal_ticks` readings, seconds per ``cpu`` line."""
    hz = os.sysconf("SC_CLK_TCK")
    return {k: round((end[k] - start[k]) / hz, 2) for k in end if k in start}


# ----------------------------------------------------------------------------------------
# the probe process
# ----------------------------------------------------------------------------------------
def _probe_main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="one host-stall probe (run by StallProbe); stops at EOF on stdin")
    ap.add_argument("--cpu", type=int, default=None)
    ap.add_argument("--fifo", type=int, default=0)
    ap.add_argument("--sleep-s", type=float, default=0.001)
    ap.add_argument("--threshold-s", type=float, default=0.0005)
    args = ap.parse_args(argv)
    import gc

    gc.disable()  # a collection in the probe would pass for a stall
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the soak's Ctrl-C ends us through stdin, after its summary
    note = None
    if args.cpu is not None:
        os.sched_setaffinity(0, {args.cpu})
    fifo = False
    if args.fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.fifo))
            fifo = True
        except OSError as exc:
            note = f"SCHED_FIFO {args.fifo} not permitted ({exc}); normal priority"
    sleep, mono, thr, nap = time.sleep, time.monotonic, args.threshold_s, args.sleep_s
    stdin = sys.stdin.fileno()
    wakes = 0
    worst = 0.0
    # The first gap starts before "ready" is said: a stop right after it is inside the record.
    t_prev = mono()
    print(json.dumps({"event": "ready", "cpu": args.cpu, "sched_fifo": args.fifo if fifo else None, "note": note}),
          flush=True)
    while True:
        sleep(nap)
        t = mono()
        stalled = t - t_prev - nap
        if stalled > thr:
            print(json.dumps({"start_s": t_prev, "end_s": t, "stalled_s": stalled}), flush=True)
            t_printed = mono()
            if t_printed - t < thr:
                # a short print is the probe's own time, not the host's; a long one held a stop of the
                # host as well, which the next gap must still cover (so its start stays before the print)
                t = t_printed
        worst = max(worst, stalled)
        wakes += 1
        if wakes % 200 == 0 and select.select([stdin], [], [], 0)[0] and not os.read(stdin, 4096):
            break
        t_prev = t
    print(json.dumps({"event": "done", "wakes": wakes, "worst_stalled_s": worst}), flush=True)
    return 0


class StallProbe:
    """One probe process per CPU, their stalls collected by reader threads.

    Parameters
    ----------
    fifo : int
        ``SCHED_FIFO`` priority of the probes (0: normal priority).
    cpus : iterable of int, optional
        CPUs to probe (default: every CPU this process may run on).
    threshold_s, sleep_s : float
        Record gaps longer than ``sleep_s + threshold_s``.
    capacity : int
        Stalls kept (rows of a preallocated array; later ones are counted in
        :attr:`dropped`).  The soak measures its own process's memory: the
        probe's bookkeeping must not grow with the stalls it records (one
        object per stall did: ≈ 1 KiB per stall of RSS high-water with the
        10 s provisional classification, +4.9 % in a 30-minute soak of 3,752
        stalls).  2²⁰ rows (32 MiB mapped, paged in as written): a 30-minute soak
        on a busy 2-vCPU guest records ≈ 320,000.

    Attributes
    ----------
    count : int
        Stalls recorded (kept or dropped).
    max_s : float
        Longest stall recorded (``stalled_s``).
    """

    def __init__(self, fifo: int = 0, cpus: Iterable[int] | None = None, threshold_s: float = 0.0005,
                 sleep_s: float = 0.001, capacity: int = 1 << 20) -> None:
        import numpy as np

        self.fifo, self.threshold_s, self.sleep_s = fifo, threshold_s, sleep_s
        self.cpus = sorted(cpus if cpus is not None else os.sched_getaffinity(0))
        # start, end, stalled, cpu; zeros() maps pages lazily: a row costs 32 B of RSS when written
        self._rows = np.zeros((capacity, 4))
        self._n = 0
        self.count = 0
        self.dropped = 0
        self.max_s = 0.0
        self.ready: list[dict] = []
        self.done: list[dict] = []
        self._procs: list[subprocess.Popen] = []
        self._readers: list[threading.Thread] = []
        self._lock = threading.Lock()
        self.steal_start: dict[str, int] = {}
        self.steal_end: dict[str, int] = {}

    def start(self) -> StallProbe:
        """Spawn the probes and wait until each has reported its scheduling."""
        self.steal_start = read_steal_ticks()
        for cpu in self.cpus:
            cmd = [sys.executable, str(Path(__file__).resolve()), "--cpu", str(cpu), "--fifo", str(self.fifo),
                   "--sleep-s", str(self.sleep_s), "--threshold-s", str(self.threshold_s)]
            p = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1)
            self._procs.append(p)
            hello = json.loads(p.stdout.readline() or "{}")  # type: ignore[union-attr]
            if hello.get("event") != "ready":
                self.stop()
                raise RuntimeError(f"stall probe on CPU {cpu} did not start: {hello!r}")
            self.ready.append(hello)
            th = threading.Thread(target=self._read, args=(p, cpu), name=f"stall-probe-{cpu}", daemon=True)
            th.start()
            self._readers.append(th)
        return self

    def _read(self, p: subprocess.Popen, cpu: int) -> None:
        for line in p.stdout:  # type: ignore[union-attr]
            msg = json.loads(line)
            if msg.get("event") == "done":
                with self._lock:
                    self.done.append({"cpu": cpu, **msg})
            elif "stalled_s" in msg:
                with self._lock:
                    self.count += 1
                    self.max_s = max(self.max_s, msg["stalled_s"])
                    if self._n < len(self._rows):
                        self._rows[self._n] = (msg["start_s"], msg["end_s"], msg["stalled_s"], cpu)
                        self._n += 1
                    else:
                        self.dropped += 1

    def snapshot(self) -> list[Stall]:
        """The stalls recorded so far (one object each: for the end of a run, not every few seconds)."""
        with self._lock:
            rows = self._rows[: self._n].copy()
        return [Stall(float(a), float(b), float(c), int(k)) for a, b, c, k in rows]

    def near(self, times_s: Iterable[float], margin_s: float = 1.0) -> list[Stall]:
        """The stalls overlapping ``[t − margin_s, t + margin_s]`` for any ``t`` in ``times_s`` (the probes' clock).

        What a fault's classification needs (its window is at most a few
        hundred ms): one pass over the array, no object per recorded stall,
        so the soak's memory does not grow with the run.
        """
        import numpy as np

        times = list(times_s)
        with self._lock:
            rows = self._rows[: self._n]
            keep = np.zeros(len(rows), dtype=bool)
            for t in times:
                keep |= (rows[:, 1] >= t - margin_s) & (rows[:, 0] <= t + margin_s)
            rows = rows[keep].copy()
        return [Stall(float(a), float(b), float(c), int(k)) for a, b, c, k in rows]

    def stop(self) -> None:
        """End the probes (EOF on their stdin) and read the steal counters."""
        for p in self._procs:
            with contextlib.suppress(OSError):
                p.stdin.close()  # type: ignore[union-attr]
        for p in self._procs:
            try:
                p.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        for th in self._readers:
            th.join(5.0)
        self.steal_end = read_steal_ticks()

    def summary(self, t0: float = 0.0) -> dict:
        """Scheduling of the probes, stall statistics and steal time (stall times relative to ``t0``)."""
        fifo = [r.get("sched_fifo") for r in self.ready]
        notes = sorted({r["note"] for r in self.ready if r.get("note")})
        return {
            "probes": len(self.ready),
            "cpus": self.cpus,
            "sched_fifo": fifo[0] if fifo and all(f == fifo[0] for f in fifo) else fifo,
            "priority_note": notes or None,
            "threshold_ms": self.threshold_s * 1e3,
            "sleep_ms": self.sleep_s * 1e3,
            "wakes": sum(d.get("wakes", 0) for d in self.done),
            "dropped": self.dropped,
            **summarize_stalls(self.snapshot(), len(self.cpus)),
            "steal_s": steal_seconds(self.steal_start, self.steal_end) if self.steal_end else None,
            "longest": [asdict(s.shifted(t0)) for s in sorted(self.snapshot(), key=lambda s: -s.stalled_s)[:10]],
        }


if __name__ == "__main__":
    sys.exit(_probe_main())
