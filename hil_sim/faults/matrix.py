"""The fault matrix: every way the press PC's world can go wrong, staged on the soft-PLC, with the reaction measured.

Each case (:data:`CASES`) has a name and runs in lockstep (simulated clock,
deterministic) and in real time (soft-PLC process, S7 on loopback, wall
clock).  :func:`run_case` runs one and returns the JSON document ``fbpress
bench --fault NAME`` prints::

    {"fault": NAME, "mode": ..., "detected_after_ms": ..., "safe_after_ms": ...,
     "fault_code": ..., "resumed_without_reset": false, "records_lost": N, ...}

``detected_after_ms``
    From the fault's onset on the PLC to the end of the first loop cycle that
    reacted (fault code set, or a fault stage entered).
``safe_after_ms``
    From the onset to the safe output: a block with 0 rpm, 0 mA, no K_s bit and
    ``controller_active`` false that landed in the PLC — for link faults the
    PC's own output (nothing can be written); for a slug, the first block that
    no longer drives the slide up; for SIGKILL, the PLC's watchdog forcing its
    outputs safe.  ``null`` where no safe output is due (a full disk, an
    invalid reload: the press keeps running, by design).
``bound_ms`` / ``bound_rule`` / ``within_bound``
    The acceptance bound for the case's class (link faults: 3 periods + the
    I/O timeout; data faults: 2 periods; faults defined over a window: the
    window + 2 periods; ...).  Real time is judged in the loop's own cycles
    instead (``bound_cycles``, ``safe_after_cycles``: :func:`bound_cycles`).
``resumed_without_reset``
    Any motion command (or, in lockstep, a PLC output going live again)
    after the reaction and before an operator reset.
``records_lost``
    Rows of completed strokes whose trace was not written (counted by the
    runtime's writer; ``null`` if a killed process could not count them).
``passed``
    Every check of the case held (``checks`` lists them, ``errors`` says why not).

Run from the command line (all cases, or some, in one or both modes)::

    python -m fbpress.hil_sim.faults.matrix [NAME ...] [--mode lockstep|realtime|both] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from fbpress.hil_sim.faults.cases.common import CaseSkippedError, Ctx, Outcome
from fbpress.hil_sim.faults.cases.die import slug
from fbpress.hil_sim.faults.cases.link import plc_kill
from fbpress.hil_sim.faults.cases.reload import bad_reload
from fbpress.hil_sim.faults.cases.scenario import scenario_case
from fbpress.hil_sim.faults.cases.signals import service_signal
from fbpress.hil_sim.faults.cases.storage import disk_full
from fbpress.hil_sim.faults.cases.timing import overrun
from fbpress.hil_sim.faults.response import judge
from fbpress.runtime.config import PressConfig, load_config
from fbpress.runtime.faults import FaultCode

Mode = Literal["lockstep", "realtime"]
Kind = Literal["link", "data", "window", "timing", "service-stop", "service-kill", "records", "config"]

MODES: tuple[Mode, ...] = ("lockstep", "realtime")


@dataclass(frozen=True)
class FaultCase:
    """One row of the matrix.

    Attributes
    ----------
    name : str
        The case's name (``fbpress bench --fault NAME``).
    summary : str
        What goes wrong.
    kind : str
        The class that sets its bound (see :func:`bound`).
    expect : tuple of FaultCode
        Acceptable fault codes of the reaction.
    runner : callable
        ``runner(ctx) -> Outcome`` (:mod:`fbpress.hil_sim.faults.cases`).
    modes : tuple of str
        Modes the case applies to.
    recovers : bool
        Whether a reset + new ``cycle_start`` must bring motion back afterwards.
    staged : bool
        Whether ``stage`` / ``after_s`` move it to another stage (``fbpress bench --fault NAME --stage ST``).
    """

    name: str
    summary: str
    kind: Kind
    expect: tuple[FaultCode, ...]
    runner: Callable[[Ctx], Outcome]
    modes: tuple[Mode, ...] = MODES
    recovers: bool = True
    staged: bool = False


def _cases() -> dict[str, FaultCase]:
    F = FaultCode
    rows: list[FaultCase] = [
        FaultCase("plc-kill", "the PLC process is killed mid-BL; a cold-started one comes back 0.2 s later", "link",
                  (F.LINK_DOWN,), plc_kill),
        FaultCase("plc-freeze", "half-open PLC mid-BL: TCP up, nothing answered, for 0.3 s", "link",
                  (F.LINK_TIMEOUT,), scenario_case("freeze", stage="BL", after_s=0.2, safe_where="pc",
                                                      duration_s=0.3), staged=True),
        FaultCase("plc-restart", "the PLC's server goes away mid-BL and comes back 0.3 s later", "link",
                  (F.LINK_DOWN,), scenario_case("restart", stage="BL", after_s=0.2, safe_where="pc",
                                                   downtime_s=0.3), staged=True),
        FaultCase("heartbeat-freeze", "plc_heartbeat stops changing mid-BL for 0.2 s (PLC CPU stuck, CP answers)",
                  "link", (F.STALE_DATA,),
                  scenario_case("heartbeat-freeze", stage="BL", after_s=0.2, duration_s=0.2), staged=True),
    ]
    for st in ("FA", "DT", "BL", "FR"):
        rows.append(FaultCase(f"link-drop-{st}", f"the PLC drops the connection 50 ms into {st}", "link",
                              (F.LINK_DOWN,), scenario_case("link-drop", stage=st, after_s=0.05, safe_where="pc"),
                              staged=True))
    rows += [
        FaultCase("sensor-nan", "slide position NaN for 0.2 s, 0.1 s into BL", "data", (F.POSITION_NAN,),
                  scenario_case("nan", stage="BL", after_s=0.1, duration_s=0.2), staged=True),
        FaultCase("sensor-spike", "a +5 mm step on the slide position for 3 ms, 0.1 s into BL", "data",
                  (F.SPEED_IMPLAUSIBLE,),
                  scenario_case("spike", stage="BL", after_s=0.1, magnitude_mm=5.0, duration_s=0.003), staged=True),
        FaultCase("sensor-stuck", "slide position frozen for 0.3 s, 0.1 s into BL", "window", (F.SENSOR_STUCK,),
                  scenario_case("stuck", stage="BL", after_s=0.1, duration_s=0.3), staged=True),
        FaultCase("sensor-range", "slide position reads +500 mm (beyond the BTL7's range) for 0.2 s, 0.1 s into BL",
                  "data", (F.POSITION_RANGE,),
                  scenario_case("spike", stage="BL", after_s=0.1, magnitude_mm=500.0, duration_s=0.2), staged=True),
        FaultCase("slug", "a 3 mm slug on the die: DT must see it, return to BDC and halt", "data", (F.SLUG,),
                  slug),
    ]
    for st in ("FA", "DT", "BL", "FR"):
        rows.append(FaultCase(f"estop-{st}", f"E-stop chain opens 50 ms into {st} (closed again 0.2 s later)", "data",
                              (F.ESTOP,), scenario_case("estop", stage=st, after_s=0.05, duration_s=0.2),
                              staged=True))
    rows += [
        FaultCase("overrun", "the loop's CPU is taken mid-BL for longer than overrun_cycles allows (a bounded load "
                  "process; 30 ms at the defaults)", "timing",
                  (F.DEADLINE_OVERRUN, F.PLC_WATCHDOG), overrun),
        FaultCase("disk-full", "the trace directory refuses writes (full disk, or read-only) for one stroke",
                  "records", (F.NONE,), disk_full, recovers=False),
        FaultCase("bad-reload", "invalid config files on reload mid-stroke (syntax, schema, cross-section, ...)",
                  "config", (F.NONE,), bad_reload, recovers=False),
        FaultCase("sigterm", "SIGTERM to the service mid-BL; systemd restarts it", "service-stop", (F.SHUTDOWN,),
                  service_signal(signal.SIGTERM)),
        FaultCase("sigkill", "SIGKILL to the service mid-BL: the PLC's watchdog must trip; the service restarts",
                  "service-kill", (F.PLC_WATCHDOG,), service_signal(signal.SIGKILL), staged=True),
    ]
    return {c.name: c for c in rows}


CASES: dict[str, FaultCase] = _cases()
"""Every case, by name, in the order of the table above."""

STOP_FAULTS: dict[str, str] = {
    "estop": "estop-BL",
    "spike": "sensor-spike",
    "plc-freeze": "plc-freeze",
    "heartbeat-freeze": "heartbeat-freeze",
    "sigkill": "sigkill",
    "link-drop": "link-drop-BL",
}
"""The faults the stop concept is judged on in every motion stage (short name → the case that stages it)."""

STOP_AFTER_S: dict[str, float] = {"FA": 0.25, "DT": 0.2, "BL": 0.45, "FR": 0.25}
"""When in each stage the stop matrix fires them: FA and FR at full speed, DT near contact, BL under load."""


def resolve_case(name: str, stage: str | None = None) -> str:
    """The case that runs fault ``name`` (a case name, or a short name of :data:`STOP_FAULTS`) in ``stage``.

    Raises
    ------
    KeyError
        Unknown name, or a case that cannot be moved to another stage.
    """
    if stage is not None and f"{name}-{stage}" in CASES:
        return f"{name}-{stage}"
    case = STOP_FAULTS.get(name, name)
    if case not in CASES:
        known = sorted({*CASES, *STOP_FAULTS})
        raise KeyError(f"unknown fault case {name!r}; known: {', '.join(known)}")
    if stage is not None and not CASES[case].staged:
        raise KeyError(f"fault case {case!r} cannot be moved to another stage (--stage)")
    return case


def run_stop_matrix(
    faults: Sequence[str] = tuple(STOP_FAULTS), stages: Sequence[str] = tuple(STOP_AFTER_S), **kw: Any
) -> list[dict[str, Any]]:
    """Every fault of ``faults`` in every stage of ``stages`` (lockstep), each a :func:`run_case` document."""
    return [
        run_case(resolve_case(f, st), stage=st, after_s=STOP_AFTER_S[st], **kw) for f in faults for st in stages
    ]


def bound(case: FaultCase, cfg: PressConfig, extra: dict[str, Any] | None = None) -> tuple[float | None, str]:
    """The acceptance bound on ``safe_after_ms`` for ``case`` under ``cfg``: ``(ms or None, rule)``."""
    # the period the loop ran at: rate_hz = "auto" picks it from the link measured at start
    P = (extra or {}).get("period_s") or cfg.loop.period_s
    io = cfg.plc.io_timeout_s
    if case.kind == "link":
        if FaultCode.STALE_DATA in case.expect:
            # the CP answers all along: a stale heartbeat is defined over supervision.stale_cycles reads
            n = cfg.supervision.stale_cycles + 1
            rule = "supervision.stale_cycles + 1 loop periods, at least 3 + plc.io_timeout_s"
            return 1e3 * max(3 * P + io, n * P), rule
        return 1e3 * (3 * P + io), "3 loop periods + plc.io_timeout_s"
    if case.kind == "data":
        return 1e3 * 2 * P, "2 loop periods"
    if case.kind == "window":
        w = cfg.supervision.stuck_samples * cfg.plc.heartbeat_period_s
        return 1e3 * (w + 2 * P), (
            "supervision.stuck_samples PLC samples + 2 loop periods (the fault is defined over that window)"
        )
    if case.kind == "timing":
        e = extra or {}
        starved = e.get("starved_s", e.get("stall_s", 0.03))
        # after the starvation the cycle it cut short ends, then the next detects and writes: two cycles,
        # each at least a period and at most the link's slow read + write (p99s measured at start)
        cycle = max(P, e.get("slow_cycle_s") or 0.0)
        return (
            1e3 * (starved + 2 * cycle),
            "the starvation as the loop saw it + 2 cycles (a period, or the link's p99 read + write if longer)",
        )
    if case.kind == "service-stop":
        return 1e3 * 3 * P, "3 loop periods from the signal"
    if case.kind == "service-kill":
        return None, "the PLC's own pc_heartbeat watchdog (the PC cannot act once killed); see plc_watchdog_*"
    return None, "no safe output is due: the press keeps running"


def bound_cycles(case: FaultCase, cfg: PressConfig, extra: dict[str, Any] | None = None) -> int | None:
    """The bound of :func:`bound` in the loop's own cycles (the one running at the onset counted).

    What the runtime promises is a number of its cycles; how long those take is the host's share.
    Real-time runs are judged by it (``within_bound``): on a shared or virtualised machine a cycle can
    take tens of ms for reasons that are not the runtime's (the document keeps the milliseconds).
    The link cases count the cycle whose read times out as one; the starved cycle of ``overrun`` is one.
    A service in its own process is counted by its heartbeat from the block an S7 monitor saw last
    before the signal (``monitor_lag_s`` earlier): the cycles it may have run in between are added.
    """
    e = extra or {}
    if case.kind == "link":
        # a stale heartbeat is defined over supervision.stale_cycles reads (the CP answers all along)
        return cfg.supervision.stale_cycles + 1 if FaultCode.STALE_DATA in case.expect else 3
    if case.kind == "data":
        return 2
    if case.kind == "window":
        P = e.get("period_s") or cfg.loop.period_s
        w = cfg.supervision.stuck_samples * cfg.plc.heartbeat_period_s
        return math.ceil(w / P - 1e-9) + 2
    if case.kind == "timing":
        return 3
    if case.kind == "service-stop":
        P = e.get("period_s") or cfg.loop.period_s
        return 3 + math.ceil(e.get("monitor_lag_s", 0.0) / P - 1e-9)
    return None


def _ms(t: float | None, t0: float | None) -> float | None:
    if t is None or t0 is None:
        return None
    return round((t - t0) * 1e3, 3)


def _jsonable(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_jsonable(x) for x in v]
    return v


def run_case(
    name: str,
    *,
    mode: Mode = "lockstep",
    seed: int = 0,
    config: PressConfig | str | Path | None = None,
    work_dir: str | Path | None = None,
    strokes_before: int = 1,
    hold_s: float | None = None,
    variant: str | None = None,
    max_attempts: int = 3,
    s7_timing: str | None = None,
    **params: Any,
) -> dict[str, Any]:
    """Run one fault case and return its JSON document.

    Parameters
    ----------
    name : str
        A key of :data:`CASES`.
    mode : {"lockstep", "realtime"}
        Simulated clock in this process, or the soft-PLC process over S7 on the wall clock.
    seed : int
        Plant sensor-noise seed.
    config : PressConfig or path, optional
        Runtime config (default: built-in); its ``telemetry.data_dir`` is replaced by one in ``work_dir``.
    work_dir : path, optional
        Where traces and logs go (default: a temporary directory, removed afterwards).
    strokes_before : int
        Healthy strokes completed before the fault (their records must survive it).
    hold_s : float, optional
        How long the press is watched for a resume after the reaction (default 1.0 s lockstep, 0.6 s real time).
    variant : str, optional
        ``disk-full``: ``"enospc"`` (default) or ``"read-only"``.
    max_attempts : int
        Real time only: runs whose healthy part before the fault faulted by itself (the
        soft-PLC's process stalled on a busy machine) are repeated up to this many times in all.
    s7_timing : str, optional
        The soft-PLC's S7 answer timing (a preset of ``config/s7-timing.toml`` or a timing file);
        None = ideal.  With another timing and the built-in config the loop runs at
        ``rate_hz = "auto"`` (the rate the measured link carries) and the bounds follow its period.
    **params
        Case-specific knobs (``stall_s`` for ``overrun``, ``stroke_after_restart`` for the signals, scenario keys).

    Returns
    -------
    dict
        The keys of the module docstring, plus ``checks``, ``errors``, ``notes``, ``settings`` and case extras.

    Raises
    ------
    KeyError
        Unknown case name.
    ValueError
        A mode the case does not apply to, or bad arguments.
    """
    if name not in CASES:
        raise KeyError(f"unknown fault case {name!r}; known: {', '.join(CASES)}")
    case = CASES[name]
    if mode not in case.modes:
        raise ValueError(f"fault case {name!r} does not apply to mode {mode!r} (modes: {', '.join(case.modes)})")
    if strokes_before < 0:
        raise ValueError(f"strokes_before must be >= 0, got {strokes_before}")
    if isinstance(config, str | Path):
        config = load_config(config)
    hold_s = (1.0 if mode == "lockstep" else 0.6) if hold_s is None else hold_s
    own_dir = work_dir is None
    tmp = tempfile.TemporaryDirectory(prefix=f"fbpress-fault-{name}-") if own_dir else None
    base = Path(tmp.name if tmp else work_dir)  # type: ignore[arg-type]
    base.mkdir(parents=True, exist_ok=True)
    old_umask = os.umask(0o027)
    t0 = time.perf_counter()
    try:
        from fbpress.hil_sim.faults.rig import rig_config

        # In real time the healthy strokes before the fault can themselves fault when the shared
        # machine stalls the soft-PLC's process (it is Python, not an S7-1200): such a run says
        # nothing about the fault under test, so it is repeated, and reported.
        attempts: list[list[str]] = []
        for attempt in range(1, (max_attempts if mode == "realtime" else 1) + 1):
            work = base / f"attempt-{attempt}"
            work.mkdir()
            cfg = rig_config(config if isinstance(config, PressConfig) else None, work / "data")
            if mode == "realtime" and not isinstance(config, PressConfig):
                cfg = realtime_defaults(cfg)
            if s7_timing not in (None, "ideal") and not isinstance(config, PressConfig):
                d = cfg.model_dump()
                d["loop"]["rate_hz"] = "auto"
                cfg = PressConfig.model_validate(d)
            ctx = Ctx(name, mode, cfg, seed, work, strokes_before, hold_s, variant, dict(params), s7_timing)
            try:
                out = case.runner(ctx)
                skipped = None
            except CaseSkippedError as exc:
                out, skipped = Outcome(), str(exc)
            if not out.prelude_failed:
                break
            attempts.append(list(out.errors))
        doc = _document(case, ctx, out, skipped)
        doc["attempts"] = len(attempts) + (0 if out.prelude_failed else 1)
        doc["failed_preludes"] = attempts
    finally:
        os.umask(old_umask)
        if tmp is not None:
            tmp.cleanup()
    doc["wall_s"] = round(time.perf_counter() - t0, 2)
    return _jsonable(doc)


_ANY_SPEED_M_S = 0.6  # supervision.max_speed_m_s: the sensor's plausibility limit
REALTIME_SUPERVISION = {
    "overrun_cycles": 25,
    "stale_cycles": 10,
    # motion supervision widened to the sensor's plausibility limit (see below)
    "overspeed_m_s": dict.fromkeys(("FA", "DT", "BL", "FR", "SLUG_RETURN"), _ANY_SPEED_M_S),
    "following_band_m_s": dict.fromkeys(("FA", "DT", "BL", "FR", "SLUG_RETURN"), _ANY_SPEED_M_S),
    "wrong_direction_dead_band_m_s": 0.5,
}
"""``supervision`` settings for real-time runs with the default config (50 ms / 20 ms at 500 Hz).

The soft-PLC is a Python process on a general-purpose machine shared with other work: its scan
lags the wall clock by 5 ms at p99 and stalls for tens of ms now and then (an S7-1200 does not),
and a 3-period hiccup of the loop is routine; either would fault the press before the fault under
test. The ``overrun`` case starves the loop for longer than this; ``heartbeat-freeze`` is still
caught inside the link bound. Motion supervision is widened to the sensor's plausibility limit:
the soft-PLC's catch-up bursts reach a 500 Hz loop as irregular samples (0 to 9 scans a cycle), which
the pump's pressure terms amplify (± 1000 rpm from cycle to cycle) into FA → DT hand-overs at up to
120 mm/s (the plant's true speed) that ``OVERSPEED`` rightly stops. The real-time cases are about
links, signals and CPU starvation, none about motion; motion supervision is tested in lockstep
(tests/runtime/test_motion_lockstep.py)."""


REALTIME_PLC = {"io_timeout_s": 0.03}
"""``plc`` settings for real-time runs with the default config: the soft-PLC stalls for tens of ms
now and then (above), and its answers then come later than the default 20 ms time-out. The link
cases' bound, 3 periods + ``io_timeout_s``, follows; a timed-out read still makes its cycle late by
fewer periods than ``REALTIME_SUPERVISION``'s ``overrun_cycles`` (15 of 25 at 500 Hz), so a frozen
PLC is named ``LINK_TIMEOUT``, not ``DEADLINE_OVERRUN``."""


def _fifo(ctx: Ctx) -> int | None:
    if ctx.mode != "realtime":
        return None
    from fbpress.hil_sim.faults.rig import FIFO_PRIORITY, may_use_fifo

    return FIFO_PRIORITY if may_use_fifo() else None


def realtime_defaults(cfg: PressConfig) -> PressConfig:
    """``cfg`` with the real-time rig's settings (:data:`REALTIME_SUPERVISION`, :data:`REALTIME_PLC`,
    ``loop.rate_hz = "auto"``): what a run against the soft-PLC over loopback S7 needs on a shared machine."""
    d = cfg.model_dump()
    for key, value in REALTIME_SUPERVISION.items():
        d["supervision"][key] = dict(value) if isinstance(value, dict) else value
    d["plc"].update(REALTIME_PLC)
    # at the rate the measured loopback link carries (at most 500 Hz): the Python soft-PLC on a shared machine
    # may answer slower than 500 Hz needs, and the runtime refuses a rate its link cannot carry
    d["loop"]["rate_hz"] = "auto"
    return PressConfig.model_validate(d)


def _document(case: FaultCase, ctx: Ctx, out: Outcome, skipped: str | None) -> dict[str, Any]:
    b_ms, rule = bound(case, ctx.cfg, out.extra)
    b_cycles = bound_cycles(case, ctx.cfg, out.extra) if b_ms is not None else None
    safe_ms = _ms(out.safe, out.onset)
    if ctx.mode == "realtime" and b_cycles is not None:
        within = out.safe_cycles is not None and out.safe_cycles <= b_cycles
    else:
        within = safe_ms is not None and b_ms is not None and safe_ms <= b_ms + 1e-6
    code = out.fault_code
    try:
        code_name = None if code is None else FaultCode(code).name
    except ValueError:
        code_name = f"unknown {code}"
    checks: dict[str, bool] = {}
    if skipped is None:
        checks["fault_code_expected"] = code is not None and code in {int(c) for c in case.expect}
        if case.kind not in ("records", "config"):
            checks["detected"] = out.detected is not None
            checks["safe_output"] = safe_ms is not None
        if b_ms is not None:
            checks["within_bound"] = within
        checks["no_resume_without_reset"] = not out.resumed
        if case.recovers:
            checks["recovers_after_reset"] = bool(out.recovers)
        checks["final_block_safe"] = out.final_safe is not False
        checks["records_intact_or_loss_counted"] = bool(out.loss_counted) and (
            out.traces is None or not out.traces.problems
        )
        checks["no_harness_errors"] = not out.errors
        x = out.extra
        rate = x.get("stop_decompression_bar_per_ms")
        checks.update(judge(x.get("plant_response"), x.get("fault_stage"), decompression_bar_per_ms=rate))
    tr = out.traces
    doc: dict[str, Any] = {
        "fault": case.name,
        "mode": ctx.mode,
        "summary": case.summary,
        "detected_after_ms": _ms(out.detected, out.onset),
        "safe_after_ms": safe_ms,
        "plc_safe_after_ms": _ms(out.plc_safe, out.onset),
        "fault_code": code,
        "fault_name": code_name,
        "expected_codes": [int(c) for c in case.expect],
        "resumed_without_reset": bool(out.resumed),
        "recovers_after_reset": out.recovers,
        "records_lost": out.records_lost,
        "strokes_lost": out.strokes_lost,
        "strokes_completed": out.strokes_completed,
        "traces_intact": None if tr is None else len(tr.intact),
        "traces_missing": None if tr is None else tr.missing,
        "trace_problems": None if tr is None else tr.problems,
        "final_block_safe": out.final_safe,
        "bound_ms": None if b_ms is None else round(b_ms, 3),
        "bound_rule": rule,
        "bound_cycles": b_cycles,
        "safe_after_cycles": out.safe_cycles,
        "within_bound": None if b_ms is None or safe_ms is None else within,
        "late_cycles": out.late_cycles,
        "cycles": out.cycles,
        "checks": checks,
        "passed": skipped is None and all(checks.values()),
        "skipped": skipped,
        "errors": out.errors,
        "notes": out.notes,
        "settings": {
            "seed": ctx.seed,
            "rate_hz": ctx.cfg.loop.rate_hz,
            # the period the loop ran at; a service in its own process is not measured: its config's
            "period_ms": round((out.extra.get("period_s") or ctx.cfg.loop.period_s) * 1e3, 3),
            "s7_timing": ctx.s7_timing or "ideal",
            "io_timeout_ms": ctx.cfg.plc.io_timeout_s * 1e3,
            "loop_sched_fifo": _fifo(ctx),
            "overrun_cycles": ctx.cfg.supervision.overrun_cycles,
            "stale_cycles": ctx.cfg.supervision.stale_cycles,
            "strokes_before": ctx.strokes_before,
            "hold_s": ctx.hold_s,
            "variant": ctx.variant,
            **ctx.params,
        },
        **{
            k: v for k, v in out.extra.items()
            if k not in ("stall_s", "starved_s", "period_s", "slow_cycle_s", "monitor_lag_s")
        },
    }
    if "stall_s" in out.extra:
        doc["settings"]["stall_s"] = out.extra["stall_s"]
    return doc


# --------------------------------------------------------------------------
# command line
# --------------------------------------------------------------------------
_COLUMNS = ("fault", "mode", "detected_after_ms", "safe_after_ms", "bound_ms", "fault_name", "resumed_without_reset",
            "records_lost", "passed")


def format_table(docs: Sequence[dict[str, Any]]) -> str:
    """A plain-text table of results (one line per case and mode)."""
    rows = [[("-" if d.get(c) is None else str(d.get(c))) for c in _COLUMNS] for d in docs]
    widths = [max(len(c), *(len(r[i]) for r in rows)) if rows else len(c) for i, c in enumerate(_COLUMNS)]
    line = "  ".join(c.ljust(w) for c, w in zip(_COLUMNS, widths, strict=True))
    out = [line, "  ".join("-" * w for w in widths)]
    out += ["  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)) for r in rows]
    return "\n".join(out)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m fbpress.hil_sim.faults.matrix``: run cases, print JSON lines (``--json``) or a table."""
    ap = argparse.ArgumentParser(prog="python -m fbpress.hil_sim.faults.matrix", description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", metavar="NAME", help=f"cases (default all): {' '.join(CASES)}")
    ap.add_argument("--mode", choices=("lockstep", "realtime", "both"), default="lockstep")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--config", default=None, help="runtime TOML (default: built-in)")
    ap.add_argument("--strokes-before", type=int, default=1)
    ap.add_argument("--variant", default=None, help="disk-full: enospc (default) or read-only")
    ap.add_argument("--json", action="store_true", help="one JSON document per line on stdout")
    ap.add_argument("--s7-timing", default=None, metavar="PRESET|FILE",
                    help="the soft-PLC's S7 answer timing (default ideal); the loop then runs at rate_hz 'auto'")
    ap.add_argument("--log-level", default="error")
    args = ap.parse_args(argv)
    from fbpress.runtime.telemetry import logs

    logs.configure("console", args.log_level, stream=sys.stderr)
    unknown = [n for n in args.names if n not in CASES]
    if unknown:
        print(f"unknown fault case(s): {', '.join(unknown)}; known: {', '.join(CASES)}", file=sys.stderr)
        return 2
    modes = MODES if args.mode == "both" else (args.mode,)
    docs = []
    for name in args.names or list(CASES):
        for mode in modes:
            if mode not in CASES[name].modes:
                continue
            doc = run_case(name, mode=mode, seed=args.seed, config=args.config, strokes_before=args.strokes_before,
                           variant=args.variant, s7_timing=args.s7_timing)
            docs.append(doc)
            if args.json:
                print(json.dumps(doc, allow_nan=False), flush=True)
            else:
                print(format_table([doc]).splitlines()[-1], file=sys.stderr, flush=True)
    if not args.json:
        print(format_table(docs))
    return 0 if all(d["passed"] for d in docs) else 1


if __name__ == "__main__":
    sys.exit(main())
