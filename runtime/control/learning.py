"""Stroke-to-stroke iterative learning control: a position-indexed feed-forward table per stage.

Tool contact, the source's switches, breakthrough and ejection recur at the same slide position
every stroke, and so does most of the speed error they cause; a table indexed by position can
learn them.  After every completed stroke a first-order ILC update with a Q-filter; a guard
reverts, slows and finally freezes a stage that learning makes worse; frozen on faults, reset on
every config change.  Update law, guard and defaults: docs/beyond-paper.md ("Iterative learning").
Per cycle a look-up and an interpolation, no allocation; the update runs once per stroke, at IDLE.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

__all__ = ["LearningConfig", "StageTable", "StrokeLearning", "build_learning"]

StageName = Literal["FA", "DT", "BL", "FR"]


class LearningConfig(BaseModel):
    """Stroke-to-stroke iterative learning of a position-indexed feed-forward."""

    model_config = ConfigDict(extra="forbid")

    enabled: bool = Field(False, description="learn a position-indexed feed-forward per stage from stroke to stroke")
    stages: list[StageName] = Field(
        default_factory=lambda: ["FA", "BL", "FR"],
        description="stages that learn (the others get no table); DT is left out by default: its error is at the "
        "estimator's noise level (0.26 mm/s rms on the bench) and learning from noise only adds noise",
    )
    bin_s: float = Field(
        0.004,
        gt=0.0,
        le=0.1,
        allow_inf_nan=False,
        description="bin length, as the time the slide needs to cross a bin at the stage's plateau speed [s] "
        "(4 ms: BL 0.04 mm, FA/FR 0.6 mm)",
    )
    @field_validator("lead_s")
    @classmethod
    def _leads_in_range(cls, v: dict[str, float]) -> dict[str, float]:
        for k, x in v.items():
            if not (math.isfinite(x) and 0.0 <= x <= 0.1):
                raise ValueError(f"lead_s.{k}: must be within 0..0.1 s, got {x}")
        return v

    @field_validator("q_bins")
    @classmethod
    def _q_in_range(cls, v: dict[str, int]) -> dict[str, int]:
        for k, x in v.items():
            if not 0 <= x <= 50:
                raise ValueError(f"q_bins.{k}: must be within 0..50, got {x}")
        return v

    gain: float = Field(
        0.5, gt=0.0, le=1.0, allow_inf_nan=False, description="learning gain γ: share of the error corrected per stroke"
    )
    lead_s: dict[StageName, float] = Field(
        default_factory=lambda: {"FA": 0.016, "DT": 0.016, "BL": 0.016, "FR": 0.028},
        description="per stage: the error seen this long after a command is attributed to the command's bin [s] "
        "(the loop's delay: actuator and estimator lag; FR's includes the fast oil column's ≈ 10 Hz); 0..0.1; the "
        "PLC link's write and read delays, measured at start, are added",
    )
    q_bins: dict[StageName, int] = Field(
        default_factory=lambda: {"FA": 3, "DT": 3, "BL": 3, "FR": 2},
        description="per stage: Q-filter, a zero-phase moving average over ±q_bins bins (0..50; ±3 bins = ±12 ms "
        "at the plateau; FR's 2 keeps the ejection pulse's edges: chosen by a sweep on the bundled plant, "
        "docs/beyond-paper.md)",
    )
    forgetting: float = Field(
        0.02, ge=0.0, lt=1.0, allow_inf_nan=False, description="forgetting φ per stroke (what is not confirmed fades)"
    )
    limit_fraction: float = Field(
        0.25,
        gt=0.0,
        le=1.0,
        allow_inf_nan=False,
        description="bound of the learnt feed-forward, as a share of the actuator's full scale (pump_max_rpm, "
        "valve_max_mA)",
    )
    error_clip_m_s: float = Field(
        0.05,
        gt=0.0,
        allow_inf_nan=False,
        description="speed-error samples are clipped to ±this before learning [m/s] (a noise burst cannot teach "
        "much)",
    )
    max_reverts: int = Field(
        3, ge=1, le=100, description="guard reverts after which a stage's table is frozen (until a reset)"
    )
    guard_ratio: float = Field(
        1.10,
        ge=1.0,
        allow_inf_nan=False,
        description="a stroke whose rms error in a stage exceeds this × the plain controller's (the first stroke "
        "after a reset) puts that stage's table back to the last one that was not worse",
    )


class StageTable:
    """One stage's table: bins over ``[lo_m, hi_m]``, the learnt feed-forward and the stroke's accumulators.

    Parameters
    ----------
    lo_m, hi_m : float
        Position range [m] (positions outside use the edge bins).
    bin_m : float
        Bin width [m].
    gain_per_m_s : float
        The feed-forward's gain ``K_s`` (actuator unit per m/s).
    limit : float
        Bound of the learnt feed-forward (actuator unit).
    """

    __slots__ = (
        "_count",
        "_sse",
        "_sum",
        "bin_m",
        "frozen",
        "gain_per_m_s",
        "gain_scale",
        "good",
        "hi_m",
        "lag",
        "limit",
        "lo_m",
        "n",
        "n_samples",
        "reference_rms",
        "reverts",
        "u",
    )

    def __init__(self, lo_m: float, hi_m: float, bin_m: float, gain_per_m_s: float, limit: float) -> None:
        if not (hi_m > lo_m and bin_m > 0.0):
            raise ValueError(f"StageTable: need hi_m > lo_m and bin_m > 0, got {lo_m}, {hi_m}, {bin_m}")
        self.lo_m, self.hi_m, self.bin_m = lo_m, hi_m, bin_m
        self.n = max(2, math.ceil((hi_m - lo_m) / bin_m))
        self.gain_per_m_s = gain_per_m_s
        self.limit = limit
        self.u: list[float] = [0.0] * self.n
        self.good: list[float] = [0.0] * self.n
        self.reference_rms: float | None = None
        self.lag = 1
        self.gain_scale = 1.0
        self.reverts = 0
        self.frozen = False
        self.clear_stroke()

    def clear_stroke(self) -> None:
        """Drop this stroke's accumulators."""
        self._sum = [0.0] * self.n
        self._count = [0] * self.n
        self._sse = 0.0
        self.n_samples = 0

    def bin_of(self, x: float) -> int:
        """Index of the bin holding position ``x`` (edge bins outside the range)."""
        j = int((x - self.lo_m) / self.bin_m)
        return 0 if j < 0 else (self.n - 1 if j >= self.n else j)

    def value(self, x: float) -> float:
        """The learnt feed-forward at ``x``: linear between bin centres, flat beyond the edge centres."""
        f = (x - self.lo_m) / self.bin_m - 0.5
        if f <= 0.0:
            return self.u[0]
        i = int(f)
        if i >= self.n - 1:
            return self.u[-1]
        w = f - i
        return self.u[i] + w * (self.u[i + 1] - self.u[i])

    def add(self, j: int, e: float) -> None:
        """Accumulate one (clipped) error sample for bin ``j``."""
        self._sum[j] += e
        self._count[j] += 1

    def add_rms(self, e: float) -> None:
        """Accumulate one (unclipped) error sample for the stroke's rms."""
        self._sse += e * e
        self.n_samples += 1

    @property
    def stroke_rms(self) -> float:
        """Rms error [m/s] of this stroke's samples so far (NaN without samples)."""
        return math.sqrt(self._sse / self.n_samples) if self.n_samples else math.nan

    def learn(self, gain: float, forgetting: float, q_bins: int) -> None:
        """One ILC update from this stroke's accumulators (see the module docstring)."""
        count = np.asarray(self._count, dtype=float)
        seen = count > 0
        e = np.divide(np.asarray(self._sum), count, out=np.zeros(self.n), where=seen)
        u = (1.0 - forgetting) * np.asarray(self.u)
        u[seen] += gain * self.gain_per_m_s * e[seen]
        if q_bins > 0:
            k = 2 * q_bins + 1
            # zero-phase moving average; the edges are padded with their own value
            padded = np.concatenate([np.full(q_bins, u[0]), u, np.full(q_bins, u[-1])])
            u = np.convolve(padded, np.ones(k) / k, mode="valid")
        np.clip(u, -self.limit, self.limit, out=u)
        self.u = u.tolist()

    @property
    def is_zero(self) -> bool:
        """Whether nothing has been learnt (or all of it was reset)."""
        return not any(self.u)


class StrokeLearning:
    """The per-stage tables, the loop-delay attribution and the once-per-stroke update.

    Parameters
    ----------
    config : LearningConfig
        Gains, bins, bounds, guard.
    ranges_m : dict of str to (float, float)
        Position range of each stage's table [m].
    plateaus_m_s : dict of str to float
        Plateau speed of each stage (sets the bin width, ``|plateau|·bin_s``).
    gains_per_m_s : dict of str to float
        The feed-forward's gain per stage (actuator unit per m/s).
    limits : dict of str to float
        Full scale of each stage's actuator (rpm or mA).
    period_s : float
        Loop period (converts ``lead_s`` to cycles).
    link_delay_s : float
        The PLC link's share of the delay from a command to the error it causes, added to ``lead_s``:
        the write's typical delay plus the read's (the sample's age when it arrives); 0 on a fast link.

    Attributes
    ----------
    tables : dict[str, StageTable]
        One per learning stage.
    strokes_learnt, strokes_rejected, reverts : int
        Completed strokes learnt from; strokes not learnt from (fault); guard reverts.
    last_rms : dict[str, float]
        Rms speed error per stage of the last completed stroke [m/s].
    """

    def __init__(
        self,
        config: LearningConfig,
        ranges_m: dict[str, tuple[float, float]],
        plateaus_m_s: dict[str, float],
        gains_per_m_s: dict[str, float],
        limits: dict[str, float],
        period_s: float,
        link_delay_s: float = 0.0,
    ) -> None:
        self.config = config
        self.tables: dict[str, StageTable] = {}
        for s in dict.fromkeys(config.stages):
            lo, hi = ranges_m[s]
            bin_m = max(abs(plateaus_m_s[s]) * config.bin_s, 1e-6)
            self.tables[s] = StageTable(lo, hi, bin_m, gains_per_m_s[s], config.limit_fraction * limits[s])
        for s, t in self.tables.items():
            # a command acts on the next sample at the earliest: at least one cycle; over a slow link its
            # effect is seen a write's delay later, in a sample a read's delay old
            t.lag = max(1, round((config.lead_s.get(s, 0.016) + link_delay_s) / period_s))
        # delay line of the last commands: their table (None where no learning stage commanded) and bin, in two
        # lists so that a cycle stores, not allocates; long enough for the longest lag, a stage reads the slot
        # its own lag back
        n = max((t.lag for t in self.tables.values()), default=1) + 1
        self._line: list[StageTable | None] = [None] * n
        self._bins: list[int] = [0] * n
        self._pos = 0
        self._clip = config.error_clip_m_s
        self.strokes_learnt = 0
        self.strokes_rejected = 0
        self.reverts = 0
        self.last_rms: dict[str, float] = {}

    def step(self, stage: str, position_m: float, error_m_s: float) -> float:
        """One cycle in a motion stage: attribute ``error_m_s`` and return the feed-forward at ``position_m``.

        ``error_m_s`` is ``target − estimated speed`` of this cycle; the
        returned value (actuator unit) is what this cycle adds to the
        feed-forward (0 for a stage without a table).
        """
        table = self.tables.get(stage)
        line, i = self._line, self._pos
        if table is None:
            line[i] = None
            self._pos = (i + 1) % len(line)
            return 0.0
        # the command of this stage's lag cycles ago (None or another stage's: nothing to attribute)
        k = (i - table.lag) % len(line)
        if line[k] is table:
            c = self._clip
            table.add(self._bins[k], c if error_m_s > c else (-c if error_m_s < -c else error_m_s))
        table.add_rms(error_m_s)
        line[i] = table
        self._bins[i] = table.bin_of(position_m)
        self._pos = (i + 1) % len(line)
        return table.value(position_m)

    def idle(self) -> None:
        """A cycle outside the motion stages: the delay line empties."""
        self._line[self._pos] = None
        self._pos = (self._pos + 1) % len(self._line)

    def summary(self) -> dict:
        """What an operator log line says after a stroke: counters, and per stage rms, gain scale, frozen."""
        return {
            "strokes_learnt": self.strokes_learnt,
            "strokes_rejected": self.strokes_rejected,
            "reverts": self.reverts,
            "stages": {
                name: {
                    "rms_mm_s": None if math.isnan(self.last_rms.get(name, math.nan)) else round(
                        1e3 * self.last_rms[name], 3
                    ),
                    "reference_rms_mm_s": None if t.reference_rms is None else round(1e3 * t.reference_rms, 3),
                    "gain_scale": t.gain_scale,
                    "frozen": t.frozen,
                    "max_abs": round(max(abs(v) for v in t.u), 3),
                }
                for name, t in self.tables.items()
            },
        }

    def end_stroke(self, completed: bool) -> None:
        """Learn from the stroke that just ended (``completed``), or drop it (a fault: frozen)."""
        cfg = self.config
        self._line = [None] * len(self._line)
        if not completed:
            self.strokes_rejected += 1
            for t in self.tables.values():
                t.clear_stroke()
            return
        for name, t in self.tables.items():
            rms = t.stroke_rms
            self.last_rms[name] = rms
            if not t.n_samples:
                t.clear_stroke()
                continue
            if t.reference_rms is None:
                if t.is_zero:
                    t.reference_rms = rms
            elif rms > cfg.guard_ratio * t.reference_rms and not t.is_zero:
                # learning made this stage worse than the plain controller: back to the last table that was not,
                # and learn more cautiously (or not at all) from here on
                t.u = list(t.good)
                t.reverts += 1
                t.gain_scale *= 0.5
                t.frozen = t.reverts >= cfg.max_reverts
                self.reverts += 1
                t.clear_stroke()
                continue
            t.good = list(t.u)
            if not t.frozen:
                t.learn(cfg.gain * t.gain_scale, cfg.forgetting, cfg.q_bins.get(name, 3))
            t.clear_stroke()
        self.strokes_learnt += 1

    def reset(self) -> None:
        """Forget everything (tables, reference, accumulators)."""
        for t in self.tables.values():
            t.u = [0.0] * t.n
            t.good = [0.0] * t.n
            t.reference_rms = None
            t.gain_scale = 1.0
            t.reverts = 0
            t.frozen = False
            t.clear_stroke()
        self._line = [None] * len(self._line)


def build_learning(
    config, stages, profile, actuators, period_s: float, link_delay_s: float = 0.0
) -> StrokeLearning | None:
    """The :class:`StrokeLearning` of a runtime config, or None when learning is off.

    Parameters
    ----------
    config : LearningConfig
    stages : fbpress.runtime.stroke.stages.StageConfig
        Stage positions: FA ``[0, fa_to_dt_m]``, DT ``[fa_to_dt_m, dt_to_bl_m]``,
        BL ``[dt_to_bl_m, bl_to_fr_m]``, FR ``[0, bl_to_fr_m]``.
    profile : fbpress.runtime.stroke.profile.SpeedProfile
        Plateau speeds (bin widths).
    actuators : fbpress.runtime.control.phased.ActuatorConfig
        Feed-forward gains and full scales.
    period_s : float
        Loop period.
    link_delay_s : float
        The link's share of the command-to-error delay (:class:`StrokeLearning`).
    """
    from fbpress.runtime.stroke.stages import Stage

    if not config.enabled:
        return None
    pump_gain = 60.0 * actuators.fast_cylinder_area_m2 / actuators.pump_displacement_m3
    ranges = {
        "FA": (0.0, stages.fa_to_dt_m),
        "DT": (stages.fa_to_dt_m, stages.dt_to_bl_m),
        "BL": (stages.dt_to_bl_m, stages.bl_to_fr_m),
        "FR": (0.0, stages.bl_to_fr_m),
    }
    plateaus = {s: profile.plateau(Stage[s]) for s in ranges}
    gains = {"FA": pump_gain, "DT": pump_gain, "BL": actuators.valve_ff_mA_per_m_s, "FR": pump_gain}
    limits = {"FA": actuators.pump_max_rpm, "DT": actuators.pump_max_rpm, "BL": actuators.valve_max_mA,
              "FR": actuators.pump_max_rpm}
    return StrokeLearning(config, ranges, plateaus, gains, limits, period_s, link_delay_s)
