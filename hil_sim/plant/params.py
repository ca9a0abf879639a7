"""From a :class:`PlantConfig` to the flat parameter vector and the rest state the equations use."""

from __future__ import annotations

import math

from fbpress.hil_sim.plant.config import PlantConfig
from fbpress.hil_sim.plant.equations import PARAM_NAMES, STATE_NAMES


def parameter_vector(cfg: PlantConfig) -> list[float]:
    """The parameters of one plant, in :data:`~fbpress.hil_sim.plant.equations.PARAM_NAMES` order (SI)."""
    sl, fr, tl, pt, oil = cfg.slide, cfg.frame, cfg.tool, cfg.part, cfg.oil
    mc, vl, src, pu, fc = cfg.main_cylinder, cfg.valve, cfg.source, cfg.pump, cfg.fast_cylinder
    w_v = 2.0 * math.pi * vl.natural_frequency_Hz
    vals = {
        "m_s": sl.mass_kg,
        "g": sl.gravity_m_s2,
        "F_C": sl.coulomb_friction_N,
        "c_v": sl.viscous_friction_N_s_per_m,
        "eps_v": sl.friction_smoothing_m_s,
        "stroke": sl.stroke_m,
        "m_c": fr.modal_mass_kg,
        "K_j": fr.stiffness_N_per_m,
        "c_j": 2.0 * fr.damping_ratio * math.sqrt(fr.stiffness_N_per_m * fr.modal_mass_kg),
        "x_touch": tl.touch_position_m,
        "s_cl": tl.clamp_travel_m,
        "K_c": tl.contact_stiffness_N_per_m,
        "T_h": tl.vring_counter_ramp_s,
        "t_part": pt.thickness_m,
        "F_S": pt.blanking_force_N,
        "F_RG": pt.vring_force_N + pt.counter_force_N,
        "xi_pk": pt.peak_ratio,
        "xi_d": pt.decay_end_ratio,
        "L_d": pt.decay_end_level,
        "xi_b": pt.breakthrough_ratio,
        "L_r": pt.residual_level,
        "E_oil": oil.bulk_modulus_Pa,
        "alpha0": oil.free_air_fraction,
        "p_air_ref": oil.air_reference_pressure_abs_Pa,
        "n_air": oil.air_polytropic_index,
        "p_atm": oil.atmospheric_pressure_Pa,
        "p_cav": oil.cavitation_pressure_Pa,
        "A_m": mc.area_m2,
        "V_m0": mc.dead_volume_m3,
        "E_cm": mc.container_modulus_Pa,
        "C_L": mc.leakage_m3_s_per_Pa,
        "p_relief_m": mc.relief_pressure_Pa,
        "p_T": mc.tank_pressure_Pa,
        "C_pf": mc.prefill_rated_flow_m3_s / math.sqrt(mc.prefill_rated_dp_Pa),
        "C_dec": mc.decompression_rated_flow_m3_s / math.sqrt(mc.decompression_rated_dp_Pa),
        "dp_lam_dec": mc.decompression_laminar_dp_Pa,
        "k_v": vl.rated_flow_m3_s / math.sqrt(vl.rated_dp_Pa),
        "dp_lam_v": vl.laminar_dp_Pa,
        "I_db": vl.dead_band_mA,
        "I_span": vl.max_current_mA - vl.dead_band_mA,
        "w_v": w_v,
        "z_v": vl.damping_ratio,
        "yd_max": 1.0 / vl.full_stroke_time_s,
        "comp_on": 1.0 if vl.compensator_enabled else 0.0,
        "dp_comp": vl.compensator_dp_Pa,
        "tau_comp": vl.compensator_time_constant_s,
        **{f"p0_{k + 1}": p for k, p in enumerate(src.precharge_Pa)},
        "V_acc": src.gas_volume_m3,
        "V_chg": charged_gas_volume(cfg),
        "n_gas": src.polytropic_index,
        "tau_s": src.supply_time_constant_s,
        "dp_up": src.switch_up_margin_Pa,
        "dp_down": src.switch_down_margin_Pa,
        "t_sw_min": src.min_switch_interval_s,
        "q_chg": src.charge_pump_flow_m3_s,
        "D_p": pu.displacement_m3_per_rev,
        "n_max": pu.max_speed_rpm,
        "nd_max": pu.max_accel_rpm_per_s,
        "tau_n": pu.time_constant_s,
        "C_Lp": pu.leakage_m3_s_per_Pa,
        "A_f": fc.area_m2,
        "V_f0": fc.dead_volume_m3,
        "E_cf": fc.container_modulus_Pa,
        "p_relief_f": fc.relief_pressure_Pa,
        "F_ej": cfg.ejection.force_N,
        "T_ej": cfg.ejection.duration_s,
        "x_ej": cfg.ejection.trigger_position_m,
        "slug_t": cfg.slug.thickness_m,
        "K_slug": cfg.slug.stiffness_N_per_m,
    }
    assert set(vals) == set(PARAM_NAMES), set(vals) ^ set(PARAM_NAMES)
    return [float(vals[name]) for name in PARAM_NAMES]


def charged_gas_volume(cfg: PlantConfig) -> float:
    """Gas volume of a charged stage: ``p = charge_ratio · p0`` polytropically from ``V_acc``."""
    src = cfg.source
    return src.gas_volume_m3 / src.charge_ratio ** (1.0 / src.polytropic_index)


def rest_state(cfg: PlantConfig) -> list[float]:
    """The state after :meth:`Plant.reset`: slide resting on the BDC stop, pressures at rest, source charged."""
    st = dict.fromkeys(STATE_NAMES, 0.0)
    vg = charged_gas_volume(cfg)
    for k in range(1, 6):
        st[f"vg{k}"] = vg
    st["p_s"] = cfg.source.precharge_Pa[0] * cfg.source.charge_ratio
    st["p_m"] = cfg.main_cylinder.tank_pressure_Pa
    st["stage"] = 1.0
    st["t_sw"] = cfg.source.min_switch_interval_s  # a switch may happen at once
    st["h"] = 1.0
    st["forces_cmd"] = 1.0
    return [st[name] for name in STATE_NAMES]
