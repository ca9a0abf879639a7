"""One open-loop press cycle (FA → DT → BL → FR) in lockstep, driving the plant directly.

No runtime, no PLC: a fixed sequencer that looks at the BTL7 reading every sensor sample
(2 kHz) and commands the plant by feed-forward only — the servo pump at
``rpm = 60·A_f·v/D_p`` in FA, DT and FR (ramped at a fixed acceleration), YB1 at a fixed
current in BL.  It shows what the plant does on its own (the effects the paper's
controller has to fight) and prints the figures of ``plant-model.md``'s "What it must
reproduce".  ``fbpress sim cycle`` runs it.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from fbpress.hil_sim.plant import Plant, PlantConfig, PlantConfigError, PlantInputs, load_plant_config
from fbpress.hil_sim.plant.equations import S

_FA, _DT, _BL, _PREBUILD, _DECOMP, _FR, _DONE = "FA", "DT", "BL", "prebuild", "decompression", "FR", "done"


@dataclass(frozen=True)
class CycleProfile:
    """The open-loop sequencer's set-points (defaults: plant-model.md's stage table).

    Stage end positions are relative to the tool: FA ends ``fa_before_touch_m`` below the
    touch position, DT ``dt_before_touch_m`` below it, BL ``bl_past_part_m`` past
    touch + clamp travel + thickness (the frame stretch) — 50, 59.5 and 69.5 mm for the
    default tool and part.
    """

    fa_speed_m_s: float = 0.150
    fa_decel_m: float = 0.012
    fa_before_touch_m: float = 0.010
    dt_speed_m_s: float = 0.020
    dt_before_touch_m: float = 0.0005
    bl_past_part_m: float = 0.0005
    fr_speed_m_s: float = 0.150
    fr_decel_m: float = 0.015
    fr_creep_m_s: float = 0.010
    fr_end_m: float = 0.001
    ff_accel_m_s2: float = 3.0
    ff_jerk_m_s3: float = 20.0
    decompress_done_Pa: float = 5e5
    decompress_timeout_s: float = 0.5
    prebuild_gain_rpm_per_bar: float = 15.0
    prebuild_tolerance: float = 0.02
    prebuild_timeout_s: float = 0.5
    max_cycle_s: float = 10.0


def _crossing(t0: float, a0: float, t1: float, a1: float, level: float) -> float:
    """Time where a linear interpolation of (t, a) crosses ``level``."""
    if a1 == a0:
        return t1
    return t0 + (level - a0) * (t1 - t0) / (a1 - a0)


def _jerk_limited(v: float, a: float, target: float, a_max: float, j_max: float, dt: float) -> tuple[float, float]:
    """One step of a jerk-limited velocity ramp towards ``target`` (an S-curve, no overshoot).

    The acceleration aims at ``sqrt(2·j·|error|)`` so that it can be brought back to zero
    exactly when the target is reached; a linear ramp would excite the 10 Hz fast oil column.
    """
    err = target - v
    a_goal = math.copysign(min(a_max, math.sqrt(2.0 * j_max * abs(err))), err)
    a += min(max(a_goal - a, -j_max * dt), j_max * dt)
    step = a * dt
    if (err > 0.0 and step > err) or (err < 0.0 and step < err):
        return target, 0.0
    return v + step, a


def run_open_loop_cycle(
    config: PlantConfig,
    dt: float = 1e-4,
    *,
    bl_valve_mA: float = 12.8,
    backpressure_prebuild: bool = False,
    trace: bool = False,
    profile: CycleProfile | None = None,
    seed: int = 0,
    backend: str = "python",
) -> dict[str, Any]:
    """Run one open-loop cycle from rest and measure it.

    Parameters
    ----------
    config
        The plant.
    dt
        Plant substep, s; the sequencer runs every sensor sample (500 µs by default).
    bl_valve_mA
        YB1 current held during BL.
    backpressure_prebuild
        Before FR, build the fast-cylinder pressure to ``m_s g / A_f`` with the pump
        (main cylinder still closed) so the slide does not fall when it is released.
    trace
        Also return ``trace``: arrays per sequencer tick (``t``, every state variable of
        :data:`~fbpress.hil_sim.plant.equations.STATE_NAMES`, ``x_meas``, ``stage``).
    profile
        Sequencer set-points (default :class:`CycleProfile`).
    seed
        Sensor noise seed.
    backend
        Plant backend (``"python"`` or ``"numba"``; they agree, see the tests).

    Returns
    -------
    dict
        ``stage_durations_s`` {FA, DT, BL, FR} (FR from the BL end, incl. decompression and
        pre-build), ``bl_noload_speed_mm_s``, ``bl_contact_dip_pct``,
        ``breakthrough_speed_ratio``, ``source_stage_switches`` (during BL), ``peak_force_N``,
        ``part_total_force_N``, ``fr_overshoot_pct``, ``event_times_s``,
        ``sim_seconds_per_wall_second`` and further figures (see ``docs/plant-model.md``).
    """
    prof = profile or CycleProfile()
    plant = Plant(config, dt=dt, seed=seed, backend=backend)
    T = config.sensor.sample_period_s
    n_sub = max(1, round(T / dt))
    tick = n_sub * dt
    tool, part = config.tool, config.part
    x_fa = tool.touch_position_m - prof.fa_before_touch_m
    x_dt = tool.touch_position_m - prof.dt_before_touch_m
    x_bl = tool.touch_position_m + tool.clamp_travel_m + part.thickness_m + prof.bl_past_part_m
    rpm_per_m_s = 60.0 * config.fast_cylinder.area_m2 / config.pump.displacement_m3_per_rev
    p_prebuild = config.slide.mass_kg * config.slide.gravity_m_s2 / config.fast_cylinder.area_m2
    n_max = config.pump.max_speed_rpm

    u = PlantInputs.zeros(1)
    seq = _FA
    v_ff = a_ff = 0.0
    t_stage = {_FA: 0.0}
    rows: list[np.ndarray] = []
    meas: list[float] = []
    seqs: list[str] = []
    cmds: list[tuple[float, float, bool, bool, bool, float]] = []
    j_max = prof.ff_jerk_m_s3
    wall0 = time.perf_counter()
    while seq != _DONE:
        t = plant.t
        xm = float(plant.sensor_position_m()[0])
        st = plant.snapshot()[0]
        rows.append(st)
        meas.append(xm)
        seqs.append(seq)
        # ---- sequencer transitions (on the sensor reading, like a PLC would) ------------
        if seq == _FA and xm >= x_fa:
            seq = _DT
        elif seq == _DT and xm >= x_dt:
            seq = _BL
        elif seq == _BL and xm >= x_bl:
            seq = _PREBUILD if backpressure_prebuild else _DECOMP
        elif seq == _PREBUILD and (
            abs(st[S["p_f"]] - p_prebuild) < prof.prebuild_tolerance * p_prebuild
            or t - t_stage[_PREBUILD] > prof.prebuild_timeout_s
        ):
            seq = _DECOMP
        elif seq == _DECOMP and (
            st[S["p_m"]] < prof.decompress_done_Pa or t - t_stage[_DECOMP] > prof.decompress_timeout_s
        ):
            seq = _FR
        elif seq == _FR and xm <= prof.fr_end_m:
            seq = _DONE
        if seq not in t_stage:
            t_stage[seq] = t
        if t > prof.max_cycle_s:
            raise RuntimeError(f"open-loop cycle did not finish within {prof.max_cycle_s} s (stuck in {seq})")
        # ---- outputs ---------------------------------------------------------------------
        v_prof = 0.0
        if seq == _FA:
            to_go = x_fa - xm
            v_prof = prof.fa_speed_m_s
            if to_go < prof.fa_decel_m:
                v_prof = prof.dt_speed_m_s + (prof.fa_speed_m_s - prof.dt_speed_m_s) * max(to_go, 0.0) / prof.fa_decel_m
        elif seq == _DT:
            v_prof = prof.dt_speed_m_s
        elif seq == _FR:
            v_prof = -prof.fr_speed_m_s
            if xm < prof.fr_decel_m:
                v_prof = -max(prof.fr_creep_m_s, prof.fr_speed_m_s * xm / prof.fr_decel_m)
        if seq in (_FA, _DT, _FR):
            v_ff, a_ff = _jerk_limited(v_ff, a_ff, v_prof, prof.ff_accel_m_s2, j_max, tick)
            u.pump_rpm_cmd[0] = rpm_per_m_s * v_ff
        elif seq == _PREBUILD or (seq == _DECOMP and backpressure_prebuild):
            # P control on the fast-cylinder pressure; it keeps holding it while the main decompresses
            v_ff = a_ff = 0.0
            err_bar = (p_prebuild - st[S["p_f"]]) / 1e5
            u.pump_rpm_cmd[0] = min(max(prof.prebuild_gain_rpm_per_bar * err_bar, -n_max), n_max)
        else:
            v_ff = a_ff = 0.0
            u.pump_rpm_cmd[0] = 0.0
        u.valve_mA[0] = bl_valve_mA if seq == _BL else 0.0
        u.prefill_open[0] = seq in (_FA, _DT, _FR, _DONE)
        u.decompress_open[0] = seq == _DECOMP
        # the V-ring/counter forces are released with the decompression (and stay so for the rest of the cycle)
        u.forces_cmd[0] = 0.0 if seq in (_DECOMP, _FR, _DONE) else 1.0
        u.eject_enable[0] = seq == _FR
        cmds.append(
            (
                float(u.pump_rpm_cmd[0]),
                float(u.valve_mA[0]),
                bool(u.prefill_open[0]),
                bool(u.decompress_open[0]),
                bool(u.eject_enable[0]),
                float(u.forces_cmd[0]),
            )
        )
        if seq != _DONE:
            plant.step(u, n_sub)
    wall = time.perf_counter() - wall0
    t_stage[_DONE] = plant.t

    X = np.array(rows)
    tt = X[:, S["t"]]
    out = _measure(config, prof, X, np.array(meas), np.array(seqs), t_stage, tick, backpressure_prebuild)
    out["sim_seconds_per_wall_second"] = float(plant.t / wall) if wall > 0 else math.inf
    out["settings"] = {
        "dt_s": dt,
        "sequencer_period_s": tick,
        "bl_valve_mA": bl_valve_mA,
        "backpressure_prebuild": backpressure_prebuild,
        "profile": asdict(prof),
    }
    if trace:
        tr: dict[str, Any] = {name: X[:, i] for name, i in S.items()}
        tr["t"] = tt
        tr["x_meas"] = np.array(meas)
        tr["stage"] = np.array(seqs)
        # per tick, held for n_substeps: (pump_rpm_cmd, valve_mA, prefill, decompress, eject, forces)
        tr["inputs"] = cmds
        tr["n_substeps"] = n_sub
        out["trace"] = tr
    return out


def _measure(
    cfg: PlantConfig,
    prof: CycleProfile,
    X: np.ndarray,
    xm: np.ndarray,
    seqs: np.ndarray,
    t_stage: dict[str, float],
    tick: float,
    prebuild: bool,
) -> dict[str, Any]:
    t, x, v = X[:, S["t"]], X[:, S["x"]], X[:, S["v"]]
    s = x - X[:, S["xc"]] - cfg.tool.touch_position_m
    xi = X[:, S["s_p"]] / cfg.part.thickness_m
    bl_end = t_stage.get(_PREBUILD, t_stage[_DECOMP])

    def first_crossing(sig: np.ndarray, level: float, start: int = 0) -> float | None:
        idx = np.flatnonzero((sig[start + 1 :] >= level) & (sig[start:-1] < level))
        if idx.size == 0:
            return None
        i = int(idx[0]) + start
        return _crossing(t[i], sig[i], t[i + 1], sig[i + 1], level)

    def at(time: float) -> int:
        return int(np.searchsorted(t, time))

    # Stage ends as physical events: when the slide passed the stage-end position (or the main
    # pressure fell below the decompression threshold), interpolated between sequencer ticks.
    # The sequencer itself acts on the next BTL7 sample after that (``sequencer_times_s``).
    tool, part = cfg.tool, cfg.part
    ends = {
        "FA_end": first_crossing(x, tool.touch_position_m - prof.fa_before_touch_m),
        "DT_end": first_crossing(x, tool.touch_position_m - prof.dt_before_touch_m),
        "BL_end": first_crossing(
            x, tool.touch_position_m + tool.clamp_travel_m + part.thickness_m + prof.bl_past_part_m
        ),
        "decompression_end": first_crossing(-X[:, S["p_m"]], -prof.decompress_done_Pa, at(t_stage[_DECOMP])),
        "FR_end": first_crossing(-x, -prof.fr_end_m, at(t_stage[_FR])),
    }
    seq_times = {"FA_end": t_stage[_DT], "DT_end": t_stage[_BL], "BL_end": bl_end}
    seq_times |= {"decompression_end": t_stage[_FR], "FR_end": t_stage[_DONE]}
    ev: dict[str, Any] = {k: (seq_times[k] if e is None else e) for k, e in ends.items()}

    i_bl = at(t_stage[_BL])
    t_contact = first_crossing(s, 0.0, i_bl)
    xi_mid = 0.5 * (cfg.part.decay_end_ratio + cfg.part.breakthrough_ratio)
    t_drop = first_crossing(xi, cfg.part.decay_end_ratio)
    t_break = first_crossing(xi, xi_mid)
    ev["tool_contact"] = t_contact
    ev["breakthrough"] = t_break

    # source switches: exact times from the time-since-switch state
    sw = X[:, S["switches"]]
    inc = np.flatnonzero(np.diff(sw) > 0) + 1
    switch_times = [float(t[i] - X[i, S["t_sw"]]) for i in inc]
    ev["source_switches"] = switch_times
    ev["source_stage_after_switch"] = [int(X[i, S["stage"]]) for i in inc]
    ej = X[:, S["ej_timer"]]
    i_ej = np.flatnonzero(ej > 0)
    t_eject = float(t[i_ej[0]] - (cfg.ejection.duration_s - ej[i_ej[0]])) if i_ej.size else None
    ev["ejection"] = t_eject

    in_bl = (t >= t_stage[_BL]) & (t < bl_end)
    n_bl_switches = sum(1 for ts in switch_times if t_stage[_BL] <= ts < bl_end)

    # no-load BL speed: YB1 flow / A_m over the last 20 ms before the tool closes.  The slide
    # itself is still ringing there (the 10 Hz fast oil column, excited by the pump stopping at
    # the DT→BL hand-over, within only 0.5 mm of travel), so its mean speed is reported beside.
    noload = noload_slide = math.nan
    if t_contact is not None:
        w = (t >= max(t_stage[_BL], t_contact - 0.020)) & (t < t_contact)
        if w.any():
            noload = float(np.mean(X[w, S["q_v"]]) / cfg.main_cylinder.area_m2)
            noload_slide = float(np.mean(v[w]))
    dip = math.nan
    if t_contact is not None and t_drop is not None:
        w = (t >= t_contact) & (t < t_drop)
        dip = float(np.min(v[w]) / noload * 100.0) if w.any() else math.nan
    # how long the slide stays below 30 % of the no-load speed in the 0.5 s after contact
    stall_s = math.nan
    if t_contact is not None:
        w = (t >= t_contact) & (t < t_contact + 0.5)
        stall_s = float(np.count_nonzero(v[w] < 0.3 * noload) * tick)
    bt_ratio = math.nan
    v_before_bt = v_peak_bt = math.nan
    if t_drop is not None:
        before = (t >= t_drop - 0.010) & (t < t_drop)
        after = (t >= t_drop) & (t < t_drop + 0.100) & (t < bl_end)
        if before.any() and after.any():
            v_before_bt = float(np.mean(v[before]))
            v_peak_bt = float(np.max(v[after]))
            bt_ratio = v_peak_bt / v_before_bt if v_before_bt > 0 else math.inf

    # speed bumps at the upward source switches in BL: peak within 60 ms / speed just before
    bumps = []
    for ts, k in zip(switch_times, ev["source_stage_after_switch"], strict=True):
        if not (t_stage[_BL] <= ts < bl_end) or k < 2:
            continue
        prev = X[np.searchsorted(t, ts) - 1, S["stage"]]
        if prev >= k:
            continue
        b = (t >= ts - 0.003) & (t < ts)
        a = (t >= ts) & (t < ts + 0.060)
        if b.any() and a.any() and np.mean(v[b]) > 1e-4:
            bumps.append(float(np.max(v[a]) / np.mean(v[b])))

    # FR: overshoot of the descent speed at the release (before the ejection and the deceleration zone)
    t_fr = t_stage[_FR]
    fr = (t >= t_fr) & (seqs == _FR)
    fr_fast = fr & (xm > prof.fr_decel_m) & (t < (t_eject if t_eject is not None else math.inf))
    overshoot = (
        float((np.max(-v[fr_fast]) - prof.fr_speed_m_s) / prof.fr_speed_m_s * 100.0) if fr_fast.any() else math.nan
    )
    p_f = X[:, S["p_f"]]
    build = np.flatnonzero(fr & (p_f > 2e5))
    pf_zero_s = float(t[build[0]] - t_fr) if build.size and not prebuild else 0.0
    if prebuild:
        low = np.flatnonzero(fr & (p_f < 2e5))
        pf_zero_s = float(low.size * tick)

    # ejection: descent speed before the pulse and its peak during the pulse (+ 20 ms)
    ej_before = ej_peak = math.nan
    if t_eject is not None:
        b = (t >= t_eject - 0.010) & (t < t_eject)
        a = (t >= t_eject) & (t < t_eject + cfg.ejection.duration_s + 0.020)
        if b.any() and a.any():
            ej_before = float(np.mean(-v[b]) * 1e3)
            ej_peak = float(np.max(-v[a]) * 1e3)

    # raw differentiated sensor at its sample rate vs the true speed over the same samples, in BL
    diff_err = math.nan
    bl_idx = np.flatnonzero(in_bl)
    if bl_idx.size > 4:
        j = bl_idx[2:]
        raw = (xm[j] - xm[j - 1]) / tick
        true = (x[j - cfg.sensor.delay_samples] - x[j - 1 - cfg.sensor.delay_samples]) / tick
        diff_err = float(np.sqrt(np.mean((raw - true) ** 2)) * 1e3)

    durations = {
        "FA": t_stage[_DT] - t_stage[_FA],
        "DT": t_stage[_BL] - t_stage[_DT],
        "BL": bl_end - t_stage[_BL],
        "FR": t_stage[_DONE] - bl_end,
    }
    return {
        "stage_durations_s": durations,
        "decompression_s": t_stage[_FR] - t_stage[_DECOMP],
        "prebuild_s": (t_stage[_DECOMP] - t_stage[_PREBUILD]) if prebuild else 0.0,
        "bl_noload_speed_mm_s": noload * 1e3,
        "bl_noload_slide_speed_mm_s": noload_slide * 1e3,
        "bl_contact_stall_s": stall_s,
        "bl_contact_dip_pct": dip,
        "breakthrough_speed_mm_s": {"before": v_before_bt * 1e3, "peak": v_peak_bt * 1e3},
        "breakthrough_speed_ratio": bt_ratio,
        "source_stage_switches": n_bl_switches,
        "source_switch_speed_ratios": bumps,
        "max_source_stage": int(np.max(X[in_bl, S["stage"]])) if in_bl.any() else 1,
        "peak_force_N": float(np.max(X[:, S["F_p"]])),
        "part_total_force_N": cfg.part.total_force_N,
        "peak_frame_stretch_mm": float(np.max(X[:, S["xc"]]) * 1e3),
        "peak_main_pressure_bar": float(np.max(X[:, S["p_m"]]) / 1e5),
        "fr_overshoot_pct": overshoot,
        "fr_fast_pressure_near_zero_s": pf_zero_s,
        "ejection_speed_mm_s": {"before": ej_before, "peak": ej_peak},
        "bl_sensor_speed_rms_error_mm_s": diff_err,
        "event_times_s": ev,
        "sequencer_times_s": seq_times,
        "cycle_s": t_stage[_DONE],
    }


# --------------------------------------------------------------------------- CLI
def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``fbpress sim cycle``."""
    parser.add_argument("--plant", metavar="FILE", help="plant TOML (default: built-in defaults = config/plant.toml)")
    parser.add_argument(
        "--part", metavar="FILE", action="append", default=[], help="part-variant TOML merged on top (repeatable)"
    )
    parser.add_argument("--dt", type=float, default=1e-4, metavar="S", help="plant substep, s (default 1e-4)")
    parser.add_argument("--valve-mA", type=float, default=12.8, help="YB1 current held in BL, mA (default 12.8)")
    parser.add_argument("--prebuild", action="store_true", help="pre-build fast-cylinder back-pressure before FR")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")


def _jsonable(o: Any) -> Any:
    if isinstance(o, dict):
        return {k: _jsonable(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_jsonable(v) for v in o]
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, np.generic):
        return o.item()
    return o


def main(args: argparse.Namespace) -> int:
    """``fbpress sim cycle``: run one open-loop cycle and print its figures; 2 on a bad config."""
    try:
        cfg = load_plant_config(args.plant, args.part)
    except PlantConfigError as e:
        print(f"fbpress sim cycle: invalid plant config\n{e}", file=sys.stderr)
        return 2
    try:
        res = run_open_loop_cycle(cfg, args.dt, bl_valve_mA=args.valve_mA, backpressure_prebuild=args.prebuild)
    except ValueError as e:
        print(f"fbpress sim cycle: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(_jsonable(res), indent=2))
        return 0
    d = res["stage_durations_s"]
    print("stage durations (s): " + ", ".join(f"{k} {v:.3f}" for k, v in d.items()))
    for key in (
        "bl_noload_speed_mm_s",
        "bl_contact_dip_pct",
        "breakthrough_speed_ratio",
        "source_stage_switches",
        "peak_force_N",
        "part_total_force_N",
        "fr_overshoot_pct",
        "fr_fast_pressure_near_zero_s",
        "bl_sensor_speed_rms_error_mm_s",
        "sim_seconds_per_wall_second",
    ):
        print(f"{key}: {res[key]:.4g}")
    print(f"ejection speed (mm/s): {res['ejection_speed_mm_s']}")
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser(prog="python -m fbpress.hil_sim.cycle")
    add_arguments(p)
    sys.exit(main(p.parse_args()))
