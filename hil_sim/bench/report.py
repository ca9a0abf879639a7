"""The bench's outputs: the JSON document, the Table-9-shaped Markdown, per-stroke CSV traces, the summary.

The PLC link's figures (answer times, exchange rate, position samples per cycle) are reported
beside the loop's, so that a run under a modelled S7-1200 says what the link gave the loop.

Everything here is a pure function of the runs (:class:`fbpress.hil_sim.bench.runner.ControllerRun`)
except the two writers (:func:`write_trace_csv`, :func:`write_text`).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from fbpress.hil_sim.bench.metrics import ALL_KEYS, aggregate, stage_dict, stroke_figures
from fbpress.hil_sim.bench.runner import (
    BEYOND_CONTROLLERS,
    CONTROLLERS,
    DESCRIPTIONS,
    LEARNING_CONTROLLERS,
    ControllerRun,
    loop_figures,
)
from fbpress.runtime.plc.layout import RING_SLOTS
from fbpress.runtime.stroke.profile import SpeedProfile
from fbpress.runtime.stroke.stages import Stage

TRACE_COLUMNS: tuple[str, ...] = (
    "t_s",
    "stage",
    "position_m",
    "speed_true_m_s",
    "speed_est_m_s",
    "target_m_s",
    "pump_rpm",
    "valve_mA",
    "main_pressure_Pa",
    "fast_pressure_Pa",
)
"""Columns of ``<controller>-stroke<N>.csv``."""

PAPER_TABLE9: tuple[dict[str, Any], ...] = (
    {
        "row": "FA (PID)",
        "controller": "pid",
        "stage": "FA",
        "settling_s": 0.13,
        "overshoot_pct": 4.83,
        "steady": "−0.5 ~ +0.1",
    },
    {"row": "DT (PID)", "controller": "pid", "stage": "DT", "settling_s": 0.05, "overshoot_pct": 0.0, "steady": "±0.3"},
    {
        "row": "BL no-load condition (PID)",
        "controller": "pid",
        "stage": "BL_noload",
        "settling_s": 0.02,
        "overshoot_pct": 0.0,
        "steady": "< 0.1",
    },
    {
        "row": "BL blanking condition (PID)",
        "controller": "pid",
        "stage": "BL_load",
        "settling_s": 0.4,
        "overshoot_pct": 47.83,
        "steady": "−18.99",
    },
    {
        "row": "BL blanking (fuzzy adaptive PID)",
        "controller": "fuzzy",
        "stage": "BL_load",
        "settling_s": 0.23,
        "overshoot_pct": 25.07,
        "steady": "< 0.1",
    },
    {"row": "FR (PID)", "controller": "pid", "stage": "FR", "settling_s": 0.15, "overshoot_pct": 61.95, "steady": "±2"},
)
"""Table 9 of Shu et al. (2023), as published (settling s, overshoot %, steady-state error %)."""

EXTRA_ROWS: tuple[tuple[str, str, str], ...] = (
    ("FA (open loop)", "open-loop", "FA"),
    ("DT (open loop)", "open-loop", "DT"),
    ("BL no-load condition (open loop)", "open-loop", "BL_noload"),
    ("BL blanking condition (open loop)", "open-loop", "BL_load"),
    ("FR (open loop)", "open-loop", "FR"),
    ("BL no-load condition (fuzzy adaptive PID)", "fuzzy", "BL_noload"),
    ("BL after breakthrough (open loop)", "open-loop", "BL_break"),
    ("BL after breakthrough (PID)", "pid", "BL_break"),
    ("BL after breakthrough (fuzzy adaptive PID)", "fuzzy", "BL_break"),
)
"""Rows the paper gives no figures for (Fig. 17 shows open loop only as curves)."""

RATIO_STAGES: tuple[str, ...] = ("FA", "DT", "BL", "BL_blank", "BL_noload", "BL_load", "BL_break", "FR")
ACCEPTANCE_STAGES: tuple[str, ...] = ("FA", "DT", "BL")
ACCEPTANCE_RATIO = 3.0

CONVERGED_STROKES = 3
"""A learning row's stage figures are the median over its last this many completed strokes (after learning)."""

LEARNING_KEYS: tuple[str, ...] = ("FA", "DT", "BL_load", "FR")
"""Stages whose per-stroke rms shows the learning converge (beside the whole stroke's)."""


def _clean(x: Any) -> Any:
    if isinstance(x, float):
        return None if math.isnan(x) or math.isinf(x) else x
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if isinstance(x, np.floating):
        return _clean(float(x))
    if isinstance(x, np.integer):
        return int(x)
    return x


def stroke_arrays(run: ControllerRun, first: int, end: int) -> dict[str, np.ndarray]:
    """One stroke's trace as named columns (:data:`TRACE_COLUMNS`; ``t_s`` from the stroke's FA entry)."""
    rec = run.records[first:end]
    t = rec["t_s"] - rec["t_s"][0] if len(rec) else rec["t_s"]
    return {
        "t_s": t,
        "stage": rec["stage"].astype(int),
        "position_m": rec["position_m"],
        "speed_true_m_s": run.true_speed_m_s[first:end],
        "speed_est_m_s": rec["speed_est_m_s"],
        "target_m_s": rec["target_m_s"],
        "pump_rpm": rec["pump_rpm"].astype(float),
        "valve_mA": rec["valve_mA"].astype(float),
        "main_pressure_Pa": rec["main_pressure_Pa"].astype(float),
        "fast_pressure_Pa": rec["fast_pressure_Pa"].astype(float),
        "true_position_m": run.true_position_m[first:end],
    }


def write_trace_csv(path: Path, cols: dict[str, np.ndarray]) -> Path:
    """Write one stroke's trace (:data:`TRACE_COLUMNS`; ``stage`` by name) to ``path``, atomically."""
    names = {int(s): s.name for s in Stage}
    stage = [names.get(int(s), str(int(s))) for s in cols["stage"]]
    num = [c for c in TRACE_COLUMNS if c != "stage"]
    block = np.column_stack([np.asarray(cols[c], dtype=float) for c in num])
    lines = [",".join(TRACE_COLUMNS)]
    for st, row in zip(stage, block, strict=True):
        vals = [f"{v:.9g}" for v in row]
        lines.append(",".join([vals[0], st, *vals[1:]]))
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("\n".join(lines) + "\n", encoding="ascii")
    os.replace(tmp, path)
    return path


def write_text(path: Path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically (write, then rename)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
    return path


def link_figures(runs: list[ControllerRun]) -> dict[str, Any]:
    """The PLC link as the loop saw it, over ``runs`` (all cycles pooled).

    ``read_ms_*`` / ``write_ms_*``: the time each read / write took on the loop's clock, a failed
    one included (``errors`` counts those; the loop's measurement of the link at start is in them).
    ``rate_hz``: cycles per second of run time (each a read and a write while the link is up).
    ``samples_per_cycle``: new position samples
    per cycle, counted from the loop's record of ``plc_heartbeat``: the heartbeat steps since the cycle
    before, each cycle's capped at the PLC's ring (:data:`fbpress.runtime.plc.layout.RING_SLOTS`
    samples; a heartbeat that went back counts none): one read brings every sample since the last.

    Parameters
    ----------
    runs : list of ControllerRun

    Returns
    -------
    dict
        ``preset``, ``rate_hz``, ``read_ms_p50``, ``read_ms_p99``, ``write_ms_p50``, ``write_ms_p99``,
        ``samples_per_cycle``, ``reads``, ``writes``, ``errors`` (None where there is nothing to measure).
    """
    read = np.concatenate([r.read_s for r in runs]) if runs else np.zeros(0)
    write = np.concatenate([r.write_s for r in runs]) if runs else np.zeros(0)
    span = sum(float(r.records["t_s"][-1] - r.records["t_s"][0]) for r in runs if len(r.records) > 1)
    steps = fresh = 0
    for r in runs:
        hb = np.asarray(r.heartbeat, dtype=np.int64) & 0xFFFFFFFF
        if hb.size > 1:
            steps += hb.size - 1
            d = (hb[1:] - hb[:-1]) & 0xFFFFFFFF
            d[d >= 0x80000000] = 0  # went back (a PLC restart): no sample of this run
            fresh += int(np.minimum(d, RING_SLOTS).sum())

    def ms(x: np.ndarray, q: float) -> float | None:
        return float(np.percentile(x, q)) * 1e3 if x.size else None

    return {
        "preset": runs[0].s7_timing if runs else None,
        "rate_hz": sum(len(r.records) - 1 for r in runs if len(r.records) > 1) / span if span > 0 else None,
        "read_ms_p50": ms(read, 50),
        "read_ms_p99": ms(read, 99),
        "write_ms_p50": ms(write, 50),
        "write_ms_p99": ms(write, 99),
        "samples_per_cycle": fresh / steps if steps else None,
        "reads": int(read.size),
        "writes": int(write.size),
        "errors": sum(r.link_errors for r in runs),
    }


def controller_entry(run: ControllerRun, traces: list[str | None]) -> dict[str, Any]:
    """The JSON entry of one controller's run (figures on the true speed in ``stages``, the estimate in
    ``stages_est``; per-stroke details in ``per_stroke``)."""
    profile = SpeedProfile(run.config.profile)
    per_true: dict[str, list] = {k: [] for k in ALL_KEYS}
    per_est: dict[str, list] = {k: [] for k in ALL_KEYS}
    strokes = []
    completed_true: list[dict[str, Any]] = []
    for a, trace in zip(run.attempts, traces, strict=True):
        rec = run.records[a.first : a.end]
        fig = stroke_figures(
            rec,
            run.true_position_m[a.first : a.end],
            run.true_speed_m_s[a.first : a.end],
            profile,
            run.contact_position_m,
        )
        for k in ALL_KEYS:
            per_true[k].append(fig["true"][k])
            per_est[k].append(fig["est"][k])
        if a.outcome == "completed":
            completed_true.append(fig["true"])
        strokes.append(
            {
                "stroke": a.number,
                "outcome": a.outcome,
                "cause": a.cause,
                "duration_s": float(rec["t_s"][-1] - rec["t_s"][0]) if len(rec) else 0.0,
                "contact_t_s": None if fig["contact_t_s"] is None else fig["contact_t_s"] - float(rec["t_s"][0]),
                "trace": trace,
                "stages": {k: stage_dict(fig["true"][k]) for k in ALL_KEYS},
                "stages_est": {k: stage_dict(fig["est"][k]) for k in ALL_KEYS},
                "stroke_rms_mm_s": _stroke_rms(run, a.first, a.end, fig["breakthrough_t_s"]),
                "not_measured": fig["not_measured"],
            }
        )
    learning = run.controller in LEARNING_CONTROLLERS
    # A learning row is judged once it has learnt: over its last CONVERGED_STROKES completed strokes.
    tail = completed_true[-CONVERGED_STROKES:] if learning else None
    return {
        "available": True,
        "description": DESCRIPTIONS[run.controller],
        "stages": (
            {k: aggregate([f[k] for f in tail]) for k in ALL_KEYS}
            if tail is not None
            else {k: aggregate(per_true[k]) for k in ALL_KEYS}
        ),
        "stages_over": f"last {len(tail)} completed strokes" if tail is not None else "all strokes",
        "stages_all_strokes": {k: aggregate(per_true[k]) for k in ALL_KEYS},
        "stages_est": {k: aggregate(per_est[k]) for k in ALL_KEYS},
        "strokes": run.completed,
        "attempted": len(run.attempts),
        "faults": len(run.stats.faults),
        "fault_log": [{"t_s": t, "code": c, "cause": why} for t, c, why in run.stats.faults],
        "aborted": run.aborted,
        "per_stroke": strokes,
        "loop": loop_figures([run]),
        "link": link_figures([run]),
        "truth_missing_cycles": run.truth_missing,
        "wall_s": run.wall_s,
        **run.extra,
    }


def _stroke_rms(run: ControllerRun, first: int, end: int, breakthrough_t_s: float | None) -> float | None:
    """Rms tracking error of a whole stroke on the true speed [mm/s]: every motion-stage cycle, FA entry to
    landing, except breakthrough → BL end (the frame's release, which no actuator can act on)."""
    rec = run.records[first:end]
    v = run.true_speed_m_s[first:end]
    moving = np.isin(rec["stage"], [int(Stage.FA), int(Stage.DT), int(Stage.BL), int(Stage.FR)])
    if breakthrough_t_s is not None:
        moving &= ~((rec["stage"] == int(Stage.BL)) & (rec["t_s"] >= breakthrough_t_s))
    e = v[moving] - rec["target_m_s"][moving]
    if e.size == 0 or not np.isfinite(e).all():
        return None
    return float(np.sqrt(np.mean(e**2))) * 1e3


def beyond_paper(controllers: dict[str, Any]) -> dict[str, Any]:
    """The rows beyond the paper, each against ``fuzzy``: BL and FR ratios, the learning's convergence, targets."""
    fz = controllers.get("fuzzy")
    rows: dict[str, Any] = {}
    for name in BEYOND_CONTROLLERS:
        c = controllers.get(name)
        if not c or not c.get("available"):
            continue
        st, ref = c["stages"], (fz["stages"] if fz and fz.get("available") else None)

        def ratio(key: str, metric: str, st=st, ref=ref) -> float | None:
            a = st[key][metric]
            b = ref[key][metric] if ref else None
            return a / b if a is not None and b else None

        per = [s for s in c["per_stroke"] if s["outcome"] == "completed"]
        conv = {
            "stroke": [s["stroke"] for s in per],
            "stroke_rms_mm_s": [s["stroke_rms_mm_s"] for s in per],
            **{k: [s["stages"][k]["rms_error_mm_s"] for s in per] for k in LEARNING_KEYS},
        }
        first, last = (per[0]["stroke_rms_mm_s"], per[-1]["stroke_rms_mm_s"]) if per else (None, None)
        rows[name] = {
            "BL_load_overshoot_vs_fuzzy": ratio("BL_load", "overshoot_pct"),
            "BL_load_rms_vs_fuzzy": ratio("BL_load", "rms_error_mm_s"),
            "FR_overshoot_pct": st["FR"]["overshoot_pct"],
            "per_stroke": conv,
            "last_over_first_stroke_rms": last / first if first and last is not None else None,
        }
    best = rows.get("best")

    def _le(x: float | None, limit: float) -> bool | None:
        return None if x is None else x <= limit

    acc = None
    if best is not None:
        checks = {
            "BL_load overshoot ≤ 0.5 × fuzzy": _le(best["BL_load_overshoot_vs_fuzzy"], 0.5),
            "BL_load rms ≤ 0.5 × fuzzy": _le(best["BL_load_rms_vs_fuzzy"], 0.5),
            "FR overshoot ≤ 10 %": _le(best["FR_overshoot_pct"], 10.0),
            "stroke rms, last stroke ≤ 0.5 × first": _le(best["last_over_first_stroke_rms"], 0.5),
        }
        acc = {"checks": checks, "met": None if None in checks.values() else all(checks.values())}
    return {"rows": rows, "acceptance": acc}


def unavailable_entry(controller: str, reason: str) -> dict[str, Any]:
    """The JSON entry of a controller that could not run: said so, with every figure None."""
    return {
        "available": False,
        "reason": reason,
        "description": DESCRIPTIONS[controller],
        "stages": {k: aggregate([]) for k in ALL_KEYS},
        "stages_est": {k: aggregate([]) for k in ALL_KEYS},
        "strokes": 0,
        "attempted": 0,
        "faults": 0,
    }


def rms_ratios(controllers: dict[str, Any]) -> dict[str, float | None]:
    """Open-loop rms error over PID rms error per stage (true speed); None where either is missing."""
    out: dict[str, float | None] = {}
    ol, pid = controllers.get("open-loop"), controllers.get("pid")
    for k in RATIO_STAGES:
        a = ol["stages"][k]["rms_error_mm_s"] if ol else None
        b = pid["stages"][k]["rms_error_mm_s"] if pid else None
        out[k] = a / b if a is not None and b else None
    return out


def build_document(
    runs: list[ControllerRun],
    unavailable: dict[str, str],
    *,
    settings: dict[str, Any],
    traces: dict[str, list[str | None]],
    plots: list[str],
    table_path: str | None,
) -> dict[str, Any]:
    """The whole JSON document (shape in ``docs/bench.md``); NaN and inf become None."""
    controllers: dict[str, Any] = {}
    for name in CONTROLLERS:
        run = next((r for r in runs if r.controller == name), None)
        if run is not None:
            controllers[name] = controller_entry(run, traces[name])
        elif name in unavailable:
            controllers[name] = unavailable_entry(name, unavailable[name])
    ratios = rms_ratios(controllers)
    doc = {
        "bench": settings,
        "controllers": controllers,
        "rms_ratio_open_loop_to_pid": ratios,
        "acceptance": {
            "rms_ratio_at_least": ACCEPTANCE_RATIO,
            "stages": list(ACCEPTANCE_STAGES),
            "met": (
                None
                if any(ratios[k] is None for k in ACCEPTANCE_STAGES)
                else all(ratios[k] >= ACCEPTANCE_RATIO for k in ACCEPTANCE_STAGES)
            ),
        },
        "beyond_paper": beyond_paper(controllers),
        "paper_table9": [dict(r) for r in PAPER_TABLE9],
        "traces": [p for name in traces for p in traces[name] if p],
        "plots": plots,
        "table": table_path,
        "loop": loop_figures(runs),
        "link": link_figures(runs),
    }
    return _clean(doc)


# ---------------------------------------------------------------------------
# Markdown
# ---------------------------------------------------------------------------
def _status(doc: dict[str, Any], controller: str) -> str | None:
    c = doc["controllers"].get(controller)
    if c is None:
        return "not run"
    if not c["available"]:
        return "not available"
    return None


def _settling(s: dict[str, Any]) -> str:
    if not s["strokes_measured"]:
        return "not measured"
    if s["settling_s"] is None:
        return f"not settled ({s['settled_strokes']}/{s['strokes_measured']})"
    return f"{s['settling_s']:.3f}"


def _steady(s: dict[str, Any]) -> str:
    if not s["strokes_measured"]:
        return "not measured"
    if s["steady_min_pct"] is None:
        return "not settled"
    return f"{s['steady_min_pct']:+.2f} ~ {s['steady_max_pct']:+.2f}"


def _num(x: float | None, fmt: str) -> str:
    return "—" if x is None else format(x, fmt)


def _row(doc: dict[str, Any], label: str, controller: str, stage: str, paper: dict[str, Any] | None) -> str:
    p_set = _num(paper["settling_s"], ".2f") if paper else "—"
    p_over = _num(paper["overshoot_pct"], ".2f") if paper else "—"
    p_steady = paper["steady"] if paper else "—"
    status = _status(doc, controller)
    if status is not None:
        cells = [status] * 4 + ["0"]
    else:
        c = doc["controllers"][controller]
        s = c["stages"][stage]
        cells = [
            _settling(s),
            _num(s["overshoot_pct"], ".2f") if s["strokes_measured"] else "not measured",
            _steady(s),
            _num(s["rms_error_mm_s"], ".2f") if s["strokes_measured"] else "not measured",
            f"{s['strokes_measured']}",
        ]
    return (
        f"| {label} | {cells[0]} | {p_set} | {cells[1]} | {p_over} | {cells[2]} | {p_steady} | {cells[3]} "
        f"| {cells[4]} |"
    )


_HEADER = (
    "| Phase (control method) | Settling time s — ours | paper | Overshoot % — ours | paper "
    "| Steady-state error % — ours | paper | rms error mm/s — ours | strokes |\n"
    "|---|---:|---:|---:|---:|---:|---:|---:|---:|"
)


def markdown(doc: dict[str, Any]) -> str:
    """The report: Table 9 with the paper's values beside ours, then rms ratios, estimate vs truth, faults."""
    b = doc["bench"]
    lines = [
        "# fbpress bench — Table 9, ours beside the paper's",
        "",
        f"Mode **{b['mode']}**, S7 timing **{_timing(doc)}**, {b['strokes_requested']} stroke(s) per controller, "
        f"plant {b['plant']}, runtime config {b['config']}, seed {b['seed']}. Figures on the plant's **true** speed, "
        "per stage against the stage's plateau (definitions: `docs/metrics.md`); over strokes: median settling time, "
        "overshoot and rms error, envelope of the steady-state band (see `docs/bench.md`).",
        "",
        "## Table 9",
        "",
        _HEADER,
    ]
    for r in PAPER_TABLE9:
        lines.append(_row(doc, r["row"], r["controller"], r["stage"], r))
    lines += ["", "Not in Table 9 (the paper shows open loop only as curves, Fig. 17):", "", _HEADER]
    for label, controller, stage in EXTRA_ROWS:
        lines.append(_row(doc, label, controller, stage, None))

    lines += [
        "",
        "## rms speed error, open loop against phased PID (true speed, mm/s)",
        "",
        "| stage | open loop | PID | fuzzy BL | open loop / PID |",
        "|---|---:|---:|---:|---:|",
    ]
    for k in RATIO_STAGES:
        vals = []
        for name in ("open-loop", "pid", "fuzzy"):
            c = doc["controllers"].get(name)
            v = c["stages"][k]["rms_error_mm_s"] if c else None
            vals.append(_num(v, ".2f"))
        ratio = doc["rms_ratio_open_loop_to_pid"][k]
        lines.append(f"| {k} | {vals[0]} | {vals[1]} | {vals[2]} | {_num(ratio, '.2f')}{'×' if ratio else ''} |")
    acc = doc["acceptance"]
    verdict = {True: "met", False: "NOT met", None: "not decidable (a figure is missing)"}[acc["met"]]
    lines += [
        "",
        f"Acceptance (PID cuts the open-loop rms error by ≥ {acc['rms_ratio_at_least']:g}× in "
        f"{', '.join(acc['stages'])}): **{verdict}**.",
        "",
        "## The runtime's estimate against the truth (rms error, mm/s)",
        "",
        "| controller | " + " | ".join(f"{k} true / est" for k in ("FA", "DT", "BL_noload", "BL_load", "FR")) + " |",
        "|---|" + "---:|" * 5,
    ]
    for name, c in doc["controllers"].items():
        if not c["available"]:
            lines.append(f"| {name} | " + " | ".join(["not available"] * 5) + " |")
            continue
        cells = [
            f"{_num(c['stages'][k]['rms_error_mm_s'], '.2f')} / {_num(c['stages_est'][k]['rms_error_mm_s'], '.2f')}"
            for k in ("FA", "DT", "BL_noload", "BL_load", "FR")
        ]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")

    lines += _beyond_markdown(doc)
    lines += ["", "## Strokes and faults", ""]
    for name, c in doc["controllers"].items():
        if not c["available"]:
            lines.append(f"* **{name}**: not available — {c['reason']}")
            continue
        lines.append(
            f"* **{name}** ({c['description']}): {c['strokes']} of {c['attempted']} attempted strokes completed, "
            f"{c['faults']} fault(s)"
            + (f"; slide re-homed {c['rehomes']} time(s) after a fault left it above BDC" if c.get("rehomes") else "")
            + (f"; aborted: {c['aborted']}" if c["aborted"] else "")
        )
        for s in c["per_stroke"]:
            if s["outcome"] != "completed":
                lines.append(f"  * stroke {s['stroke']}: {s['outcome']} — {s['cause']}")
    lp = doc["loop"]
    lines += [
        "",
        "## Loop",
        "",
        f"Rate {_num(lp['rate_hz'], '.1f')} Hz (nominal {_num(lp['nominal_rate_hz'], 'g')}), late cycles "
        f"{_num(lp['late_cycle_pct'], '.3f')} %, compute median {_num(lp['compute_median_us'], '.0f')} µs, "
        f"p99 {_num(lp['compute_p99_us'], '.0f')} µs over {lp['cycles']} cycles"
        + (
            " (lockstep: compute is the loop thread's CPU time per cycle; the simulated clock never runs late)."
            if b["mode"] == "lockstep"
            else "."
        ),
        "",
    ]
    lines += ["## PLC link", "", *_link_lines(doc), ""]
    rt = _soft_plc_lines(doc)
    if rt:
        lines += ["Soft-PLC process (its plant clock behind the wall clock, sampled at each scan wake):", ""]
        lines += [f"* {x}" for x in rt] + [""]
    if doc["plots"]:
        lines += ["## Figures", ""] + [f"![{Path(p).stem}]({Path(p).name})" for p in doc["plots"]] + [""]
    return "\n".join(lines)


def _beyond_markdown(doc: dict[str, Any]) -> list[str]:
    bp = doc.get("beyond_paper") or {}
    rows = bp.get("rows") or {}
    if not rows:
        return []
    keys = ("FA", "DT", "BL_noload", "BL_load", "BL_blank", "FR")
    lines = [
        "",
        "## Beyond the paper: control that uses what the press measures",
        "",
        "True speed; overshoot % / rms mm/s per window; settling s ('—': not settled in every stroke). "
        f"Learning rows ({', '.join(sorted(LEARNING_CONTROLLERS))}): median over their last "
        f"{CONVERGED_STROKES} completed strokes.",
        "",
        "| row | " + " | ".join(keys) + " | BL_load settling | FR settling |",
        "|---|" + "---:|" * (len(keys) + 2),
    ]
    for name in ("fuzzy", *rows):
        c = doc["controllers"].get(name)
        if not c or not c.get("available"):
            continue
        st = c["stages"]
        cells = [f"{_num(st[k]['overshoot_pct'], '.1f')} / {_num(st[k]['rms_error_mm_s'], '.2f')}" for k in keys]
        cells += [_num(st["BL_load"]["settling_s"], ".3f"), _num(st["FR"]["settling_s"], ".3f")]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", "Against the fuzzy-adaptive PID row (ratios < 1: better):", ""]
    for name, r in rows.items():
        lines.append(
            f"* **{name}**: BL_load overshoot × {_num(r['BL_load_overshoot_vs_fuzzy'], '.2f')}, rms × "
            f"{_num(r['BL_load_rms_vs_fuzzy'], '.2f')}; FR overshoot {_num(r['FR_overshoot_pct'], '.1f')} %"
        )
    for name, r in rows.items():
        per = r["per_stroke"]
        if len(per["stroke"]) < 2 or name not in LEARNING_CONTROLLERS:
            continue
        lines += [
            "",
            f"Learning, **{name}**: rms error per stroke, mm/s (whole stroke without breakthrough → BL end; last / "
            f"first = {_num(r['last_over_first_stroke_rms'], '.2f')})",
            "",
            "| stroke | whole stroke | " + " | ".join(LEARNING_KEYS) + " |",
            "|---:|" + "---:|" * (len(LEARNING_KEYS) + 1),
        ]
        for i, k in enumerate(per["stroke"]):
            cells = [_num(per["stroke_rms_mm_s"][i], ".2f")] + [_num(per[s][i], ".2f") for s in LEARNING_KEYS]
            lines.append(f"| {k} | " + " | ".join(cells) + " |")
    acc = bp.get("acceptance")
    if acc:
        verdict = {True: "met", False: "NOT met", None: "not decidable"}
        lines += ["", "Targets beyond the paper (`best` against `fuzzy`): **" + verdict[acc["met"]] + "**", ""]
        lines += [f"* {k}: {verdict[v]}" for k, v in acc["checks"].items()]
    return lines


def _timing(doc: dict[str, Any]) -> str:
    return (doc.get("link") or {}).get("preset") or doc["bench"].get("s7_timing") or "ideal"


def _link_line(lk: dict[str, Any]) -> str:
    return (
        f"read {_num(lk['read_ms_p50'], '.2f')} ms median, {_num(lk['read_ms_p99'], '.2f')} ms p99; "
        f"write {_num(lk['write_ms_p50'], '.2f')} ms, {_num(lk['write_ms_p99'], '.2f')} ms; "
        f"{_num(lk['rate_hz'], '.1f')} exchanges/s, {_num(lk['samples_per_cycle'], '.3f')} position samples per cycle, "
        f"{lk['errors']} failed request(s)"
    )


def _link_lines(doc: dict[str, Any]) -> list[str]:
    """The link's figures, all runs and per controller (times on the loop's clock; docs/bench.md)."""
    lk = doc.get("link")
    if not lk:
        return []
    out = [f"S7 timing **{_timing(doc)}**: {_link_line(lk)}.", ""]
    for name, c in doc["controllers"].items():
        if c.get("available") and c.get("link"):
            out.append(f"* {name}: {_link_line(c['link'])}")
    return out


def _soft_plc_lines(doc: dict[str, Any]) -> list[str]:
    out = []
    for name, c in doc["controllers"].items():
        sp = c.get("soft_plc")
        if not sp:
            continue
        ms = {k: _num(None if sp.get(k) is None else 1e3 * sp[k], ".2f") for k in ("lag_median_s", "lag_p99_s")}
        out.append(
            f"soft-PLC ({name}): lag median {ms['lag_median_s']} ms, p99 {ms['lag_p99_s']} ms, "
            f"max {_num(None if sp.get('max_lag_s') is None else 1e3 * sp['max_lag_s'], '.1f')} ms, "
            f"drift {_num(sp.get('drift_pct'), '.3f')} %"
        )
    return out


# ---------------------------------------------------------------------------
# the one-screen summary
# ---------------------------------------------------------------------------
def _beyond_summary(doc: dict[str, Any]) -> list[str]:
    bp = doc.get("beyond_paper") or {}
    acc = bp.get("acceptance")
    if not acc:
        return []
    v = {True: "yes", False: "no", None: "?"}
    return ["beyond the paper, best vs fuzzy: " + "; ".join(f"{k}: {v[x]}" for k, x in acc["checks"].items())]


def summary(doc: dict[str, Any]) -> str:
    """What ``fbpress bench`` prints at the end (one screen)."""
    b = doc["bench"]
    keys = ("FA", "DT", "BL_noload", "BL_load", "FR")
    head = f"{'':<11}" + "".join(f"{k:>10}" for k in keys) + f"{'strokes':>9}{'faults':>7}"
    out = [
        f"fbpress bench: {b['mode']}, S7 timing {_timing(doc)}, {b['strokes_requested']} stroke(s) per controller, "
        f"plant {b['plant']}, runtime config {b['config']}, {b['wall_s']:.1f} s",
        "",
        "rms speed error on the plant's true speed, mm/s",
        head,
    ]
    settle = ["settling time, s ('unsettled': not inside ±2 % to the window's end in every stroke)", head]
    for name, c in doc["controllers"].items():
        if not c["available"]:
            out.append(f"{name:<11}not available: {c['reason']}")
            settle.append(f"{name:<11}not available")
            continue
        rms, st = [], []
        for k in keys:
            s = c["stages"][k]
            if not s["strokes_measured"]:
                rms.append(f"{'—':>10}")
                st.append(f"{'—':>10}")
                continue
            rms.append(f"{s['rms_error_mm_s']:>10.2f}")
            st.append(f"{'unsettled' if s['settling_s'] is None else format(s['settling_s'], '.3f'):>10}")
        tail = f"{c['strokes']:>5}/{c['attempted']:<3}{c['faults']:>7}"
        out.append(f"{name:<11}" + "".join(rms) + tail)
        settle.append(f"{name:<11}" + "".join(st) + tail)
    r = doc["rms_ratio_open_loop_to_pid"]
    acc = doc["acceptance"]
    verdict = {True: "met", False: "NOT met", None: "not decidable"}[acc["met"]]
    lp = doc["loop"]
    out += [
        "",
        *settle,
        "",
        "open loop / PID rms: "
        + ", ".join(f"{k} {_num(r[k], '.2f')}×" for k in ("FA", "DT", "BL", "FR"))
        + f"  (≥ {acc['rms_ratio_at_least']:g}× in FA, DT, BL: {verdict})",
        *_beyond_summary(doc),
        f"loop: {_num(lp['rate_hz'], '.1f')} Hz, late {_num(lp['late_cycle_pct'], '.3f')} %, "
        f"compute median {_num(lp['compute_median_us'], '.0f')} µs, p99 {_num(lp['compute_p99_us'], '.0f')} µs",
        *([f"link ({_timing(doc)}): {_link_line(doc['link'])}"] if doc.get("link") else []),
        *_soft_plc_lines(doc),
        f"wrote {doc['table']}, {b['json']}, {len(doc['traces'])} trace(s), {len(doc['plots'])} plot(s)",
    ]
    return "\n".join(out)
