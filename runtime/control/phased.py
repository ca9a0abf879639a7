"""The paper's phased PID: the stage eigenvector K_s = [FA, DT, BL, FR] selects the controller.

One PID per stage on top of a feed-forward (Shu et al. 2023, §2.3.1): FA, DT and FR drive the
servo pump P1 (``pump_rpm``), BL the servo valve YB1 (``valve_mA``). Switchable pressure terms
read the cycle's measured pressures (``state``); stage switches happen at cycle boundaries and
are bumpless. The shipped PI gains are this plant's; the paper's Table 4 is :data:`PAPER_TABLE4`
and :func:`table4_config`. Feed-forwards, hand-over rules and gains: ``docs/controllers.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol, runtime_checkable

import structlog
from pydantic import BaseModel, ConfigDict, Field, model_validator

from fbpress.runtime.control.learning import StrokeLearning
from fbpress.runtime.control.pid import Pid, PidConfig, PidGains
from fbpress.runtime.control.pressure_terms import (
    CompressionFeedforward,
    CompressionFeedforwardConfig,
    PreloadConfig,
    PressureFeedback,
    PressureFeedbackConfig,
)
from fbpress.runtime.control.pump_hold import PumpHold, PumpHoldConfig
from fbpress.runtime.control.supply_compensation import SupplyCompensation, SupplyCompensationConfig
from fbpress.runtime.stroke.stages import CONTROL_STAGES, Stage

__all__ = [
    "PAPER_TABLE4",
    "PUMP_STAGES",
    "STAGES",
    "ActuatorConfig",
    "Outputs",
    "PhasedController",
    "PhasedPidConfig",
    "PressureState",
    "StageController",
    "paper_gains",
    "table4_config",
]

STAGES: tuple[str, ...] = tuple(s.name for s in CONTROL_STAGES)
"""The controlled stages by their config names, in K_s order (the stage machine's :data:`CONTROL_STAGES`)."""

PUMP_STAGES = frozenset({Stage.FA, Stage.DT, Stage.FR})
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

# Shipped gains (SI): PI in every stage; the pressure feedback does the damping a D term cannot.
_DEFAULT_GAINS: dict[str, tuple[float, float, float]] = {
    "FA": (2500.0, 5.0e5, 0.0),
    "DT": (2500.0, 2.0e5, 0.0),
    "BL": (80.0, 3.5e4, 0.0),
    "FR": (1600.0, 4.0e5, 0.0),
}

_isfinite = math.isfinite
log = structlog.get_logger("fbpress.phased")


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


def _pump_pid(gains: PidGains) -> PidConfig:
    return PidConfig(
        gains=gains,
        derivative_filter_s=_DERIVATIVE_FILTER_S,
        output_min=-_PUMP_MAX_RPM,
        output_max=_PUMP_MAX_RPM,
        slew_per_s=_PUMP_SLEW_RPM_S,
    )


def _valve_pid(gains: PidGains) -> PidConfig:
    return PidConfig(
        gains=gains,
        derivative_filter_s=_DERIVATIVE_FILTER_S,
        output_min=0.0,
        output_max=_VALVE_MAX_MA,
        slew_per_s=_VALVE_SLEW_MA_S,
    )


def _default_pid(stage: str) -> PidConfig:
    kp, ki, kd = _DEFAULT_GAINS[stage]
    g = PidGains(Kp=kp, Ki=ki, Kd=kd)
    return _valve_pid(g) if stage == "BL" else _pump_pid(g)


class ActuatorConfig(BaseModel):
    """The two actuators' ranges and the press data the feed-forward and the pressure terms use."""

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
    pump_lag_s: float = Field(
        0.0,
        ge=0.0,
        le=0.05,
        allow_inf_nan=False,
        description="time constant of P1's own speed loop τ_n [s]: in FA, DT and FR the flow feed-forward is "
        "computed for the target this long ahead (position and ramp clock), so the pump's lag does not leave the "
        "slide trailing every ramp; 0 = no lead (the PID makes up the lag, as it can at 500 Hz)",
    )
    valve_max_mA: float = Field(
        _VALVE_MAX_MA, gt=0.0, allow_inf_nan=False, description="full-scale current of the servo valve YB1 [mA]"
    )
    valve_bias_mA: float = Field(
        0.55,
        ge=0.0,
        allow_inf_nan=False,
        description="YB1 feed-forward current at zero target speed [mA]: the intercept of the valve's no-load "
        "current-vs-speed line (its 0.5 mA dead band)",
    )
    valve_ff_mA_per_m_s: float = Field(
        1225.0,
        ge=0.0,
        allow_inf_nan=False,
        description="YB1 feed-forward gain on the target speed [mA per m/s]: slope of the no-load line measured on "
        "the plant (10 mm/s at 12.8 mA, 31 mm/s at 40 mA, within 2 % from 2 to 31 mm/s)",
    )
    slide_mass_kg: float = Field(
        15000.0,
        gt=0.0,
        allow_inf_nan=False,
        description="moving mass of slide and pistons [kg] (hold pressure m·g/A_f, acceleration pressure m·a/A_f)",
    )
    breakaway_force_N: float = Field(
        20e3,
        ge=0.0,
        allow_inf_nan=False,
        description="seal and guide friction the slide must overcome to move [N] (pre-load and FR reference)",
    )
    viscous_friction_N_s_per_m: float = Field(
        50e3,
        ge=0.0,
        allow_inf_nan=False,
        description="viscous friction of seals and guides c_v [N·s/m] (load model of the pressure feedback)",
    )
    prefill_drag_N_s2_per_m2: float = Field(
        6.4e5,
        ge=0.0,
        allow_inf_nan=False,
        description="drag of the open prefill valve on the main ram, k_pf·v·|v| [N·s²/m²] (A_m³/C_pf²: 0.3 bar of "
        "suction at 150 mm/s on 0.48 m² = 14 kN); load model of the pressure feedback",
    )
    main_cylinder_area_m2: float = Field(
        0.48, gt=0.0, allow_inf_nan=False, description="main ram area A_m [m²] (BL compression feed-forward)"
    )
    main_oil_volume_m3: float = Field(
        0.059,
        gt=0.0,
        allow_inf_nan=False,
        description="oil volume of the main cylinder and its lines at the blanking position [m³] (30 l dead volume "
        "+ A_m × 60 mm)",
    )
    oil_bulk_modulus_Pa: float = Field(
        1.2e9,
        gt=0.0,
        allow_inf_nan=False,
        description="effective bulk modulus of the oil above ≈ 50 bar [Pa] (aerated oil in compliant cylinders: "
        "1.17 GPa at 70 bar, 1.2 GPa at 150 bar); main and fast circuit",
    )
    fast_oil_volume_m3: float = Field(
        0.011,
        gt=0.0,
        allow_inf_nan=False,
        description="oil volume of the fast cylinders and their lines [m³] (10 l dead volume + A_f × ≈ 40 mm; "
        "compression flow of the pressure feedback's load model)",
    )
    gravity_m_s2: float = Field(9.81, gt=0.0, allow_inf_nan=False, description="gravitational acceleration [m/s²]")

    @model_validator(mode="after")
    def _bias_in_range(self) -> ActuatorConfig:
        if self.valve_bias_mA > self.valve_max_mA:
            raise ValueError(f"valve_bias_mA ({self.valve_bias_mA}) must not exceed valve_max_mA ({self.valve_max_mA})")
        return self

    @property
    def hold_up_Pa(self) -> float:  # noqa: N802 - unit suffix
        """Fast pressure that starts the slide moving up: ``(m·g + F_breakaway)/A_f``."""
        return (self.slide_mass_kg * self.gravity_m_s2 + self.breakaway_force_N) / self.fast_cylinder_area_m2

    @property
    def hold_down_Pa(self) -> float:  # noqa: N802 - unit suffix
        """Fast pressure that carries the slide moving down: ``(m·g − F_breakaway)/A_f``."""
        return (self.slide_mass_kg * self.gravity_m_s2 - self.breakaway_force_N) / self.fast_cylinder_area_m2


class PhasedPidConfig(BaseModel):
    """One PID per stage, the actuator model and the pressure terms.

    Defaults: PI gains tuned on the plant (FA 2500 rpm/(m/s), 5·10⁵ rpm/m; DT 2500,
    2·10⁵; FR 1600, 4·10⁵; BL 80 mA/(m/s), 3.5·10⁴ mA/m; no derivative — see
    ``_DEFAULT_GAINS``), derivative filter 10 ms,
    back-calculation anti-windup with Tt = Ti, output limits ±2500 rpm (P1) and
    0..40 mA (YB1), slew limits 50 000 rpm/s (P1) and 1333 mA/s (YB1: the spool
    opens 0 → 100 % in 30 ms); pressure feedback, FA pre-load and BL compression
    feed-forward on.  :func:`table4_config` gives the paper's Table 4 instead.
    """

    model_config = ConfigDict(extra="forbid")

    FA: PidConfig = Field(default_factory=lambda: _default_pid("FA"), description="fast approach: P1 speed [rpm]")
    DT: PidConfig = Field(default_factory=lambda: _default_pid("DT"), description="detection: P1 speed [rpm]")
    BL: PidConfig = Field(default_factory=lambda: _default_pid("BL"), description="blanking: YB1 current [mA]")
    FR: PidConfig = Field(default_factory=lambda: _default_pid("FR"), description="fast return: P1 speed [rpm]")
    actuators: ActuatorConfig = Field(default_factory=ActuatorConfig, description="actuator ranges, press data")
    handover: Literal["integral_zero", "bumpless"] = Field(
        "integral_zero",
        description="start of the new controller on an actuator change or a start from rest: 'integral_zero' = "
        "feed-forward + Kp·e with zero integral; 'bumpless' = exactly the feed-forward (the integral is preloaded "
        "with −Kp·e, which stays as an offset when Ki is small: Table 4's BL and FR)",
    )
    pressure_feedback: PressureFeedbackConfig = Field(
        default_factory=PressureFeedbackConfig, description="FA/DT/FR: dynamic fast-pressure feedback on P1"
    )
    preview: Literal["none", "feedforward"] = Field(
        "none",
        description="command preview in pc_to_plc, played out by the PLC's 1 ms interrupt until the next block "
        "lands: 'none' = the PLC holds each command; 'feedforward' = it ramps the command at the rate the "
        "profile's target moves the model feed-forward (the PID's and the pressure terms' parts held), counted "
        "from the heartbeat of the sample the command was computed from",
    )
    preview_max_s: float = Field(
        0.03,
        gt=0.0,
        le=1.0,
        allow_inf_nan=False,
        description="command preview: the PLC ramps for at most this long after that heartbeat, then holds (a "
        "block that does not come stops the ramp) [s]",
    )
    preload: PreloadConfig = Field(default_factory=PreloadConfig, description="FA from rest: pressure loop to lift-off")
    compression_feedforward: CompressionFeedforwardConfig = Field(
        default_factory=CompressionFeedforwardConfig, description="BL: YB1 flow for the main oil's compression"
    )
    supply_compensation: SupplyCompensationConfig = Field(
        default_factory=SupplyCompensationConfig, description="BL: YB1 command scaled by √(Δp_nominal/Δp)"
    )
    pump_hold: PumpHoldConfig = Field(
        default_factory=PumpHoldConfig, description="BL: P1 keeps the fast cylinders carrying the slide"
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


def table4_config() -> PhasedPidConfig:
    """The paper's configuration: Table 4 gains in SI (``paper_gains``), valve bias 12.8 mA, no pressure terms.

    The gains are those of the paper's Table 4 read as percent of actuator full
    scale (× 25 rpm for P1, × 0.4 mA for YB1), with the same filter, limits and
    slew as the defaults; the valve feed-forward is the constant 12.8 mA the
    plant needs for ≈ 10 mm/s, and the pressure feedback, FA pre-load and
    compression feed-forward are off (the profile's ``fa_start`` is the
    caller's: use ``"entry"`` for the paper's set-point).  On the lockstep plant
    this configuration limit-cycles in FA, DT and FR (docs/controllers.md).
    """
    return PhasedPidConfig(
        FA=_pump_pid(paper_gains("FA", _PUMP_MAX_RPM)),
        DT=_pump_pid(paper_gains("DT", _PUMP_MAX_RPM)),
        BL=_valve_pid(paper_gains("BL", _VALVE_MAX_MA)),
        FR=_pump_pid(paper_gains("FR", _PUMP_MAX_RPM)),
        actuators=ActuatorConfig(valve_bias_mA=12.8, valve_ff_mA_per_m_s=0.0),
        pressure_feedback=PressureFeedbackConfig(enabled=False),
        preload=PreloadConfig(enabled=False),
        compression_feedforward=CompressionFeedforwardConfig(enabled=False),
    )


@runtime_checkable
class StageController(Protocol):
    """What a per-stage controller offers (``Pid`` is one; so is the fuzzy-adaptive PID)."""

    def reset(self, output: float, setpoint: float, measurement: float) -> None:
        """Bumpless restart: the next ``update(setpoint, measurement, dt, feedforward=f)`` returns ``output + f``."""
        ...

    def update(self, setpoint: float, measurement: float, dt: float, feedforward: float) -> float:
        """One cycle: return the limited actuator command (feed-forward included)."""
        ...


class PressureState(Protocol):
    """The state interface the pressure terms read (``fbpress.runtime.plc.hardware.PressState`` is one), in Pa."""

    fast_pressure_Pa: float
    main_pressure_Pa: float
    supply_pressure_Pa: float
    source_stage: int


@dataclass(slots=True)
class Outputs:
    """Actuator commands of one cycle (reused every cycle: copy it to keep it)."""

    pump_rpm: float = 0.0
    valve_mA: float = 0.0


class PhasedController:
    """Phased PID: per-stage controllers, feed-forward, pressure terms and bumpless hand-over.

    Parameters
    ----------
    config : PhasedPidConfig
        The four stage PIDs, the actuator model and the pressure terms.
    bl_controller : StageController, optional
        Replaces the BL PID (the fuzzy-adaptive PID is dropped in here).
    measured_pressures : bool
        Every :meth:`update` in a motion stage gets the cycle's measured pressures
        (``state``), so the pressure terms can act.  False: they are inactive (the
        plain phased PID).
    learning : StrokeLearning, optional
        Stroke-to-stroke learning: its position-indexed feed-forward is added
        to the model feed-forward (needs ``position_m`` in :meth:`update`).

    Attributes
    ----------
    controllers : dict[str, StageController]
        The controller of each stage.
    outputs : Outputs
        The last commands (the object :meth:`update` returns).
    feedforward : float
        The model feed-forward of the last cycle, in the active actuator's unit
        (BL: including the compression term).
    pressure_rpm : float
        The pressure feedback's term of the last cycle (rpm; 0 in BL).
    preloading : bool
        True while FA pre-loads the fast cylinders (its target still 0).
    damping_rpm_per_Pa, damping_ref_Pa : float
        PLC-side damping (``pressure_feedback.plc_damping``): the gain the PLC applies to the fast
        pressure's change since ``damping_ref_Pa``, the pressure this cycle's feedback used (gain 0: none):
        the speed loop's pressure feedback in FA/DT/FR, the pre-load's and the pump hold's pressure loops
        while they run unclamped.
    pressure_terms_active : bool
        Whether the controller was built with ``measured_pressures`` (the pressure terms can act).
    """

    __slots__ = (
        "_a_f",
        "_bumpless",
        "_comp",
        "_dirty",
        "_fb",
        "_hold",
        "_leak",
        "_measured",
        "_plc_damping",
        "_pre_gain",
        "_pre_on",
        "_pre_p",
        "_pump_pids",
        "_rpm_per_m3_s",
        "_stage",
        "_supply",
        "_valve_bias",
        "_valve_gain",
        "config",
        "controllers",
        "damping_ref_Pa",
        "damping_rpm_per_Pa",
        "feedforward",
        "learning",
        "outputs",
        "preloading",
        "pressure_rpm",
    )

    def __init__(
        self,
        config: PhasedPidConfig,
        bl_controller: StageController | None = None,
        learning: StrokeLearning | None = None,
        *,
        measured_pressures: bool = False,
    ) -> None:
        self.config = config
        self.learning = learning
        # the pump's stages are PIDs (a stage change on the pump carries the integral over)
        self._pump_pids: dict[Stage, Pid] = {s: Pid(getattr(config, s.name)) for s in (Stage.FA, Stage.DT, Stage.FR)}
        self.controllers: dict[Stage, StageController] = {
            Stage.FA: self._pump_pids[Stage.FA],
            Stage.DT: self._pump_pids[Stage.DT],
            Stage.BL: bl_controller if bl_controller is not None else Pid(config.BL),
            Stage.FR: self._pump_pids[Stage.FR],
        }
        a = config.actuators
        self._a_f = a.fast_cylinder_area_m2
        self._leak = a.pump_leakage_m3_s
        self._rpm_per_m3_s = 60.0 / a.pump_displacement_m3
        self._valve_bias = a.valve_bias_mA
        self._valve_gain = a.valve_ff_mA_per_m_s
        self._bumpless = config.handover == "bumpless"
        self._measured = on = measured_pressures
        self._fb = (
            PressureFeedback(
                config.pressure_feedback,
                a.slide_mass_kg,
                a.fast_cylinder_area_m2,
                a.viscous_friction_N_s_per_m,
                a.prefill_drag_N_s2_per_m2,
                a.fast_oil_volume_m3 / a.oil_bulk_modulus_Pa * self._rpm_per_m3_s,
            )
            if (on and config.pressure_feedback.enabled)
            else None
        )
        self._comp = (
            CompressionFeedforward(
                config.compression_feedforward, a.main_oil_volume_m3, a.oil_bulk_modulus_Pa, a.main_cylinder_area_m2
            )
            if (on and config.compression_feedforward.enabled)
            else None
        )
        self._supply = (
            SupplyCompensation(config.supply_compensation, a.valve_bias_mA)
            if (on and config.supply_compensation.enabled)
            else None
        )
        self._hold = (
            PumpHold(
                config.pump_hold,
                a.hold_up_Pa,
                a.hold_down_Pa,
                self._rpm_per_m3_s * a.fast_cylinder_area_m2,
                a.pump_max_rpm,
                _PUMP_SLEW_RPM_S,
            )
            if (on and config.pump_hold.enabled)
            else None
        )
        self._pre_on = on and config.preload.enabled
        self._pre_p = a.hold_up_Pa + config.preload.margin_Pa
        self._pre_gain = config.preload.gain_rpm_per_Pa
        if not on and (
            config.pressure_feedback.enabled
            or config.preload.enabled
            or config.compression_feedforward.enabled
            or config.supply_compensation.enabled
            or config.pump_hold.enabled
        ):
            log.info("pressure_terms_inactive", reason="built without measured pressures")
        self._stage: Stage | None = None
        self.outputs = Outputs()
        self.feedforward = 0.0
        self.pressure_rpm = 0.0
        self.preloading = False
        self._plc_damping = self._fb is not None and config.pressure_feedback.plc_damping
        self.damping_rpm_per_Pa = 0.0
        self.damping_ref_Pa = 0.0
        self._dirty = True
        self.safe()

    @property
    def stage(self) -> Stage | None:
        """The stage of the last cycle (None = at rest)."""
        return self._stage

    @property
    def pressure_terms_active(self) -> bool:
        """Whether the pressure terms can act (built with ``measured_pressures``)."""
        return self._measured

    def feedforward_for(self, stage: Stage, target_m_s: float) -> float:
        """Model feed-forward of ``stage`` for a target speed (rpm for FA/DT/FR, mA for BL), pressure terms aside."""
        if stage is Stage.BL:
            return self._valve_bias + self._valve_gain * target_m_s
        return self._rpm_per_m3_s * (self._a_f * target_m_s + self._leak)

    def load_pressure_Pa(self, target_m_s: float, accel_m_s2: float) -> float:  # noqa: N802 - unit suffix
        """The fast-pressure feedback's load model for a motion [Pa] (0 without the feedback or its load model).

        The PLC-side damping regulates about this pressure's course: the command preview adds its rate
        times the damping gain, so the PLC does not brake the pressure a ramp needs.
        """
        return self._fb.model_Pa(target_m_s, accel_m_s2) if self._fb is not None else 0.0

    @staticmethod
    def _pressure(state: PressureState | None, name: str) -> float:
        if state is None:
            raise ValueError("PhasedController.update: the pressure terms need the cycle's state, got None")
        p = getattr(state, name)
        if not _isfinite(p):
            raise ValueError(f"PhasedController.update: state.{name} must be finite, got {p!r}")
        return p

    def update(
        self,
        stage: Stage | None,
        target_m_s: float,
        speed_m_s: float,
        dt: float,
        position_m: float = math.nan,
        *,
        state: PressureState | None = None,
        ff_target_m_s: float | None = None,
    ) -> Outputs:
        """One control cycle.

        Parameters
        ----------
        stage : Stage or None
            One of :data:`~fbpress.runtime.stroke.stages.CONTROL_STAGES`, from the stage machine;
            None = not moving.
            Active stage from the stage machine; None = not moving.
        target_m_s : float
            Target slide speed (+ up) [m/s].
        speed_m_s : float
            Estimated slide speed [m/s].
        dt : float
            Measured period since the previous cycle [s].
        position_m : float, optional
            Slide position [m]; the learnt feed-forward needs it (with
            ``learning`` and a NaN position the learning sits this cycle out).
        state : PressureState, optional
            The cycle's measured pressures; needed by a controller built with
            ``measured_pressures`` whose active terms read them.
        ff_target_m_s : float, optional
            Target speed the model feed-forward is computed for, if not ``target_m_s``
            (the chain's lead over the pump's lag, ``actuators.pump_lag_s``) [m/s].

        Returns
        -------
        Outputs
            The commands (the same object every cycle).

        Raises
        ------
        ValueError
            Unknown stage, ``dt <= 0``, a non-finite input or a non-finite
            pressure in the state interface; nothing is changed (the loop then
            faults and calls :meth:`safe`).
        fbpress.runtime.faults.ControlFaultError
            (a ``ValueError``) ``BACKPRESSURE_TIMEOUT`` from the pump hold: the
            fast pressure not built in BL, or not carrying the slide at the
            BL → FR release; nothing is commanded.
        """
        if stage is None:
            if self.learning is not None:
                self.learning.idle()
            return self.safe()
        ctl = self.controllers.get(stage)
        if ctl is None:
            raise ValueError(f"unknown stage {stage!r}; expected one of {', '.join(STAGES)} (Stage) or None")
        if not (dt > 0.0 and dt < math.inf):
            raise ValueError(f"PhasedController.update: dt must be finite and > 0, got {dt!r}")
        if ff_target_m_s is None:
            ff_target_m_s = target_m_s
        if not (_isfinite(target_m_s) and _isfinite(speed_m_s) and _isfinite(ff_target_m_s)):
            raise ValueError(
                "PhasedController.update: target_m_s, speed_m_s and ff_target_m_s must be finite, got "
                f"{target_m_s!r}, {speed_m_s!r}, {ff_target_m_s!r}"
            )
        pump = stage is not Stage.BL
        self.damping_rpm_per_Pa = 0.0
        p_f = p_m = p_s = 0.0
        # read (and check) the pressures the active terms use, before anything changes
        if pump:
            if self._fb is not None or self._pre_on or self._hold is not None:
                p_f = self._pressure(state, "fast_pressure_Pa")
        else:
            if self._comp is not None or self._supply is not None:
                p_m = self._pressure(state, "main_pressure_Pa")
            if self._supply is not None:
                p_s = self._pressure(state, "supply_pressure_Pa")
            if self._hold is not None:
                p_f = self._pressure(state, "fast_pressure_Pa")
        prev = self._stage
        entering = stage != prev
        # the checks that can refuse the cycle, before anything changes
        if self._hold is not None:
            if pump and entering and prev is Stage.BL:
                self._hold.check_release(p_f)
            elif not pump:
                if entering:
                    self._hold.reset(self.outputs.pump_rpm)
                self._hold.check_build(p_f, dt)
        out = self.outputs
        ff = self.feedforward_for(stage, ff_target_m_s)
        lrn = self.learning
        if lrn is not None:
            if _isfinite(position_m):
                ff += lrn.step(stage.name, position_m, target_m_s - speed_m_s)
            else:
                lrn.idle()
        same_actuator = entering and prev is not None and (prev is not Stage.BL) == pump
        self._dirty = True  # from here on a controller may have changed
        if pump:
            u = self._pump_cycle(stage, ctl, target_m_s, speed_m_s, dt, ff, p_f, entering, same_actuator)
            out.pump_rpm = u
            out.valve_mA = 0.0
        else:
            if entering:
                self._hand_over(ctl, target_m_s, speed_m_s)
                if self._comp is not None:
                    self._comp.reset(p_m)
                if self._supply is not None:
                    self._supply.reset(p_s, p_m)
            if self._comp is not None:
                ff += self._valve_gain * self._comp.update(p_m, dt)
            u = ctl.update(target_m_s, speed_m_s, dt, ff)
            if self._supply is not None:
                # the PID and the feed-forward speak nominal-Δp current (a flow demand); the valve gets the
                # current that delivers it at the measured drop
                self._supply.update(p_s, p_m, dt, state.source_stage)
                u = self._supply.apply(u, self.config.BL.output_max, dt)
            self.pressure_rpm = 0.0
            out.valve_mA = u
            hold = self._hold
            out.pump_rpm = hold.update(target_m_s, p_f, dt) if hold is not None else 0.0
            if hold is not None and self._plc_damping and not hold.limited:
                # the PLC runs the hold's pressure trim on at its own rate: −K × (p_f(now) − p_f(sample))
                self.damping_rpm_per_Pa = hold.gain_rpm_per_Pa
                self.damping_ref_Pa = p_f
        # committed only once the controller has produced a value
        self._stage = stage
        self.feedforward = ff
        return out

    def end_stroke(self, completed: bool) -> dict | None:
        """A stroke ended (``completed``, or cut by a fault): the learning updates or drops it.

        Returns the learning's :meth:`~fbpress.runtime.control.learning.StrokeLearning.summary` (None without learning).
        """
        if self.learning is None:
            return None
        self.learning.end_stroke(completed)
        return self.learning.summary()

    def _hand_over(self, ctl: StageController, target: float, speed: float) -> None:
        """Start ``ctl`` after an actuator change or from rest (nothing carried over)."""
        if self._bumpless:
            ctl.reset(0.0, target, speed)  # exactly the feed-forward
        else:
            ctl.reset(0.0, speed, speed)  # feed-forward + Kp·e, zero integral (reset at e = 0)

    def _pump_cycle(self, stage, ctl, target, speed, dt, ff, p_f, entering, same_actuator) -> float:
        fb = self._fb
        u_last = self.outputs.pump_rpm
        prev_stage = self._stage
        reversal = same_actuator and (stage is Stage.FR) != (prev_stage is Stage.FR)
        if entering:
            if same_actuator:
                # continue from the last pump command (a reversal restarts the PID, below); the pressure
                # feedback keeps its state
                self.preloading = False
            else:
                self.preloading = self._pre_on and stage is Stage.FA
                if fb is not None:
                    a = self.config.actuators
                    if stage is Stage.FR and self.config.pressure_feedback.fr_prime == "hold":
                        ref = a.hold_down_Pa
                    elif stage is Stage.FA and not self.preloading:
                        ref = a.hold_up_Pa
                    else:
                        ref = p_f
                    fb.prime(ref, target)
        if self.preloading:
            if target <= 0.0:
                # FA waits for lift-off: pressure loop up to the pre-load pressure, speed PID idle
                cfg = self.config.FA
                raw = self._pre_gain * (self._pre_p - p_f)
                step = (cfg.slew_per_s if cfg.slew_per_s is not None else math.inf) * dt
                n = min(max(raw, u_last - step, 0.0), u_last + step, cfg.output_max)
                self.pressure_rpm = 0.0
                if self._plc_damping and n == raw:
                    # the PLC runs this pressure loop on at its own rate: −gain × (p_f(now) − p_f(sample))
                    self.damping_rpm_per_Pa = self._pre_gain
                    self.damping_ref_Pa = p_f
                return n
            # the ramp has started: the speed loop takes over from the pre-load's command, keeping what it
            # held above the feed-forward of the slide's speed as its integral; the ramp's feed-forward and
            # the P action act in this very cycle (output = last command at the target would hold the
            # pump for a whole period of the ramp: 13 ms at 77 Hz)
            self.preloading = False
            if fb is not None:
                fb.prime(p_f, target)
            pr = fb.update(p_f, target, dt) if fb is not None else 0.0
            # (the slide's speed taken within 0 … target: an estimate still settling after a restart must
            # not become a bias that holds the pump down for the whole stroke)
            v_lift = min(max(speed, 0.0), target)
            ctl.reset(u_last - self.feedforward_for(stage, v_lift) - pr, speed, speed)
        else:
            pr = fb.update(p_f, target, dt) if fb is not None else 0.0
            if entering:
                if same_actuator and not reversal:
                    # the pump goes on from one stage's PID to the next (FA → DT): the integral (the
                    # feed-forward's bias) carries over, the P and D action are the new stage's on its own
                    # error; the last output also held the old stage's P action on the end of its ramp,
                    # which as the new integral would stay until the new Ki winds it off
                    ctl.reset(self._pump_pids[prev_stage].i_term, speed, speed)
                else:
                    # from rest, an actuator change, or a reversal of the pump (DT → FR on a slug): the
                    # last command drove the other way, nothing of it is carried over
                    self._hand_over(ctl, target, speed)
        self.pressure_rpm = pr
        if self._plc_damping:
            # the PLC continues this cycle's feedback at its own rate: −gain × (p_f(now) − p_f(sample))
            self.damping_rpm_per_Pa = fb.config.gain_rpm_per_Pa
            self.damping_ref_Pa = p_f
        return ctl.update(target, speed, dt, ff + pr)

    def safe(self) -> Outputs:
        """Both actuators at rest (0 rpm, 0 mA), every controller reset, stage None.

        Cheap when called every cycle at rest: the controllers are reset only
        if an update ran since the last call.
        """
        if self._dirty:
            for ctl in self.controllers.values():
                ctl.reset(0.0, 0.0, 0.0)
            if self._fb is not None:
                self._fb.prime(0.0, 0.0)
            if self._comp is not None:
                self._comp.reset(0.0)
            self._dirty = False
        self._stage = None
        self.feedforward = 0.0
        self.pressure_rpm = 0.0
        self.preloading = False
        self.damping_rpm_per_Pa = 0.0
        self.outputs.pump_rpm = 0.0
        self.outputs.valve_mA = 0.0
        return self.outputs
