"""The paper's phased PID: the stage eigenvector K_s = [FA, DT, BL, FR] selects the controller.

Shu et al. (2023), §2.3.1: one PID per stage of the stroke, each tuned for its
own plant.  Two actuators share the slide:

* FA, DT, FR drive the servo pump P1 (``pump_rpm``, + lifts the slide), with
  YB1 closed (0 mA).  Feed-forward: the pump speed that delivers the target
  flow into the fast cylinders, ``n = 60·(A_f·v_target + q_leak)/D_p``.
* BL drives the servo valve YB1 (``valve_mA``, 0..40 mA) with the pump at
  0 rpm.  Feed-forward: ``bias + gain·v_target``.

Stage switches happen at cycle boundaries (the stage machine hands over the
active stage each cycle) and are bumpless:

* same actuator (FA → DT, DT → FR, FR → FA): the new controller starts from
  the last command of that actuator;
* actuator change (DT → BL, BL → FR) and start from rest: the new controller
  starts from its own feed-forward — integral zero, derivative primed on the
  current speed, so nothing of the old controller carries over and there is no
  derivative kick; its first output is ``feedforward + Kp·e``
  (``handover="integral_zero"``, the default) or exactly the feed-forward
  (``handover="bumpless"``).  The actuator that is handed off goes to its rest
  value (0 rpm / 0 mA) at once;
* stage ``None`` (not moving): both actuators at rest and every controller reset.

Gains
-----
The defaults are Table 4 of the paper, GA-tuned in AMESim.  The paper gives no
units; its controller output is taken here as **percent of actuator full
scale per m/s of speed error** (and per m, per m/s² for Ki and Kd), so

    K_SI = K_paper × full scale / 100:   × 25 rpm for P1 (2500 rpm),  × 0.4 mA for YB1 (40 mA).

E.g. FA Kp = 555.90 × 25 = 13 897.5 rpm per m/s.  See docs/controllers.md for
how these gains fare on this plant.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol, runtime_checkable

from pydantic import BaseModel, ConfigDict, Field, model_validator

from runtime.pid import Pid, PidConfig, PidGains

__all__ = [
    "PAPER_TABLE4",
    "PUMP_STAGES",
    "STAGES",
    "ActuatorConfig",
    "Outputs",
    "PhasedController",
    "PhasedPidConfig",
    "StageController",
    "paper_gains",
    "stage_vector",
]

STAGES: tuple[str, ...] = ("FA", "DT", "BL", "FR")
"""Stage names, in the order of the eigenvector K_s = [k_FA, k_DT, k_BL, k_FR]."""

PUMP_STAGES = frozenset({"FA", "DT", "FR"})
"""Stages whose actuator is the servo pump P1 (BL uses the servo valve YB1)."""

PAPER_TABLE4: dict[str, tuple[float, float, float]] = {
    "FA": (555.90, 116.21, 29.08),
    "DT": (1673.30, 76.60, 24.32),
    "BL": (1770.90, 0.016, 49.83),
    "FR": (71.47, 0.27, 90.59),
}
"""(Kp, Ki, Kd) per stage as printed in Table 4 of the paper (% of full scale per m/s, per m, per m/s²)."""

_PUMP_MAX_RPM = 2500.0
_PUMP_SLEW_RPM_S = 50_000.0
_VALVE_MAX_MA = 40.0
_VALVE_SLEW_MA_S = 40.0 / 0.030  # the spool's own limit: 0 → 100 % in 30 ms
_DERIVATIVE_FILTER_S = 0.01

_isfinite = math.isfinite


def paper_gains(stage: str, full_scale: float) -> PidGains:
    """Table 4 gains of ``stage`` in SI, for an actuator of the given full scale.

    Parameters
    ----------
    stage : {"FA", "DT", "BL", "FR"}
        Stage name.
    full_scale : float
        Actuator full scale in output units (2500 rpm for P1, 40 mA for YB1).

    Returns
    -------
    PidGains
        ``K_paper × full_scale / 100`` for Kp, Ki and Kd.
    """
    kp, ki, kd = PAPER_TABLE4[stage]
    f = full_scale / 100.0
    return PidGains(Kp=kp * f, Ki=ki * f, Kd=kd * f)


def stage_vector(stage: str | None) -> tuple[bool, bool, bool, bool]:
    """The stage eigenvector K_s = (k_FA, k_DT, k_BL, k_FR) of the paper's Table 2.

    ``None`` (not moving) gives all zeros.  Raises ``ValueError`` for an unknown name.
    """
    if stage is not None and stage not in STAGES:
        raise ValueError(f"unknown stage {stage!r}; expected one of {', '.join(STAGES)} or None")
    return (stage == "FA", stage == "DT", stage == "BL", stage == "FR")


def _pump_pid(stage: str) -> PidConfig:
    return PidConfig(
        gains=paper_gains(stage, _PUMP_MAX_RPM),
        derivative_filter_s=_DERIVATIVE_FILTER_S,
        output_min=-_PUMP_MAX_RPM,
        output_max=_PUMP_MAX_RPM,
        slew_per_s=_PUMP_SLEW_RPM_S,
    )


def _valve_pid() -> PidConfig:
    return PidConfig(
        gains=paper_gains("BL", _VALVE_MAX_MA),
        derivative_filter_s=_DERIVATIVE_FILTER_S,
        output_min=0.0,
        output_max=_VALVE_MAX_MA,
        slew_per_s=_VALVE_SLEW_MA_S,
    )


class ActuatorConfig(BaseModel):
    """The two actuators' ranges and the feed-forward model of each."""

    model_config = ConfigDict(extra="forbid")

    fast_cylinder_area_m2: float = Field(
        0.0245, gt=0.0, allow_inf_nan=False, description="piston area of the fast cylinders A_f (2 × Ø125 mm) [m²]"
    )
    pump_displacement_m3: float = Field(
        100e-6, gt=0.0, allow_inf_nan=False, description="displacement of the servo pump P1 per revolution D_p [m³]"
    )
    pump_max_rpm: float = Field(
        _PUMP_MAX_RPM, gt=0.0, allow_inf_nan=False, description="speed limit of P1, both directions [rpm]"
    )
    pump_leakage_m3_s: float = Field(
        0.0,
        ge=0.0,
        allow_inf_nan=False,
        description="leakage flow of pump and fast cylinders at the holding pressure, added to the feed-forward "
        "in FA/DT/FR [m³/s]; 0 = ignored",
    )
    valve_max_mA: float = Field(
        _VALVE_MAX_MA, gt=0.0, allow_inf_nan=False, description="full-scale current of the servo valve YB1 [mA]"
    )
    valve_bias_mA: float = Field(
        12.8,
        ge=0.0,
        allow_inf_nan=False,
        description="YB1 feed-forward current at zero target speed [mA] (≈ 10 mm/s blanking at 12.8 mA)",
    )
    valve_ff_mA_per_m_s: float = Field(
        0.0,
        ge=0.0,
        allow_inf_nan=False,
        description="YB1 feed-forward gain on the target speed [mA per m/s]; 0 = bias only",
    )

    @model_validator(mode="after")
    def _bias_in_range(self) -> ActuatorConfig:
        if self.valve_bias_mA > self.valve_max_mA:
            raise ValueError(f"valve_bias_mA ({self.valve_bias_mA}) must not exceed valve_max_mA ({self.valve_max_mA})")
        return self


class PhasedPidConfig(BaseModel):
    """One PID per stage plus the actuator model.

    Defaults: the paper's Table 4 gains scaled to SI (``paper_gains``: × 25 rpm
    per paper unit for P1 in FA/DT/FR, × 0.4 mA for YB1 in BL), derivative
    filter 10 ms, back-calculation anti-windup with Tt = sqrt(Kd/Ki), output
    limits ±2500 rpm (P1) and 0..40 mA (YB1), slew limits 50 000 rpm/s (P1)
    and 1333 mA/s (YB1: the spool opens 0 → 100 % in 30 ms).
    """

    model_config = ConfigDict(extra="forbid")

    FA: PidConfig = Field(default_factory=lambda: _pump_pid("FA"), description="fast approach: P1 speed [rpm]")
    DT: PidConfig = Field(default_factory=lambda: _pump_pid("DT"), description="detection: P1 speed [rpm]")
    BL: PidConfig = Field(default_factory=_valve_pid, description="blanking: YB1 current [mA]")
    FR: PidConfig = Field(default_factory=lambda: _pump_pid("FR"), description="fast return: P1 speed [rpm]")
    actuators: ActuatorConfig = Field(default_factory=ActuatorConfig, description="actuator ranges, feed-forward")
    handover: Literal["integral_zero", "bumpless"] = Field(
        "integral_zero",
        description="start of the new controller on an actuator change or a start from rest: 'integral_zero' = "
        "feed-forward + Kp·e with zero integral; 'bumpless' = exactly the feed-forward (the integral is preloaded "
        "with −Kp·e, which stays as an offset when Ki is small: Table 4's BL and FR)",
    )

    @model_validator(mode="after")
    def _limits_within_actuators(self) -> PhasedPidConfig:
        a = self.actuators
        for stage in ("FA", "DT", "FR"):
            c: PidConfig = getattr(self, stage)
            if c.output_min < -a.pump_max_rpm or c.output_max > a.pump_max_rpm:
                raise ValueError(
                    f"{stage}.output_min/output_max ({c.output_min}, {c.output_max}) must lie within "
                    f"±actuators.pump_max_rpm ({a.pump_max_rpm})"
                )
        if self.BL.output_min < 0.0 or self.BL.output_max > a.valve_max_mA:
            raise ValueError(
                f"BL.output_min/output_max ({self.BL.output_min}, {self.BL.output_max}) must lie within "
                f"0..actuators.valve_max_mA ({a.valve_max_mA})"
            )
        return self


@runtime_checkable
class StageController(Protocol):
    """What a per-stage controller offers (:class:`runtime.pid.Pid` is one; so is the fuzzy-adaptive PID)."""

    def reset(self, output: float, setpoint: float, measurement: float) -> None:
        """Bumpless restart: the next ``update(setpoint, measurement, dt, feedforward=f)`` returns ``output + f``."""
        ...

    def update(self, setpoint: float, measurement: float, dt: float, feedforward: float) -> float:
        """One cycle: return the limited actuator command (feed-forward included)."""
        ...


@dataclass(slots=True)
class Outputs:
    """Actuator commands of one cycle (reused every cycle: copy it to keep it)."""

    pump_rpm: float = 0.0
    valve_mA: float = 0.0


class PhasedController:
    """Phased PID: per-stage controllers, feed-forward and bumpless hand-over.

    Parameters
    ----------
    config : PhasedPidConfig
        The four stage PIDs and the actuator model.
    bl_controller : StageController, optional
        Replaces the BL PID (the fuzzy-adaptive PID is dropped in here).

    Attributes
    ----------
    controllers : dict[str, StageController]
        The controller of each stage.
    outputs : Outputs
        The last commands (the object :meth:`update` returns).
    feedforward : float
        The feed-forward of the last cycle, in the active actuator's unit.
    """

    __slots__ = (
        "_a_f",
        "_bumpless",
        "_dirty",
        "_leak",
        "_rpm_per_m3_s",
        "_stage",
        "_valve_bias",
        "_valve_gain",
        "config",
        "controllers",
        "feedforward",
        "outputs",
    )

    def __init__(self, config: PhasedPidConfig, bl_controller: StageController | None = None) -> None:
        self.config = config
        self.controllers: dict[str, StageController] = {
            "FA": Pid(config.FA),
            "DT": Pid(config.DT),
            "BL": bl_controller if bl_controller is not None else Pid(config.BL),
            "FR": Pid(config.FR),
        }
        a = config.actuators
        self._a_f = a.fast_cylinder_area_m2
        self._leak = a.pump_leakage_m3_s
        self._rpm_per_m3_s = 60.0 / a.pump_displacement_m3
        self._valve_bias = a.valve_bias_mA
        self._valve_gain = a.valve_ff_mA_per_m_s
        self._bumpless = config.handover == "bumpless"
        self._stage: str | None = None
        self.outputs = Outputs()
        self.feedforward = 0.0
        self._dirty = True
        self.safe()

    @property
    def stage(self) -> str | None:
        """The stage of the last cycle (None = at rest)."""
        return self._stage

    def feedforward_for(self, stage: str, target_m_s: float) -> float:
        """Feed-forward command of ``stage`` for a target speed (rpm for FA/DT/FR, mA for BL)."""
        if stage == "BL":
            return self._valve_bias + self._valve_gain * target_m_s
        return self._rpm_per_m3_s * (self._a_f * target_m_s + self._leak)

    def update(self, stage: str | None, target_m_s: float, speed_m_s: float, dt: float) -> Outputs:
        """One control cycle.

        Parameters
        ----------
        stage : {"FA", "DT", "BL", "FR"} or None
            Active stage from the stage machine; None = not moving.
        target_m_s : float
            Target slide speed (+ up) [m/s].
        speed_m_s : float
            Estimated slide speed [m/s].
        dt : float
            Measured period since the previous cycle [s].

        Returns
        -------
        Outputs
            The commands (the same object every cycle).

        Raises
        ------
        ValueError
            Unknown stage, ``dt <= 0`` or a non-finite input; nothing is
            changed (the loop then faults and calls :meth:`safe`).
        """
        if stage is None:
            return self.safe()
        ctl = self.controllers.get(stage)
        if ctl is None:
            raise ValueError(f"unknown stage {stage!r}; expected one of {', '.join(STAGES)} or None")
        if not (dt > 0.0 and dt < math.inf):
            raise ValueError(f"PhasedController.update: dt must be finite and > 0, got {dt!r}")
        if not (_isfinite(target_m_s) and _isfinite(speed_m_s)):
            raise ValueError(
                f"PhasedController.update: target_m_s and speed_m_s must be finite, got {target_m_s!r}, {speed_m_s!r}"
            )
        out = self.outputs
        pump = stage != "BL"
        ff = self.feedforward_for(stage, target_m_s)
        prev = self._stage
        self._dirty = True  # from here on a controller may have changed
        if stage != prev:
            if prev is not None and (prev != "BL") == pump:
                # same actuator: continue from its last command
                ctl.reset((out.pump_rpm if pump else out.valve_mA) - ff, target_m_s, speed_m_s)
            elif self._bumpless:
                # actuator change (or start): exactly the feed-forward
                ctl.reset(0.0, target_m_s, speed_m_s)
            else:
                # actuator change (or start): feed-forward + Kp·e, zero integral (reset at e = 0)
                ctl.reset(0.0, speed_m_s, speed_m_s)
        u = ctl.update(target_m_s, speed_m_s, dt, ff)
        # committed only once the controller has produced a value
        self._stage = stage
        self.feedforward = ff
        if pump:
            out.pump_rpm = u
            out.valve_mA = 0.0
        else:
            out.valve_mA = u
            out.pump_rpm = 0.0
        return out

    def safe(self) -> Outputs:
        """Both actuators at rest (0 rpm, 0 mA), every controller reset, stage None.

        Cheap when called every cycle at rest: the controllers are reset only
        if an update ran since the last call.
        """
        if self._dirty:
            for ctl in self.controllers.values():
                ctl.reset(0.0, 0.0, 0.0)
            self._dirty = False
        self._stage = None
        self.feedforward = 0.0
        self.outputs.pump_rpm = 0.0
        self.outputs.valve_mA = 0.0
        return self.outputs
