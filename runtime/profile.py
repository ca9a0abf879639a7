"""Per-stage slide speed targets with ramps (SI, signed: + up, − down).

Each motion stage has a *plateau* (its nominal speed, what the metrics judge
against), a time-based ramp from the speed at stage entry towards the plateau
(an acceleration limit) and, for FA, FR and SLUG_RETURN, a position-based
deceleration at its end:

* FA rises at 150 mm/s and, over the last 12 mm before ``fa_end_m``, slows at
  constant deceleration to the DT plateau, so FA hands over to DT without a step.
* DT holds 20 mm/s; BL holds 5–10 mm/s (DT→BL is a short time ramp).
* FR descends at −150 mm/s and, over the last 15 mm above ``bdc_m``, slows at
  constant deceleration to a creep speed, which it keeps below ``bdc_m`` until
  the stage machine sees the slide at rest on BDC.  SLUG_RETURN does the same,
  slower.

The target is ``ramp(t)`` limited in magnitude by the deceleration envelope
``sqrt(v_end² + 2·a_d·d)`` (``d`` the distance still to go to the decel end)
whenever the ramp already points in the stage's direction of motion.  It is a
pure function of ``(stage, position, time in stage)``: no state, no allocation
beyond the float it returns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pydantic import BaseModel, ConfigDict, Field, model_validator

from runtime.stages import Stage, StageConfig


class ProfileConfig(BaseModel):
    """Speed profile of one stroke (m, s, m/s, m/s²; + up)."""

    model_config = ConfigDict(extra="forbid")

    fa_speed_m_s: float = Field(0.150, gt=0, le=0.3, description="FA plateau (up)")
    fa_accel_m_s2: float = Field(
        1.5, gt=0, le=10, description="FA ramp from rest; 1.5 m/s² reaches 150 mm/s in 0.1 s (pump limit ≈ 3.4 m/s²)"
    )
    fa_decel_m: float = Field(
        0.012, gt=0, le=0.05, description="FA decelerates to the DT speed over this last distance"
    )
    fa_end_m: float = Field(0.050, gt=0, le=0.2, description="where FA's deceleration ends (= stages.fa_to_dt_m)")
    dt_speed_m_s: float = Field(0.020, gt=0, le=0.1, description="DT plateau (up); FA's deceleration ends at it")
    dt_accel_m_s2: float = Field(0.5, gt=0, le=10, description="DT ramp from the speed at DT entry")
    bl_speed_m_s: float = Field(0.010, ge=0.005, le=0.010, description="BL plateau (up), 5–10 mm/s for fine blanking")
    bl_accel_m_s2: float = Field(0.5, gt=0, le=10, description="BL ramp from the DT speed (20→10 mm/s in 20 ms)")
    fr_speed_m_s: float = Field(-0.150, lt=0, ge=-0.3, description="FR plateau (down)")
    fr_accel_m_s2: float = Field(1.5, gt=0, le=10, description="FR ramp from the BL speed (reverses through zero)")
    fr_decel_m: float = Field(
        0.015, gt=0, le=0.05, description="FR decelerates to the creep speed over this last distance"
    )
    slug_return_speed_m_s: float = Field(
        -0.050, lt=0, ge=-0.3, description="SLUG_RETURN plateau (down); no faster than FR"
    )
    slug_return_accel_m_s2: float = Field(1.0, gt=0, le=10, description="SLUG_RETURN ramp from the DT speed")
    slug_return_decel_m: float = Field(
        0.015, gt=0, le=0.05, description="SLUG_RETURN decelerates to the creep speed over this last distance"
    )
    creep_speed_m_s: float = Field(
        -0.005,
        lt=0,
        ge=-0.02,
        description="landing speed (down) at and below bdc_m, kept until the slide rests on BDC",
    )
    bdc_m: float = Field(0.0, ge=0, le=0.01, description="where FR's and SLUG_RETURN's deceleration ends")

    @model_validator(mode="after")
    def _consistent(self) -> ProfileConfig:
        if not self.dt_speed_m_s < self.fa_speed_m_s:
            raise ValueError(f"dt_speed_m_s ({self.dt_speed_m_s}) must be below fa_speed_m_s ({self.fa_speed_m_s})")
        if not abs(self.slug_return_speed_m_s) <= abs(self.fr_speed_m_s):
            raise ValueError(
                f"slug_return_speed_m_s ({self.slug_return_speed_m_s}) must be no faster than "
                f"fr_speed_m_s ({self.fr_speed_m_s})"
            )
        if not abs(self.creep_speed_m_s) < abs(self.slug_return_speed_m_s):
            raise ValueError(
                f"creep_speed_m_s ({self.creep_speed_m_s}) must be slower than "
                f"slug_return_speed_m_s ({self.slug_return_speed_m_s})"
            )
        if not self.bdc_m < self.fa_end_m - self.fa_decel_m:
            raise ValueError(
                f"fa_end_m - fa_decel_m ({self.fa_end_m - self.fa_decel_m}) must lie above bdc_m ({self.bdc_m})"
            )
        for name in ("fr_decel_m", "slug_return_decel_m"):
            if not self.bdc_m + getattr(self, name) < self.fa_end_m:
                raise ValueError(f"bdc_m + {name} must lie below fa_end_m ({self.fa_end_m})")
        return self


def check_against_stages(profile: ProfileConfig, stages: StageConfig) -> None:
    """Check that the profile's end positions agree with the stage thresholds.

    The lead's composed schema calls this, so that FA's deceleration ends
    where DT begins and the landing creep starts above the landing band.

    Raises
    ------
    ValueError
        Naming the disagreeing keys.
    """
    if not math.isclose(profile.fa_end_m, stages.fa_to_dt_m, abs_tol=1e-9):
        raise ValueError(f"profile.fa_end_m ({profile.fa_end_m}) must equal stages.fa_to_dt_m ({stages.fa_to_dt_m})")
    if not profile.bdc_m <= stages.bdc_m:
        raise ValueError(
            f"profile.bdc_m ({profile.bdc_m}) must not lie above stages.bdc_m ({stages.bdc_m}): "
            "the slide would stop short of the landing band"
        )


@dataclass(frozen=True, slots=True)
class _Seg:
    plateau: float  # signed
    accel: float  # magnitude of the time ramp's slope
    entry: float  # nominal speed at stage entry
    decel_start: float  # position where the envelope takes over (nan: no decel)
    end: float  # position where the decel ends
    end_speed: float  # magnitude at the end
    decel_rate: float  # constant deceleration of the envelope (magnitude)


_STILL = _Seg(0.0, 1.0, 0.0, math.nan, math.nan, 0.0, 0.0)


class SpeedProfile:
    """Speed targets per stage.

    Parameters
    ----------
    config : ProfileConfig
        The profile.

    Examples
    --------
    >>> p = SpeedProfile(ProfileConfig())
    >>> round(p.target(Stage.FA, 0.020, 1.0), 3)
    0.15
    >>> p.plateau(Stage.FR)
    -0.15
    """

    def __init__(self, config: ProfileConfig) -> None:
        c = config
        self.cfg = c

        def seg(plateau: float, accel: float, entry: float, decel: float, end: float, end_speed: float) -> _Seg:
            if decel <= 0:
                return _Seg(plateau, accel, entry, math.nan, math.nan, abs(plateau), 0.0)
            start = end - decel if plateau > 0 else end + decel
            rate = (plateau * plateau - end_speed * end_speed) / (2.0 * decel)
            return _Seg(plateau, accel, entry, start, end, abs(end_speed), rate)

        self._segs: dict[Stage, _Seg] = {s: _STILL for s in Stage}
        self._segs[Stage.FA] = seg(c.fa_speed_m_s, c.fa_accel_m_s2, 0.0, c.fa_decel_m, c.fa_end_m, c.dt_speed_m_s)
        self._segs[Stage.DT] = seg(c.dt_speed_m_s, c.dt_accel_m_s2, c.dt_speed_m_s, 0.0, 0.0, 0.0)
        self._segs[Stage.BL] = seg(c.bl_speed_m_s, c.bl_accel_m_s2, c.dt_speed_m_s, 0.0, 0.0, 0.0)
        self._segs[Stage.FR] = seg(
            c.fr_speed_m_s, c.fr_accel_m_s2, c.bl_speed_m_s, c.fr_decel_m, c.bdc_m, c.creep_speed_m_s
        )
        self._segs[Stage.SLUG_RETURN] = seg(
            c.slug_return_speed_m_s,
            c.slug_return_accel_m_s2,
            c.dt_speed_m_s,
            c.slug_return_decel_m,
            c.bdc_m,
            c.creep_speed_m_s,
        )

    def plateau(self, stage: Stage) -> float:
        """The stage's nominal speed (m/s, signed); 0 outside motion stages."""
        return self._segs[stage].plateau

    def direction(self, stage: Stage) -> int:
        """+1 for stages that move the slide up, −1 down, 0 for stages without motion."""
        p = self._segs[stage].plateau
        return (p > 0) - (p < 0)

    def entry_speed(self, stage: Stage) -> float:
        """Nominal speed at stage entry: the previous stage's speed at its end (m/s)."""
        return self._segs[stage].entry

    def decel_start_m(self, stage: Stage) -> float | None:
        """Position where the stage's position-based deceleration begins, ``None`` if it has none.

        This ends the steady-state window of the stroke metrics: FA 38 mm,
        FR and SLUG_RETURN 15 mm with the defaults; DT and BL hold their
        plateau to the stage's end.
        """
        s = self._segs[stage].decel_start
        return None if math.isnan(s) else s

    def target(
        self, stage: Stage, position_m: float, time_in_stage_s: float, entry_speed_m_s: float | None = None
    ) -> float:
        """Speed target (m/s, signed) for this cycle.

        Parameters
        ----------
        stage : Stage
            Current stage; IDLE, HALT and FAULT give 0.
        position_m : float
            Slide position up from BDC (the deceleration envelope uses it).
        time_in_stage_s : float
            Time since the stage was entered (the ramp uses it; < 0 counts as 0).
        entry_speed_m_s : float, optional
            Speed the ramp starts from; default :meth:`entry_speed` (the
            nominal hand-over speed).  Pass the last target of the previous
            stage for a bumpless start after an unusual hand-over.

        Returns
        -------
        float
            The target speed.
        """
        g = self._segs[stage]
        p = g.plateau
        if p == 0.0:
            return 0.0  # IDLE, HALT, FAULT: no motion, whatever the caller's entry speed
        v0 = g.entry if entry_speed_m_s is None else entry_speed_m_s
        dv = g.accel * (time_in_stage_s if time_in_stage_s > 0.0 else 0.0)
        # move v0 toward the plateau by at most dv
        v = min(v0 + dv, p) if v0 < p else max(v0 - dv, p)
        if g.decel_rate == 0.0 or v * p <= 0.0:
            return v  # no envelope, or the ramp is still reversing through zero
        d = position_m - g.end if p < 0 else g.end - position_m  # distance still to go to the decel end
        env = math.sqrt(g.end_speed * g.end_speed + 2.0 * g.decel_rate * d) if d > 0.0 else g.end_speed
        if abs(v) <= env:
            return v
        return env if p > 0 else -env
