"""Pressure terms of the phased controller: what the measured pressures add to the PID's command.

Dynamic pressure feedback with a load model damps the fast oil column's ≈ 11 Hz mode in FA, DT
and FR (speed feedback alone cannot); the FA pre-load compresses the fast cylinders to break-away
before FA's ramp starts; the BL compression feed-forward adds the flow the main oil takes as the
load builds.  None is in the paper; each is a switchable config section.  Why and how, with the
defaults: docs/controllers.md ("Pressure terms").  Pure Python floats, no allocation per cycle.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

__all__ = [
    "CompressionFeedforward",
    "CompressionFeedforwardConfig",
    "PreloadConfig",
    "PressureFeedback",
    "PressureFeedbackConfig",
]

_isfinite = math.isfinite


class PressureFeedbackConfig(BaseModel):
    """Dynamic (washout) fast-pressure feedback on the pump command in FA, DT and FR."""

    model_config = ConfigDict(extra="forbid")

    enabled: bool = Field(True, description="feed the dynamic part of the fast pressure back onto the pump speed")
    gain_rpm_per_Pa: float = Field(
        3.5e-4,
        ge=0.0,
        allow_inf_nan=False,
        description="pump speed taken away per Pa of dynamic fast pressure [rpm/Pa] (3.5e-4 = 35 rpm/bar: "
        "the equivalent leak across the fast cylinders damps their 11 Hz mode to ζ ≈ 0.5)",
    )
    washout_s: float = Field(
        0.15,
        gt=0.0,
        le=10.0,
        allow_inf_nan=False,
        description="time constant of the low-pass that tracks the static pressure [s]; the feedback acts above "
        "≈ 1/(2π·washout_s) (1 Hz), the 11 Hz mode is well inside",
    )
    load_model: bool = Field(
        True,
        description="subtract the load pressure the commanded motion needs, (m·a + c_v·v + k_pf·v·|v|)/A_f at the "
        "target (actuators.slide_mass_kg, viscous_friction_N_s_per_m, prefill_drag_N_s2_per_m2), before the "
        "feedback, so that it does not brake the profile's ramps and speed changes",
    )
    compressibility_feedforward: bool = Field(
        True,
        description="with the load model: also feed forward the pump flow that compresses the fast oil as the "
        "modelled load pressure changes, (V_f/E)·dp_ff/dt (actuators.fast_oil_volume_m3, oil_bulk_modulus_Pa)",
    )
    acceleration_filter_s: float = Field(
        0.004,
        ge=0.0,
        le=1.0,
        allow_inf_nan=False,
        description="first-order filter on the target's finite-difference acceleration [s]",
    )
    plc_damping: bool = Field(
        False,
        description="also send the gain to the PLC (pc_to_plc.damping_rpm_per_bar), whose 1 ms interrupt applies it to "
        "the fast pressure's change since the sample the command was computed from: the damping then acts at the "
        "PLC's rate and without the link's delay (docs/s7.md, \"PLC-side damping\")",
    )
    fr_prime: Literal["hold", "measured"] = Field(
        "hold",
        description="reference pressure at FR entry (after BL the fast cylinders are near 0 bar): 'hold' = the "
        "pressure that carries the slide, (m·g − F_breakaway)/A_f, so the pump first pushes oil in; "
        "'measured' = the pressure read at entry (no push)",
    )


class PreloadConfig(BaseModel):
    """FA start from rest: build the fast pressure up to break-away while the set-point waits for lift-off."""

    model_config = ConfigDict(extra="forbid")

    enabled: bool = Field(
        True,
        description="while FA's target is still 0 (the ramp waits for lift-off, profile.fa_start = 'liftoff'), "
        "run the pump as a pressure loop to preload_pressure_Pa instead of the speed PID",
    )
    margin_Pa: float = Field(
        5e5,
        ge=0.0,
        allow_inf_nan=False,
        description="pressure above the break-away pressure (m·g + F_breakaway)/A_f the pre-load aims at [Pa]: "
        "the excess accelerates the slide off the stop, and the pressure loop's flow at break-away, "
        "gain × margin (100 rpm: 7 mm/s), keeps it moving faster than the lift-off speed the ramp waits for",
    )
    gain_rpm_per_Pa: float = Field(
        2e-4,
        gt=0.0,
        allow_inf_nan=False,
        description="pressure-loop gain of the pre-load [rpm/Pa] (2e-4 = 20 rpm/bar, saturating at the pump "
        "limit below ≈ 0 bar; ≈ 20 ms time constant at break-away)",
    )


class CompressionFeedforwardConfig(BaseModel):
    """BL: YB1 flow for compressing the main cylinder's oil, from the measured main-pressure rate."""

    model_config = ConfigDict(extra="forbid")

    enabled: bool = Field(
        True,
        description="add C_m·(dp_m/dt)/A_m to the BL target speed in the valve feed-forward (lockstep plant: BL rms "
        "unchanged on the default part, 0.82 instead of 0.93 of feed-forward only on the 2 mm part)",
    )
    fraction: float = Field(
        0.5,
        ge=0.0,
        le=1.5,
        allow_inf_nan=False,
        description="share of the modelled compression flow fed forward (1 = all; the rest is left to the PI, which "
        "also sees the source switching's flow steps: 0.5 tracked best on the plant)",
    )
    filter_s: float = Field(
        0.0015,
        gt=0.0,
        le=1.0,
        allow_inf_nan=False,
        description="first-order filter on the main-pressure rate [s] (against the PLC's 1 ms sampling; the main oil "
        "column's ≈ 90 Hz ringing it passes is far above what the 25 Hz valve follows)",
    )


class PressureFeedback:
    """``−K·(p_f − p_ff − p_ref)`` with a washout reference ``p_ref``, plus the oil's compression flow.

    See the module docstring.  ``p_ff`` is the load model at the target,
    ``(m·a + c_v·v + k_pf·v·|v|)/A_f``; with ``compressibility_feedforward`` the
    pump also delivers the flow that compresses the fast oil as that load
    pressure changes, ``(V_f/E)·dp_ff/dt`` (≈ 200 rpm while FA's acceleration
    builds up), which a flow feed-forward of ``A_f·v`` alone leaves to the PID.

    Parameters
    ----------
    config : PressureFeedbackConfig
        Gain, washout, load model switches.
    mass_kg, area_m2 : float
        Slide mass and fast-cylinder area.
    viscous_N_s_per_m, drag_N_s2_per_m2 : float
        Viscous friction ``c_v`` and prefill drag ``k_pf`` of the load model.
    rpm_per_Pa_s : float
        Pump speed per unit of load-pressure rate, ``(V_f/E)·60/D_p``
        [rpm·s/Pa]; 0 = no compression flow.

    Attributes
    ----------
    output_rpm : float
        The last term (rpm; 0 when disabled): feedback plus compression flow.
    feedback_rpm, compression_rpm : float
        Its two parts.
    reference_Pa : float
        The washout reference ``p_ref``.
    load_Pa : float
        The load model ``p_ff`` of the last update.
    """

    __slots__ = (
        "_a",
        "_a_tf",
        "_c_over_a",
        "_comp",
        "_gain",
        "_k_over_a",
        "_m_over_a",
        "_model",
        "_tau",
        "_v_prev",
        "compression_rpm",
        "config",
        "feedback_rpm",
        "load_Pa",
        "output_rpm",
        "reference_Pa",
    )

    def __init__(
        self,
        config: PressureFeedbackConfig,
        mass_kg: float,
        area_m2: float,
        viscous_N_s_per_m: float = 0.0,
        drag_N_s2_per_m2: float = 0.0,
        rpm_per_Pa_s: float = 0.0,
    ) -> None:
        self.config = config
        self._gain = config.gain_rpm_per_Pa if config.enabled else 0.0
        self._tau = config.washout_s
        self._model = config.load_model
        self._a_tf = config.acceleration_filter_s
        self._m_over_a = mass_kg / area_m2
        self._c_over_a = viscous_N_s_per_m / area_m2
        self._k_over_a = drag_N_s2_per_m2 / area_m2
        on = config.enabled and config.load_model and config.compressibility_feedforward
        self._comp = rpm_per_Pa_s if on else 0.0
        self.prime(0.0, 0.0)

    def _friction_Pa(self, v: float) -> float:  # noqa: N802 - unit suffix
        return v * (self._c_over_a + self._k_over_a * abs(v)) if self._model else 0.0

    def model_Pa(self, target_m_s: float, accel_m_s2: float) -> float:  # noqa: N802 - unit suffix
        """The load model's pressure for a motion, ``(m·a + c_v·v + k_pf·v·|v|)/A_f`` [Pa] (0 without it)."""
        return self._m_over_a * accel_m_s2 + self._friction_Pa(target_m_s) if self._model else 0.0

    def prime(self, reference_Pa: float, target_m_s: float) -> None:
        """Restart so that the fast pressure is regulated towards ``reference_Pa`` at the current target.

        Parameters
        ----------
        reference_Pa : float
            Fast pressure [Pa] at which the term is zero now (the washout
            state is this less the load model at ``target_m_s``, at zero
            acceleration).
        target_m_s : float
            The current target, the start of the acceleration estimate.
        """
        f = self._friction_Pa(target_m_s)
        self.reference_Pa = reference_Pa - f
        self.load_Pa = f
        self._v_prev = target_m_s
        self._a = 0.0
        self.output_rpm = self.feedback_rpm = self.compression_rpm = 0.0

    def update(self, pressure_Pa: float, target_m_s: float, dt: float) -> float:
        """Advance one cycle; return the pump-speed term [rpm] (also :attr:`output_rpm`).

        ``dt`` and the inputs are checked by the caller (finite, ``dt > 0``).
        """
        a_raw = (target_m_s - self._v_prev) / dt
        self._v_prev = target_m_s
        tf = self._a_tf
        a = (tf * self._a + dt * a_raw) / (tf + dt)
        self._a = a
        load = self.model_Pa(target_m_s, a)
        comp = self._comp * (load - self.load_Pa) / dt
        self.load_Pa = load
        p = pressure_Pa - load
        # backward-Euler low-pass: stable for any dt / washout
        ref = (self._tau * self.reference_Pa + dt * p) / (self._tau + dt)
        self.reference_Pa = ref
        fb = -self._gain * (p - ref)
        self.feedback_rpm = fb
        self.compression_rpm = comp
        u = fb + comp
        self.output_rpm = u
        return u

    @property
    def acceleration_m_s2(self) -> float:
        """The filtered target acceleration of the last update [m/s²]."""
        return self._a


class CompressionFeedforward:
    """Equivalent slide speed of the main-oil compression flow, ``fraction·C_m·(dp_m/dt)_f/A_m``.

    Parameters
    ----------
    config : CompressionFeedforwardConfig
        Fraction and filter.
    volume_m3, bulk_modulus_Pa, area_m2 : float
        Main-cylinder oil volume (at the blanking position), effective bulk
        modulus, main ram area.

    Attributes
    ----------
    speed_m_s : float
        The last term (m/s; 0 when disabled).
    rate_Pa_s : float
        The filtered main-pressure rate.
    """

    __slots__ = ("_k", "_p_prev", "_tf", "config", "rate_Pa_s", "speed_m_s")

    def __init__(
        self, config: CompressionFeedforwardConfig, volume_m3: float, bulk_modulus_Pa: float, area_m2: float
    ) -> None:
        self.config = config
        self._k = config.fraction * volume_m3 / (bulk_modulus_Pa * area_m2) if config.enabled else 0.0
        self._tf = config.filter_s
        self.reset(0.0)

    def reset(self, pressure_Pa: float) -> None:
        """Restart at ``pressure_Pa`` with a zero rate."""
        self._p_prev = pressure_Pa
        self.rate_Pa_s = 0.0
        self.speed_m_s = 0.0

    def update(self, pressure_Pa: float, dt: float) -> float:
        """Advance one cycle; return the equivalent speed [m/s] (inputs checked by the caller)."""
        raw = (pressure_Pa - self._p_prev) / dt
        self._p_prev = pressure_Pa
        tf = self._tf
        r = (tf * self.rate_Pa_s + dt * raw) / (tf + dt)
        self.rate_Pa_s = r
        v = self._k * r
        self.speed_m_s = v
        return v
