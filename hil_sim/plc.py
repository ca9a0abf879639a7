"""The S7-1200 program, emulated: one :meth:`SoftPlc.scan` per millisecond of plant time.

Each scan copies ``pc_to_plc`` under its lock, counts the heartbeat, watches the PC's heartbeat,
applies E-stop and ``controller_active``, clamps the commands, drives the discrete valves from the
K_s bits, latches die protection and writes ``plc_to_pc`` (the only place where SI becomes PLC
units), the sample also into its slot of the position ring.  It never computes while holding an
area lock.  The program step by step:
docs/soft-plc.md ("The PLC program"); what a real PLC must do: README, "The PLC owns hard safety".
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import structlog
from pydantic import BaseModel, ConfigDict, Field, model_validator

from fbpress.hil_sim.scenarios import ScenarioEngine
from fbpress.runtime.plc.layout import (
    PC_TO_PLC,
    PLC_TO_PC,
    PcToPlc,
    PlcToPc,
    decode_pc_to_plc,
    decode_plc_to_pc,
    encode_pc_to_plc,
    encode_plc_to_pc,
    ring_slot,
    ring_stamp,
)

log = structlog.get_logger("fbpress.sim.plc")

BAR = 1e5


class PlcConfig(BaseModel):
    """Settings of the emulated S7-1200 program."""

    model_config = ConfigDict(extra="forbid")

    db_plc_to_pc: int = Field(PLC_TO_PC.db, ge=1, le=65535, description="DB number of plc_to_pc (layout default)")
    db_pc_to_plc: int = Field(PC_TO_PLC.db, ge=1, le=65535, description="DB number of pc_to_plc (layout default)")
    scan_period_s: float = Field(1e-3, gt=0.0, le=0.1, description="PLC cycle time, s (one scan per period)")
    watchdog_timeout_s: float = Field(
        0.1, gt=0.0,
        description="longest PC watchdog, s: pc_heartbeat unchanged for longer trips it; the PC's "
        "pc_to_plc.watchdog_ms asks for a shorter one (0 = this)",
    )
    watchdog_min_s: float = Field(
        0.005, gt=0.0, description="shortest PC watchdog the PLC accepts from watchdog_ms, s (shorter is raised to it)"
    )
    pump_max_rpm: float | None = Field(
        None, gt=0.0, description="pump command limit ±rpm; None takes the plant config's pump limit"
    )
    valve_max_mA: float = Field(40.0, gt=0.0, description="YB1 command upper limit, mA (lower limit 0)")
    decompress_done_Pa: float = Field(
        5e5, ge=0.0, description="decompression ends when the main pressure falls below this, Pa"
    )
    decompress_timeout_s: float = Field(
        0.5, gt=0.0,
        description="FR's decompression ends after this at the latest, s (the prefill interlock still holds)",
    )
    prefill_open_max_Pa: float = Field(
        5e5, gt=0.0,
        description="interlock: the prefill valve may open only while the main pressure is below this, Pa "
        "(whatever the K_s bits say; once open it stays open)",
    )
    stop_pump_decel_rpm_s: float = Field(
        40000.0, gt=0.0,
        description="stop: the pump command ramps to 0 at this rate, rpm/s (40000 ≈ 2.7 m/s² of slide "
        "deceleration on the default pump and fast cylinders, below g: the fast cylinders stay pressurised)",
    )
    stop_damping_rpm_per_bar: float = Field(
        35.0, ge=0.0,
        description="stop in FA or FR (the pump carries the slide): the pump command also loses this × the fast "
        "pressure above the share of the slide's weight the main cylinder does not carry, rpm/bar, so that the "
        "fast cylinders' oil spring does not throw the slide back once it has stopped (35 = the runtime's own "
        "PLC-side damping gain, control.pressure_feedback); 0 = the bare ramp",
    )
    stop_hold_s: float = Field(
        0.05, ge=0.0,
        description="stop in DT/BL: the main cylinder is held closed this long (YB1 closes, the slide comes to "
        "rest) before its controlled decompression, s",
    )
    tool_zone_start_m: float = Field(
        0.0505,
        description="speed limit zone: above this slide position the pump's upward command is capped while "
        "the slide approaches the tool (K_s FA or DT, or a stop), m",
    )
    tool_zone_max_pump_rpm: float = Field(
        900.0, gt=0.0,
        description="speed limit zone: cap on the upward pump command, rpm (900 ≈ 61 mm/s on the default "
        "pump and fast cylinders)",
    )
    slug_force_threshold_N: float = Field(
        20e3, gt=0.0, description="die protection: slug force in DT above this sets slug_detected, N"
    )
    auto_mode: bool = Field(True, description="initial operator input: automatic mode selected")
    cycle_start: bool = Field(True, description="initial operator input: cycle start held")

    @model_validator(mode="after")
    def _consistent(self) -> PlcConfig:
        if self.decompress_done_Pa > self.prefill_open_max_Pa:
            raise ValueError(
                "decompress_done_Pa must not exceed prefill_open_max_Pa (FR would end its decompression with the "
                "prefill valve still locked)"
            )
        if self.watchdog_min_s > self.watchdog_timeout_s:
            raise ValueError("watchdog_min_s must not exceed watchdog_timeout_s")
        return self


@dataclass(frozen=True, slots=True)
class SlideBalance:
    """Machine constants the stop under load needs: the net hydraulic force on the slide above its weight.

    A PLC program carries them as commissioning constants; the soft-PLC takes them from the plant
    config (:func:`fbpress.hil_sim.lockstep.plant_slide_balance`).
    """

    main_area_m2: float
    fast_area_m2: float
    weight_N: float

    def net_N(self, main_Pa: float, fast_Pa: float) -> float:  # noqa: N802 - unit suffix
        """Upward hydraulic force on the slide less its weight [N]: what the tool's forces hold."""
        return main_Pa * self.main_area_m2 + fast_Pa * self.fast_area_m2 - self.weight_N

    def fast_excess_Pa(self, main_Pa: float, fast_Pa: float) -> float:  # noqa: N802 - unit suffix
        """Fast pressure above what the fast cylinders must carry: the slide's weight less the main cylinder's
        share [Pa] (< 0: they cannot carry their part; the main cylinder's oil never counts against them)."""
        need_N = max(self.weight_N - main_Pa * self.main_area_m2, 0.0)
        return fast_Pa - need_N / self.fast_area_m2


@dataclass(slots=True)
class OperatorInputs:
    """The operator panel and E-stop chain, as the PLC's inputs see them."""

    auto_mode: bool = True
    cycle_start: bool = True
    estop: bool = False
    fault_reset: bool = False


@dataclass(slots=True)
class PlcOutputs:
    """What one scan drives: the plant's actuator inputs (held until the next scan)."""

    pump_rpm_cmd: float = 0.0
    valve_mA: float = 0.0
    prefill_open: bool = True
    decompress_open: bool = False
    eject_enable: bool = False
    forces_cmd: float = 1.0  #: the V-ring/counter pressure valves' setpoint, a fraction of the part's forces

    def write_into(self, u, i: int = 0) -> None:
        """Copy into element ``i`` of a :class:`fbpress.hil_sim.plant.PlantInputs` (arrays)."""
        u.pump_rpm_cmd[i] = self.pump_rpm_cmd
        u.valve_mA[i] = self.valve_mA
        u.prefill_open[i] = self.prefill_open
        u.decompress_open[i] = self.decompress_open
        u.eject_enable[i] = self.eject_enable
        u.forces_cmd[i] = self.forces_cmd


class PlantReadings(Protocol):
    """The plant quantities the PLC's inputs are wired to (``(P,)`` arrays; element 0 is read)."""

    p_m: np.ndarray
    p_f: np.ndarray
    p_s: np.ndarray
    source_stage: np.ndarray
    slug_force_N: np.ndarray
    # optional: pump_rpm, the servo drive's actual speed (the stop's ramp starts there)

    def sensor_position_m(self) -> np.ndarray: ...


def _finite_or_zero(x: float) -> float:
    return x if math.isfinite(x) else 0.0


def _clamp(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


class SoftPlc:
    """The PLC program around the plant: owns the two DB byte arrays and their locks.

    Parameters
    ----------
    config
        :class:`PlcConfig`; ``pump_max_rpm`` must be resolved (not None) by
        the caller or given here as ``pump_max_rpm``.
    pump_max_rpm
        The pump limit from the plant config (overrides ``config.pump_max_rpm``
        when that is None).
    scenarios
        Fault injection engine consulted every scan (optional).
    slide
        The stop's machine constants (:class:`SlideBalance`, from the plant config); None (a plant
        without a config) lowers the V-ring/counter with the main pressure alone, and says so in the log.

    Attributes
    ----------
    plc_to_pc, pc_to_plc : bytearray
        The DB contents (register these very objects with the S7 server).
    lock_plc_to_pc, lock_pc_to_plc : threading.Lock
        Their area locks (the server must use the same ones).
    inputs : OperatorInputs
        Operator inputs; change them with :meth:`set_inputs` (any thread).
    outputs : PlcOutputs
        The last scan's outputs.
    """

    def __init__(
        self,
        config: PlcConfig | None = None,
        *,
        pump_max_rpm: float | None = None,
        scenarios: ScenarioEngine | None = None,
        slide: SlideBalance | None = None,
    ) -> None:
        self.config = config or PlcConfig()
        self._slide_known = slide is not None  # the machine constants the stop's damping and FR hold need
        if slide is None:
            # a plant without a config (a test double): the stop can only follow the main pressure alone
            log.info("plc_without_slide_constants", rule="V-ring/counter follow the main pressure in a stop")
            slide = SlideBalance(main_area_m2=1.0, fast_area_m2=0.0, weight_N=0.0)
        self.slide = slide
        limit = self.config.pump_max_rpm if self.config.pump_max_rpm is not None else pump_max_rpm
        if limit is None or not limit > 0:
            raise ValueError("plc.pump_max_rpm: no pump limit given and none taken from the plant config")
        self.pump_max_rpm = float(limit)
        self.scenarios = scenarios or ScenarioEngine()
        self.plc_to_pc = bytearray(PLC_TO_PC.size)
        self.pc_to_plc = bytearray(PC_TO_PLC.size)
        self.lock_plc_to_pc = threading.Lock()
        self.lock_pc_to_plc = threading.Lock()
        self.inputs = OperatorInputs(auto_mode=self.config.auto_mode, cycle_start=self.config.cycle_start)
        self.outputs = PlcOutputs()
        self._rx = bytearray(PC_TO_PLC.size)
        self._tx = bytearray(PLC_TO_PC.size)
        self.cmd = PcToPlc()
        self.report = PlcToPc()
        self._inputs_lock = threading.Lock()
        self._reset_until_s: float | None = None
        self.reset()

    def reset(self) -> None:
        """Cold start: counters, latches and DBs cleared (operator inputs kept)."""
        with self.lock_pc_to_plc:
            self.pc_to_plc[:] = bytes(len(self.pc_to_plc))
        # a cold-started block is zero but for its layout version: a read before the first scan is
        # of this layout, never "another" one
        self.report = PlcToPc()
        encode_plc_to_pc(self.report, self._tx)
        with self.lock_plc_to_pc:
            self.plc_to_pc[:] = self._tx
        self.heartbeat = 0
        self.scans = 0
        self.t = 0.0
        self._last_pc_hb: int | None = None
        self._pc_silent_s = math.inf  # PLC time since pc_heartbeat last changed (own stalls not counted)
        self._t_prev: float | None = None
        self._pc_armed = False  # the PC heartbeat has been seen changing since start / reset
        self.catching_up = False  # set by a real-time driver while it runs overdue scans back to back
        self.watchdog_s = self.config.watchdog_timeout_s
        # stop sequence (outputs not live): the stage it began in, when, and where the decompression stands
        self.stop_stage: str | None = None
        self._stop_since: float | None = None
        self._stop_ramp_rpm = 0.0  # the stop's pump ramp (the command less its damping)
        self._live_stage: str | None = None
        self.prefill_locked = False
        self.pc_alive = False
        self.watchdog_tripped = False
        self.fault_latched = False
        self.slug_detected = False
        self._last_stage: str | None = None
        self._decompress_since: float | None = None
        self._forces_released = False  # the V-ring/counter forces released (BL's end or a stop) until FA
        self._decompress_net0: float | None = None  # the net force the tool held when a stop's decompression began
        self.outputs_live = False

    # -- operator side (any thread) -------------------------------------------
    def set_inputs(self, **values: bool) -> None:
        """Set operator inputs by name (``auto_mode``, ``cycle_start``, ``estop``, ``fault_reset``).

        Raises
        ------
        KeyError
            For a name that is not an operator input (nothing is changed).
        """
        unknown = [k for k in values if k not in OperatorInputs.__slots__]
        if unknown:
            raise KeyError(f"not operator inputs: {', '.join(unknown)} (known: {', '.join(OperatorInputs.__slots__)})")
        with self._inputs_lock:
            for k, v in values.items():
                setattr(self.inputs, k, bool(v))

    def pulse_reset(self, duration_s: float = 0.05) -> None:
        """Hold ``fault_reset`` for ``duration_s`` of plant time, then release it (an operator press)."""
        with self._inputs_lock:
            self.inputs.fault_reset = True
            self._reset_until_s = self.t + duration_s

    # -- the scan ---------------------------------------------------------------
    def scan(self, t: float, plant: PlantReadings) -> PlcOutputs:
        """One PLC cycle at plant time ``t``: read the PC block, run the logic, write the PLC block.

        Returns
        -------
        PlcOutputs
            The actuator values to hold until the next scan (also :attr:`outputs`).
        """
        cfg = self.config
        with self.lock_pc_to_plc:
            self._rx[:] = self.pc_to_plc
        cmd = decode_pc_to_plc(self._rx, self.cmd)
        self.t = t
        self.scans += 1

        with self._inputs_lock:
            if self._reset_until_s is not None and t >= self._reset_until_s:
                self.inputs.fault_reset = False
                self._reset_until_s = None
            i = self.inputs
            inp = OperatorInputs(i.auto_mode, i.cycle_start, i.estop, i.fault_reset)

        stage = "FA" if cmd.k_fa else "DT" if cmd.k_dt else "BL" if cmd.k_bl else "FR" if cmd.k_fr else None
        sc = self.scenarios
        sc.update(t, stage)
        estop = inp.estop or sc.estop
        if not sc.heartbeat_frozen:
            self.heartbeat = (self.heartbeat + 1) & 0xFFFFFFFF

        # PC watchdog: alive while its heartbeat keeps changing, for as long as the PC asked
        # (pc_to_plc.watchdog_ms, within watchdog_min_s..watchdog_timeout_s).  Silence is PLC time
        # between scans; a driver catching up on its own stall does not charge that stall to the PC.
        step = cfg.scan_period_s if self._t_prev is None else t - self._t_prev
        self._t_prev = t
        self.watchdog_s = self._watchdog_s(cmd.watchdog_ms)
        if cmd.pc_heartbeat != self._last_pc_hb:
            if self._last_pc_hb is not None:
                self._pc_armed = True
                self._pc_silent_s = 0.0
            self._last_pc_hb = cmd.pc_heartbeat
        elif not self.catching_up:
            self._pc_silent_s += step
        fresh = self._pc_silent_s <= self.watchdog_s
        if self._pc_armed and not fresh and not self.watchdog_tripped:
            self.watchdog_tripped = True
            log.warning("pc_watchdog_tripped", t_s=round(t, 6), stalled_s=round(self._pc_silent_s, 6))
        self.pc_alive = self._pc_armed and fresh

        if estop and not self.fault_latched:
            self.fault_latched = True
            log.warning("estop", t_s=round(t, 6))
        if inp.fault_reset:
            if self.watchdog_tripped:
                # Disarm until the PC is seen alive again: commands stay blocked till then.
                self.watchdog_tripped = False
                self._pc_armed = False
                self.pc_alive = False
                log.info("pc_watchdog_reset", t_s=round(t, 6))
            if self.fault_latched and not estop:
                self.fault_latched = False
                log.info("fault_reset", t_s=round(t, 6))
            if self.slug_detected and not cmd.k_dt:
                self.slug_detected = False

        live = self.pc_alive and not self.watchdog_tripped and not self.fault_latched and not estop
        live = live and cmd.controller_active
        p_m, p_f = float(plant.p_m[0]), float(plant.p_f[0])
        x_m = float(plant.sensor_position_m()[0])  # once per scan: the one BTL7 sample of this scan
        out = self.outputs
        if live:
            pump, valve = self._played(cmd, p_f / BAR)
            rpm = _clamp(_finite_or_zero(pump), -self.pump_max_rpm, self.pump_max_rpm)
            out.valve_mA = _clamp(_finite_or_zero(valve), 0.0, cfg.valve_max_mA)
            self._stop_since = None
            self.stop_stage = None
            self._live_stage = stage
        else:
            if self._stop_since is None:
                self._stop_since = t
                self.stop_stage = self._live_stage if self.outputs_live else None
                if self.stop_stage is not None:
                    log.debug("stop", t_s=round(t, 6), stage=self.stop_stage, main_bar=round(p_m / BAR, 1))
            # The stop: YB1 closes at once (that is the hold), the pump decelerates along a ramp.
            # A PC that ends a stroke on purpose (inactive, no fault code) has already brought the
            # slide to rest: its 0 is applied as it is.
            faulted = self.watchdog_tripped or self.fault_latched or estop or cmd.fault_code != 0 or not self.pc_alive
            start = self._stop_ramp_rpm if t != self._stop_since else out.pump_rpm_cmd
            if faulted and t == self._stop_since:
                # The drive's quick stop ramps from the speed the pump has, not from the last command (a
                # pump still accelerating toward it would keep accelerating until the ramp met it); the
                # servo drive reports its actual speed to the PLC.
                actual = getattr(plant, "pump_rpm", None)
                if actual is not None and math.isfinite(float(actual[0])):
                    start = float(actual[0])
            decel = (cfg.stop_pump_decel_rpm_s if faulted else math.inf) * step
            rpm = self._stop_ramp_rpm = _clamp(0.0, start - decel, start + decel)
            if faulted and self.stop_stage in ("FA", "FR") and self._slide_known:
                # The ramp alone stops a moving slide on the fast cylinders' oil, which then throws it back
                # (≈ 11 Hz): the pump also lets out (or in) oil in proportion to the fast cylinders' force
                # above the share of the slide's weight the main cylinder does not carry, so the slide comes
                # to rest in balance on them instead of springing off them (and they are never pumped below
                # empty while the main cylinder's oil holds the slide).
                excess_bar = self.slide.fast_excess_Pa(p_m, p_f) / BAR
                rpm = _clamp(rpm - cfg.stop_damping_rpm_per_bar * excess_bar, -self.pump_max_rpm, self.pump_max_rpm)
            out.valve_mA = 0.0
        # PLC-side speed limit on the approach to the tool (FA, DT, or a stop), whoever commands.
        approach = cmd.k_fa or cmd.k_dt or not live
        if approach and x_m >= cfg.tool_zone_start_m and rpm > cfg.tool_zone_max_pump_rpm:
            rpm = cfg.tool_zone_max_pump_rpm
        out.pump_rpm_cmd = rpm
        self.outputs_live = live

        # Discrete valves.  Live: they follow the K_s bits.  Stopped: by the stage the stop began in
        # (docs/soft-plc.md, "The stop"), never by what a dead PC's last block said.
        if cmd.k_fr and self._last_stage == "BL" and self._decompress_since is None and live:
            self._decompress_since = t
            self._forces_released = True  # BL's end: the V-ring/counter go with it (re-armed in the next FA)
        if self._decompress_since is not None and (
            p_m < cfg.decompress_done_Pa or t - self._decompress_since >= cfg.decompress_timeout_s
            or not cmd.k_fr or not live
        ):
            self._decompress_since = None
        holding = not live and self.stop_stage in ("DT", "BL")
        net_N = self.slide.net_N(p_m, p_f)
        if holding:
            # Hold the main cylinder closed, then decompress it through the metered decompression
            # valve (its rate is set by that orifice) while the V-ring/counter follow the net force down
            # (_forces); a decompression begun under load goes on below decompress_done_Pa for as long
            # as main and fast cylinders together lift more than the slide's weight (released then, the
            # tool's forces would let that excess throw the slide up). The prefill stays shut until the
            # PC is live again.
            out.decompress_open = t - self._stop_since >= cfg.stop_hold_s and (
                p_m >= cfg.decompress_done_Pa
                or (self._decompress_net0 is not None and not self._forces_released and net_N > 0.0)
            )
            want_prefill = False
        else:
            out.decompress_open = self._decompress_since is not None or (
                not live and p_m >= cfg.decompress_done_Pa and self.stop_stage is not None
            )
            # The prefill valve stays shut while the main cylinder decompresses: opening it at
            # once would dump p_m before the V-ring/counter forces are released, and those
            # (3.6 MN on the default part) would slam the slide down.
            want_prefill = not cmd.k_bl and not out.decompress_open
            if (not live and self.stop_stage == "FR" and self._slide_known and not out.prefill_open
                    and self.slide.fast_excess_Pa(0.0, p_f) < 0.0):
                # a stop in FR before the prefill opened, while the fast cylinders cannot carry the slide (empty
                # after BL): the main cylinder's oil holds it, so the prefill stays shut (once open, the main
                # cylinder is empty and shutting it would stop a falling slide on that column alone)
                want_prefill = False
        # Interlock: the prefill valve opens only below prefill_open_max_Pa (a poppet that cannot be
        # pushed open against the main pressure); once open it stays open.
        self.prefill_locked = want_prefill and not out.prefill_open and p_m >= cfg.prefill_open_max_Pa
        out.prefill_open = want_prefill and (out.prefill_open or p_m < cfg.prefill_open_max_Pa)
        out.eject_enable = cmd.k_fr and live
        out.forces_cmd = self._forces(cmd, live, holding, out.decompress_open, net_N, t)
        if stage is not None:
            self._last_stage = stage

        if cmd.k_dt and float(plant.slug_force_N[0]) > cfg.slug_force_threshold_N and not self.slug_detected:
            self.slug_detected = True
            log.warning("slug_detected", t_s=round(t, 6), force_N=float(plant.slug_force_N[0]))

        rep = self.report
        rep.plc_heartbeat = self.heartbeat
        rep.slide_position_mm = sc.position_mm(x_m * 1e3)
        # the ring: this sample in the slot of its heartbeat, stamped with the heartbeat's low 16 bits
        slot = ring_slot(self.heartbeat)
        rep.ring_position_mm[slot] = rep.slide_position_mm
        rep.ring_stamp[slot] = ring_stamp(self.heartbeat)
        rep.main_pressure_bar = p_m / BAR
        rep.fast_pressure_bar = p_f / BAR
        rep.supply_pressure_bar = float(plant.p_s[0]) / BAR
        rep.auto_mode = inp.auto_mode
        rep.cycle_start = inp.cycle_start
        rep.slug_detected = self.slug_detected
        rep.estop = estop
        rep.fault_latched = self.fault_latched
        rep.pc_watchdog_tripped = self.watchdog_tripped
        rep.fault_reset = inp.fault_reset
        rep.source_stage = int(plant.source_stage[0])
        encode_plc_to_pc(rep, self._tx)
        with self.lock_plc_to_pc:
            self.plc_to_pc[:] = self._tx
        return out

    def _forces(self, cmd: PcToPlc, live: bool, holding: bool, decompressing: bool, net_N: float, t: float) -> float:
        """The V-ring/counter valves' setpoint this scan (a fraction of the part's forces).

        BL's end releases them with its decompression (and a stop that decompresses outside DT/BL);
        the next stroke's FA re-arms them. A stop in DT or BL keeps them through its hold, then, as the
        main cylinder decompresses, lowers them in proportion to ``net_N`` — the upward force of the main
        and fast cylinders less the slide's weight, which is what they hold — and releases them once
        that is gone: the slide stays in balance between the cylinders and the tool. Released at once
        they would leave the cylinders throwing the slide up into the tool (the V-ring/counter go in
        20 ms, 180 bar take longer); kept whole, they would push it down along the V-ring's spring.
        """
        if live:
            self._decompress_net0 = None
            if cmd.k_fa:
                self._forces_released = False
            return 0.0 if self._forces_released else 1.0
        if self._forces_released:
            return 0.0
        if not holding:
            if decompressing:  # a stop outside DT/BL with the main cylinder under pressure
                self._forces_released = True
                return 0.0
            return 1.0
        if decompressing:
            if self._decompress_net0 is None:
                self._decompress_net0 = net_N
            net0 = self._decompress_net0
            if net0 > 0.0 and net_N > 0.0:
                return min(net_N / net0, 1.0)
        elif self._decompress_net0 is None and t - self._stop_since < self.config.stop_hold_s:
            return 1.0  # the hold
        # decompressed (or nothing to decompress after the hold): released until the next FA
        self._forces_released = True
        self._decompress_net0 = None
        return 0.0

    def _played(self, cmd: PcToPlc, fast_pressure_bar: float) -> tuple[float, float]:
        """The commands this scan plays: the block's, damped on the fast pressure, ramped along its preview.

        From ``preview_start_hb`` on, for at most ``preview_ms`` (> 0), each heartbeat tick adds
        ``pump_rpm_per_s`` / ``valve_mA_per_s`` × tick; before it, the commands as they are.  The pump
        command also loses ``damping_rpm_per_bar`` × (fast pressure − ``damping_ref_bar``).
        """
        pump = cmd.pump_speed_rpm - cmd.damping_rpm_per_bar * (fast_pressure_bar - cmd.damping_ref_bar)
        if cmd.preview_ms <= 0:
            return pump, cmd.valve_current_mA
        ticks = ((self.heartbeat - cmd.preview_start_hb + 0x80000000) & 0xFFFFFFFF) - 0x80000000
        t = min(max(ticks, 0) * self.config.scan_period_s, cmd.preview_ms * 1e-3)
        return pump + cmd.pump_rpm_per_s * t, cmd.valve_current_mA + cmd.valve_mA_per_s * t

    def _watchdog_s(self, watchdog_ms: int) -> float:
        """The PC watchdog in force: the PC's request, within the PLC's own bounds."""
        cfg = self.config
        if watchdog_ms <= 0:
            return cfg.watchdog_timeout_s
        return _clamp(watchdog_ms * 1e-3, cfg.watchdog_min_s, cfg.watchdog_timeout_s)

    # -- test / bench conveniences ----------------------------------------------
    def read_report(self) -> PlcToPc:
        """Decode the current ``plc_to_pc`` block (a copy taken under its lock)."""
        with self.lock_plc_to_pc:
            raw = bytes(self.plc_to_pc)
        return decode_plc_to_pc(raw, PlcToPc())

    def write_command(self, cmd: PcToPlc) -> None:
        """Encode ``cmd`` into ``pc_to_plc`` as the PC would (under its lock)."""
        buf = bytearray(PC_TO_PLC.size)
        encode_pc_to_plc(cmd, buf)
        with self.lock_pc_to_plc:
            self.pc_to_plc[:] = buf
