"""The plant equations, written once, for one plant, in plain scalar Python.

:func:`advance` integrates ``n`` fixed substeps of one plant in place by semi-implicit
(symplectic) Euler, reading state, parameters and inputs by position, so the same function runs
interpreted on lists of floats (P = 1, real time) and compiled by numba over ``(P, ·)`` arrays
(:mod:`fbpress.hil_sim.plant.backends`).  Layouts: :data:`STATE_NAMES`, :data:`PARAM_NAMES`,
:data:`INPUT_NAMES` (``tests/hil_sim/test_plant_equations.py`` checks the index literals).
Equations and numerics: docs/plant-model.md.
"""

from __future__ import annotations

import math

STATE_NAMES = (
    "t",  # 0  simulated time, s
    "x",  # 1  slide position, up from BDC, m
    "v",  # 2  slide speed, m/s
    "xc",  # 3  crown (frame) stretch, m
    "vc",  # 4  crown speed, m/s
    "p_m",  # 5  main cylinder pressure, Pa
    "p_f",  # 6  fast cylinder pressure, Pa
    "y",  # 7  YB1 spool position, 0..1
    "yd",  # 8  YB1 spool speed, 1/s
    "n",  # 9  servo pump speed, rpm
    "p_s",  # 10 YB1 inlet pressure, Pa
    "vg1",  # 11 gas volume of source stage 1, m³
    "vg2",  # 12
    "vg3",  # 13
    "vg4",  # 14
    "vg5",  # 15
    "s_p",  # 16 plastic penetration into the part, m (only grows within a stroke)
    "stage",  # 17 selected source stage, 1..5
    "t_sw",  # 18 time since the last source switch, s
    "switches",  # 19 source switches since reset
    "h",  # 20 V-ring/counter force availability, 0..1
    "forces_cmd",  # 21 the V-ring/counter valves' setpoint h follows (the last input), 0..1
    "ej_timer",  # 22 remaining ejection pulse, s
    "dp_c",  # 23 Δp held by the pressure compensator, Pa
    "F_p",  # 24 process force on the slide (down) and the crown (up), N
    "F_slug",  # 25 slug force, N
    "q_v",  # 26 YB1 flow into the main cylinder, m³/s (diagnostic)
)

PARAM_NAMES = (
    "m_s",  # 0
    "g",  # 1
    "F_C",  # 2
    "c_v",  # 3
    "eps_v",  # 4
    "stroke",  # 5
    "m_c",  # 6
    "K_j",  # 7
    "c_j",  # 8
    "x_touch",  # 9
    "s_cl",  # 10
    "K_c",  # 11
    "T_h",  # 12
    "t_part",  # 13
    "F_S",  # 14
    "F_RG",  # 15
    "xi_pk",  # 16
    "xi_d",  # 17
    "L_d",  # 18
    "xi_b",  # 19
    "L_r",  # 20
    "E_oil",  # 21
    "alpha0",  # 22
    "p_air_ref",  # 23  abs
    "n_air",  # 24
    "p_atm",  # 25
    "p_cav",  # 26
    "A_m",  # 27
    "V_m0",  # 28
    "E_cm",  # 29
    "C_L",  # 30
    "p_relief_m",  # 31
    "p_T",  # 32
    "C_pf",  # 33  m³/s/√Pa
    "C_dec",  # 34 m³/s/√Pa
    "dp_lam_dec",  # 35
    "k_v",  # 36  Q_N/√p_N, m³/s/√Pa
    "dp_lam_v",  # 37
    "I_db",  # 38
    "I_span",  # 39
    "w_v",  # 40 rad/s
    "z_v",  # 41
    "yd_max",  # 42
    "comp_on",  # 43
    "dp_comp",  # 44
    "tau_comp",  # 45
    "p0_1",  # 46
    "p0_2",  # 47
    "p0_3",  # 48
    "p0_4",  # 49
    "p0_5",  # 50
    "V_acc",  # 51
    "V_chg",  # 52 gas volume when charged
    "n_gas",  # 53
    "tau_s",  # 54
    "dp_up",  # 55
    "dp_down",  # 56
    "t_sw_min",  # 57
    "q_chg",  # 58
    "D_p",  # 59 m³/rev
    "n_max",  # 60
    "nd_max",  # 61
    "tau_n",  # 62
    "C_Lp",  # 63
    "A_f",  # 64
    "V_f0",  # 65
    "E_cf",  # 66
    "p_relief_f",  # 67
    "F_ej",  # 68
    "T_ej",  # 69
    "x_ej",  # 70
    "slug_t",  # 71
    "K_slug",  # 72
)

INPUT_NAMES = ("pump_rpm_cmd", "valve_mA", "prefill_open", "decompress_open", "eject_enable", "forces_cmd")

# Positions used by the Python-side wrappers (the equations below use literals for speed).
S = {name: i for i, name in enumerate(STATE_NAMES)}
K = {name: i for i, name in enumerate(PARAM_NAMES)}
VG0 = S["vg1"]
P00 = K["p0_1"]


def orifice(dp: float, dp_lam: float) -> float:
    """Turbulent orifice ``sign(Δp)·√|Δp|``, linear (laminar) below ``dp_lam`` and continuous there.

    Multiply by a flow coefficient in m³/(s·√Pa) to get a flow.
    """
    if dp >= dp_lam:
        return math.sqrt(dp)
    if dp <= -dp_lam:
        return -math.sqrt(-dp)
    return dp / math.sqrt(dp_lam)


def bulk_modulus(p: float, E_oil: float, E_c: float, alpha0: float, p_ref: float, n_air: float, p_atm: float) -> float:
    """Effective bulk modulus of aerated oil in a compliant container at gauge pressure ``p``.

    Free air of volume fraction ``alpha0`` at ``p_ref`` (abs) is compressed polytropically:
    ``1/E = [(1−α0)/E_oil + α/(n·p_abs)] / (1−α0+α) + 1/E_c`` with ``α = α0 (p_ref/p_abs)^(1/n)``.
    """
    p_abs = p + p_atm
    if p_abs < 0.05 * p_atm:  # the cavitation clamp keeps p above this; guard the power
        p_abs = 0.05 * p_atm
    a = alpha0 * (p_ref / p_abs) ** (1.0 / n_air)
    inv = ((1.0 - alpha0) / E_oil + a / (n_air * p_abs)) / (1.0 - alpha0 + a) + 1.0 / E_c
    return 1.0 / inv


def blanking_level(xi: float, xi_pk: float, xi_d: float, L_d: float, xi_b: float, L_r: float) -> tuple[float, float]:
    """Normalised blanking force f(ξ) and df/dξ (ξ = plastic penetration / thickness).

    Rise ``1 − (1 − ξ/ξ_pk)²`` to 1 at ξ_pk, linear decay to ``L_d`` at ξ_d, smoothstep drop
    to ``L_r`` at ξ_b (breakthrough), then ``L_r``.
    """
    if xi <= 0.0:
        return 0.0, 2.0 / xi_pk
    if xi < xi_pk:
        r = 1.0 - xi / xi_pk
        return 1.0 - r * r, 2.0 * r / xi_pk
    if xi < xi_d:
        slope = (1.0 - L_d) / (xi_d - xi_pk)
        return 1.0 - slope * (xi - xi_pk), -slope
    if xi < xi_b:
        w = xi_b - xi_d
        u = (xi - xi_d) / w
        return L_d - (L_d - L_r) * u * u * (3.0 - 2.0 * u), -(L_d - L_r) * 6.0 * u * (1.0 - u) / w
    return L_r, 0.0


def contact_force(
    s: float,
    s_p: float,
    h: float,
    F_RG: float,
    s_cl: float,
    K_c: float,
    F_S: float,
    t_part: float,
    xi_pk: float,
    xi_d: float,
    L_d: float,
    xi_b: float,
    L_r: float,
) -> tuple[float, float]:
    """Process force on a closed tool (``s > 0``) and the updated plastic penetration.

    ``F = h·F_RG·S(s/s_cl) + min[K_c(s − s_cl − s_p), F_S f(s_p/t)]`` with S a smoothstep.
    The blanking term is elastic–plastic: ``s_p`` grows only while the elastic trial force
    exceeds the curve (return mapping by Newton on ``K_c(s − s_cl − s_p') = F_S f(s_p'/t)``),
    so unloading and reloading follow the elastic line ``K_c`` at the reached ``s_p``.

    Returns
    -------
    (F, s_p) : tuple of float
        Force, N (pushes the slide down and the crown up), and plastic penetration, m.
    """
    r = s / s_cl
    F = h * F_RG * (1.0 if r >= 1.0 else r * r * (3.0 - 2.0 * r))
    e = s - s_cl - s_p
    if e <= 0.0:
        return F, s_p
    F_el = K_c * e
    f, _df = blanking_level(s_p / t_part, xi_pk, xi_d, L_d, xi_b, L_r)
    if F_el > F_S * f:
        sp = s_p
        for _it in range(3):
            f, df = blanking_level(sp / t_part, xi_pk, xi_d, L_d, xi_b, L_r)
            sp += (K_c * (s - s_cl - sp) - F_S * f) / (K_c + F_S * df / t_part)
        s_p = max(sp, s_p)
        e = s - s_cl - s_p
        F_el = K_c * e if e > 0.0 else 0.0
    return F + F_el, s_p


def advance(st, pa, u, n: int, dt: float) -> None:
    """Integrate ``n`` substeps of ``dt`` of one plant, in place.

    Parameters
    ----------
    st : mutable sequence of float
        State, laid out as :data:`STATE_NAMES`; updated in place.
    pa : sequence of float
        Parameters, laid out as :data:`PARAM_NAMES`.
    u : sequence of float
        Inputs (:data:`INPUT_NAMES`), held constant over the ``n`` substeps; booleans as 0/1.
    n : int
        Number of substeps.
    dt : float
        Substep, s.
    """
    # ---- parameters -------------------------------------------------------------------
    m_s = pa[0]
    g = pa[1]
    F_C = pa[2]
    c_v = pa[3]
    eps_v = pa[4]
    stroke = pa[5]
    m_c = pa[6]
    K_j = pa[7]
    c_j = pa[8]
    x_touch = pa[9]
    s_cl = pa[10]
    K_c = pa[11]
    T_h = pa[12]
    t_part = pa[13]
    F_S = pa[14]
    F_RG = pa[15]
    xi_pk = pa[16]
    xi_d = pa[17]
    L_d = pa[18]
    xi_b = pa[19]
    L_r = pa[20]
    E_oil = pa[21]
    alpha0 = pa[22]
    p_air_ref = pa[23]
    n_air = pa[24]
    p_atm = pa[25]
    p_cav = pa[26]
    A_m = pa[27]
    V_m0 = pa[28]
    E_cm = pa[29]
    C_L = pa[30]
    p_relief_m = pa[31]
    p_T = pa[32]
    C_pf = pa[33]
    C_dec = pa[34]
    dp_lam_dec = pa[35]
    k_v = pa[36]
    dp_lam_v = pa[37]
    I_db = pa[38]
    I_span = pa[39]
    w_v = pa[40]
    z_v = pa[41]
    yd_max = pa[42]
    comp_on = pa[43]
    dp_comp = pa[44]
    tau_comp = pa[45]
    V_acc = pa[51]
    V_chg = pa[52]
    n_gas = pa[53]
    tau_s = pa[54]
    dp_up = pa[55]
    dp_down = pa[56]
    t_sw_min = pa[57]
    q_chg = pa[58]
    D_p = pa[59]
    n_max = pa[60]
    nd_max = pa[61]
    tau_n = pa[62]
    C_Lp = pa[63]
    A_f = pa[64]
    V_f0 = pa[65]
    E_cf = pa[66]
    p_relief_f = pa[67]
    F_ej = pa[68]
    T_ej = pa[69]
    x_ej = pa[70]
    slug_t = pa[71]
    K_slug = pa[72]

    # ---- inputs (constant over the call) ------------------------------------------------
    n_cmd = min(max(u[0], -n_max), n_max)
    spool_cmd = min(max((u[1] - I_db) / I_span, 0.0), 1.0)
    prefill_open = u[2] > 0.5
    decompress = u[3] > 0.5
    eject_enable = u[4] > 0.5
    # the V-ring/counter pressure valves' setpoint, a fraction of the part's forces (the PLC's output)
    forces_cmd = min(max(u[5], 0.0), 1.0)

    # ---- state -------------------------------------------------------------------------
    t = st[0]
    x = st[1]
    v = st[2]
    xc = st[3]
    vc = st[4]
    p_m = st[5]
    p_f = st[6]
    y = st[7]
    yd = st[8]
    rpm = st[9]
    p_s = st[10]
    s_p = st[16]
    stage = int(st[17])
    t_sw = st[18]
    switches = st[19]
    h = st[20]
    ej_timer = st[22]
    dp_c = st[23]
    F_p = st[24]
    F_slug = st[25]
    q_v = st[26]

    w_v2 = w_v * w_v
    dh = dt / T_h

    for _ in range(n):
        # ---- mechanics: slide and crown (velocities first) ---------------------------
        F_fric = F_C * math.tanh(v / eps_v) + c_v * v
        F_eject = F_ej if ej_timer > 0.0 else 0.0
        a = (A_m * p_m + A_f * p_f - F_p - F_slug - F_fric + F_eject) / m_s - g
        v += dt * a
        vc += dt * (F_p + F_slug - K_j * xc - c_j * vc) / m_c
        x_old = x
        x += dt * v
        xc += dt * vc
        if x <= 0.0:  # BDC stop: inelastic
            x = 0.0
            if v < 0.0:
                v = 0.0
        elif x >= stroke:
            x = stroke
            if v > 0.0:
                v = 0.0

        # ---- YB1 spool: 2nd order with rate limit --------------------------------------
        yd += dt * (w_v2 * (spool_cmd - y) - 2.0 * z_v * w_v * yd)
        if yd > yd_max:
            yd = yd_max
        elif yd < -yd_max:
            yd = -yd_max
        y += dt * yd
        if y < 0.0:
            y = 0.0
            if yd < 0.0:
                yd = 0.0
        elif y > 1.0:
            y = 1.0
            if yd > 0.0:
                yd = 0.0

        # ---- YB1 flow from the source into the main cylinder ---------------------------
        dp_avail = p_s - p_m
        if comp_on > 0.5:
            # the compensator throttles the inlet so that YB1 sees dp_comp (if there is that much)
            dp_c += dt * (min(dp_avail, dp_comp) - dp_c) / tau_comp
            dp_v = dp_c if dp_c < dp_avail else dp_avail
        else:
            dp_v = dp_avail
        q_v = k_v * y * orifice(dp_v, dp_lam_v)

        # ---- main cylinder ---------------------------------------------------------------
        q_dec = C_dec * orifice(p_m - p_T, dp_lam_dec) if decompress else 0.0
        if prefill_open:
            # algebraic: the prefill orifice is far too stiff to integrate
            q_net = A_m * v - q_v + q_dec + C_L * p_m
            dp_pf = (q_net / C_pf) ** 2
            p_m = p_T - dp_pf if q_net > 0.0 else p_T + dp_pf
        else:
            E_m = bulk_modulus(p_m, E_oil, E_cm, alpha0, p_air_ref, n_air, p_atm)
            p_m += dt * E_m / (V_m0 + A_m * x) * (q_v - q_dec - C_L * p_m - A_m * v)
        if p_m < p_cav:  # the prefill valve is a check valve: it sucks from the tank
            p_m = p_cav
        elif p_m > p_relief_m:
            p_m = p_relief_m

        # ---- fast circuit: servo pump and fast cylinders ---------------------------------
        nd = (n_cmd - rpm) / tau_n
        if nd > nd_max:
            nd = nd_max
        elif nd < -nd_max:
            nd = -nd_max
        rpm += dt * nd
        E_f = bulk_modulus(p_f, E_oil, E_cf, alpha0, p_air_ref, n_air, p_atm)
        p_f += dt * E_f / (V_f0 + A_f * x) * (D_p * rpm / 60.0 - C_Lp * p_f - A_f * v)
        if p_f < p_cav:  # anti-cavitation check valve
            p_f = p_cav
        elif p_f > p_relief_f:  # relief valve
            p_f = p_relief_f

        # ---- five-stage source -----------------------------------------------------------
        i_sel = 10 + stage  # gas volume slot of the selected stage
        vg = st[i_sel] + dt * q_v
        st[i_sel] = min(max(vg, 1e-3 * V_acc), V_acc)
        if q_chg > 0.0:
            # charging pumps fill the highest stage that is below its charge pressure
            for k in range(5, 0, -1):
                vk = st[10 + k]
                if vk > V_chg:
                    vk -= dt * q_chg
                    st[10 + k] = vk if vk > V_chg else V_chg
                    break
        p_k = pa[45 + stage] * (V_acc / st[i_sel]) ** n_gas
        p_s += dt * (p_k - p_s) / tau_s
        t_sw += dt
        if t_sw >= t_sw_min:
            if stage < 5 and p_k - p_m < dp_up:
                stage += 1
                t_sw = 0.0
                switches += 1.0
            elif stage > 1:
                p_below = pa[44 + stage] * (V_acc / st[9 + stage]) ** n_gas
                if p_below - p_m > dp_down:
                    stage -= 1
                    t_sw = 0.0
                    switches += 1.0

        # ---- ejection pulse: fires once when the slide passes x_ej going down ------------
        if ej_timer > 0.0:
            ej_timer -= dt
        elif eject_enable and x_old > x_ej >= x:
            ej_timer = T_ej

        # ---- process: V-ring/counter, elastic–plastic blanking, slug ---------------------
        s = x - xc - x_touch
        if s < -s_cl:
            s_p = 0.0  # a fresh part is fed before the next stroke
        # the valves follow their setpoint along a ramp (full release or re-arm in T_h)
        h = max(h - dh, forces_cmd) if h > forces_cmd else min(h + dh, forces_cmd)
        if s > 0.0:
            F_p, s_p = contact_force(s, s_p, h, F_RG, s_cl, K_c, F_S, t_part, xi_pk, xi_d, L_d, xi_b, L_r)
        else:
            F_p = 0.0
        if slug_t > 0.0:
            d = s + slug_t
            F_slug = K_slug * d if d > 0.0 else 0.0
        else:
            F_slug = 0.0
        t += dt

    st[0] = t
    st[1] = x
    st[2] = v
    st[3] = xc
    st[4] = vc
    st[5] = p_m
    st[6] = p_f
    st[7] = y
    st[8] = yd
    st[9] = rpm
    st[10] = p_s
    st[16] = s_p
    st[17] = float(stage)
    st[18] = t_sw
    st[19] = switches
    st[20] = h
    st[21] = forces_cmd
    st[22] = ej_timer
    st[23] = dp_c
    st[24] = F_p
    st[25] = F_slug
    st[26] = q_v


def advance_population(S, PA, U, n, dt):
    """Advance every row of the state matrix ``S`` (parameters ``PA``, inputs ``U``); compiled by numba.

    Kept in this file so that numba's on-disk cache of the compiled loop is invalidated
    together with the equations it calls.
    """
    for i in range(S.shape[0]):
        advance(S[i], PA[i], U[i], n, dt)
