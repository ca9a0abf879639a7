"""The soft-PLC's output logic, vectorised over a population of presses (for GA tuning).

:meth:`fbpress.hil_sim.plc.SoftPlc.scan` is a scalar object per plant that decodes and
encodes the two DB byte blocks every millisecond; for a population that costs
more than the plant itself.  :class:`PopulationPlc` computes the same actuator
outputs from the same inputs for P plants at once, for a PC that is alive and a
PLC without latched faults (the only situation a tuning run is in):

* commands as the PLC sees them: rounded to REAL (float32, as they travel in
  ``pc_to_plc``), a non-finite value becomes 0, pump clamped to ±pump limit,
  YB1 to 0..valve limit; both 0 unless ``controller_active``;
* decompression from the ``k_bl`` → ``k_fr`` edge until ``p_m`` is below
  ``decompress_done_Pa``, ``decompress_timeout_s`` passed, or ``k_fr`` drops;
* prefill open unless ``k_bl`` or while decompressing, and opening only below
  ``prefill_open_max_Pa`` (the interlock; once open it stays open); ejection while ``k_fr`` and active;
* the tool-zone cap on the upward pump command on the approach (``k_fa``/``k_dt``) above
  ``tool_zone_start_m``, when the slide positions are given.

What is left out: the watchdog, E-stop and reset latches, the stop (a PC that goes inactive
mid-stroke: a fault, which a tuning run never has — between strokes the PC is inactive only in
IDLE), slug detection and the scenario engine.  ``tests/tuning/
test_tune_plc.py`` runs both against the same inputs, scan by scan.
"""

from __future__ import annotations

import numpy as np

from fbpress.hil_sim.plc import PlcConfig

_BAR = 1e5

__all__ = ["KS_BL", "KS_DT", "KS_FA", "KS_FR", "KS_NONE", "PopulationPlc", "ks_code"]

KS_NONE, KS_FA, KS_DT, KS_BL, KS_FR = 0, 1, 2, 3, 4
"""The stage a ``pc_to_plc`` block selects, as a small integer (K_s one-hot → index + 1, none = 0)."""


def ks_code(k_fa: bool, k_dt: bool, k_bl: bool, k_fr: bool) -> int:
    """The PLC's reading of the K_s bits: the first bit set wins, as in :meth:`SoftPlc.scan`."""
    return KS_FA if k_fa else KS_DT if k_dt else KS_BL if k_bl else KS_FR if k_fr else KS_NONE


class PopulationPlc:
    """PLC outputs for P presses; state: decompression timers and the last stage seen.

    Parameters
    ----------
    P : int
        Number of presses.
    config : fbpress.hil_sim.plc.PlcConfig
        The emulated PLC's settings (decompression thresholds, valve limit, pump limit).
    pump_max_rpm : float
        The pump limit when ``config.pump_max_rpm`` is None (the plant's).

    Attributes
    ----------
    pump_rpm_cmd, valve_mA : numpy.ndarray
        ``(P,)`` float outputs of the last scan.
    prefill_open, decompress_open, eject_enable : numpy.ndarray
        ``(P,)`` bool outputs of the last scan.
    forces_cmd : numpy.ndarray
        ``(P,)`` the V-ring/counter setpoint (1, or 0 from BL's decompression to the next FA).
    """

    def __init__(self, P: int, config: PlcConfig | None = None, *, pump_max_rpm: float | None = None) -> None:
        self.config = config or PlcConfig()
        limit = self.config.pump_max_rpm if self.config.pump_max_rpm is not None else pump_max_rpm
        if limit is None or not limit > 0:
            raise ValueError("plc.pump_max_rpm: no pump limit given and none taken from the plant config")
        self.P = int(P)
        self.pump_max_rpm = float(limit)
        self.pump_rpm_cmd = np.zeros(self.P)
        self.valve_mA = np.zeros(self.P)
        self.prefill_open = np.ones(self.P, dtype=bool)
        self.decompress_open = np.zeros(self.P, dtype=bool)
        self.eject_enable = np.zeros(self.P, dtype=bool)
        self.forces_cmd = np.ones(self.P)
        self.decompress_since = np.full(self.P, np.nan)
        self.last_stage = np.zeros(self.P, dtype=np.int8)

    def state(self, i: int = 0) -> dict:
        """Everything of press ``i`` a later :meth:`load` needs (plain floats and bools)."""
        return {
            "pump_rpm_cmd": float(self.pump_rpm_cmd[i]),
            "valve_mA": float(self.valve_mA[i]),
            "prefill_open": bool(self.prefill_open[i]),
            "decompress_open": bool(self.decompress_open[i]),
            "eject_enable": bool(self.eject_enable[i]),
            "forces_cmd": float(self.forces_cmd[i]),
            "decompress_since": float(self.decompress_since[i]),
            "last_stage": int(self.last_stage[i]),
        }

    def load(self, state: dict) -> None:
        """Put every press in the state of one (from :meth:`state`)."""
        for name, value in state.items():
            getattr(self, name)[:] = value

    def scan(
        self,
        t: float,
        ks: np.ndarray,
        pump_rpm: np.ndarray,
        valve_mA: np.ndarray,
        active: np.ndarray,
        p_m: np.ndarray,
        x_m: np.ndarray | None = None,
        preview: tuple[np.ndarray, ...] | None = None,
        heartbeat: int = 0,
        p_f: np.ndarray | None = None,
    ) -> None:
        """One PLC scan at time ``t`` for every press.

        Parameters
        ----------
        t : float
            Plant time of the scan [s].
        ks : numpy.ndarray
            ``(P,)`` int: the stage the command block selects (:func:`ks_code`).
        pump_rpm, valve_mA : numpy.ndarray
            ``(P,)`` commands as the PC wrote them (float64; rounded to REAL here).
        active : numpy.ndarray
            ``(P,)`` bool ``controller_active``.
        p_m : numpy.ndarray
            ``(P,)`` main cylinder pressure at the scan [Pa].
        x_m : numpy.ndarray, optional
            ``(P,)`` the position sensor's reading at the scan [m] (None: no tool-zone cap).
        preview : tuple of numpy.ndarray, optional
            The command preview and the PLC-side damping, ``(pump_rpm_per_s, valve_mA_per_s,
            preview_start_hb, preview_s, damping_rpm_per_Pa, damping_ref_Pa)``, each ``(P,)``; played as
            :meth:`fbpress.hil_sim.plc.SoftPlc.scan` plays them (None: none, and ``p_f`` is not needed).
        heartbeat : int
            The PLC heartbeat of this scan (the preview counts ticks on it).
        p_f : numpy.ndarray, optional
            ``(P,)`` the fast-pressure sensor's reading at the scan [Pa] (the damping's input; with ``preview``).
        """
        cfg = self.config
        pump = pump_rpm.astype(np.float32).astype(np.float64)
        valve = valve_mA.astype(np.float32).astype(np.float64)
        if preview is not None:
            rpm_s, ma_s, start, preview_s, damp, damp_ref = preview
            # the damping as the PLC does it, in its units: REAL rpm/bar × (bar − REAL bar)
            k = (damp * _BAR).astype(np.float32).astype(np.float64)
            ref = (damp_ref / _BAR).astype(np.float32).astype(np.float64)
            pump = pump - k * (p_f / _BAR - ref)
            # as in pc_to_plc: REAL rates, whole ms of preview, heartbeat ticks since the start (DINT wrap)
            ms = np.floor(preview_s * 1e3 + 1e-9)
            ticks = ((heartbeat - start.astype(np.int64) + 0x80000000) & 0xFFFFFFFF) - 0x80000000
            t_play = np.where(ms > 0, np.minimum(np.maximum(ticks, 0) * cfg.scan_period_s, ms * 1e-3), 0.0)
            pump = pump + rpm_s.astype(np.float32).astype(np.float64) * t_play
            valve = valve + ma_s.astype(np.float32).astype(np.float64) * t_play
        pump[~np.isfinite(pump)] = 0.0
        valve[~np.isfinite(valve)] = 0.0
        np.clip(pump, -self.pump_max_rpm, self.pump_max_rpm, out=pump)
        np.clip(valve, 0.0, cfg.valve_max_mA, out=valve)
        if x_m is not None:
            approach = (ks == KS_FA) | (ks == KS_DT)
            cap = approach & (x_m >= cfg.tool_zone_start_m) & (pump > cfg.tool_zone_max_pump_rpm)
            pump = np.where(cap, cfg.tool_zone_max_pump_rpm, pump)
        self.pump_rpm_cmd = np.where(active, pump, 0.0)
        self.valve_mA = np.where(active, valve, 0.0)

        k_fr = ks == KS_FR
        since = self.decompress_since
        start = k_fr & (self.last_stage == KS_BL) & np.isnan(since)
        since = np.where(start, t, since)
        running = ~np.isnan(since)
        done = running & ((p_m < cfg.decompress_done_Pa) | (t - since >= cfg.decompress_timeout_s) | ~k_fr)
        since = np.where(done, np.nan, since)
        self.decompress_since = since
        self.decompress_open = ~np.isnan(since)
        want = (ks != KS_BL) & ~self.decompress_open
        self.prefill_open = want & (self.prefill_open | (p_m < cfg.prefill_open_max_Pa))
        self.eject_enable = k_fr & active
        # the V-ring/counter forces: released with BL's decompression, re-armed for the next stroke's FA
        self.forces_cmd = np.where(start, 0.0, np.where(ks == KS_FA, 1.0, self.forces_cmd))
        self.last_stage = np.where(ks != KS_NONE, ks, self.last_stage).astype(np.int8)
