"""Per-cycle supervision: is the data fit to control a press with?

The supervisor never commands anything: it turns a cycle's data and timing
into a :class:`fbpress.runtime.faults.FaultCode` (``NONE`` when healthy).  The loop
acts on the code — safe outputs at once, FAULT in the stage machine.  Checks
are cheap float comparisons; no allocation.
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field, model_validator

from fbpress.runtime.faults import FaultCode
from fbpress.runtime.plc.hardware import PressState
from fbpress.runtime.stroke.motion import PerStage, TonnageConfig


class SupervisionConfig(BaseModel):
    """Plausibility and timing limits (SI units)."""

    model_config = ConfigDict(extra="forbid")

    stale_cycles: int = Field(
        5, ge=2, le=1000,
        description="plc_heartbeat unchanged for this many consecutive cycles -> STALE_DATA "
        "(the PLC scans at 1 ms, so a healthy heartbeat moves every cycle at <= 1000 Hz)",
    )
    position_min_m: float = Field(-0.003, description="lowest plausible slide position (BDC is 0)")
    position_max_m: float = Field(0.110, description="highest plausible slide position (stroke 100 mm + margin)")
    max_speed_m_s: float = Field(0.6, gt=0, description="estimated |speed| above this is implausible")
    step_margin_m: float = Field(
        0.0015, gt=0,
        description="a position step larger than max_speed_m_s*dt + this margin is a spike, not motion",
    )
    pressure_min_Pa: float = Field(-2e5, description="lowest plausible gauge pressure")
    pressure_max_Pa: float = Field(400e5, description="highest plausible gauge pressure")
    overrun_cycles: int = Field(
        10, ge=1, le=1000,
        description="this many consecutive deadlines missed (a cycle n periods late misses n) -> DEADLINE_OVERRUN",
    )
    stuck_samples: int = Field(
        40, ge=5, le=10000,
        description="position bit-identical for this many consecutive samples (every PLC sample the ring brings, "
        "1 ms apart, whatever the loop's rate) while motion is commanded -> SENSOR_STUCK (the BTL7 noise and "
        "1 um resolution make an exactly repeated value implausible in motion)",
    )
    stuck_min_speed_m_s: float = Field(0.004, gt=0, description="'motion commanded' means |target| at least this")
    # motion supervision (runtime/stroke/motion.py); the defaults' basis: docs/reliability.md ("Motion supervision")
    following_band_m_s: PerStage = Field(
        default_factory=lambda: PerStage(FA=0.05, DT=0.01, BL=0.006, FR=0.1, SLUG_RETURN=0.04),
        description="per stage: |target - estimate| beyond this for following_time_s -> FOLLOWING_ERROR [m/s]",
    )
    following_time_s: PerStage = Field(
        default_factory=lambda: PerStage(FA=0.1, DT=0.1, BL=0.25, FR=0.1, SLUG_RETURN=0.1),
        description="per stage: how long the following error must last [s]",
    )
    overspeed_m_s: PerStage = Field(
        default_factory=lambda: PerStage(FA=0.22, DT=0.05, BL=0.1, FR=0.4, SLUG_RETURN=0.2),
        description="per stage: |estimate| beyond this -> OVERSPEED, at once [m/s] (max_speed_m_s is the sensor's "
        "plausibility, these the profile's)",
    )
    wrong_direction_dead_band_m_s: float = Field(
        0.02, gt=0, le=0.5,
        description="the estimate against the target's sign by more than this (and |target| at least this) counts "
        "as the wrong direction [m/s]",
    )
    wrong_direction_time_s: float = Field(
        0.05, gt=0, le=2.0, description="how long the wrong direction must last -> WRONG_DIRECTION [s]"
    )
    tonnage: TonnageConfig = Field(
        default_factory=TonnageConfig,
        description="main ram force (p_main x control.actuators.main_cylinder_area_m2) against the part's -> TONNAGE",
    )

    @model_validator(mode="after")
    def _ordered(self) -> SupervisionConfig:
        if self.position_min_m >= self.position_max_m:
            raise ValueError("position_min_m must be below position_max_m")
        if self.pressure_min_Pa >= self.pressure_max_Pa:
            raise ValueError("pressure_min_Pa must be below pressure_max_Pa")
        return self


class Supervisor:
    """Stateful checks across cycles (heartbeat, steps, stuck values, overruns)."""

    def __init__(self, config: SupervisionConfig) -> None:
        self.cfg = config
        self.reset()

    def reset(self) -> None:
        """Forget history (after a reconnect the first sample is a new start)."""
        self._last_hb: int | None = None
        self._hb_same = 0
        self._last_pos: float | None = None
        self._pos_same = 0
        self._late_run = 0

    def check_data(self, s: PressState, speed_m_s: float, target_m_s: float, dt: float) -> FaultCode:
        """Plausibility of one cycle's data.

        Parameters
        ----------
        s : PressState
            This cycle's PLC data (SI).
        speed_m_s : float
            The estimator's speed after this sample.
        target_m_s : float
            The speed being commanded (for the stuck-sensor check).
        dt : float
            Time since the previous sample (on the PLC's clock when the loop
            has it): the position step is judged over it.
        """
        c = self.cfg
        if self._last_hb is not None and s.plc_heartbeat == self._last_hb:
            self._hb_same += 1
            if self._hb_same >= c.stale_cycles - 1:
                return FaultCode.STALE_DATA
        else:
            self._hb_same = 0
        self._last_hb = s.plc_heartbeat

        x = s.position_m
        if not math.isfinite(x):
            return FaultCode.POSITION_NAN
        for p in (s.main_pressure_Pa, s.fast_pressure_Pa, s.supply_pressure_Pa):
            if not (c.pressure_min_Pa <= p <= c.pressure_max_Pa):  # also catches NaN
                return FaultCode.PRESSURE_RANGE
        if self._hb_same == 0 or x != self._last_pos:  # a new sample (a repeated one was judged when it came)
            code = self.check_sample(x, dt, target_m_s)  # range, step, stuck
            if code:
                return code
        if not math.isfinite(speed_m_s) or abs(speed_m_s) > c.max_speed_m_s:
            return FaultCode.SPEED_IMPLAUSIBLE
        return FaultCode.NONE

    def check_sample(self, x: float, dt: float, target_m_s: float) -> FaultCode:
        """Plausibility of one finite position sample: its range, its step, a stuck sensor.

        Called for every sample the estimator takes (the PLC's ring brings those between two
        reads), so a spike or a frozen value between reads is judged at the PLC's 1 ms sampling,
        whatever the loop's rate.

        Parameters
        ----------
        x : float
            The sample [m].
        dt : float
            Time since the previous sample [s]: the step is judged over it.
        target_m_s : float
            The speed being commanded (for the stuck-sensor check).
        """
        c = self.cfg
        if x < c.position_min_m or x > c.position_max_m:
            return FaultCode.POSITION_RANGE
        last = self._last_pos
        self._last_pos = x
        if last is not None:
            if abs(x - last) > c.max_speed_m_s * dt + c.step_margin_m:
                return FaultCode.SPEED_IMPLAUSIBLE
            if x == last and abs(target_m_s) >= c.stuck_min_speed_m_s:
                self._pos_same += 1
                if self._pos_same >= c.stuck_samples:
                    return FaultCode.SENSOR_STUCK
            else:
                self._pos_same = 0
        return FaultCode.NONE

    def check_timing(self, lateness_s: float, period_s: float) -> FaultCode:
        """``lateness_s``: how late this cycle started against its absolute deadline.

        A cycle that starts ``n`` whole periods late has missed ``n``
        deadlines in a row: one 30 ms stall at 500 Hz counts as 15 overruns.
        """
        if lateness_s > period_s:
            self._late_run += int(lateness_s / period_s)
            if self._late_run >= self.cfg.overrun_cycles:
                return FaultCode.DEADLINE_OVERRUN
        else:
            self._late_run = 0
        return FaultCode.NONE
