"""The data-block contract between the PC runtime and the S7-1200, defined once.

Two non-optimized DBs: ``plc_to_pc`` (read once per cycle) and ``pc_to_plc`` (written once per
cycle), in PLC units (mm, bar, rpm, mA; SI conversion happens in :mod:`fbpress.runtime.plc.hardware`).
The soft-PLC serves exactly this layout and ``fbpress layout --json`` prints it for TIA Portal; the
codecs here are the only place where bytes become values (big-endian; REAL float32, DINT int32,
INT int16, BOOL bit n of a byte as ``DBX byte.n``; a field with ``count`` > 1 is an ``Array[0..count-1]``).
The table: README, "S7-1200 settings".

``plc_to_pc`` carries :data:`LAYOUT_VERSION` at a fixed offset that every later layout keeps, and
a ring of the PLC's latest :data:`RING_SLOTS` position samples, each with the low 16 bits of the
heartbeat it was taken at: the PC gets every 1 ms sample whatever its polling rate
(docs/s7.md, "The sample ring").  A PLC with another layout is refused, naming both versions
(:func:`check_layout_version`).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Literal

FieldType = Literal["REAL", "DINT", "INT", "BOOL"]

_SIZES = {"REAL": 4, "DINT": 4, "INT": 2, "BOOL": 1}
_FORMATS = {"REAL": "f", "DINT": "i", "INT": "h"}


@dataclass(frozen=True, slots=True)
class Field:
    """One variable of a data block."""

    name: str
    offset: int
    type: FieldType
    bit: int | None = None
    unit: str = ""
    doc: str = ""
    count: int = 1
    """Elements of an ``Array[0..count-1] of type`` (1: a scalar)."""

    @property
    def size(self) -> int:
        """Bytes the field takes."""
        return _SIZES[self.type] * self.count


@dataclass(frozen=True, slots=True)
class Block:
    """A data block: its default DB number, its size in bytes and its fields."""

    name: str
    db: int
    size: int
    fields: tuple[Field, ...]

    def field(self, name: str) -> Field:
        for f in self.fields:
            if f.name == name:
                return f
        raise KeyError(f"{self.name} has no field {name!r}")

    def to_json(self, db: int | None = None) -> dict:
        """The block in the documented ``fbpress layout --json`` shape."""
        return {
            "db": self.db if db is None else db,
            "size": self.size,
            "fields": {
                f.name: {
                    "offset": f.offset, "bit": f.bit, "type": f.type, "count": f.count, "unit": f.unit, "doc": f.doc,
                }
                for f in self.fields
            },
        }


LAYOUT_VERSION = 3
"""Version of this contract; ``plc_to_pc.layout_version`` must hold it (1: the 24-byte block without it;
2: ``pc_to_plc`` without the PLC-side damping, 36 bytes)."""

LAYOUT_VERSION_OFFSET = 24
"""Where ``layout_version`` sits in ``plc_to_pc``, in this and every later layout."""

HISTORIC_SIZES = {24: 1}
"""``plc_to_pc`` sizes of layouts without a ``layout_version`` field, and their version."""

RING_SLOTS = 32
"""Position samples in the ring: 32 × (INT + REAL) = 192 B; with the rest, 218 B ≤ one PDU-240 read (222 B)."""

_RING_STAMP_OFFSET = 26
_RING_POSITION_OFFSET = _RING_STAMP_OFFSET + 2 * RING_SLOTS

PLC_TO_PC = Block(
    name="plc_to_pc",
    db=10,
    size=_RING_POSITION_OFFSET + 4 * RING_SLOTS,
    fields=(
        Field(
            "plc_heartbeat", 0, "DINT",
            doc="+1 per PLC cyclic interrupt (plc.heartbeat_period_s), which also samples the position; wraps",
        ),
        Field("slide_position_mm", 4, "REAL", unit="mm", doc="BTL7 slide position, up from BDC"),
        Field("main_pressure_bar", 8, "REAL", unit="bar", doc="main cylinder pressure (gauge)"),
        Field("fast_pressure_bar", 12, "REAL", unit="bar", doc="fast cylinder pressure (gauge)"),
        Field("supply_pressure_bar", 16, "REAL", unit="bar", doc="YB1 inlet (accumulator source) pressure"),
        Field("auto_mode", 20, "BOOL", 0, doc="press in automatic mode"),
        Field("cycle_start", 20, "BOOL", 1, doc="operator asks for strokes (level, not pulse)"),
        Field("slug_detected", 20, "BOOL", 2, doc="die protection: slug on the die"),
        Field("estop", 20, "BOOL", 3, doc="E-stop chain open"),
        Field("fault_latched", 20, "BOOL", 4, doc="PLC has latched a fault; cleared by operator reset"),
        Field("pc_watchdog_tripped", 20, "BOOL", 5, doc="PLC saw pc_heartbeat stall; outputs forced safe"),
        Field("fault_reset", 20, "BOOL", 6, doc="operator reset pressed (level while held)"),
        Field("source_stage", 22, "INT", doc="selected accumulator stage 1..5 (0 = none)"),
        Field(
            "layout_version", LAYOUT_VERSION_OFFSET, "INT",
            doc=f"this contract's version, {LAYOUT_VERSION}; the PC refuses any other",
        ),
        Field(
            "ring_stamp", _RING_STAMP_OFFSET, "INT", count=RING_SLOTS,
            doc="low 16 bits of the plc_heartbeat each ring sample was taken at; "
            f"the sample of heartbeat h is in element h MOD {RING_SLOTS}",
        ),
        Field(
            "ring_position_mm", _RING_POSITION_OFFSET, "REAL", unit="mm", count=RING_SLOTS,
            doc=f"the BTL7 position sampled at that heartbeat (element h MOD {RING_SLOTS}, with ring_stamp)",
        ),
    ),
)

PC_TO_PLC = Block(
    name="pc_to_plc",
    db=11,
    size=44,
    fields=(
        Field("pc_heartbeat", 0, "DINT", doc="+1 every PC cycle; the PLC watches it"),
        Field("pump_speed_rpm", 4, "REAL", unit="rpm", doc="servo pump P1 speed command, + lifts the slide"),
        Field("valve_current_mA", 8, "REAL", unit="mA", doc="servo valve YB1 current command, 0..40"),
        Field("stage", 12, "INT", doc="runtime stage code (see fbpress.runtime.stroke.stages.Stage)"),
        Field("k_fa", 14, "BOOL", 0, doc="K_s: fast approach"),
        Field("k_dt", 14, "BOOL", 1, doc="K_s: detection"),
        Field("k_bl", 14, "BOOL", 2, doc="K_s: blanking"),
        Field("k_fr", 14, "BOOL", 3, doc="K_s: fast return"),
        Field("controller_active", 14, "BOOL", 4, doc="PC is commanding motion"),
        Field("fault_code", 16, "INT", doc="runtime fault code, 0 = none (see fbpress.runtime.faults)"),
        Field("stroke_count", 18, "INT", doc="completed strokes, wraps at 32767"),
        Field(
            "watchdog_ms", 20, "INT", unit="ms",
            doc="PC watchdog the PC asks for: pc_heartbeat unchanged this long trips it (the PLC keeps it "
            "within its own bounds; 0 = the PLC's longest)",
        ),
        Field(
            "pump_rpm_per_s", 22, "REAL", unit="rpm/s",
            doc="command preview: the PLC ramps the pump command at this rate from preview_start_hb on "
            "(for at most preview_ms; 0 = hold)",
        ),
        Field("valve_mA_per_s", 26, "REAL", unit="mA/s", doc="command preview: YB1's ramp rate, as pump_rpm_per_s"),
        Field(
            "preview_start_hb", 30, "DINT",
            doc="command preview: the PLC heartbeat the commands are for (the ramp counts heartbeat ticks from it; "
            "earlier ticks play the commands as they are)",
        ),
        Field(
            "preview_ms", 34, "INT", unit="ms",
            doc="command preview: the ramp runs this long after preview_start_hb, then holds (0 = no preview)",
        ),
        Field(
            "damping_rpm_per_bar", 36, "REAL", unit="rpm/bar",
            doc="PLC-side damping: every scan the PLC adds −damping_rpm_per_bar × (fast_pressure − damping_ref_bar) "
            "to the pump command (0 = off)",
        ),
        Field(
            "damping_ref_bar", 40, "REAL", unit="bar",
            doc="PLC-side damping: the fast pressure the PC computed this command from (the block's sample)",
        ),
    ),
)

BLOCKS = {b.name: b for b in (PLC_TO_PC, PC_TO_PLC)}


def layout_json(db_plc_to_pc: int | None = None, db_pc_to_plc: int | None = None) -> dict:
    """The whole contract, as printed by ``fbpress layout --json``."""
    return {"plc_to_pc": PLC_TO_PC.to_json(db_plc_to_pc), "pc_to_plc": PC_TO_PLC.to_json(db_pc_to_plc)}


# --------------------------------------------------------------------------
# Codecs.  One precompiled struct per block: the cycle decodes with a single
# unpack_from and encodes with a single pack_into into a preallocated buffer.
# --------------------------------------------------------------------------
_IN = struct.Struct(f">iffffBxhh{RING_SLOTS}h{RING_SLOTS}f")
# heartbeat, pos, p_main, p_fast, p_supply, bits, source_stage, layout_version, ring stamps, ring positions
_IN_HEAD = 8  # values before the ring
_VERSION = struct.Struct(">h")
_OUT = struct.Struct(">iffhBxhhhffihff")
# heartbeat, rpm, mA, stage, bits, fault_code, stroke_count, watchdog_ms, rpm/s, mA/s, preview start, preview ms,
# damping gain, damping reference
assert _IN.size == PLC_TO_PC.size and _OUT.size == PC_TO_PLC.size

_IN_BITS = tuple(f.name for f in PLC_TO_PC.fields if f.type == "BOOL")
_OUT_BITS = tuple(f.name for f in PC_TO_PLC.fields if f.type == "BOOL")


@dataclass(slots=True)
class PlcToPc:
    """Decoded ``plc_to_pc`` block, in PLC units."""

    plc_heartbeat: int = 0
    slide_position_mm: float = 0.0
    main_pressure_bar: float = 0.0
    fast_pressure_bar: float = 0.0
    supply_pressure_bar: float = 0.0
    auto_mode: bool = False
    cycle_start: bool = False
    slug_detected: bool = False
    estop: bool = False
    fault_latched: bool = False
    pc_watchdog_tripped: bool = False
    fault_reset: bool = False
    source_stage: int = 0
    layout_version: int = LAYOUT_VERSION
    ring_stamp: list[int] = field(default_factory=lambda: [0] * RING_SLOTS)
    ring_position_mm: list[float] = field(default_factory=lambda: [0.0] * RING_SLOTS)


class LayoutVersionError(ValueError):
    """The PLC serves another version of the contract than this PC speaks (the message names both)."""


def layout_version_error(plc_version: int | None, size: int | None = None) -> LayoutVersionError:
    """The refusal of a PLC whose ``plc_to_pc`` has layout ``plc_version`` (None: not recognisable)."""
    what = f"layout {plc_version}" if plc_version is not None else "an unknown layout"
    how = f" ({size}-byte block)" if size is not None else ""
    return LayoutVersionError(
        f"plc_to_pc: the PLC serves {what}{how}, this PC speaks layout {LAYOUT_VERSION} "
        f"({PLC_TO_PC.size} bytes, layout_version at byte {LAYOUT_VERSION_OFFSET}): load the PLC program "
        "of this release (fbpress layout) or run the fbpress release that matches the PLC"
    )


def check_layout_version(buf: bytes | bytearray | memoryview) -> None:
    """Refuse a ``plc_to_pc`` block of another layout version, naming both.

    ``buf`` is the block, or as much of it as the PLC has: a block of a historic size without a
    version field (:data:`HISTORIC_SIZES`) is named by that size.

    Raises
    ------
    LayoutVersionError
        Another version, or a block too short to carry one.
    """
    n = len(buf)
    if n in HISTORIC_SIZES:
        raise layout_version_error(HISTORIC_SIZES[n], n)
    if n < LAYOUT_VERSION_OFFSET + 2:
        raise layout_version_error(None, n)
    (version,) = _VERSION.unpack_from(buf, LAYOUT_VERSION_OFFSET)
    if version != LAYOUT_VERSION:
        raise layout_version_error(version)


@dataclass(slots=True)
class PcToPlc:
    """``pc_to_plc`` block contents, in PLC units."""

    pc_heartbeat: int = 0
    pump_speed_rpm: float = 0.0
    valve_current_mA: float = 0.0
    stage: int = 0
    k_fa: bool = False
    k_dt: bool = False
    k_bl: bool = False
    k_fr: bool = False
    controller_active: bool = False
    fault_code: int = 0
    stroke_count: int = 0
    watchdog_ms: int = 0
    pump_rpm_per_s: float = 0.0
    valve_mA_per_s: float = 0.0
    preview_start_hb: int = 0
    preview_ms: int = 0
    damping_rpm_per_bar: float = 0.0
    damping_ref_bar: float = 0.0


def decode_plc_to_pc(buf: bytes | bytearray | memoryview, out: PlcToPc) -> PlcToPc:
    """Decode a ``plc_to_pc`` block into ``out`` (updated in place and returned).

    Raises
    ------
    LayoutVersionError
        If the block is of another layout version (by its ``layout_version``, or by the size of a
        layout without one).
    ValueError
        If ``buf`` is not exactly the block's size.  No plausibility check is
        made here: NaN and out-of-range values are the supervisor's business.
    """
    if len(buf) != _IN.size:
        if len(buf) in HISTORIC_SIZES:
            check_layout_version(buf)
        raise ValueError(f"plc_to_pc: expected {_IN.size} bytes, got {len(buf)}")
    vals = _IN.unpack_from(buf)
    hb, pos, pm, pf, ps, bits, src, version = vals[:_IN_HEAD]
    if version != LAYOUT_VERSION:
        raise layout_version_error(version)
    out.layout_version = version
    out.ring_stamp[:] = vals[_IN_HEAD : _IN_HEAD + RING_SLOTS]
    out.ring_position_mm[:] = vals[_IN_HEAD + RING_SLOTS :]
    out.plc_heartbeat = hb
    out.slide_position_mm = pos
    out.main_pressure_bar = pm
    out.fast_pressure_bar = pf
    out.supply_pressure_bar = ps
    out.auto_mode = bool(bits & 0x01)
    out.cycle_start = bool(bits & 0x02)
    out.slug_detected = bool(bits & 0x04)
    out.estop = bool(bits & 0x08)
    out.fault_latched = bool(bits & 0x10)
    out.pc_watchdog_tripped = bool(bits & 0x20)
    out.fault_reset = bool(bits & 0x40)
    out.source_stage = src
    return out


def encode_plc_to_pc(v: PlcToPc, buf: bytearray | memoryview) -> None:
    """Encode ``v`` into ``buf`` (the soft-PLC's side of the contract)."""
    bits = (
        (0x01 if v.auto_mode else 0)
        | (0x02 if v.cycle_start else 0)
        | (0x04 if v.slug_detected else 0)
        | (0x08 if v.estop else 0)
        | (0x10 if v.fault_latched else 0)
        | (0x20 if v.pc_watchdog_tripped else 0)
        | (0x40 if v.fault_reset else 0)
    )
    _IN.pack_into(
        buf,
        0,
        _wrap32(v.plc_heartbeat),
        v.slide_position_mm,
        v.main_pressure_bar,
        v.fast_pressure_bar,
        v.supply_pressure_bar,
        bits,
        v.source_stage,
        v.layout_version,
        *v.ring_stamp,
        *v.ring_position_mm,
    )


def blank_plc_to_pc() -> bytearray:
    """A ``plc_to_pc`` block of this layout with nothing in it but its ``layout_version`` (a cold-started PLC)."""
    buf = bytearray(PLC_TO_PC.size)
    encode_plc_to_pc(PlcToPc(), buf)
    return buf


def ring_stamp(heartbeat: int) -> int:
    """The ``ring_stamp`` of a sample taken at ``heartbeat``: its low 16 bits, as an INT."""
    return ((heartbeat + 0x8000) & 0xFFFF) - 0x8000


def ring_slot(heartbeat: int) -> int:
    """The ring element that holds the sample taken at ``heartbeat``."""
    return heartbeat % RING_SLOTS


def encode_pc_to_plc(v: PcToPlc, buf: bytearray | memoryview) -> None:
    """Encode ``v`` into the preallocated ``buf`` (PC side)."""
    bits = (
        (0x01 if v.k_fa else 0)
        | (0x02 if v.k_dt else 0)
        | (0x04 if v.k_bl else 0)
        | (0x08 if v.k_fr else 0)
        | (0x10 if v.controller_active else 0)
    )
    _OUT.pack_into(
        buf,
        0,
        _wrap32(v.pc_heartbeat),
        v.pump_speed_rpm,
        v.valve_current_mA,
        v.stage,
        bits,
        v.fault_code,
        v.stroke_count & 0x7FFF,
        min(max(int(v.watchdog_ms), 0), 0x7FFF),
        v.pump_rpm_per_s,
        v.valve_mA_per_s,
        _wrap32(v.preview_start_hb),
        min(max(int(v.preview_ms), 0), 0x7FFF),
        v.damping_rpm_per_bar,
        v.damping_ref_bar,
    )


def decode_pc_to_plc(buf: bytes | bytearray | memoryview, out: PcToPlc) -> PcToPlc:
    """Decode a ``pc_to_plc`` block (the soft-PLC's side of the contract)."""
    if len(buf) != _OUT.size:
        raise ValueError(f"pc_to_plc: expected {_OUT.size} bytes, got {len(buf)}")
    hb, rpm, ma, stage, bits, fc, strokes, wd, rpm_s, ma_s, start, preview, damp, damp_ref = _OUT.unpack_from(buf)
    out.pc_heartbeat = hb
    out.pump_speed_rpm = rpm
    out.valve_current_mA = ma
    out.stage = stage
    out.k_fa = bool(bits & 0x01)
    out.k_dt = bool(bits & 0x02)
    out.k_bl = bool(bits & 0x04)
    out.k_fr = bool(bits & 0x08)
    out.controller_active = bool(bits & 0x10)
    out.fault_code = fc
    out.stroke_count = strokes
    out.watchdog_ms = wd
    out.pump_rpm_per_s = rpm_s
    out.valve_mA_per_s = ma_s
    out.preview_start_hb = start
    out.preview_ms = preview
    out.damping_rpm_per_bar = damp
    out.damping_ref_bar = damp_ref
    return out


def _wrap32(n: int) -> int:
    """Wrap an int onto DINT range (counters roll over like the PLC's do)."""
    return ((n + 0x80000000) & 0xFFFFFFFF) - 0x80000000
