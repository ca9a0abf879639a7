"""Per-cycle telemetry: a preallocated ring, and a writer thread for stroke and fault traces.

The loop writes one record per cycle into a numpy structured ring (no
allocation: item assignment into preallocated memory) and, when a stroke ends,
appends ``(stroke, first, end)`` cursors to a deque.  The writer thread copies
that span out of the ring, computes the stroke summary, writes the trace and
logs the summary.  The loop never waits for the writer.  If the writer falls so
far behind that the ring overwrote a span before it was copied, or the disk
refuses the file, the loss is counted (``records_lost``, ``strokes_lost``) and
logged — never silent.

A fault gets a trace of its own (``fault-NNNNNNN.csv``, same columns): the stroke
it ended, or the last ``fault_history_s`` outside a stroke, and ``fault_tail_s``
after it, so the plant's response to the safe output is on record too.  Fault
traces have their own numbering, retention and counters (``faults_written``,
``faults_lost``): the stroke counters stay those of completed strokes.
"""

from __future__ import annotations

import collections
import contextlib
import os
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import structlog
from pydantic import BaseModel, ConfigDict, Field, field_validator

RECORD_DTYPE = np.dtype(
    [
        ("t_s", "f8"),
        ("stage", "i2"),
        ("position_m", "f8"),
        ("speed_est_m_s", "f8"),
        ("target_m_s", "f8"),
        ("pump_rpm", "f4"),
        ("valve_mA", "f4"),
        # f8: a PLC REAL in bar times 1e5 can exceed the float32 range (a corrupt block is recorded as it came)
        ("main_pressure_Pa", "f8"),
        ("fast_pressure_Pa", "f8"),
        ("supply_pressure_Pa", "f8"),
        ("period_s", "f4"),
        ("compute_s", "f4"),
        ("io_s", "f4"),
        ("fault_code", "i2"),
    ]
)


class TelemetryConfig(BaseModel):
    """Where stroke traces go and how many are kept."""

    model_config = ConfigDict(extra="forbid")

    data_dir: Path = Field(Path("fbpress-data"), description="directory for stroke traces (created 0750)")
    write_traces: bool = Field(True, description="write one CSV trace per completed stroke")
    keep_strokes: int = Field(500, ge=1, le=1_000_000, description="traces kept; the oldest are removed first")
    ring_cycles: int = Field(
        1 << 16, ge=1024, le=1 << 22,
        description="per-cycle records held in memory (must exceed the longest stroke plus writer lag)",
    )
    fault_traces: bool = Field(
        True, description="write one CSV trace per fault (fault-NNNNNNN.csv): the stroke it ended, and what followed"
    )
    fault_history_s: float = Field(
        2.0, ge=0.0, le=60.0, description="a fault outside a stroke: the seconds before it its trace starts with"
    )
    fault_tail_s: float = Field(
        1.0, ge=0.0, le=60.0,
        description="seconds after the fault its trace goes on (the press's response to the safe output)",
    )
    keep_faults: int = Field(100, ge=1, le=1_000_000, description="fault traces kept; the oldest are removed first")

    @field_validator("data_dir")
    @classmethod
    def _usable_path(cls, v: Path) -> Path:
        if "\0" in str(v):
            raise ValueError("a path cannot contain a NUL character")
        return v


class Ring:
    """A fixed-size ring of :data:`RECORD_DTYPE` records with a monotonic cursor."""

    def __init__(self, capacity: int) -> None:
        self.buf = np.zeros(capacity, dtype=RECORD_DTYPE)
        self.capacity = capacity
        self.cursor = 0  # index of the next record to write, never wraps

    def slot(self) -> np.void:
        """The record to fill this cycle (advance with :meth:`commit`)."""
        return self.buf[self.cursor % self.capacity]

    def commit(self) -> None:
        self.cursor += 1

    def write(self, row: tuple) -> None:
        """Store one record (fields in :data:`RECORD_DTYPE` order) and advance."""
        self.buf[self.cursor % self.capacity] = row
        self.cursor += 1

    def copy_span(self, first: int, end: int) -> np.ndarray | None:
        """Copy records ``first..end-1``; None if any was already overwritten."""
        n = end - first
        if n <= 0:
            return np.zeros(0, dtype=RECORD_DTYPE)
        if self.cursor - first > self.capacity:
            return None
        idx = np.arange(first, end) % self.capacity
        out = self.buf[idx]
        # The loop may have lapped us during the copy: check again after it.
        if self.cursor - first > self.capacity:
            return None
        return out


SummaryFn = Callable[[np.ndarray], dict]


class StrokeWriter:
    """Background writer of stroke traces and summaries.

    Parameters
    ----------
    ring : Ring
        The loop's ring.
    config : TelemetryConfig
        Data directory and retention.
    summarize : callable
        ``summarize(records) -> dict`` of per-stroke figures (the loop passes
        the metrics of :mod:`fbpress.runtime.telemetry.metrics`), logged with the stroke.
    on_summary : callable, optional
        Called in the writer thread with each summary once logged (the loop's feed to
        ``fbpress opcua``); an exception in it is logged, never costs the trace.
    """

    def __init__(
        self,
        ring: Ring,
        config: TelemetryConfig,
        summarize: SummaryFn | None = None,
        on_summary: Callable[[dict], None] | None = None,
    ) -> None:
        self.ring = ring
        self.cfg = config
        self.summarize = summarize
        self.on_summary = on_summary
        self.log = structlog.get_logger("fbpress.telemetry")
        # (stroke, first, end, None) or (fault number, first, end, fault facts)
        self._pending: collections.deque[tuple[int, int, int, dict | None]] = collections.deque()
        self._wake = threading.Event()
        self._stop = False
        self._thread: threading.Thread | None = None
        self.strokes_written = 0
        self.strokes_lost = 0
        self.records_written = 0
        self.records_lost = 0
        self.faults_written = 0
        self.faults_lost = 0
        self.summaries: collections.deque[dict] = collections.deque(maxlen=64)
        self.fault_events: collections.deque[dict] = collections.deque(maxlen=256)  # the newest fault traces'
        self._dir_ready = False
        self._offset = 0
        self._fault_offset = 0

    # -- called from the loop (cheap, never blocks) -----------------------
    def stroke_done(self, stroke: int, first: int, end: int) -> None:
        self._pending.append((stroke, first, end, None))
        self._wake.set()

    def fault_done(self, fault: int, first: int, end: int, facts: dict) -> None:
        """Hand records ``first..end-1`` over as the trace of fault number ``fault``.

        ``facts`` (fault code and name, cause, ``t_fault_s``, ``stroke_in_progress``) go into the
        ``fault_trace`` log event beside the file.
        """
        self._pending.append((fault, first, end, facts))
        self._wake.set()

    # -- lifecycle -----------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="fbpress-writer", daemon=True)
        self._thread.start()

    def close(self, timeout_s: float = 10.0) -> None:
        """Flush what is pending, then stop the thread."""
        self._stop = True
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
            if self._thread.is_alive():
                self.log.error("writer_did_not_finish", pending=len(self._pending))

    @property
    def pending(self) -> int:
        return len(self._pending)

    # -- writer thread ------------------------------------------------------
    def _run(self) -> None:
        # The loop may run SCHED_FIFO; a writer inheriting that priority would
        # compete with it for the CPU.  Drop this thread to normal scheduling.
        with contextlib.suppress(AttributeError, OSError):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        while True:
            self._wake.wait(0.5)
            self._wake.clear()
            while self._pending:
                number, first, end, facts = self._pending.popleft()
                if facts is None:
                    self._handle(number, first, end)
                else:
                    self._handle_fault(number, first, end, facts)
            if self._stop and not self._pending:
                return

    def _handle_fault(self, fault: int, first: int, end: int, facts: dict) -> None:
        event = {"fault": fault, **facts, "records": end - first}
        try:
            rec = self.ring.copy_span(first, end)
            if rec is None or not len(rec):  # empty: a tail longer than the ring holds (ring_cycles)
                raise OSError("ring overwritten before the writer copied it")
            if self.cfg.write_traces:
                event["trace"] = str(self._write_file("fault", fault, rec))
                self.faults_written += 1
        except Exception as exc:  # a fault trace never costs the writer thread
            self.faults_lost += 1
            event["reason"] = f"{type(exc).__name__}: {exc}"
            self.fault_events.append(event)
            self.log.error("fault_trace_lost", **event)
            return
        self.fault_events.append(event)
        self.log.info("fault_trace", **event)

    def _handle(self, stroke: int, first: int, end: int) -> None:
        try:
            self._handle_one(stroke, first, end)
        except Exception as exc:  # the writer thread must outlive any one stroke
            self.strokes_lost += 1
            self.records_lost += end - first
            reason = f"{type(exc).__name__}: {exc}"
            self.log.error("stroke_trace_lost", stroke=stroke, records=end - first, reason=reason)

    def _handle_one(self, stroke: int, first: int, end: int) -> None:
        rec = self.ring.copy_span(first, end)
        if rec is None:
            self.strokes_lost += 1
            self.records_lost += end - first
            self.log.error("stroke_trace_lost", stroke=stroke, records=end - first, reason="ring overwritten")
            return
        summary: dict = {"stroke": stroke, "records": len(rec)}
        if len(rec):
            summary["duration_s"] = round(float(rec["t_s"][-1] - rec["t_s"][0]), 4)
        if self.summarize is not None:
            try:
                summary.update(self.summarize(rec))
            except Exception as exc:  # a metrics bug must not cost the trace
                summary["summary_error"] = f"{type(exc).__name__}: {exc}"
        if self.cfg.write_traces:
            try:
                path = self._write(stroke, rec)
                summary["trace"] = str(path)
                self.records_written += len(rec)
                self.strokes_written += 1
            except OSError as exc:
                self.strokes_lost += 1
                self.records_lost += len(rec)
                summary["trace_error"] = f"{type(exc).__name__}: {exc}"
                self.log.error("stroke_trace_not_written", stroke=stroke, records=len(rec), error=str(exc))
        self.summaries.append(summary)
        self.log.info("stroke_summary", **summary)
        if self.on_summary is not None:
            try:
                self.on_summary(summary)
            except Exception as exc:
                self.log.error("stroke_summary_not_published", stroke=stroke, error=f"{type(exc).__name__}: {exc}")

    def _write(self, stroke: int, rec: np.ndarray) -> Path:
        return self._write_file("stroke", stroke, rec)

    def _write_file(self, kind: str, number: int, rec: np.ndarray) -> Path:
        d = self.cfg.data_dir
        if not self._dir_ready:
            d.mkdir(mode=0o750, parents=True, exist_ok=True)
            # Number on from the traces already there, so a restarted service
            # never overwrites the strokes (or faults) of the run before it.
            self._offset = max((_trace_number(p) for p in d.glob("stroke-*.csv")), default=0)
            self._fault_offset = max((_trace_number(p) for p in d.glob("fault-*.csv")), default=0)
            self._dir_ready = True
        offset = self._offset if kind == "stroke" else self._fault_offset
        path = d / f"{kind}-{offset + number:07d}.csv"
        tmp = path.with_suffix(".csv.tmp")
        names = rec.dtype.names
        # Write-then-rename: a reader (or a crash) never sees half a trace.
        with open(tmp, "w", encoding="ascii") as f:
            f.write(",".join(names) + "\n")
            table = np.column_stack([rec[n].astype("f8") for n in names])
            # Formatting is pure Python holding the GIL: write in slices and
            # yield between them, so the control loop is not held up.
            for i in range(0, len(table), 256):
                np.savetxt(f, table[i : i + 256], delimiter=",", fmt="%.9g")
                time.sleep(0.0005)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        self._prune(kind)
        return path

    def _prune(self, kind: str = "stroke") -> None:
        keep = self.cfg.keep_strokes if kind == "stroke" else self.cfg.keep_faults
        traces = sorted(self.cfg.data_dir.glob(f"{kind}-*.csv"))
        for old in traces[: max(0, len(traces) - keep)]:
            with contextlib.suppress(OSError):
                old.unlink()


def _trace_number(path: Path) -> int:
    try:
        return int(path.stem.split("-", 1)[1])
    except (IndexError, ValueError):
        return 0
