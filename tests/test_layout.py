"""The PC/PLC data-block contract."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from fbpress.runtime.plc import layout


@pytest.mark.parametrize("block", [layout.PLC_TO_PC, layout.PC_TO_PLC])
def test_fields_fit_and_do_not_overlap(block):
    used: dict[tuple[int, int | None], str] = {}
    for f in block.fields:
        size = {"REAL": 4, "DINT": 4, "INT": 2, "BOOL": 1}[f.type] * f.count
        assert f.offset + size <= block.size, f.name
        if f.type == "BOOL":
            assert f.bit is not None and 0 <= f.bit <= 7
            key = (f.offset, f.bit)
            assert key not in used, (f.name, used.get(key))
            used[key] = f.name
        else:
            assert f.bit is None
            assert f.offset % 2 == 0, f"{f.name}: S7 word alignment"
            for b in range(f.offset, f.offset + size):
                assert (b, None) not in used, (f.name, used[(b, None)])
                used[(b, None)] = f.name
    # a BOOL byte never shares bytes with a number
    bool_bytes = {o for (o, bit) in used if bit is not None}
    num_bytes = {o for (o, bit) in used if bit is None}
    assert not bool_bytes & num_bytes
    # one PDU-240 request each way: the PC reads plc_to_pc (≤ 222 B payload) and writes pc_to_plc (≤ 205 B)
    assert block.size <= (222 if block is layout.PLC_TO_PC else 205)


def test_the_blocks_fields_fill_it_exactly():
    for block in (layout.PLC_TO_PC, layout.PC_TO_PLC):
        end = max(f.offset + f.size for f in block.fields)
        assert end == block.size, block.name


def test_roundtrip_plc_to_pc():
    v = layout.PlcToPc(
        plc_heartbeat=2**31 - 1, slide_position_mm=59.5, main_pressure_bar=151.25,
        fast_pressure_bar=-0.5, supply_pressure_bar=95.0, auto_mode=True, cycle_start=False,
        slug_detected=True, estop=False, fault_latched=True, pc_watchdog_tripped=False,
        fault_reset=True, source_stage=3,
        ring_stamp=[layout.ring_stamp(1000 + i) for i in range(layout.RING_SLOTS)],
        ring_position_mm=[10.0 + 0.25 * i for i in range(layout.RING_SLOTS)],
    )
    buf = bytearray(layout.PLC_TO_PC.size)
    layout.encode_plc_to_pc(v, buf)
    out = layout.decode_plc_to_pc(bytes(buf), layout.PlcToPc())
    assert out == v


def test_bits_sit_where_the_layout_says():
    buf = bytearray(layout.PC_TO_PLC.size)
    layout.encode_pc_to_plc(layout.PcToPlc(k_bl=True, controller_active=True), buf)
    f_bl, f_ca = layout.PC_TO_PLC.field("k_bl"), layout.PC_TO_PLC.field("controller_active")
    assert buf[f_bl.offset] == (1 << f_bl.bit) | (1 << f_ca.bit)


def test_heartbeat_wraps_like_a_dint():
    buf = bytearray(layout.PC_TO_PLC.size)
    layout.encode_pc_to_plc(layout.PcToPlc(pc_heartbeat=2**31), buf)
    assert layout.decode_pc_to_plc(buf, layout.PcToPlc()).pc_heartbeat == -(2**31)


def test_wrong_size_is_refused():
    with pytest.raises(ValueError, match=f"{layout.PLC_TO_PC.size} bytes"):
        layout.decode_plc_to_pc(b"\0" * 23, layout.PlcToPc())


def test_another_layout_version_is_refused_naming_both():
    buf = bytearray(layout.PLC_TO_PC.size)
    layout.encode_plc_to_pc(layout.PlcToPc(layout_version=7), buf)
    refused = rf"PLC serves layout 7\b.*this PC speaks layout {layout.LAYOUT_VERSION}\b"
    with pytest.raises(layout.LayoutVersionError, match=refused):
        layout.decode_plc_to_pc(bytes(buf), layout.PlcToPc())
    with pytest.raises(layout.LayoutVersionError, match="layout 7"):
        layout.check_layout_version(bytes(buf[: layout.LAYOUT_VERSION_OFFSET + 2]))


def test_the_layout_before_the_version_field_is_named_by_its_size():
    refused = rf"PLC serves layout 1 \(24-byte block\).*layout {layout.LAYOUT_VERSION}"
    with pytest.raises(layout.LayoutVersionError, match=refused):
        layout.decode_plc_to_pc(b"\0" * 24, layout.PlcToPc())


def test_this_layout_passes_the_version_check():
    buf = bytearray(layout.PLC_TO_PC.size)
    layout.encode_plc_to_pc(layout.PlcToPc(), buf)
    layout.check_layout_version(buf)
    assert layout.decode_plc_to_pc(buf, layout.PlcToPc()).layout_version == layout.LAYOUT_VERSION


@pytest.mark.parametrize("heartbeat", [0, 1, 31, 32, 32767, 32768, 65535, 65536, 2**31 - 1, -(2**31), -1])
def test_ring_stamp_is_the_heartbeats_low_16_bits_and_its_slot_wraps_with_them(heartbeat):
    stamp = layout.ring_stamp(heartbeat)
    assert -(2**15) <= stamp < 2**15
    assert stamp & 0xFFFF == heartbeat & 0xFFFF
    # the slot follows from the stamp alone, across both wraps (2^16 and 2^32 are multiples of RING_SLOTS)
    assert layout.ring_slot(heartbeat) == layout.ring_slot(stamp) == (heartbeat & 0xFFFF) % layout.RING_SLOTS


def test_nan_passes_the_codec_unchanged():
    buf = bytearray(layout.PLC_TO_PC.size)
    layout.encode_plc_to_pc(layout.PlcToPc(slide_position_mm=float("nan")), buf)
    assert math.isnan(layout.decode_plc_to_pc(buf, layout.PlcToPc()).slide_position_mm)


def test_layout_json_command():
    cmd = [sys.executable, "-m", "fbpress.runtime.cli", "layout", "--json"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    f = doc["plc_to_pc"]["fields"]["estop"]
    assert (f["offset"], f["bit"], f["type"]) == (20, 3, "BOOL")
    assert doc["pc_to_plc"]["fields"]["valve_current_mA"]["type"] == "REAL"
    assert doc["plc_to_pc"]["size"] == layout.PLC_TO_PC.size
    ring = doc["plc_to_pc"]["fields"]["ring_position_mm"]
    assert (ring["type"], ring["count"]) == ("REAL", layout.RING_SLOTS)
    assert doc["plc_to_pc"]["fields"]["layout_version"]["offset"] == layout.LAYOUT_VERSION_OFFSET


def test_the_command_preview_travels_at_its_offsets():
    buf = bytearray(layout.PC_TO_PLC.size)
    sent = layout.PcToPlc(pump_rpm_per_s=1234.5, valve_mA_per_s=-6.25, preview_start_hb=2**31 + 5, preview_ms=30)
    layout.encode_pc_to_plc(sent, buf)
    got = layout.decode_pc_to_plc(bytes(buf), layout.PcToPlc())
    assert (got.pump_rpm_per_s, got.valve_mA_per_s, got.preview_ms) == (1234.5, -6.25, 30)
    assert got.preview_start_hb == -(2**31) + 5  # a DINT, wrapping like the heartbeat it counts on
    f = layout.PC_TO_PLC.field("preview_ms")
    assert int.from_bytes(buf[f.offset : f.offset + 2], "big") == 30
