"""The plant's parameters: one validated pydantic model, loaded from TOML with errors that name file and key.

Every default is the value in ``docs/plant-model.md`` (``config/plant.toml`` spells
them all out, with their sources).  Values marked *est.* there are engineering estimates;
the few parameters this implementation adds (friction smoothing, charge pump, sensor
non-linearity period, ...) are marked *added* in their descriptions.

SI units throughout, pressures gauge unless a name says ``abs``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from itertools import pairwise
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from fbpress.runtime.tomlfile import DEFAULTS, KeyedError, TomlError, merge_toml, read_toml, validate_toml

BAR = 1e5
L_PER_MIN = 1e-3 / 60.0


class PlantConfigError(ValueError):
    """A plant config was refused.  ``str(err)`` has one ``FILE: dotted.key: reason`` line per error.

    Attributes
    ----------
    errors : list of tuple (file, key, reason)
        Every problem found, in the order pydantic reported them.
    """

    def __init__(self, errors: Sequence[tuple[str, str, str]]) -> None:
        self.errors = list(errors)
        super().__init__("\n".join(f"{f}: {k}: {r}" for f, k, r in self.errors))


def _ordered(section: str, pairs: list[tuple[str, float, str, float, str]]) -> None:
    """Raise for every ``(low_key, low, high_key, high, what)`` with ``low >= high``."""
    errs: list[tuple[str | tuple[str, ...], str]] = []
    for lo_k, lo, hi_k, hi, what in pairs:
        if lo >= hi:
            errs.append(
                ((f"{section}.{hi_k}", f"{section}.{lo_k}"), f"{hi_k} ({hi}) must be greater than {lo_k} ({lo}){what}")
            )
    if errs:
        raise KeyedError(errs)


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SlideConfig(_Section):
    """The slide (with the main and fast pistons): mass, friction, stroke."""

    mass_kg: float = Field(15_000.0, gt=0.0, description="slide mass m_s incl. pistons, kg (est.)")
    coulomb_friction_N: float = Field(20e3, ge=0.0, description="Coulomb friction F_C of seals and gibs, N (est.)")
    viscous_friction_N_s_per_m: float = Field(50e3, ge=0.0, description="viscous friction c_v, N·s/m (est.)")
    friction_smoothing_m_s: float = Field(
        1e-3, gt=0.0, description="ε in F_C·tanh(v/ε): speed over which friction reverses, m/s (added)"
    )
    stroke_m: float = Field(
        0.100, gt=0.0, description="stroke: mechanical stops at x = 0 (BDC) and x = stroke, m (est.)"
    )
    gravity_m_s2: float = Field(9.81, ge=0.0, description="gravitational acceleration, m/s²")


class FrameConfig(_Section):
    """Frame compliance: the crown's modal mass on the frame stiffness, so breakthrough releases stored energy."""

    modal_mass_kg: float = Field(40_000.0, gt=0.0, description="crown modal mass m_c, kg (est.)")
    stiffness_N_per_m: float = Field(15e9, gt=0.0, description="frame stiffness K_j (15 kN/µm), N/m (est.)")
    damping_ratio: float = Field(0.05, ge=0.0, lt=1.0, description="frame modal damping ratio ζ (est.)")


class ToolConfig(_Section):
    """The tool set: where it closes, the V-ring clamping travel and the contact stiffness."""

    touch_position_m: float = Field(
        0.060, gt=0.0, description="slide position where the tool closes, x_touch, m (est.)"
    )
    clamp_travel_m: float = Field(
        1e-3, gt=0.0, description="V-ring/counter force builds over this travel s_cl, m (est.)"
    )
    contact_stiffness_N_per_m: float = Field(20e9, gt=0.0, description="punch/part contact stiffness K_c, N/m (est.)")
    vring_counter_ramp_s: float = Field(
        0.02, gt=0.0, description="V-ring/counter force release/re-arm ramp (availability h), s (added)"
    )


class PartConfig(_Section):
    """The part being blanked and its normalised force–stroke curve.

    Blanking force ``F_S = blanking_factor · cut_length · thickness · tensile_strength``.
    The curve rises as ``1 − (1 − ξ/peak_ratio)²`` to 1, decays linearly to
    ``decay_end_level`` at ``decay_end_ratio`` and drops smoothly to ``residual_level``
    at ``breakthrough_ratio`` (ξ = plastic penetration / thickness).
    """

    thickness_m: float = Field(0.008, gt=0.0, description="sheet thickness t, m (paper's example part)")
    tensile_strength_Pa: float = Field(500e6, gt=0.0, description="tensile strength R_m, Pa")
    cut_length_m: float = Field(1.5, gt=0.0, description="cut length L_cut, m")
    blanking_factor: float = Field(0.9, gt=0.0, le=2.0, description="F_S = factor · L_cut · t · R_m")
    vring_force_N: float = Field(2.4e6, ge=0.0, description="V-ring (blank holder) force F_R, N")
    counter_force_N: float = Field(1.2e6, ge=0.0, description="counter punch force F_G, N")
    peak_ratio: float = Field(0.40, gt=0.0, lt=1.0, description="penetration ratio ξ of the force peak")
    decay_end_ratio: float = Field(0.90, gt=0.0, lt=1.0, description="ξ where the linear decay ends")
    decay_end_level: float = Field(0.20, gt=0.0, le=1.0, description="normalised force at decay_end_ratio")
    breakthrough_ratio: float = Field(0.94, gt=0.0, lt=1.0, description="ξ where the force has dropped (breakthrough)")
    residual_level: float = Field(0.05, ge=0.0, lt=1.0, description="normalised force after breakthrough")

    @model_validator(mode="after")
    def _curve_in_order(self) -> PartConfig:
        _ordered(
            "part",
            [
                ("peak_ratio", self.peak_ratio, "decay_end_ratio", self.decay_end_ratio, ""),
                ("decay_end_ratio", self.decay_end_ratio, "breakthrough_ratio", self.breakthrough_ratio, ""),
                ("residual_level", self.residual_level, "decay_end_level", self.decay_end_level, ""),
            ],
        )
        return self

    @property
    def blanking_force_N(self) -> float:  # noqa: N802 - unit suffix
        """F_S, N."""
        return self.blanking_factor * self.cut_length_m * self.thickness_m * self.tensile_strength_Pa

    @property
    def total_force_N(self) -> float:  # noqa: N802 - unit suffix
        """F_S + V-ring + counter force, N: the press force the part needs."""
        return self.blanking_force_N + self.vring_force_N + self.counter_force_N


class OilConfig(_Section):
    """Hydraulic oil with entrained air: the effective bulk modulus model."""

    bulk_modulus_Pa: float = Field(1.6e9, gt=0.0, description="pure-oil bulk modulus, Pa")
    free_air_fraction: float = Field(
        0.005, ge=0.0, lt=0.5, description="free-air volume fraction at the reference pressure"
    )
    air_reference_pressure_abs_Pa: float = Field(1e5, gt=0.0, description="pressure of that air fraction, Pa abs")
    air_polytropic_index: float = Field(1.4, ge=1.0, le=1.67, description="polytropic index of the air")
    atmospheric_pressure_Pa: float = Field(1e5, gt=0.0, description="gauge → abs offset, Pa")
    cavitation_pressure_Pa: float = Field(
        -0.5e5, lt=0.0, description="gauge pressure where anti-cavitation/prefill check valves admit tank oil, Pa"
    )

    @model_validator(mode="after")
    def _above_vacuum(self) -> OilConfig:
        if self.cavitation_pressure_Pa <= -self.atmospheric_pressure_Pa:
            raise KeyedError(
                [("oil.cavitation_pressure_Pa", "must be above absolute vacuum (-atmospheric_pressure_Pa)")]
            )
        return self


class MainCylinderConfig(_Section):
    """Main (blanking) cylinder, its prefill (charging) valve and its decompression valve."""

    area_m2: float = Field(0.48, gt=0.0, description="main ram area A_m (12 MN at 250 bar), m² (est.)")
    dead_volume_m3: float = Field(0.030, gt=0.0, description="oil volume at x = 0 incl. lines, V_m0, m³ (est.)")
    container_modulus_Pa: float = Field(10e9, gt=0.0, description="cylinder/line compliance as a modulus, Pa")
    leakage_m3_s_per_Pa: float = Field(
        4e-13, ge=0.0, description="leakage C_L (≈0.5 l/min at 200 bar), m³/(s·Pa) (added)"
    )
    relief_pressure_Pa: float = Field(280e5, gt=0.0, description="main-circuit relief valve, Pa (added)")
    tank_pressure_Pa: float = Field(0.0, ge=0.0, description="tank (prefill tank) pressure p_T, Pa")
    prefill_rated_flow_m3_s: float = Field(4320 * L_PER_MIN, gt=0.0, description="prefill valve: 4320 l/min ...")
    prefill_rated_dp_Pa: float = Field(0.3 * BAR, gt=0.0, description="... at 0.3 bar (est.)")
    decompression_rated_flow_m3_s: float = Field(480 * L_PER_MIN, gt=0.0, description="decompression: 480 l/min ...")
    decompression_rated_dp_Pa: float = Field(50 * BAR, gt=0.0, description="... at 50 bar (est.)")
    decompression_laminar_dp_Pa: float = Field(
        2 * BAR, gt=0.0, description="decompression orifice flow is linear below this Δp, Pa (added)"
    )


class ValveConfig(_Section):
    """Servo valve YB1 (Rexroth 4WRL16 class), P→A edge feeding the main cylinder in BL."""

    rated_flow_m3_s: float = Field(
        290 * L_PER_MIN,
        gt=0.0,
        description="Q_N at rated Δp per edge; calibrated so that BL runs ≈10 mm/s at 12.8 mA without load "
        "(plant-model.md quotes 200 l/min size-16 class before calibration)",
    )
    rated_dp_Pa: float = Field(5 * BAR, gt=0.0, description="Δp of the rated flow, Pa")
    laminar_dp_Pa: float = Field(2 * BAR, gt=0.0, description="flow is linear (laminar) in Δp below this, Pa")
    max_current_mA: float = Field(40.0, gt=0.0, description="current for the fully open spool, mA")
    dead_band_mA: float = Field(0.5, ge=0.0, description="current below which the spool stays closed, mA")
    natural_frequency_Hz: float = Field(25.0, gt=0.0, description="spool 2nd-order natural frequency, Hz")
    damping_ratio: float = Field(0.7, gt=0.0, description="spool damping ratio")
    full_stroke_time_s: float = Field(0.030, gt=0.0, description="rate limit: 0→100 % spool travel in this time, s")
    compensator_enabled: bool = Field(
        False, description="pressure compensator in series with YB1 (paper); off so the source switching shows"
    )
    compensator_dp_Pa: float = Field(10 * BAR, gt=0.0, description="Δp the compensator holds across YB1, Pa (added)")
    compensator_time_constant_s: float = Field(0.005, gt=0.0, description="compensator first-order lag, s (added)")

    @model_validator(mode="after")
    def _dead_band_below_max(self) -> ValveConfig:
        _ordered("valve", [("dead_band_mA", self.dead_band_mA, "max_current_mA", self.max_current_mA, "")])
        return self


class SourceConfig(_Section):
    """The five-stage accumulator pressure source feeding YB1, with its stage-switching logic."""

    precharge_Pa: list[float] = Field(
        [35 * BAR, 65 * BAR, 95 * BAR, 125 * BAR, 155 * BAR],
        description="gas pre-charge of stages 1..5, Pa (paper), strictly increasing",
    )
    charge_ratio: float = Field(1.6, gt=1.0, le=4.0, description="charged pressure / pre-charge (est.)")
    gas_volume_m3: float = Field(0.100, gt=0.0, description="accumulator volume of each stage, m³ (est.)")
    polytropic_index: float = Field(1.4, ge=1.0, le=1.67, description="gas polytropic index (adiabatic)")
    supply_time_constant_s: float = Field(0.010, gt=0.0, description="valve inlet pressure lag behind the stage, s")
    switch_up_margin_Pa: float = Field(15 * BAR, gt=0.0, description="switch up when p_k − p_m falls below this, Pa")
    switch_down_margin_Pa: float = Field(
        45 * BAR, gt=0.0, description="switch down when p_(k−1) − p_m exceeds this, Pa"
    )
    min_switch_interval_s: float = Field(0.020, ge=0.0, description="stage switches at least this far apart, s")
    charge_pump_flow_m3_s: float = Field(
        150 * L_PER_MIN,
        ge=0.0,
        description="charging pumps P3/P4 refill stages (highest first) to charge, m³/s (added; sized so that "
        "back-to-back strokes, ≈ 5.5 l from the source every 2.6 s, do not drain it)",
    )

    @field_validator("precharge_Pa")
    @classmethod
    def _five_increasing(cls, v: list[float]) -> list[float]:
        if len(v) != 5:
            raise ValueError(f"needs exactly 5 pre-charge pressures (one per stage), got {len(v)}")
        if any(p <= 0 for p in v):
            raise ValueError("pre-charge pressures must be positive")
        if any(b <= a for a, b in pairwise(v)):
            raise ValueError("pre-charge pressures must be strictly increasing from stage 1 to stage 5")
        return v

    @model_validator(mode="after")
    def _hysteresis(self) -> SourceConfig:
        _ordered(
            "source",
            [
                (
                    "switch_up_margin_Pa",
                    self.switch_up_margin_Pa,
                    "switch_down_margin_Pa",
                    self.switch_down_margin_Pa,
                    ", or the source chatters between stages",
                )
            ],
        )
        return self


class PumpConfig(_Section):
    """Servo pump P1 of the fast circuit (fixed displacement, servo-motor speed control)."""

    displacement_m3_per_rev: float = Field(100e-6, gt=0.0, description="displacement D_p (100 cm³/rev), m³ (est.)")
    max_speed_rpm: float = Field(2500.0, gt=0.0, description="speed limit ±, rpm (est.)")
    max_accel_rpm_per_s: float = Field(50_000.0, gt=0.0, description="speed slew limit, rpm/s (est.)")
    time_constant_s: float = Field(0.005, gt=0.0, description="speed loop time constant τ_n, s (est.)")
    leakage_m3_s_per_Pa: float = Field(
        1.7e-12, ge=0.0, description="pump/valve leakage C_Lp out of the fast cylinder (≈1 l/min at 100 bar) (added)"
    )


class FastCylinderConfig(_Section):
    """The two fast (return/approach) cylinders that lift the slide, fed by P1."""

    area_m2: float = Field(0.0245, gt=0.0, description="fast cylinder area A_f (2 × Ø125 mm), m² (est.)")
    dead_volume_m3: float = Field(0.010, gt=0.0, description="oil volume at x = 0 incl. lines, V_f0, m³ (est.)")
    container_modulus_Pa: float = Field(5e9, gt=0.0, description="cylinder/hose compliance as a modulus, Pa")
    relief_pressure_Pa: float = Field(250 * BAR, gt=0.0, description="relief valve: p_f clamp, Pa")


class EjectionConfig(_Section):
    """The part ejection in FR: a force pulse on the slide when it passes a position going down."""

    force_N: float = Field(-50e3, description="pulse force on the slide, N (− pushes it down) (est.)")
    duration_s: float = Field(0.070, gt=0.0, description="pulse length T_ej, s (est.)")
    trigger_position_m: float = Field(
        0.035, gt=0.0, description="fires when the slide passes x_ej going down, m (est.)"
    )


class SensorConfig(_Section):
    """Balluff BTL7 magnetostrictive position sensor."""

    sample_period_s: float = Field(500e-6, gt=0.0, description="sampling period, s")
    delay_samples: int = Field(1, ge=0, le=16, description="output delay in samples")
    resolution_m: float = Field(1e-6, gt=0.0, description="quantisation step, m")
    noise_std_m: float = Field(2e-6, ge=0.0, description="white noise σ per sample, m")
    nonlinearity_m: float = Field(50e-6, ge=0.0, description="amplitude of the smooth non-linearity, m")
    nonlinearity_period_m: float = Field(
        0.100, gt=0.0, description="non-linearity = amplitude · sin(2π x / period), m (added: one period per stroke)"
    )


class SlugConfig(_Section):
    """An object lying on the die (die protection scenario): contacted before the tool closes."""

    thickness_m: float = Field(0.0, ge=0.0, description="slug thickness; 0 = no slug, m")
    stiffness_N_per_m: float = Field(20e9, gt=0.0, description="stiff spring of the slug contact, N/m (est.)")


class PlantConfig(BaseModel):
    """Every parameter of the press plant model (``config/plant.toml``); defaults = plant-model.md."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    slide: SlideConfig = Field(default_factory=SlideConfig, description="slide mechanics")
    frame: FrameConfig = Field(default_factory=FrameConfig, description="frame / crown compliance")
    tool: ToolConfig = Field(default_factory=ToolConfig, description="tool set")
    part: PartConfig = Field(default_factory=PartConfig, description="part and its force–stroke curve")
    oil: OilConfig = Field(default_factory=OilConfig, description="oil and entrained air")
    main_cylinder: MainCylinderConfig = Field(default_factory=MainCylinderConfig, description="main cylinder circuit")
    valve: ValveConfig = Field(default_factory=ValveConfig, description="servo valve YB1")
    source: SourceConfig = Field(default_factory=SourceConfig, description="five-stage accumulator source")
    pump: PumpConfig = Field(default_factory=PumpConfig, description="servo pump P1")
    fast_cylinder: FastCylinderConfig = Field(default_factory=FastCylinderConfig, description="fast cylinders")
    ejection: EjectionConfig = Field(default_factory=EjectionConfig, description="FR ejection pulse")
    sensor: SensorConfig = Field(default_factory=SensorConfig, description="BTL7 position sensor")
    slug: SlugConfig = Field(default_factory=SlugConfig, description="slug on the die")

    @property
    def slug_thickness_m(self) -> float:
        """Shortcut for ``slug.thickness_m`` (0 = no slug)."""
        return self.slug.thickness_m

    def with_slug(self, thickness_m: float) -> PlantConfig:
        """A copy with a slug of this thickness on the die (validated)."""
        return PlantConfig.model_validate(
            {**self.model_dump(), "slug": {**self.slug.model_dump(), "thickness_m": thickness_m}}
        )

    @model_validator(mode="after")
    def _cross_section(self) -> PlantConfig:
        errs = cross_section_errors(self)
        if errs:
            raise KeyedError(errs)
        return self


def cross_section_errors(cfg: PlantConfig) -> list[tuple[str | tuple[str, ...], str]]:
    """Checks that involve several sections; each gives (candidate dotted keys, reason).

    The reason names every key involved, since the error is reported under whichever of
    them a file set.
    """
    errs: list[tuple[str | tuple[str, ...], str]] = []
    tool, part, stroke = cfg.tool, cfg.part, cfg.slide.stroke_m
    end = tool.touch_position_m + tool.clamp_travel_m + part.thickness_m
    if end >= stroke:
        errs.append(
            (
                ("tool.touch_position_m", "part.thickness_m", "tool.clamp_travel_m", "slide.stroke_m"),
                f"tool.touch_position_m + tool.clamp_travel_m + part.thickness_m = {end:.4g} m "
                f"must stay inside slide.stroke_m ({stroke} m)",
            )
        )
    if cfg.slug.thickness_m >= tool.touch_position_m:
        errs.append(
            (
                ("slug.thickness_m", "tool.touch_position_m"),
                f"slug.thickness_m ({cfg.slug.thickness_m} m) must be less than "
                f"tool.touch_position_m ({tool.touch_position_m} m)",
            )
        )
    if cfg.ejection.trigger_position_m >= stroke:
        errs.append(
            (
                ("ejection.trigger_position_m", "slide.stroke_m"),
                f"ejection.trigger_position_m must be inside slide.stroke_m ({stroke} m)",
            )
        )
    # The return mapping has a unique solution only while the contact is stiffer than the
    # steepest softening of the force–stroke curve (otherwise the part would snap through).
    soft = max(
        (1.0 - part.decay_end_level) / (part.decay_end_ratio - part.peak_ratio),
        1.5 * (part.decay_end_level - part.residual_level) / (part.breakthrough_ratio - part.decay_end_ratio),
    )
    k_soft = part.blanking_force_N * soft / part.thickness_m
    if tool.contact_stiffness_N_per_m <= k_soft:
        errs.append(
            (
                ("tool.contact_stiffness_N_per_m", "part.thickness_m", "part.tensile_strength_Pa", "part.cut_length_m"),
                f"tool.contact_stiffness_N_per_m ({tool.contact_stiffness_N_per_m:.3g} N/m) must exceed the part's "
                f"steepest softening F_S·|f′|/t = {k_soft:.3g} N/m, else the elastic–plastic contact has no "
                "unique solution",
            )
        )
    top = max(cfg.source.precharge_Pa) * cfg.source.charge_ratio
    if cfg.main_cylinder.relief_pressure_Pa <= 0.5 * top:
        errs.append(
            (
                ("main_cylinder.relief_pressure_Pa", "source.precharge_Pa"),
                f"main_cylinder.relief_pressure_Pa is below half the highest source pressure ({top:.3g} Pa): "
                "check units (Pa)",
            )
        )
    return errs


# --------------------------------------------------------------------------
# Loading: TOML files deep-merged in order (fbpress.runtime.tomlfile), with provenance for error messages.
# --------------------------------------------------------------------------
DEFAULTS_NAME = DEFAULTS


def load_plant_config(path: str | Path | None = None, overrides: Iterable[str | Path] = ()) -> PlantConfig:
    """Load the plant config: built-in defaults, then ``path``, then each override file, deep-merged in order.

    Parameters
    ----------
    path
        A plant TOML file (e.g. ``config/plant.toml``); ``None`` starts from the built-in defaults.
    overrides
        Part-variant or other partial TOML files, merged on top in order (later wins).

    Returns
    -------
    PlantConfig
        The validated config.

    Raises
    ------
    PlantConfigError
        Listing every problem as ``FILE: dotted.key: reason``, the file being the one that set
        the offending key (``<defaults>`` if no file did).
    """
    files = ([Path(path)] if path is not None else []) + [Path(p) for p in overrides]
    try:
        # the defaults are the first layer (an empty one), so a key no file set is reported as theirs
        layers = [(DEFAULTS_NAME, {})] + [(str(f), read_toml(f)) for f in files]
        return validate_toml(PlantConfig, merge_toml(layers), show_input=True)
    except TomlError as e:
        raise PlantConfigError([(p.file, p.key, p.reason) for p in e.problems]) from None


def oscillator_limits(cfg: PlantConfig) -> dict[str, float]:
    """Highest angular frequencies (rad/s) of the stiff sub-systems, for the step-size check."""
    m_s, m_c = cfg.slide.mass_kg, cfg.frame.modal_mass_kg
    k_contact = cfg.tool.contact_stiffness_N_per_m + cfg.slug.stiffness_N_per_m
    k_oil = cfg.oil.bulk_modulus_Pa * cfg.main_cylinder.area_m2**2 / cfg.main_cylinder.dead_volume_m3
    return {
        "slide on contact + oil": math.sqrt((k_contact + k_oil) / m_s),
        "crown on contact + frame": math.sqrt((k_contact + cfg.frame.stiffness_N_per_m) / m_c),
        "valve spool": 2 * math.pi * cfg.valve.natural_frequency_Hz,
    }
