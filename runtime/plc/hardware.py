"""Hardware interface: ros2_control's ``read()`` / ``write()`` over a PLC link.

This is the PLC boundary: the only place where PLC units (mm, bar) become SI
(m, Pa) and back.  Above it, the loop and the controllers see SI only.  The
objects returned by :meth:`PressHardware.read` and taken by
:meth:`PressHardware.write` are preallocated and reused every cycle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from fbpress.runtime.plc.layout import (
    PC_TO_PLC,
    RING_SLOTS,
    PcToPlc,
    PlcToPc,
    decode_plc_to_pc,
    encode_pc_to_plc,
)
from fbpress.runtime.plc.link import Link

MM = 1e-3
BAR = 1e5


@dataclass(slots=True)
class PressState:
    """What the PLC reported this cycle, in SI units."""

    plc_heartbeat: int = 0
    position_m: float = 0.0
    main_pressure_Pa: float = 0.0
    fast_pressure_Pa: float = 0.0
    supply_pressure_Pa: float = 0.0
    auto_mode: bool = False
    cycle_start: bool = False
    slug_detected: bool = False
    estop: bool = False
    fault_latched: bool = False
    pc_watchdog_tripped: bool = False
    fault_reset: bool = False
    source_stage: int = 0
    ring_stamp: list[int] = field(default_factory=lambda: [0] * RING_SLOTS)
    """Low 16 bits of the heartbeat of each ring sample (:mod:`fbpress.runtime.plc.layout`)."""
    ring_position_m: list[float] = field(default_factory=lambda: [0.0] * RING_SLOTS)
    """The ring's position samples [m]."""


@dataclass(slots=True)
class PressCommand:
    """What the PC commands this cycle (SI where it matters; rpm and mA are the actuators' own units)."""

    pump_rpm: float = 0.0
    valve_mA: float = 0.0
    stage: int = 0
    k_fa: bool = False
    k_dt: bool = False
    k_bl: bool = False
    k_fr: bool = False
    controller_active: bool = False
    fault_code: int = 0
    stroke_count: int = 0
    pump_rpm_per_s: float = 0.0
    """Command preview: the rate the PLC ramps ``pump_rpm`` at from ``preview_start_hb`` on."""
    valve_mA_per_s: float = 0.0
    """Command preview: the same for ``valve_mA``."""
    preview_start_hb: int = 0
    """Command preview: the PLC heartbeat the commands are for."""
    preview_s: float = 0.0
    """Command preview: how long the ramp runs from ``preview_start_hb`` [s] (0: no preview)."""
    damping_rpm_per_Pa: float = 0.0
    """PLC-side damping: pump speed the PLC takes away per Pa the fast pressure rose since ``damping_ref_Pa``."""
    damping_ref_Pa: float = 0.0
    """PLC-side damping: the fast pressure this command was computed from [Pa]."""

    def make_safe(self, fault_code: int) -> None:
        """The hold block: no flow commanded, no stage bit, not active, no preview, the fault code.

        The PLC answers it with the stop of the stage its outputs were last live in (hold, metered
        decompression, pump ramp), not with "everything off": docs/reliability.md, "The stop".
        """
        self.pump_rpm = 0.0
        self.valve_mA = 0.0
        self.pump_rpm_per_s = self.valve_mA_per_s = self.preview_s = self.damping_rpm_per_Pa = 0.0
        self.k_fa = self.k_dt = self.k_bl = self.k_fr = False
        self.controller_active = False
        self.fault_code = int(fault_code)


class PressHardware:
    """Reads and writes the two data blocks through a :class:`fbpress.runtime.plc.link.Link`.

    The PC heartbeat is incremented on every successful write, so the PLC's
    watchdog sees the PC alive only while whole cycles complete; every block also
    carries :attr:`watchdog_s`, the watchdog the PLC is asked to keep (0 = the PLC's longest).
    """

    def __init__(self, link: Link) -> None:
        self.link = link
        self.state = PressState()
        self._raw_in = PlcToPc()
        self._raw_out = PcToPlc()
        self._buf_out = bytearray(PC_TO_PLC.size)
        self.pc_heartbeat = 0
        self.watchdog_s = 0.0

    def read(self) -> PressState:
        """One contiguous read; decode and convert to SI into :attr:`state`.

        Raises
        ------
        fbpress.runtime.plc.link.LinkError
            From the link; :attr:`state` is left as it was.
        fbpress.runtime.plc.layout.LayoutVersionError
            The PLC serves another layout version.
        ValueError
            The block has the wrong size.
        """
        raw = decode_plc_to_pc(self.link.read_block(), self._raw_in)
        s = self.state
        s.plc_heartbeat = raw.plc_heartbeat
        s.position_m = raw.slide_position_mm * MM
        s.main_pressure_Pa = raw.main_pressure_bar * BAR
        s.fast_pressure_Pa = raw.fast_pressure_bar * BAR
        s.supply_pressure_Pa = raw.supply_pressure_bar * BAR
        s.auto_mode = raw.auto_mode
        s.cycle_start = raw.cycle_start
        s.slug_detected = raw.slug_detected
        s.estop = raw.estop
        s.fault_latched = raw.fault_latched
        s.pc_watchdog_tripped = raw.pc_watchdog_tripped
        s.fault_reset = raw.fault_reset
        s.source_stage = raw.source_stage
        s.ring_stamp[:] = raw.ring_stamp
        ring_m, ring_mm = s.ring_position_m, raw.ring_position_mm
        for i in range(RING_SLOTS):
            ring_m[i] = ring_mm[i] * MM
        return s

    def write(self, cmd: PressCommand) -> None:
        """Encode ``cmd`` and write the whole block in one request."""
        out = self._raw_out
        out.pc_heartbeat = self.pc_heartbeat + 1
        out.pump_speed_rpm = cmd.pump_rpm
        out.valve_current_mA = cmd.valve_mA
        out.stage = cmd.stage
        out.k_fa, out.k_dt, out.k_bl, out.k_fr = cmd.k_fa, cmd.k_dt, cmd.k_bl, cmd.k_fr
        out.controller_active = cmd.controller_active
        out.fault_code = cmd.fault_code
        out.stroke_count = cmd.stroke_count
        out.watchdog_ms = math.ceil(self.watchdog_s * 1e3)
        out.pump_rpm_per_s = cmd.pump_rpm_per_s
        out.valve_mA_per_s = cmd.valve_mA_per_s
        out.preview_start_hb = cmd.preview_start_hb
        out.preview_ms = math.floor(cmd.preview_s * 1e3 + 1e-9)
        out.damping_rpm_per_bar = cmd.damping_rpm_per_Pa * BAR
        out.damping_ref_bar = cmd.damping_ref_Pa / BAR
        encode_pc_to_plc(out, self._buf_out)
        self.link.write_block(self._buf_out)
        # Count only writes that landed: a failed write must not look alive.
        self.pc_heartbeat = out.pc_heartbeat
