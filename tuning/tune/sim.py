"""Strokes and stage evaluations on the population press: what a GA candidate costs.

* :func:`reference_stroke` runs one stroke (P = 1) with the config's gains and keeps, at the
  entry of each stage, a snapshot of the press and of the control chain.
* :class:`StageEvaluator` starts P copies of one such snapshot, gives each its own gains for
  that stage, runs the chains and the presses in lockstep at the loop rate until each
  candidate's stage ends (or its horizon passes), and returns the cost of each
  (:mod:`fbpress.runtime.tuning_bounds` defines it).

The chain is the runtime's own :class:`~fbpress.runtime.chain.ControlChain`, fed as the
lockstep loop feeds it under the S7 timing asked for (:class:`~fbpress.tuning.tune.timeline.LoopTimeline`:
the period ``rate_hz = "auto"`` picks from the link measured at start, the write delay the estimator
leads by, each read's request and answer times and the scan its data come from, the scan where
each write lands; ``ideal``: everything at the cycle start, the write at the next scan), auto mode
on, ``cycle_start`` rising after :data:`ARM_CYCLES`.  Between a cycle's read and its answer the
press runs on the previous command (and the previous target counts in the cost); between the answer
and the write's landing, on the previous command toward the new target.

The speed error is that of the plant's **true** speed against the profile target the runtime
commanded, sampled at every PLC scan; time for ITAE counts from the stage entry.
"""

from __future__ import annotations

import math
import pickle
from dataclasses import dataclass, field, replace

import numpy as np

from fbpress.hil_sim.plant import PlantConfig
from fbpress.hil_sim.plc import PlcConfig
from fbpress.runtime.chain import ControlChain
from fbpress.runtime.config import PressConfig
from fbpress.runtime.control.phased import STAGES
from fbpress.runtime.control.pid import PidGains
from fbpress.runtime.plc.hardware import PressCommand, PressState
from fbpress.runtime.plc.layout import RING_SLOTS, ring_stamp
from fbpress.runtime.stroke.stages import Stage
from fbpress.tuning.tune.plc import ks_code
from fbpress.tuning.tune.press import PressPopulation, PressSnapshot
from fbpress.tuning.tune.timeline import CycleTiming, LoopTimeline, timeline_for

__all__ = [
    "NEXT_STAGE",
    "ReferenceStroke",
    "StageCosts",
    "StageEntry",
    "StageEvaluator",
    "reference_stroke",
    "stroke_criteria",
    "stroke_until",
]

NEXT_STAGE = {"FA": Stage.DT, "DT": Stage.BL, "BL": Stage.FR, "FR": Stage.IDLE}
"""The stage a stage ends into on a normal stroke (anything else — FAULT, HALT, a slug — is a failure)."""

_STAGE = {"FA": Stage.FA, "DT": Stage.DT, "BL": Stage.BL, "FR": Stage.FR}

STROKE_CAP_S = 20.0
"""A reference stroke that has not landed after this much simulated time is abandoned."""

ARM_CYCLES = 5
"""Cycles with ``cycle_start`` low before it goes high: the stage machine starts on a rising edge."""


@dataclass
class _Candidate:
    """One press's control chain and the command block it writes."""

    chain: ControlChain
    state: PressState = field(default_factory=PressState)
    cmd: PressCommand = field(default_factory=PressCommand)
    dt: float = 0.0

    @classmethod
    def new(cls, config: PressConfig, timeline: LoopTimeline) -> _Candidate:
        """A chain as the loop has it once the link is measured (its period and write delay)."""
        chain = ControlChain(config, period_s=timeline.period_s)
        chain.fit_link(timeline.period_s, timeline.write_delay_s, timeline.read_delay_s)
        return cls(chain, dt=chain.period)

    def _fill(self, reading: tuple) -> PressState:
        pos, hb, p_m, p_f, p_s, ring = reading
        st = self.state
        st.plc_heartbeat, st.position_m = hb, pos
        if ring is not None:
            st.ring_position_m[:] = ring.tolist()
            for back in range(RING_SLOTS):
                h = hb - back
                st.ring_stamp[h % RING_SLOTS] = ring_stamp(h)
        st.main_pressure_Pa, st.fast_pressure_Pa, st.supply_pressure_Pa = p_m, p_f, p_s
        st.auto_mode = True
        return st

    def start(self, reading: tuple, timeline: LoopTimeline) -> None:
        """The loop's first exchange after connecting (before its first cycle) starts the estimator."""
        st = self._fill(reading)
        st.cycle_start = False
        self.chain.start_sampling(st, timeline.start_request, timeline.start_answer)

    def sense(self, cycle: int, ct: CycleTiming, reading: tuple) -> Stage:
        """The cycle's PLC report into the chain, as the loop's read and chain step take it.

        ``reading``: ``(position_m, heartbeat, p_main, p_fast, p_supply, ring)`` of the scan the read
        took its data from; ``ring`` the PLC's position ring of this press (``RING_SLOTS`` samples,
        the press population's ``plc_ring_m`` column), stamped here as the PLC stamps it.
        """
        ch = self.chain
        st = self._fill(reading)
        st.cycle_start = cycle >= ARM_CYCLES
        self.dt = ct.dt
        fault = ch.timing_fault(ct.lateness)
        return ch.sense(st, ct.t_s, ct.t_request, ct.t_answer, ct.dt, True, fault).stage

    def act(self) -> None:
        self.chain.act(self.state, self.dt, self.cmd)

    @property
    def ks(self) -> int:
        c = self.cmd
        return ks_code(c.k_fa, c.k_dt, c.k_bl, c.k_fr)


class _Blocks:
    """The ``pc_to_plc`` block each press's PLC holds, as arrays (K_s code, commands, preview)."""

    def __init__(self, n: int, row: tuple = (0, 0.0, 0.0, False, 0.0, 0.0, 0, 0.0, 0.0, 0.0)) -> None:
        ks, pump, valve, active, rpm_s, ma_s, start, preview_s, damp, damp_ref = row
        self.ks = np.full(n, ks, dtype=np.int8)
        self.pump, self.valve = np.full(n, float(pump)), np.full(n, float(valve))
        self.active = np.full(n, bool(active))
        self.rpm_s, self.ma_s = np.full(n, float(rpm_s)), np.full(n, float(ma_s))
        self.start, self.preview_s = np.full(n, int(start), dtype=np.int64), np.full(n, float(preview_s))
        self.damp, self.damp_ref = np.full(n, float(damp)), np.full(n, float(damp_ref))

    def args(self) -> tuple:
        """:meth:`PressPopulation.scan`'s arguments."""
        return self.ks, self.pump, self.valve, self.active, (
            self.rpm_s, self.ma_s, self.start, self.preview_s, self.damp, self.damp_ref
        )

    def set(self, i: int, cand: _Candidate) -> None:
        """Press ``i``'s block from a candidate's command."""
        c = cand.cmd
        self.ks[i], self.pump[i], self.valve[i], self.active[i] = cand.ks, c.pump_rpm, c.valve_mA, c.controller_active
        self.rpm_s[i], self.ma_s[i], self.start[i], self.preview_s[i] = (
            c.pump_rpm_per_s, c.valve_mA_per_s, c.preview_start_hb, c.preview_s
        )
        self.damp[i], self.damp_ref[i] = c.damping_rpm_per_Pa, c.damping_ref_Pa

    def row(self, i: int) -> tuple:
        """Press ``i``'s block as plain values (for :attr:`StageEntry.held`)."""
        return (
            int(self.ks[i]), float(self.pump[i]), float(self.valve[i]), bool(self.active[i]),
            float(self.rpm_s[i]), float(self.ma_s[i]), int(self.start[i]), float(self.preview_s[i]),
            float(self.damp[i]), float(self.damp_ref[i]),
        )

    def copy_from(self, other: _Blocks) -> None:
        for name in ("ks", "pump", "valve", "active", "rpm_s", "ma_s", "start", "preview_s", "damp", "damp_ref"):
            getattr(self, name)[:] = getattr(other, name)


def _reading(press: PressPopulation, i: int) -> tuple:
    """What a read of press ``i`` returns now (its last scan)."""
    return (
        float(press.position_m[i]), press.scans, float(press.main_pressure_Pa[i]), float(press.fast_pressure_Pa[i]),
        float(press.supply_pressure_Pa[i]), press.plc_ring_m[:, i],
    )


@dataclass(frozen=True)
class StageEntry:
    """The press and the runtime at the cycle a stage was entered (the stage known, nothing commanded yet)."""

    stage: str
    t_s: float
    """When the entry cycle's command was computed (its read's answer) [s]."""
    cycle: int
    """The entry cycle, counted on the timeline."""
    duration_s: float
    chain: bytes = field(repr=False)
    press: PressSnapshot = field(repr=False)
    """The press at the scan the entry cycle's read took its data from."""
    next_duration_s: float | None = None
    """Duration of the following stage in the same stroke (None: FR, or the stroke did not get through it)."""
    held: tuple = (0, 0.0, 0.0, False, 0.0, 0.0, 0, 0.0, 0.0, 0.0)
    """The command block the PLC holds then, the last cycle's (K_s code, pump rpm, YB1 mA, controller_active,
    the preview: rpm/s, mA/s, start heartbeat, duration, and the PLC-side damping: gain, reference)."""


@dataclass
class ReferenceStroke:
    """One stroke with the config's gains.

    Attributes
    ----------
    entries : dict[str, StageEntry]
        The stages that were entered and ended normally.
    durations_s : dict[str, float]
        Duration of each of them.
    completed : bool
        The stroke landed (FR → IDLE).
    failure : str
        Why not, when it did not ("" otherwise).
    trace : dict[str, numpy.ndarray] or None
        Per-cycle ``t_s, stage, position_m, speed_m_s, target_m_s, pump_rpm, valve_mA, v_true``
        when asked for.
    """

    entries: dict[str, StageEntry]
    durations_s: dict[str, float]
    completed: bool
    failure: str = ""
    trace: dict[str, np.ndarray] | None = None


def stroke_until(stage: str, tuning) -> str:
    """How far a reference stroke must run to tune ``stage``: through the next stage if its cost counts."""
    nxt = NEXT_STAGE[stage]
    return nxt.name if tuning.handover_weight > 0.0 and nxt is not Stage.IDLE else stage


def reference_stroke(
    config: PressConfig,
    plant_config: PlantConfig,
    *,
    noise_seed: int = 0,
    plc_config: PlcConfig | None = None,
    trace: bool = False,
    max_time_s: float = STROKE_CAP_S,
    stop_after: str | None = None,
    timing=None,
) -> ReferenceStroke:
    """Run one stroke from rest on BDC with ``config``'s gains, snapshotting each stage entry.

    Parameters
    ----------
    config : PressConfig
        Runtime config (its gains are the ones flown).
    plant_config : PlantConfig
        The plant.
    noise_seed : int
        Sensor noise stream (see :class:`fbpress.tuning.tune.press.PressPopulation`), and the seed of
        the timing's random parts (as the bench's ``--seed`` seeds both).
    plc_config : fbpress.hil_sim.plc.PlcConfig, optional
        Emulated PLC settings.
    trace : bool
        Also return per-cycle arrays.
    max_time_s : float
        Give up after this much simulated time.
    stop_after : str, optional
        Stop as soon as this stage has ended normally (a tuning run needs the stage it tunes and
        the one after it).
    timing : str or S7Timing, optional
        How the PLC answers (``--s7-timing``: a preset or timing file; None: ideal).

    Returns
    -------
    ReferenceStroke
    """
    press = PressPopulation(plant_config, 1, plc_config=plc_config, noise_seed=noise_seed)
    tl = timeline_for(config, timing, seed=noise_seed, dt=press.dt, scan_period_s=press.scan_period_s)
    cand = _Candidate.new(config, tl)
    chain, cmd = cand.chain, cand.cmd
    pending: dict[str, tuple[float, int, bytes, PressSnapshot, tuple]] = {}
    entries: dict[str, StageEntry] = {}
    durations: dict[str, float] = {}
    rows: list[tuple] = []
    block = _Blocks(1)

    def advance(to_scan: int) -> None:
        args = block.args()
        while press.scans < to_scan:
            press.scan(*args)

    # start-up: the PLC holds a safe block (nothing live) until the first cycle's write lands
    advance(tl.start_scan)
    cand.start(_reading(press, 0), tl)
    prev = Stage.IDLE
    failure = ""
    completed = False
    c = 0
    t_first = tl[0].t_answer
    while True:
        ct = tl[c]
        t = ct.t_answer
        if t - t_first > max_time_s:
            failure = f"no landing within {max_time_s:g} s (stage {prev.name})"
            break
        advance(ct.read_scan)
        stage = cand.sense(c, ct, _reading(press, 0))
        if chain.result.transitioned:
            name = prev.name
            if name in pending:
                t0, c0, blob, snap, held = pending.pop(name)
                if stage is NEXT_STAGE[name]:
                    entries[name] = StageEntry(name, t0, c0, t - t0, blob, snap, held=held)
                    durations[name] = t - t0
            if stage.name in _STAGE:
                held = block.row(0)
                blob = pickle.dumps(cand, protocol=pickle.HIGHEST_PROTOCOL)
                pending[stage.name] = (t, c, blob, press.snapshot(0), held)
            if stage in (Stage.FAULT, Stage.HALT, Stage.SLUG_RETURN):
                failure = f"{prev.name} → {stage.name} at t = {t:.3f} s (fault code {int(chain.result.fault_code)})"
                break
            if prev is Stage.FR and stage is Stage.IDLE:
                completed = True
        cand.act()
        if trace:
            rows.append(
                (t, int(stage), cand.state.position_m, chain.speed_m_s, chain.target_m_s, cmd.pump_rpm,
                 cmd.valve_mA, float(press.v[0]))
            )
        if completed or (stop_after is not None and stop_after in entries):
            break
        prev = stage
        # the press runs on the last command until this one lands
        advance(ct.write_scan - 1)
        block.set(0, cand)
        c += 1
    for name, e in entries.items():
        nxt = NEXT_STAGE[name].name
        if nxt in durations:
            entries[name] = replace(e, next_duration_s=durations[nxt])
    tr = None
    if trace:
        cols = ("t_s", "stage", "position_m", "speed_m_s", "target_m_s", "pump_rpm", "valve_mA", "v_true")
        arr = np.array(rows, dtype=float).reshape(-1, len(cols))
        tr = {k: arr[:, j] for j, k in enumerate(cols)}
    return ReferenceStroke(entries, durations, completed, failure, tr)


@dataclass
class StageCosts:
    """Per-candidate results of one evaluation (all ``(n,)`` arrays)."""

    cost: np.ndarray
    criterion: np.ndarray
    overshoot: np.ndarray
    saturation: np.ndarray
    finished: np.ndarray
    duration_s: np.ndarray
    next_criterion: np.ndarray
    next_finished: np.ndarray

    def row(self, i: int) -> dict:
        """Candidate ``i`` as plain numbers (for JSON)."""
        return {
            "cost": float(self.cost[i]),
            "criterion": float(self.criterion[i]),
            "overshoot": float(self.overshoot[i]),
            "saturation": float(self.saturation[i]),
            "finished": bool(self.finished[i]),
            "duration_s": float(self.duration_s[i]),
            "next_criterion": float(self.next_criterion[i]) if math.isfinite(self.next_criterion[i]) else None,
            "next_finished": bool(self.next_finished[i]),
        }

    @staticmethod
    def concat(parts: list[StageCosts]) -> StageCosts:
        return StageCosts(*(np.concatenate([getattr(p, f) for p in parts]) for f in StageCosts.__dataclass_fields__))


def _time_limit_s(config: PressConfig, stage: str) -> float:
    return getattr(config.stages.time_limit_s, f"{stage.lower()}_s")


class StageEvaluator:
    """The cost of candidate gains for one stage, from one :class:`StageEntry`, many candidates at once.

    With ``[tuning] handover_weight > 0`` (and a stage after this one), each candidate runs on
    through the next stage with that stage's current gains, and a next stage that goes worse
    than with the current gains of this stage costs::

        cost += handover_weight · J_ref · max(0, J_next / J_next,ref − 1)

    (``J_ref``, ``J_next,ref``: this stage's and the next stage's criterion with the current
    gains, from this entry), so a stage is not bought at the price of a harder start for the
    next one; a candidate whose next stage does not end normally also pays
    ``unfinished_penalty``.

    Parameters
    ----------
    config : PressConfig
        Runtime config; ``config.tuning`` defines the cost and the horizon; the gains of
        ``config.control`` are the current ones.
    plant_config : PlantConfig
        The plant.
    entry : StageEntry
        Where every candidate starts (from :func:`reference_stroke`).
    noise_seed : int
        Sensor noise stream (the one of the reference stroke, so the snapshot continues it).
    plc_config : fbpress.hil_sim.plc.PlcConfig, optional
        Emulated PLC settings.
    timing : str or S7Timing, optional
        How the PLC answers (that of the reference stroke the entry comes from; None: ideal).

    Attributes
    ----------
    horizon_s : float
        Longest time a candidate's stage is simulated.
    next_horizon_s : float or None
        The same for the next stage (None: the next stage is not part of the cost).
    reference : StageCosts
        The current gains' result (one row): the ``J_ref`` and ``J_next,ref`` above.
    evaluations : int
        Candidates evaluated so far (the reference included).
    """

    def __init__(
        self,
        config: PressConfig,
        plant_config: PlantConfig,
        entry: StageEntry,
        *,
        noise_seed: int = 0,
        plc_config: PlcConfig | None = None,
        timing=None,
    ) -> None:
        if entry.stage not in STAGES:
            raise ValueError(f"unknown stage {entry.stage!r}")
        self.config = config
        self.plant_config = plant_config
        self.entry = entry
        self.noise_seed = noise_seed
        self.plc_config = plc_config
        self.timing = timing
        tc = config.tuning
        self.horizon_s = min(_time_limit_s(config, entry.stage), tc.horizon_factor * entry.duration_s)
        nxt = NEXT_STAGE[entry.stage]
        self.next_horizon_s: float | None = None
        if tc.handover_weight > 0.0 and nxt is not Stage.IDLE and entry.next_duration_s is not None:
            self.next_horizon_s = min(_time_limit_s(config, nxt.name), tc.horizon_factor * entry.next_duration_s)
        self.evaluations = 0
        self._press: PressPopulation | None = None
        pid = getattr(config.control, entry.stage)
        self._limits = (pid.output_min, pid.output_max)
        g = pid.gains
        self.reference = self._run(np.array([[g.Kp, g.Ki, g.Kd]]))
        self.evaluations += 1

    def _population(self, n: int) -> PressPopulation:
        if self._press is None or n != self._press.P:
            self._press = PressPopulation(self.plant_config, n, plc_config=self.plc_config, noise_seed=self.noise_seed)
        self._press.load(self.entry.press)
        return self._press

    def evaluate(self, gains: np.ndarray) -> StageCosts:
        """Costs of ``gains`` (``(n, 3)``: Kp, Ki, Kd per row, SI), each from the stage entry.

        Raises
        ------
        ValueError
            If ``gains`` is not ``(n, 3)`` of finite non-negative numbers (the row is named).
        """
        g = np.asarray(gains, dtype=float)
        if g.ndim != 2 or g.shape[1] != 3 or g.shape[0] < 1:
            raise ValueError(f"gains must be an (n, 3) array of (Kp, Ki, Kd), got shape {g.shape}")
        bad = ~(np.isfinite(g).all(axis=1) & (g >= 0.0).all(axis=1))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"gains row {i}: {g[i].tolist()} must be finite and >= 0")
        out = self._run(g)
        self.evaluations += g.shape[0]
        return out

    def _run(self, g: np.ndarray) -> StageCosts:
        n = g.shape[0]
        cfg, tc, stage_name = self.config, self.config.tuning, self.entry.stage
        press = self._population(n)
        tl = timeline_for(cfg, self.timing, seed=self.noise_seed, dt=press.dt, scan_period_s=press.scan_period_s)
        chains: list[_Candidate] = []
        for i in range(n):
            ch: _Candidate = pickle.loads(self.entry.chain)
            ch.chain.use_gains(stage_name, PidGains(Kp=g[i, 0], Ki=g[i, 1], Kd=g[i, 2]))
            chains.append(ch)

        stage = _STAGE[stage_name]
        nxt = NEXT_STAGE[stage_name]
        after = NEXT_STAGE.get(nxt.name)
        follow = self.next_horizon_s is not None
        plateau = chains[0].chain.profile.plateau(stage)
        direction = 1.0 if plateau > 0 else -1.0
        lo, hi = self._limits
        pump_stage = stage_name != "BL"
        criterion = tc.criterion
        t0 = self.entry.t_s
        cycle0 = self.entry.cycle
        dts = press.scan_period_s

        # seg: 0 = in the stage being tuned, 1 = in the next stage, -1 = done; the cost counts by
        # ``counted`` (the segment in force: a cycle's new segment and target count from its answer on)
        seg = np.zeros(n, dtype=np.int8)
        counted = np.full(n, -1, dtype=np.int8)
        finished = np.zeros(n, dtype=bool)  # the stage ended into the next one
        next_finished = np.zeros(n, dtype=bool)  # ... and the next one into the one after it
        t_seg = np.full(n, t0)  # entry time of the current segment
        t_counted = t_seg.copy()
        J = np.zeros(n)
        J2 = np.zeros(n)
        peak = np.full(n, -math.inf)
        sat_cycles = np.zeros(n)
        cycles = np.zeros(n)
        duration = np.full(n, self.horizon_s)
        block = _Blocks(n, self.entry.held)
        new_block = _Blocks(n, self.entry.held)
        target, new_target = np.zeros(n), np.zeros(n)
        horizon = (self.horizon_s, self.next_horizon_s or 0.0)
        acc = {"in0": counted == 0, "in1": counted == 1}

        def advance(to_scan: int) -> None:
            in0, in1 = acc["in0"], acc["in1"]
            args = block.args()
            if not (in0.any() or in1.any()):
                while press.scans < to_scan:
                    press.scan(*args)
                return
            while press.scans < to_scan:
                press.scan(*args)
                v = press.v
                e = target - v
                if criterion == "itae":
                    w = (press.t - t_counted) * np.abs(e) * dts
                elif criterion == "iae":
                    w = np.abs(e) * dts
                else:
                    w = e * e * dts
                J[:] += np.where(in0, w, 0.0)
                J2[:] += np.where(in1, w, 0.0)
                peak[:] = np.where(in0, np.maximum(peak, direction * (v - plateau)), peak)

        c = 0
        while True:
            ct = tl[cycle0 + c]
            t = ct.t_answer
            if c > 0:
                advance(ct.read_scan)
            readings = None
            for i in np.flatnonzero(seg >= 0):
                ch = chains[i]
                k = seg[i]
                if t - t_seg[i] > horizon[k] + 1e-12:  # still in its segment at the horizon: unfinished
                    seg[i] = -1
                    continue
                if c > 0:
                    if readings is None:
                        readings = [_reading(press, j) for j in range(n)]
                    s = ch.sense(cycle0 + c, ct, readings[i])
                    if k == 0 and s is not stage:
                        duration[i] = t - t0
                        finished[i] = s is nxt
                        if not (finished[i] and follow):
                            seg[i] = -1
                            continue
                        seg[i], t_seg[i], k = 1, t, 1
                    elif k == 1 and s is not nxt:
                        next_finished[i] = s is after
                        seg[i] = -1
                        continue
                ch.act()
                if ch.chain.controller_error is not None:  # the controller refused its input: the runtime faults
                    seg[i] = -1
                    continue
                if k == 0:
                    u = ch.cmd.pump_rpm if pump_stage else ch.cmd.valve_mA
                    cycles[i] += 1.0
                    if u <= lo or u >= hi:
                        sat_cycles[i] += 1.0
                new_block.set(i, ch)
                new_target[i] = ch.chain.target_m_s
            # the previous command and target until this cycle's answer, then the new target ...
            advance(ct.act_scan)
            counted[:], t_counted[:], target[:] = seg, t_seg, new_target
            acc["in0"], acc["in1"] = counted == 0, counted == 1
            if not (seg >= 0).any():
                break
            # ... on the previous command until the write lands
            advance(ct.write_scan - 1)
            block.copy_from(new_block)
            c += 1

        overshoot = np.maximum(peak, 0.0) / abs(plateau)
        saturation = np.divide(sat_cycles, cycles, out=np.zeros(n), where=cycles > 0)
        J = np.where(np.isfinite(J), J, math.inf)
        J2 = np.where(np.isfinite(J2), J2, math.inf)
        cost = J * (1.0 + tc.overshoot_weight * overshoot + tc.saturation_weight * saturation)
        cost = cost + np.where(finished, 0.0, tc.unfinished_penalty)
        if follow:
            ref = getattr(self, "reference", None)
            if ref is None:  # the reference run itself: J_next / J_next,ref = 1 by definition
                j_ref, j2_ref = J, np.where(J2 > 0.0, J2, 1.0)
            else:
                j_ref, j2_ref = ref.criterion[0], max(float(ref.next_criterion[0]), 1e-300)
            # One-sided: a next stage worse than with the current gains costs, a better one earns nothing,
            # so the stage's own criterion is minimised without handing a harder start to the next.
            cost = cost + tc.handover_weight * j_ref * np.maximum(J2 / j2_ref - 1.0, 0.0)
            cost = cost + np.where(finished & ~next_finished, tc.unfinished_penalty, 0.0)
        else:
            J2[:] = math.nan
        return StageCosts(cost, J, overshoot, saturation, finished, duration, J2, next_finished)


def stroke_criteria(
    config: PressConfig,
    plant_config: PlantConfig,
    *,
    noise_seed: int = 0,
    plc_config: PlcConfig | None = None,
    timing=None,
) -> dict[str, float | None]:
    """Each stage's criterion ``J`` (``[tuning] criterion``, no penalties) in one whole stroke with ``config``.

    Unlike a tuning run's ``cost_before``/``cost_after`` (both from the same entry state), each
    stage here starts from wherever the config's own earlier stages left the press: this is how
    a config does over a stroke.  A stage the stroke does not complete is ``None``.  ``timing``: as
    :func:`reference_stroke`.
    """
    alone = config.model_copy(update={"tuning": config.tuning.model_copy(update={"handover_weight": 0.0})})
    ref = reference_stroke(alone, plant_config, noise_seed=noise_seed, plc_config=plc_config, timing=timing)
    out: dict[str, float | None] = {}
    for stage in STAGES:
        e = ref.entries.get(stage)
        if e is None:
            out[stage] = None
            continue
        ev = StageEvaluator(alone, plant_config, e, noise_seed=noise_seed, plc_config=plc_config, timing=timing)
        out[stage] = float(ev.reference.criterion[0]) if ev.reference.finished[0] else None
    return out
