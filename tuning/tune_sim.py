"""Strokes and stage evaluations on the population press: what a GA candidate costs.

* :func:`reference_stroke` runs one stroke (P = 1) with the config's gains and keeps, at the
  entry of each stage, a snapshot of the press and of the runtime chain.
* :class:`StageEvaluator` starts P copies of one such snapshot, gives each its own gains for
  that stage, runs the runtime chains and the presses in lockstep at the loop rate until each
  candidate's stage ends (or its horizon passes), and returns the cost of each
  (:mod:`runtime.tuning_bounds` defines it).

The speed error is that of the plant's **true** speed against the profile target the runtime
commanded, sampled at every PLC scan; time for ITAE counts from the stage entry.
"""

from __future__ import annotations

import math
import pickle
from dataclasses import dataclass, field

import numpy as np

from hil_sim.plant import PlantConfig
from hil_sim.plc import PlcConfig
from runtime.config import PressConfig
from runtime.phased import STAGES
from runtime.pid import PidGains
from runtime.stages import Stage
from tuning.tune_chain import RuntimeChain
from tuning.tune_press import PressPopulation, PressSnapshot, steps_per_cycle

__all__ = ["NEXT_STAGE", "ReferenceStroke", "StageCosts", "StageEntry", "StageEvaluator", "reference_stroke"]

NEXT_STAGE = {"FA": Stage.DT, "DT": Stage.BL, "BL": Stage.FR, "FR": Stage.IDLE}
"""The stage a stage ends into on a normal stroke (anything else — FAULT, HALT, a slug — is a failure)."""

_STAGE = {"FA": Stage.FA, "DT": Stage.DT, "BL": Stage.BL, "FR": Stage.FR}

STROKE_CAP_S = 20.0
"""A reference stroke that has not landed after this much simulated time is abandoned."""


@dataclass(frozen=True)
class StageEntry:
    """The press and the runtime at the cycle a stage was entered (the stage known, nothing commanded yet)."""

    stage: str
    t_s: float
    cycle: int
    duration_s: float
    chain: bytes = field(repr=False)
    press: PressSnapshot = field(repr=False)


@dataclass
class ReferenceStroke:
    """One stroke with the config's gains.

    Attributes
    ----------
    entries : dict[str, StageEntry]
        The stages that were entered and ended normally.
    durations_s : dict[str, float]
        Duration of each of them.
    completed : bool
        The stroke landed (FR → IDLE).
    failure : str
        Why not, when it did not ("" otherwise).
    trace : dict[str, numpy.ndarray] or None
        Per-cycle ``t_s, stage, position_m, speed_m_s, target_m_s, pump_rpm, valve_mA, v_true``
        when asked for.
    """

    entries: dict[str, StageEntry]
    durations_s: dict[str, float]
    completed: bool
    failure: str = ""
    trace: dict[str, np.ndarray] | None = None


def reference_stroke(
    config: PressConfig,
    plant_config: PlantConfig,
    *,
    noise_seed: int = 0,
    plc_config: PlcConfig | None = None,
    trace: bool = False,
    max_time_s: float = STROKE_CAP_S,
    stop_after: str | None = None,
) -> ReferenceStroke:
    """Run one stroke from rest on BDC with ``config``'s gains, snapshotting each stage entry.

    Parameters
    ----------
    config : PressConfig
        Runtime config (its gains are the ones flown).
    plant_config : PlantConfig
        The plant.
    noise_seed : int
        Sensor noise stream (see :class:`tuning.tune_press.PressPopulation`).
    plc_config : hil_sim.plc.PlcConfig, optional
        Emulated PLC settings.
    trace : bool
        Also return per-cycle arrays.
    max_time_s : float
        Give up after this much simulated time.
    stop_after : str, optional
        Stop as soon as this stage has ended normally (its entry is all a tuning run needs).

    Returns
    -------
    ReferenceStroke
    """
    press = PressPopulation(plant_config, 1, plc_config=plc_config, noise_seed=noise_seed)
    n_scans = steps_per_cycle(press, config.loop.rate_hz)
    chain = RuntimeChain(config)
    period = chain.period
    pending: dict[str, tuple[float, int, bytes, PressSnapshot]] = {}
    entries: dict[str, StageEntry] = {}
    durations: dict[str, float] = {}
    rows: list[tuple] = []
    ks = np.zeros(1, dtype=np.int8)
    pump, valve, active = np.zeros(1), np.zeros(1), np.zeros(1, dtype=bool)
    prev = Stage.IDLE
    failure = ""
    completed = False
    c = 0
    while True:
        t = c * period
        if t > max_time_s:
            failure = f"no landing within {max_time_s:g} s (stage {prev.name})"
            break
        stage = chain.sense(
            t,
            float(press.position_m[0]),
            press.scans,
            float(press.main_pressure_Pa[0]),
            float(press.fast_pressure_Pa[0]),
            float(press.supply_pressure_Pa[0]),
        )
        if chain.transitioned:
            name = prev.name
            if name in pending:
                t0, c0, blob, snap = pending.pop(name)
                if stage is NEXT_STAGE[name]:
                    entries[name] = StageEntry(name, t0, c0, t - t0, blob, snap)
                    durations[name] = t - t0
            if stage.name in _STAGE:
                pending[stage.name] = (t, c, pickle.dumps(chain, protocol=pickle.HIGHEST_PROTOCOL), press.snapshot(0))
            if stage in (Stage.FAULT, Stage.HALT, Stage.SLUG_RETURN):
                failure = f"{prev.name} → {stage.name} at t = {t:.3f} s (fault code {int(chain.fault)})"
                break
            if prev is Stage.FR and stage is Stage.IDLE:
                completed = True
        chain.act()
        if trace:
            rows.append(
                (t, int(stage), chain.state.position_m, chain.speed_m_s, chain.target_m_s, chain.pump_rpm,
                 chain.valve_mA, float(press.v[0]))
            )
        if completed or (stop_after is not None and stop_after in entries):
            break
        prev = stage
        ks[0], pump[0], valve[0], active[0] = chain.ks, chain.pump_rpm, chain.valve_mA, chain.active
        for _ in range(n_scans):
            press.scan(ks, pump, valve, active)
        c += 1
    tr = None
    if trace:
        cols = ("t_s", "stage", "position_m", "speed_m_s", "target_m_s", "pump_rpm", "valve_mA", "v_true")
        arr = np.array(rows, dtype=float).reshape(-1, len(cols))
        tr = {k: arr[:, j] for j, k in enumerate(cols)}
    return ReferenceStroke(entries, durations, completed, failure, tr)


@dataclass
class StageCosts:
    """Per-candidate results of one evaluation (all ``(n,)`` arrays)."""

    cost: np.ndarray
    criterion: np.ndarray
    overshoot: np.ndarray
    saturation: np.ndarray
    finished: np.ndarray
    duration_s: np.ndarray

    def row(self, i: int) -> dict:
        """Candidate ``i`` as plain numbers (for JSON)."""
        return {
            "cost": float(self.cost[i]),
            "criterion": float(self.criterion[i]),
            "overshoot": float(self.overshoot[i]),
            "saturation": float(self.saturation[i]),
            "finished": bool(self.finished[i]),
            "duration_s": float(self.duration_s[i]),
        }

    @staticmethod
    def concat(parts: list[StageCosts]) -> StageCosts:
        return StageCosts(*(np.concatenate([getattr(p, f) for p in parts]) for f in StageCosts.__dataclass_fields__))


def _time_limit_s(config: PressConfig, stage: str) -> float:
    return getattr(config.stages.time_limit_s, f"{stage.lower()}_s")


class StageEvaluator:
    """The cost of candidate gains for one stage, from one :class:`StageEntry`, many candidates at once.

    Parameters
    ----------
    config : PressConfig
        Runtime config; ``config.tuning`` defines the cost and the horizon.
    plant_config : PlantConfig
        The plant.
    entry : StageEntry
        Where every candidate starts (from :func:`reference_stroke`).
    noise_seed : int
        Sensor noise stream (the one of the reference stroke, so the snapshot continues it).
    plc_config : hil_sim.plc.PlcConfig, optional
        Emulated PLC settings.

    Attributes
    ----------
    horizon_s : float
        Longest time a candidate's stage is simulated.
    evaluations : int
        Candidates evaluated so far.
    """

    def __init__(
        self,
        config: PressConfig,
        plant_config: PlantConfig,
        entry: StageEntry,
        *,
        noise_seed: int = 0,
        plc_config: PlcConfig | None = None,
    ) -> None:
        if entry.stage not in STAGES:
            raise ValueError(f"unknown stage {entry.stage!r}")
        self.config = config
        self.plant_config = plant_config
        self.entry = entry
        self.noise_seed = noise_seed
        self.plc_config = plc_config
        tc = config.tuning
        self.horizon_s = min(_time_limit_s(config, entry.stage), tc.horizon_factor * entry.duration_s)
        self.evaluations = 0
        self._press: PressPopulation | None = None
        pid = getattr(config.control, entry.stage)
        self._limits = (pid.output_min, pid.output_max)

    def _population(self, n: int) -> PressPopulation:
        if self._press is None or n != self._press.P:
            self._press = PressPopulation(self.plant_config, n, plc_config=self.plc_config, noise_seed=self.noise_seed)
        self._press.load(self.entry.press)
        return self._press

    def evaluate(self, gains: np.ndarray) -> StageCosts:
        """Costs of ``gains`` (``(n, 3)``: Kp, Ki, Kd per row, SI), each from the stage entry.

        Raises
        ------
        ValueError
            If ``gains`` is not ``(n, 3)`` of finite non-negative numbers (the row is named).
        """
        g = np.asarray(gains, dtype=float)
        if g.ndim != 2 or g.shape[1] != 3 or g.shape[0] < 1:
            raise ValueError(f"gains must be an (n, 3) array of (Kp, Ki, Kd), got shape {g.shape}")
        bad = ~(np.isfinite(g).all(axis=1) & (g >= 0.0).all(axis=1))
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError(f"gains row {i}: {g[i].tolist()} must be finite and >= 0")
        n = g.shape[0]
        cfg, tc, stage_name = self.config, self.config.tuning, self.entry.stage
        press = self._population(n)
        n_scans = steps_per_cycle(press, cfg.loop.rate_hz)
        chains: list[RuntimeChain] = []
        for i in range(n):
            ch: RuntimeChain = pickle.loads(self.entry.chain)
            ch.use_gains(cfg, stage_name, PidGains(Kp=g[i, 0], Ki=g[i, 1], Kd=g[i, 2]))
            chains.append(ch)

        stage = _STAGE[stage_name]
        nxt = NEXT_STAGE[stage_name]
        plateau = chains[0].profile.plateau(stage)
        direction = 1.0 if plateau > 0 else -1.0
        lo, hi = self._limits
        pump_stage = stage_name != "BL"
        criterion = tc.criterion
        t0 = self.entry.t_s
        period = chains[0].period
        dts = press.scan_period_s

        running = np.ones(n, dtype=bool)  # still in the stage
        finished = np.zeros(n, dtype=bool)  # ended into the next stage
        J = np.zeros(n)
        peak = np.full(n, -math.inf)
        sat_cycles = np.zeros(n)
        cycles = np.zeros(n)
        duration = np.full(n, self.horizon_s)
        ks = np.zeros(n, dtype=np.int8)
        pump, valve, target = np.zeros(n), np.zeros(n), np.zeros(n)
        active = np.zeros(n, dtype=bool)

        c = 0
        while True:
            t = t0 + c * period
            pos, pm, pf, ps = press.position_m, press.main_pressure_Pa, press.fast_pressure_Pa, press.supply_pressure_Pa
            hb = press.scans
            for i in np.flatnonzero(running):
                ch = chains[i]
                if c > 0:
                    s = ch.sense(t, float(pos[i]), hb, float(pm[i]), float(pf[i]), float(ps[i]))
                    if s is not stage:
                        running[i] = False
                        finished[i] = s is nxt
                        duration[i] = t - t0
                        continue
                ch.act()
                if ch.fault:  # the controller refused its input: the runtime would fault
                    running[i] = False
                    duration[i] = t - t0
                    continue
                u = ch.pump_rpm if pump_stage else ch.valve_mA
                cycles[i] += 1.0
                if u <= lo or u >= hi:
                    sat_cycles[i] += 1.0
                ks[i], pump[i], valve[i] = ch.ks, ch.pump_rpm, ch.valve_mA
                active[i], target[i] = ch.active, ch.target_m_s
            if not running.any() or (c + 1) * period > self.horizon_s + 1e-12:
                break
            for _ in range(n_scans):
                press.scan(ks, pump, valve, active)
                v = press.v
                e = np.where(running, target - v, 0.0)
                ae = np.abs(e)
                if criterion == "itae":
                    J += (press.t - t0) * ae * dts
                elif criterion == "iae":
                    J += ae * dts
                else:
                    J += e * e * dts
                peak = np.where(running, np.maximum(peak, direction * (v - plateau)), peak)
            c += 1

        self.evaluations += n
        overshoot = np.maximum(peak, 0.0) / abs(plateau)
        saturation = np.divide(sat_cycles, cycles, out=np.zeros(n), where=cycles > 0)
        J = np.where(np.isfinite(J), J, math.inf)
        cost = J * (1.0 + tc.overshoot_weight * overshoot + tc.saturation_weight * saturation)
        cost = cost + np.where(finished, 0.0, tc.unfinished_penalty)
        return StageCosts(cost, J, overshoot, saturation, finished, duration)
